//! Localization end to end on a short simulated teach/repeat pair: `drlisa localize` (both methods) writes the
//! pyboreas file, the per-frame CSV and the summary; pyboreas `eval_local` prints the RMSE `drlisa eval` computes;
//! bad cases are flagged, not crashes.

use crate::common;

use drlisa::dataset::{LocalizationResults, Sequence};
use drlisa::localize::{FrameStatus, InitialPose, LocalizeConfig, MapContext, Method, localize_sequence};
use drlisa::progress::Silent;
use std::path::{Path, PathBuf};
use std::process::Command;

fn drlisa() -> Command {
    Command::new(env!("CARGO_BIN_EXE_drlisa"))
}

fn model_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("assets/models/{}.safetensors", drlisa::model::SHIPPED_MODEL))
}

/// The shared small world's repeat, its map and the shipped model.
fn repeat_map_model() -> (Sequence, MapContext, drlisa::model::LoadedModel) {
    let s = common::small_world();
    let seq = Sequence::open(&s.out.repeats[0]).unwrap();
    let maps = MapContext::open(&s.map_dir).unwrap();
    (seq, maps, drlisa::model::load(&model_path(), tch::Device::Cpu).unwrap())
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Where stderr is not a terminal (a log file, CI), the progress bar writes plain lines instead, so a long run's
/// log says where it is: here `drlisa map`'s stage and its end.
#[test]
fn progress_goes_to_a_log_as_plain_lines() {
    let s = common::small_world();
    let dir = tempfile::tempdir().unwrap();
    let out =
        drlisa().arg("map").arg("--seq").arg(&s.out.teach).arg("--out").arg(dir.path().join("m")).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("reconstructing submaps (")).collect();
    assert!(!lines.is_empty(), "{err}");
    let finished = |l: &&str| {
        let (done, total) = l["reconstructing submaps (".len()..].split_once(',').unwrap().0.split_once('/').unwrap();
        done == total
    };
    assert!(lines.iter().any(finished), "the stage's end has a line: {err}");
}

#[test]
fn rltr_localizes_the_repeat_and_pyboreas_agrees_with_drlisa_eval() {
    let s = common::small_world();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rltr");
    let repeat = &s.out.repeats[0];
    let printed = run_ok(
        drlisa()
            .args(["localize", "--method", "rltr", "--map"])
            .arg(&s.map_dir)
            .arg("--seq")
            .arg(repeat)
            .arg("--out")
            .arg(&out),
    );
    println!("{printed}");
    let name = repeat.file_name().unwrap().to_str().unwrap();
    let results = LocalizationResults::read(&out.join(format!("{name}.txt"))).unwrap();
    let seq = Sequence::open(repeat).unwrap();
    assert_eq!(results.rows.len(), seq.radar.len(), "one row per radar frame");
    assert!(results.rows.iter().all(|r| r.inv_cov.is_some()));
    let csv = std::fs::read_to_string(out.join(format!("{name}.frames.csv"))).unwrap();
    assert_eq!(csv.lines().count(), seq.radar.len() + 1);
    assert!(csv.lines().skip(2).all(|l| l.contains(",accepted,")), "{csv}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join(format!("{name}.summary.json"))).unwrap()).unwrap();
    assert_eq!(summary["frames"], 10);

    // pyboreas wants boreas-20* names: link both sequences and name the result file alike.
    let gt = dir.path().join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    let (teach_name, repeat_name) = ("boreas-2024-12-04-00-00", "boreas-2024-12-05-00-00");
    std::os::unix::fs::symlink(&s.out.teach, gt.join(teach_name)).unwrap();
    std::os::unix::fs::symlink(repeat, gt.join(repeat_name)).unwrap();
    let pred = dir.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::copy(out.join(format!("{name}.txt")), pred.join(format!("{repeat_name}.txt"))).unwrap();
    let ours = drlisa::eval::evaluate(&pred, &gt, teach_name).unwrap();
    println!("{ours}");
    let text = common::run_python(
        r#"
import sys
from pyboreas.eval.localization import eval_local
eval_local(sys.argv[1], sys.argv[2], sys.argv[3], ref_sensor="lidar", test_sensor="radar", dim=3)
"#,
        &[pred.to_str().unwrap(), gt.to_str().unwrap(), teach_name],
    );
    let line = text.lines().find(|l| l.contains("RMSE: long.")).unwrap_or_else(|| panic!("{text}"));
    let theirs: Vec<f64> = line.split_whitespace().filter_map(|w| w.parse::<f64>().ok()).collect();
    let r = &ours.sequences[0].rmse;
    let mine = [r.longitudinal_m, r.lateral_m, r.vertical_m, r.roll_deg, r.pitch_deg, r.yaw_deg];
    assert_eq!(theirs.len(), 6, "{text}");
    for (a, b) in theirs.iter().zip(mine) {
        assert!((a - b).abs() <= 1e-6 * b.abs().max(1e-3), "pyboreas {a} vs drlisa {b}\n{text}");
    }
    // Planar accuracy from CFAR + ICP on clean simulated geometry.
    assert!(r.longitudinal_m < 0.3 && r.lateral_m < 0.3 && r.yaw_deg < 0.5, "{ours}");
    assert_eq!(ours.sequences[0].failures, 0);
    // `drlisa eval` prints the same table from the command line.
    let table = run_ok(drlisa().args(["eval", "--pred"]).arg(&pred).arg("--gt").arg(&gt).args(["--ref", teach_name]));
    assert!(table.contains(repeat_name) && table.contains("failures"), "{table}");

    // The same estimates as headless figures: errors and Fig.-7 tracking from the result file, and the frame's
    // scans and cost slices (with a 2-D pair) at ground truth.
    let figs = dir.path().join("figs");
    for (figure, file, extra) in [
        ("errors", "errors.png", vec![]),
        ("tracking", "tracking.svg", vec![]),
        ("scans", "scans.png", vec![]),
        ("cost", "cost.svg", vec!["--pairs", "x-y", "--azimuth-stride", "20"]),
    ] {
        let path = figs.join(file);
        run_ok(
            drlisa()
                .args(["export", "--figure", figure, "--frame", "3", "--size", "900x600", "--map"])
                .arg(&s.map_dir)
                .arg("--seq")
                .arg(repeat)
                .arg("--pred")
                .arg(&out)
                .arg("--out")
                .arg(&path)
                .args(&extra),
        );
        if file.ends_with(".png") {
            assert_eq!(image::open(&path).unwrap().width(), 900, "{figure}");
        } else {
            let svg = std::fs::read_to_string(&path).unwrap();
            assert!(svg.starts_with("<svg"), "{figure}");
            if figure == "tracking" {
                assert_eq!(svg.matches("tracking</text>").count(), 3, "height, roll and pitch panels");
            } else {
                assert!(svg.contains("J radar over x–y"), "the 2-D slice is in the cost figure");
            }
        }
    }
    let bad = drlisa()
        .args(["export", "--figure", "cost", "--pairs", "x-w", "--map"])
        .arg(&s.map_dir)
        .arg("--seq")
        .arg(repeat)
        .arg("--out")
        .arg(figs.join("bad.png"))
        .output()
        .unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("`x-w`"));
}

