//! The dense local map DRO registers against: a Cartesian grid of filtered radar power, fixed in the odometry
//! frame (so it is never resampled by rotation) and moved by whole cells when the radar nears its edge. Each
//! registered scan is undistorted with its per-azimuth poses, drawn into the cells, and blended in:
//! `M ← (1−α)·M + α·S`. Registration samples a 3-tap-blurred copy normalized to a maximum of 1.

use super::motion::Pose2;
use super::scan::PreparedScan;
use glam::DVec2;
use rayon::prelude::*;

pub struct LocalMap {
    pub cell_m: f64,
    /// Travel from the centre allowed before the grid moves, m.
    pub margin_m: f64,
    /// Cells per side.
    pub size: usize,
    /// Odometry-frame position of cell (0, 0)'s centre.
    pub origin: DVec2,
    raw: Vec<f32>,
    /// `raw` blurred by a 3×3 binomial kernel; the map registration samples is `smooth · inv_max`.
    smooth: Vec<f32>,
    smooth_max: f32,
    inv_max: f32,
    /// The map is `raw·gain` (see [`LocalMap::update`]).
    gain: f32,
    /// Scratch of [`LocalMap::update`]: the largest pixel drawn into each cell, zero between updates.
    drawn: Vec<f32>,
    pub updates: usize,
}

impl LocalMap {
    /// An empty map of `radius_m` around `centre` plus `margin_m` of travel before it must move.
    pub fn new(cell_m: f64, radius_m: f64, margin_m: f64, centre: DVec2) -> LocalMap {
        let size = (2.0 * (radius_m + margin_m) / cell_m).ceil() as usize + 1;
        let half = (size / 2) as f64 * cell_m;
        LocalMap {
            cell_m,
            margin_m,
            size,
            origin: centre - DVec2::splat(half),
            raw: vec![0.0; size * size],
            smooth: vec![0.0; size * size],
            gain: 1.0,
            smooth_max: 0.0,
            inv_max: 0.0,
            drawn: Vec::new(),
            updates: 0,
        }
    }

    pub fn centre(&self) -> DVec2 {
        self.origin + DVec2::splat((self.size / 2) as f64 * self.cell_m)
    }

    /// Once `p` is more than half the margin from the centre, moves the grid by whole cells so that its centre
    /// is within a cell of `p` (cells leaving are dropped, cells entering are empty).
    pub fn recentre(&mut self, p: DVec2) {
        if (p - self.centre()).abs().max_element() < 0.5 * self.margin_m {
            return;
        }
        let d = ((p - self.centre()) / self.cell_m).round();
        let (dx, dy) = (d.x as i64, d.y as i64);
        if dx == 0 && dy == 0 {
            return;
        }
        let n = self.size as i64;
        let shift = |src: &[f32]| {
            let mut out = vec![0f32; src.len()];
            for y in 0..n {
                let sy = y + dy;
                if !(0..n).contains(&sy) {
                    continue;
                }
                for x in 0..n {
                    let sx = x + dx;
                    if (0..n).contains(&sx) {
                        out[(y * n + x) as usize] = src[(sy * n + sx) as usize];
                    }
                }
            }
            out
        };
        self.raw = shift(&self.raw);
        self.smooth = shift(&self.smooth);
        self.smooth_max = self.smooth.par_iter().cloned().reduce(|| 0.0, f32::max);
        self.inv_max = if self.smooth_max > 0.0 { 1.0 / self.smooth_max } else { 0.0 };
        self.origin += DVec2::new(dx as f64, dy as f64) * self.cell_m;
    }

