//! SO(3) and SE(3) on glam's f64 types, after Barfoot (State Estimation for Robotics, ch. 7).
//!
//! Conventions used throughout drlisa:
//! - `T_ab` maps points in frame b to frame a: `p_a = T_ab · p_b`.
//! - A tangent vector is `ξ = [ρ; φ]`, translation first, rotation second.
//! - `exp(ξ^) = [[C, Jρ], [0ᵀ, 1]]` with `C = exp(φ^)` and `J` the SO(3) left Jacobian.
//! - Perturbations are on the left: `T = exp(ε^) · Ť`.
//!
//! Roll/pitch/yaw follow pyboreas exactly (`yawPitchRollToRot`, `rotToRollPitchYaw`), so that poses read from
//! Boreas CSVs and errors reported by `drlisa eval` agree with the devkit to machine precision.

use glam::{DMat3, DMat4, DQuat, DVec3, DVec4};
use std::ops::{Add, Mul, Sub};

/// A tangent vector of SE(3), `[ρ; φ]`.
pub type Vec6 = [f64; 6];

/// Below this rotation angle (rad) the closed forms lose digits; their Taylor series are used instead.
const SMALL_ANGLE: f64 = 1e-2;

/// A dense 6×6 matrix in row-major order (adjoints, Jacobians, covariances).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mat6(pub [[f64; 6]; 6]);

impl Mat6 {
    pub const ZERO: Mat6 = Mat6([[0.0; 6]; 6]);

    pub fn identity() -> Mat6 {
        let mut m = Mat6::ZERO;
        for i in 0..6 {
            m.0[i][i] = 1.0;
        }
        m
    }

    /// Builds `[[a, b], [c, d]]` from 3×3 blocks.
    pub fn from_blocks(a: DMat3, b: DMat3, c: DMat3, d: DMat3) -> Mat6 {
        let mut m = Mat6::ZERO;
        for (bi, bj, blk) in [(0, 0, a), (0, 3, b), (3, 0, c), (3, 3, d)] {
            for i in 0..3 {
                for j in 0..3 {
                    m.0[bi + i][bj + j] = blk.col(j)[i];
                }
            }
        }
        m
    }

    pub fn transpose(&self) -> Mat6 {
        let mut m = Mat6::ZERO;
        for i in 0..6 {
            for j in 0..6 {
                m.0[i][j] = self.0[j][i];
            }
        }
        m
    }

    pub fn mul_vec(&self, v: &Vec6) -> Vec6 {
        let mut out = [0.0; 6];
        for (i, row) in self.0.iter().enumerate() {
            out[i] = row.iter().zip(v).map(|(a, b)| a * b).sum();
        }
        out
    }

    /// Largest absolute entry of `self − other`.
    pub fn max_abs_diff(&self, other: &Mat6) -> f64 {
        let mut d: f64 = 0.0;
        for i in 0..6 {
            for j in 0..6 {
                d = d.max((self.0[i][j] - other.0[i][j]).abs());
            }
        }
        d
    }
}

impl Mul for Mat6 {
    type Output = Mat6;
    fn mul(self, rhs: Mat6) -> Mat6 {
        let mut m = Mat6::ZERO;
        for i in 0..6 {
            for k in 0..6 {
                let a = self.0[i][k];
                for j in 0..6 {
                    m.0[i][j] += a * rhs.0[k][j];
                }
            }
        }
        m
    }
}

impl Add for Mat6 {
    type Output = Mat6;
    fn add(self, rhs: Mat6) -> Mat6 {
        let mut m = self;
        for i in 0..6 {
            for j in 0..6 {
                m.0[i][j] += rhs.0[i][j];
            }
        }
        m
    }
}

impl Sub for Mat6 {
    type Output = Mat6;
    fn sub(self, rhs: Mat6) -> Mat6 {
        let mut m = self;
        for i in 0..6 {
            for j in 0..6 {
                m.0[i][j] -= rhs.0[i][j];
            }
        }
        m
    }
}

impl Mul<f64> for Mat6 {
    type Output = Mat6;
    fn mul(self, s: f64) -> Mat6 {
        let mut m = self;
        m.0.iter_mut().flatten().for_each(|x| *x *= s);
        m
    }
}

/// Splits `ξ` into `(ρ, φ)`.
pub fn split(xi: &Vec6) -> (DVec3, DVec3) {
    (DVec3::new(xi[0], xi[1], xi[2]), DVec3::new(xi[3], xi[4], xi[5]))
}

