//! Implicit filtering (Kelley's IMFIL, as scikit-quant's SQImFil implements it) for bound-constrained,
//! noisy, derivative-free minimization — the optimizer of the paper.
//!
//! Variables are scaled to the unit box. At each scale h = 2^−k (k = `scale_start`…`scale_depth`) a central
//! stencil `z ± h·eᵢ` (infeasible points dropped) gives a finite-difference gradient; no stencil point better than
//! the centre is a *stencil failure* and moves to the next scale; otherwise projected quasi-Newton (BFGS) steps
//! with a backtracking line search run until the projected gradient is below `termtol·h`. Unlike the Python port,
//! every evaluation goes through a cache, so revisited points (≈11 % of a 6-D solve there) cost nothing.

// Dense n×n linear algebra reads best with index loops.
#![allow(clippy::needless_range_loop)]

use std::collections::HashMap;

/// IMFIL options. Defaults are SQImFil's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ImfilOptions {
    /// Most function evaluations (cache hits not counted). Default 10 000 (SQImFil's; a 6-D solve ends by
    /// running out of scales long before).
    pub budget: usize,
    /// Scales h = step^−k for k = start…depth. Defaults 2, 1, 8 (h = ½ … 1/256 of the box).
    pub scale_step: f64,
    pub scale_start: i32,
    pub scale_depth: i32,
    /// Inner iterations per scale are capped at `maxit · n`. Default 50.
    pub maxit: usize,
    /// Line search: step halvings after the full step (default 3, so at most 4 evaluations) and the factor.
    pub maxitarm: usize,
    pub armijo_reduction: f64,
    /// Consecutive scales converged by tolerance before stopping. Default 3.
    pub maxfail: usize,
    /// A scale converges when the projected gradient is below `termtol · h`. Default 0.01.
    pub termtol: f64,
    /// Cap quasi-Newton steps at 10·min(h, 1). Default true.
    pub limit_quasi_newton: bool,
    /// Use BFGS (false: steepest descent). Default true.
    pub quasi_newton: bool,
    /// Stop once the best value is below this. Default −1e8.
    pub target: f64,
}

impl Default for ImfilOptions {
    fn default() -> Self {
        ImfilOptions {
            budget: 10_000,
            scale_step: 2.0,
            scale_start: 1,
            scale_depth: 8,
            maxit: 50,
            maxitarm: 3,
            armijo_reduction: 0.5,
            maxfail: 3,
            termtol: 0.01,
            limit_quasi_newton: true,
            quasi_newton: true,
            target: -1e8,
        }
    }
}

/// Why the solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    ScalesExhausted,
    Budget,
    MaxFail,
    Target,
}

/// The result of a solve.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ImfilResult {
    /// Best point, in the original variables.
    pub x: Vec<f64>,
    pub f: f64,
    /// Function evaluations performed (distinct points).
    pub evaluations: usize,
    /// Evaluations answered by the cache.
    pub cache_hits: usize,
    /// Quasi-Newton iterations over all scales.
    pub iterations: usize,
    pub stop: StopReason,
    /// Every evaluation in order: (x, f).
    pub history: Vec<(Vec<f64>, f64)>,
}

