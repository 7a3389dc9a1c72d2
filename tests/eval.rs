//! `drlisa eval` prints the RMSE that pyboreas `eval_local` prints for the same files.

use crate::common;

use drlisa::dataset::{LocalizationResults, PoseTable, ResultRow, Sequence};
use drlisa::progress::Silent;
use drlisa::se3;
use drlisa::sim::rng::Rng;
use drlisa::sim::{Route, SimConfig, simulate};

#[test]
fn eval_matches_pyboreas_eval_local() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = SimConfig { route: Route::Farm, seed: 31, frames: 12, repeats: 2, ..SimConfig::default() };
    cfg.radar.bins = 300;
    cfg.lidar.columns = 64;
    cfg.lidar.beams = 16;
    let out = simulate(&cfg, &dir.path().join("sim"), &Silent).unwrap();
    // pyboreas wants boreas-20* names: link the sequences under such names.
    let gt = dir.path().join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    let (teach, repeats) = ("boreas-2024-12-04-00-00", ["boreas-2024-12-05-00-00", "boreas-2024-12-06-00-00"]);
    std::os::unix::fs::symlink(&out.teach, gt.join(teach)).unwrap();
    let pred = dir.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    let ref_table = PoseTable::read(&out.teach.join("applanix/lidar_poses.csv")).unwrap();
    let mut rng = Rng::new(4);
    for (k, name) in repeats.iter().enumerate() {
        std::os::unix::fs::symlink(&out.repeats[k], gt.join(name)).unwrap();
        let seq = Sequence::open(&out.repeats[k]).unwrap();
        let rows = seq
            .radar_poses
            .as_ref()
            .unwrap()
            .rows
            .iter()
            .map(|g| {
                // Reference: the teach lidar frame nearest in position; prediction: truth with a known error.
                let s1 = ref_table
                    .rows
                    .iter()
                    .min_by(|a, b| {
                        let d =
                            |r: &drlisa::dataset::PoseRecord| (r.easting - g.easting).hypot(r.northing - g.northing);
                        d(a).total_cmp(&d(b))
                    })
                    .unwrap();
                let truth = se3::inverse(&s1.pose()) * g.pose();
                let eps = [
                    0.1 * rng.normal(),
                    0.2 * rng.normal(),
                    0.05 * rng.normal(),
                    0.004 * rng.normal(),
                    0.003 * rng.normal(),
                    0.002 * rng.normal(),
                ];
                ResultRow {
                    radar_us: g.time_us,
                    ref_lidar_us: s1.time_us,
                    t_s1_s2: se3::se3_exp(&eps) * truth,
                    inv_cov: None,
                }
            })
            .collect();
        LocalizationResults { rows }.write(&pred.join(format!("{name}.txt"))).unwrap();
    }
    let ours = drlisa::eval::evaluate(&pred, &gt, teach).unwrap();
    println!("{ours}");
    let printed = common::run_python(
        r#"
import sys
from pyboreas.eval.localization import eval_local
eval_local(sys.argv[1], sys.argv[2], sys.argv[3], ref_sensor="lidar", test_sensor="radar", dim=3)
"#,
        &[pred.to_str().unwrap(), gt.to_str().unwrap(), teach],
    );
    // "RMSE: long.: a m lat.: b m vert.: c m roll: d deg pitch: e deg yaw: f deg", per sequence then overall.
    let numbers = |line: &str| -> Vec<f64> { line.split_whitespace().filter_map(|w| w.parse::<f64>().ok()).collect() };
    let lines: Vec<&str> = printed.lines().filter(|l| l.contains("RMSE: long.")).collect();
    assert_eq!(lines.len(), 3, "{printed}");
    let check = |theirs: Vec<f64>, r: &drlisa::eval::Rmse| {
        let o = [r.longitudinal_m, r.lateral_m, r.vertical_m, r.roll_deg, r.pitch_deg, r.yaw_deg];
        for (a, b) in theirs.iter().zip(o) {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1e-3), "pyboreas {a} vs drlisa {b}\n{printed}");
        }
    };
    for (k, s) in ours.sequences.iter().enumerate() {
        check(numbers(lines[k]), &s.rmse);
    }
    check(numbers(lines[2]), &ours.overall);
    assert!(ours.overall.lateral_m > 0.05 && ours.overall.lateral_m < 0.5);
}