/// Joins `(ρ, φ)` into `ξ`.
pub fn join(rho: DVec3, phi: DVec3) -> Vec6 {
    [rho.x, rho.y, rho.z, phi.x, phi.y, phi.z]
}

/// The skew-symmetric matrix `v^` with `v^ · w = v × w`.
pub fn hat(v: DVec3) -> DMat3 {
    DMat3::from_cols(DVec3::new(0.0, v.z, -v.y), DVec3::new(-v.z, 0.0, v.x), DVec3::new(v.y, -v.x, 0.0))
}

/// Inverse of [`hat`] (reads the skew part; a non-skew input is antisymmetrized).
pub fn vee(m: DMat3) -> DVec3 {
    let e = |r: usize, c: usize| m.col(c)[r];
    DVec3::new(e(2, 1) - e(1, 2), e(0, 2) - e(2, 0), e(1, 0) - e(0, 1)) * 0.5
}

/// SO(3) exponential `C = exp(φ^)` (Rodrigues).
pub fn so3_exp(phi: DVec3) -> DMat3 {
    let angle = phi.length();
    let p = hat(phi);
    if angle < SMALL_ANGLE {
        let a2 = angle * angle;
        // sin(θ)/θ and (1−cos θ)/θ² to O(θ⁶).
        let s = 1.0 - a2 / 6.0 + a2 * a2 / 120.0;
        let c = 0.5 - a2 / 24.0 + a2 * a2 / 720.0;
        return DMat3::IDENTITY + p * s + p * p * c;
    }
    DMat3::IDENTITY + p * (angle.sin() / angle) + p * p * ((1.0 - angle.cos()) / (angle * angle))
}

/// SO(3) logarithm, the `φ` with `exp(φ^) = C` and `|φ| ≤ π`. Goes through a unit quaternion, which stays
/// accurate near 0 and near π where `arccos((tr C − 1)/2)` does not.
pub fn so3_log(c: DMat3) -> DVec3 {
    let mut q = DQuat::from_mat3(&c).normalize();
    if q.w < 0.0 {
        q = -q;
    }
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-300 {
        return DVec3::ZERO;
    }
    let angle = 2.0 * s.atan2(q.w);
    if angle < SMALL_ANGLE {
        // 2·atan2(s, w)/s → 2/w · (1 + s²/(3w²)) for small s.
        let w = q.w;
        return v * (2.0 / w) * (1.0 - s * s / (3.0 * w * w));
    }
    v * (angle / s)
}

/// SO(3) left Jacobian `J(φ) = Σ (φ^)ⁿ/(n+1)!`.
pub fn so3_left_jacobian(phi: DVec3) -> DMat3 {
    let angle = phi.length();
    let p = hat(phi);
    if angle < SMALL_ANGLE {
        let a2 = angle * angle;
        let b = 0.5 - a2 / 24.0 + a2 * a2 / 720.0;
        let c = 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0;
        return DMat3::IDENTITY + p * b + p * p * c;
    }
    let a2 = angle * angle;
    DMat3::IDENTITY + p * ((1.0 - angle.cos()) / a2) + p * p * ((angle - angle.sin()) / (a2 * angle))
}

/// Inverse of the SO(3) left Jacobian. Singular at |φ| = 2π; finite for |φ| ≤ π.
pub fn so3_left_jacobian_inv(phi: DVec3) -> DMat3 {
    let angle = phi.length();
    let p = hat(phi);
    let coeff = if angle < SMALL_ANGLE {
        // (1 − (θ/2)cot(θ/2))/θ² = 1/12 + θ²/720 + θ⁴/30240.
        let a2 = angle * angle;
        1.0 / 12.0 + a2 / 720.0 + a2 * a2 / 30240.0
    } else {
        let half = 0.5 * angle;
        (1.0 - half / half.tan()) / (angle * angle)
    };
    DMat3::IDENTITY - p * 0.5 + p * p * coeff
}

/// The 4×4 matrix `ξ^ = [[φ^, ρ], [0ᵀ, 0]]`.
pub fn se3_hat(xi: &Vec6) -> DMat4 {
    let (rho, phi) = split(xi);
    let r = hat(phi);
    DMat4::from_cols(r.col(0).extend(0.0), r.col(1).extend(0.0), r.col(2).extend(0.0), rho.extend(0.0))
}

/// Inverse of [`se3_hat`].
pub fn se3_vee(m: DMat4) -> Vec6 {
    join(m.col(3).truncate(), vee(rotation(&m)))
}

