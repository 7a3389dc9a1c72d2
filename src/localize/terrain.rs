//! The teach map's ground under the vehicle as a prior on z, roll and pitch — an extension of the paper, off by
//! default (`--terrain-prior`).
//!
//! SE(2) radar odometry carries z, roll and pitch forward from the last estimate unchanged, and these are the
//! axes a 2-D radar observes least: on rolling terrain the prior's pitch lags the road's by the change of slope
//! between frames, and every metre driven with a wrong pitch turns into height error. The teach map holds the
//! road surface, and in teach and repeat the same vehicle sits on it the same way: the radar's pose relative to
//! the ground plane under its wheels is constant up to suspension travel. That relation is calibrated from the
//! teach drive — each vertex's own lidar pose against its own submap's ground — and a frame's terrain pose is the
//! ground plane under the odometry prior's planar position and heading composed with it. The terrain pose is fused
//! with the odometry prior as a second Gaussian on z, roll and pitch; x, y and yaw stay the odometry's.

use crate::mesh::Tracer;
use crate::se3::{self, Vec6};
use glam::{DMat3, DMat4, DVec3, Vec3A};
use serde::{Deserialize, Serialize};

/// Settings of the terrain prior.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TerrainPrior {
    /// σ of the terrain pose's height along the radar z axis, m: suspension travel and the ground mesh's error.
    /// Default 0.02 (the terrain pose at the true planar pose of the simulated drives is within 0.008–0.014 m RMS).
    pub sigma_z_m: f64,
    /// σ of its roll and pitch, degrees: suspension roll and pitch (a few tenths of a degree when braking,
    /// cornering or on rough road). Default 0.2 (0.17–0.23° RMS on the simulated drives).
    pub sigma_tilt_deg: f64,
    /// The ground plane is fitted to the map's surface on a 3 × 3 grid under the radar, ± this far along the
    /// heading, m (about half a car's wheelbase). Default 1.5.
    pub half_length_m: f64,
    /// … and ± this far across it, m (about half its track). Default 0.8.
    pub half_width_m: f64,
}

impl Default for TerrainPrior {
    fn default() -> Self {
        TerrainPrior { sigma_z_m: 0.02, sigma_tilt_deg: 0.2, half_length_m: 1.5, half_width_m: 0.8 }
    }
}

impl TerrainPrior {
    pub fn validate(&self) -> Result<(), String> {
        let all = [self.sigma_z_m, self.sigma_tilt_deg, self.half_length_m, self.half_width_m];
        if !all.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(format!(
                "the terrain prior's σ and footprint must be positive, got σ z {} m, σ roll/pitch {}°, footprint ±{} m \
                 × ±{} m",
                self.sigma_z_m, self.sigma_tilt_deg, self.half_length_m, self.half_width_m
            ));
        }
        Ok(())
    }

    /// σ of ε's z, roll, pitch in m and rad.
    fn sigmas(&self) -> [f64; 3] {
        let t = self.sigma_tilt_deg.to_radians();
        [self.sigma_z_m, t, t]
    }
}

impl std::str::FromStr for TerrainPrior {
    type Err = String;

    /// `SIGMA_Z_M[:SIGMA_TILT_DEG]`, e.g. `0.02:0.2`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}`: expected SIGMA_Z_M[:SIGMA_TILT_DEG], e.g. 0.02:0.2");
        let parts: Vec<&str> = s.split(':').collect();
        if parts.len() > 2 {
            return Err(bad());
        }
        let mut t = TerrainPrior { sigma_z_m: parts[0].trim().parse().map_err(|_| bad())?, ..TerrainPrior::default() };
        if let Some(p) = parts.get(1) {
            t.sigma_tilt_deg = p.trim().parse().map_err(|_| bad())?;
        }
        t.validate()?;
        Ok(t)
    }
}

/// Highest a ray starts above the radar and farthest it looks down for the ground, m.
const RAY_START_M: f32 = 0.5;
const RAY_LENGTH_M: f32 = 8.0;
/// A footprint point farther than this from the plane through the others is not road (a curb, a parked car's
/// edge, a hole in the mesh filled by something below), m.
const OUTLIER_M: f64 = 0.05;