#[test]
fn drlisa_lowers_the_cost_and_stays_near_the_truth() {
    let (seq, mut maps, loaded) = repeat_map_model();
    // Small: 20 azimuths, 25 evaluations per frame; the full configuration is what `drlisa localize` runs.
    let mut cfg = LocalizeConfig { azimuth_stride: 20, ..LocalizeConfig::paper() };
    cfg.imfil.budget = 25;
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg, 2..5, InitialPose::GroundTruth, &Silent).unwrap();
    assert_eq!(records.len(), 3);
    assert_eq!(records[0].status, FrameStatus::Initialized);
    assert!(records[0].error.unwrap().iter().all(|v| v.abs() < 1e-9), "the first frame starts at the truth");
    for r in &records[1..] {
        assert!(r.evaluations > 10 && r.evaluations <= 25 + 12, "{} evaluations", r.evaluations);
        assert!(r.cost_final <= r.cost_prior, "cost rose: {} → {}", r.cost_prior, r.cost_final);
        assert!(r.times.eval.inference_s > 0.0 && r.times.eval.render_s > 0.0);
        let e = r.error.unwrap();
        assert!(e[..3].iter().all(|v| v.abs() < 0.5) && e[3..].iter().all(|v| v.abs() < 2.0), "{e:?}");
        if r.status == FrameStatus::Accepted {
            let m = r.inv_cov.unwrap();
            assert!((0..6).all(|i| m.0[i][i] > 0.0));
        }
    }
    // The result rows invert the estimates into T_s1_s2.
    let rows = drlisa::localize::tracker::result_rows(&records, true);
    let t = rows.rows[1].t_s1_s2 * records[1].estimate_pose();
    assert!(drlisa::se3::max_abs_diff4(&t, &glam::DMat4::IDENTITY) < 1e-9);
}

#[test]
fn the_coarse_stage_runs_first_on_fewer_azimuths_and_never_ends_above_the_prior() {
    let (seq, mut maps, loaded) = repeat_map_model();
    let coarse = drlisa::localize::CoarseStage { azimuth_stride: 80, last_scale: 2, budget: 14 };
    let mut cfg = LocalizeConfig { azimuth_stride: 40, coarse: Some(coarse), ..LocalizeConfig::paper() };
    cfg.imfil.budget = 30;
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg, 2..4, InitialPose::GroundTruth, &Silent).unwrap();
    let r = &records[1];
    // Coarse ≤ 14 (+ a line search), 2 fine evaluations at the prior and the coarse estimate, then the rest.
    assert!(r.evaluations > 14 && r.evaluations <= 30 + 12, "{} evaluations", r.evaluations);
    // Both costs are on the fine stride's azimuths, and the fine stage starts from the better of the two.
    assert!(r.cost_final <= r.cost_prior, "cost rose: {} → {}", r.cost_prior, r.cost_final);
    assert!(r.coverage_prior.active_fraction > 0.0 && r.coverage_final.active_fraction > 0.0);
    let e = r.error.unwrap();
    assert!(e[..3].iter().all(|v| v.abs() < 0.5) && e[3..].iter().all(|v| v.abs() < 2.0), "{e:?}");
    // A coarse stage that leaves the fine stage no scale is refused.
    let bad = LocalizeConfig { coarse: Some(drlisa::localize::CoarseStage { last_scale: 8, ..coarse }), ..cfg };
    assert!(bad.validate().unwrap_err().contains("last scale"));
    assert!("16:3:40".parse::<drlisa::localize::CoarseStage>().unwrap() == drlisa::localize::CoarseStage::default());
    assert!("16:x".parse::<drlisa::localize::CoarseStage>().unwrap_err().contains("STRIDE[:LAST_SCALE[:BUDGET]]"));
}

