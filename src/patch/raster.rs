//! Patch rendering by frustum culling and per-column rasterization: the ranges of tracing every pixel's ray,
//! with one BVH descent per patch instead of one per pixel.
//!
//! A patch's rays fill a narrow pyramid. The binary BVH is descended once with that pyramid (four planes through
//! the sensor, and the shell between the near and far range limits). Every triangle it keeps is tested only
//! against the pixels it can cover:
//!
//! - a triangle wholly in front of the sensor (nearly all of them) is projected gnomonically, (a, b) = (y, z)/x
//!   in the beam's frame, where straight edges stay straight: its columns lie between its vertices' `a`, and a
//!   pixel of column c is covered exactly when its `b` lies on the cut of the projected triangle by the line
//!   `a = tan θ_c` — the inside test, once per column, widened by a hair as the ray tracer's edge slack is. A
//!   covered pixel's range is where its ray meets the triangle's plane;
//! - any other triangle is cut by each column's vertical plane, its rows bounded by the elevations of the cut's
//!   ends (elevation is monotone along a segment in a half-plane through the vertical axis), and each candidate
//!   pixel decided by the ray tracer's Möller–Trumbore test.
//!
//! The nearest hit inside the range limits wins, so a patch is the ray tracer's up to float rounding: on
//! simulated submaps a few pixels in a million differ, rays that graze a crack between two triangles
//! (`tests/submaps.rs` counts them).

use super::PatchConfig;
use crate::mesh::Tracer;
use crate::mesh::tracer::EDGE_SLACK;
use glam::{DVec3, Mat3A, Vec3A};
use obvhs::aabb::Aabb;

/// Rounding slack when turning angles into pixel indices, in pixels: far above f32's angular error (≈1e-7 rad
/// against 1.7e-3 rad a pixel), far below a pixel.
const INDEX_SLACK: f32 = 0.02;

/// What every patch of one geometry shares.
pub(super) struct Raster {
    size: usize,
    /// Half the field of view (columns) and the top row's elevation, radians.
    half: f32,
    top: f32,
    res: f32,
    /// 1 / res: pixels per radian.
    per_rad: f32,
    /// Per column: (cos θ, sin θ).
    columns: Vec<(f32, f32)>,
    /// Per column: tan θ, the column's line in the gnomonic projection (a = y/x, b = z/x).
    column_tan: Vec<f32>,
    /// Pixel directions in the view frame (x along the beam, y towards growing azimuth, z physically up),
    /// row-major.
    directions: Vec<Vec3A>,
    /// Per pixel, row-major: its `b = z/x` in the gnomonic projection, tan φ_r / cos θ_c.
    pixel_b: Vec<f32>,
    /// Side planes of the pyramid (normals pointing out) in the view frame.
    planes: [Vec3A; 4],
    /// `s` of the patch convention: +1 when the radar frame's z is up, −1 when down.
    z_sign: f32,
    min_range: f32,
    max_range: f32,
}

impl Raster {
    pub(super) fn new(config: &PatchConfig) -> Raster {
        let n = config.size;
        let columns = (0..n)
            .map(|c| {
                let (s, c) = config.column_angle(c).sin_cos();
                (c as f32, s as f32)
            })
            .collect();
        let column_tan = (0..n).map(|c| config.column_angle(c).tan() as f32).collect();
        let mut directions = Vec::with_capacity(n * n);
        for r in 0..n {
            let (sp, cp) = config.row_angle(r).sin_cos();
            for c in 0..n {
                let (st, ct) = config.column_angle(c).sin_cos();
                directions.push(DVec3::new(cp * ct, cp * st, sp).as_vec3().into());
            }
        }
        let pixel_b = directions.iter().map(|d: &Vec3A| d.z / d.x).collect();
        // Pyramid through the corner rays, widened by half a pixel. The side planes are exactly the outer
        // columns' vertical planes; the planes through two top (bottom) corners pass above (below) the whole top
        // (bottom) row, so the pyramid holds every ray.
        // (With the patch straddling the beam's plane, `PatchConfig::validate`, as the bulge needs.)
        let h = (config.half_fov_deg() + 0.5 * config.resolution_deg).to_radians();
        let e = config.elevation_deg.to_radians();
        let corner = |th: f64, ph: f64| DVec3::new(ph.cos() * th.cos(), ph.cos() * th.sin(), ph.sin());
        let (tl, tr, bl, br) = (corner(-h, e + h), corner(h, e + h), corner(-h, e - h), corner(h, e - h));
        let outward = |a: DVec3, b: DVec3| {
            let n = a.cross(b);
            (if n.x > 0.0 { -n } else { n }).normalize().as_vec3().into()
        };
        let planes = [outward(tl, bl), outward(tr, br), outward(tl, tr), outward(bl, br)];
        Raster {
            size: n,
            half: config.half_fov_deg().to_radians() as f32,
            top: config.top_deg().to_radians() as f32,
            res: config.resolution_deg.to_radians() as f32,
            per_rad: (1.0 / config.resolution_deg.to_radians()) as f32,
            columns,
            column_tan,
            directions,
            pixel_b,
            planes,
            z_sign: if config.radar_z_down { -1.0 } else { 1.0 },
            min_range: config.min_range_m,
            max_range: config.max_range_m,
        }
    }