/// `drlisa eval --odometry` prints the drift that pyboreas' odometry evaluation computes for a radar result, on
/// the real Boreas trajectory (18.6 min, its stops and turns) with a prediction that drifts in scale and heading.
#[test]
fn odometry_drift_matches_pyboreas_eval_odom() {
    use drlisa::dataset::odometry::{Odometry, OdometryRecord};
    let dir = tempfile::tempdir().unwrap();
    let name = "boreas-2021-08-05-13-34";
    let gt_root = dir.path().join("gt");
    let src = common::real_boreas().join("applanix/radar_poses.csv");
    std::fs::create_dir_all(gt_root.join(name).join("applanix")).unwrap();
    std::fs::copy(&src, gt_root.join(name).join("applanix/radar_poses.csv")).unwrap();
    let table = PoseTable::read(&src).unwrap();
    // Planar truth relative to the first frame, then a drifting copy: +0.8 % scale, heading creeping.
    // The radar frame's z points down (roll ≈ π): rounding roll and pitch to multiples of π, as pyboreas does,
    // keeps that.
    let round = |a: f64| (a / std::f64::consts::PI).round() * std::f64::consts::PI;
    let planar = |r: &drlisa::dataset::PoseRecord| {
        let c = se3::yaw_pitch_roll_to_rot(r.heading, round(r.pitch), round(r.roll));
        se3::from_rt(c, glam::DVec3::new(r.easting, r.northing, 0.0))
    };
    let mut rng = Rng::new(9);
    let mut pose = glam::DMat4::IDENTITY;
    let mut rows = Vec::new();
    for (k, r) in table.rows.iter().enumerate() {
        if k > 0 {
            let step = se3::inverse(&planar(&table.rows[k - 1])) * planar(r);
            let (dx, dy, dyaw) = drlisa::sim::odometry::planar(&step);
            let yaw = dyaw + 2e-5 + 1e-4 * rng.normal();
            pose *= se3::from_rt(glam::DMat3::from_rotation_z(yaw), glam::DVec3::new(dx * 1.008, dy * 1.008, 0.0));
        }
        let (x, y, yaw) = drlisa::sim::odometry::planar(&pose);
        rows.push(OdometryRecord { time_us: r.time_us, x, y, yaw, vx: 0.0, vy: 0.0, omega: 0.0 });
    }
    let pred = dir.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    let text = drlisa::odometry::output::pyboreas_text(&Odometry { rows });
    std::fs::write(pred.join(format!("{name}.txt")), text).unwrap();
    let ours = drlisa::eval::odometry::evaluate(&pred, &gt_root).unwrap();
    println!("{ours}");
    let printed = common::run_python(
        r#"
import sys, io, contextlib
from pyboreas.utils.odometry import get_sequences, get_sequence_poses, get_sequence_poses_gt, compute_kitti_metrics
# eval_odom(pred, gt, radar=True) without its plots.
pred, gt = sys.argv[1], sys.argv[2]
seq = get_sequences(pred, ".txt")
T_pred, _, lp = get_sequence_poses(pred, seq)
T_gt, _, lg, crop = get_sequence_poses_gt(gt, seq, 2)
with contextlib.redirect_stdout(io.StringIO()):
    t, r, _ = compute_kitti_metrics(T_gt, T_pred, lg, lp, seq, "", 2, crop)
print(float(t), float(r))
"#,
        &[pred.to_str().unwrap(), gt_root.to_str().unwrap()],
    );
    let v: Vec<f64> = printed.split_whitespace().map(|w| w.parse().unwrap()).collect();
    let (t, r) = (v[0], v[1] * 100.0);
    assert!((t - ours.translation_pct).abs() <= 1e-6 * t.abs(), "pyboreas {t} % vs drlisa {}", ours.translation_pct);
    assert!(
        (r - ours.rotation_deg_per_100m).abs() <= 1e-6 * r.abs(),
        "pyboreas {r} °/100 m vs drlisa {}",
        ours.rotation_deg_per_100m
    );
    assert!(t > 0.5 && t < 3.0, "{t}");
}
