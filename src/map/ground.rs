//! The ground of a submap: a 2.5-D height grid in the vertex frame.
//!
//! Grazing rays make the ground the hardest part of a range patch: at 1–3° of incidence a height error of δ moves
//! the hit by δ / sin(elevation), 20–60× more. The lidar's returns themselves are vertically precise there (their
//! range noise is almost horizontal), so the grid's heights come from a smooth least-squares surface through the
//! returns rather than per-cell means, which carry the in-cell slope and leave the sparse far field to crude
//! hole filling.

use super::MapConfig;
use crate::mesh::TriangleMesh;
use glam::{DVec3, Vec3};

pub(super) struct GroundGrid {
    cell: f64,
    half: usize,
    n: usize,
    z: Vec<f32>,
}

impl GroundGrid {
    pub(super) fn build(points: &[DVec3], cfg: &MapConfig) -> GroundGrid {
        let cell = cfg.ground_cell_m;
        let half = (cfg.max_range_m / cell).ceil() as usize;
        let n = 2 * half + 1;
        let index = |p: &DVec3| cell_index(cell, half, p.x, p.y);
        let mut lowest = vec![f32::INFINITY; n * n];
        for p in points {
            if let Some(k) = index(p) {
                lowest[k] = lowest[k].min(p.z as f32);
            }
        }
        // The mean height of the returns near the lowest one, a first guess which decides the region (the minimum
        // alone is biased low by the range noise); `refine` replaces it.
        let (mut sum, mut count) = (vec![0f64; n * n], vec![0u32; n * n]);
        for p in points {
            if let Some(k) = index(p)
                && is_ground_return(p, lowest[k])
            {
                sum[k] += p.z;
                count[k] += 1;
            }
        }
        let mut zmin: Vec<f32> =
            (0..n * n).map(|k| if count[k] > 0 { (sum[k] / count[k] as f64) as f32 } else { f32::INFINITY }).collect();
        // Fill holes from observed neighbours: far ground is sparsely sampled (a cell every few metres of range
        // between beams), and terrain is smooth enough to interpolate across a few cells.
        for pass in 0..6 {
            let prev = zmin.clone();
            for i in 1..n - 1 {
                for j in 1..n - 1 {
                    if prev[i * n + j].is_finite() {
                        continue;
                    }
                    let nb: Vec<f32> = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]
                        .iter()
                        .map(|&(a, b)| prev[a * n + b])
                        .filter(|v| v.is_finite())
                        .collect();
                    if nb.len() >= if pass < 2 { 3 } else { 2 } {
                        zmin[i * n + j] = nb.iter().sum::<f32>() / nb.len() as f32;
                    }
                }
            }
        }
        // Grow from the lowest cell near the vehicle, accepting neighbours within the step limit.
        let mut z = vec![f32::NAN; n * n];
        let mut seed = None;
        let mut best = f32::INFINITY;
        for di in -3i64..=3 {
            for dj in -3i64..=3 {
                let k = (half as i64 + di) as usize * n + (half as i64 + dj) as usize;
                if zmin[k] < best {
                    best = zmin[k];
                    seed = Some(k);
                }
            }
        }
        if let Some(s) = seed {
            let mut queue = std::collections::VecDeque::from([s]);
            z[s] = zmin[s];
            while let Some(k) = queue.pop_front() {
                let (i, j) = (k / n, k % n);
                for (a, b) in [(i.wrapping_sub(1), j), (i + 1, j), (i, j.wrapping_sub(1)), (i, j + 1)] {
                    if a >= n || b >= n {
                        continue;
                    }
                    let m = a * n + b;
                    if z[m].is_nan() && zmin[m].is_finite() && (zmin[m] - z[k]).abs() <= cfg.ground_step_m as f32 {
                        z[m] = zmin[m];
                        queue.push_back(m);
                    }
                }
            }
        }
        let mut grid = GroundGrid { cell, half, n, z };
        grid.refine(points, &lowest);
        grid
    }

    /// Replaces the region's cell heights by a smooth surface through the ground returns, plus each cell's mean
    /// residual where that is larger than the returns' scatter could make it (curbs, ramps: structure finer than
    /// the surface's knots). `lowest` is each cell's lowest return.
    fn refine(&mut self, points: &[DVec3], lowest: &[f32]) {
        let n = self.n;
        let cell_of = |x: f64, y: f64| cell_index(self.cell, self.half, x, y);
        // Returns binned at half a cell: each bin's centroid carries its mean height, exact for a surface that is
        // linear within the bin, and thousands of bins fit far faster than millions of returns.
        let bins_per_m = 2.0 / self.cell;
        let mut bins: std::collections::HashMap<(i64, i64), (DVec3, u32)> = std::collections::HashMap::new();
        for p in points {
            let Some(k) = cell_of(p.x, p.y) else { continue };
            if self.z[k].is_nan() || !is_ground_return(p, lowest[k]) {
                continue;
            }
            let e = bins
                .entry(((p.x * bins_per_m).floor() as i64, (p.y * bins_per_m).floor() as i64))
                .or_insert((DVec3::ZERO, 0));
            e.0 += *p;
            e.1 += 1;
        }
        let mut samples: Vec<Sample> = bins
            .into_values()
            .map(|(sum, count)| {
                let c = sum / count as f64;
                Sample { x: c.x, y: c.y, z: c.z, weight: (count as f64).min(8.0) }
            })
            .collect();
        samples.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y))); // the map must not depend on hashing
        let extent = self.half as f64 * self.cell + self.cell;
        let Some(mut surface) = SmoothSurface::fit(&samples, extent) else { return };
        // One reweighting pass, so that a step the surface cannot follow bends it less.
        for s in &mut samples {
            let r = (s.z - surface.eval(s.x, s.y)) / HUBER_M;
            s.weight /= 1.0 + r * r;
        }
        if let Some(refit) = SmoothSurface::fit(&samples, extent) {
            surface = refit;
        }
        // Each cell's residual statistics over its ground returns.
        let mut residual = vec![(0u32, 0f64, 0f64); n * n];
        for p in points {
            let Some(k) = cell_of(p.x, p.y) else { continue };
            if self.z[k].is_nan() || !is_ground_return(p, lowest[k]) {
                continue;
            }
            let r = p.z - surface.eval(p.x, p.y);
            let e = &mut residual[k];
            *e = (e.0 + 1, e.1 + r, e.2 + r * r);
        }
        // The surface also covers unobserved ground next to the region — the shadows of objects and walls, which
        // a radar pose beside the vertex does see — up to `EXTEND_M` from it.
        let reach = (EXTEND_M / self.cell).round() as u32;
        let mut dist = vec![u32::MAX; n * n];
        let mut queue = std::collections::VecDeque::new();
        for (k, z) in self.z.iter().enumerate() {
            if !z.is_nan() {
                dist[k] = 0;
                queue.push_back(k);
            }
        }
        while let Some(k) = queue.pop_front() {
            if dist[k] >= reach {
                continue;
            }
            let (i, j) = (k / n, k % n);
            for (a, b) in [(i.wrapping_sub(1), j), (i + 1, j), (i, j.wrapping_sub(1)), (i, j + 1)] {
                if a < n && b < n && dist[a * n + b] == u32::MAX {
                    dist[a * n + b] = dist[k] + 1;
                    queue.push_back(a * n + b);
                }
            }
        }
        for i in 0..n {
            for j in 0..n {
                let k = i * n + j;
                if dist[k] == u32::MAX {
                    continue;
                }
                let (x, y) = ((i as f64 - self.half as f64) * self.cell, (j as f64 - self.half as f64) * self.cell);
                let mut h = surface.eval(x, y);
                let (count, sum, sum2) = residual[k];
                if count >= 2 {
                    // Kept where the returns' own scatter cannot explain it: the mean's 3σ.
                    let c = count as f64;
                    let mean = sum / c;
                    let var = ((sum2 - c * mean * mean) / (c - 1.0)).max(0.0);
                    if mean.abs() > SIGNIFICANCE * (var / c).sqrt() {
                        h += mean;
                    }
                }
                self.z[k] = h as f32;
            }
        }
    }

    pub(super) fn height(&self, x: f64, y: f64) -> Option<f64> {
        let v = self.z[cell_index(self.cell, self.half, x, y)?];
        (!v.is_nan()).then_some(v as f64)
    }

    /// Adds the ground to `mesh`: square blocks of up to [`MAX_BLOCK`] cells wherever the grid is that flat
    /// (every vertex within [`FLAT_M`] of the block's two triangles), single cells elsewhere. Patches see little
    /// ground but far, grazing ground, and a patch's cost grows with the triangles in its view: a smooth field
    /// needs few. Where a block meets smaller ones their vertices on its edges are moved onto the edge (by at most
    /// `FLAT_M`), so the mesh has no cracks.
    pub(super) fn triangulate(&self, mesh: &mut TriangleMesh) {
        let n = self.n;
        let mut blocks = Vec::new();
        for i in (0..n - 1).step_by(MAX_BLOCK) {
            for j in (0..n - 1).step_by(MAX_BLOCK) {
                self.split_into_blocks(i, j, MAX_BLOCK, &mut blocks);
            }
        }
        // Larger blocks first: a smaller block's corners may lie on a larger one's edge.
        blocks.sort_by_key(|&(_, _, size)| std::cmp::Reverse(size));
        let mut height = self.z.clone();
        for &(i, j, size) in &blocks {
            super::for_each_edge_point(i, j, size, |(vi, vj), (i0, j0), (i1, j1), f| {
                let (h0, h1) = (height[i0 * n + j0], height[i1 * n + j1]);
                height[vi * n + vj] = h0 + (h1 - h0) * f as f32;
            });
        }
        let mut index = vec![u32::MAX; n * n];
        let mut vertex = |i: usize, j: usize, mesh: &mut TriangleMesh| -> u32 {
            let k = i * n + j;
            if index[k] == u32::MAX {
                index[k] = mesh.vertices.len() as u32;
                let x = (i as f64 - self.half as f64) * self.cell;
                let y = (j as f64 - self.half as f64) * self.cell;
                mesh.vertices.push(Vec3::new(x as f32, y as f32, height[k]));
            }
            index[k]
        };
        let valid = |i: usize, j: usize| !self.z[i * n + j].is_nan();
        for &(i, j, size) in &blocks {
            let q = [(i, j), (i + size, j), (i + size, j + size), (i, j + size)];
            for tri in [[q[0], q[1], q[2]], [q[0], q[2], q[3]]] {
                if tri.iter().all(|&(a, b)| valid(a, b)) {
                    let t = tri.map(|(a, b)| vertex(a, b, mesh));
                    mesh.triangles.push(t);
                }
            }
        }
    }

    /// The blocks covering the `size`-cell square at grid vertex (i, j): itself when flat and wholly valid, else
    /// its quarters; single cells are kept whatever their validity (their triangles need three valid corners).
    fn split_into_blocks(&self, i: usize, j: usize, size: usize, out: &mut Vec<(usize, usize, usize)>) {
        let n = self.n;
        if i + 1 >= n || j + 1 >= n {
            return;
        }
        if size == 1 {
            out.push((i, j, 1));
            return;
        }
        if i + size < n && j + size < n && self.is_flat(i, j, size) {
            out.push((i, j, size));
            return;
        }
        let h = size / 2;
        for (a, b) in [(i, j), (i + h, j), (i, j + h), (i + h, j + h)] {
            self.split_into_blocks(a, b, h, out);
        }
    }

    /// Whether every vertex of the block is valid and within [`FLAT_M`] of its two triangles (split along the
    /// (i, j)–(i+size, j+size) diagonal, as they are emitted).
    fn is_flat(&self, i: usize, j: usize, size: usize) -> bool {
        let n = self.n;
        let z = |a: usize, b: usize| self.z[a * n + b];
        let (z00, z10, z11, z01) = (z(i, j), z(i + size, j), z(i + size, j + size), z(i, j + size));
        for a in 0..=size {
            for b in 0..=size {
                let v = z(i + a, j + b);
                if v.is_nan() {
                    return false;
                }
                let (u, w) = (a as f32 / size as f32, b as f32 / size as f32);
                // Below the diagonal (u ≥ w) the triangle (00, 10, 11), above it (00, 11, 01).
                let plane = if u >= w {
                    z00 + (z10 - z00) * u + (z11 - z10) * w
                } else {
                    z00 + (z11 - z01) * u + (z01 - z00) * w
                };
                if (v - plane).abs() > FLAT_M {
                    return false;
                }
            }
        }
        true
    }
}

