//! The simulator: determinism, Boreas-layout output that pyboreas reads, and the physics the paper relies on
//! (ground returns that move with pitch, Doppler shifts between chirps, real roll and pitch on `farm`).

use crate::common;

use drlisa::dataset::{PoseTable, RadarPng, Sequence};
use drlisa::progress::Silent;
use drlisa::se3;
use drlisa::sim::radar::{BeamQuadrature, FixedMotion, RadarConfig, simulate_scan};
use drlisa::sim::scene::Scene;
use drlisa::sim::world::{GRASS, MaterialMesh, WALL, World, WorldConfig};
use drlisa::sim::{Route, SimConfig, drive, simulate};
use glam::DVec3;
use std::collections::BTreeMap;
use std::path::Path;

fn small(route: Route, seed: u64) -> SimConfig {
    let mut cfg = SimConfig { route, seed, frames: 3, traffic: 3, ..SimConfig::default() };
    cfg.radar.bins = 1200;
    cfg.lidar.columns = 96;
    cfg.lidar.beams = 32;
    cfg.world.terrain_margin_m = 60.0;
    cfg.world.terrain_step_m = 5.0;
    cfg
}

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_different_seed_different_world() {
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    simulate(&small(Route::Suburbs, 5), a.path(), &Silent).unwrap();
    simulate(&small(Route::Suburbs, 5), b.path(), &Silent).unwrap();
    simulate(&small(Route::Suburbs, 6), c.path(), &Silent).unwrap();
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert!(fa.len() > 20, "{} files", fa.len());
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(v == &fb[k], "{k} differs between two runs with the same seed");
    }
    let obj = |d: &Path, s: u64| std::fs::read(d.join(format!("sim-suburbs-s{s}-world/static.obj"))).unwrap();
    assert_ne!(obj(a.path(), 5), obj(c.path(), 6));
}

#[test]
fn generated_sequences_read_in_drlisa_and_pyboreas() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small(Route::Industrial, 2);
    cfg.frames = 4;
    let out = simulate(&cfg, dir.path(), &Silent).unwrap();
    for seq_dir in std::iter::once(&out.teach).chain(&out.repeats) {
        let seq = Sequence::open(seq_dir).unwrap();
        assert_eq!(seq.radar.len(), 4);
        let summary = seq.summary().unwrap();
        assert!(summary.sensors.iter().all(|s| s.frames_without_pose.unwrap_or(0) == 0));
        assert!(summary.radar.as_ref().unwrap().alternating_chirps);
        let odo = drlisa::dataset::Odometry::read(&seq_dir.join(drlisa::sim::SYNTHETIC_ODOMETRY)).unwrap();
        assert_eq!(
            odo.rows.iter().map(|r| r.time_us).collect::<Vec<_>>(),
            seq.radar.iter().map(|f| f.timestamp_us).collect::<Vec<_>>()
        );
    }
    assert!(Sequence::open(&out.teach).unwrap().lidar.len() >= 9);
    assert!(Sequence::open(&out.repeats[0]).unwrap().lidar.is_empty());
    // pyboreas: every radar PNG through load_radar, every pose CSV through read_traj_file_gt2.
    let script = r#"
import sys, glob, os, json, numpy as np
from pyboreas.utils.radar import load_radar
from pyboreas.utils.odometry import read_traj_file_gt2
out = {}
for seq in sys.argv[1:]:
    scans = []
    for f in sorted(glob.glob(os.path.join(seq, "radar", "*.png"))):
        ts, az, chirp, fft, res = load_radar(f)
        scans.append({"t": int(ts[199, 0]), "res": res, "up": int(chirp.sum()), "shape": list(fft.shape),
                      "sum": int(np.round(fft * 255.0).astype(np.int64).sum())})
    poses = {}
    for s in ["radar", "lidar"]:
        p = os.path.join(seq, "applanix", s + "_poses.csv")
        if os.path.exists(p):
            T, t = read_traj_file_gt2(p, dim=3)
            poses[s] = [x.tolist() for x in T]
    out[seq] = {"scans": scans, "poses": poses}