    /// Renders one patch. `origin` is the sensor in the map frame, `beam` the rotation from the beam's frame
    /// (x along the beam at azimuth 0 of the patch, z the radar frame's z) to the map frame.
    pub(super) fn render(&self, tracer: &Tracer, origin: Vec3A, beam: Mat3A, out: &mut [f32]) {
        // Map → view: the beam frame with z flipped to physically up when the radar's z points down.
        let flip = Mat3A::from_diagonal(glam::Vec3::new(1.0, 1.0, self.z_sign));
        let view = flip * beam.transpose();
        let to_map = view.transpose();
        let planes = self.planes.map(|n| to_map * n);
        let (near2, far2) = (self.min_range * self.min_range, self.max_range * self.max_range);
        let overlaps = |b: &Aabb| {
            for n in &planes {
                // The box corner deepest inside the plane.
                let p = Vec3A::select(n.cmpgt(Vec3A::ZERO), b.min, b.max) - origin;
                if n.dot(p) > 0.0 {
                    return false;
                }
            }
            let nearest = origin.clamp(b.min, b.max) - origin;
            let farthest = (b.min - origin).abs().max((b.max - origin).abs());
            nearest.length_squared() <= far2 && farthest.length_squared() >= near2
        };
        out.fill(f32::INFINITY);
        tracer.for_each_triangle_in(overlaps, |tri| {
            let q = [view * (tri.v0 - origin), view * (tri.v1 - origin), view * (tri.v2 - origin)];
            self.triangle(q, out);
        });
        out.iter_mut().filter(|r| r.is_infinite()).for_each(|r| *r = 0.0);
    }

    /// Tests one triangle (view frame, sensor at the origin) against the pixels it can cover.
    fn triangle(&self, q: [Vec3A; 3], out: &mut [f32]) {
        if q.iter().all(|p| p.length_squared() < self.min_range * self.min_range) {
            return; // wholly nearer than the minimum range
        }
        if q.iter().all(|p| p.x > 0.0 && p.x * p.x > 1e-6 * p.length_squared()) {
            self.in_front(&q, out);
        } else {
            self.around(&q, &Intersector::new(&q, self.min_range, self.max_range), out);
        }
    }

