//! Direct registration of one sweep against the local map: the sweep's velocity state that lets its filtered
//! pixels, moved by their per-azimuth poses and Doppler-corrected, land on the map's strong cells.
//!
//! DRO maximizes `Σ (M̃(x)·I)³` by normalized gradient ascent (up to 250 iterations). drlisa maximizes the
//! correlation `Σ I·M̂(x)`, M̂ the map normalized to a maximum of 1, by Newton's method: the gradient is analytic,
//! the 3×3 Hessian comes from finite differences of it, and a handful of iterations converge
//! (docs/odometry.md has why).

use super::local_map::LocalMap;
use super::motion::{self, GyroYaw, Pose2, State};
use super::scan::PreparedScan;
use glam::{DMat2, DVec2};
use rayon::prelude::*;

/// The per-row geometry of a sweep under one state.
pub struct RowGeometry {
    /// Per-row pose in the odometry frame.
    pub pose: Vec<Pose2>,
    /// Per-row Doppler range shift, m (`r_true = r_meas + shift`).
    pub doppler_m: Vec<f64>,
    dir: Vec<DVec2>,
    /// `∂p/∂v` and `∂p/∂ω` in the odometry frame, `∂θ/∂ω`.
    dp_dv: Vec<DMat2>,
    dp_dw: Vec<DVec2>,
    dth_dw: Vec<f64>,
}

/// The sweep's state and how its yaw is known.
pub struct Sweep<'a> {
    pub scan: &'a PreparedScan,
    /// Pose of the radar at the sweep's first azimuth, odometry frame.
    pub start: Pose2,
    pub gyro: Option<&'a GyroYaw>,
    pub beta: f64,
}

impl Sweep<'_> {
    pub fn geometry(&self, s: &State) -> RowGeometry {
        let n = self.scan.rows();
        let r_s = self.start.rot();
        let mut g = RowGeometry {
            pose: Vec::with_capacity(n),
            doppler_m: Vec::with_capacity(n),
            dir: Vec::with_capacity(n),
            dp_dv: Vec::with_capacity(n),
            dp_dw: Vec::with_capacity(n),
            dth_dw: Vec::with_capacity(n),
        };
        for i in 0..n {
            let (local, dpv, dpw, dth) = match self.gyro {
                Some(y) => motion::gyro(s, y, i),
                None => motion::constant_rate(s, self.scan.tau_s[i]),
            };
            let pose = self.start.compose(&local);
            let u = self.scan.beam[i];
            g.doppler_m.push(self.scan.chirp_sign[i] * self.beta * s.v.dot(u));
            g.dir.push(pose.rot() * u);
            g.pose.push(pose);
            g.dp_dv.push(r_s * dpv);
            g.dp_dw.push(r_s * dpw);
            g.dth_dw.push(dth);
        }
        g
    }

    /// The pose at seconds `tau` after the first azimuth (beyond the sweep: extrapolated at constant velocity).
    pub fn pose_at(&self, s: &State, tau: f64) -> Pose2 {
        self.start.compose(&motion::constant_rate(s, tau).0)
    }
}

/// The score `Σ w·M̂(x)` of a sweep's pixels and its gradient over `(vx, vy, ω)`.
#[derive(Clone, Copy, Default)]
struct Score {
    value: f64,
    grad: [f64; 3],
    on_map: usize,
}

impl Score {
    fn add(mut self, o: Score) -> Score {
        self.value += o.value;
        self.on_map += o.on_map;
        for i in 0..3 {
            self.grad[i] += o.grad[i];
        }
        self
    }
}

fn evaluate(sweep: &Sweep, map: &LocalMap, s: &State) -> Score {
    let g = sweep.geometry(s);
    let scan = sweep.scan;
    scan.pixels
        .par_chunks(4096)
        .map(|chunk| {
            let mut acc = Score::default();
            for px in chunk {
                let i = px.row as usize;
                let r = px.range_m as f64 + g.doppler_m[i];
                let e = g.dir[i];
                let x = e * r + g.pose[i].p;
                let (m, grad) = map.sample(x);
                let w = px.weight as f64;
                acc.value += w * m as f64;
                if grad == DVec2::ZERO {
                    continue;
                }
                acc.on_map += 1;
                let along = grad.dot(e) * scan.chirp_sign[i] * sweep.beta;
                let dv = scan.beam[i] * along + g.dp_dv[i].transpose() * grad;
                let dw = g.dth_dw[i] * r * grad.dot(DVec2::new(-e.y, e.x)) + grad.dot(g.dp_dw[i]);
                acc.grad[0] += w * dv.x;
                acc.grad[1] += w * dv.y;
                acc.grad[2] += w * dw;
            }
            acc
        })
        .reduce(Score::default, Score::add)
}