#[test]
fn the_planar_warp_solves_x_y_yaw_on_one_prediction_and_the_rest_on_the_model() {
    use drlisa::localize::PlanarWarpStage;
    let (seq, mut maps, loaded) = repeat_map_model();
    // Small: 100 azimuths predicted and warped, z, roll, pitch on 20 of them with at most 8 evaluations.
    let warp = PlanarWarpStage { out_of_plane_stride: 20, out_of_plane_budget: 8, ..PlanarWarpStage::default() };
    let cfg = LocalizeConfig { azimuth_stride: 4, planar_warp: Some(warp), ..LocalizeConfig::paper() };
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg, 2..5, InitialPose::GroundTruth, &Silent).unwrap();
    for r in &records[1..] {
        // One prediction, then the out-of-plane solve on the model: IMFIL starts a stencil (6 points in 3-D) or a
        // line search (≤ 4) only below its budget of 8, and finishes it …
        assert!(r.evaluations >= 2 && r.evaluations <= 1 + 7 + 6, "{} evaluations", r.evaluations);
        // … and the planar one on the warped prediction: at least its first stencils.
        assert!(r.warped_evaluations >= 7, "{} warped evaluations", r.warped_evaluations);
        assert!(r.cost_final.is_finite() && r.cost_prior.is_finite());
        let e = r.error.unwrap();
        assert!(e[..3].iter().all(|v| v.abs() < 0.3) && e[3..].iter().all(|v| v.abs() < 1.5), "{e:?}");
        if r.status == FrameStatus::Accepted {
            assert!(r.inv_cov.unwrap().0.iter().enumerate().all(|(i, row)| row[i] > 0.0));
        }
    }
    let csv = drlisa::localize::tracker::frames_csv(&records);
    assert!(csv.lines().next().unwrap().contains("warped_evaluations"));
    // The out-of-plane solve weighs the prior against the sum over the azimuths it evaluates; scaled up to the
    // scan instead (the option), the same residual at the same prior (frame 3's, from frame 2 at the truth) is
    // 400 / 20 times larger, and the solve may end elsewhere.
    let scaled = PlanarWarpStage { out_of_plane_scaled_to_scan: true, ..warp };
    let cfg_scaled = LocalizeConfig { planar_warp: Some(scaled), ..cfg };
    let r_scaled =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg_scaled, 2..4, InitialPose::GroundTruth, &Silent).unwrap();
    let ratio = r_scaled[1].cost_prior / records[1].cost_prior;
    assert!((ratio - 20.0).abs() < 1e-9, "scaled / plain residual at the prior: {ratio}");
    // With the coarse stage it is refused; the command-line form parses.
    let both = LocalizeConfig { coarse: Some(drlisa::localize::CoarseStage::default()), ..cfg };
    assert!(both.validate().unwrap_err().contains("alternatives"));
    let parsed: PlanarWarpStage = "8:12:2".parse().unwrap();
    assert_eq!((parsed.out_of_plane_stride, parsed.out_of_plane_budget, parsed.rounds), (8, 12, 2));
    assert!("8:x".parse::<PlanarWarpStage>().unwrap_err().contains("STRIDE[:BUDGET[:ROUNDS]]"));
}

/// The two-stage localizer: z, roll, pitch solved with another model on the scan prepared as that model was
/// trained. With the same model and preparation it is the one-model solve exactly (two evaluations more: the
/// prior's cost is not taken from the warp's prediction, and the main model is evaluated at the estimate for the
/// gating); with the filter off in the second model's sidecar its cost is on the raw power.
#[test]
fn the_out_of_plane_stage_takes_its_own_model_and_scan() {
    use drlisa::localize::{PlanarWarpStage, Tracker};
    let (seq, mut maps, loaded) = repeat_map_model();
    let warp = PlanarWarpStage { out_of_plane_stride: 20, out_of_plane_budget: 8, ..PlanarWarpStage::default() };
    let cfg = LocalizeConfig { azimuth_stride: 4, planar_warp: Some(warp), ..LocalizeConfig::paper() };
    // The simulator's synthetic odometry as the prior, so that the frames' priors are fixed inputs of this test of
    // the second model's plumbing (its cost comparisons below were set on them).
    let synthetic = drlisa::dataset::Odometry::read(&seq.root.join(drlisa::sim::SYNTHETIC_ODOMETRY)).unwrap();
    let run = |maps: &mut MapContext, second: Option<&drlisa::model::LoadedModel>| {
        let mut t = Tracker::with_odometry(&seq, Some(&loaded), cfg, synthetic.clone()).unwrap();
        if let Some(m) = second {
            t = t.with_out_of_plane_model(m).unwrap();
        }
        (2..5).map(|k| t.step(maps, k, InitialPose::GroundTruth).unwrap()).collect::<Vec<_>>()
    };
    let one = run(&mut maps, None);
    let same = drlisa::model::load(&model_path(), tch::Device::Cpu).unwrap();
    let two = run(&mut maps, Some(&same));
    for (a, b) in one[1..].iter().zip(&two[1..]) {
        assert_eq!(a.eps, b.eps, "frame {}", a.frame);
        assert_eq!((a.cost_prior, a.cost_final), (b.cost_prior, b.cost_final), "frame {}", a.frame);
        assert_eq!(a.status, b.status);
        let moved = a.eps != [0.0; 6];
        assert_eq!(b.evaluations, a.evaluations + 1 + usize::from(moved), "frame {}", a.frame);
        assert_eq!(a.coverage_prior, b.coverage_prior, "the gating's coverage at the prior is the main model's");
    }
    let mut unfiltered = drlisa::model::load(&model_path(), tch::Device::Cpu).unwrap();
    unfiltered.sidecar.filter.enabled = false;
    let raw = run(&mut maps, Some(&unfiltered));
    for (a, b) in one[1..].iter().zip(&raw[1..]) {
        // Every bin of the raw power holds speckle the filter zeroes: far more residual.
        assert!(b.cost_prior > 2.0 * a.cost_prior, "frame {}: {} against {}", a.frame, b.cost_prior, a.cost_prior);
        assert!(b.cost_final.is_finite() && b.cost_final <= b.cost_prior);
        let e = b.error.unwrap();
        assert!(e[..3].iter().all(|v| v.abs() < 0.5) && e[3..].iter().all(|v| v.abs() < 2.0), "{e:?}");
    }
    // Frame 3's prior is frame 2's truth in both runs (later ones follow each run's estimates): the same coverage.
    assert_eq!(one[1].coverage_prior, raw[1].coverage_prior);
    // Without the planar warp there is no out-of-plane stage to give it to.
    let plain = Tracker::new(&seq, Some(&loaded), LocalizeConfig::paper()).unwrap();
    let e = plain.with_out_of_plane_model(&same).err().unwrap().to_string();
    assert!(e.contains("planar warp"), "{e}");
}