/// The ground plane under a radar pose in a submap: `T_vG` with its origin on the plane at the foot of the
/// perpendicular from the radar, z along the plane's upward normal and x along the radar's heading projected onto
/// it. None where fewer than four of the nine footprint points hit a consistent surface.
///
/// "Down" is −z of the vertex frame v (a lidar frame, z up, within a few degrees of vertical on a road).
pub fn ground_frame(tracer: &Tracer, t_vr: &DMat4, cfg: &TerrainPrior) -> Option<DMat4> {
    let p = se3::translation(t_vr);
    let heading = se3::rotation(t_vr) * DVec3::X;
    let forward = DVec3::new(heading.x, heading.y, 0.0).try_normalize()?;
    let left = DVec3::Z.cross(forward);
    let mut hits = Vec::with_capacity(9);
    for i in [-1.0, 0.0, 1.0] {
        for j in [-1.0, 0.0, 1.0] {
            let q = p + forward * (i * cfg.half_length_m) + left * (j * cfg.half_width_m);
            let origin = Vec3A::new(q.x as f32, q.y as f32, q.z as f32 + RAY_START_M);
            if let Some(h) = tracer.closest_hit(origin, -Vec3A::Z, 0.0, RAY_LENGTH_M) {
                hits.push(DVec3::new(q.x, q.y, q.z + (RAY_START_M - h.t) as f64));
            }
        }
    }
    // Least squares z = a + b·x + c·y, dropping the worst point while it is off the plane.
    let plane = loop {
        if hits.len() < 4 {
            return None;
        }
        let plane = fit_plane(&hits, p)?;
        let off = |h: &DVec3| (h.z - plane_height(&plane, p, h)).abs();
        let (worst, dist) = hits.iter().enumerate().map(|(k, h)| (k, off(h))).max_by(|a, b| a.1.total_cmp(&b.1))?;
        if dist <= OUTLIER_M {
            break plane;
        }
        hits.swap_remove(worst);
    };
    let [a, b, c] = plane;
    let normal = DVec3::new(-b, -c, 1.0).normalize();
    let x = (heading - normal * heading.dot(normal)).try_normalize()?;
    let y = normal.cross(x);
    // The foot of the perpendicular from the radar: the mount is then a height along the normal, the same on a
    // slope as on the flat, and a prior too high or too low moves along the normal only.
    let below = DVec3::new(p.x, p.y, a);
    let origin = p - normal * (p - below).dot(normal);
    Some(se3::from_rt(DMat3::from_cols(x, y, normal), origin))
}

/// `[a, b, c]` of z = a + b·(x − p.x) + c·(y − p.y) through `points` (centred on p for conditioning).
fn fit_plane(points: &[DVec3], p: DVec3) -> Option<[f64; 3]> {
    let mut ata = DMat3::ZERO;
    let mut atz = DVec3::ZERO;
    for q in points {
        let row = DVec3::new(1.0, q.x - p.x, q.y - p.y);
        ata += DMat3::from_cols(row * row.x, row * row.y, row * row.z);
        atz += row * q.z;
    }
    if ata.determinant().abs() < 1e-9 {
        return None;
    }
    let s = ata.inverse() * atz;
    Some([s.x, s.y, s.z])
}

fn plane_height(plane: &[f64; 3], p: DVec3, q: &DVec3) -> f64 {
    plane[0] + plane[1] * (q.x - p.x) + plane[2] * (q.y - p.y)
}

/// The radar's pose on the ground, `T_Gr`, averaged over teach vertices: each is `T_vG⁻¹ · T_vr` with the teach
/// radar at `T_vr = T_rl⁻¹` (the vertex frame is the teach lidar's) and G the ground under it in its own submap.
#[derive(Clone, Debug, Default)]
pub struct MountCalibration {
    samples: Vec<DMat4>,
}

impl MountCalibration {
    pub fn add(&mut self, t_ground_radar: DMat4) {
        self.samples.push(t_ground_radar);
    }

    /// The mean pose (on the tangent space at the first sample), None without samples.
    pub fn mean(&self) -> Option<DMat4> {
        let first = *self.samples.first()?;
        let inv = se3::inverse(&first);
        let mut sum = [0.0; 6];
        for s in &self.samples {
            let xi = se3::se3_log(&(*s * inv));
            (0..6).for_each(|j| sum[j] += xi[j]);
        }
        let n = self.samples.len() as f64;
        Some(se3::se3_exp(&sum.map(|v| v / n)) * first)
    }
}