print(json.dumps(out))
"#;
    let args: Vec<String> = std::iter::once(&out.teach).chain(&out.repeats).map(|p| p.display().to_string()).collect();
    let v: serde_json::Value =
        serde_json::from_str(&common::run_python(script, &args.iter().map(String::as_str).collect::<Vec<_>>()))
            .unwrap();
    for seq_dir in std::iter::once(&out.teach).chain(&out.repeats) {
        let seq = Sequence::open(seq_dir).unwrap();
        let entry = &v[seq_dir.display().to_string()];
        let scans = entry["scans"].as_array().unwrap();
        assert_eq!(scans.len(), seq.radar.len());
        for (k, s) in scans.iter().enumerate() {
            let ours = seq.radar_scan(k).unwrap();
            assert_eq!(s["t"].as_i64().unwrap(), seq.radar[k].timestamp_us, "scan stamp is azimuth 199's time");
            assert_eq!(s["res"].as_f64().unwrap(), 0.04381);
            assert_eq!(s["up"].as_u64().unwrap(), 200);
            assert_eq!(s["shape"], serde_json::json!([400, 1200]));
            let zeroed = (2.5f64 / 0.04381).round() as usize;
            let sum: u64 = (0..400).map(|i| ours.power_row(i)[zeroed..].iter().map(|&b| b as u64).sum::<u64>()).sum();
            assert_eq!(s["sum"].as_u64().unwrap(), sum);
        }
        for (sensor, table) in [("radar", &seq.radar_poses), ("lidar", &seq.lidar_poses)] {
            let Some(table) = table else { continue };
            let theirs = entry["poses"][sensor].as_array().unwrap();
            assert_eq!(theirs.len(), table.rows.len());
            for (row, m) in table.rows.iter().zip(theirs) {
                let m: Vec<Vec<f64>> = serde_json::from_value(m.clone()).unwrap();
                let ours = se3::to_rows4(&row.pose());
                for r in 0..4 {
                    for c in 0..4 {
                        assert!((ours[r][c] - m[r][c]).abs() < 1e-9);
                    }
                }
            }
        }
    }
}

/// Range-compensated, power-weighted mean depression angle (degrees) of the ground returns beyond `min_range` of rows within
/// ±`half` rows of `centre`, for a radar `h` m above flat ground: the band's position as an angle.
fn band_depression(clean: &[f32], cfg: &RadarConfig, centre: i64, half: i64, h: f64, min_range: f64) -> f64 {
    let (mut s, mut w) = (0.0, 0.0);
    for di in -half..=half {
        let i = (centre + di).rem_euclid(400) as usize;
        for j in 0..cfg.bins {
            let r = j as f64 * cfg.resolution_m + cfg.range_offset_m;
            if r < min_range {
                continue;
            }
            // Undo the R⁻² spreading so that each depression counts by its beam gain alone.
            let p = clean[i * cfg.bins + j] as f64 * r * r;
            s += p * (h / r).asin().to_degrees();
            w += p;
        }
    }
    s / w
}

#[test]
fn ground_band_moves_with_pitch_as_h_over_sin_depression() {
    for quadrature in [BeamQuadrature::Jittered, BeamQuadrature::RangeSpread] {
        ground_band_moves_with_pitch(quadrature);
    }
}

fn ground_band_moves_with_pitch(beam_quadrature: BeamQuadrature) {
    // Flat ground, nothing else; the beam axis tilted 3° down, the radar 3 m up.
    let ground = MaterialMesh::flat_ground(300.0, GRASS);
    let scene = Scene::default().with(&ground, Vec::new());
    // Full Boreas-RT width (300 m) so the band is not cut by the maximum range, and the fan beam's main lobe
    // alone (sidelobes are tested by eye in the exported scans).
    let cfg = RadarConfig {
        beam_quadrature,
        bins: 6848,
        beam_tilt_deg: -3.0,
        elevation_sidelobe_db: -60.0,
        multipath: false,
        speckle: false,
        ..RadarConfig::default()
    };
    let h = 3.0;
    let band = |pitch: f64, centre: i64| {
        let motion = FixedMotion { pose: common::radar_pose(h, pitch), velocity: DVec3::ZERO };
        let scan = simulate_scan(&cfg, &[&scene], &motion, 1_733_300_000_000_000, 0, 1);
        band_depression(&scan.clean, &cfg, centre, 25, h, 12.0)
    };
    // The band sits where the beam meets the ground, at depression δ₀ with the radar level, i.e. at range
    // h/sin δ₀. Pitching nose-up by p moves it to depression δ₀ − p ahead (range h/sin(δ₀ − p)) and δ₀ + p behind.
    let d0 = band(0.0, 0);
    let mut report = vec![format!(
        "{beam_quadrature:?}, level: band depression {d0:.2}° (h/sin δ = {:.1} m)",
        h / d0.to_radians().sin()
    )];
    for pitch in [1.0, -1.0] {
        for (centre, sign) in [(0i64, -1.0), (200, 1.0)] {
            let expected = d0 + sign * pitch;
            let got = band(pitch, centre);
            report.push(format!(
                "pitch {pitch:+}° {}: depression {got:.2}° (range {:.1} m), predicted {expected:.2}° (range {:.1} m)",
                if centre == 0 { "ahead " } else { "behind" },
                h / got.to_radians().sin(),
                h / expected.to_radians().sin()
            ));
            // Stated tolerance: 0.2° of depression (≈ 6 % of range at these angles).
            assert!((got - expected).abs() < 0.2, "{}", report.join("\n"));
        }
    }
    println!("{}", report.join("\n"));
}

