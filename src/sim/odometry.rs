//! Simulated planar radar odometry: the true motion between scans projected to SE(2) in the radar frame, with
//! scale drift, heading drift and noise; z, roll and pitch unobserved (as the paper's SE(2) radar odometry).

use super::rng::Rng;
use crate::dataset::odometry::{Odometry, OdometryRecord};
use crate::se3;
use glam::{DMat3, DMat4, DVec3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct OdometryConfig {
    /// Systematic scale error of travelled distance (0.005 = +0.5 %).
    pub scale_bias: f64,
    /// Per-step relative noise of the travelled distance.
    pub scale_noise: f64,
    /// Per-step lateral noise as a fraction of the step length.
    pub lateral_noise: f64,
    /// Systematic heading drift, degrees per 10 m.
    pub yaw_bias_deg_per_10m: f64,
    /// Heading noise, degrees per 10 m (per-step standard deviation scaled with the step length).
    pub yaw_noise_deg_per_10m: f64,
    /// Relative noise of the reported body velocity.
    pub velocity_noise: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        OdometryConfig {
            scale_bias: 0.005,
            scale_noise: 0.01,
            lateral_noise: 0.005,
            yaw_bias_deg_per_10m: 0.03,
            yaw_noise_deg_per_10m: 0.1,
            velocity_noise: 0.01,
        }
    }
}

/// Planar projection `(dx, dy, dyaw)` of a relative transform in the radar frame.
pub fn planar(t: &DMat4) -> (f64, f64, f64) {
    let c = se3::rotation(t);
    let r = se3::translation(t);
    (r.x, r.y, c.col(0).y.atan2(c.col(0).x))
}

/// Odometry for radar frames stamped `times` with true poses `T_local_radar` and true body velocities
/// `(v, ω)` in the radar frame.
pub fn simulate(
    cfg: &OdometryConfig,
    times: &[i64],
    poses: &[DMat4],
    velocities: &[(DVec3, DVec3)],
    seed: u64,
) -> Odometry {
    let mut rng = Rng::derive(seed, 0x0D0, times.first().copied().unwrap_or(0) as u64);
    let mut pose = DMat4::IDENTITY;
    let mut rows = Vec::with_capacity(times.len());
    for k in 0..times.len() {
        if k > 0 {
            let (dx, dy, dyaw) = planar(&(se3::inverse(&poses[k - 1]) * poses[k]));
            let len = dx.hypot(dy);
            let scale = 1.0 + cfg.scale_bias + cfg.scale_noise * rng.normal();
            let ndx = dx * scale;
            let ndy = dy * scale + cfg.lateral_noise * len * rng.normal();
            let nyaw = dyaw
                + (cfg.yaw_bias_deg_per_10m * len / 10.0).to_radians()
                + (cfg.yaw_noise_deg_per_10m * len / 10.0).to_radians() * rng.normal();
            pose *= se3::from_rt(DMat3::from_rotation_z(nyaw), DVec3::new(ndx, ndy, 0.0));
        }
        let (x, y, yaw) = planar(&pose);
        let (v, w) = velocities[k];
        let noise = 1.0 + cfg.velocity_noise * rng.normal();
        rows.push(OdometryRecord {
            time_us: times[k],
            x,
            y,
            yaw,
            vx: v.x * noise,
            vy: v.y * noise,
            omega: w.z * noise,
        });
    }
    Odometry { rows }
}
