//! The forward model: architecture sizes, the skip branch, the co-visibility loss, model files and a short real
//! training run on simulated data.

use drlisa::model::{self, ForwardModel, ModelConfig, SkipBranch, covisibility_loss, occupancy};
use tch::{Device, Kind, Tensor, nn};

fn count(cfg: ModelConfig) -> i64 {
    let vs = nn::VarStore::new(Device::Cpu);
    let _m = ForwardModel::new(&vs.root(), cfg).unwrap();
    model::parameter_count(&vs)
}

#[test]
fn presets_have_the_reference_parameter_counts() {
    let paper = count(ModelConfig::paper());
    let fast = count(ModelConfig::fast());
    let gaussian = count(ModelConfig { skip: SkipBranch::Gaussian, ..ModelConfig::paper() });
    let no_skip = count(ModelConfig { skip: SkipBranch::None, ..ModelConfig::paper() });
    println!("parameters: paper {paper}, fast {fast}, paper+gaussian skip {gaussian}, paper without skip {no_skip}");
    // Reference (research notes): 4,045,394 for the soft-prior model = ours with the Gaussian skip; the binary
    // branch has no learned scale; dropping the branch removes 8·5 fusion weights.
    assert_eq!(gaussian, 4_045_394);
    assert_eq!(paper, 4_045_393);
    assert_eq!(no_skip, paper - 40);
    // The reference's smaller-encoder model has 630,643 with its 609-weight confidence CNN and skip scale.
    assert_eq!(fast, 630_643 - 610);
}

#[test]
fn forward_shapes_and_occupancy() {
    let vs = nn::VarStore::new(Device::Cpu);
    let m = ForwardModel::new(&vs.root(), ModelConfig::fast()).unwrap();
    let mut patches = vec![0f32; 3 * 61 * 61];
    patches[..61 * 61].fill(10.0); // all at 10 m
    patches[61 * 61 + 5] = 150.0; // beyond N_r
    patches[2 * 61 * 61 + 7] = 20.0;
    patches[2 * 61 * 61 + 8] = 20.1;
    let x = Tensor::from_slice(&patches).view([3, 1, 61, 61]);
    let y = tch::no_grad(|| m.forward_t(&x, false));
    assert_eq!(y.size(), vec![3, 2736]);
    let occ = occupancy(&x, 2736, 0.04381);
    let occ: Vec<f32> = Vec::try_from(occ.flatten(0, 1)).unwrap();
    let ones = |r: usize| (0..2736).filter(|&j| occ[r * 2736 + j] == 1.0).collect::<Vec<_>>();
    assert_eq!(ones(0), vec![(10.0f64 / 0.04381).round() as usize]);
    assert!(ones(1).is_empty());
    assert_eq!(ones(2), vec![(20.0f64 / 0.04381).round() as usize, (20.1f64 / 0.04381).round() as usize]);
}

#[test]
fn beam_skip_branch_counts_only_the_beams_columns() {
    let vs = nn::VarStore::new(Device::Cpu);
    let m = ForwardModel::new(&vs.root(), ModelConfig { skip: SkipBranch::Beam, ..ModelConfig::fast() }).unwrap();
    let mut patches = vec![0f32; 61 * 61];
    // Row 12: a target at 10 m in column 20 (−1.0°, the beam's edge) and at 30 m in column 19 (beside it); row 40:
    // 20 m in column 40 (+1.0°) and 40 m in column 41.
    for (row, col, r) in [(12, 20, 10.0), (12, 19, 30.0), (40, 40, 20.0), (40, 41, 40.0)] {
        patches[row * 61 + col] = r;
    }
    let x = Tensor::from_slice(&patches).view([1, 1, 61, 61]);
    let bins = |occ: Tensor| {
        let v: Vec<f32> = Vec::try_from(occ.flatten(0, 1)).unwrap();
        (0..2736).filter(|&j| v[j] == 1.0).collect::<Vec<_>>()
    };
    let bin = |r: f64| (r / 0.04381).round() as usize;
    assert_eq!(bins(m.occupancy(&x)), vec![bin(10.0), bin(20.0)]);
    assert_eq!(bins(occupancy(&x, 2736, 0.04381)), vec![bin(10.0), bin(20.0), bin(30.0), bin(40.0)]);
    assert!(SkipBranch::Beam.same_weights(SkipBranch::Binary) && !SkipBranch::Beam.same_weights(SkipBranch::None));
    let y = tch::no_grad(|| m.forward_t(&x, false));
    assert_eq!(y.size(), vec![1, 2736]);
}