/// The cell of a grid of `2·half + 1` cells a side, centred on the vertex, under (x, y).
fn cell_index(cell: f64, half: usize, x: f64, y: f64) -> Option<usize> {
    let n = 2 * half + 1;
    let (i, j) = ((x / cell).round() as i64 + half as i64, (y / cell).round() as i64 + half as i64);
    (i >= 0 && j >= 0 && (i as usize) < n && (j as usize) < n).then(|| i as usize * n + j as usize)
}

/// Returns this close above their cell's lowest one are ground, m.
const GROUND_RETURN_BAND_M: f32 = 0.15;

fn is_ground_return(p: &DVec3, lowest: f32) -> bool {
    p.z as f32 <= lowest + GROUND_RETURN_BAND_M
}

/// Control-point spacing of the smooth ground surface, m: terrain bends over tens of metres, and 8 m knots follow
/// a 150 m wavelength to well under a millimetre while bridging the gaps between far lidar rings.
const SURFACE_SPACING_M: f64 = 8.0;
/// Weight of the surface's bending energy against one fully weighted bin of returns.
const BENDING_WEIGHT: f64 = 1.0;
/// Residual scale of the reweighting pass, m.
const HUBER_M: f64 = 0.05;
/// Largest ground block, cells (a power of two).
const MAX_BLOCK: usize = 8;
/// Largest height difference a block may smooth over, m: 2 mm moves a hit at 1° of incidence by 11 cm.
const FLAT_M: f32 = 0.002;
/// How far the surface extends the observed ground region, m.
const EXTEND_M: f64 = 8.0;
/// A cell's mean residual beyond this many standard errors of the mean is structure, not noise, and is kept.
const SIGNIFICANCE: f64 = 3.0;