    /// A triangle wholly in front of the sensor. In the gnomonic projection (a, b) = (y, z)/x straight edges stay
    /// straight, so its columns lie between its vertices' `a`, and in each column the pixels it covers are those
    /// whose `b` lies on the cut of the projected triangle by the column's line `a = tan θ` — the inside test of
    /// the ray tracer, done once per column (widened by a hair, as the tracer's edge slack). A covered pixel's
    /// range is where its ray meets the triangle's plane.
    fn in_front(&self, q: &[Vec3A; 3], out: &mut [f32]) {
        // Vertex k's projection in lane k.
        let inv = Vec3A::ONE / Vec3A::new(q[0].x, q[1].x, q[2].x);
        let a = Vec3A::new(q[0].y, q[1].y, q[2].y) * inv;
        let b = Vec3A::new(q[0].z, q[1].z, q[2].z) * inv;
        let (lo, hi) = (a.min_element(), a.max_element());
        let Some((c0, c1)) =
            self.indices((small_atan(lo) + self.half) * self.per_rad, (small_atan(hi) + self.half) * self.per_rad)
        else {
            return;
        };
        let n = (q[1] - q[0]).cross(q[2] - q[0]);
        let n_q = n.dot(q[0]);
        if n_q.abs() < 1e-12 * n.length() {
            return; // seen exactly edge-on: covers no pixel
        }
        // Edge e (lane e) runs from vertex e to vertex e+1: its a-span, widened by a hair, and its line b(a).
        let (a1, b1) = (Vec3A::new(a.y, a.z, a.x), Vec3A::new(b.y, b.z, b.x));
        let on_line = 1e-6 * (hi - lo).max(1e-6);
        let (span_lo, span_hi) = (a.min(a1) - on_line, a.max(a1) + on_line);
        // An edge parallel to the column lines is left out: the other two edges end on its vertices.
        let slanted = (a1 - a).abs().cmpgt(Vec3A::splat(0.5 * on_line));
        let slope = (b1 - b) / Vec3A::select(slanted, a1 - a, Vec3A::ONE);
        for c in c0..=c1 {
            let line = Vec3A::splat(self.column_tan[c]);
            let cut = b + (line - a) * slope;
            let inside = slanted & line.cmpge(span_lo) & line.cmple(span_hi);
            let blo = Vec3A::select(inside, cut, Vec3A::INFINITY).min_element();
            let bhi = Vec3A::select(inside, cut, Vec3A::NEG_INFINITY).max_element();
            if blo > bhi {
                continue;
            }
            let slack = 1e-6 * blo.abs().max(bhi.abs()) + 1e-7;
            let (blo, bhi) = (blo - slack, bhi + slack);
            // Pixel (r, c) projects to b = tan φ_r / cos θ_c.
            let cos = self.columns[c].0;
            let rows = self.indices(
                (self.top - small_atan(bhi * cos)) * self.per_rad,
                (self.top - small_atan(blo * cos)) * self.per_rad,
            );
            let Some((r0, r1)) = rows else { continue };
            for r in r0..=r1 {
                let k = r * self.size + c;
                let pb = self.pixel_b[k];
                if pb < blo || pb > bhi {
                    continue;
                }
                let t = n_q / n.dot(self.directions[k]);
                if t >= self.min_range && t <= self.max_range && t < out[k] {
                    out[k] = t;
                }
            }
        }
    }

    /// Any other triangle (reaching beside or behind the sensor): every column, and in each the rows between the
    /// elevations of the triangle's cut by the column's vertical plane.
    fn around(&self, q: &[Vec3A; 3], hit: &Intersector, out: &mut [f32]) {
        let scale = q.iter().map(|p| p.length()).fold(0.0f32, f32::max);
        let on_plane = 1e-6 * scale;
        for c in 0..self.size {
            let (ct, st) = self.columns[c];
            let d = q.map(|p| ct * p.y - st * p.x);
            if d.iter().all(|&v| v > on_plane) || d.iter().all(|&v| v < -on_plane) {
                continue;
            }
            let rows = match self.column_rows(q, &d, ct, st, on_plane) {
                Some((lo, hi)) => self.indices((self.top - hi) / self.res, (self.top - lo) / self.res),
                None => Some((0, self.size - 1)),
            };
            if let Some((r0, r1)) = rows {
                self.test_column(hit, c, r0, r1, out);
            }
        }
    }

    /// Pixel indices `lo..=hi` (fractional, widened by [`INDEX_SLACK`]) clamped to the patch; None when empty.
    #[inline]
    fn indices(&self, lo: f32, hi: f32) -> Option<(usize, usize)> {
        let last = self.size as f32 - 1.0;
        let (a, b) = ((lo - INDEX_SLACK).max(0.0), (hi + INDEX_SLACK).min(last));
        if a > b {
            return None;
        }
        // Both are ≥ 0 here, so the casts truncate towards zero: floor, and ceil by one more unless integral.
        let (first, last) = (a as usize, b as usize);
        let first = first + ((first as f32) < a) as usize;
        (first <= last).then_some((first, last))
    }

    /// Rows `r0..=r1` of column `c`: the nearest hit within the range limits wins.
    #[inline]
    fn test_column(&self, hit: &Intersector, c: usize, r0: usize, r1: usize, out: &mut [f32]) {
        for r in r0..=r1 {
            let k = r * self.size + c;
            if let Some(t) = hit.along(self.directions[k])
                && t < out[k]
            {
                out[k] = t;
            }
        }
    }

    /// Elevation interval (lo, hi) of the triangle inside column plane `d` (signed distances of its vertices),
    /// or None when it cannot be bounded that way (the cut reaches the vertical axis, or only grazes the plane):
    /// then every row is a candidate.
    fn column_rows(&self, q: &[Vec3A; 3], d: &[f32; 3], ct: f32, st: f32, on_plane: f32) -> Option<(f32, f32)> {
        let mut pts = [Vec3A::ZERO; 4];
        let mut n = 0;
        for (i, j) in [(0, 1), (1, 2), (2, 0)] {
            let (da, db) = (d[i], d[j]);
            if da.abs() <= on_plane {
                pts[n] = q[i];
                n += 1;
            } else if (da < 0.0) != (db < 0.0) && db.abs() > on_plane {
                pts[n] = q[i] + (q[j] - q[i]) * (da / (da - db));
                n += 1;
            }
        }
        if n < 2 {
            return None;
        }
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for p in &pts[..n] {
            let rho = ct * p.x + st * p.y;
            if rho <= 1e-3 * p.length() {
                return None;
            }
            let phi = p.z.atan2(rho);
            lo = lo.min(phi);
            hi = hi.max(phi);
        }
        Some((lo, hi))
    }
}

