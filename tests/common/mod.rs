//! Helpers shared by the integration tests: a small Boreas-layout sequence written with drlisa's own writers,
//! and the pyboreas Python that judges formats.
#![allow(dead_code)]

use drlisa::dataset::{Calibration, LidarPoint, LidarScan, MiscCalibration, PoseRecord, PoseTable, RadarPng};
use drlisa::se3;
use glam::DVec3;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Stamp of the first radar frame of test sequences: after the resolution upgrade and the chirp byte.
pub const T0_US: i64 = 1_733_300_000_000_000;

/// The real Boreas fixture sequence (ground truth and calibration only).
pub fn real_boreas() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/real-boreas/boreas-2021-08-05-13-34")
}

/// A deterministic scan with alternating chirps and varied power, `bins` wide, stamped around `stamp_us`.
pub fn radar_scan(stamp_us: i64, bins: usize, salt: u64) -> RadarPng {
    let n = 400;
    let dt = 625; // 4 Hz / 400 azimuths
    let t_first = stamp_us - 199 * dt;
    let mut power = Vec::with_capacity(n * bins);
    let mut s = 0x2545_F491_4F6C_DD1Du64 ^ salt;
    for _ in 0..n * bins {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        power.push((s >> 56) as u8);
    }
    RadarPng {
        timestamps_us: (0..n as i64).map(|i| t_first + i * dt).collect(),
        encoders: (0..n as u16).map(|i| i * 14).collect(),
        chirp: (0..n).map(|i| if i % 2 == 0 { 255 } else { 0 }).collect(),
        power,
        bins,
    }
}

/// Writes a small sequence: `radar_frames` scans at 4 Hz, lidar at 10 Hz, straight drive at 10 m/s with a
/// gentle turn, ground-truth poses for both sensors, calibration. Returns the folder.
pub fn write_sequence(root: &Path, name: &str, radar_frames: usize, bins: usize) -> PathBuf {
    let seq = root.join(name);
    let pose_at = |t_us: i64| {
        let t = (t_us - T0_US) as f64 * 1e-6;
        let yaw = 0.05 * t;
        let pos = DVec3::new(623_000.0 + 10.0 * t, 4_848_000.0 + 0.25 * t * t, 150.0 + 0.1 * t);
        (pos, yaw)
    };
    let record = |t_us: i64, roll_offset: f64| {
        let (pos, yaw) = pose_at(t_us);
        PoseRecord {
            time_us: t_us,
            easting: pos.x,
            northing: pos.y,
            altitude: pos.z,
            vel_enu: DVec3::new(10.0, 0.5 * (t_us - T0_US) as f64 * 1e-6, 0.1),
            roll: roll_offset + 0.01,
            pitch: -0.02,
            heading: yaw,
            angvel: DVec3::new(0.001, -0.002, 0.05),
        }
    };
    let mut radar_rows = Vec::new();
    for k in 0..radar_frames {
        let t = T0_US + k as i64 * 250_000;
        radar_scan(t, bins, k as u64).write(&seq.join("radar").join(format!("{t}.png"))).unwrap();
        radar_rows.push(record(t, std::f64::consts::PI));
    }
    let mut lidar_rows = Vec::new();
    let lidar_frames = (radar_frames as f64 * 2.5).ceil() as usize;
    for k in 0..lidar_frames {
        let t = T0_US - 20_000 + k as i64 * 100_000;
        let points = (0..64)
            .map(|i| LidarPoint {
                x: 5.0 + i as f32,
                y: (i as f32 * 0.3).sin() * 4.0,
                z: -1.8,
                intensity: (i % 255) as f32,
                laser_id: (i % 128) as f32,
                time_offset_s: -0.05 + i as f32 / 640.0,
            })
            .collect();
        LidarScan { timestamp_us: t, points }.write(&seq.join("lidar").join(format!("{t}.bin"))).unwrap();
        lidar_rows.push(record(t, 0.0));
    }
    PoseTable { rows: radar_rows }.write(&seq.join("applanix/radar_poses.csv")).unwrap();
    PoseTable { rows: lidar_rows }.write(&seq.join("applanix/lidar_poses.csv")).unwrap();
    Calibration {
        t_radar_lidar: se3::rows4([
            [0.9992278543886064, 0.03928988437170594, 0.0, 0.0],
            [0.03928988437170594, -0.9992278543886064, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.21],
            [0.0, 0.0, 0.0, 1.0],
        ]),
        t_applanix_lidar: se3::se3_exp(&[0.02, -0.01, 0.32, 0.0, 0.0, 0.75]),
        misc: MiscCalibration::default(),
        has_misc: true,
    }
    .write(&seq.join("calib"))
    .unwrap();
    seq
}

/// The Python of the cached pyboreas venv (`make test` sets `DRLISA_PYBOREAS_PYTHON`).
pub fn pyboreas_python() -> PathBuf {
    if let Ok(p) = std::env::var("DRLISA_PYBOREAS_PYTHON") {
        return PathBuf::from(p);
    }
    let cache = std::env::var("DRLISA_CACHE").map(PathBuf::from).unwrap_or_else(|_| {
        let home = std::env::var("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .unwrap_or_else(|_| PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache"));
        home.join("drlisa")
    });
    let p = cache.join("pyboreas-venv/bin/python");
    assert!(
        p.exists(),
        "pyboreas is not installed: run `make test`, or `source scripts/pyboreas-env.sh` before `cargo test` ({} missing)",
        p.display()
    );
    p
}

/// Runs a Python snippet with pyboreas and returns its stdout; panics with its stderr when it fails.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let out = Command::new(pyboreas_python())
        .arg("-c")
        .arg(script)
        .args(args)
        .env("PYTHONWARNINGS", "ignore")
        .output()
        .expect("start python");
    assert!(out.status.success(), "python failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Boreas-like radar orientation (x forward, y right, z down) in a z-up world, pitched nose-up by `pitch_deg`.
pub fn radar_pose(height: f64, pitch_deg: f64) -> glam::DMat4 {
    let boreas = se3::rows3([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]);
    se3::from_rt(glam::DMat3::from_rotation_y(-pitch_deg.to_radians()) * boreas, DVec3::new(0.0, 0.0, height))
}

/// A short simulated world: teach (with its ground-truth map) and one repeat.
pub struct Setup {
    pub _dir: tempfile::TempDir,
    pub out: drlisa::sim::SimOutput,
    pub map_dir: PathBuf,
}

/// One suburban world: a 10-frame teach (with its map) and a 10-frame repeat, shared by the tests.
pub fn small_world() -> &'static Setup {
    use drlisa::map::{MapConfig, PoseSource, build_map};
    use drlisa::progress::Silent;
    use drlisa::sim::{Route, SimConfig, simulate};
    use std::sync::OnceLock;
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mut sim = SimConfig { route: Route::Suburbs, seed: 55, frames: 10, repeats: 1, ..SimConfig::default() };
        sim.lidar.columns = 512;
        sim.lidar.rate_hz = 5.0;
        sim.radar.bins = 2900;
        let out = simulate(&sim, dir.path(), &Silent).unwrap();
        let teach = drlisa::Sequence::open(&out.teach).unwrap();
        let map_dir = dir.path().join("map");
        build_map(&teach, PoseSource::Gt, &MapConfig::default(), &map_dir, &Silent).unwrap();
        Setup { _dir: dir, out, map_dir }
    })
}