/// Minimizes `f` over the box `[lo, hi]` from `x0` (which must be inside).
pub fn minimize(
    mut f: impl FnMut(&[f64]) -> f64,
    x0: &[f64],
    lo: &[f64],
    hi: &[f64],
    opt: &ImfilOptions,
) -> Result<ImfilResult, String> {
    let n = x0.len();
    if lo.len() != n || hi.len() != n || n == 0 {
        return Err(format!("x0 has {n} variables, bounds {} and {}", lo.len(), hi.len()));
    }
    let bad = |i: usize| hi[i] <= lo[i] || hi[i].is_nan() || lo[i].is_nan() || !(lo[i]..=hi[i]).contains(&x0[i]);
    if let Some(i) = (0..n).find(|&i| bad(i)) {
        return Err(format!("variable {i}: x0 = {} is not inside ({}, {})", x0[i], lo[i], hi[i]));
    }
    let to_x = |z: &[f64]| -> Vec<f64> { (0..n).map(|i| lo[i] + (hi[i] - lo[i]) * z[i]).collect() };
    let mut cache: HashMap<Vec<u64>, f64> = HashMap::new();
    let mut history = Vec::new();
    let mut hits = 0usize;
    let mut fscale = 1.0;
    let mut eval = |z: &[f64], fscale: f64, history: &mut Vec<(Vec<f64>, f64)>, hits: &mut usize| -> f64 {
        let key: Vec<u64> = z.iter().map(|v| v.to_bits()).collect();
        if let Some(v) = cache.get(&key) {
            *hits += 1;
            return *v / fscale;
        }
        let x = to_x(z);
        let mut v = f(&x);
        if !v.is_finite() {
            v = f64::MAX / 4.0; // a failed evaluation is just very bad
        }
        cache.insert(key, v);
        history.push((x, v));
        v / fscale
    };
    let mut z: Vec<f64> = (0..n).map(|i| (x0[i] - lo[i]) / (hi[i] - lo[i])).collect();
    let f0 = eval(&z, 1.0, &mut history, &mut hits);
    if f0 != 0.0 {
        fscale = 1.2 * f0.abs();
    }
    let mut fc = f0 / fscale;
    let (mut zbest, mut fbest) = (z.clone(), fc);
    let mut h_mat = identity(n);
    let mut failc = 0;
    let mut iterations = 0;
    let mut stop = StopReason::ScalesExhausted;
    let project = |v: &mut [f64]| v.iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
    'scales: for k in opt.scale_start..=opt.scale_depth {
        let h = opt.scale_step.powi(-k);
        if history.len() >= opt.budget {
            stop = StopReason::Budget;
            break;
        }
        if failc >= opt.maxfail {
            stop = StopReason::MaxFail;
            break;
        }
        if fbest * fscale <= opt.target {
            stop = StopReason::Target;
            break;
        }
        let stol = opt.termtol * h;
        z = zbest.clone();
        fc = fbest;
        let mut st = stencil(&z, fc, h, &mut |p| eval(p, fscale, &mut history, &mut hits));
        if let Some((zs, fs)) = &st.best
            && *fs < fbest
        {
            zbest = zs.clone();
            fbest = *fs;
        }
        if st.npg < stol || !st.success {
            failc = if st.success { failc + 1 } else { 0 };
            continue;
        }
        failc = 0;
        let mut itc = 0;
        let (mut zc, mut gc) = (z.clone(), st.g.clone());
        while itc < opt.maxit * n && st.npg >= stol && st.success && history.len() < opt.budget {
            itc += 1;
            iterations += 1;
            if itc > 1 && opt.quasi_newton {
                let s: Vec<f64> = (0..n).map(|i| z[i] - zc[i]).collect();
                let y: Vec<f64> = (0..n).map(|i| st.g[i] - gc[i]).collect();
                bfgs_update(&mut h_mat, &z, &s, &y);
            }
            let mut d =
                if opt.quasi_newton { solve(&h_mat, &st.g).unwrap_or_else(|| st.g.clone()) } else { st.g.clone() };
            let dn = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            let cap = 10.0 * h.min(1.0);
            if opt.limit_quasi_newton && dn > cap {
                d.iter_mut().for_each(|v| *v *= cap / dn);
            }
            // Backtracking: accept the first simple decrease.
            let mut accepted = None;
            let mut lambda = 1.0;
            for _ in 0..=opt.maxitarm {
                let mut zt: Vec<f64> = (0..n).map(|i| z[i] - lambda * d[i]).collect();
                project(&mut zt);
                let ft = eval(&zt, fscale, &mut history, &mut hits);
                if ft < fc {
                    accepted = Some((zt, ft));
                    break;
                }
                lambda *= opt.armijo_reduction;
            }
            let Some((zp, fp)) = accepted else {
                break; // line-search failure: next scale
            };
            if fp < fbest {
                zbest = zp.clone();
                fbest = fp;
            }
            zc = z.clone();
            gc = st.g.clone();
            z = zp;
            fc = fp;
            if fbest * fscale <= opt.target {
                stop = StopReason::Target;
                break 'scales;
            }
            if history.len() >= opt.budget {
                stop = StopReason::Budget;
                break 'scales;
            }
            st = stencil(&z, fc, h, &mut |p| eval(p, fscale, &mut history, &mut hits));
            if let Some((zs, fs)) = &st.best
                && *fs < fbest
            {
                zbest = zs.clone();
                fbest = *fs;
            }
            if !st.success {
                break;
            }
        }
    }
    Ok(ImfilResult {
        x: to_x(&zbest),
        f: fbest * fscale,
        evaluations: history.len(),
        cache_hits: hits,
        iterations,
        stop,
        history,
    })
}

struct Stencil {
    g: Vec<f64>,
    /// ‖z − clamp(z − g)‖∞.
    npg: f64,
    /// Some stencil point beat the centre.
    success: bool,
    best: Option<(Vec<f64>, f64)>,
}

