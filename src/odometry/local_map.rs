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
    /// Cells per side.
    pub size: usize,
    /// Odometry-frame position of cell (0, 0)'s centre.
    pub origin: DVec2,
    raw: Vec<f32>,
    /// Blurred and normalized `raw`.
    smooth: Vec<f32>,
    /// The map is `raw·gain` (see [`LocalMap::update`]).
    gain: f32,
    pub updates: usize,
}

impl LocalMap {
    /// An empty map of `radius_m` around `centre` plus `margin_m` of travel before it must move.
    pub fn new(cell_m: f64, radius_m: f64, margin_m: f64, centre: DVec2) -> LocalMap {
        let size = (2.0 * (radius_m + margin_m) / cell_m).ceil() as usize + 1;
        let half = (size / 2) as f64 * cell_m;
        LocalMap {
            cell_m,
            size,
            origin: centre - DVec2::splat(half),
            raw: vec![0.0; size * size],
            smooth: vec![0.0; size * size],
            gain: 1.0,
            updates: 0,
        }
    }

    pub fn centre(&self) -> DVec2 {
        self.origin + DVec2::splat((self.size / 2) as f64 * self.cell_m)
    }

    /// Moves the grid by whole cells so that its centre is within a cell of `p` (cells leaving are dropped,
    /// cells entering are empty).
    pub fn recentre(&mut self, p: DVec2) {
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
        let mut drawn: Vec<(u32, f32)> = Vec::with_capacity(scan.pixels.len() * 8);
        for i in 0..rows {
            let row = &scan.image[i * scan.bins..(i + 1) * scan.bins];
            let pose = row_pose[i];
            let a = scan.azimuth_rad[i];
            for (j, &v) in row.iter().enumerate() {
                if v <= 0.0 {
                    continue;
                }
                let r = (scan.first_bin + j) as f64 * scan.resolution_m + scan.range_offset_m + doppler_m[i];
                let samples = ((r * arc / (0.5 * h)).ceil() as usize).max(1);
                for k in 0..samples {
                    let t = (k as f64 + 0.5) / samples as f64 - 0.5;
                    let aa = a + t * arc;
                    let w = pose.apply(DVec2::new(aa.cos(), aa.sin()) * r);
                    let u = ((w - origin) / h).round();
                    if u.x >= 0.0 && u.y >= 0.0 && (u.x as usize) < n && (u.y as usize) < n {
                        drawn.push(((u.y as usize * n + u.x as usize) as u32, v));
                    }
                }
            }
        }
        drawn.sort_unstable_by_key(|d| d.0);
        if self.updates == 0 {
            self.gain = 1.0;
            for d in drawn.chunk_by(|a, b| a.0 == b.0) {
                self.raw[d[0].0 as usize] = d.iter().map(|x| x.1).fold(0.0, f32::max);
            }
        } else {
            // raw·gain is the map: decaying the gain decays every cell; a drawn cell moves toward its value.
            self.gain *= 1.0 - alpha;
            for d in drawn.chunk_by(|a, b| a.0 == b.0) {
                let s = d.iter().map(|x| x.1).fold(0.0, f32::max);
                self.raw[d[0].0 as usize] += alpha * s / self.gain;
            }
            if self.gain < 1e-3 {
                let g = self.gain;
                self.raw.par_iter_mut().for_each(|v| *v *= g);
                self.gain = 1.0;
            }
        }
        self.updates += 1;
        self.refresh_smooth();
    }

    fn refresh_smooth(&mut self) {
        let n = self.size;
        let mut tmp = vec![0f32; n * n];
        tmp.par_chunks_mut(n).enumerate().for_each(|(y, out)| {
            let src = &self.raw[y * n..(y + 1) * n];
            for x in 0..n {
                let l = src[x.saturating_sub(1)];
                let r = src[(x + 1).min(n - 1)];
                out[x] = 0.25 * l + 0.5 * src[x] + 0.25 * r;
            }
        });
        let raw_max = self.raw.par_iter().cloned().reduce(|| 0.0, f32::max);
        self.smooth.par_chunks_mut(n).enumerate().for_each(|(y, out)| {
            let (a, b, c) = (y.saturating_sub(1), y, (y + 1).min(n - 1));
            for x in 0..n {
                out[x] = 0.25 * tmp[a * n + x] + 0.5 * tmp[b * n + x] + 0.25 * tmp[c * n + x];
            }
        });
        let max = self.smooth.par_iter().cloned().reduce(|| 0.0, f32::max);
        let scale = if max > 0.0 && raw_max > 0.0 { 1.0 / max } else { 0.0 };
        self.smooth.par_iter_mut().for_each(|v| *v *= scale);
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
        let (a, b, c, d) =
            (self.smooth[i], self.smooth[i + 1], self.smooth[i + self.size], self.smooth[i + self.size + 1]);
        let top = a + (b - a) * tx;
        let bottom = c + (d - c) * tx;
        let v = top + (bottom - top) * ty;
        let gx = (b - a) + ((d - c) - (b - a)) * ty;
        let gy = bottom - top;
        (v, DVec2::new(gx as f64, gy as f64) / self.cell_m)
    }

    /// Whether nothing has been blended in yet.
    pub fn is_empty(&self) -> bool {
        self.updates == 0
    }
}