/// Möller–Trumbore from the origin against one triangle, two-sided, with the ray tracer's edge slack: the terms
/// that do not depend on the direction are computed once per triangle.
struct Intersector {
    e1: Vec3A,
    e2: Vec3A,
    s: Vec3A,
    qv: Vec3A,
    t_num: f32,
    min_range: f32,
    max_range: f32,
}

impl Intersector {
    fn new(q: &[Vec3A; 3], min_range: f32, max_range: f32) -> Intersector {
        let (e1, e2) = (q[1] - q[0], q[2] - q[0]);
        let s = -q[0];
        let qv = s.cross(e1);
        Intersector { e1, e2, s, qv, t_num: e2.dot(qv), min_range, max_range }
    }

    /// Distance to the triangle along the unit direction `dir`, if it is hit within the range limits.
    #[inline(always)]
    fn along(&self, dir: Vec3A) -> Option<f32> {
        let p = dir.cross(self.e2);
        let det = self.e1.dot(p);
        if det.abs() < 1e-14 {
            return None;
        }
        let inv = 1.0 / det;
        let u = self.s.dot(p) * inv;
        if !(-EDGE_SLACK..=1.0 + EDGE_SLACK).contains(&u) {
            return None;
        }
        let v = dir.dot(self.qv) * inv;
        if v < -EDGE_SLACK || u + v > 1.0 + EDGE_SLACK {
            return None;
        }
        let t = self.t_num * inv;
        (t >= self.min_range && t <= self.max_range).then_some(t)
    }
}

/// atan by its Taylor series where patches need it — three terms up to |x| = 0.07 (4°), six up to 0.25, each
/// truncation below 2e-9 rad and f32 rounding below 3e-8 rad (tested), against a 0.1° pixel of 1.7e-3 rad — and
/// by libm beyond, where the result only has to land outside the patch.
#[inline(always)]
pub(crate) fn small_atan(x: f32) -> f32 {
    let x2 = x * x;
    if x2 <= 0.07 * 0.07 {
        return atan_three_terms(x, x2);
    }
    if x2 > 0.25 * 0.25 {
        return x.atan();
    }
    atan_six_terms(x, x2)
}

/// [`small_atan`] for |x| < ¼ without a branch: both series evaluated and one kept, so that a loop of these
/// over independent lanes turns into vector instructions. The same value as `small_atan` there.
#[inline(always)]
pub(crate) fn small_atan_within_quarter(x: f32) -> f32 {
    let x2 = x * x;
    let (three, six) = (atan_three_terms(x, x2), atan_six_terms(x, x2));
    if x2 <= 0.07 * 0.07 { three } else { six }
}

#[inline(always)]
fn atan_three_terms(x: f32, x2: f32) -> f32 {
    x * (1.0 + x2 * (-1.0 / 3.0 + x2 * (1.0 / 5.0)))
}

#[inline(always)]
fn atan_six_terms(x: f32, x2: f32) -> f32 {
    x * (1.0 + x2 * (-1.0 / 3.0 + x2 * (1.0 / 5.0 + x2 * (-1.0 / 7.0 + x2 * (1.0 / 9.0 - x2 / 11.0)))))
}

#[cfg(test)]
mod tests {
    use super::small_atan;

    #[test]
    fn small_atan_is_atan_where_patches_need_it_and_monotone_beyond() {
        let mut prev = f32::NEG_INFINITY;
        for k in -4000..=4000 {
            let x = k as f32 * 1e-3; // −4 … 4
            let got = small_atan(x);
            if x.abs() <= 0.25 {
                assert!((got as f64 - (x as f64).atan()).abs() < 3e-8, "atan({x}) = {got}");
            }
            assert!(got >= prev, "not monotone at {x}");
            if x.abs() < 0.25 {
                assert_eq!(super::small_atan_within_quarter(x).to_bits(), got.to_bits(), "atan({x})");
            }
            prev = got;
        }
    }
}
