//! `drlisa bench`: timings of the pipeline's stages on a fixed simulated sequence. Every figure comes with a
//! baseline measured in the same run (these machines are noisy) and the ratio between them.

use crate::dataset::Sequence;
use crate::localize::slices::AXIS_NAMES;
use crate::map::{MapConfig, PoseSource, build_map};
use crate::mesh::Tracer;
use crate::patch::{PatchConfig, PatchMethod, PatchRenderer};
use crate::progress::{Progress, Silent};
use crate::radar::{FilterConfig, PolarScan, correct_ranges, filter, preprocess};
use crate::se3;
use crate::sim::{Route, SimConfig, simulate};
use serde::Serialize;
use std::time::Instant;

/// One measured quantity against its baseline.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    pub what: String,
    pub unit: String,
    pub value: f64,
    pub baseline_name: String,
    pub baseline: f64,
    /// `baseline / value` for times (higher is better), `value / baseline` for rates.
    pub speedup: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub device: String,
    pub threads: usize,
    pub comparisons: Vec<Comparison>,
    pub bvh_build_s_median: f64,
    pub bvh_memory_mb_median: f64,
    pub submap_triangles_median: usize,
    /// Patch pixels per second, rasterized and traced one ray at a time (all threads).
    pub rays_per_s: f64,
    pub rays_per_s_by_rays: f64,
    /// A 2048² float matmul on the model's device, the yardstick for the model's GFLOP/s.
    pub matmul_gflops: f64,
    pub inference: Vec<ModelTiming>,
    /// Localizing frames of a simulated repeat drive: the paper-faithful configuration (all 400 azimuths, the
    /// reference's IMFIL budget and scales) and the fast configuration, same model, same frames.
    /// None when the section was skipped (`--no-localization`).
    pub faithful: Option<LocalizationTiming>,
    pub fast: Option<LocalizationTiming>,
    /// `faithful.frame_median_s / fast.frame_median_s`.
    pub fast_speedup: Option<f64>,
    /// The fast configuration with the terrain prior and no out-of-plane solve (an extension of the paper: z,
    /// roll, pitch from the map's ground), same frames.
    pub terrain: Option<LocalizationTiming>,
    /// The forward model the localization section ran with (`--model`; the shipped one by default).
    pub localization_model: Option<String>,
    /// The worlds the localization section ran on (`--worlds N`), each configuration's RMSE on each; the three
    /// entries above pool their frames.
    pub worlds: Vec<WorldAccuracy>,
    pub peak_memory_mb: f64,
}

/// RMSE of each configuration on one world's frames (radar frame: x, y, z m; roll, pitch, yaw °).
#[derive(Clone, Debug, Serialize)]
pub struct WorldAccuracy {
    /// The simulated repeat drive, e.g. `sim-suburbs-s7-repeat1`.
    pub name: String,
    pub frames: usize,
    pub faithful_rmse: [f64; 6],
    pub fast_rmse: [f64; 6],
    pub terrain_rmse: [f64; 6],
}

/// The worlds `drlisa bench --worlds N` localizes in: the first is the bench's own sequence (suburbs, seed 7);
/// the others cycle through the routes with the next seeds, so a bigger comparison is not one kind of drive.
pub fn bench_world(k: usize) -> (Route, u64) {
    const ROUTES: [Route; 4] = [Route::Suburbs, Route::Industrial, Route::Regional, Route::Farm];
    (ROUTES[k % 4], 7 + k as u64)
}

/// Per-frame localization timings of one configuration.
#[derive(Clone, Debug, Serialize)]
pub struct LocalizationTiming {
    pub name: String,
    pub azimuth_stride: usize,
    /// The coarse first stage, if any.
    pub coarse: Option<crate::localize::CoarseStage>,
    /// The planar warp, if any.
    pub planar_warp: Option<crate::localize::PlanarWarpStage>,
    /// How patches were computed.
    pub patch_method: PatchMethod,
    pub budget: usize,
    pub frames: usize,
    pub frame_median_s: f64,
    pub frame_p90_s: f64,
    /// Model evaluations per frame, mean.
    pub evaluations_mean: f64,
    /// Evaluations on a warped prediction per frame, mean.
    pub warped_evaluations_mean: f64,
    /// Means per frame, s.
    pub render_s: f64,
    pub inference_s: f64,
    pub residual_s: f64,
    pub optimizer_s: f64,
    /// RMS of the radar-frame errors (x, y, z m; roll, pitch, yaw °) over the frames run.
    pub rmse: [f64; 6],
}