/// The teach radar's `T_Gr` at a vertex, from its own submap's tracer.
pub fn vertex_mount(tracer: &Tracer, t_radar_lidar: &DMat4, cfg: &TerrainPrior) -> Option<DMat4> {
    let t_vr = se3::inverse(t_radar_lidar);
    let t_vg = ground_frame(tracer, &t_vr, cfg)?;
    Some(se3::inverse(&t_vg) * t_vr)
}

/// What the terrain made of one frame's prior.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TerrainFusion {
    /// The fused prior `exp(ε₀)·Ť_rv`.
    pub prior: DMat4,
    /// ε₀'s z, roll, pitch (m, rad): where the fused prior moved the odometry's.
    pub shift: [f64; 3],
    /// The terrain pose's offset from the odometry prior on z, roll, pitch (m, rad).
    pub terrain_offset: [f64; 3],
    /// σ of the fused prior's z, roll, pitch (m, rad); x, y, yaw keep the odometry prior's.
    pub sigmas: [f64; 3],
}

/// Fuses the odometry prior `Ť_rv` (σ `odometry_sigmas`, ε order) with the terrain pose under it: the product of
/// the two Gaussians on z, roll and pitch, its mean applied as a left perturbation of `Ť_rv`.
pub fn fuse(
    tracer: &Tracer,
    prior_rv: &DMat4,
    mount: &DMat4,
    odometry_sigmas: &Vec6,
    cfg: &TerrainPrior,
) -> Option<TerrainFusion> {
    let t_vr = se3::inverse(prior_rv);
    let t_vg = ground_frame(tracer, &t_vr, cfg)?;
    let terrain_rv = se3::inverse(&(t_vg * *mount));
    // T_terrain = exp(δ)·Ť  ⇒  δ = log(T_terrain · Ť⁻¹), in the radar frame like ε.
    let delta = se3::se3_log(&(terrain_rv * se3::inverse(prior_rv)));
    let ts = cfg.sigmas();
    let mut shift = [0.0; 3];
    let mut sigmas = [0.0; 3];
    let mut offset = [0.0; 3];
    for (k, j) in (2..5).enumerate() {
        let (wo, wt) = (odometry_sigmas[j].powi(-2), ts[k].powi(-2));
        offset[k] = delta[j];
        shift[k] = delta[j] * wt / (wo + wt);
        sigmas[k] = (wo + wt).powf(-0.5);
    }
    let eps0 = [0.0, 0.0, shift[0], shift[1], shift[2], 0.0];
    Some(TerrainFusion { prior: se3::se3_exp(&eps0) * *prior_rv, shift, terrain_offset: offset, sigmas })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::TriangleMesh;

    /// A plane z = h0 + g·x (grade g along x) as a big two-triangle mesh.
    fn slope(h0: f32, g: f32) -> Tracer {
        let z = |x: f32| h0 + g * x;
        let v = vec![
            glam::Vec3::new(-100.0, -100.0, z(-100.0)),
            glam::Vec3::new(100.0, -100.0, z(100.0)),
            glam::Vec3::new(100.0, 100.0, z(100.0)),
            glam::Vec3::new(-100.0, 100.0, z(-100.0)),
        ];
        let mesh = TriangleMesh { vertices: v, triangles: vec![[0, 1, 2], [0, 2, 3]] };
        Tracer::new(&mesh)
    }

    /// A Boreas-like radar (x forward, z down) at `height` above the origin, pitched nose-up by `pitch`.
    fn radar(x: f64, height: f64, pitch: f64) -> DMat4 {
        let flip = se3::roll_matrix(std::f64::consts::PI);
        let c = DMat3::from_rotation_y(-pitch) * flip;
        se3::from_rt(c, DVec3::new(x, 0.0, height))
    }

    #[test]
    fn ground_frame_follows_the_slope() {
        let g = 0.05f64; // 5 % grade, 2.86°
        let tracer = slope(0.0, g as f32);
        let cfg = TerrainPrior::default();
        let t_vg = ground_frame(&tracer, &radar(10.0, 2.0, 0.0), &cfg).expect("ground below");
        let o = se3::translation(&t_vg);
        let n = se3::rotation(&t_vg) * DVec3::Z;
        let expected = DVec3::new(-g, 0.0, 1.0).normalize();
        assert!(n.angle_between(expected) < 1e-5, "normal {n}");
        // On the plane, at the foot of the perpendicular from the radar.
        assert!((o.z - g * o.x).abs() < 1e-4, "origin {o}");
        let up = DVec3::new(10.0, 0.0, 2.0) - o;
        assert!(
            up.cross(n).length() < 1e-4 && (up.length() - (2.0 - g * 10.0) / (1.0 + g * g).sqrt()).abs() < 1e-4,
            "{up}"
        );
        // Nothing below: no frame.
        let empty = slope(10.0, 0.0);
        assert!(ground_frame(&empty, &radar(0.0, 2.0, 0.0), &cfg).is_none());
    }

    #[test]
    fn fusion_moves_the_prior_onto_the_terrain() {
        // Teach on flat ground: the mount is the radar 2 m up, level.
        let flat = slope(0.0, 0.0);
        let cfg = TerrainPrior::default();
        let t_rl = se3::inverse(&radar(0.0, 2.0, 0.0)); // the vertex frame is the teach "lidar" on the ground
        let mount = vertex_mount(&flat, &t_rl, &cfg).expect("mount");
        assert!((se3::translation(&mount).z - 2.0).abs() < 1e-4);
        // Repeat on a 4 % grade: the odometry prior is level and 0.3 m too high; the truth follows the slope.
        let g = 0.04f64;
        let hill = slope(0.0, g as f32);
        let (x0, theta) = (20.0, g.atan());
        // 2 m along the slope's normal from the ground point at x0.
        let truth = radar(x0 - 2.0 * theta.sin(), g * x0 + 2.0 * theta.cos(), theta);
        let prior_vr = se3::translation(&truth) + DVec3::new(0.0, 0.0, 0.3);
        let prior_vr = radar(prior_vr.x, prior_vr.z, 0.0);
        let odo = crate::localize::Prior::default().sigmas();
        let f = fuse(&hill, &se3::inverse(&prior_vr), &mount, &odo, &cfg).expect("fused");
        // The terrain pose itself is the truth (same mount, same plane).
        let terrain_rv = se3::se3_exp(&[0.0, 0.0, f.terrain_offset[0], f.terrain_offset[1], f.terrain_offset[2], 0.0])
            * se3::inverse(&prior_vr);
        let err = se3::se3_log(&(terrain_rv * truth));
        assert!(err[2..5].iter().all(|e| e.abs() < 2e-3), "terrain pose off by {err:?}");
        // The fused prior moves most of the way, weighted by the two σ.
        let w = |so: f64, st: f64| st.powi(-2) / (so.powi(-2) + st.powi(-2));
        let (wz, wp) = (w(0.2, cfg.sigma_z_m), w(1f64.to_radians(), cfg.sigma_tilt_deg.to_radians()));
        assert!((f.shift[0] - wz * f.terrain_offset[0]).abs() < 1e-12);
        assert!((f.shift[2] - wp * f.terrain_offset[2]).abs() < 1e-12);
        assert!((f.terrain_offset[0].abs() - 0.3).abs() < 0.02, "z offset {:?}", f.terrain_offset);
        assert!((f.terrain_offset[2].abs() - g.atan()).abs() < 2e-3, "pitch offset {:?}", f.terrain_offset);
        assert!(f.sigmas[0] < cfg.sigma_z_m && f.sigmas[2] < cfg.sigma_tilt_deg.to_radians());
    }

    #[test]
    fn parses_settings() {
        // `drlisa localize --terrain-prior` without a value parses this (clap's default_missing_value).
        assert_eq!("0.02:0.2".parse::<TerrainPrior>().unwrap(), TerrainPrior::default());
        let t: TerrainPrior = "0.1:0.5".parse().unwrap();
        assert_eq!((t.sigma_z_m, t.sigma_tilt_deg), (0.1, 0.5));
        assert!("0.1:x".parse::<TerrainPrior>().is_err());
        assert!("-1".parse::<TerrainPrior>().is_err());
        assert!("1:2:3".parse::<TerrainPrior>().is_err());
    }
}
