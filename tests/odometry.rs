//! `drlisa odometry` on simulated drives: its files as pyboreas reads them, its accuracy against the ground
//! truth with and without the gyro, a stationary start, and bad input (a corrupt scan, a gyro with NaN rows and
//! a gap) flagged without a NaN pose.

use crate::common;

use drlisa::dataset::{Odometry, Sequence};
use drlisa::odometry::{self, Gyro, OdometryConfig};
use drlisa::progress::Silent;
use drlisa::se3;
use drlisa::sim::{Route, SimConfig, simulate};
use std::process::Command;

fn drive(dir: &std::path::Path, cfg: SimConfig) -> std::path::PathBuf {
    simulate(&cfg, dir, &Silent).unwrap().teach
}

fn small(route: Route, seed: u64, frames: usize) -> SimConfig {
    let mut cfg = SimConfig { route, seed, frames, repeats: 0, ..SimConfig::default() };
    cfg.lidar.rate_hz = 0.5;
    cfg.lidar.columns = 64;
    cfg.lidar.beams = 16;
    cfg
}

/// Translation error of the last frame relative to the first, as a fraction of the path, and the yaw error (°).
fn end_error(seq: &Sequence, odo: &Odometry) -> (f64, f64) {
    let gt = seq.radar_poses.as_ref().unwrap();
    let first = gt.rows.first().unwrap().pose();
    let last = gt.rows.last().unwrap().pose();
    let truth = se3::inverse(&first) * last;
    let path: f64 =
        gt.rows.windows(2).map(|w| (se3::translation(&w[1].pose()) - se3::translation(&w[0].pose())).length()).sum();
    let est = odo.rows.last().unwrap().pose();
    let e = se3::inverse(&truth) * est;
    let t = se3::translation(&e);
    let c = se3::rotation(&e);
    (t.truncate().length() / path, c.col(0).y.atan2(c.col(0).x).to_degrees())
}

#[test]
fn odometry_command_writes_what_pyboreas_reads_and_tracks_the_drive() {
    let dir = tempfile::tempdir().unwrap();
    let teach = drive(&dir.path().join("sim"), small(Route::Suburbs, 41, 48));
    let out = dir.path().join("odo");
    for gyro in ["auto", "off"] {
        let o = Command::new(env!("CARGO_BIN_EXE_drlisa"))
            .args(["odometry", "--seq"])
            .arg(&teach)
            .arg("--out")
            .arg(out.join(gyro))
            .args(["--gyro", gyro])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{stdout}{}", String::from_utf8_lossy(&o.stderr));
        let with = if gyro == "auto" { "48 with the gyro" } else { "0 with the gyro" };
        assert!(stdout.contains(with), "{stdout}");
        let name = teach.file_name().unwrap().to_str().unwrap();
        let odo = Odometry::read(&out.join(gyro).join(format!("{name}.csv"))).unwrap();
        let seq = Sequence::open(&teach).unwrap();
        assert_eq!(odo.rows.len(), 48);
        let (t, yaw) = end_error(&seq, &odo);
        assert!(t < 0.01 && yaw.abs() < 0.3, "gyro {gyro}: end error {:.2} % of the path, yaw {yaw:.3}°", 100.0 * t);
        let frames = std::fs::read_to_string(out.join(gyro).join(format!("{name}.frames.csv"))).unwrap();
        assert_eq!(frames.lines().count(), 49);
        // pyboreas reads the result rows: the first is the identity, the stamps are the frames'.
        let text = common::run_python(
            r#"
import sys
from pyboreas.utils.odometry import read_traj_file
poses, times = read_traj_file(sys.argv[1])
print(len(poses), abs(poses[0] - __import__("numpy").eye(4)).max(), times[0])
"#,
            &[out.join(gyro).join(format!("{name}.txt")).to_str().unwrap()],
        );
        let v: Vec<&str> = text.split_whitespace().collect();
        assert_eq!(v[0], "48");
        assert!(v[1].parse::<f64>().unwrap() < 1e-12);
        assert_eq!(v[2].parse::<i64>().unwrap(), seq.radar[0].timestamp_us);
    }
    // `localize` reuses a run for the same settings and says so; the dataset folder is never written.
    let o = Command::new(env!("CARGO_BIN_EXE_drlisa"))
        .args(["odometry", "--seq"])
        .arg(&teach)
        .arg("--out")
        .arg(&teach)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("never writes into a dataset"));
    let seq = Sequence::open(&teach).unwrap();
    let run = odometry::load_or_compute(&seq, &OdometryConfig::default(), true, &out.join("auto"), &Silent).unwrap();
    assert!(run.reused);
}