/// One scan of forward-model inference.
#[derive(Clone, Debug, Serialize)]
pub struct ModelTiming {
    pub preset: String,
    /// One scan with `ForwardModel::forward_inference` (what localization uses).
    pub scan_s: f64,
    pub gflops: f64,
    pub fraction_of_matmul: f64,
    /// The same scan through the training graph (`forward_t`, unfolded BatchNorm, libtorch pooling): the baseline.
    pub plain_scan_s: f64,
    /// Training: AdamW steps on the co-visibility loss at batch 64, samples per second, and the GFLOP/s that is
    /// (≈3× the forward FLOPs per sample) as a fraction of the matmul's.
    pub train_samples_per_s: f64,
    pub train_fraction_of_matmul: f64,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "drlisa bench on {} ({} threads)", self.device, self.threads)?;
        writeln!(
            f,
            "{:<44} {:>12} {:>30} {:>12} {:>9}",
            "measurement", "value", "baseline (same run)", "baseline", "ratio"
        )?;
        for c in &self.comparisons {
            writeln!(
                f,
                "{:<44} {:>9.3} {:<2} {:>30} {:>9.3} {:<2} {:>8.2}×",
                c.what, c.value, c.unit, c.baseline_name, c.baseline, c.unit, c.speedup
            )?;
        }
        writeln!(
            f,
            "submaps: median {} triangles, BVH build {:.3} s, BVH memory {:.1} MB",
            self.submap_triangles_median, self.bvh_build_s_median, self.bvh_memory_mb_median
        )?;
        writeln!(
            f,
            "patch pixels: {:.2} M/s rasterized, {:.2} M/s traced one ray at a time (all threads)",
            self.rays_per_s / 1e6,
            self.rays_per_s_by_rays / 1e6
        )?;
        for m in &self.inference {
            writeln!(
                f,
                "model `{}`: one scan (400 patches) in {:.3} s ({:.2}× the training graph's {:.3} s), {:.1} GFLOP/s = {:.2} \
                 of a 2048² matmul ({:.1} GFLOP/s, same run); training {:.0} samples/s at batch 64 = {:.2} of the matmul",
                m.preset,
                m.scan_s,
                m.plain_scan_s / m.scan_s,
                m.plain_scan_s,
                m.gflops,
                m.fraction_of_matmul,
                self.matmul_gflops,
                m.train_samples_per_s,
                m.train_fraction_of_matmul
            )?;
        }
        let (Some(faithful), Some(fast), Some(speedup)) = (&self.faithful, &self.fast, self.fast_speedup) else {
            return write!(f, "localization: skipped\npeak memory {:.0} MB", self.peak_memory_mb);
        };
        writeln!(
            f,
            "localization (model {}, frames of a simulated repeat drive; errors vs ground truth):",
            self.localization_model.as_deref().unwrap_or("?")
        )?;
        for l in [Some(faithful), Some(fast), self.terrain.as_ref()].into_iter().flatten() {
            let coarse = l.coarse.map_or(String::new(), |c| {
                format!(
                    ", after IMFIL scales ≤ {} at azimuth stride {} (≤ {} evaluations)",
                    c.last_scale, c.azimuth_stride, c.budget
                )
            });
            let coarse = match l.planar_warp {
                Some(w) if w.out_of_plane_budget == 0 => format!(
                    "{coarse}, planar warp (x, y, yaw: {:.0} warped evaluations; z, roll, pitch kept from the prior)",
                    l.warped_evaluations_mean
                ),
                Some(w) => format!(
                    "{coarse}, planar warp (x, y, yaw: {:.0} warped evaluations; z, roll, pitch at azimuth stride {}, \
                     ≤ {} evaluations from scale {})",
                    l.warped_evaluations_mean, w.out_of_plane_stride, w.out_of_plane_budget, w.out_of_plane_scale_start
                ),
                None => coarse,
            };
            writeln!(
                f,
                "  {:<9} {:?} patches, azimuth stride {}{coarse}, budget {}: {} frames, median {:.2} s, p90 {:.2} s, \
                 {:.1} evaluations; per frame render {:.2} s, inference {:.2} s, residual {:.3} s, optimizer {:.3} s; \
                 RMSE x {:.3} y {:.3} z {:.3} m, roll {:.3} pitch {:.3} yaw {:.3}°",
                l.name,
                l.patch_method,
                l.azimuth_stride,
                l.budget,
                l.frames,
                l.frame_median_s,
                l.frame_p90_s,
                l.evaluations_mean,
                l.render_s,
                l.inference_s,
                l.residual_s,
                l.optimizer_s,
                l.rmse[0],
                l.rmse[1],
                l.rmse[2],
                l.rmse[3],
                l.rmse[4],
                l.rmse[5]
            )?;
        }
        let ratios = |a: &[f64; 6], b: &[f64; 6]| {
            let r: Vec<String> =
                AXIS_NAMES.iter().zip(a.iter().zip(b)).map(|(n, (a, b))| format!("{n} {:.2}", a / b)).collect();
            r.join(", ")
        };
        let ratio = |l: &LocalizationTiming| ratios(&l.rmse, &faithful.rmse);
        if self.worlds.len() > 1 {
            let rmse =
                |r: &[f64; 6]| format!("{:.3} {:.3} {:.3} m, {:.3} {:.3} {:.3}°", r[0], r[1], r[2], r[3], r[4], r[5]);
            writeln!(f, "  per world (RMSE x y z, roll pitch yaw; the lines above pool these frames):")?;
            for w in &self.worlds {
                writeln!(
                    f,
                    "    {} ({} frames): faithful {}; fast {} (ratios {}); terrain {}",
                    w.name,
                    w.frames,
                    rmse(&w.faithful_rmse),
                    rmse(&w.fast_rmse),
                    ratios(&w.fast_rmse, &w.faithful_rmse),
                    rmse(&w.terrain_rmse)
                )?;
            }
        }
        writeln!(f, "  RMSE fast / faithful (same frames): {}", ratio(fast))?;
        writeln!(f, "  fast is {:.2}× faster than faithful (same run, same frames)", speedup)?;
        if let Some(t) = &self.terrain {
            writeln!(f, "  RMSE terrain / faithful (same frames): {}", ratio(t))?;
            writeln!(
                f,
                "  terrain is {:.2}× faster than faithful (same run, same frames; an extension: z, roll, pitch from \
                 the map's ground)",
                faithful.frame_median_s / t.frame_median_s
            )?;
        }
        for l in [Some(fast), self.terrain.as_ref()].into_iter().flatten() {
            writeln!(f, "  {}", target_check(l, faithful))?;
        }
        write!(f, "peak memory {:.0} MB", self.peak_memory_mb)
    }
}

