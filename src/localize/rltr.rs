//! The RLT&R-style baseline (Burnett et al. 2022, as VTR's radar–lidar localization module runs it): CFAR points
//! of the radar scan, motion-compensated to the reference azimuth, aligned in SE(2) by point-to-point ICP with a
//! Huber loss against the submap's lidar geometry near the radar plane (vertical surfaces within a small
//! elevation of the plane, flattened onto it).
//!
//! The correction is planar: `T̂_rv = exp([Δx, Δy, 0, 0, 0, Δθ]^) · Ť_rv`; z, roll and pitch stay the prior's.

use crate::mesh::TriangleMesh;
use crate::se3::{self, Mat6, Vec6};
use glam::{DMat4, DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Baseline parameters, RLT&R's where it has them (`research/radar-processing.md` §3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RltrConfig {
    /// Keep map geometry with `|atan2(z, ρ_xy)|` below this, rad. Default 0.05.
    pub elevation_threshold: f64,
    /// Keep map surfaces with `|n_z|` below this (vertical ones). Default 0.5.
    pub max_normal_z: f64,
    /// Map samples per metre of triangle edge (surfaces are sampled, not just their vertices). Default 2.
    pub samples_per_m: f64,
    /// Pairs farther apart are not matched, m. Default 5 (RLT&R), shrinking to `final_pairing_m`.
    pub pairing_m: f64,
    pub final_pairing_m: f64,
    /// Huber threshold, m. Default 1.
    pub huber_m: f64,
    /// ICP iterations at most. Default 40.
    pub max_iterations: usize,
    /// Converged when the step is below 1 mm and 0.01°.
    pub min_points: usize,
    /// Map range kept around the radar, m. Default 80 (RLT&R's `maxr`).
    pub max_range_m: f64,
}

impl Default for RltrConfig {
    fn default() -> Self {
        RltrConfig {
            elevation_threshold: 0.05,
            max_normal_z: 0.5,
            samples_per_m: 2.0,
            pairing_m: 5.0,
            final_pairing_m: 1.0,
            huber_m: 1.0,
            max_iterations: 40,
            min_points: 10,
            max_range_m: 80.0,
        }
    }
}

/// Vertical-surface samples of a submap mesh (vertex frame) with their normals.
pub struct RltrMap {
    points: Vec<DVec3>,
    normals: Vec<DVec3>,
}

impl RltrMap {
    /// Samples every triangle (centroid, corners, and points along its edges at `samples_per_m`).
    pub fn new(mesh: &TriangleMesh) -> RltrMap {
        let step = 1.0 / RltrConfig::default().samples_per_m;
        let (mut points, mut normals) = (Vec::new(), Vec::new());
        for tri in &mesh.triangles {
            let [a, b, c] = tri.map(|i| mesh.vertices[i as usize].as_dvec3());
            let n = (b - a).cross(c - a);
            if n.length_squared() < 1e-18 {
                continue;
            }
            let n = n.normalize();
            points.push((a + b + c) / 3.0);
            normals.push(n);
            for (p, q) in [(a, b), (b, c), (c, a)] {
                let m = ((q - p).length() / step).ceil().max(1.0) as usize;
                for s in 0..m {
                    points.push(p + (q - p) * (s as f64 / m as f64));
                    normals.push(n);
                }
            }
        }
        RltrMap { points, normals }
    }

    /// The 2-D map for a radar pose `t_rv`: points in the radar frame near its plane on vertical surfaces,
    /// flattened to z = 0 keeping the 3-D range, thinned to one per 10 cm cell.
    pub fn slice(&self, t_rv: &DMat4, cfg: &RltrConfig) -> Vec<DVec2> {
        let rot = se3::rotation(t_rv);
        let mut seen = std::collections::HashSet::new();
        let mut out = Vec::new();
        for (p, n) in self.points.iter().zip(&self.normals) {
            let q = t_rv.transform_point3(*p);
            let rho_xy = q.truncate().length();
            let range = q.length();
            if range > cfg.max_range_m || rho_xy < 1e-6 {
                continue;
            }
            if q.z.atan2(rho_xy).abs() >= cfg.elevation_threshold || (rot * *n).z.abs() >= cfg.max_normal_z {
                continue;
            }
            let flat = q.truncate() * (range / rho_xy);
            if seen.insert(((flat.x * 10.0).floor() as i64, (flat.y * 10.0).floor() as i64)) {
                out.push(flat);
            }
        }
        out
    }
}