/// A bin of ground returns: centroid and fit weight.
struct Sample {
    x: f64,
    y: f64,
    z: f64,
    weight: f64,
}

/// A uniform bicubic B-spline height z(x, y) over a square, fitted by least squares with a thin-plate penalty on
/// its control points (which continues the surface linearly across gaps in the data).
struct SmoothSurface {
    origin: f64,
    spacing: f64,
    spans: usize,
    /// Control heights, row-major over `spans + 3` per side.
    control: Vec<f64>,
}

impl SmoothSurface {
    /// The surface over [−extent, extent]², or `None` when the samples cannot determine one.
    fn fit(samples: &[Sample], extent: f64) -> Option<SmoothSurface> {
        if samples.len() < 3 {
            return None;
        }
        let spacing = SURFACE_SPACING_M;
        let spans = (2.0 * extent / spacing).ceil() as usize;
        let mut surface = SmoothSurface { origin: -extent, spacing, spans, control: Vec::new() };
        let m = spans + 3;
        let mut normal = BandMatrix::new(m * m, 3 * m + 3);
        let mut rhs = vec![0f64; m * m];
        for s in samples {
            let (base, bu, bv) = surface.basis(s.x, s.y);
            let mut idx = [0usize; 16];
            let mut val = [0f64; 16];
            for a in 0..4 {
                for b in 0..4 {
                    idx[a * 4 + b] = base + a * m + b;
                    val[a * 4 + b] = bu[a] * bv[b];
                }
            }
            normal.add_term(&idx, &val, s.weight);
            for (i, v) in idx.iter().zip(val) {
                rhs[*i] += s.weight * v * s.z;
            }
        }
        // Thin-plate energy: second differences along both axes and twice the mixed one.
        for i in 0..m {
            for j in 0..m {
                let k = i * m + j;
                if j + 2 < m {
                    normal.add_term(&[k, k + 1, k + 2], &[1.0, -2.0, 1.0], BENDING_WEIGHT);
                }
                if i + 2 < m {
                    normal.add_term(&[k, k + m, k + 2 * m], &[1.0, -2.0, 1.0], BENDING_WEIGHT);
                }
                if i + 1 < m && j + 1 < m {
                    normal.add_term(&[k, k + 1, k + m, k + m + 1], &[1.0, -1.0, -1.0, 1.0], 2.0 * BENDING_WEIGHT);
                }
                normal.add_diagonal(k, 1e-9);
            }
        }
        surface.control = normal.solve(rhs)?;
        Some(surface)
    }