/// `drlisa localize` with no model or tuning flags runs the shipped model in the best preset end to end: two
/// model evaluations a frame, z, roll, pitch from the map's ground, the estimate near the truth.
#[test]
fn the_cli_localizes_with_the_shipped_model_and_the_best_configuration() {
    let s = common::small_world();
    let dir = tempfile::tempdir().unwrap();
    let repeat = &s.out.repeats[0];
    let printed = run_ok(
        drlisa()
            .args(["localize", "--frames", "0..4", "--map"])
            .arg(&s.map_dir)
            .arg("--seq")
            .arg(repeat)
            .arg("--out")
            .arg(dir.path()),
    );
    println!("{printed}");
    let name = repeat.file_name().unwrap().to_str().unwrap();
    // The configuration is the best preset, the viewer's default too.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join(format!("{name}.summary.json"))).unwrap())
            .unwrap();
    let config: LocalizeConfig = serde_json::from_value(summary["config"].clone()).unwrap();
    assert_eq!(config, LocalizeConfig::best());
    let csv = std::fs::read_to_string(dir.path().join(format!("{name}.frames.csv"))).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    // The last column, the reasons, is quoted and may hold commas.
    let rows: Vec<Vec<&str>> = lines.map(|l| l.splitn(header.len(), ',').collect()).collect();
    assert_eq!(rows.len(), 4);
    for r in &rows[1..] {
        assert_eq!(r[col("status")], "accepted", "{r:?}");
        assert_eq!(r[col("evaluations")], "2", "{r:?}");
        assert!(r[col("reasons")].contains("terrain: z"), "{r:?}");
        for (axis, limit) in [("err_x_m", 0.2), ("err_y_m", 0.2), ("err_z_m", 0.1), ("err_yaw_deg", 0.5)] {
            let e: f64 = r[col(axis)].parse().unwrap();
            assert!(e.abs() < limit, "{axis} {e} in {r:?}");
        }
    }
    // An out-of-plane model with the out-of-plane budget 0 is refused before anything is written.
    let refused = dir.path().join("refused");
    let out = drlisa()
        .args(["localize", "--frames", "0..4", "--map"])
        .arg(&s.map_dir)
        .arg("--seq")
        .arg(repeat)
        .arg("--out")
        .arg(&refused)
        .args(["--planar-warp", "8:0", "--out-of-plane-model"])
        .arg(model_path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("planar warp"), "{stderr}");
    assert!(!refused.exists(), "a refused run wrote {}", refused.display());
}