#[test]
fn pattern_skip_branch_follows_a_hits_elevation() {
    let cfg = ModelConfig { skip: SkipBranch::Pattern, ..ModelConfig::fast() };
    let gain = cfg.beam.two_way_gain(61);
    // Centre pixel 1; 1.5° up or down (half the 3° one-way elevation width) one-way ½, two-way ¼; 0.9° aside ¼ too.
    let at = |row: usize, col: usize| gain[row * 61 + col] as f64;
    assert!((at(30, 30) - 1.0).abs() < 1e-6);
    assert!((at(15, 30) - 0.25).abs() < 1e-6 && (at(45, 30) - 0.25).abs() < 1e-6);
    assert!((at(30, 21) - 0.25).abs() < 1e-6 && (at(30, 39) - 0.25).abs() < 1e-6);
    let vs = nn::VarStore::new(Device::Cpu);
    let m = ForwardModel::new(&vs.root(), cfg).unwrap();
    // A hit on the axis at 10 m; at 20 m, one 1.5° up and a weaker one in the same bin further up; at 30 m, one
    // beside the beam's columns (in the gain, not in the loss's occupancy).
    let mut patches = vec![0f32; 61 * 61];
    for (row, col, r) in [(30, 30, 10.0), (15, 30, 20.0), (5, 30, 20.0), (30, 55, 30.0)] {
        patches[row * 61 + col] = r;
    }
    let x = Tensor::from_slice(&patches).view([1, 1, 61, 61]);
    let v: Vec<f32> = Vec::try_from(m.beam_gain(&x).flatten(0, 1)).unwrap();
    let bin = |r: f64| (r / 0.04381).round() as usize;
    let nonzero: Vec<usize> = (0..2736).filter(|&j| v[j] > 0.0).collect();
    assert_eq!(nonzero, vec![bin(10.0), bin(20.0), bin(30.0)]);
    assert!((v[bin(10.0)] - 1.0).abs() < 1e-6);
    assert!((v[bin(20.0)] - 0.25).abs() < 1e-6, "the bin keeps its strongest hit: {}", v[bin(20.0)]);
    assert!((v[bin(30.0)] as f64 - at(30, 55)).abs() < 1e-9 && v[bin(30.0)] < 1e-4);
    let occ: Vec<f32> = Vec::try_from(m.occupancy(&x).flatten(0, 1)).unwrap();
    assert_eq!((0..2736).filter(|&j| occ[j] == 1.0).collect::<Vec<_>>(), vec![bin(10.0), bin(20.0)]);
    // Moving the 10 m hit 0.5° up lowers its bin's gain: the branch sees pitch.
    let mut moved = patches.clone();
    moved[30 * 61 + 30] = 0.0;
    moved[25 * 61 + 30] = 10.0;
    let x = Tensor::from_slice(&moved).view([1, 1, 61, 61]);
    let w: Vec<f32> = Vec::try_from(m.beam_gain(&x).flatten(0, 1)).unwrap();
    assert!((w[bin(10.0)] as f64 - at(25, 30)).abs() < 1e-6 && w[bin(10.0)] < 0.9);
    assert!(SkipBranch::Pattern.same_weights(SkipBranch::Beam));
}

#[test]
fn inference_forward_matches_the_training_forward() {
    // forward_inference folds BatchNorm and fuses the first convolution with pooling: it must compute the same
    // function as forward_t(.., false), including non-trivial running statistics and every skip branch.
    tch::manual_seed(7);
    let near_ground = model::BeamPattern {
        elevation_sidelobe_db: Some(-15.0),
        elevation_db_range: Some(60.0),
        near_ground_channel: true,
        ..Default::default()
    };
    let configs = [SkipBranch::Binary, SkipBranch::Gaussian, SkipBranch::Beam, SkipBranch::Pattern, SkipBranch::None]
        .map(|skip| ModelConfig { skip, ..ModelConfig::fast() });
    let with_channel = ModelConfig { skip: SkipBranch::Pattern, beam: near_ground, ..ModelConfig::fast() };
    for cfg in configs.into_iter().chain([with_channel]) {
        let skip = cfg.skip;
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = ForwardModel::new(&vs.root(), cfg).unwrap();
        // In double precision the two orders of rounding cannot hide a real difference.
        vs.double();
        tch::no_grad(|| {
            for (name, mut v) in vs.variables() {
                let r = Tensor::rand(v.size(), (Kind::Double, Device::Cpu));
                if name.ends_with("running_var") {
                    v.copy_(&(r * 1.5 + 0.5));
                } else if name.ends_with("running_mean") {
                    v.copy_(&((r - 0.5) * 0.4));
                }
            }
        });
        let ranges = Tensor::rand([5, 1, 61, 61], (Kind::Double, Device::Cpu)) * 80.0 + 7.0;
        let holes = Tensor::rand([5, 1, 61, 61], (Kind::Double, Device::Cpu)).gt(0.3).to_kind(Kind::Double);
        let x = ranges * holes;
        let (a, b) = tch::no_grad(|| (m.forward_t(&x, false), m.forward_inference(&x)));
        assert_eq!(a.size(), b.size());
        let diff = f64::try_from((&a - &b).abs().max()).unwrap();
        let scale = f64::try_from(a.abs().max()).unwrap();
        println!("{skip:?}: max |difference| {diff:.2e} of max |logit| {scale:.2}");
        assert!(diff <= 1e-9 * scale.max(1.0), "{skip:?}: {diff} vs {scale}");
    }
}