    /// First control index and the four basis weights along each axis at (x, y).
    fn basis(&self, x: f64, y: f64) -> (usize, [f64; 4], [f64; 4]) {
        let along = |v: f64| {
            let u = ((v - self.origin) / self.spacing).clamp(0.0, self.spans as f64);
            let i = (u.floor() as usize).min(self.spans - 1);
            (i, cubic_bspline(u - i as f64))
        };
        let ((i, bu), (j, bv)) = (along(x), along(y));
        (i * (self.spans + 3) + j, bu, bv)
    }

    fn eval(&self, x: f64, y: f64) -> f64 {
        let m = self.spans + 3;
        let (base, bu, bv) = self.basis(x, y);
        let row = |a: usize| -> f64 { bv.iter().enumerate().map(|(b, w)| w * self.control[base + a * m + b]).sum() };
        bu.iter().enumerate().map(|(a, w)| w * row(a)).sum()
    }
}

/// The uniform cubic B-spline's four weights at t ∈ [0, 1].
fn cubic_bspline(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    [
        s * s * s / 6.0,
        (3.0 * t * t * t - 6.0 * t * t + 4.0) / 6.0,
        (-3.0 * t * t * t + 3.0 * t * t + 3.0 * t + 1.0) / 6.0,
        t * t * t / 6.0,
    ]
}