/// Per-bin power of the first `rows` rows, summed over those rows, within `[r0, r1)` m (5 m bands).
fn band_power(clean: &[f32], cfg: &RadarConfig, rows: usize, r0: f64, r1: f64) -> Vec<f64> {
    let mut bands = vec![0.0; ((r1 - r0) / 5.0).ceil() as usize];
    for i in 0..rows {
        for j in 0..cfg.bins {
            let r = j as f64 * cfg.resolution_m + cfg.range_offset_m;
            if (r0..r1).contains(&r) {
                bands[((r - r0) / 5.0) as usize] += clean[i * cfg.bins + j] as f64;
            }
        }
    }
    bands
}

#[test]
fn range_spread_beam_keeps_the_jittered_beams_mean_without_its_sub_ray_noise() {
    // Flat ground 2 m below a level radar, no speckle: all the variation between draws is the quadrature's.
    let ground = MaterialMesh::flat_ground(300.0, GRASS);
    let scene = Scene::default().with(&ground, Vec::new());
    let motion = FixedMotion { pose: common::radar_pose(2.0, 0.0), velocity: DVec3::ZERO };
    let scan = |beam_quadrature, seed| {
        let cfg =
            RadarConfig { beam_quadrature, bins: 2900, multipath: false, speckle: false, ..RadarConfig::default() };
        (simulate_scan(&cfg, &[&scene], &motion, 1_733_300_000_000_000, 0, seed).clean, cfg)
    };
    let rows = 400;
    // The jittered beam's expectation, from 8 draws.
    let seeds = 1..=8u64;
    let mut mean = vec![0.0; 22];
    for seed in seeds.clone() {
        let (clean, cfg) = scan(BeamQuadrature::Jittered, seed);
        for (m, b) in mean.iter_mut().zip(band_power(&clean, &cfg, rows, 10.0, 120.0)) {
            *m += b / seeds.clone().count() as f64;
        }
    }
    let (spread, cfg) = scan(BeamQuadrature::RangeSpread, 1);
    let (spread2, _) = scan(BeamQuadrature::RangeSpread, 2);
    let (jit1, _) = scan(BeamQuadrature::Jittered, 1);
    let (jit2, _) = scan(BeamQuadrature::Jittered, 2);
    let bands = band_power(&spread, &cfg, rows, 10.0, 120.0);
    let mut report = Vec::new();
    let mut worst: f64 = 0.0;
    for (k, (s, m)) in bands.iter().zip(&mean).enumerate() {
        let ratio = s / m;
        report.push(format!("{:>3}–{:>3} m: range-spread / jittered mean {ratio:.3}", 10 + 5 * k, 15 + 5 * k));
        worst = worst.max((ratio - 1.0).abs());
    }
    // Bin-level disagreement of two draws (different azimuth jitter; the jittered beam also its elevations) on
    // one row's ground at 20–80 m: the median of |a − b| / (a + b).
    let disagreement = |a: &[f32], b: &[f32]| {
        let lo = ((20.0 - cfg.range_offset_m) / cfg.resolution_m) as usize;
        let hi = ((80.0 - cfg.range_offset_m) / cfg.resolution_m) as usize;
        let mut d: Vec<f64> = (lo..hi).map(|j| ((a[j] - b[j]).abs() / (a[j] + b[j]).max(1e-30)) as f64).collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let (d_spread, d_jit) = (disagreement(&spread, &spread2), disagreement(&jit1, &jit2));
    report.push(format!(
        "median bin disagreement of two draws, 20–80 m: range-spread {d_spread:.4}, jittered {d_jit:.4}"
    ));
    println!("{}", report.join("\n"));
    // Stated tolerances: every 5 m band's power within 6 % of the jittered expectation (measured at most 4.4 %,
    // the expectation itself from 8 draws); two range-spread draws agree to 1 % per bin (measured: exactly, as
    // the column weights are scaled to the beam's integral), where two jittered ones differ by over 20 %.
    assert!(worst < 0.06, "{}", report.join("\n"));
    assert!(d_spread < 0.01 && d_jit > 0.2, "{}", report.join("\n"));
}

#[test]
fn doppler_shifts_up_and_down_chirps_by_two_beta_v_over_res() {
    // A wall 40 m ahead, the radar moving forward at 15 m/s.
    let mut wall = MaterialMesh::default();
    wall.add_box(DVec3::new(40.0, 0.0, -20.0), 0.0, DVec3::new(0.5, 60.0, 40.0), WALL);
    let scene = Scene::default().with(&wall, Vec::new());
    let cfg = RadarConfig { multipath: false, speckle: false, ..RadarConfig::default() };
    let v = 15.0;
    let scan = simulate_scan(
        &cfg,
        &[&scene],
        &FixedMotion { pose: common::radar_pose(0.0, 0.0), velocity: DVec3::new(v, 0.0, 0.0) },
        1_733_300_000_000_000,
        0,
        1,
    );
    // Power-weighted centroid of the wall return per row, up- minus down-chirp rows near azimuth 0.
    let centroid = |i: usize| {
        let row = &scan.clean[i * cfg.bins..(i + 1) * cfg.bins];
        let (mut s, mut w) = (0.0, 0.0);
        for (j, p) in row.iter().enumerate().skip(800).take(400) {
            s += j as f64 * *p as f64;
            w += *p as f64;
        }
        s / w
    };
    let (mut up, mut down) = (Vec::new(), Vec::new());
    for i in (0..6).chain(394..400) {
        let c = centroid(i);
        if scan.png.is_up_chirp(i) { up.push(c) } else { down.push(c) }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let shift = mean(&down) - mean(&up);
    let expected = 2.0 * cfg.doppler_beta * v / cfg.resolution_m;
    println!("down − up chirp shift {shift:.2} bins, 2βv/res = {expected:.2} bins");
    // Rows near azimuth 0 see v·û ≈ v·cos(a) with |a| ≤ 5°: within 0.5 bin of the boresight value.
    assert!((shift - expected).abs() < 0.5, "{shift} vs {expected}");
}

#[test]
fn farm_drives_have_several_degrees_of_roll_and_pitch() {
    let world = World::generate(
        Route::Farm,
        3,
        800.0,
        &WorldConfig { terrain_margin_m: 30.0, terrain_step_m: 10.0, ..Default::default() },
    );
    let d = drive::Drive::plan(&world, drive::DriveConfig::default(), 1_733_300_000_000_000, 45.0, 3);
    let (mut roll, mut pitch) = (Vec::new(), Vec::new());
    for k in 0..90 {
        let t = d.vehicle_pose(&world, 1_733_300_000_000_000 + k * 500_000);
        let c = se3::rotation(&t);
        pitch.push(c.col(0).z.asin().to_degrees());
        roll.push(c.col(1).z.asin().to_degrees());
    }
    let span = |v: &[f64]| v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min);
    println!("farm: pitch span {:.1}°, roll span {:.1}°", span(&pitch), span(&roll));
    assert!(span(&pitch) > 3.0 && span(&roll) > 2.0);

    // A rural road: a pole line on one side every 35–50 m, fence lines of posts 3–4 m apart.
    let mut poles: Vec<&drlisa::sim::world::Object> =
        world.objects.iter().filter(|o| o.kind == "utility pole").collect();
    poles.sort_by(|a, b| a.s.total_cmp(&b.s));
    let len = world.road.length();
    println!("farm: {} utility poles along {len:.0} m", poles.len());
    assert!(poles.len() as f64 >= len / 50.0 - 3.0, "{} poles", poles.len());
    assert!(poles.iter().all(|p| p.lateral.signum() == poles[0].lateral.signum()), "poles on one side");
    assert!(poles.windows(2).all(|w| w[1].s - w[0].s >= 35.0 - 1e-9 && w[1].s - w[0].s <= 100.0));
    let posts: Vec<f64> = world.objects.iter().filter(|o| o.kind == "fence post").map(|o| o.s).collect();
    let close = posts.windows(2).filter(|w| (w[1] - w[0]).abs() <= 4.0 + 1e-9).count();
    println!("farm: {} fence posts, {close} of them 3–4 m after the previous one", posts.len());
    assert!(close > 50, "{close} fence posts in lines");
    // Without them, the same world otherwise: the objects before them are the same ones.
    let bare = World::generate(
        Route::Farm,
        3,
        800.0,
        &WorldConfig { terrain_margin_m: 30.0, terrain_step_m: 10.0, rural_roadside: false },
    );
    assert!(bare.objects.iter().all(|o| o.kind != "utility pole"));
    assert_eq!(bare.objects.len(), world.objects.len() - poles.len() - (posts.len() - bare_posts(&bare)));
    assert!(bare.objects.iter().zip(&world.objects).all(|(a, b)| a.kind == b.kind && a.position == b.position));
}

fn bare_posts(w: &World) -> usize {
    w.objects.iter().filter(|o| o.kind == "fence post").count()
}

#[test]
fn repeat_poses_differ_from_teach_by_a_lateral_offset() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small(Route::Suburbs, 9);
    cfg.frames = 6;
    let out = simulate(&cfg, dir.path(), &Silent).unwrap();
    let teach = PoseTable::read(&out.teach.join("applanix/radar_poses.csv")).unwrap();
    let repeat = PoseTable::read(&out.repeats[0].join("applanix/radar_poses.csv")).unwrap();
    let first = RadarPng::read(&Sequence::open(&out.repeats[0]).unwrap().radar[0].path).unwrap();
    assert_eq!(first.bins, 1200);
    // Both drives follow the same road: each repeat position is within a lane width of the teach path.
    for r in &repeat.rows {
        let d = teach
            .rows
            .iter()
            .map(|t| ((r.easting - t.easting).powi(2) + (r.northing - t.northing).powi(2)).sqrt())
            .fold(f64::MAX, f64::min);
        assert!(d < 6.0, "repeat strays {d} m from the teach path");
    }
}