/// SPEC §11's speed target with the accuracy condition of issue #9: median frame ≤ 2.3 s, ≥ 10× faster than the
/// faithful configuration, every RMSE within 10 % of the faithful one's on the same frames. Says which part fails.
pub fn target_check(l: &LocalizationTiming, faithful: &LocalizationTiming) -> String {
    // NaN (no frames, or no ground truth) counts as a miss.
    let exceeds = |a: f64, limit: f64| a.is_nan() || a > limit;
    let mut misses = Vec::new();
    if exceeds(l.frame_median_s, 2.3) {
        misses.push(format!("median {:.2} s > 2.3 s", l.frame_median_s));
    }
    let speedup = faithful.frame_median_s / l.frame_median_s;
    if speedup.is_nan() || speedup < 10.0 {
        misses.push(format!("{speedup:.1}× < 10×"));
    }
    for (n, (a, b)) in AXIS_NAMES.iter().zip(l.rmse.iter().zip(&faithful.rmse)) {
        if exceeds(*a, 1.1 * b) {
            misses.push(format!("{n} RMSE {:.2}× faithful's", a / b));
        }
    }
    let what = "target (median ≤ 2.3 s, ≥ 10× faithful, every RMSE ≤ 1.1× faithful's)";
    if misses.is_empty() {
        format!("{}: {what} met", l.name)
    } else {
        format!("{}: {what} missed: {}", l.name, misses.join(", "))
    }
}