#[test]
fn bad_cases_are_flagged_not_crashes() {
    let s = common::small_world();
    let dir = tempfile::tempdir().unwrap();
    // A copy of the repeat whose radar frame 3 is blank and whose odometry is missing a row for frame 6.
    let repeat = dir.path().join("repeat");
    copy_dir(&s.out.repeats[0], &repeat);
    let seq = Sequence::open(&repeat).unwrap();
    let mut png = seq.radar_scan(3).unwrap();
    png.power.iter_mut().for_each(|p| *p = 0);
    png.write(&seq.radar[3].path).unwrap();
    let mut maps = MapContext::open(&s.map_dir).unwrap();
    let cfg = LocalizeConfig { method: Method::Rltr, ..LocalizeConfig::paper() };
    let records = localize_sequence(&seq, &mut maps, None, cfg, 0..5, InitialPose::GroundTruth, &Silent).unwrap();
    assert_eq!(records[3].status, FrameStatus::EmptyScan, "{:?}", records[3].reasons);
    assert_eq!(records[4].status, FrameStatus::Accepted, "tracking continues after the blank frame");

    // An initial pose 500 m from every submap: flagged frames, dead-reckoned, no crash.
    let far = drlisa::se3::from_rt(glam::DMat3::IDENTITY, glam::DVec3::new(5e5, 5e6, 100.0));
    let records = localize_sequence(&seq, &mut maps, None, cfg, 0..3, InitialPose::Given(far), &Silent).unwrap();
    assert!(records[1..].iter().all(|r| r.status == FrameStatus::NoSubmap), "{:?}", records[1].reasons);

    // The drlisa method without a model, and an odometry without a row for a frame, are clear errors.
    let e = localize_sequence(&seq, &mut maps, None, LocalizeConfig::paper(), 0..3, InitialPose::GroundTruth, &Silent)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("forward model"), "{e}");
    let mut odometry = drlisa::dataset::Odometry::read(&repeat.join(drlisa::sim::SYNTHETIC_ODOMETRY)).unwrap();
    odometry.rows.remove(2);
    let mut tracker = drlisa::localize::Tracker::with_odometry(&seq, None, cfg, odometry).unwrap();
    let e =
        (0..3).map(|k| tracker.step(&mut maps, k, InitialPose::GroundTruth)).find_map(Result::err).unwrap().to_string();
    assert!(e.contains("no row for radar frame 2"), "{e}");

    // The command line refuses a NaN initial pose and an empty frame range, naming the problem.
    let out = drlisa()
        .args(["localize", "--method", "rltr", "--map"])
        .arg(&s.map_dir)
        .arg("--seq")
        .arg(&s.out.repeats[0])
        .arg("--out")
        .arg(dir.path().join("o"))
        .args(["--init-pose", "1 0 0 NaN 0 1 0 0 0 0 1 0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--init-pose"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = drlisa()
        .args(["localize", "--method", "rltr", "--frames", "5..5", "--map"])
        .arg(&s.map_dir)
        .arg("--seq")
        .arg(&s.out.repeats[0])
        .arg("--out")
        .arg(dir.path().join("o"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("empty"), "{}", String::from_utf8_lossy(&out.stderr));
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn model_slices_predict_each_sample_and_azimuth_once_across_slices_and_passes() {
    use drlisa::localize::ScanCost;
    use drlisa::localize::slices::{SampleErrors, default_half_widths, slice_2d, slices_1d};
    use drlisa::progress::Silent;
    let (seq, mut maps, loaded) = repeat_map_model();
    let tracker = drlisa::localize::Tracker::new(&seq, Some(&loaded), LocalizeConfig::paper()).unwrap();
    let k = 5;
    let (vertex, t_gt) = tracker.prior(&maps, k, InitialPose::GroundTruth).unwrap();
    let (_, scan) = tracker.measured_scan(k).unwrap();
    let tracer = maps.tracer(vertex).unwrap();
    let at = |stride| {
        ScanCost::new(
            tracer,
            &loaded,
            &scan,
            t_gt,
            &LocalizeConfig { azimuth_stride: stride, ..LocalizeConfig::paper() },
        )
    };
    let (coarse, fine) = (at(8), at(4));
    let half = default_half_widths();
    // The z slice (5 samples) and the pitch–z plane (3 × 3) share the centre and z = ±1 m: 11 distinct samples.
    let pass = |cost: &ScanCost, errors: &mut SampleErrors| {
        let z = slices_1d(cost, &[0.0; 6], &[2], &half, 5, errors, &Silent).unwrap().remove(0);
        let plane = slice_2d(cost, &[0.0; 6], (4, 2), &half, 3, errors, &Silent).unwrap();
        (z, plane)
    };
    let mut errors = SampleErrors::default();
    let (z8, plane8) = pass(&coarse, &mut errors);
    assert_eq!(errors.predicted(), 11 * coarse.azimuths.len());
    // The finer pass predicts only the azimuths between the coarse pass's.
    let (z4, plane4) = pass(&fine, &mut errors);
    assert_eq!(errors.predicted(), 11 * fine.azimuths.len());
    // Each pass's values are the objective at its stride, as the localizer evaluates it.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * b.abs().max(1e-9);
    for (z, plane, cost) in [(&z8, &plane8, &coarse), (&z4, &plane4, &fine)] {
        for (o, r) in z.offsets.iter().zip(&z.radar) {
            let j = cost.evaluate(&[0.0, 0.0, *o, 0.0, 0.0, 0.0]).radar;
            assert!(close(*r, j), "stride {}: z {o:+}: slice {r}, objective {j}", cost.azimuths.len());
        }
        assert!(close(plane.radar[1][2], z.radar[4]), "the plane's (pitch 0, z +1 m) is the z slice's end");
    }
    assert!(z8.radar.iter().zip(&z4.radar).any(|(a, b)| a != b), "the strides see different azimuths");
    // A prediction the caller has (the viewer's, at the centre) is not predicted again.
    let (_, centre, _) = fine.predict(&fine.pose(&[0.0; 6]));
    let mut seeded = SampleErrors::default();
    seeded.insert(&fine, &[0.0; 6], &centre);
    assert_eq!(seeded.radar(&fine, &[0.0; 6]), fine.residual(&centre));
    assert_eq!(seeded.predicted(), fine.azimuths.len());
}

#[test]
fn the_planar_warp_predicts_what_the_model_predicts_after_a_planar_move() {
    use drlisa::localize::ScanCost;
    use drlisa::localize::warp::PlanarWarp;
    let (seq, mut maps, loaded) = repeat_map_model();
    let cfg = LocalizeConfig { azimuth_stride: 4, ..LocalizeConfig::paper() };
    let tracker = drlisa::localize::Tracker::new(&seq, Some(&loaded), cfg).unwrap();
    let k = 5;
    let (vertex, t_gt) = tracker.prior(&maps, k, InitialPose::GroundTruth).unwrap();
    let (_, scan) = tracker.measured_scan(k).unwrap();
    let tracer = maps.tracer(vertex).unwrap();
    let cost = ScanCost::new(tracer, &loaded, &scan, t_gt, &cfg);
    // Predicted away from the truth (ε = 0), as a tracked frame's prior is.
    let base = [0.3, -0.2, 0.05, 0.2f64.to_radians(), 0.0, 0.5f64.to_radians()];
    let (_, pred, _) = cost.predict(&cost.pose(&base));
    let warp = PlanarWarp::new(&cost, base, pred.clone()).unwrap();
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| ((x - y) * (x - y)) as f64).sum::<f64>().sqrt();
    // The warp moves the prediction the way the model's prediction moves: towards the model's output at the
    // moved pose, away from it when warped the other way.
    for (axis, step) in [(0, 0.5), (1, -0.4), (5, -1.5f64.to_radians())] {
        let mut eps = base;
        eps[axis] += step;
        let mut opposite = base;
        opposite[axis] -= step;
        let (_, truth, _) = cost.predict(&cost.pose(&eps));
        // The warp reads the prediction through its smoothing; the model's output at the moved pose is compared
        // through the same smoothing (its own warp, unmoved), so that what is left is the move, not the blur (a
        // model sharp across azimuths, such as the beam-branch models, would otherwise differ by the blur in both
        // cases).
        let truth = PlanarWarp::new(&cost, eps, truth).unwrap().warped(&eps);
        let (w, o, b) = (
            dist(&warp.warped(&eps), &truth),
            dist(&warp.warped(&opposite), &truth),
            dist(&warp.warped(&base), &truth),
        );
        println!("axis {axis} step {step:+.4}: ‖model − warped‖ {w:.3}, unwarped {b:.3}, warped the other way {o:.3}");
        // The ratios w/o are printed; with earlier models they lay between 0.45 and 0.85.
        assert!(w < 0.9 * o, "axis {axis}: warped {w}, unwarped {b}, opposite {o}");
    }
    // Swept along each planar axis through the truth, the warped cost is least next to it.
    for (axis, unit, tol) in [(0, 0.05, 0.15), (1, 0.05, 0.15), (5, 0.25f64.to_radians(), 0.75f64.to_radians())] {
        let sweep: Vec<(f64, f64, f64)> = (-16..=16)
            .map(|t| {
                let mut eps = base;
                eps[axis] = t as f64 * unit;
                (eps[axis], warp.residual(&eps), warp.residual_exact(&eps))
            })
            .collect();
        let best = sweep.iter().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap().0;
        println!("axis {axis}: warped cost least at {best:+.4} (truth 0)");
        // The moment form of the energy term agrees with the bin-by-bin sum.
        assert!(sweep.iter().all(|s| (s.1 - s.2).abs() < 3e-3 * s.2), "{sweep:?}");
        assert!(best.abs() <= tol, "axis {axis}: least at {best}");
    }
    // Smooth through the base, where every sample sits on a grid node at once: a kink or a step there would make
    // the prediction's pose a sticky minimum. Second differences at 2 mm / 0.01° steps stay those of the
    // neighbourhood (a linear interpolation, or a cut at the last bin, made them 30–40× larger at the base).
    for (axis, unit) in [(0, 0.002), (1, 0.002), (5, 0.01f64.to_radians())] {
        let v: Vec<f64> = (-6..=6)
            .map(|t| {
                let mut e = base;
                e[axis] += t as f64 * unit;
                warp.residual(&e)
            })
            .collect();
        let d2: Vec<f64> = v.windows(3).map(|w| (w[0] - 2.0 * w[1] + w[2]).abs()).collect();
        // Windows 4–6 hold the base point; the others are its neighbourhood.
        let elsewhere =
            d2.iter().enumerate().filter(|(i, _)| !(4..=6).contains(i)).map(|(_, d)| *d).fold(0.0, f64::max);
        let at_base = d2[5];
        println!("axis {axis}: |second difference| at the base {at_base:.4}, elsewhere ≤ {elsewhere:.4}");
        assert!(at_base <= 3.0 * elsewhere + 1e-3, "axis {axis}: {v:?}");
    }
    // The moment form differs from the bin-by-bin sum by an amount that changes smoothly with the move: no step
    // as bins cross between the two sums' ranges (a whole-bin cut there, and moments of the raw nodes rather
    // than of what the sampler reads, made the gap a saw-tooth with the bin's period that moved the warped minimum
    // by up to a centimetre). 2.5 mm steps over ±2 bins (6 cm) on x and y.
    for axis in [0, 1] {
        let gap: Vec<f64> = (-24..=24)
            .map(|t| {
                let mut e = base;
                e[axis] += t as f64 * 0.0025;
                warp.residual(&e) - warp.residual_exact(&e)
            })
            .collect();
        let step = gap.windows(3).map(|w| (w[0] - 2.0 * w[1] + w[2]).abs()).fold(0.0, f64::max);
        let scale = warp.residual_exact(&base);
        println!("axis {axis}: |second difference| of the moment form's gap ≤ {step:.5} (cost {scale:.1})");
        assert!(step < 2e-5 * scale, "axis {axis}: gap {gap:?}");
    }
    let t = std::time::Instant::now();
    for _ in 0..10 {
        std::hint::black_box(warp.residual(&base));
    }
    println!("one warped evaluation of {} azimuths: {:.2} ms", cost.azimuths.len(), t.elapsed().as_secs_f64() * 100.0);
}

#[test]
fn the_terrain_prior_puts_a_drifted_prior_back_on_the_mapped_ground() {
    use drlisa::localize::terrain::TerrainPrior;
    use drlisa::localize::tracker::pose_error;
    use drlisa::localize::{PlanarWarpStage, Prior, Tracker};
    let (seq, mut maps, loaded) = repeat_map_model();
    let terrain = TerrainPrior::default();
    let tracker = Tracker::new(&seq, Some(&loaded), LocalizeConfig::paper()).unwrap();
    let t_rl = seq.calib.t_radar_lidar;
    let odometry = Prior::default().sigmas();
    for k in [2, 4, 6, 8] {
        let (v, _) = tracker.prior(&maps, k, InitialPose::GroundTruth).unwrap();
        let gt = tracker.ground_truth(&maps, k, v).unwrap();
        // An SE(2)-odometry prior that drifted: 0.4 m along the radar's z, 1° of roll, 1.5° of pitch.
        let (r, p) = (1f64.to_radians(), 1.5f64.to_radians());
        let drifted = drlisa::se3::se3_exp(&[0.0, 0.0, 0.4, r, p, 0.0]) * gt;
        let f = maps.terrain_fusion(v, &drifted, &t_rl, &odometry, &terrain).unwrap().expect("ground under the road");
        // The terrain pose alone: within the suspension's travel of the truth (the simulator bobs and pitches the
        // body at 1.1–1.4 Hz by a few centimetres and tenths of a degree).
        let o = f.terrain_offset;
        let terrain_pose = drlisa::se3::se3_exp(&[0.0, 0.0, o[0], o[1], o[2], 0.0]) * drifted;
        let e = pose_error(&terrain_pose, &gt);
        assert!(e[2].abs() < 0.06 && e[3].abs() < 0.5 && e[4].abs() < 0.5, "frame {k}: terrain pose off by {e:?}");
        // The fused prior moved most of the way (weights σ⁻²: 99 % of z, 96 % of roll and pitch).
        let ef = pose_error(&f.prior, &gt);
        assert!(ef[2].abs() < 0.08 && ef[3].abs() < 0.6 && ef[4].abs() < 0.6, "frame {k}: fused prior {ef:?}");
        assert!(f.sigmas[0] < terrain.sigma_z_m && f.sigmas[2] < terrain.sigma_tilt_deg.to_radians());
    }
    // In the tracker: each frame's record says what the terrain did, and the estimate stays near the truth.
    let warp = PlanarWarpStage { out_of_plane_stride: 20, out_of_plane_budget: 8, ..PlanarWarpStage::default() };
    let cfg = LocalizeConfig {
        azimuth_stride: 4,
        planar_warp: Some(warp),
        terrain: Some(terrain),
        ..LocalizeConfig::paper()
    };
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg, 2..5, InitialPose::GroundTruth, &Silent).unwrap();
    let summary = drlisa::localize::tracker::Summary::new("small", &cfg, &records, 1.0);
    assert_eq!(summary.terrain_frames, Some(2));
    assert!(summary.to_string().contains("ground found under 2 of 2 priors"), "{summary}");
    for r in &records[1..] {
        assert!(r.reasons.iter().any(|s| s.starts_with("terrain: z")), "{:?}", r.reasons);
        let e = r.error.unwrap();
        assert!(e[..3].iter().all(|v| v.abs() < 0.3) && e[3..].iter().all(|v| v.abs() < 1.0), "{e:?}");
    }
    // With no out-of-plane budget z, roll and pitch stay the fused prior's: one prediction, one evaluation at the
    // estimate for the final cost and the gating's coverage.
    let keep = PlanarWarpStage { out_of_plane_budget: 0, ..warp };
    let cfg = LocalizeConfig { planar_warp: Some(keep), ..cfg };
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg, 2..5, InitialPose::GroundTruth, &Silent).unwrap();
    for r in &records[1..] {
        assert_eq!(r.evaluations, 2);
        assert!(r.eps[2..5].iter().all(|v| *v == 0.0), "{:?}", r.eps);
        assert!(r.coverage_final.active_fraction > 0.0 && r.cost_final.is_finite());
        let e = r.error.unwrap();
        assert!(e[..3].iter().all(|v| v.abs() < 0.3) && e[3..].iter().all(|v| v.abs() < 1.0), "{e:?}");
    }
    assert!("0.05:x".parse::<TerrainPrior>().unwrap_err().contains("SIGMA_Z_M"));
    assert!(tracker.prior(&maps, seq.radar.len(), InitialPose::GroundTruth).is_err());
}