/// The real Boreas drive in the fixtures (pyboreas test data, see tests/fixtures/real-boreas/README.md).
const REAL_RADAR_POSES: &str = "tests/fixtures/real-boreas/boreas-2021-08-05-13-34/applanix/radar_poses.csv";

/// The recorded (easting, northing, heading, yaw rate) at `t_us` µs after its first row, linearly interpolated
/// (heading on the circle).
fn recorded_at(table: &PoseTable, t_us: i64) -> (f64, f64, f64, f64) {
    let t0 = table.rows[0].time_us;
    let i = table.rows.partition_point(|r| r.time_us - t0 < t_us).clamp(1, table.rows.len() - 1);
    let (a, b) = (&table.rows[i - 1], &table.rows[i]);
    let u = ((t_us - (a.time_us - t0)) as f64 / (b.time_us - a.time_us) as f64).clamp(0.0, 1.0);
    let dh = (b.heading - a.heading + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let lerp = |x: f64, y: f64| x + (y - x) * u;
    (lerp(a.easting, b.easting), lerp(a.northing, b.northing), a.heading + dh * u, lerp(a.angvel.z, b.angvel.z))
}

#[test]
fn a_recorded_trajectory_is_retraced_with_its_speed_profile() {
    use drlisa::sim::recorded::TrajectorySource;
    let real = PoseTable::read(Path::new(REAL_RADAR_POSES)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small(Route::Suburbs, 4);
    // 36–39 s into the drive: slowing from 6.5 to 3.3 m/s into a left turn at an intersection, 0.75 rad/s.
    cfg.frames = 12;
    cfg.trajectory = Some(TrajectorySource { path: REAL_RADAR_POSES.into(), start_s: 36.0 });
    let out = simulate(&cfg, dir.path(), &Silent).unwrap();
    let teach = Sequence::open(&out.teach).unwrap();
    let sim: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.teach.join("sim.json")).unwrap()).unwrap();
    let t0 = sim["sequences"][0]["t0_us"].as_i64().unwrap();
    let poses = PoseTable::read(&out.teach.join("applanix/radar_poses.csv")).unwrap();
    assert_eq!(poses.rows.len(), 12);
    let (mut worst_m, mut worst_deg) = (0.0f64, 0.0f64);
    for r in &poses.rows {
        // Simulated time t after the drive's start is the recording's 36 s + t.
        let (e, n, h, _) = recorded_at(&real, 36_000_000 + r.time_us - t0);
        worst_m = worst_m.max(((r.easting - e).powi(2) + (r.northing - n).powi(2)).sqrt());
        let dh = (r.heading - h + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        worst_deg = worst_deg.max(dh.abs().to_degrees());
    }
    println!("teach radar vs the recording: ≤ {worst_m:.3} m, heading ≤ {worst_deg:.2}°");
    // Where the recording was (ENU), within the lane wander (±0.22 m); the heading within the two radars'
    // mounting difference (≈ 2.5°) and the road's sampling — 8° off before the vehicle trailed its sensor.
    assert!(worst_m < 0.3, "{worst_m} m");
    assert!(worst_deg < 5.5, "{worst_deg}°");
    // The turn's yaw rate is the recording's (both radars' z points down): 0.05 rad/s RMS at the frames with a
    // smooth (Catmull–Rom) path between the rows; straight lines between the 4 Hz rows turned the body in steps,
    // 0.19 rad/s RMS.
    let rate_rms = (poses
        .rows
        .iter()
        .map(|r| (r.angvel.z - recorded_at(&real, 36_000_000 + r.time_us - t0).3).powi(2))
        .sum::<f64>()
        / poses.rows.len() as f64)
        .sqrt();
    println!("yaw rate against the recording: {rate_rms:.3} rad/s RMS");
    assert!(rate_rms < 0.12, "{rate_rms} rad/s");
    // … and changes smoothly in between the frames: every 50 ms along the road, by < 0.2 rad/s (0.115 here; the
    // recorded positions alone wiggle the path's direction by ±0.1 rad/s at this turn's 0.85 m row spacing).
    // Straight lines between the 4 Hz rows fail the check above instead (0.19 rad/s RMS).
    let path = drlisa::sim::recorded::RecordedPath::from_table(&real, 36.0, 4.0, -1.9, 4.0, 0.6).unwrap();
    let rates: Vec<f64> = (0..60)
        .map(|k| {
            let (a, b) = (k as f64 * 0.05, (k + 1) as f64 * 0.05);
            let (ha, hb) = (path.road.heading(path.arc_length(a)), path.road.heading(path.arc_length(b)));
            ((hb - ha + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI) / 0.05
        })
        .collect();
    let jump = rates.windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0, f64::max);
    println!(
        "yaw rate steps every 50 ms ≤ {jump:.3} rad/s (rate up to {:.2})",
        rates.iter().fold(0.0f64, |m, r| m.max(r.abs()))
    );
    assert!(jump < 0.2, "{rates:?}");
    // The speed profile: the distance between the first and the last frame is the recording's.
    let path = |rows: &[(f64, f64)]| rows.windows(2).map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1)).sum::<f64>();
    let sim_path: Vec<(f64, f64)> = poses.rows.iter().map(|r| (r.easting, r.northing)).collect();
    let real_path: Vec<(f64, f64)> = poses
        .rows
        .iter()
        .map(|r| {
            let (e, n, _, _) = recorded_at(&real, 36_000_000 + r.time_us - t0);
            (e, n)
        })
        .collect();
    let (ds, dr) = (path(&sim_path), path(&real_path));
    assert!((ds - dr).abs() < 0.03 * dr, "simulated {ds} m, recorded {dr} m");
    assert_eq!(teach.radar.len(), 12);
    assert!(!teach.lidar.is_empty());
    // What the recording cannot give is named with the file.
    let mut late = cfg.clone();
    late.trajectory = Some(TrajectorySource { path: REAL_RADAR_POSES.into(), start_s: 1e4 });
    let e = simulate(&late, dir.path(), &Silent).unwrap_err().to_string();
    assert!(e.contains("radar_poses.csv") && e.contains("spans"), "{e}");
    let missing = tempfile::tempdir().unwrap();
    let mut gone = cfg.clone();
    gone.trajectory = Some(TrajectorySource { path: missing.path().join("poses.csv"), start_s: 0.0 });
    let e = simulate(&gone, missing.path(), &Silent).unwrap_err().to_string();
    assert!(e.contains("poses.csv"), "{e}");
    let nan = missing.path().join("nan.csv");
    let mut text = std::fs::read_to_string(REAL_RADAR_POSES).unwrap();
    let second_row = text.lines().nth(2).unwrap().to_string();
    let broken: Vec<String> =
        second_row.split(',').enumerate().map(|(i, f)| if i == 1 { "NaN".into() } else { f.into() }).collect();
    text = text.replacen(&second_row, &broken.join(","), 1);
    std::fs::write(&nan, text).unwrap();
    let mut bad = cfg.clone();
    bad.trajectory = Some(TrajectorySource { path: nan.clone(), start_s: 36.0 });
    let e = simulate(&bad, missing.path(), &Silent).unwrap_err().to_string();
    assert!(e.contains("nan.csv") && e.contains("line 3") && e.contains("NaN"), "{e}");
}