/// The 6×6 matrix `ξ^⋏ = [[φ^, ρ^], [0, φ^]]`, the adjoint of `ξ^` in the Lie algebra.
pub fn curly_hat(xi: &Vec6) -> Mat6 {
    let (rho, phi) = split(xi);
    Mat6::from_blocks(hat(phi), hat(rho), DMat3::ZERO, hat(phi))
}

/// Rotation block of a 4×4 transform.
pub fn rotation(t: &DMat4) -> DMat3 {
    DMat3::from_mat4(*t)
}

/// Translation column of a 4×4 transform.
pub fn translation(t: &DMat4) -> DVec3 {
    t.col(3).truncate()
}

/// Builds `[[C, r], [0ᵀ, 1]]`.
pub fn from_rt(c: DMat3, r: DVec3) -> DMat4 {
    DMat4::from_cols(c.col(0).extend(0.0), c.col(1).extend(0.0), c.col(2).extend(0.0), r.extend(1.0))
}

/// Inverse of a rigid transform, `[[Cᵀ, −Cᵀr], [0ᵀ, 1]]` (exact, unlike a general 4×4 inverse).
pub fn inverse(t: &DMat4) -> DMat4 {
    let ct = rotation(t).transpose();
    from_rt(ct, -(ct * translation(t)))
}

/// SE(3) exponential `T = exp(ξ^) = [[C, Jρ], [0ᵀ, 1]]`.
pub fn se3_exp(xi: &Vec6) -> DMat4 {
    let (rho, phi) = split(xi);
    from_rt(so3_exp(phi), so3_left_jacobian(phi) * rho)
}

/// SE(3) logarithm, the `ξ` with `exp(ξ^) = T` and `|φ| ≤ π`.
pub fn se3_log(t: &DMat4) -> Vec6 {
    let phi = so3_log(rotation(t));
    join(so3_left_jacobian_inv(phi) * translation(t), phi)
}

/// Adjoint `Ad(T) = [[C, r^C], [0, C]]`, so that `T exp(ξ^) T⁻¹ = exp((Ad(T) ξ)^)`.
pub fn adjoint(t: &DMat4) -> Mat6 {
    let c = rotation(t);
    Mat6::from_blocks(c, hat(translation(t)) * c, DMat3::ZERO, c)
}

/// The `Q(ρ, φ)` block of the SE(3) left Jacobian (Barfoot eq. 7.86; micro-Lie eq. 180).
pub fn q_block(rho: DVec3, phi: DVec3) -> DMat3 {
    let angle = phi.length();
    let (c1, c2, c3) = if angle < SMALL_ANGLE {
        let a2 = angle * angle;
        (
            1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0,
            1.0 / 24.0 - a2 / 720.0 + a2 * a2 / 40320.0,
            1.0 / 120.0 - a2 / 2520.0 + a2 * a2 / 120960.0,
        )
    } else {
        let (s, c) = angle.sin_cos();
        let a2 = angle * angle;
        (
            (angle - s) / (a2 * angle),
            (a2 + 2.0 * c - 2.0) / (2.0 * a2 * a2),
            (2.0 * angle - 3.0 * s + angle * c) / (2.0 * a2 * a2 * angle),
        )
    };
    let p = hat(phi);
    let r = hat(rho);
    r * 0.5
        + (p * r + r * p + p * r * p) * c1
        + (p * p * r + r * p * p - p * r * p * 3.0) * c2
        + (p * r * p * p + p * p * r * p) * c3
}

/// SE(3) left Jacobian `𝒥 = [[J, Q], [0, J]]`, with `exp((ξ+δ)^) ≈ exp((𝒥δ)^) exp(ξ^)`.
pub fn se3_left_jacobian(xi: &Vec6) -> Mat6 {
    let (rho, phi) = split(xi);
    let j = so3_left_jacobian(phi);
    Mat6::from_blocks(j, q_block(rho, phi), DMat3::ZERO, j)
}

/// Inverse of the SE(3) left Jacobian, `[[J⁻¹, −J⁻¹QJ⁻¹], [0, J⁻¹]]`.
pub fn se3_left_jacobian_inv(xi: &Vec6) -> Mat6 {
    let (rho, phi) = split(xi);
    let ji = so3_left_jacobian_inv(phi);
    Mat6::from_blocks(ji, -(ji * q_block(rho, phi) * ji), DMat3::ZERO, ji)
}