/// A symmetric banded matrix (lower band stored row by row), solved by Cholesky factorization.
struct BandMatrix {
    n: usize,
    band: usize,
    /// `a[i * (band + 1) + d]` = A[i][i − d].
    a: Vec<f64>,
}

impl BandMatrix {
    fn new(n: usize, band: usize) -> BandMatrix {
        BandMatrix { n, band, a: vec![0.0; n * (band + 1)] }
    }

    fn add_diagonal(&mut self, i: usize, v: f64) {
        self.a[i * (self.band + 1)] += v;
    }

    /// Adds w·(Σ vₖ x[idxₖ])² to the quadratic form. Indices must lie within the band of each other.
    fn add_term(&mut self, idx: &[usize], val: &[f64], w: f64) {
        for (p, &i) in idx.iter().enumerate() {
            for (q, &j) in idx.iter().enumerate() {
                if j <= i {
                    debug_assert!(i - j <= self.band);
                    self.a[i * (self.band + 1) + (i - j)] += w * val[p] * val[q];
                }
            }
        }
    }

    /// x with A·x = b, or `None` when A is not positive definite.
    fn solve(mut self, mut b: Vec<f64>) -> Option<Vec<f64>> {
        let (n, w) = (self.n, self.band + 1);
        for i in 0..n {
            let lo = i.saturating_sub(self.band);
            for j in lo..=i {
                let mut s = self.a[i * w + (i - j)];
                for k in lo.max(j.saturating_sub(self.band))..j {
                    s -= self.a[i * w + (i - k)] * self.a[j * w + (j - k)];
                }
                if i == j {
                    if s.is_nan() || s <= 0.0 {
                        return None;
                    }
                    self.a[i * w] = s.sqrt();
                } else {
                    self.a[i * w + (i - j)] = s / self.a[j * w];
                }
            }
        }
        for i in 0..n {
            let lo = i.saturating_sub(self.band);
            let s: f64 = (lo..i).map(|k| self.a[i * w + (i - k)] * b[k]).sum();
            b[i] = (b[i] - s) / self.a[i * w];
        }
        for i in (0..n).rev() {
            let hi = (i + self.band).min(n - 1);
            let s: f64 = (i + 1..=hi).map(|k| self.a[k * w + (k - i)] * b[k]).sum();
            b[i] = (b[i] - s) / self.a[i * w];
        }
        Some(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_cholesky_solves_a_banded_system() {
        // A tridiagonal-plus system with a known solution.
        let n = 50;
        let mut m = BandMatrix::new(n, 3);
        for i in 0..n {
            m.add_diagonal(i, 4.0);
            if i + 3 < n {
                m.add_term(&[i, i + 3], &[1.0, 0.5], 1.0);
            }
        }
        let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut b = vec![0.0; n];
        for i in 0..n {
            b[i] += 4.0 * x[i];
            if i + 3 < n {
                let v = x[i] + 0.5 * x[i + 3];
                b[i] += v;
                b[i + 3] += 0.5 * v;
            }
        }
        let solved = m.solve(b).unwrap();
        assert!(solved.iter().zip(&x).all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(BandMatrix::new(3, 1).solve(vec![1.0; 3]).is_none(), "singular");
    }

    /// Sloped, gently curved ground sampled densely near the origin and along lidar rings far out, with a 15 cm
    /// curb: heights within 6 mm out to 100 m (0.2 mm where returns are dense), the curb kept.
    #[test]
    fn ground_heights_follow_a_smooth_surface_and_keep_a_curb() {
        let truth = |x: f64, y: f64| 0.012 * x - 0.008 * y + 0.3 * (x / 80.0).sin() + if y > 6.0 { 0.15 } else { 0.0 };
        let mut points = Vec::new();
        let mut s = 1u64;
        let mut noise = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.004
        };
        for i in -150..150 {
            for j in -150..150 {
                let (x, y) = (i as f64 * 0.1, j as f64 * 0.1);
                points.push(DVec3::new(x, y, truth(x, y) + noise()));
            }
        }
        // Lidar rings seen from five scan positions along the road: beams every 0.15° down from 10° below the
        // horizon, 1.74 m above the ground (rings 3 m apart at 40 m, 14 m apart at 100 m).
        for x0 in [-24.0, -12.0, 0.0, 12.0, 24.0] {
            for b in 0..61 {
                let ring = 1.74 / (10.0 - 0.15 * b as f64).to_radians().tan();
                for k in 0..1500 {
                    let a = k as f64 / 1500.0 * std::f64::consts::TAU;
                    let (x, y) = (x0 + ring * a.cos(), ring * a.sin());
                    if x.abs() < 120.0 && y.abs() < 120.0 {
                        points.push(DVec3::new(x, y, truth(x, y) + noise()));
                    }
                }
            }
        }
        let cfg = MapConfig::default();
        let grid = GroundGrid::build(&points, &cfg);
        let mut worst: f64 = 0.0;
        for (x, y) in
            [(0.0, 0.0), (10.0, -10.0), (30.0, 15.0), (-50.0, -40.0), (70.0, 20.0), (-20.0, 95.0), (0.0, -100.0)]
        {
            let h = grid.height(x, y).unwrap_or_else(|| panic!("no ground at ({x}, {y})"));
            worst = worst.max((h - truth(x, y)).abs());
        }
        assert!(worst < 0.006, "worst height error {worst:.4} m");
        // Both sides of the curb near the vehicle.
        for (x, y) in [(3.0, 9.0), (-5.0, 12.0), (4.0, 2.0)] {
            let h = grid.height(x, y).unwrap();
            assert!((h - truth(x, y)).abs() < 0.01, "({x}, {y}): {h:.3} vs {:.3}", truth(x, y));
        }
    }
}