fn stencil(z: &[f64], fc: f64, h: f64, eval: &mut dyn FnMut(&[f64]) -> f64) -> Stencil {
    let n = z.len();
    let mut g = vec![0.0; n];
    let mut best: Option<(Vec<f64>, f64)> = None;
    for i in 0..n {
        let mut side = |sign: f64| -> Option<f64> {
            let v = z[i] + sign * h;
            if !(0.0..=1.0).contains(&v) {
                return None; // infeasible stencil points are dropped, not projected
            }
            let mut p = z.to_vec();
            p[i] = v;
            let fv = eval(&p);
            if best.as_ref().is_none_or(|b| fv < b.1) {
                best = Some((p, fv));
            }
            Some(fv)
        };
        let (fp, fm) = (side(1.0), side(-1.0));
        g[i] = match (fp, fm) {
            (Some(a), Some(b)) => (a - b) / (2.0 * h),
            (Some(a), None) => (a - fc) / h,
            (None, Some(b)) => (fc - b) / h,
            (None, None) => 0.0,
        };
    }
    let success = best.as_ref().is_some_and(|b| b.1 < fc - 1e-14);
    let npg = (0..n).map(|i| (z[i] - (z[i] - g[i]).clamp(0.0, 1.0)).abs()).fold(0.0, f64::max);
    Stencil { g, npg, success, best }
}

fn identity(n: usize) -> Vec<Vec<f64>> {
    (0..n).map(|i| (0..n).map(|j| if i == j { 1.0 } else { 0.0 }).collect()).collect()
}

/// Projected BFGS update of the model Hessian (SQImFil `bfupdate`): bound-active variables are frozen.
fn bfgs_update(h: &mut [Vec<f64>], z: &[f64], s: &[f64], y: &[f64]) {
    let n = z.len();
    let free: Vec<f64> = z.iter().map(|&v| if v > 1e-6 && v < 1.0 - 1e-6 { 1.0 } else { 0.0 }).collect();
    let y: Vec<f64> = (0..n).map(|i| y[i] * free[i]).collect();
    let ys: f64 = (0..n).map(|i| y[i] * s[i]).sum();
    if ys <= 0.0 {
        return;
    }
    let hs: Vec<f64> = (0..n).map(|i| (0..n).map(|j| h[i][j] * s[j]).sum()).collect();
    let shs: f64 = (0..n).map(|i| s[i] * hs[i]).sum();
    if shs <= 0.0 {
        return;
    }
    let mut next = identity(n);
    for i in 0..n {
        for j in 0..n {
            let prh = free[i] * h[i][j] * free[j];
            next[i][j] = prh + y[i] * y[j] / ys - free[i] * (hs[i] * hs[j] / shs) * free[j];
            // H ← I − Pr + H: frozen variables get identity rows.
            if i == j {
                next[i][j] += 1.0 - free[i];
            }
        }
    }
    if condition(&next) > 1e6 {
        next = identity(n);
    }
    h.iter_mut().zip(next).for_each(|(a, b)| *a = b);
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting; `None` when singular.
fn solve(a: &[Vec<f64>], b: &[f64]) -> Option<Vec<f64>> {
    let n = b.len();
    let mut m: Vec<Vec<f64>> = a.iter().zip(b).map(|(r, &v)| r.iter().copied().chain([v]).collect()).collect();
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[p][c].abs() < 1e-300 {
            return None;
        }
        m.swap(c, p);
        for r in c + 1..n {
            let f = m[r][c] / m[c][c];
            for k in c..=n {
                m[r][k] -= f * m[c][k];
            }
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        x[r] = (m[r][n] - (r + 1..n).map(|k| m[r][k] * x[k]).sum::<f64>()) / m[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// 2-norm condition number of a symmetric matrix (cyclic Jacobi eigenvalues).
fn condition(a: &[Vec<f64>]) -> f64 {
    let n = a.len();
    let mut m: Vec<Vec<f64>> = a.to_vec();
    for _ in 0..50 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i][j] * m[i][j])
            .sum();
        if off < 1e-22 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if m[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
                for k in 0..n {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - s * mkq;
                    m[k][q] = s * mkp + c * mkq;
                }
                for k in 0..n {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - s * mqk;
                    m[q][k] = s * mpk + c * mqk;
                }
            }
        }
    }
    let eig: Vec<f64> = (0..n).map(|i| m[i][i].abs()).collect();
    let (mx, mn) = eig.iter().fold((0.0f64, f64::INFINITY), |(a, b), &v| (a.max(v), b.min(v)));
    if mn == 0.0 { f64::INFINITY } else { mx / mn }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_algebra_helpers() {
        let a = vec![vec![4.0, 1.0], vec![1.0, 3.0]];
        let x = solve(&a, &[1.0, 2.0]).unwrap();
        assert!((4.0 * x[0] + x[1] - 1.0).abs() < 1e-12 && (x[0] + 3.0 * x[1] - 2.0).abs() < 1e-12);
        let c = condition(&a);
        let (l1, l2) = ((7.0 + 5f64.sqrt()) / 2.0, (7.0 - 5f64.sqrt()) / 2.0);
        assert!((c - l1 / l2).abs() < 1e-9, "{c}");
        assert!(solve(&[vec![0.0, 0.0], vec![0.0, 0.0]], &[1.0, 1.0]).is_none());
    }
}