#[test]
fn a_propagated_prior_grows_from_the_last_estimates_sigma() {
    use drlisa::localize::PlanarWarpStage;
    let (seq, mut maps, loaded) = repeat_map_model();
    let warp = PlanarWarpStage { out_of_plane_stride: 20, out_of_plane_budget: 0, ..PlanarWarpStage::default() };
    let cfg =
        LocalizeConfig { azimuth_stride: 4, planar_warp: Some(warp), propagate_prior: true, ..LocalizeConfig::paper() };
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), cfg, 2..6, InitialPose::GroundTruth, &Silent).unwrap();
    let odometry = cfg.prior.sigmas();
    let (_, hi) = cfg.bounds();
    // The first aligned frame grows from the placed frame, whose σ is the configuration's.
    for (j, s) in records[1].prior_sigma.iter().enumerate() {
        assert!((s - (2f64.sqrt() * odometry[j]).min(hi[j] / 2.0)).abs() < 1e-12, "axis {j}: {s}");
    }
    for pair in records[1..].windows(2) {
        let (last, next) = (&pair[0], &pair[1]);
        for j in 0..6 {
            let last_sigma = match &last.inv_cov {
                Some(m) => 1.0 / m.0[j][j].sqrt(),
                None => last.prior_sigma[j],
            };
            let expected = (last_sigma.powi(2) + odometry[j].powi(2)).sqrt().min(hi[j] / 2.0);
            assert!((next.prior_sigma[j] - expected).abs() < 1e-9 * expected, "frame {}: axis {j}", next.frame);
            // Never below the odometry's own σ, never above half the box.
            let s = next.prior_sigma[j];
            assert!(
                s >= odometry[j].min(hi[j] / 2.0) * (1.0 - 1e-12) && s <= hi[j] / 2.0 * (1.0 + 1e-12),
                "axis {j}: {s}"
            );
        }
        let e = next.error.unwrap();
        assert!(e[..3].iter().all(|v| v.abs() < 0.3) && e[3..].iter().all(|v| v.abs() < 1.0), "{e:?}");
    }
    // Without it every frame keeps the configuration's σ.
    let fixed = LocalizeConfig { propagate_prior: false, ..cfg };
    let records =
        localize_sequence(&seq, &mut maps, Some(&loaded), fixed, 2..4, InitialPose::GroundTruth, &Silent).unwrap();
    assert!(records.iter().all(|r| r.prior_sigma == odometry));
}

