//! The RLT&R-style baseline (Burnett et al. 2022, as VTR's radar–lidar localization module runs it): CFAR points
//! of the radar scan, motion-compensated to the reference azimuth, aligned in SE(2) by ICP with a Huber loss
//! against the submap's lidar geometry near the radar plane (vertical surfaces within a small elevation of the
//! plane, flattened onto it). The residual is point-to-line (the surface normal is known from the mesh), which
//! does not depend on how densely the map is sampled.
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
    /// ICP iterations at most. Default 60.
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
            max_iterations: 60,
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
    /// Samples the surface of every non-horizontal triangle on a barycentric grid `1/samples_per_m` apart (so big
    /// triangles are covered inside, not just at their corners); horizontal ones never pass the normal test.
    pub fn new(mesh: &TriangleMesh) -> RltrMap {
        let cfg = RltrConfig::default();
        let step = 1.0 / cfg.samples_per_m;
        let (mut points, mut normals) = (Vec::new(), Vec::new());
        for tri in &mesh.triangles {
            let [a, b, c] = tri.map(|i| mesh.vertices[i as usize].as_dvec3());
            let n = (b - a).cross(c - a);
            if n.length_squared() < 1e-18 {
                continue;
            }
            let n = n.normalize();
            // Vertex frames are z-up lidar frames and poses tilt by a few degrees at most: skip the ground early.
            if n.z.abs() > 0.9 {
                continue;
            }
            let longest = (b - a).length().max((c - b).length()).max((a - c).length());
            let m = ((longest / step).ceil() as usize).clamp(1, 2000);
            for i in 0..=m {
                for j in 0..=m - i {
                    let (u, v) = (i as f64 / m as f64, j as f64 / m as f64);
                    points.push(a + (b - a) * u + (c - a) * v);
                    normals.push(n);
                }
            }
        }
        RltrMap { points, normals }
    }

    /// The 2-D map for a radar pose `t_rv`: points in the radar frame near its plane on vertical surfaces,
    /// flattened to z = 0 keeping the 3-D range, thinned to one per 10 cm cell.
    /// …each with its surface normal in the plane (for the point-to-line residual).
    pub fn slice(&self, t_rv: &DMat4, cfg: &RltrConfig) -> Vec<(DVec2, DVec2)> {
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
            let nr = rot * *n;
            if q.z.atan2(rho_xy).abs() >= cfg.elevation_threshold || nr.z.abs() >= cfg.max_normal_z {
                continue;
            }
            let flat = q.truncate() * (range / rho_xy);
            if seen.insert(((flat.x * 10.0).floor() as i64, (flat.y * 10.0).floor() as i64)) {
                out.push((flat, nr.truncate().normalize_or_zero()));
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
    normals: Vec<DVec2>,
}

impl Grid {
    fn new(slice: Vec<(DVec2, DVec2)>, cell: f64) -> Grid {
        let (points, normals): (Vec<DVec2>, Vec<DVec2>) = slice.into_iter().unzip();
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(*p, cell)).or_default().push(i as u32);
        }
        Grid { cell, cells, points, normals }
    }

    fn key(p: DVec2, cell: f64) -> (i64, i64) {
        ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64)
    }

    /// The nearest map point within `radius`: its index and distance.
    fn nearest(&self, p: DVec2, radius: f64) -> Option<(usize, f64)> {
        let (cx, cy) = Self::key(p, self.cell);
        let r = (radius / self.cell).ceil() as i64;
        let mut best: Option<(usize, f64)> = None;
        for dx in -r..=r {
            for dy in -r..=r {
                for &i in self.cells.get(&(cx + dx, cy + dy)).map(Vec::as_slice).unwrap_or(&[]) {
                    let d = p.distance_squared(self.points[i as usize]);
                    if d <= radius * radius && best.is_none_or(|b| d < b.1) {
                        best = Some((i as usize, d));
                    }
                }
            }
        }
        best.map(|(i, d)| (i, d.sqrt()))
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
    /// Gauss-Newton information of (x, y, yaw) over the residual variance, in the 6-D layout; z, roll and pitch
    /// (not observed) get zero. None when too few points matched.
    pub inv_cov: Option<Mat6>,
}

/// Solves the 3×3 system `h·x = g` (Cramer's rule); None when it is singular.
fn solve3(h: &[[f64; 3]; 3], g: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(h);
    if d.abs() < 1e-12 * (1.0 + h[0][0] * h[1][1] * h[2][2]).abs() {
        return None;
    }
    Some(std::array::from_fn(|k| {
        let mut m = *h;
        for r in 0..3 {
            m[r][k] = g[r];
        }
        det(&m) / d
    }))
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
        // Gauss-Newton on the Huber-weighted point-to-line residuals r = n·(G·p − q).
        let mut h = [[0.0f64; 3]; 3];
        let mut g = [0.0f64; 3];
        let mut cost = 0.0;
        matched = 0;
        for p in &src {
            let gp = tf(*p);
            let Some((k, _)) = grid.nearest(gp, radius) else { continue };
            let n = grid.normals[k];
            if n == DVec2::ZERO {
                continue;
            }
            let r = n.dot(gp - grid.points[k]);
            let w = huber_weight(r.abs(), cfg.huber_m);
            cost += huber(r.abs(), cfg.huber_m);
            matched += 1;
            // d(G·p)/d[tx, ty, θ] for a left increment: [I | perp(G·p)].
            let jac = [n.x, n.y, n.x * -gp.y + n.y * gp.x];
            for u in 0..3 {
                g[u] += w * jac[u] * r;
                for v in 0..3 {
                    h[u][v] += w * jac[u] * jac[v];
                }
            }
        }
        if matched < cfg.min_points {
            break;
        }
        let mean_cost = cost / matched as f64;
        if it == 0 {
            cost_initial = mean_cost;
        }
        cost_final = mean_cost;
        info = h;
        let Some(step) = solve3(&h, &g) else { break };
        let (dtx, dty, dtheta) = (-step[0], -step[1], -step[2]);
        // Compose the increment after G: p ↦ R(dθ)(R p + t) + dt.
        let (dc, ds) = (dtheta.cos(), dtheta.sin());
        t = DVec2::new(dc * t.x - ds * t.y, ds * t.x + dc * t.y) + DVec2::new(dtx, dty);
        theta += dtheta;
        if DVec2::new(dtx, dty).length() < 1e-4 && dtheta.abs() < 0.001f64.to_radians() && radius <= cfg.final_pairing_m
        {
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
            map.slice(&truth, &RltrConfig::default()).iter().step_by(3).map(|p| p.0.extend(0.0)).collect();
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
