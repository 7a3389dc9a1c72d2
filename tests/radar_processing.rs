//! Radar preprocessing on simulated scans: the filter against a numpy/scipy reference, target energy kept and
//! clutter removed, Doppler alignment of up- and down-chirps, CFAR on known targets.

use crate::common;

use drlisa::radar::{CfarConfig, FilterConfig, PolarScan, correct_ranges, extract_points, preprocess};
use drlisa::sim::radar::{FixedMotion, RadarConfig, SimulatedScan, simulate_scan};
use drlisa::sim::scene::Scene;
use drlisa::sim::world::{GRASS, METAL, MaterialMesh, WALL};
use glam::DVec3;

const T0: i64 = 1_733_300_000_000_000;

/// Flat ground with walls, boxes and poles around the radar (2 m up, level).
fn street() -> (MaterialMesh, Vec<(DVec3, f64)>) {
    let mut m = MaterialMesh::flat_ground(200.0, GRASS);
    m.add_box(DVec3::new(30.0, 18.0, 0.0), 0.3, DVec3::new(12.0, 8.0, 6.0), WALL);
    m.add_box(DVec3::new(-25.0, -20.0, 0.0), -0.5, DVec3::new(15.0, 10.0, 7.0), WALL);
    m.add_box(DVec3::new(55.0, -30.0, 0.0), 1.0, DVec3::new(20.0, 6.0, 8.0), WALL);
    // Poles: (position, radius).
    let poles = vec![
        (DVec3::new(15.0, -8.0, 0.0), 0.15),
        (DVec3::new(-18.0, 12.0, 0.0), 0.15),
        (DVec3::new(40.0, 2.0, 0.0), 0.2),
        (DVec3::new(-45.0, -3.0, 0.0), 0.2),
    ];
    for (p, r) in &poles {
        m.add_cylinder(*p, *r, 8.0, 12, METAL);
    }
    (m, poles)
}

fn simulate(velocity: DVec3, speckle: bool) -> (SimulatedScan, RadarConfig) {
    let (mesh, _) = street();
    let scene = Scene::default().with(&mesh, Vec::new());
    let cfg = RadarConfig { speckle, ..RadarConfig::default() };
    let motion = FixedMotion { pose: common::radar_pose(2.0, 0.0), velocity };
    (simulate_scan(&cfg, &[&scene], &motion, T0, 0, 7), cfg)
}

fn polar(scan: &SimulatedScan, cfg: &RadarConfig) -> PolarScan {
    PolarScan::from_png(&scan.png, cfg.resolution_m)
}

/// The measured scan with the range offset removed (no Doppler: the radar stands still).
fn measured(scan: &SimulatedScan, cfg: &RadarConfig) -> PolarScan {
    correct_ranges(&polar(scan, cfg), cfg.range_offset_m, cfg.doppler_beta, None)
}

/// The simulator's noise-free power in the same corrected bins: the truth.
fn truth(scan: &SimulatedScan, cfg: &RadarConfig) -> PolarScan {
    correct_ranges(
        &PolarScan { power: scan.clean.clone(), ..polar(scan, cfg) },
        cfg.range_offset_m,
        cfg.doppler_beta,
        None,
    )
}