/// A uniform grid over 2-D points for nearest-neighbour queries within a radius.
struct Grid {
    cell: f64,
    cells: HashMap<(i64, i64), Vec<u32>>,
    points: Vec<DVec2>,
}

impl Grid {
    fn new(points: Vec<DVec2>, cell: f64) -> Grid {
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(*p, cell)).or_default().push(i as u32);
        }
        Grid { cell, cells, points }
    }

    fn key(p: DVec2, cell: f64) -> (i64, i64) {
        ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64)
    }

    fn nearest(&self, p: DVec2, radius: f64) -> Option<(DVec2, f64)> {
        let (cx, cy) = Self::key(p, self.cell);
        let r = (radius / self.cell).ceil() as i64;
        let mut best: Option<(DVec2, f64)> = None;
        for dx in -r..=r {
            for dy in -r..=r {
                for &i in self.cells.get(&(cx + dx, cy + dy)).map(Vec::as_slice).unwrap_or(&[]) {
                    let q = self.points[i as usize];
                    let d = p.distance_squared(q);
                    if d <= radius * radius && best.is_none_or(|b| d < b.1) {
                        best = Some((q, d));
                    }
                }
            }
        }
        best.map(|(q, d)| (q, d.sqrt()))
    }
}

/// The result of one ICP.
#[derive(Clone, Debug)]
pub struct Se2Fit {
    /// ε of the planar correction (only x, y, yaw non-zero).
    pub eps: Vec6,
    pub iterations: usize,
    /// Mean Huber cost of the matched pairs before and after.
    pub cost_initial: f64,
    pub cost_final: f64,
    pub matched: usize,
    /// Gauss-Newton information of (x, y, yaw) in the 6-D layout, z/roll/pitch left at zero information's
    /// stand-in (the prior's would be needed): None when the system is singular.
    pub inv_cov: Option<Mat6>,
}

fn huber_weight(r: f64, k: f64) -> f64 {
    if r <= k { 1.0 } else { k / r }
}

fn huber(r: f64, k: f64) -> f64 {
    if r <= k { 0.5 * r * r } else { k * (r - 0.5 * k) }
}

