//! A spinning 128-beam lidar like the Velodyne Alpha Prime of Boreas: non-uniform vertical angles (dense near
//! the horizon), columns swept over the scan period with per-point times, points in the sensor frame at their own
//! time (not motion-compensated, as real scans), range noise and reflectivity-based intensity.

use super::rng::Rng;
use super::scene::{Scene, hit_all};
use crate::dataset::{LidarPoint, LidarScan};
use glam::{DMat4, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct LidarConfig {
    /// Vertical beams. Default 128.
    pub beams: usize,
    /// Firings per revolution. Default 1024.
    pub columns: usize,
    /// Revolutions (scans) per second. Default 10.
    pub rate_hz: f64,
    /// Lowest and highest beam elevation, degrees. Defaults −25 and +15.
    pub min_elevation_deg: f64,
    pub max_elevation_deg: f64,
    /// Returns beyond this are dropped, m. Default 200.
    pub max_range_m: f64,
    /// Returns nearer than this are dropped (the vehicle itself), m. Default 2.5.
    pub min_range_m: f64,
    /// Range noise standard deviation, m. Default 0.015.
    pub range_noise_m: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        LidarConfig {
            beams: 128,
            columns: 1024,
            rate_hz: 10.0,
            min_elevation_deg: -25.0,
            max_elevation_deg: 15.0,
            max_range_m: 200.0,
            min_range_m: 2.5,
            range_noise_m: 0.015,
        }
    }
}

impl LidarConfig {
    /// Beam elevations, degrees, lowest first: spacing grows away from the horizon, like the Alpha Prime.
    pub fn elevations_deg(&self) -> Vec<f64> {
        let n = self.beams.max(2);
        (0..n)
            .map(|k| {
                let x = 2.0 * k as f64 / (n - 1) as f64 - 1.0; // −1 … 1
                let e = 0.35 * x + 0.65 * x.signum() * x.abs().powf(2.2);
                if e < 0.0 { -self.min_elevation_deg * e } else { self.max_elevation_deg * e }
            })
            .collect()
    }

    pub fn period_us(&self) -> i64 {
        (1e6 / self.rate_hz).round() as i64
    }
}

/// Simulates the scan stamped `stamp_us` (the middle of the sweep); `pose(t)` gives `T_local_lidar`.
pub fn simulate_scan(
    cfg: &LidarConfig,
    scenes: &[&Scene],
    pose: &(dyn Fn(i64) -> DMat4 + Sync),
    stamp_us: i64,
    scan_index: u64,
    seed: u64,
) -> LidarScan {
    let elevations: Vec<f64> = cfg.elevations_deg().iter().map(|e| e.to_radians()).collect();
    let period = cfg.period_us() as f64;
    let columns: Vec<Vec<LidarPoint>> = (0..cfg.columns)
        .into_par_iter()
        .map(|c| {
            let mut rng = Rng::derive(seed ^ 0x11DA, scan_index, c as u64);
            let frac = c as f64 / cfg.columns as f64;
            let offset_s = (frac - 0.5) * period * 1e-6;
            let t = stamp_us + (offset_s * 1e6).round() as i64;
            let t_local_lidar = pose(t);
            let origin = crate::se3::translation(&t_local_lidar);
            let rot = crate::se3::rotation(&t_local_lidar);
            // The head spins clockwise seen from above, starting behind the vehicle.
            let az = std::f64::consts::PI - frac * std::f64::consts::TAU;
            let mut pts = Vec::new();
            for (k, &e) in elevations.iter().enumerate() {
                let d_l = DVec3::new(e.cos() * az.cos(), e.cos() * az.sin(), e.sin());
                let d = rot * d_l;
                let Some(hit) = hit_all(scenes, origin, d, cfg.min_range_m, cfg.max_range_m) else { continue };
                let cos_i = hit.normal.dot(d).abs();
                // Weak grazing returns drop out.
                let return_strength =
                    hit.material.lidar_reflectivity * cos_i.max(0.05) / (1.0 + (hit.t / 120.0).powi(2));
                if return_strength < 0.02 * rng.uniform() {
                    continue;
                }
                let r = hit.t + cfg.range_noise_m * rng.normal();
                let p = d_l * r;
                let intensity =
                    (255.0 * hit.material.lidar_reflectivity * cos_i.max(0.05) + 3.0 * rng.normal()).clamp(0.0, 255.0);
                pts.push(LidarPoint {
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    intensity: intensity.round() as f32,
                    laser_id: k as f32,
                    time_offset_s: offset_s as f32,
                });
            }
            pts
        })
        .collect();
    LidarScan { timestamp_us: stamp_us, points: columns.into_iter().flatten().collect() }
}