#[test]
fn filter_matches_a_scipy_reference_on_real_sized_rows() {
    let (scan, cfg) = simulate(DVec3::ZERO, true);
    let p = measured(&scan, &cfg);
    let fcfg = FilterConfig::default();
    let ours = preprocess(&p, &fcfg);
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("rows.f32");
    let output = dir.path().join("ref.f64");
    let rows: Vec<u8> = p.power.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&input, rows).unwrap();
    // The reference pipeline's cen_filter_2d written out with numpy/scipy, in float64.
    common::run_python(
        r#"
import sys, numpy as np
from scipy.ndimage import gaussian_filter1d
rows = np.fromfile(sys.argv[1], dtype=np.float32).astype(np.float64).reshape(400, -1)
width, sigma_g, z_q, noise_scale, res = 2736, 15.0, 2.5, 0.5, 0.04381
q = rows - rows.mean(axis=1, keepdims=True)
w = min(width + 60, rows.shape[1])
p = gaussian_filter1d(q[:, :w], sigma_g, axis=1, mode="reflect", truncate=4.0)
neg = np.where(q < 0, q, 0.0)
nneg = (q < 0).sum(axis=1, keepdims=True)
sigma = np.where(nneg > 0, noise_scale * np.sqrt(2 * (neg ** 2).sum(axis=1, keepdims=True) / np.maximum(nneg, 1)), 0.034)
qw = q[:, :w]
N = lambda x: np.exp(-0.5 * (x / (sigma + 1e-8)) ** 2)
y = qw * (1 - N(qw - p)) + p * (N(qw - p) - N(p))
thr = z_q * sigma
out = np.where(y > thr, y, 0.0)[:, :width]
out[:, :int(np.ceil(7.0 / res))] = 0
np.stack([out, np.broadcast_to(y[:, :width] - thr, out.shape)]).tofile(sys.argv[2])
"#,
        &[input.to_str().unwrap(), output.to_str().unwrap()],
    );
    let reference: Vec<f64> =
        std::fs::read(&output).unwrap().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    let (want, margin) = reference.split_at(400 * 2736);
    let (mut worst, mut borderline, mut nonzero) = (0.0f64, 0, 0);
    for k in 0..want.len() {
        if margin[k].abs() < 1e-5 {
            borderline += 1; // y within float rounding of the threshold: either side is right
            continue;
        }
        worst = worst.max((ours[k] as f64 - want[k]).abs());
        nonzero += (want[k] > 0.0) as usize;
    }
    println!(
        "filter vs scipy: max |Δ| = {worst:.2e} over {} bins ({nonzero} kept, {borderline} at the threshold)",
        want.len()
    );
    assert!(nonzero > 1000, "the scan has structure to compare ({nonzero} kept bins)");
    assert!(worst < 1e-6, "max difference {worst}");
    assert!(borderline < 50);
}

#[test]
fn filter_keeps_target_energy_and_removes_clutter() {
    let (scan, cfg) = simulate(DVec3::ZERO, true);
    let p = measured(&scan, &cfg);
    let fcfg = FilterConfig::default();
    let filtered = preprocess(&p, &fcfg);
    // Truth from the simulator's noise-free power, in corrected bins: targets stand 20 dB above the floor.
    let clean = truth(&scan, &cfg);
    let first = (7.0f64 / cfg.resolution_m).ceil() as usize;
    let (mut target_energy, mut kept_energy, mut clutter, mut clutter_removed) = (0.0f64, 0.0f64, 0usize, 0usize);
    for i in 0..400 {
        for j in first..2736 {
            let truth = clean.row(i)[j] as f64;
            let raw = p.row(i)[j] as f64;
            let y = filtered[i * 2736 + j];
            if truth > 100.0 * cfg.noise_floor {
                target_energy += raw;
                if y > 0.0 {
                    kept_energy += raw;
                }
            } else if truth < 3.0 * cfg.noise_floor {
                clutter += 1;
                clutter_removed += (y == 0.0) as usize;
            }
        }
    }
    let kept = kept_energy / target_energy;
    let removed = clutter_removed as f64 / clutter as f64;
    println!(
        "filter: keeps {:.1} % of target energy, zeroes {:.2} % of clutter/noise bins",
        100.0 * kept,
        100.0 * removed
    );
    assert!(kept > 0.6, "kept {kept}");
    assert!(removed > 0.97, "removed {removed}");
}

/// Sub-bin lag of the cross-correlation peak between two waveforms (positive: `b` lies further out).
fn xcorr_lag(a: &[f64], b: &[f64], max_lag: i64) -> f64 {
    let c = |lag: i64| -> f64 {
        (0..a.len() as i64)
            .filter(|&j| j + lag >= 0 && j + lag < b.len() as i64)
            .map(|j| a[j as usize] * b[(j + lag) as usize])
            .sum()
    };
    let (best, _) = (-max_lag..=max_lag).map(|l| (l, c(l))).max_by(|x, y| x.1.total_cmp(&y.1)).unwrap();
    let (y0, y1, y2) = (c(best - 1), c(best), c(best + 1));
    best as f64 + 0.5 * (y0 - y2) / (y0 - 2.0 * y1 + y2)
}