#[test]
fn stationary_start_corrupt_scan_and_a_gappy_gyro_are_flagged_not_fatal() {
    let dir = tempfile::tempdir().unwrap();
    // The real Boreas drive from 6 s in: standing still for 6 s, then pulling away.
    let mut cfg = small(Route::Suburbs, 43, 64);
    cfg.trajectory = Some(drlisa::sim::recorded::TrajectorySource {
        path: common::real_boreas().join("applanix/radar_poses.csv"),
        start_s: 6.0,
    });
    let teach = drive(&dir.path().join("sim"), cfg);
    // A corrupt scan in the middle, and NaN rows plus a 0.3 s gap in the gyro over another frame.
    let seq = Sequence::open(&teach).unwrap();
    std::fs::write(&seq.radar[40].path, b"\x89PNG not really").unwrap();
    let gyro_path = teach.join(odometry::gyro::RELATIVE_PATH);
    let text = std::fs::read_to_string(&gyro_path).unwrap();
    let t50 = seq.radar[50].timestamp_us * 1000;
    let kept: Vec<&str> = text
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            let t: i64 = l.split(',').next().unwrap().parse().unwrap_or(0);
            *i == 0 || (t - t50).abs() >= 150_000_000
        })
        .map(|(_, l)| l)
        .collect();
    std::fs::write(&gyro_path, kept.join("\n")).unwrap();
    // Rewrite every 97th row's wx as NaN explicitly (7 columns kept).
    let text = std::fs::read_to_string(&gyro_path).unwrap();
    let rows: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i > 0 && i % 97 == 0 {
                let mut f: Vec<&str> = l.split(',').collect();
                f[1] = "NaN";
                f.join(",")
            } else {
                l.to_string()
            }
        })
        .collect();
    std::fs::write(&gyro_path, rows.join("\n")).unwrap();

    let seq = Sequence::open(&teach).unwrap();
    let gyro = Gyro::for_sequence(&seq).unwrap().unwrap();
    assert!(gyro.skipped_rows > 10);
    let (odo, frames) = odometry::estimate(&seq, &OdometryConfig::default(), Some(&gyro), &Silent).unwrap();
    assert!(odo.rows.iter().all(|r| [r.x, r.y, r.yaw, r.vx, r.vy, r.omega].iter().all(|v| v.is_finite())));
    let stamp = seq.radar[40].timestamp_us.to_string();
    assert!(frames[40].predicted && frames[40].problem.contains(&stamp), "{:?}", frames[40]);
    assert!(frames[50].problem.contains("gyro"), "{:?}", frames[50]);
    assert!(frames[..10].iter().skip(1).all(|f| f.standstill), "the first frames stand still");
    assert!(frames[20..].iter().any(|f| !f.standstill));
    assert!(frames.last().unwrap().gyro_bias != 0.0, "the bias was estimated while standing still");
    let (t, yaw) = end_error(&seq, &odo);
    assert!(t < 0.02 && yaw.abs() < 0.5, "end error {:.2} % of the path, yaw {yaw:.3}°", 100.0 * t);
}

/// A scan with repeated, out-of-order or missing azimuth stamps is refused by the scan preparation with the
/// reason (the estimator flags the frame and continues on the prediction); a well-formed one is prepared.
#[test]
fn bad_azimuth_stamps_are_named() {
    use drlisa::odometry::scan::PreparedScan;
    let cfg = OdometryConfig::default();
    let good = common::radar_scan(common::T0_US, 3000, 1);
    let prepare = |png: &drlisa::dataset::RadarPng| PreparedScan::new(png, 0.04381, -0.31, &cfg).map(|_| ());
    assert!(prepare(&good).is_ok());
    let mut repeated = good.clone();
    repeated.timestamps_us[10] = repeated.timestamps_us[9];
    assert!(prepare(&repeated).unwrap_err().contains("not increasing"));
    let mut backwards = good.clone();
    backwards.timestamps_us.swap(20, 21);
    assert!(prepare(&backwards).unwrap_err().contains("not increasing"));
    let mut missing = good.clone();
    for t in missing.timestamps_us[200..].iter_mut() {
        *t += 50_000;
    }
    assert!(prepare(&missing).unwrap_err().contains("rows missing"));
}