#[test]
fn a_near_ground_channel_starts_from_a_model_without_it() {
    // The sidelobe pattern as a channel of its own: 8·5 more fusion weights, zero when started from a model
    // without it, which then predicts as that model does; the main-lobe channel stays the plain pattern.
    let plain = ModelConfig { skip: SkipBranch::Pattern, ..ModelConfig::fast() };
    let beam = model::BeamPattern {
        elevation_sidelobe_db: Some(-15.0),
        elevation_db_range: Some(60.0),
        near_ground_channel: true,
        ..Default::default()
    };
    let near = ModelConfig { beam, ..plain.clone() };
    assert_eq!(count(near.clone()), count(plain.clone()) + 40);
    tch::manual_seed(3);
    let src = nn::VarStore::new(Device::Cpu);
    let a = ForwardModel::new(&src.root(), plain).unwrap();
    let mut dst = nn::VarStore::new(Device::Cpu);
    let b = ForwardModel::new(&dst.root(), near).unwrap();
    model::copy_weights(&mut dst, &src).unwrap();
    let ranges = Tensor::rand([4, 1, 61, 61], (Kind::Float, Device::Cpu)) * 60.0 + 7.0;
    let (ya, yb) = tch::no_grad(|| (a.forward_inference(&ranges), b.forward_inference(&ranges)));
    let diff = f64::try_from((&ya - &yb).abs().max()).unwrap();
    assert!(diff < 1e-5, "{diff}");
    assert_eq!(f64::try_from((a.beam_gain(&ranges) - b.beam_gain(&ranges)).abs().max()).unwrap(), 0.0);
    // The other way round the weights do not fit, and the error names the variable.
    let mut back = nn::VarStore::new(Device::Cpu);
    let _c = ForwardModel::new(&back.root(), ModelConfig { skip: SkipBranch::Pattern, ..ModelConfig::fast() });
    let err = model::copy_weights(&mut back, &dst).unwrap_err();
    assert!(err.contains("fusion.0.weight"), "{err}");
}

#[test]
fn covisibility_loss_by_hand() {
    let n = 100;
    let mut target = vec![0f32; n];
    let mut occ = vec![0f32; n];
    target[50] = 0.8; // co-visible
    occ[50] = 1.0;
    target[51] = 0.5; // radar only, inside the ±4 window: supervised with its value
    target[80] = 0.6; // radar only, outside any window: neither R nor background
    occ[20] = 1.0; // lidar only: not background
    let t = Tensor::from_slice(&target).view([1, n as i64]);
    let o = Tensor::from_slice(&occ).view([1, n as i64]);
    // Predicting the target exactly on R and 0 elsewhere: zero loss, whatever negatives are drawn.
    let pred = &t
        * Tensor::from_slice(&(0..n).map(|k| if (46..=54).contains(&k) { 1f32 } else { 0.0 }).collect::<Vec<_>>())
            .view([1, n as i64]);
    let l = covisibility_loss(&pred, &t, &o, 1e-2, 4, 10.0).double_value(&[]);
    assert!(l.abs() < 1e-12, "{l}");
    // Predicting 1 everywhere: R (9 bins) has errors (1−r)², every sampled negative error 1.
    let ones = Tensor::ones([1, n as i64], (Kind::Float, Device::Cpu));
    let r_err: f64 = (46..=54).map(|k| (1.0 - target[k] as f64).powi(2)).sum();
    // No negatives: the mask is exactly R.
    let l = covisibility_loss(&ones, &t, &o, 1e-2, 4, 0.0).double_value(&[]);
    assert!((l - r_err / 9.0).abs() < 1e-6, "{l}");
    // A ratio above |B|/|C| keeps all of B: the 100 bins minus R (9), the lidar-only bin 20 and radar-only bin 80.
    let l = covisibility_loss(&ones, &t, &o, 1e-2, 4, 1000.0).double_value(&[]);
    assert!((l - (r_err + 89.0) / 98.0).abs() < 1e-6, "{l}");
    // The paper's 10×: |N| ≈ 10, so the loss lies between those two and near (r_err + 10)/19.
    tch::manual_seed(1);
    let l = covisibility_loss(&ones, &t, &o, 1e-2, 4, 10.0).double_value(&[]);
    assert!(l > r_err / 9.0 && l < (r_err + 89.0) / 98.0, "{l}");
    // No co-visible bin: no supervision, loss exactly 0, not NaN.
    let empty = covisibility_loss(&ones, &t, &Tensor::zeros_like(&o), 1e-2, 4, 10.0).double_value(&[]);
    assert_eq!(empty, 0.0);
    // The `covis-lidar` variant's background also holds the lidar-only bin 20: all of B is 90 bins.
    let l =
        model::covisibility_loss_with(model::Background::WithLidar, &ones, &t, &o, 1e-2, 4, 1000.0).double_value(&[]);
    assert!((l - (r_err + 90.0) / 99.0).abs() < 1e-6, "{l}");
    // The `covis-occupied` variant supervises every lidar bin: with no negatives the mask is R plus bin 20 (target 0).
    let l = model::covisibility_loss_with(model::Background::AllLidar, &ones, &t, &o, 1e-2, 4, 0.0).double_value(&[]);
    assert!((l - (r_err + 1.0) / 10.0).abs() < 1e-6, "{l}");
    // With all negatives it is the paper's B (89 bins) plus bin 20.
    let l =
        model::covisibility_loss_with(model::Background::AllLidar, &ones, &t, &o, 1e-2, 4, 1000.0).double_value(&[]);
    assert!((l - (r_err + 90.0) / 99.0).abs() < 1e-6, "{l}");
    // Predicting the target on R and 0 elsewhere is still exact.
    let l = model::covisibility_loss_with(model::Background::AllLidar, &pred, &t, &o, 1e-2, 4, 10.0).double_value(&[]);
    assert!(l.abs() < 1e-12, "{l}");
}

