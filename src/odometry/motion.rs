//! Motion over one sweep: a constant body velocity `v = (vx, vy)` in the radar frame and a yaw that either turns
//! at a constant rate ω (no gyro) or follows the gyro. Poses within the sweep are relative to the radar at the
//! sweep's first azimuth; the pose and its derivatives per azimuth feed registration and the map update.

use glam::{DMat2, DVec2};

/// A planar pose: rotation by `yaw` and translation `p`, mapping points of its frame into the parent frame.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose2 {
    pub yaw: f64,
    pub p: DVec2,
}

impl Pose2 {
    pub fn rot(&self) -> DMat2 {
        DMat2::from_angle(self.yaw)
    }
    pub fn apply(&self, x: DVec2) -> DVec2 {
        self.rot() * x + self.p
    }
    /// `self ⊕ other`: `other` expressed in `self`'s frame, composed.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        Pose2 { yaw: wrap(self.yaw + other.yaw), p: self.apply(other.p) }
    }
    pub fn inverse(&self) -> Pose2 {
        let r = DMat2::from_angle(-self.yaw);
        Pose2 { yaw: -self.yaw, p: -(r * self.p) }
    }
}

/// An angle in (−π, π].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a.rem_euclid(t);
    if w > std::f64::consts::PI { w - t } else { w }
}

/// The gyro's yaw over a sweep: per query time the integrated yaw `θ` and `A = ∫R(θ(s))ds`, so that the
/// position under a constant body velocity is `A·v`.
#[derive(Clone, Debug)]
pub struct GyroYaw {
    pub theta: Vec<f64>,
    pub a: Vec<DMat2>,
}

/// What the sweep's state moves and how: the state is `(vx, vy, ω)`; with a gyro ω is not free.
#[derive(Clone, Copy, Debug)]
pub struct State {
    pub v: DVec2,
    pub omega: f64,
}

/// The pose at time `tau` (s since the first azimuth) under constant body velocity and constant yaw rate, with
/// its derivatives `∂p/∂v`, `∂p/∂ω` and `∂θ/∂ω = τ`.
pub fn constant_rate(state: &State, tau: f64) -> (Pose2, DMat2, DVec2, f64) {
    let theta = state.omega * tau;
    let u = 0.5 * theta;
    // The chord of an arc turning by θ points along θ/2 and is sinc(θ/2) of its length.
    let (sinc, dsinc) =
        if u.abs() < 1e-4 { (1.0 - u * u / 6.0, -u / 3.0) } else { (u.sin() / u, (u * u.cos() - u.sin()) / (u * u)) };
    let r_half = DMat2::from_angle(u);
    let dp_dv = r_half * (tau * sinc);
    let p = dp_dv * state.v;
    let rv = r_half * state.v;
    // d/dω of τ·sinc(u)·R(u)·v with du/dω = τ/2.
    let dp_dw = (rv * dsinc + DVec2::new(-rv.y, rv.x) * sinc) * (0.5 * tau * tau);
    (Pose2 { yaw: theta, p }, dp_dv, dp_dw, tau)
}

/// The pose at query `i` of a gyro yaw profile, with `∂p/∂v = A`.
pub fn gyro(state: &State, yaw: &GyroYaw, i: usize) -> (Pose2, DMat2, DVec2, f64) {
    let a = yaw.a[i];
    (Pose2 { yaw: yaw.theta[i], p: a * state.v }, a, DVec2::ZERO, 0.0)
}

/// Integrates yaw rates `rate(t)` (rad/s, bias removed) by the trapezoid rule from `times_us[0]` to each time.
pub fn integrate_yaw(times_us: &[i64], rate: &dyn Fn(i64) -> f64) -> GyroYaw {
    let mut theta = Vec::with_capacity(times_us.len());
    let mut a = Vec::with_capacity(times_us.len());
    let (mut th, mut acc) = (0.0, DMat2::ZERO);
    let mut prev_rate = rate(times_us[0]);
    for (i, &t) in times_us.iter().enumerate() {
        if i > 0 {
            // Sub-steps of at most 2 ms keep the trapezoid exact enough between sparse query times.
            let span = t - times_us[i - 1];
            let steps = (span / 2000).max(1);
            for s in 1..=steps {
                let tt = times_us[i - 1] + span * s / steps;
                let dt = (span as f64 / steps as f64) * 1e-6;
                let r = rate(tt);
                let th_new = th + 0.5 * (prev_rate + r) * dt;
                acc += (DMat2::from_angle(th) + DMat2::from_angle(th_new)) * (0.5 * dt);
                th = th_new;
                prev_rate = r;
            }
        }
        theta.push(th);
        a.push(acc);
    }
    GyroYaw { theta, a }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_rate_matches_the_gyro_integral_and_its_derivatives() {
        let s = State { v: DVec2::new(12.0, 0.4), omega: 0.6 };
        let times: Vec<i64> = (0..=250).map(|k| k * 1000).collect();
        let g = integrate_yaw(&times, &|_| 0.6);
        let (p, _, dpw, dth) = constant_rate(&s, 0.25);
        let (q, ..) = gyro(&s, &g, 250);
        assert!((p.yaw - q.yaw).abs() < 1e-12 && (p.p - q.p).length() < 1e-6, "{p:?} {q:?}");
        // ∂p/∂ω against a central difference.
        let h = 1e-5;
        let f = |w: f64| constant_rate(&State { omega: w, ..s }, 0.25).0.p;
        let num = (f(0.6 + h) - f(0.6 - h)) / (2.0 * h);
        assert!((num - dpw).length() < 1e-6 * num.length(), "{num:?} {dpw:?}");
        assert_eq!(dth, 0.25);
        let a = Pose2 { yaw: 0.3, p: DVec2::new(1.0, -2.0) };
        let id = a.compose(&a.inverse());
        assert!(id.yaw.abs() < 1e-15 && id.p.length() < 1e-12);
    }
}