/// The result of one registration.
#[derive(Clone, Copy, Debug)]
pub struct Registration {
    pub state: State,
    pub score: f64,
    pub iterations: usize,
    /// Pixels that landed where the map has a gradient.
    pub on_map: usize,
}

/// Finite-difference steps of the Hessian, per parameter: 0.05 m/s moves a pixel 1.25 cm over a sweep, 2 mrad/s
/// turns the far end of the window by 6 cm.
const HESSIAN_STEP: [f64; 3] = [0.05, 0.05, 0.002];
/// The largest step a Newton iteration takes, per parameter.
const MAX_STEP: [f64; 3] = [1.0, 1.0, 0.05];

/// Maximizes the score from `init` by Newton's method on the analytic gradient and a finite-difference Hessian,
/// halving a step that does not raise the score; ω is held when `omega_free` is false (gyro, or a guard's
/// re-solve).
pub fn register(sweep: &Sweep, map: &LocalMap, init: State, omega_free: bool, max_iterations: usize) -> Registration {
    let free = if omega_free && sweep.gyro.is_none() { 3 } else { 2 };
    let with = |s: &State, j: usize, d: f64| {
        let mut v = [s.v.x, s.v.y, s.omega];
        v[j] += d;
        State { v: DVec2::new(v[0], v[1]), omega: v[2] }
    };
    let mut s = init;
    let mut cur = evaluate(sweep, map, &s);
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let mut h = glam::DMat3::IDENTITY;
        for j in 0..free {
            let o = evaluate(sweep, map, &with(&s, j, HESSIAN_STEP[j]));
            for i in 0..free {
                h.col_mut(j)[i] = (o.grad[i] - cur.grad[i]) / HESSIAN_STEP[j];
            }
        }
        let h = (h + h.transpose()) * 0.5;
        let g = glam::DVec3::new(cur.grad[0], cur.grad[1], if free == 3 { cur.grad[2] } else { 0.0 });
        // Newton where the score is concave; otherwise a gradient step scaled to the largest step.
        let newton = (free == 3 && is_negative_definite(&h))
            .then(|| -(h.inverse() * g))
            .or_else(|| (free == 2 && h.x_axis.x < 0.0 && h.x_axis.x * h.y_axis.y - h.y_axis.x * h.x_axis.y > 0.0)
                .then(|| {
                    let det = h.x_axis.x * h.y_axis.y - h.y_axis.x * h.x_axis.y;
                    glam::DVec3::new(
                        -(h.y_axis.y * g.x - h.y_axis.x * g.y) / det,
                        -(h.x_axis.x * g.y - h.x_axis.y * g.x) / det,
                        0.0,
                    )
                }));
        let mut step = newton.unwrap_or_else(|| {
            let scale = (0..free).map(|i| MAX_STEP[i] * 0.1 / g[i].abs().max(1e-300)).fold(f64::MAX, f64::min);
            g * scale
        });
        let over = (0..3).map(|i| step[i].abs() / MAX_STEP[i]).fold(0.0, f64::max);
        if over > 1.0 {
            step /= over;
        }
        let mut accepted = false;
        for _ in 0..5 {
            let trial = State { v: s.v + DVec2::new(step.x, step.y), omega: s.omega + step.z };
            let next = evaluate(sweep, map, &trial);
            if next.value > cur.value {
                s = trial;
                cur = next;
                accepted = true;
                break;
            }
            step *= 0.5;
        }
        if !accepted || (step.x.hypot(step.y) < 1e-3 && step.z.abs() < 1e-5) {
            break;
        }
    }
    Registration { state: s, score: cur.value, iterations, on_map: cur.on_map }
}

fn is_negative_definite(h: &glam::DMat3) -> bool {
    let (a, b, d) = (h.x_axis.x, h.y_axis.x, h.y_axis.y);
    a < 0.0 && a * d - b * b > 0.0 && h.determinant() < 0.0
}

/// `Σ w·M̂` of the sweep's pixels under `s`: the score of the coarse velocity search at a moving start.
pub fn score(sweep: &Sweep, map: &LocalMap, s: &State) -> f64 {
    let g = sweep.geometry(s);
    sweep
        .scan
        .pixels
        .par_chunks(4096)
        .map(|chunk| {
            chunk
                .iter()
                .map(|px| {
                    let i = px.row as usize;
                    let x = g.dir[i] * (px.range_m as f64 + g.doppler_m[i]) + g.pose[i].p;
                    px.weight as f64 * map.sample(x).0 as f64
                })
                .sum::<f64>()
        })
        .sum()
}