/// Median wall time of `runs` calls.
/// A scratch folder `<temp>/<prefix>-<pid>` for one bench run, empty; first the folders of earlier runs whose
/// process has ended are removed (a bench killed mid-run cannot clean up after itself).
pub fn scratch_dir(prefix: &str) -> std::path::PathBuf {
    let tmp = std::env::temp_dir();
    let me = std::process::id();
    #[cfg(target_os = "linux")]
    if let Ok(entries) = std::fs::read_dir(&tmp) {
        let start = format!("{prefix}-");
        for e in entries.flatten() {
            let name = e.file_name();
            let pid = name.to_str().and_then(|n| n.strip_prefix(&start)).and_then(|p| p.parse::<u32>().ok());
            if let Some(pid) = pid
                && pid != me
                && !std::path::Path::new(&format!("/proc/{pid}")).exists()
            {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    let dir = tmp.join(format!("{prefix}-{me}"));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn time_median(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn median<T: Copy + PartialOrd>(mut v: Vec<T>) -> T {
    v.sort_by(|a, b| a.partial_cmp(b).expect("comparable"));
    v[v.len() / 2]
}

/// Peak resident memory of this process, MB (Linux `VmHWM`; 0 elsewhere).
pub fn peak_memory_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Runs every benchmark in a temporary folder. `worlds` is how many simulated worlds the localization section
/// runs in ([`bench_world`]; 0 skips the section, which is most of the run time: ≈ 5 min a world here);
/// `model` the forward model it localizes with (None: the shipped one).
pub fn run(
    progress: &dyn Progress,
    worlds: usize,
    model: Option<&std::path::Path>,
) -> Result<BenchReport, Box<dyn std::error::Error + Send + Sync>> {
    // The localization section's model is loaded now, so that a bad `--model` fails before minutes of benchmarks.
    let localization_model = match (worlds, model) {
        (0, _) => None,
        (_, Some(path)) => Some(path.to_path_buf()),
        (_, None) => Some(crate::model::shipped_model()?),
    };
    let loaded = localization_model.as_ref().map(|w| crate::model::load(w, crate::runtime::device())).transpose()?;
    let dir = scratch_dir("drlisa-bench");
    let mut cfg = SimConfig { route: Route::Suburbs, seed: 7, frames: 12, repeats: 1, ..SimConfig::default() };
    cfg.lidar.columns = 512;
    cfg.lidar.rate_hz = 5.0;
    let mut comparisons = Vec::new();

    // Simulation throughput, all threads against one.
    progress.update("simulation", 0, 5);
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut failed = None;
    let t_par = time_median(1, || failed = simulate(&cfg, &dir.join("par"), &Silent).err().or(failed.take()));
    let t_one =
        one.install(|| time_median(1, || failed = simulate(&cfg, &dir.join("one"), &Silent).err().or(failed.take())));
    if let Some(e) = failed {
        return Err(format!("the bench's simulated drive: {e}").into());
    }
    let frames = cfg.frames as f64 + (cfg.frames as f64 * 0.25 * cfg.lidar.rate_hz).floor();
    comparisons.push(Comparison {
        what: "simulation: radar + lidar scans per second".into(),
        unit: "/s".into(),
        value: frames / t_par,
        baseline_name: "same, 1 thread".into(),
        baseline: frames / t_one,
        speedup: t_one / t_par,
    });

    // The radar alone: one scan of the repeat drive rendered with the range-spread beam against the jittered one.
    let repeat = dir.join("par").join(format!("{}-repeat1", cfg.prefix()));
    let jittered = crate::sim::oracle::Oracle::open(&repeat)?;
    let spread =
        crate::sim::oracle::Oracle::open(&repeat)?.with_beam_quadrature(crate::sim::radar::BeamQuadrature::RangeSpread);
    let zero: crate::se3::Vec6 = [0.0; 6];
    let t_jittered = time_median(3, || {
        std::hint::black_box(jittered.render(cfg.frames / 2, &zero));
    });
    let t_spread = time_median(3, || {
        std::hint::black_box(spread.render(cfg.frames / 2, &zero));
    });
    comparisons.push(Comparison {
        what: "simulated radar scan, range-spread beam".into(),
        unit: "s".into(),
        value: t_spread,
        baseline_name: "jittered".into(),
        baseline: t_jittered,
        speedup: t_jittered / t_spread,
    });

    // Submaps: BVH build and memory.
    progress.update("submaps", 1, 5);
    let teach = dir.join("par").join(format!("{}-teach", cfg.prefix()));
    let seq = Sequence::open(&teach)?;
    let map = build_map(&seq, PoseSource::Gt, &MapConfig::default(), &dir.join("map"), &Silent)?;
    let meshes: Vec<_> =
        (0..map.vertices.len()).map(|k| map.load_mesh(&dir.join("map"), k)).collect::<Result<_, _>>()?;
    let tracers: Vec<Tracer> = meshes.iter().map(Tracer::new).collect();
    let bvh_build_s_median = median(tracers.iter().map(|t| t.build_time.as_secs_f64()).collect());
    let bvh_memory_mb_median = median(tracers.iter().map(|t| t.memory_bytes() as f64 / 1e6).collect());
    let submap_triangles_median = median(meshes.iter().map(|m| m.triangles.len()).collect());

    // One full scan of patches (400 × 61 × 61 rays) on a real submap, parallel vs one ray at a time on one thread.
    progress.update("patch rendering", 2, 5);
    let k = map.vertices.len() / 2;
    let radar_row = seq.radar_poses.as_ref().ok_or("bench sequence has no radar poses")?.rows[cfg.frames / 2];
    let t_rm = se3::inverse(&radar_row.pose()) * map.vertices[k].pose();
    let poses = vec![t_rm; 400];
    let azimuths: Vec<f64> = (0..400).map(|i| i as f64 / 400.0 * std::f64::consts::TAU).collect();
    let renderer = PatchRenderer::new(&tracers[k], PatchConfig::default());
    let by_rays = PatchRenderer::new(&tracers[k], PatchConfig::default()).with_method(PatchMethod::RayByRay);
    let t_scan = time_median(9, || {
        std::hint::black_box(renderer.render_scan(&poses, &azimuths));
    });
    let t_rays = time_median(5, || {
        std::hint::black_box(by_rays.render_scan(&poses, &azimuths));
    });
    let t_serial = one.install(|| {
        time_median(2, || {
            for (p, a) in poses.iter().zip(&azimuths) {
                std::hint::black_box(by_rays.render(p, *a));
            }
        })
    });
    let rays = 400.0 * PatchConfig::default().pixels() as f64;
    for (baseline_name, baseline) in
        [("one ray at a time, all threads", t_rays), ("one ray at a time, 1 thread", t_serial)]
    {
        comparisons.push(Comparison {
            what: "patches: one scan (400 × 61 × 61), rasterized".into(),
            unit: "s".into(),
            value: t_scan,
            baseline_name: baseline_name.into(),
            baseline,
            speedup: baseline / t_scan,
        });
    }

    // Preprocessing a full-width scan (400 × 6848): corrections + filter, against a direct textbook convolution.
    progress.update("preprocessing", 3, 5);
    comparisons.push(preprocessing(&azimuths, &one));
    // Radar odometry of the repeat drive, per scan, all threads against one.
    comparisons.push(odometry_per_scan(&Sequence::open(&repeat)?, &one)?);
    // Forward-model inference on one scan (400 patches) for both presets, against a large matmul's GFLOP/s.
    progress.update("model inference", 4, 5);
    let (matmul_gflops, inference) = model_inference()?;
    // The planar warp on a frame of the repeat drive, against a model evaluation of the same scan.
    comparisons.extend(planar_warp(&Sequence::open(&repeat)?, &dir.join("map"), cfg.frames / 2, loaded.as_ref())?);

    // Localization: the same frames of each world's repeat drive in every configuration, started at ground truth.
    let localization = match &loaded {
        Some(loaded) => Some(localization(loaded, worlds, &cfg, &dir, progress)?),
        None => None,
    };
    let (faithful, fast, terrain, accuracy) = match localization {
        Some((a, b, c, w)) => (Some(a), Some(b), Some(c), w),
        None => (None, None, None, Vec::new()),
    };
    progress.update("done", 5, 5);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(BenchReport {
        device: crate::runtime::describe(),
        threads: rayon::current_num_threads(),
        comparisons,
        bvh_build_s_median,
        bvh_memory_mb_median,
        submap_triangles_median,
        rays_per_s: rays / t_scan,
        rays_per_s_by_rays: rays / t_rays,
        matmul_gflops,
        inference,
        fast_speedup: match (&faithful, &fast) {
            (Some(a), Some(b)) => Some(a.frame_median_s / b.frame_median_s),
            _ => None,
        },
        faithful,
        fast,
        terrain,
        localization_model: localization_model.map(|w| w.display().to_string()),
        worlds: accuracy,
        peak_memory_mb: peak_memory_mb(),
    })
}

/// Range/Doppler correction and the filter of a full-width scan (400 × 6848, noise), against a direct textbook
/// convolution on one thread (`one`).
/// The radar odometry's median time a scan over a drive (the first two sweeps, which search the speed of a
/// moving start, left out), with the sequence's gyro, against the same on one thread.
fn odometry_per_scan(
    seq: &Sequence,
    one: &rayon::ThreadPool,
) -> Result<Comparison, Box<dyn std::error::Error + Send + Sync>> {
    let gyro = crate::odometry::Gyro::for_sequence(seq)?;
    let config = crate::odometry::OdometryConfig::default();
    let per_scan = || -> Result<f64, crate::odometry::OdometryError> {
        let (_, frames) = crate::odometry::estimate(seq, &config, gyro.as_ref(), &Silent)?;
        Ok(median(frames.iter().skip(2).map(|f| f.seconds).collect()))
    };
    let all = per_scan()?;
    let single = one.install(per_scan)?;
    Ok(Comparison {
        what: format!(
            "radar odometry, median a scan ({} frames{})",
            seq.radar.len(),
            if gyro.is_some() { ", gyro" } else { "" }
        ),
        unit: "s".into(),
        value: all,
        baseline_name: "same, 1 thread".into(),
        baseline: single,
        speedup: single / all,
    })
}

fn preprocessing(azimuths: &[f64], one: &rayon::ThreadPool) -> Comparison {
    let mut rng = crate::rng::Rng::new(3);
    let wide = PolarScan {
        timestamps_us: (0..400).collect(),
        azimuths_rad: azimuths.to_vec(),
        up_chirp: (0..400).map(|i| i % 2 == 0).collect(),
        power: (0..400 * 6848).map(|_| (0.2 + 0.05 * rng.normal()).clamp(0.0, 1.0) as f32).collect(),
        bins: 6848,
        resolution_m: 0.04381,
    };
    let fcfg = FilterConfig::default();
    let v = |_: usize| glam::DVec3::new(10.0, 0.0, 0.0);
    let t_pre = time_median(9, || {
        let c = correct_ranges(&wide, -0.31, 0.05024, Some(&v));
        std::hint::black_box(preprocess(&c, &fcfg));
    });
    let kernel = filter::gaussian_kernel(fcfg.sigma_bins, 4.0);
    let t_naive = one.install(|| {
        time_median(3, || {
            let c = correct_ranges(&wide, -0.31, 0.05024, Some(&v));
            for i in 0..400 {
                std::hint::black_box(naive_smooth(c.row(i), &kernel, fcfg.output_bins + kernel.len() / 2));
            }
        })
    });
    Comparison {
        what: "preprocessing: one 400 × 6848 scan".into(),
        unit: "s".into(),
        value: t_pre,
        baseline_name: "direct convolution, 1 thread".into(),
        baseline: t_naive,
        speedup: t_naive / t_pre,
    }
}

/// Forward-model inference on one scan (400 patches) for both presets, and a 2048² matmul's GFLOP/s measured
/// beside it.
fn model_inference() -> Result<(f64, Vec<ModelTiming>), Box<dyn std::error::Error + Send + Sync>> {
    let _guard = tch::no_grad_guard();
    let device = crate::runtime::device();
    let a = tch::Tensor::randn([2048, 2048], (tch::Kind::Float, device));
    let _ = a.matmul(&a); // warm up
    let t_mm = time_median(5, || {
        std::hint::black_box(a.matmul(&a).sum(tch::Kind::Float).double_value(&[]));
    });
    let matmul_gflops = 2.0 * 2048f64.powi(3) / t_mm / 1e9;
    let patches = crate::patch::PatchStack {
        size: 61,
        ranges: (0..400 * 3721).map(|k| ((k * 7919) % 12000) as f32 * 0.01).collect(),
    };
    let mut inference = Vec::new();
    let x = tch::Tensor::from_slice(&patches.ranges).view([400, 1, 61, 61]).to_device(device);
    for cfg in [crate::model::ModelConfig::fast(), crate::model::ModelConfig::paper()] {
        let vs = tch::nn::VarStore::new(device);
        let model = crate::model::ForwardModel::new(&vs.root(), cfg.clone())?;
        // In batches of 100, as localization runs it (larger batches are slower on CPU).
        let batch = crate::localize::LocalizeConfig::paper().batch;
        let _ = crate::model::predict(&model, &patches, device, batch);
        let t = time_median(3, || {
            std::hint::black_box(crate::model::predict(&model, &patches, device, batch));
        });
        let t_plain = time_median(3, || {
            for k in (0..400).step_by(batch) {
                let y = model.forward_t(&x.narrow(0, k as i64, batch.min(400 - k) as i64), false);
                std::hint::black_box(y.sum(tch::Kind::Float).double_value(&[]));
            }
        });
        // Gradients are off in this inference section: on again for the training steps.
        let train_s = tch::with_grad(|| training_step_s(&vs, &model, &x.narrow(0, 0, 64)))?;
        let gflops = 400.0 * cfg.flops_per_patch() / t / 1e9;
        inference.push(ModelTiming {
            preset: cfg.preset.clone(),
            scan_s: t,
            gflops,
            fraction_of_matmul: gflops / matmul_gflops,
            plain_scan_s: t_plain,
            train_samples_per_s: 64.0 / train_s,
            train_fraction_of_matmul: 3.0 * 64.0 * cfg.flops_per_patch() / train_s / 1e9 / matmul_gflops,
        });
    }
    drop(_guard);
    Ok((matmul_gflops, inference))
}

/// One frame of `seq` at ground truth with the best configuration (all 400 azimuths) and `model` (the
/// localization section's; the shipped one when that is skipped): the planar warp built from the frame's
/// prediction, and one warped evaluation (what IMFIL's x, y, yaw stage and the viewer's warped slices run), each
/// against one evaluation on the model (patches and inference).
fn planar_warp(
    seq: &Sequence,
    map_dir: &std::path::Path,
    k: usize,
    model: Option<&crate::model::LoadedModel>,
) -> Result<Vec<Comparison>, Box<dyn std::error::Error + Send + Sync>> {
    use crate::localize::{InitialPose, LocalizeConfig, MapContext, ScanCost, Tracker, warp::PlanarWarp};
    let _guard = tch::no_grad_guard();
    let shipped;
    let loaded = match model {
        Some(m) => m,
        None => {
            shipped = crate::model::load(&crate::model::shipped_model()?, crate::runtime::device())?;
            &shipped
        }
    };
    let cfg = LocalizeConfig::best();
    let tracker = Tracker::new(seq, Some(loaded), cfg)?;
    let mut maps = MapContext::open(map_dir)?;
    let (vertex, t_gt) = tracker.prior(&maps, k, InitialPose::GroundTruth)?;
    let (_, scan) = tracker.measured_scan(k)?;
    let cost = ScanCost::new(maps.tracer(vertex)?, loaded, &scan, t_gt, &cfg);
    let base = [0.0; 6];
    let (_, pred, _) = cost.predict(&cost.pose(&base));
    let t_model = time_median(3, || {
        let (_, pred, _) = cost.predict(&cost.pose(&base));
        std::hint::black_box(cost.residual(&pred));
    });
    let mut built = None;
    let t_build = time_median(5, || built = Some(PlanarWarp::new(&cost, base, pred.clone())));
    let warp = built.ok_or("the bench's planar warp was not built")??;
    // Moves over the ±1 m / ±3° box IMFIL searches, each axis in turn.
    let moves: Vec<crate::se3::Vec6> = (0..60)
        .map(|i| {
            let t = i as f64 / 59.0 * 2.0 - 1.0;
            let mut e = base;
            e[[0, 1, 5][i % 3]] = if i % 3 == 2 { t * 3f64.to_radians() } else { t };
            e
        })
        .collect();
    let t_warped = time_median(5, || {
        for e in &moves {
            std::hint::black_box(warp.residual(e));
        }
    }) / moves.len() as f64;
    let what = |w: &str| format!("planar warp ({} × {}): {w}", cost.azimuths.len(), scan.n_r);
    Ok([(what("built"), t_build), (what("one evaluation"), t_warped)]
        .into_iter()
        .map(|(what, value)| Comparison {
            what,
            unit: "ms".into(),
            value: 1e3 * value,
            baseline_name: "one evaluation on the model".into(),
            baseline: 1e3 * t_model,
            speedup: t_model / value,
        })
        .collect())
}

/// The faithful, fast and terrain configurations' timings over all worlds' frames, and each world's RMSE.
type Localized = (LocalizationTiming, LocalizationTiming, LocalizationTiming, Vec<WorldAccuracy>);

/// The localization section: frame 2 of each world's repeat drive starts at ground truth, 3..=11 are aligned in
/// every configuration (the faithful one takes ≈ 40 s a frame on two cores, so ≈ 5–6 min a world; fewer frames
/// make the RMSE comparison a coin toss). The first world is the one `run` simulated into `dir`.
fn localization(
    loaded: &crate::model::LoadedModel,
    worlds: usize,
    cfg: &SimConfig,
    dir: &std::path::Path,
    progress: &dyn Progress,
) -> Result<Localized, Box<dyn std::error::Error + Send + Sync>> {
    let mut accuracy = Vec::new();
    let configs = [("faithful", faithful_config()), ("fast", fast_config()), ("terrain", terrain_config())];
    let mut records: [Vec<crate::localize::FrameRecord>; 3] = Default::default();
    for k in 0..worlds {
        progress.update(&format!("localization, world {} of {worlds}", k + 1), 4, 5);
        let (route, seed) = bench_world(k);
        let wcfg = SimConfig { route, seed, ..cfg.clone() };
        let (sim_dir, map_dir) = if k == 0 {
            (dir.join("par"), dir.join("map"))
        } else {
            let sim_dir = dir.join(format!("world{k}"));
            simulate(&wcfg, &sim_dir, &Silent)?;
            let teach = Sequence::open(&sim_dir.join(format!("{}-teach", wcfg.prefix())))?;
            let map_dir = dir.join(format!("map{k}"));
            build_map(&teach, PoseSource::Gt, &MapConfig::default(), &map_dir, &Silent)?;
            (sim_dir, map_dir)
        };
        let name = format!("{}-repeat1", wcfg.prefix());
        let rseq = Sequence::open(&sim_dir.join(&name))?;
        let mut rmse = [[0.0; 6]; 3];
        let mut frames = 0;
        for (j, (_, c)) in configs.iter().enumerate() {
            let r = localization_records(&rseq, &map_dir, loaded, *c, 2..12, progress)?;
            rmse[j] = rmse_of(&r);
            frames = r.len();
            records[j].extend(r);
        }
        accuracy.push(WorldAccuracy {
            name,
            frames,
            faithful_rmse: rmse[0],
            fast_rmse: rmse[1],
            terrain_rmse: rmse[2],
        });
    }
    let [a, b, c] = records;
    Ok((
        LocalizationTiming::of(configs[0].0, &configs[0].1, &a),
        LocalizationTiming::of(configs[1].0, &configs[1].1, &b),
        LocalizationTiming::of(configs[2].0, &configs[2].1, &c),
        accuracy,
    ))
}

/// The paper-faithful localization configuration: all 400 azimuths, every pixel's ray traced on its own, the
/// reference's IMFIL scales and budget.
pub fn faithful_config() -> crate::localize::LocalizeConfig {
    crate::localize::LocalizeConfig { patch_method: PatchMethod::RayByRay, ..crate::localize::LocalizeConfig::paper() }
}

/// The fast configuration `drlisa bench` measures against it: rasterized patches, all 400 azimuths predicted
/// once and warped for x, y, yaw, then z, roll, pitch on the model at every 8th azimuth (≤ 12 evaluations from
/// stencils of 1/16 of the box, the prior weighed against those azimuths' residual).
pub fn fast_config() -> crate::localize::LocalizeConfig {
    crate::localize::LocalizeConfig {
        planar_warp: Some(crate::localize::PlanarWarpStage::default()),
        ..crate::localize::LocalizeConfig::paper()
    }
}

/// The fast configuration with the terrain prior (`--terrain-prior`) and no model evaluations for z, roll and
/// pitch (`--planar-warp 8:0`): they come from the map's ground under the prior.
pub fn terrain_config() -> crate::localize::LocalizeConfig {
    let warp = crate::localize::PlanarWarpStage { out_of_plane_budget: 0, ..Default::default() };
    crate::localize::LocalizeConfig {
        planar_warp: Some(warp),
        terrain: Some(crate::localize::terrain::TerrainPrior::default()),
        ..crate::localize::LocalizeConfig::paper()
    }
}

/// Median seconds of one training step (forward, co-visibility loss, backward, AdamW) on the batch `x`.
fn training_step_s(
    vs: &tch::nn::VarStore,
    model: &crate::model::ForwardModel,
    x: &tch::Tensor,
) -> Result<f64, Box<dyn std::error::Error + Send + Sync>> {
    use tch::nn::OptimizerConfig as _;
    let mut opt = tch::nn::AdamW::default().build(vs, 5e-4)?;
    let occ = model.occupancy(x);
    let target = (tch::Tensor::rand_like(&occ) * 0.2) * &occ;
    let mut step = || {
        let pred = model.forward_t(x, true).sigmoid();
        let loss = crate::model::covisibility_loss(&pred, &target, &occ, 1e-2, 4, 10.0);
        opt.backward_step(&loss);
    };
    step(); // warm up
    Ok(time_median(3, step))
}

/// The aligned frames (the first, started at ground truth, left out) of localizing `frames` of `seq`.
fn localization_records(
    seq: &Sequence,
    map_dir: &std::path::Path,
    loaded: &crate::model::LoadedModel,
    cfg: crate::localize::LocalizeConfig,
    frames: std::ops::Range<usize>,
    progress: &dyn Progress,
) -> Result<Vec<crate::localize::FrameRecord>, Box<dyn std::error::Error + Send + Sync>> {
    use crate::localize::{FrameStatus, InitialPose, MapContext, localize_sequence};
    let mut maps = MapContext::open(map_dir)?;
    let records = localize_sequence(seq, &mut maps, Some(loaded), cfg, frames, InitialPose::GroundTruth, progress)?;
    Ok(records.into_iter().filter(|r| r.status != FrameStatus::Initialized).collect())
}

/// RMS of the radar-frame errors of the frames that have ground truth (NaN without any).
fn rmse_of(records: &[crate::localize::FrameRecord]) -> [f64; 6] {
    let errors: Vec<[f64; 6]> = records.iter().filter_map(|r| r.error).collect();
    crate::localize::tracker::rms(&errors).unwrap_or([f64::NAN; 6])
}

impl LocalizationTiming {
    fn of(name: &str, cfg: &crate::localize::LocalizeConfig, aligned: &[crate::localize::FrameRecord]) -> Self {
        let n = aligned.len().max(1) as f64;
        let mean = |f: &dyn Fn(&crate::localize::FrameRecord) -> f64| aligned.iter().map(f).sum::<f64>() / n;
        let mut times: Vec<f64> = aligned.iter().map(|r| r.times.frame_s).collect();
        times.sort_by(f64::total_cmp);
        LocalizationTiming {
            name: name.into(),
            azimuth_stride: cfg.azimuth_stride,
            coarse: cfg.coarse,
            planar_warp: cfg.planar_warp,
            patch_method: cfg.patch_method,
            budget: cfg.imfil.budget,
            frames: aligned.len(),
            frame_median_s: if times.is_empty() { f64::NAN } else { median(times.clone()) },
            frame_p90_s: crate::localize::tracker::percentile(&times, 0.9),
            evaluations_mean: mean(&|r| r.evaluations as f64),
            warped_evaluations_mean: mean(&|r| r.warped_evaluations as f64),
            render_s: mean(&|r| r.times.eval.render_s),
            inference_s: mean(&|r| r.times.eval.inference_s),
            residual_s: mean(&|r| r.times.eval.residual_s),
            optimizer_s: mean(&|r| r.times.optimizer_s),
            rmse: rmse_of(aligned),
        }
    }
}

/// The baseline smoothing: a direct per-output-bin convolution with per-tap reflection (no padding, no
/// vectorization-friendly loop order), as a first implementation would write it.
fn naive_smooth(row: &[f32], kernel: &[f32], width: usize) -> Vec<f32> {
    let n = width.min(row.len()) as isize;
    let r = (kernel.len() / 2) as isize;
    let mean = row.iter().sum::<f32>() / row.len() as f32;
    (0..n)
        .map(|j| {
            let mut acc = 0.0f32;
            for t in -r..=r {
                let mut k = j + t;
                if k < 0 {
                    k = -k - 1;
                }
                if k >= n {
                    k = 2 * n - k - 1;
                }
                acc += kernel[(t + r) as usize] * (row[k as usize] - mean);
            }
            acc
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(name: &str, median_s: f64, rmse: [f64; 6]) -> LocalizationTiming {
        LocalizationTiming {
            name: name.into(),
            azimuth_stride: 1,
            coarse: None,
            planar_warp: None,
            patch_method: PatchMethod::Raster,
            budget: 60,
            frames: 9,
            frame_median_s: median_s,
            frame_p90_s: median_s,
            evaluations_mean: 1.0,
            warped_evaluations_mean: 0.0,
            render_s: 0.0,
            inference_s: 0.0,
            residual_s: 0.0,
            optimizer_s: 0.0,
            rmse,
        }
    }

    #[test]
    fn the_target_check_names_each_part_that_fails() {
        let faithful = timing("faithful", 40.0, [0.02, 0.02, 0.1, 0.4, 0.4, 0.1]);
        let met = timing("fast", 1.5, [0.022, 0.01, 0.1, 0.44, 0.3, 0.1]);
        assert_eq!(
            target_check(&met, &faithful),
            "fast: target (median ≤ 2.3 s, ≥ 10× faithful, every RMSE ≤ 1.1× faithful's) met"
        );
        let slow = timing("fast", 4.5, [0.03, 0.01, 0.1, 0.4, 0.4, f64::NAN]);
        let text = target_check(&slow, &faithful);
        assert!(
            text.contains("missed: median 4.50 s > 2.3 s, 8.9× < 10×, x RMSE 1.50× faithful's, yaw RMSE NaN×"),
            "{text}"
        );
        assert!(!text.contains("pitch"), "{text}");
    }
}