#[test]
fn doppler_correction_aligns_up_and_down_chirps() {
    // Driving at 15 m/s towards a wall 40 m ahead, over grass.
    let (mut mesh, _) = street();
    mesh.add_box(DVec3::new(40.0, 0.0, 0.0), 0.0, DVec3::new(0.5, 40.0, 10.0), WALL);
    let scene = Scene::default().with(&mesh, Vec::new());
    let cfg = RadarConfig::default();
    let v = DVec3::new(15.0, 0.0, 0.0);
    let scan =
        simulate_scan(&cfg, &[&scene], &FixedMotion { pose: common::radar_pose(2.0, 0.0), velocity: v }, T0, 0, 7);
    let raw = correct_ranges(&polar(&scan, &cfg), cfg.range_offset_m, cfg.doppler_beta, None);
    let velocity = |_: usize| v;
    let fixed = correct_ranges(&polar(&scan, &cfg), cfg.range_offset_m, cfg.doppler_beta, Some(&velocity));
    // Each up-chirp row against the mean of its two down-chirp neighbours (the same azimuth on average), over the
    // rows within ±5° of straight ahead, 30–50 m, floor removed.
    let lag = |s: &PolarScan| {
        let (lo, hi) = ((30.0 / cfg.resolution_m) as usize, (50.0 / cfg.resolution_m) as usize);
        let (mut up, mut down) = (vec![0f64; hi - lo], vec![0f64; hi - lo]);
        for i in (394..400).chain(0..6) {
            if !s.up_chirp[i] {
                continue;
            }
            let (prev, next) = ((i + 399) % 400, (i + 1) % 400);
            for j in lo..hi {
                up[j - lo] += s.row(i)[j] as f64;
                down[j - lo] += 0.5 * (s.row(prev)[j] + s.row(next)[j]) as f64;
            }
        }
        for w in [&mut up, &mut down] {
            let m = w.iter().sum::<f64>() / w.len() as f64;
            w.iter_mut().for_each(|x| *x = (*x - m).max(0.0));
        }
        xcorr_lag(&up, &down, 60)
    };
    let (before, after) = (lag(&raw), lag(&fixed));
    let expected = 2.0 * cfg.doppler_beta * v.x / cfg.resolution_m;
    println!("up/down lag before correction {before:.2} bins (2βv/res = {expected:.2}), after {after:.2} bins");
    assert!((before - expected).abs() < 1.0, "before {before} vs {expected}");
    assert!(after.abs() < 0.5, "after correction the chirps are {after} bins apart");
}

#[test]
fn cfar_finds_the_known_poles() {
    let (scan, cfg) = simulate(DVec3::ZERO, true);
    let (_, poles) = street();
    let p = measured(&scan, &cfg);
    let points = extract_points(&p, &CfarConfig { max_range_m: 80.0, ..CfarConfig::default() });
    assert!(!points.is_empty());
    let clean = truth(&scan, &cfg);
    for (pos, radius) in poles {
        // The radar frame is x forward, y right (z down): a world point (x, y) is at azimuth atan2(−y, x).
        let az = (-pos.y).atan2(pos.x).rem_euclid(std::f64::consts::TAU);
        // Truth: where the simulator's noise-free return of the pole peaks (the near side at pos − radius, pushed
        // out slightly by the curved surface and the metal's echo depth).
        let row = ((az / std::f64::consts::TAU * 400.0).round() as usize) % 400;
        let nominal = pos.x.hypot(pos.y) - radius;
        let window = ((nominal - 1.0) / cfg.resolution_m) as usize..((nominal + 1.0) / cfg.resolution_m) as usize;
        let j = window.max_by(|a, b| clean.row(row)[*a].total_cmp(&clean.row(row)[*b])).unwrap();
        let range = j as f64 * cfg.resolution_m;
        let near: Vec<_> = points
            .iter()
            .filter(|q| {
                let da = (scan.png.azimuth_rad(q.azimuth_index) - az + std::f64::consts::PI)
                    .rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                da.abs() < 1.5f64.to_radians()
            })
            .collect();
        let best = near.iter().map(|q| (q.range_m - range).abs()).fold(f64::INFINITY, f64::min);
        println!(
            "pole at {range:.2} m (surface {nominal:.2} m), azimuth {:.1}°: nearest detection {best:.3} m away",
            az.to_degrees()
        );
        assert!(best <= 2.0 * cfg.resolution_m, "pole at {range} m: nearest CFAR point {best} m away");
    }
}