/// Aligns motion-compensated radar points (radar frame at the reference azimuth) to the map near `prior`.
pub fn align_se2(points: &[DVec3], map: &RltrMap, prior: &DMat4, cfg: &RltrConfig) -> Se2Fit {
    let grid = Grid::new(map.slice(prior, cfg), 1.0);
    let src: Vec<DVec2> = points.iter().map(|p| p.truncate()).collect();
    // G maps radar points into the prior's radar frame: G·p ≈ q. The correction is Δ = G⁻¹.
    let (mut theta, mut t) = (0.0f64, DVec2::ZERO);
    let mut cost_initial = f64::NAN;
    let mut cost_final = f64::NAN;
    let mut matched = 0;
    let mut info = [[0.0f64; 3]; 3];
    let mut iterations = 0;
    for it in 0..cfg.max_iterations {
        iterations = it + 1;
        let radius = (cfg.pairing_m * 0.7f64.powi(it as i32)).max(cfg.final_pairing_m);
        let (c, s) = (theta.cos(), theta.sin());
        let tf = |p: DVec2| DVec2::new(c * p.x - s * p.y, s * p.x + c * p.y) + t;
        // Weighted Procrustes over the Huber-weighted pairs.
        let mut pairs = Vec::new();
        let mut cost = 0.0;
        for p in &src {
            let gp = tf(*p);
            if let Some((q, d)) = grid.nearest(gp, radius) {
                let w = huber_weight(d, cfg.huber_m);
                cost += huber(d, cfg.huber_m);
                pairs.push((gp, q, w));
            }
        }
        matched = pairs.len();
        if matched < cfg.min_points {
            break;
        }
        let mean_cost = cost / matched as f64;
        if it == 0 {
            cost_initial = mean_cost;
        }
        cost_final = mean_cost;
        let wsum: f64 = pairs.iter().map(|p| p.2).sum();
        let mp = pairs.iter().map(|(a, _, w)| *a * *w).sum::<DVec2>() / wsum;
        let mq = pairs.iter().map(|(_, b, w)| *b * *w).sum::<DVec2>() / wsum;
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (a, b, w) in &pairs {
            let (a, b) = (*a - mp, *b - mq);
            sxx += w * (a.x * b.x + a.y * b.y);
            sxy += w * (a.x * b.y - a.y * b.x);
        }
        let dtheta = sxy.atan2(sxx);
        let (dc, ds) = (dtheta.cos(), dtheta.sin());
        let rot = |p: DVec2| DVec2::new(dc * p.x - ds * p.y, ds * p.x + dc * p.y);
        let dt = mq - rot(mp);
        // Compose the increment after G.
        theta += dtheta;
        t = rot(t) + dt;
        // Information of [tx, ty, θ] from the point-to-point Jacobians at the current pairs.
        info = [[0.0; 3]; 3];
        for (a, _, w) in &pairs {
            let j = [[1.0, 0.0, -a.y], [0.0, 1.0, a.x]];
            for r in j {
                for u in 0..3 {
                    for v in 0..3 {
                        info[u][v] += w * r[u] * r[v];
                    }
                }
            }
        }
        if dt.length() < 1e-3 && dtheta.abs() < 0.01f64.to_radians() && radius <= cfg.final_pairing_m {
            break;
        }
    }
    // Δ = G⁻¹ in the radar frame (z down or up alike: the rotation is about the radar z axis).
    let g = se3::from_rt(glam::DMat3::from_rotation_z(theta), DVec3::new(t.x, t.y, 0.0));
    let delta = se3::inverse(&g);
    let xi = se3::se3_log(&delta);
    let eps = [xi[0], xi[1], 0.0, 0.0, 0.0, xi[5]];
    let inv_cov = (matched >= cfg.min_points).then(|| {
        // Residual variance from the final mean Huber cost (≈ ½ r²): σ² ≈ 2·cost.
        let s2 = (2.0 * cost_final).max(1e-6);
        let mut m = [[0.0; 6]; 6];
        let idx = [0, 1, 5];
        for u in 0..3 {
            for v in 0..3 {
                m[idx[u]][idx[v]] = info[u][v] / s2;
            }
        }
        Mat6(m)
    });
    Se2Fit { eps, iterations, cost_initial, cost_final, matched, inv_cov }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L-shaped room of walls; the scan is the walls seen from an offset pose.
    fn walls() -> TriangleMesh {
        let mut v = Vec::new();
        let mut t = Vec::new();
        let mut wall = |a: DVec2, b: DVec2| {
            let base = v.len() as u32;
            for p in [a, b] {
                v.push(glam::Vec3::new(p.x as f32, p.y as f32, -3.0));
                v.push(glam::Vec3::new(p.x as f32, p.y as f32, 3.0));
            }
            t.push([base, base + 2, base + 1]);
            t.push([base + 1, base + 2, base + 3]);
        };
        wall(DVec2::new(-30.0, 20.0), DVec2::new(40.0, 20.0));
        wall(DVec2::new(40.0, 20.0), DVec2::new(40.0, -25.0));
        wall(DVec2::new(-30.0, -15.0), DVec2::new(10.0, -25.0));
        wall(DVec2::new(-30.0, 20.0), DVec2::new(-30.0, -15.0));
        TriangleMesh::validated(v, t, "walls").expect("valid walls").0
    }

    #[test]
    fn icp_recovers_a_planar_offset() {
        let mesh = walls();
        let map = RltrMap::new(&mesh);
        // True pose: identity. Radar points: wall samples in the true radar frame.
        let truth = DMat4::IDENTITY;
        let pts: Vec<DVec3> =
            map.slice(&truth, &RltrConfig::default()).iter().step_by(3).map(|p| p.extend(0.0)).collect();
        assert!(pts.len() > 100);
        // The prior is off by (0.6, −0.4) m and 1.5°.
        let off = se3::se3_exp(&[0.6, -0.4, 0.0, 0.0, 0.0, 1.5f64.to_radians()]);
        let prior = off * truth;
        let fit = align_se2(&pts, &map, &prior, &RltrConfig::default());
        let est = se3::se3_exp(&fit.eps) * prior;
        let err = se3::se3_log(&(est * se3::inverse(&truth)));
        assert!(err[0].abs() < 0.03 && err[1].abs() < 0.03, "{err:?} after {} iterations", fit.iterations);
        assert!(err[5].abs() < 0.1f64.to_radians(), "{err:?}");
        assert!(fit.cost_final < fit.cost_initial);
        assert!(fit.inv_cov.is_some());
    }
}
