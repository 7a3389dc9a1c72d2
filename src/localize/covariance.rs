//! An inverse covariance for an estimate from the curvature of the cost that IMFIL already sampled.
//!
//! IMFIL ends at a scale where the central stencil around the best point found nothing better, so the history
//! holds `x* ± hᵢ·eᵢ` for every axis (or points on one axis through x* from earlier scales). A parabola through
//! the nearest such point on each side and x* gives the second derivative `Hᵢᵢ` of the total cost along that axis.
//! The cost `J = J_radar + λ Σ(εⱼ/σⱼ)²` is read as `2λ ×` a negative log-likelihood, so that the prior alone would
//! give exactly `1/σⱼ²`: the inverse covariance is `diag(Hᵢᵢ) / (2λ)`. It is diagonal (the stencil has no
//! cross terms) and only as good as the cost's weighting; an axis without a usable bracket, or with curvature
//! below the prior's own, falls back to the prior's `1/σⱼ²`.

use super::cost::Prior;
use crate::se3::{Mat6, Vec6};

/// Per-axis curvature of the sampled cost at `best`, or None where no bracket exists.
pub fn axis_curvature(history: &[(Vec<f64>, f64)], best: &[f64], f_best: f64) -> Vec<Option<f64>> {
    let n = best.len();
    (0..n)
        .map(|i| {
            let on_axis = |x: &[f64]| (0..n).all(|j| j == i || (x[j] - best[j]).abs() <= 1e-12 * (1.0 + best[j].abs()));
            let mut below: Option<(f64, f64)> = None;
            let mut above: Option<(f64, f64)> = None;
            for (x, f) in history {
                if !on_axis(x) || !f.is_finite() {
                    continue;
                }
                let d = x[i] - best[i];
                if d < -1e-15 && below.is_none_or(|b| d > b.0) {
                    below = Some((d, *f));
                } else if d > 1e-15 && above.is_none_or(|a| d < a.0) {
                    above = Some((d, *f));
                }
            }
            let ((a, fa), (b, fb)) = (below?, above?);
            // Twice the second divided difference through (a, fa), (0, f*), (b, fb), a < 0 < b.
            Some(2.0 * ((fb - f_best) / b - (f_best - fa) / -a) / (b - a))
        })
        .collect()
}

/// The diagonal inverse covariance (see the module docs) and which axes fell back to the prior.
pub fn inverse_covariance(
    history: &[(Vec<f64>, f64)],
    best: &Vec6,
    f_best: f64,
    prior: &Prior,
) -> Option<(Mat6, [bool; 6])> {
    let curv = axis_curvature(history, best, f_best);
    from_curvature(&std::array::from_fn(|i| curv[i]), prior)
}

/// The diagonal inverse covariance from per-axis curvatures of the total cost (found by solves over subsets of
/// the axes, for instance), and which axes fell back to the prior.
pub fn from_curvature(curv: &[Option<f64>; 6], prior: &Prior) -> Option<(Mat6, [bool; 6])> {
    if prior.lambda <= 0.0 {
        return None;
    }
    let floor = prior.curvature();
    let mut m = [[0.0; 6]; 6];
    let mut fallback = [false; 6];
    for i in 0..6 {
        let h = match curv[i] {
            Some(h) if h.is_finite() && h >= floor[i] => h,
            _ => {
                fallback[i] = true;
                floor[i]
            }
        };
        m[i][i] = h / (2.0 * prior.lambda);
    }
    Some((Mat6(m), fallback))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sampled_quadratic_gives_its_curvature() {
        // f = Σ cᵢ (xᵢ − 0.1)² sampled on an uneven stencil around the minimum.
        let c = [3.0, 5.0, 7.0, 40.0, 50.0, 60.0];
        let f = |x: &[f64]| (0..6).map(|i| c[i] * (x[i] - 0.1).powi(2)).sum::<f64>();
        let best = [0.1; 6];
        let mut history = vec![(best.to_vec(), f(&best))];
        for i in 0..6 {
            for d in [-0.02, 0.03, 0.2, -0.3] {
                let mut x = best.to_vec();
                x[i] += d;
                history.push((x.clone(), f(&x)));
            }
        }
        // An off-axis point is ignored.
        history.push((vec![0.0; 6], -100.0));
        let curv = axis_curvature(&history, &best, f(&best));
        for i in 0..6 {
            assert!((curv[i].unwrap() - 2.0 * c[i]).abs() < 1e-9, "axis {i}: {:?}", curv[i]);
        }
        let prior = Prior { lambda: 0.5, sigma_m: [10.0; 3], sigma_deg: [90.0; 3] };
        let (m, fallback) = inverse_covariance(&history, &best, f(&best), &prior).unwrap();
        assert!(fallback.iter().all(|f| !f));
        assert!((m.0[3][3] - 2.0 * c[3]).abs() < 1e-9);
        // Without a bracket on axis 0 it falls back to 1/σ².
        let h2: Vec<_> = history.iter().filter(|(x, _)| x[0] == 0.1).cloned().collect();
        let (m, fallback) = inverse_covariance(&h2, &best, f(&best), &prior).unwrap();
        assert!(fallback[0] && !fallback[1]);
        assert!((m.0[0][0] - 1.0 / 100.0).abs() < 1e-12);
    }
}
