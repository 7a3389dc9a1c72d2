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
}

/// Parameters of a registration: the sweep's velocity `(vx, vy, ω)` and a correction `(dx, dy, dθ)` of its
/// predicted start pose (odometry frame). The start is free because under a fixed start a position error turns
/// into a velocity error of the opposite sign at the next sweep, which oscillates without decaying.
pub const PARAMETERS: usize = 6;

fn apply(init: &State, start: &Pose2, x: &[f64; PARAMETERS]) -> (State, Pose2) {
    (
        State { v: init.v + DVec2::new(x[0], x[1]), omega: init.omega + x[2] },
        Pose2 { yaw: start.yaw + x[5], p: start.p + DVec2::new(x[3], x[4]) },
    )
}

/// The score `Σ w·M̂(x)` of a sweep's pixels and its gradient over the [`PARAMETERS`].
#[derive(Clone, Copy, Default)]
struct Score {
    value: f64,
    grad: [f64; PARAMETERS],
    on_map: usize,
}

impl Score {
    fn add(mut self, o: Score) -> Score {
        self.value += o.value;
        self.on_map += o.on_map;
        for i in 0..PARAMETERS {
            self.grad[i] += o.grad[i];
        }
        self
    }
}

fn evaluate(sweep: &Sweep, map: &LocalMap, s: &State) -> Score {
    let g = sweep.geometry(s);
    let scan = sweep.scan;
    let origin = sweep.start.p;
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
                let arm = x - origin;
                let dth = grad.dot(DVec2::new(-arm.y, arm.x));
                for (k, d) in [dv.x, dv.y, dw, grad.x, grad.y, dth].into_iter().enumerate() {
                    acc.grad[k] += w * d;
                }
            }
            acc
        })
        // Combined in chunk order, so that the score does not depend on how the threads shared the chunks.
        .collect::<Vec<Score>>()
        .into_iter()
        .fold(Score::default(), Score::add)
}

/// The result of one registration.
#[derive(Clone, Copy, Debug)]
pub struct Registration {
    pub state: State,
    /// The corrected start pose.
    pub start: Pose2,
    pub score: f64,
    pub iterations: usize,
    /// Pixels that landed where the map has a gradient.
    pub on_map: usize,
}

/// Finite-difference steps of the Hessian, per parameter: 0.05 m/s moves a pixel 1.25 cm over a sweep, 2 mrad/s
/// turns the far end of the window by 6 cm, 1 cm and 0.2 mrad likewise.
const HESSIAN_STEP: [f64; PARAMETERS] = [0.05, 0.05, 0.002, 0.01, 0.01, 2e-4];
/// The largest step a Newton iteration takes, per parameter.
const MAX_STEP: [f64; PARAMETERS] = [1.0, 1.0, 0.05, 0.3, 0.3, 0.005];

/// Maximizes the score from `init` and the sweep's predicted start by Newton's method on the analytic gradient
/// and a finite-difference Hessian, halving a step that does not raise the score. `free` says which
/// [`PARAMETERS`] move (with a gyro, or in a guard's re-solve, ω and the start's yaw are held).
pub fn register(
    sweep: &Sweep,
    map: &LocalMap,
    init: State,
    free: [bool; PARAMETERS],
    max_iterations: usize,
) -> Registration {
    let idx: Vec<usize> = (0..PARAMETERS).filter(|&k| free[k]).collect();
    let n = idx.len();
    let eval = |x: &[f64; PARAMETERS]| {
        let (s, start) = apply(&init, &sweep.start, x);
        evaluate(&Sweep { start, ..*sweep }, map, &s)
    };
    let mut x = [0.0; PARAMETERS];
    let mut cur = eval(&x);
    let mut iterations = 0;
    // The Hessian is computed at the start and again only after a step that had to be halved: near the
    // optimum it changes little, and each computation costs a pass over the pixels per free parameter.
    let mut hessian: Option<Vec<Vec<f64>>> = None;
    while iterations < max_iterations {
        iterations += 1;
        let h = hessian.get_or_insert_with(|| {
            // H[a][b] = ∂grad_a/∂x_b by forward differences, symmetrized.
            let mut h = vec![vec![0.0; n]; n];
            for (b, &kb) in idx.iter().enumerate() {
                let mut xp = x;
                xp[kb] += HESSIAN_STEP[kb];
                let o = eval(&xp);
                for (a, &ka) in idx.iter().enumerate() {
                    h[a][b] = (o.grad[ka] - cur.grad[ka]) / HESSIAN_STEP[kb];
                }
            }
            symmetrize(&mut h);
            h
        });
        let g: Vec<f64> = idx.iter().map(|&k| cur.grad[k]).collect();
        // Newton where the score is concave (−H positive definite); otherwise a scaled gradient step.
        let neg: Vec<Vec<f64>> = h.iter().map(|r| r.iter().map(|v| -v).collect()).collect();
        let mut step: Vec<f64> = cholesky_solve(&neg, &g).unwrap_or_else(|| {
            let scale =
                idx.iter().zip(&g).map(|(&k, gk)| 0.1 * MAX_STEP[k] / gk.abs().max(1e-300)).fold(f64::MAX, f64::min);
            g.iter().map(|v| v * scale).collect()
        });
        let over = idx.iter().zip(&step).map(|(&k, d)| d.abs() / MAX_STEP[k]).fold(0.0, f64::max);
        if over > 1.0 {
            step.iter_mut().for_each(|d| *d /= over);
        }
        let mut accepted = false;
        let mut halved = false;
        for _ in 0..5 {
            let mut xt = x;
            for (&k, d) in idx.iter().zip(&step) {
                xt[k] += d;
            }
            let next = eval(&xt);
            if next.value > cur.value {
                x = xt;
                cur = next;
                accepted = true;
                break;
            }
            step.iter_mut().for_each(|d| *d *= 0.5);
            halved = true;
        }
        let small = idx.iter().zip(&step).all(|(&k, d)| d.abs() < 1e-3 * MAX_STEP[k]);
        if !accepted || small {
            break;
        }
        if halved {
            hessian = None;
        }
    }
    let (state, start) = apply(&init, &sweep.start, &x);
    Registration { state, start, score: cur.value, iterations, on_map: cur.on_map }
}

/// `H ← (H + Hᵀ)/2`.
#[allow(clippy::needless_range_loop)] // both triangles are indexed at once
fn symmetrize(h: &mut [Vec<f64>]) {
    for a in 0..h.len() {
        for b in 0..a {
            let m = 0.5 * (h[a][b] + h[b][a]);
            h[a][b] = m;
            h[b][a] = m;
        }
    }
}

/// Solves `A·x = b` for symmetric positive definite `A`; `None` when it is not.
fn cholesky_solve(a: &[Vec<f64>], b: &[f64]) -> Option<Vec<f64>> {
    let n = b.len();
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (y[i] - (i + 1..n).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// `Σ w·M̂` of the sweep's pixels under `s`: the score of the coarse velocity search at a moving start.
pub fn score(sweep: &Sweep, map: &LocalMap, s: &State) -> f64 {
    let g = sweep.geometry(s);
    crate::runtime::ordered_sum(sweep.scan.pixels.par_chunks(4096).map(|chunk| {
        chunk
            .iter()
            .map(|px| {
                let i = px.row as usize;
                let x = g.dir[i] * (px.range_m as f64 + g.doppler_m[i]) + g.pose[i].p;
                px.weight as f64 * map.sample(x).0 as f64
            })
            .sum::<f64>()
    }))
}