    /// Blends `scan` in, seen from the per-row poses `row_pose` (odometry frame) with per-row Doppler range
    /// shifts `doppler_m` (`r_true = r_meas + shift`). Every nonzero pixel of the filtered image is drawn along
    /// its azimuth's arc (half-way to each neighbour) so that far cells between beams are filled; a cell takes
    /// the largest pixel drawn into it. The whole map decays by `1−α` at once (a factor kept aside, so the
    /// update costs the scan's pixels, not the grid's cells): cells out of the sensor's range decay too, which
    /// only matters for places more than the range behind. The first update copies.
    pub fn update(&mut self, scan: &PreparedScan, row_pose: &[Pose2], doppler_m: &[f64], alpha: f32) {
        let (n, h, origin) = (self.size, self.cell_m, self.origin);
        let rows = scan.rows();
        let arc = std::f64::consts::TAU / rows as f64;
        // Bins finer than half a cell add nothing to the drawing.
        let stride = ((0.5 * h / scan.resolution_m).floor() as usize).max(1);
        self.drawn.resize(n * n, 0.0);
        let mut touched: Vec<u32> = Vec::with_capacity(scan.pixels.len() * 8);
        for i in 0..rows {
            let row = &scan.image[i * scan.bins..(i + 1) * scan.bins];
            let pose = row_pose[i];
            let a = scan.azimuth_rad[i] + pose.yaw;
            for j in (0..scan.bins).step_by(stride) {
                let v = row[j];
                if v <= 0.0 {
                    continue;
                }
                let r = (scan.first_bin + j) as f64 * scan.resolution_m + scan.range_offset_m + doppler_m[i];
                let samples = ((r * arc / (0.5 * h)).ceil() as usize).max(1);
                // Directions across the arc by repeated rotation from its first.
                let step = arc / samples as f64;
                let first = a - 0.5 * arc + 0.5 * step;
                let (mut dir, turn) = (DVec2::new(first.cos(), first.sin()), DVec2::new(step.cos(), step.sin()));
                for _ in 0..samples {
                    let u = ((pose.p + dir * r - origin) / h).round();
                    dir = DVec2::new(dir.x * turn.x - dir.y * turn.y, dir.x * turn.y + dir.y * turn.x);
                    if u.x >= 0.0 && u.y >= 0.0 && (u.x as usize) < n && (u.y as usize) < n {
                        let c = u.y as usize * n + u.x as usize;
                        let d = &mut self.drawn[c];
                        if *d == 0.0 {
                            touched.push(c as u32);
                        }
                        *d = d.max(v);
                    }
                }
            }
        }
        if self.updates == 0 {
            self.gain = 1.0;
            for &c in &touched {
                self.raw[c as usize] = self.drawn[c as usize];
            }
        } else {
            // raw·gain is the map: decaying the gain decays every cell; a drawn cell moves toward its value.
            self.gain *= 1.0 - alpha;
            for &c in &touched {
                self.raw[c as usize] += alpha * self.drawn[c as usize] / self.gain;
            }
            if self.gain < 1e-3 {
                let g = self.gain;
                self.raw.par_iter_mut().for_each(|v| *v *= g);
                self.smooth.par_iter_mut().for_each(|v| *v *= g);
                self.smooth_max *= g;
                self.gain = 1.0;
            }
        }
        self.updates += 1;
        self.refresh_smooth(&touched);
    }

    /// Re-blurs the cells around `touched` (their drawn values are cleared here). `raw` only grows between
    /// rescalings (the decay lives in the gain), so the maximum of the blurred map can only grow too.
    fn refresh_smooth(&mut self, touched: &[u32]) {
        let n = self.size;
        let mut dirty = Vec::with_capacity(touched.len() * 3);
        for &c in touched {
            self.drawn[c as usize] = 0.0;
            let (x, y) = ((c as usize % n) as i64, (c as usize / n) as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= n as i64 || yy >= n as i64 {
                        continue;
                    }
                    let i = yy as usize * n + xx as usize;
                    // The scratch marks a queued cell with −1; a touched cell not yet cleared queues itself later.
                    if self.drawn[i] == 0.0 {
                        self.drawn[i] = -1.0;
                        dirty.push(i);
                    }
                }
            }
        }
        const W: [f32; 3] = [0.25, 0.5, 0.25];
        for &i in &dirty {
            self.drawn[i] = 0.0;
            let (x, y) = (i % n, i / n);
            let mut acc = 0.0;
            for (wy, yy) in W.iter().zip([y.saturating_sub(1), y, (y + 1).min(n - 1)]) {
                let row = &self.raw[yy * n..(yy + 1) * n];
                acc += wy * (W[0] * row[x.saturating_sub(1)] + W[1] * row[x] + W[2] * row[(x + 1).min(n - 1)]);
            }
            self.smooth[i] = acc;
            self.smooth_max = self.smooth_max.max(acc);
        }
        self.inv_max = if self.smooth_max > 0.0 { 1.0 / self.smooth_max } else { 0.0 };
    }

    /// The normalized map at `w` (bilinear) and its gradient; 0 outside.
    #[inline]
    pub fn sample(&self, w: DVec2) -> (f32, DVec2) {
        let u = (w - self.origin) / self.cell_m;
        if u.x < 0.0 || u.y < 0.0 || u.x >= (self.size - 1) as f64 || u.y >= (self.size - 1) as f64 {
            return (0.0, DVec2::ZERO);
        }
        let (x, y) = (u.x as usize, u.y as usize);
        let (tx, ty) = ((u.x - x as f64) as f32, (u.y - y as f64) as f32);
        let i = y * self.size + x;
        let k = self.inv_max;
        let (a, b, c, d) = (
            self.smooth[i] * k,
            self.smooth[i + 1] * k,
            self.smooth[i + self.size] * k,
            self.smooth[i + self.size + 1] * k,
        );
        let top = a + (b - a) * tx;
        let bottom = c + (d - c) * tx;
        let v = top + (bottom - top) * ty;
        let gx = (b - a) + ((d - c) - (b - a)) * ty;
        let gy = bottom - top;
        (v, DVec2::new(gx as f64, gy as f64) / self.cell_m)
    }
}