/// The lag (bins) that best aligns `b`'s rows with `a`'s over rows `rows`, within ±`max` bins.
fn best_lag(a: &[f32], b: &[f32], bins: usize, rows: impl Iterator<Item = usize> + Clone, max: i64) -> i64 {
    // Square roots: strong returns matter, the empty bins add nothing.
    let ln = |p: f32| (p as f64).sqrt();
    (-max..=max)
        .max_by(|&l1, &l2| {
            let score = |l: i64| {
                let mut s = 0.0;
                for i in rows.clone() {
                    for j in 0..bins as i64 {
                        let jb = j + l;
                        if (0..bins as i64).contains(&jb) {
                            s += ln(a[i * bins + j as usize]) * ln(b[i * bins + jb as usize]);
                        }
                    }
                }
                s
            };
            score(l1).total_cmp(&score(l2))
        })
        .unwrap()
}

#[test]
fn the_oracle_re_renders_recorded_scans_and_moves_them_with_the_pose() {
    use drlisa::sim::oracle::Oracle;
    let dir = tempfile::tempdir().unwrap();
    let out = simulate(&small(Route::Suburbs, 9), dir.path(), &Silent).unwrap();
    let seq_dir = &out.repeats[0];
    let seq = Sequence::open(seq_dir).unwrap();
    let oracle = Oracle::open(seq_dir).unwrap();
    let zero = [0.0; 6];
    for k in 0..seq.radar.len() {
        assert_eq!(oracle.stamp(k), seq.radar[k].timestamp_us);
        assert!(oracle.scan(k, &zero).power == seq.radar_scan(k).unwrap().power, "frame {k} differs");
    }
    // ε = +0.5 m in x moves map points 0.5 m ahead in the radar frame: ranges grow ahead and shrink behind.
    let (at, moved) = (oracle.render(1, &zero), oracle.render(1, &[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]));
    let bins = at.png.bins;
    let shift = 0.5 / 0.04381;
    let ahead = (0..400).filter(|i| !(12..388).contains(i));
    let behind = 188..212;
    let (la, lb) =
        (best_lag(&at.clean, &moved.clean, bins, ahead, 20), best_lag(&at.clean, &moved.clean, bins, behind, 20));
    // Within 3 bins: surfaces that run along x (curbs, the road's edges) keep their ranges and pull the lag
    // towards 0 (10 and −9 bins here).
    assert!((la as f64 - shift).abs() <= 3.0, "ahead: lag {la} bins, expected ≈ {shift:.1}");
    assert!((lb as f64 + shift).abs() <= 3.0, "behind: lag {lb} bins, expected ≈ −{shift:.1}");
    // Fresh speckle draws differ from each other and from the recording.
    let draws = oracle.draws(1, &zero, 2);
    let recorded = seq.radar_scan(1).unwrap();
    assert!(draws[0].power != draws[1].power && draws[0].power != recorded.power);
    assert_eq!(draws[0].timestamps_us, recorded.timestamps_us);
    // Not a simulated drive, or one the configuration does not name: clear errors.
    let err = Oracle::open(dir.path()).err().unwrap().to_string();
    assert!(err.contains("sim.json"), "{err}");
    let renamed = dir.path().join("renamed");
    std::fs::rename(seq_dir, &renamed).unwrap();
    let err = Oracle::open(&renamed).err().unwrap().to_string();
    assert!(err.contains("no drive named `renamed`"), "{err}");
}