/// Geodesic interpolation `T(α) = exp(α · log(T₁ T₀⁻¹)) · T₀`: α = 0 gives `T₀`, α = 1 gives `T₁`.
pub fn interpolate(t0: &DMat4, t1: &DMat4, alpha: f64) -> DMat4 {
    let xi = se3_log(&(*t1 * inverse(t0)));
    se3_exp(&xi.map(|x| x * alpha)) * *t0
}

/// The pose at time `t` (µs) between poses stamped `t0` and `t1` (µs), with constant body velocity. Outside
/// `[t0, t1]` this extrapolates along the same geodesic.
pub fn pose_at_time(t0: i64, pose0: &DMat4, t1: i64, pose1: &DMat4, t: i64) -> DMat4 {
    if t1 == t0 {
        return *pose0;
    }
    // Differences of µs stamps are exact in f64 (|Δ| ≪ 2⁵³).
    let alpha = (t - t0) as f64 / (t1 - t0) as f64;
    interpolate(pose0, pose1, alpha)
}

/// Height, roll and pitch of a z-up frame's pose `T_world←frame`: `[z (m), roll, pitch (rad)]`, roll and pitch
/// as in the yaw-pitch-roll (ZYX) Euler angles.
pub fn z_roll_pitch(t: &DMat4) -> [f64; 3] {
    let c = rotation(t);
    // Row 2 of C = [−sin p, cos p sin r, cos p cos r] (glam stores columns: c.x_axis.z is C[2][0]).
    let roll = c.y_axis.z.atan2(c.z_axis.z);
    let pitch = (-c.x_axis.z).clamp(-1.0, 1.0).asin();
    [translation(t).z, roll, pitch]
}

