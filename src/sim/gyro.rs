//! A simulated yaw-rate gyro, written as Boreas-RT's DMU41 file (`imu/dmu_imu.csv`, see
//! [`crate::odometry::gyro`]): the true angular rate of the applanix frame (the DMU is mounted aligned with it,
//! `calib/T_applanix_dmu.txt` the identity) plus a turn-on bias, a bias random walk and white rate noise, with
//! specific force from the true acceleration and gravity. The defaults are those of a tactical-grade MEMS unit
//! (bias stability of the order of 10 °/h, angle random walk 0.15 °/√h).

use super::rng::Rng;
use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct GyroConfig {
    /// Write the gyro file. Default true.
    pub enabled: bool,
    /// Samples per second. Default 200.
    pub rate_hz: f64,
    /// Standard deviation of the turn-on bias per axis, °/s. Default 0.003 (≈ 11 °/h).
    pub bias_deg_s: f64,
    /// Bias random walk, °/s per √s. Default 1e-4.
    pub bias_walk_deg_s_per_sqrt_s: f64,
    /// Angle random walk (white rate noise density), °/√s. Default 0.0025 (0.15 °/√h).
    pub noise_deg_per_sqrt_s: f64,
}

impl Default for GyroConfig {
    fn default() -> Self {
        GyroConfig {
            enabled: true,
            rate_hz: 200.0,
            bias_deg_s: 0.003,
            bias_walk_deg_s_per_sqrt_s: 1e-4,
            noise_deg_per_sqrt_s: 0.0025,
        }
    }
}

/// Samples `(t_us, ω, specific force)` over `[t0_us, t1_us]` of a sensor whose pose is `pose(t)` (`T_local_sensor`,
/// z up) and body rates `rates(t)`.
pub fn simulate(
    cfg: &GyroConfig,
    t0_us: i64,
    t1_us: i64,
    pose: &dyn Fn(i64) -> DMat4,
    rates: &dyn Fn(i64) -> DVec3,
    seed: u64,
) -> Vec<(i64, DVec3, DVec3)> {
    let mut rng = Rng::derive(seed, 0x6E0, t0_us as u64);
    let dt_us = (1e6 / cfg.rate_hz).round() as i64;
    let dt = dt_us as f64 * 1e-6;
    let d2r = std::f64::consts::PI / 180.0;
    let mut bias = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * cfg.bias_deg_s * d2r;
    let walk = cfg.bias_walk_deg_s_per_sqrt_s * d2r * dt.sqrt();
    let white = cfg.noise_deg_per_sqrt_s * d2r / dt.sqrt();
    let position = |t: i64| crate::se3::translation(&pose(t));
    let mut rows = Vec::new();
    let mut t = t0_us;
    while t <= t1_us {
        // Central differences kept inside the drive (its pose is not defined before its start).
        let h = 5_000;
        let tc = t.clamp(t0_us + h, (t1_us - h).max(t0_us + h));
        let accel_local = (position(tc + h) - 2.0 * position(tc) + position(tc - h)) / (h as f64 * 1e-6).powi(2);
        let c = crate::se3::rotation(&pose(t));
        let force = c.transpose() * (accel_local + DVec3::new(0.0, 0.0, 9.81));
        let noise = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * white;
        rows.push((t, rates(t) + bias + noise, force));
        bias += DVec3::new(rng.normal(), rng.normal(), rng.normal()) * walk;
        t += dt_us;
    }
    rows
}