#[test]
fn model_files_round_trip_and_refuse_mismatches() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    let vs = nn::VarStore::new(Device::Cpu);
    let m = ForwardModel::new(&vs.root(), ModelConfig::fast()).unwrap();
    let sidecar = model::ModelSidecar {
        format: model::SIDECAR_FORMAT.into(),
        config: ModelConfig::fast(),
        normalization_scale: 0.5,
        patch: Default::default(),
        filter: Default::default(),
        loss: "covis".into(),
        mse_weight: 0.25,
        training_sequences: vec!["x".into()],
        epochs: 0,
        best_epoch: 0,
        final_train_loss: 0.0,
        best_val_loss: 0.0,
        parameters: model::parameter_count(&vs),
    };
    model::save(&vs, &path, &sidecar).unwrap();
    let x = Tensor::rand([2, 1, 61, 61], (Kind::Float, Device::Cpu)) * 50.0;
    let a = tch::no_grad(|| m.forward_t(&x, false));
    let loaded = model::load(&path, Device::Cpu).unwrap();
    let b = tch::no_grad(|| loaded.model.forward_t(&x, false));
    assert_eq!(f64::try_from((a - b).abs().max()).unwrap(), 0.0);
    assert_eq!(loaded.sidecar, sidecar);

    // A sidecar describing the paper model over fast weights.
    let side = model::sidecar_path(&path);
    let wrong = model::ModelSidecar { config: ModelConfig::paper(), ..sidecar.clone() };
    std::fs::write(&side, serde_json::to_string(&wrong).unwrap()).unwrap();
    let e = model::load(&path, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.safetensors") && e.contains("wrong shape") && e.contains("missing"), "{e}");
    // A beam-pattern model whose pixels are not the patches' pixels.
    let mut pattern = sidecar.clone();
    pattern.config.skip = SkipBranch::Pattern;
    pattern.config.beam.pixel_deg = 0.2;
    std::fs::write(&side, serde_json::to_string(&pattern).unwrap()).unwrap();
    let e = model::load(&path, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.json") && e.contains("0.2°") && e.contains("0.1°"), "{e}");
    // … whose beam axis is not where the patches put it; and patches lowered beyond their own field of view.
    pattern.config.beam.pixel_deg = 0.1;
    pattern.config.beam.centre_elevation_deg = -2.0;
    std::fs::write(&side, serde_json::to_string(&pattern).unwrap()).unwrap();
    let e = model::load(&path, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.json") && e.contains("centre row") && e.contains("-2°"), "{e}");
    let mut lowered = sidecar.clone();
    lowered.patch.elevation_deg = -5.0;
    std::fs::write(&side, serde_json::to_string(&lowered).unwrap()).unwrap();
    let e = model::load(&path, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.json") && e.contains("elevation -5°"), "{e}");
    std::fs::remove_file(&side).unwrap();
    let e = model::load(&path, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.json") && e.contains("sidecar"), "{e}");
    std::fs::write(&side, serde_json::to_string(&sidecar).unwrap()).unwrap();
    std::fs::write(&path, b"not safetensors").unwrap();
    let e = model::load(&path, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.safetensors") && e.contains("safetensors"), "{e}");
    let e = model::load(&dir.path().join("none.safetensors"), Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("missing"), "{e}");
}

/// A short simulated suburban teach drive and its ground-truth map: (folder, output, sequence, map, map folder).
fn teach_with_map(
    seed: u64,
) -> (tempfile::TempDir, drlisa::sim::SimOutput, drlisa::Sequence, drlisa::map::SubmapMap, std::path::PathBuf) {
    use drlisa::map::{MapConfig, PoseSource, build_map};
    use drlisa::progress::Silent;
    use drlisa::sim::{Route, SimConfig, simulate};
    let dir = tempfile::tempdir().unwrap();
    let mut sim = SimConfig { route: Route::Suburbs, seed, frames: 6, repeats: 0, ..SimConfig::default() };
    sim.lidar.columns = 512;
    sim.lidar.rate_hz = 5.0;
    sim.radar.bins = 2900;
    let out = simulate(&sim, dir.path(), &Silent).unwrap();
    let seq = drlisa::Sequence::open(&out.teach).unwrap();
    let map_dir = dir.path().join("map");
    let map = build_map(&seq, PoseSource::Gt, &MapConfig::default(), &map_dir, &Silent).unwrap();
    (dir, out, seq, map, map_dir)
}

#[test]
fn short_training_run_learns_on_simulated_data() {
    use drlisa::model::train::{TrainConfig, train};
    use drlisa::progress::Silent;
    let (dir, out, seq, _map, map_dir) = teach_with_map(21);
    let weights = dir.path().join("m.safetensors");
    let cfg = TrainConfig { epochs: 4, azimuth_stride: 8, batch: 32, ..TrainConfig::default() };
    let log = train(&[(out.teach.clone(), map_dir)], &weights, &cfg, &Silent).unwrap();
    let losses: Vec<f64> = log.epochs.iter().map(|e| e.train_loss).collect();
    println!("training losses {losses:?}, val {:?}", log.epochs.iter().map(|e| e.val_loss).collect::<Vec<_>>());
    assert_eq!(log.epochs.len(), 4);
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(losses[3] < losses[0], "training loss did not fall: {losses:?}");
    let loaded = model::load(&weights, Device::Cpu).unwrap();
    assert_eq!(loaded.sidecar.training_sequences, vec![seq.name.clone()]);
    assert!(drlisa::model::train::log_path(&weights).exists());
    assert!(!drlisa::model::train::last_path(&weights).exists(), "a finished run leaves no resume point");

    // Interrupted after 2 epochs, then resumed to 3: the log continues, epochs are not redone.
    let w2 = dir.path().join("r.safetensors");
    let map_dir = dir.path().join("map");
    let two = TrainConfig { epochs: 2, ..cfg.clone() };
    let interrupted = train(&[(out.teach.clone(), map_dir.clone())], &w2, &two, &Silent).unwrap();
    std::fs::copy(&w2, drlisa::model::train::last_path(&w2)).unwrap(); // as if stopped before cleaning up
    let three = TrainConfig { epochs: 3, resume: true, ..cfg };
    let resumed = train(&[(out.teach.clone(), map_dir)], &w2, &three, &Silent).unwrap();
    assert_eq!(resumed.epochs.iter().map(|e| e.epoch).collect::<Vec<_>>(), vec![1, 2, 3]);
    assert_eq!(resumed.epochs[0].train_loss, interrupted.epochs[0].train_loss, "finished epochs are kept, not redone");
    assert!(resumed.epochs[2].train_loss.is_finite());

    // Fine-tuning from the 4-epoch model: its first epoch starts where that model is, below a fresh first epoch.
    let w3 = dir.path().join("f.safetensors");
    let map_dir = dir.path().join("map");
    let fine = TrainConfig { epochs: 1, resume: false, init: Some(weights.clone()), ..three };
    let tuned = train(&[(out.teach.clone(), map_dir.clone())], &w3, &fine, &Silent).unwrap();
    assert!(tuned.epochs[0].train_loss < losses[0], "{} vs a fresh start's {}", tuned.epochs[0].train_loss, losses[0]);
    // A fine-tune keeps its starting model's normalization where its own data's differs (every 5th azimuth
    // instead of every 8th), and records it in the sidecar.
    let w4 = dir.path().join("f5.safetensors");
    let pairs = [(out.teach.clone(), map_dir.clone())];
    let kept = train(&pairs, &w4, &TrainConfig { azimuth_stride: 5, ..fine.clone() }, &Silent).unwrap();
    let w6 = dir.path().join("fresh5.safetensors");
    let fresh = train(&pairs, &w6, &TrainConfig { azimuth_stride: 5, init: None, ..fine.clone() }, &Silent).unwrap();
    assert_ne!(fresh.normalization_scale, log.normalization_scale, "the check needs data of another scale");
    assert_eq!(kept.normalization_scale, log.normalization_scale);
    assert_eq!(model::load(&w4, Device::Cpu).unwrap().sidecar.normalization_scale, log.normalization_scale);
    // A resumed run must have the same settings: another loss is refused, naming the log.
    std::fs::copy(&w4, drlisa::model::train::last_path(&w4)).unwrap();
    let other_loss = TrainConfig {
        epochs: 2,
        resume: true,
        loss: drlisa::model::train::LossKind::Mse,
        azimuth_stride: 5,
        ..fine.clone()
    };
    let e = train(&pairs, &w4, &other_loss, &Silent).err().unwrap().to_string();
    assert!(e.contains("f5.log.json") && e.contains("other settings"), "{e}");
    // Patches of another pixel spacing: the same weights start them, the sidecar records the spacing the
    // localizer must render; a spacing out of range is refused.
    let wide = TrainConfig { patch_deg: 0.2, ..fine.clone() };
    let w6 = dir.path().join("w.safetensors");
    train(&[(out.teach.clone(), map_dir.clone())], &w6, &wide, &Silent).unwrap();
    assert_eq!(model::load(&w6, Device::Cpu).unwrap().sidecar.patch.resolution_deg, 0.2);
    let e =
        train(&[(out.teach.clone(), map_dir.clone())], &w6, &TrainConfig { patch_deg: 0.0, ..wide.clone() }, &Silent)
            .err()
            .unwrap()
            .to_string();
    assert!(e.contains("pixel spacing"), "{e}");
    // Lowered patches (rows +2° … −10°): recorded for the localizer; beyond half the field of view refused.
    let low = TrainConfig { patch_elevation_deg: -4.0, ..wide };
    let w7 = dir.path().join("low.safetensors");
    train(&[(out.teach.clone(), map_dir.clone())], &w7, &low, &Silent).unwrap();
    let loaded = model::load(&w7, Device::Cpu).unwrap();
    assert_eq!((loaded.sidecar.patch.elevation_deg, loaded.sidecar.patch.resolution_deg), (-4.0, 0.2));
    assert_eq!(loaded.sidecar.config.beam.centre_elevation_deg, -4.0);
    let too_low = TrainConfig { patch_elevation_deg: -7.0, ..low };
    let e = train(&[(out.teach.clone(), map_dir.clone())], &w7, &too_low, &Silent).err().unwrap().to_string();
    assert!(e.contains("elevation -7°"), "{e}");
    // The beam's skip branch has the binary one's weights: the binary model starts it.
    let beam = TrainConfig { skip: drlisa::model::SkipBranch::Beam, ..fine.clone() };
    let w4 = dir.path().join("b.safetensors");
    let tuned = train(&[(out.teach.clone(), map_dir.clone())], &w4, &beam, &Silent).unwrap();
    assert!(tuned.epochs[0].train_loss.is_finite());
    assert_eq!(model::load(&w4, Device::Cpu).unwrap().sidecar.config.skip, drlisa::model::SkipBranch::Beam);
    // A model of another architecture cannot start it: the error names the file.
    let other = TrainConfig { skip: drlisa::model::SkipBranch::Gaussian, ..fine };
    let e = train(&[(out.teach.clone(), map_dir)], &w3, &other, &Silent).err().unwrap().to_string();
    assert!(e.contains("m.safetensors") && e.contains("cannot start"), "{e}");
}

#[test]
fn shipped_models_beat_the_baselines_on_an_unseen_world() {
    use drlisa::lab::basin::{BasinConfig, BasinReport, cost_basins};
    use drlisa::progress::Silent;
    // A world none of the training seeds (101–104) made.
    let (_dir, _, seq, map, map_dir) = teach_with_map(77);
    let mut maps = drlisa::localize::MapContext::open(&map_dir).unwrap();
    // The default (beam pattern skip branch) and the out-of-plane model, trained on the unfiltered power on
    // lowered patches of 0.2° pixels (scored here on the unfiltered waveform, as its sidecar says).
    for name in [model::SHIPPED_MODEL, model::OUT_OF_PLANE_MODEL] {
        let weights =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("assets/models/{name}.safetensors"));
        let loaded = model::load(&weights, Device::Cpu).unwrap();
        let report = drlisa::lab::quality::evaluate(&loaded, &seq, &map, &map_dir, 4, &Silent).unwrap();
        println!("{name}\n{report}");
        assert!(report.model.masked_mse < report.zero.masked_mse, "{name}: {report}");
        assert!(report.model.masked_mse < report.occupancy.masked_mse, "{name}: {report}");
        // Loose: the waveforms follow the measurement (the occupancy's correlation is reported beside it).
        assert!(report.model.correlation > 0.2, "{name}: {report}");
        // The mean levels per range band: every band has bins, and the radar returns something in each.
        assert_eq!(report.bands.len(), drlisa::lab::quality::BANDS_M.len());
        for b in &report.bands {
            assert!(b.target > 0.0 && b.target.is_finite() && b.model > 0.0 && b.model.is_finite(), "{report}");
        }

        // Cost basins on the same unseen frames (coarse here: 5 samples a sweep, every 8th azimuth; `drlisa
        // basin` runs the full check): the minimum lies within one sample of the truth for the planar DoFs.
        let cfg = drlisa::localize::LocalizeConfig { azimuth_stride: 8, ..drlisa::localize::LocalizeConfig::paper() };
        let basin = BasinConfig { steps: 5, tolerance_m: 0.5, tolerance_deg: 1.0, ..BasinConfig::default() };
        let r = cost_basins(&seq, &mut maps, &loaded, name, &[1, 3, 5], &cfg, &basin, &Silent).unwrap();
        print!("{}", BasinReport::table(std::slice::from_ref(&r)));
        assert_eq!(r.frames.len(), 3);
        // The models of the planar stage (filtered); the unfiltered one solves only z, roll and pitch.
        if loaded.sidecar.filter.enabled {
            for axis in [0, 1, 5] {
                assert!(r.within[axis] >= 0.6, "{name}, axis {axis}: {:?}", r.frames);
            }
        }
        // The sweeps' curves: each minimum is where the report puts it, and the prediction at the truth (the
        // centre sample) has not moved from itself, while a move of a metre moves it.
        let offs = drlisa::localize::slices::offsets(1.0, 5);
        for f in &r.frames {
            assert_eq!((f.costs.len(), f.sensitivity.len()), (6, 6));
            for j in 0..6 {
                let (c, s) = (&f.costs[j], &f.sensitivity[j]);
                let min = c.iter().cloned().fold(f64::INFINITY, f64::min);
                let at = c.iter().position(|&v| v == min).unwrap();
                let half = if j >= 3 {
                    2f64.to_radians()
                } else if j == 2 {
                    0.5
                } else {
                    1.0
                };
                assert!((offs[at] * half - f.argmin[j]).abs() < 1e-9, "{name}, frame {}, axis {j}: {c:?}", f.frame);
                assert_eq!(s[2], 0.0, "{name}, frame {}, axis {j}", f.frame);
                assert!(s.iter().all(|v| v.is_finite() && *v >= 0.0));
            }
            assert!(f.sensitivity[0][0] > 0.0 && f.sensitivity[1][4] > 0.0, "{name}: {:?}", f.sensitivity);
        }
        // The scale-free cost's minima were taken on the same sweeps.
        let c = r.correlation().expect("the models' sweeps compute them");
        assert_eq!((c.frames.len(), c.model.as_str()), (3, format!("{name} (correlation)").as_str()));
        assert!(c.within.iter().all(|w| (0.0..=1.0).contains(w)));
    }
}

#[test]
fn the_simulator_as_forward_model_has_its_minimum_at_the_truth() {
    use drlisa::lab::basin::{BasinConfig, BasinReport, oracle_basins};
    use drlisa::progress::Silent;
    use drlisa::sim::{Route, SimConfig, oracle::Oracle, simulate};
    // A radar-only drive: the oracle needs no map, the model only for its preprocessing.
    let dir = tempfile::tempdir().unwrap();
    let mut sim = SimConfig { route: Route::Suburbs, seed: 78, frames: 3, repeats: 0, ..SimConfig::default() };
    sim.radar.bins = 2900;
    sim.lidar.rate_hz = 1.0;
    sim.lidar.columns = 64;
    let out = simulate(&sim, dir.path(), &Silent).unwrap();
    let seq = drlisa::Sequence::open(&out.teach).unwrap();
    let oracle = Oracle::open(&out.teach).unwrap();
    let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("assets/models/{}.safetensors", model::SHIPPED_MODEL));
    let loaded = model::load(&weights, Device::Cpu).unwrap();
    let cfg = drlisa::localize::LocalizeConfig { azimuth_stride: 8, ..drlisa::localize::LocalizeConfig::paper() };
    // 5 samples a sweep (±1, ±0.5 m; ±0.5, ±0.25 m in z; ±2, ±1°): the minimum must be the centre itself.
    let basin = BasinConfig { steps: 5, tolerance_m: 0.01, tolerance_deg: 0.01, oracle_draws: 4, ..Default::default() };
    let r = oracle_basins(&seq, &oracle, None, &loaded, &[1, 2], &cfg, &basin, &Silent).unwrap();
    print!("{}", BasinReport::table(std::slice::from_ref(&r)));
    assert_eq!(r.within, [1.0; 6], "{:?}", r.frames);
    // Its sweeps' curves are kept (the centre sample the lowest of each), without a model's sensitivity.
    for f in &r.frames {
        assert_eq!(f.costs.len(), 6);
        assert!(f.costs.iter().all(|c| c.len() == 5 && c.iter().all(|&v| v >= c[2])), "{:?}", f.costs);
        assert!(f.sensitivity.is_empty());
    }
    // Without the Cen filter the recorded scan and the draws are the cropped raw power: every bin costs, so
    // J_radar at the truth is far above the filtered one's (speckle in every bin), and the minimum stays put.
    let raw = BasinConfig { oracle_no_filter: true, ..basin };
    let u = oracle_basins(&seq, &oracle, None, &loaded, &[1], &cfg, &raw, &Silent).unwrap();
    print!("{}", BasinReport::table(std::slice::from_ref(&u)));
    assert!(u.model.ends_with(", no filter"), "{}", u.model);
    assert_eq!(u.within, [1.0; 6], "{:?}", u.frames);
    let (at_truth, filtered) = (u.frames[0].costs[0][2], r.frames[0].costs[0][2]);
    assert!(at_truth > 10.0 * filtered, "J(truth) {at_truth} unfiltered, {filtered} filtered");

    // With two materials the oracle is another world and knows it (the basins skip the byte check for it).
    let two = Oracle::open(&out.teach).unwrap().with_two_materials();
    assert_ne!(two.scan(1, &[0.0; 6]).power, seq.radar_scan(1).unwrap().power);
    assert!(oracle.materials_recorded() && !two.materials_recorded());
    // The lidar's bins need the map to render the patch at.
    let lidar = BasinConfig { oracle_bins: drlisa::lab::basin::OracleBins::Lidar, ..basin };
    let err = oracle_basins(&seq, &oracle, None, &loaded, &[1], &cfg, &lidar, &Silent).unwrap_err();
    assert!(err.to_string().contains("map"), "{err}");

    // The radar in another world: a wall 20 m ahead of the radar's pose when it fires its first azimuth (40 m
    // wide, 20 m tall) is where that azimuth, which looks ahead, ranges it (up to the Doppler shift, β·v ≈ 0.5 m
    // at 10 m/s), and behind the radar there is nothing.
    let t_first = seq.radar_scan(1).unwrap().timestamps_us[0];
    let t_wr = seq.radar_poses.as_ref().unwrap().pose_at(t_first).unwrap();
    let p = |y: f32, z: f32| glam::Vec3::new(20.0, y, z);
    let wall = drlisa::mesh::TriangleMesh {
        vertices: vec![p(-20.0, -10.0), p(20.0, -10.0), p(20.0, 10.0), p(-20.0, 10.0)],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    let png = oracle.on_mesh(&wall, &t_wr).draws(1, &[0.0; 6], 1, false).remove(0);
    let row = |i: usize| &png.power[i * png.bins..(i + 1) * png.bins];
    let peak = (200..png.bins).max_by_key(|&b| row(0)[b]).unwrap();
    let range = peak as f64 * 0.04381 - 0.31;
    assert!((range - 20.0).abs() < 1.0, "the wall's return at {range:.2} m");
    let behind = row(200)[200..].iter().max().copied().unwrap();
    assert!(row(0)[peak] > behind + 40, "ahead {} behind {behind}", row(0)[peak]);

    // Fresh sub-rays as well as fresh speckle: other samples of the same scene, as like the recorded scan as the
    // draws on its own sub-rays (raw bytes, dominated by speckle: r ≈ 0.31 either way when written).
    let recorded: Vec<f64> = seq.radar_scan(1).unwrap().power.iter().map(|&b| b as f64).collect();
    let mean = |draws: Vec<drlisa::dataset::RadarPng>| {
        let n = draws.len() as f64;
        let mut m = vec![0.0; recorded.len()];
        for d in &draws {
            m.iter_mut().zip(&d.power).for_each(|(m, &b)| *m += b as f64 / n);
        }
        m
    };
    let shared = correlation(&mean(oracle.draws(1, &[0.0; 6], 4)), &recorded);
    let resampled_draws = oracle.draws_resampled(1, &[0.0; 6], 4);
    assert_ne!(resampled_draws[0].power, resampled_draws[1].power);
    assert_ne!(resampled_draws[0].power, oracle.draws(1, &[0.0; 6], 1)[0].power);
    let resampled = correlation(&mean(resampled_draws), &recorded);
    println!("recorded scan vs mean of 4 draws: shared sub-rays r = {shared:.4}, resampled r = {resampled:.4}");
    assert!(resampled > 0.9 * shared && shared > 0.2, "{shared} {resampled}");
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}