/// pyboreas `roll(r)`: the passive rotation about x.
pub fn roll_matrix(r: f64) -> DMat3 {
    let (s, c) = r.sin_cos();
    rows3([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
}

/// pyboreas `pitch(p)`: the passive rotation about y.
pub fn pitch_matrix(p: f64) -> DMat3 {
    let (s, c) = p.sin_cos();
    rows3([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
}

/// pyboreas `yaw(y)`: the passive rotation about z.
pub fn yaw_matrix(y: f64) -> DMat3 {
    let (s, c) = y.sin_cos();
    rows3([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
}

/// pyboreas `yawPitchRollToRot(y, p, r) = roll(r) · pitch(p) · yaw(y)`, the rotation of a Boreas pose row.
pub fn yaw_pitch_roll_to_rot(yaw: f64, pitch: f64, roll: f64) -> DMat3 {
    roll_matrix(roll) * pitch_matrix(pitch) * yaw_matrix(yaw)
}

/// pyboreas `rotToRollPitchYaw(C)`, returning `(roll, pitch, yaw)`; the inverse of [`yaw_pitch_roll_to_rot`]
/// for |pitch| < π/2, with pyboreas' own branch at gimbal lock.
pub fn rot_to_roll_pitch_yaw(c: &DMat3) -> (f64, f64, f64) {
    let e = |r: usize, col: usize| c.col(col)[r];
    let (i, j, k) = (2, 1, 0);
    let c_y = (e(i, i) * e(i, i) + e(j, i) * e(j, i)).sqrt();
    if c_y > 1e-14 {
        (e(j, i).atan2(e(i, i)), (-e(k, i)).atan2(c_y), e(k, j).atan2(e(k, k)))
    } else {
        (0.0, (-e(k, i)).atan2(c_y), (-e(j, k)).atan2(e(j, j)))
    }
}

/// A 3×3 matrix from rows (glam stores columns).
pub fn rows3(r: [[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols_array_2d(&r).transpose()
}

/// A 4×4 matrix from rows (glam stores columns).
pub fn rows4(r: [[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(&r).transpose()
}

/// The rows of a 4×4 matrix.
pub fn to_rows4(m: &DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// Whether `t` is a proper rigid transform: finite, bottom row `[0 0 0 1]`, `CᵀC = I` and `det C = 1`
/// within `tol`.
pub fn is_rigid(t: &DMat4, tol: f64) -> bool {
    if !t.is_finite() || (t.row(3) - DVec4::new(0.0, 0.0, 0.0, 1.0)).abs().max_element() > tol {
        return false;
    }
    let c = rotation(t);
    let err = (c.transpose() * c - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |m, x| m.max(x.abs()));
    err <= tol && (c.determinant() - 1.0).abs() <= tol
}

/// Largest absolute entry of `a − b`.
pub fn max_abs_diff4(a: &DMat4, b: &DMat4) -> f64 {
    (*a - *b).to_cols_array().iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// exp of a general 4×4 matrix by scaling and squaring with a long Taylor series: the numerical reference.
    fn expm4(a: DMat4) -> DMat4 {
        let norm = a.to_cols_array().iter().map(|x| x.abs()).sum::<f64>();
        let squarings = (norm / 0.25).log2().ceil().max(0.0) as i32;
        let scaled = a * (0.5f64).powi(squarings);
        let (mut sum, mut term) = (DMat4::IDENTITY, DMat4::IDENTITY);
        for n in 1..30 {
            term = term * scaled * (1.0 / n as f64);
            sum += term;
        }
        (0..squarings).fold(sum, |m, _| m * m)
    }

    /// exp of a 6×6 matrix, same method.
    fn expm6(a: Mat6) -> Mat6 {
        let norm: f64 = a.0.iter().flatten().map(|x| x.abs()).sum();
        let squarings = (norm / 0.25).log2().ceil().max(0.0) as i32;
        let scaled = a * (0.5f64).powi(squarings);
        let (mut sum, mut term) = (Mat6::identity(), Mat6::identity());
        for n in 1..30 {
            term = term * scaled * (1.0 / n as f64);
            sum = sum + term;
        }
        (0..squarings).fold(sum, |m, _| m * m)
    }

    /// The series Σ Aⁿ/(n+1)! for a 6×6 matrix (the definition of the left Jacobian).
    fn jac_series6(a: Mat6) -> Mat6 {
        let (mut sum, mut term) = (Mat6::identity(), Mat6::identity());
        for n in 1..40 {
            term = term * a * (1.0 / (n + 1) as f64);
            sum = sum + term;
        }
        sum
    }

    /// A deterministic spread of tangent vectors: tiny, small, moderate, large and near-π rotations.
    fn samples() -> Vec<Vec6> {
        let mut out = vec![[0.0; 6], [1e-9, -2e-9, 3e-9, 1e-10, 2e-10, -1e-10], [0.3, -0.2, 0.1, 1e-3, -2e-3, 5e-4]];
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for scale in [5e-3, 0.05, 0.5, 1.5, 2.8] {
            for _ in 0..6 {
                let rho = DVec3::new(rnd(), rnd(), rnd()) * 3.0;
                let phi = DVec3::new(rnd(), rnd(), rnd()).normalize() * scale;
                out.push(join(rho, phi));
            }
        }
        // Just below π, about each axis and a skew one.
        for axis in [DVec3::X, DVec3::Y, DVec3::Z, DVec3::new(1.0, -2.0, 0.5).normalize()] {
            out.push(join(DVec3::new(0.4, -1.0, 2.0), axis * (std::f64::consts::PI - 1e-7)));
        }
        out
    }

    fn close6(a: &Vec6, b: &Vec6) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn hat_vee_round_trip_and_cross_product() {
        let v = DVec3::new(0.3, -1.2, 2.5);
        let w = DVec3::new(-0.7, 0.1, 0.4);
        assert!((hat(v) * w - v.cross(w)).length() < 1e-15);
        assert_eq!(vee(hat(v)), v);
        let xi = [1.0, 2.0, 3.0, 0.1, -0.2, 0.3];
        assert_eq!(se3_vee(se3_hat(&xi)), xi);
    }

    #[test]
    fn exp_matches_numerical_matrix_exponential() {
        for xi in samples() {
            let ours = se3_exp(&xi);
            let reference = expm4(se3_hat(&xi));
            assert!(max_abs_diff4(&ours, &reference) < 1e-12, "xi={xi:?}: {}", max_abs_diff4(&ours, &reference));
            assert!(is_rigid(&ours, 1e-12));
        }
    }

    #[test]
    fn log_inverts_exp_including_near_zero_and_near_pi() {
        for xi in samples() {
            let back = se3_log(&se3_exp(&xi));
            assert!(close6(&back, &xi) < 1e-8, "xi={xi:?} back={back:?}");
            // And exp(log(T)) = T holds to machine precision even where ξ itself is ill-conditioned (near π).
            let t = se3_exp(&xi);
            assert!(max_abs_diff4(&se3_exp(&se3_log(&t)), &t) < 1e-12);
        }
        // Exactly π: the log is ±π·axis; either sign is a valid log and exp must give the same rotation back.
        let c = so3_exp(DVec3::new(0.0, 0.0, std::f64::consts::PI));
        let phi = so3_log(c);
        assert!((phi.length() - std::f64::consts::PI).abs() < 1e-12);
        assert!((so3_exp(phi) - c).to_cols_array().iter().all(|x| x.abs() < 1e-12));
    }

    #[test]
    fn adjoint_matches_exp_of_curly_hat_and_conjugation() {
        for xi in samples() {
            let t = se3_exp(&xi);
            let ad = adjoint(&t);
            assert!(ad.max_abs_diff(&expm6(curly_hat(&xi))) < 1e-10, "xi={xi:?}");
            // T exp(δ^) T⁻¹ = exp((Ad(T)δ)^).
            let d = [0.01, -0.02, 0.03, 0.004, -0.005, 0.006];
            let lhs = t * se3_exp(&d) * inverse(&t);
            let rhs = se3_exp(&ad.mul_vec(&d));
            assert!(max_abs_diff4(&lhs, &rhs) < 1e-11);
        }
    }

    #[test]
    fn left_jacobians_match_series_and_are_inverse() {
        for xi in samples() {
            let (_, phi) = split(&xi);
            if phi.length() > 3.0 {
                continue; // the series converges slowly near π; exactness there is covered by the inverse check
            }
            let j = se3_left_jacobian(&xi);
            let series = jac_series6(curly_hat(&xi));
            assert!(j.max_abs_diff(&series) < 1e-10, "xi={xi:?}: {}", j.max_abs_diff(&series));
            let so3 = so3_left_jacobian(phi);
            let so3_series = DMat3::IDENTITY + hat(phi) * 0.5 + hat(phi) * hat(phi) * (1.0 / 6.0);
            if phi.length() < 1e-4 {
                assert!((so3 - so3_series).to_cols_array().iter().all(|x| x.abs() < 1e-12));
            }
        }
        for xi in samples() {
            let prod = se3_left_jacobian(&xi) * se3_left_jacobian_inv(&xi);
            assert!(prod.max_abs_diff(&Mat6::identity()) < 1e-9, "xi={xi:?}");
        }
    }

    #[test]
    fn left_jacobian_describes_left_perturbation() {
        for xi in samples().into_iter().filter(|x| split(x).1.length() < 2.5) {
            let d = [1e-6, -2e-6, 1.5e-6, 2e-6, 1e-6, -1e-6];
            let sum: Vec6 = std::array::from_fn(|i| xi[i] + d[i]);
            let lhs = se3_exp(&sum);
            let rhs = se3_exp(&se3_left_jacobian(&xi).mul_vec(&d)) * se3_exp(&xi);
            assert!(max_abs_diff4(&lhs, &rhs) < 1e-10, "xi={xi:?}");
        }
    }

    #[test]
    fn interpolation_hits_endpoints_and_midpoint() {
        let t0 = se3_exp(&[1.0, 2.0, 0.5, 0.1, 0.2, 0.3]);
        let t1 = se3_exp(&[3.0, 1.0, 0.7, 0.15, 0.1, 0.9]);
        assert!(max_abs_diff4(&pose_at_time(100, &t0, 300, &t1, 100), &t0) < 1e-12);
        assert!(max_abs_diff4(&pose_at_time(100, &t0, 300, &t1, 300), &t1) < 1e-12);
        let mid = pose_at_time(100, &t0, 300, &t1, 200);
        // Two half steps of the relative motion compose to the whole one.
        let half = mid * inverse(&t0);
        assert!(max_abs_diff4(&(half * half * t0), &t1) < 1e-12);
    }

    #[test]
    fn roll_pitch_yaw_round_trip_like_pyboreas() {
        for &(r, p, y) in &[(0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (3.1313, 0.0197, 0.2368), (-2.0, 1.2, -3.0)] {
            let c = yaw_pitch_roll_to_rot(y, p, r);
            assert!(is_rigid(&from_rt(c, DVec3::ZERO), 1e-14));
            let (r2, p2, y2) = rot_to_roll_pitch_yaw(&c);
            assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
        }
        // The passive convention: yaw(y) maps the world x axis to (cos y, −sin y, 0) in the rotated frame.
        let c = yaw_matrix(0.5);
        assert!((c * DVec3::X - DVec3::new(0.5f64.cos(), -(0.5f64.sin()), 0.0)).length() < 1e-15);
    }
}