/// The odometry of `seq` with every step from frame `from` on shortened to `scale` of its length (the speed
/// collapse of a registration that a scene does not constrain along the road).
fn collapsed_odometry(seq: &Sequence, from: usize, scale: f64) -> drlisa::dataset::Odometry {
    use drlisa::se3;
    let mut odometry = drlisa::localize::tracker::read_odometry(seq).unwrap();
    let original = odometry.clone();
    let mut pose = original.rows[0].pose();
    for k in 1..original.rows.len() {
        let mut step = se3::inverse(&original.rows[k - 1].pose()) * original.rows[k].pose();
        let s = if k >= from { scale } else { 1.0 };
        step.w_axis.x *= s;
        step.w_axis.y *= s;
        pose *= step;
        let row = &mut odometry.rows[k];
        (row.x, row.y, row.yaw) = (pose.w_axis.x, pose.w_axis.y, pose.x_axis.y.atan2(pose.x_axis.x));
        (row.vx, row.vy) = (row.vx * s, row.vy * s);
    }
    odometry
}

#[test]
fn the_motion_check_carries_the_localizer_through_an_odometry_that_loses_its_speed() {
    use drlisa::localize::{MotionCheck, PlanarWarpStage, Tracker};
    let (seq, mut maps, loaded) = repeat_map_model();
    let warp = PlanarWarpStage { out_of_plane_stride: 20, out_of_plane_budget: 0, ..PlanarWarpStage::default() };
    let base = LocalizeConfig { azimuth_stride: 4, planar_warp: Some(warp), ..LocalizeConfig::best() };
    // Frames 1–7 on the odometry as computed (the check trusts the localizer's velocity after 5 placed frames),
    // then its speed halves.
    let odometry = collapsed_odometry(&seq, 8, 0.5);
    let run = |cfg: LocalizeConfig, maps: &mut MapContext| {
        let mut tracker = Tracker::with_odometry(&seq, Some(&loaded), cfg, odometry.clone()).unwrap();
        (1..10).map(|k| tracker.step(maps, k, InitialPose::GroundTruth).unwrap()).collect::<Vec<_>>()
    };
    let worst = |records: &[drlisa::localize::FrameRecord]| {
        records.iter().map(|r| r.error.unwrap()[0].abs().max(r.error.unwrap()[1].abs())).fold(0.0, f64::max)
    };
    // Without the check the halved steps put the prior ≈ 1 m a frame behind the radar: the gating rejects
    // what the alignment finds and the estimate follows the odometry away.
    let off = run(LocalizeConfig { motion_check: None, ..base }, &mut maps);
    assert!(worst(&off) > 1.0, "{:?}", off.iter().map(|r| r.error.unwrap()).collect::<Vec<_>>());
    assert!(off.iter().all(|r| r.velocity.is_none()));
    // With it the frames from the collapse on take the localizer's own step, say so, and stay on the road.
    let on = run(base, &mut maps);
    assert!(worst(&on) < 0.2, "{:?}", on.iter().map(|r| r.error.unwrap()).collect::<Vec<_>>());
    for r in on.iter().filter(|r| r.frame >= 8) {
        assert!(r.reasons.iter().any(|s| s.starts_with("motion check:")), "frame {}: {:?}", r.frame, r.reasons);
        let v = r.velocity.expect("the constant-velocity step's velocity");
        // The localizer's speed, not the odometry's halved one.
        let odo = odometry.find(r.radar_us).unwrap();
        assert!(v[0].hypot(v[1]) > 1.5 * odo.vx.hypot(odo.vy), "frame {}: {v:?}", r.frame);
    }
    let summary = drlisa::localize::tracker::Summary::new("small", &base, &on, 1.0);
    let used = on.iter().filter(|r| r.velocity.is_some()).count();
    assert_eq!(summary.motion_check_frames, Some(used));
    assert!(summary.to_string().contains(&format!("replaced the odometry's in {used} of")), "{summary}");
    // A frame re-run after its two predecessors' records (the viewer's re-localization) comes out as in the run,
    // its scan prepared with the record's velocity.
    let mut again = Tracker::with_odometry(&seq, Some(&loaded), base, odometry.clone()).unwrap();
    let last = on.last().unwrap();
    let history = &on[on.len() - 1 - Tracker::history_needed(&base)..on.len() - 1];
    again.resume_after(&maps, history);
    let r = again.step(&mut maps, last.frame, InitialPose::GroundTruth).unwrap();
    assert_eq!((r.estimate, r.velocity), (last.estimate, last.velocity));
    let v = last.velocity.unwrap();
    again.set_scan_velocity(Some((last.frame, v)));
    assert_eq!(
        again.measured_scan(last.frame).unwrap().1.delta,
        again.measured_scan_moving(last.frame, &v).unwrap().1.delta
    );
    // With the yaw acceleration the scans are compensated with the yaw rate changing through the sweep: the
    // azimuths away from the reference turn by more or less than under the constant rate.
    let tracker = |cfg| Tracker::with_odometry(&seq, Some(&loaded), cfg, odometry.clone()).unwrap();
    let turning = tracker(LocalizeConfig { yaw_acceleration: true, ..base });
    let plain = tracker(LocalizeConfig { yaw_acceleration: false, ..base });
    let differs = (2..8).any(|k| {
        let (a, b) = (turning.measured_scan(k).unwrap().1, plain.measured_scan(k).unwrap().1);
        assert_eq!(a.waveforms, b.waveforms, "frame {k}: only the intra-scan motion changes");
        a.delta.iter().zip(&b.delta).any(|(x, y)| drlisa::se3::max_abs_diff4(x, y) > 1e-9)
    });
    assert!(differs);
    // A threshold must be a positive length.
    let bad = MotionCheck { threshold_m: 0.0, ..MotionCheck::default() };
    assert!(LocalizeConfig { motion_check: Some(bad), ..base }.validate().is_err());
    assert!("x".parse::<MotionCheck>().is_err());
}
