//! Predict once, warp for the planar components.
//!
//! A spinning radar sees one plane. Moving it within that plane — x, y and yaw of ε, all in the radar frame —
//! moves every world point rigidly in the polar image: the bin at range r of azimuth i after the move looks at
//! the point that, before it, lay at some other range r′ and azimuth θ′. So one prediction of all azimuths at a
//! pose gives the prediction at nearby planar poses by resampling: bin (i, r) at ε reads the base prediction at
//! (θ′, r′): the prediction smoothed by a Gaussian across azimuths and one of 2 bins in range (see
//! [`KERNEL_SIGMA_ROWS`] for why not linear interpolation), read through quadratic B-splines in both (see
//! the comment in `RowSampler::at`). What the warp leaves out — how a surface's radar return changes with
//! a viewing direction a few degrees different, and occlusions that open or close — is small over the ±1 m / ±3°
//! box, and a warped evaluation costs milliseconds where a model evaluation costs most of a second.
//!
//! Geometry: with `ΔTᵢ` the intra-scan motion, the base pose `exp(ε₀^)·Ť` and `D = exp(ε^)·exp(ε₀^)⁻¹`, the
//! point seen by bin (i, r) is, in azimuth i's frame at the base pose, `q = ΔTᵢ·D⁻¹·ΔTᵢ⁻¹·(r cos θᵢ, r sin θᵢ, 0)`:
//! a straight line `a + r·d` in r, whose polar angle and radius follow from two projections, a square root and a
//! small-angle atan per bin.

use super::cost::{MeasuredScan, ScanCost};
use crate::se3::{self, Vec6};
use glam::DVec3;
use rayon::prelude::*;

/// Rows of padding around the prediction (azimuth offsets beyond ±12 rows only occur within metres of the radar).
const PAD: usize = 16;
/// Bins [`RowSampler::each`] computes at a time.
const LANES: usize = 8;
/// Rows the azimuth interpolation kernel spans.
const TAPS: usize = 6;
/// Fractional row positions the blurred prediction is computed at; in between, linear.
const PHASES: usize = 8;
/// σ of the Gaussian azimuth interpolation, rows. Linear interpolation between rows averages two of them in
/// between and so lowers the squared error against a noisy measurement most half-way between rows: a cost with
/// a spurious minimum between every pair of azimuths. A Gaussian of 0.9 rows over 6 taps keeps the sum of the
/// squared weights — what that averaging depends on — within 0.4 % wherever it lands, at the price of ≈ 0.8° of
/// azimuth blur (the radar's beam is wider).
const KERNEL_SIGMA_ROWS: f64 = 0.9;
/// Bins nearer than this are warped one by one in [`PlanarWarp::residual`], m.
const NEAR_M: f64 = 10.0;
/// … and so are the last bins of the range.
const FAR_MARGIN_BINS: usize = 64;
/// Bins nearer the radar than this keep the base prediction: about the radar the polar image has no direction
/// (bin 0 of a moved radar looks at the point it moved to, at whatever azimuth), and a warp there would jump
/// with every move; nothing this near is seen anyway (the patches start at 7 m). m.
const STILL_M: f64 = 2.0;
/// σ of the Gaussian the prediction is smoothed with in range before the warp, bins.
const RANGE_SIGMA_BINS: f64 = 2.0;

/// The base prediction of a scan's used azimuths and the geometry to resample it at other planar poses.
pub struct PlanarWarp<'c> {
    // The scan and the used azimuths, not the whole cost: its model is not `Sync`.
    scan: &'c MeasuredScan,
    azimuths: &'c [usize],
    /// Where the prediction was made.
    base: Vec6,
    /// `[padded row][phase][n_r]`: the prediction blurred by the Gaussian kernel centred at `row + phase/PHASES`,
    /// the padding being the wrapped-around rows on a full circle, else zeros. Computed once, so that a warped
    /// bin reads four values instead of twelve.
    blurred: Vec<f32>,
    res_m: f64,
    /// Angle between successive used azimuths, rad.
    spacing: f64,
    /// Per used azimuth: Σm̃², the bins with evidence `(bin, m̃)` (rows from `evidence_start[k]`), and the moments
    /// `Σ m²/rⁿ`, n = 0, 1, 2, of the prediction as sampled at the base over bins `far_bins.0..=far_bins.1`.
    measured_energy: Vec<f64>,
    evidence: Vec<(u32, f32)>,
    evidence_start: Vec<usize>,
    moments: Vec<[f64; 3]>,
    far_bins: (usize, usize),
}

/// One row's sampling line: bin j reads the base at row `k + (delta0 + atan(perp/(j·step + par)))/spacing`, range
/// `hypot(j·step + par, perp)`.
struct RowWarp {
    k: usize,
    delta0: f64,
    step: f64,
    par: f64,
    perp: f64,
    /// The moved radar in the base frame of the row, m: along the beam and squared distance.
    c_along: f64,
    c2: f64,
}

impl<'c> PlanarWarp<'c> {
    /// `pred` is `cost`'s prediction at `base` (its used azimuths, in order). Fails when the used azimuths are
    /// not evenly spaced in increasing order, which the resampling assumes.
    pub fn new(cost: &'c ScanCost<'_>, base: Vec6, pred: Vec<f32>) -> Result<PlanarWarp<'c>, String> {
        let n = cost.azimuths.len();
        let n_r = cost.scan.n_r;
        if n < 2 || pred.len() != n * n_r {
            return Err(format!("the planar warp needs ≥ 2 predicted azimuths of {n_r} bins, got {}", pred.len()));
        }
        let angle = |k: usize| cost.scan.azimuths_rad[cost.azimuths[k]];
        let spacing = (angle(n - 1) - angle(0)) / (n - 1) as f64;
        let even = spacing > 0.0 && (1..n).all(|k| ((angle(k) - angle(k - 1)) - spacing).abs() < 0.25 * spacing);
        if !even {
            return Err("the planar warp needs evenly spaced, increasing azimuths".into());
        }
        // The used azimuths go once around: the first row follows the last.
        let full_circle = ((angle(n - 1) - angle(0) + spacing) - std::f64::consts::TAU).abs() < 0.5 * spacing;
        // Range first: a Gaussian of 2 bins (well inside the 15-bin smoothing of the measurements), which keeps
        // linear interpolation between bins from favouring whole-bin shifts the way it would favour half-row ones.
        let range_kernel = gaussian_taps(RANGE_SIGMA_BINS);
        let half = range_kernel.len() / 2;
        let mut smooth = vec![0.0f32; pred.len()];
        smooth.par_chunks_mut(n_r).zip(pred.par_chunks(n_r)).for_each(|(out, row)| {
            for (j, o) in out.iter_mut().enumerate() {
                let (from, to) = (j.saturating_sub(half), (j + half + 1).min(n_r));
                let (mut acc, mut wsum) = (0.0, 0.0);
                for (i, v) in row[from..to].iter().enumerate() {
                    let w = range_kernel[from + i + half - j];
                    acc += w * v;
                    wsum += w;
                }
                // Renormalized at the ends of the range.
                *o = acc / wsum;
            }
        });
        let rows = n + 2 * PAD;
        let source = |row: usize| -> Option<&[f32]> {
            let k = row as i64 - PAD as i64;
            let k = if full_circle { Some(k.rem_euclid(n as i64)) } else { (0..n as i64).contains(&k).then_some(k) };
            k.map(|k| &smooth[k as usize * n_r..(k as usize + 1) * n_r])
        };
        let weight = |offset: i64, frac: f64| (-0.5 * ((offset as f64 - frac) / KERNEL_SIGMA_ROWS).powi(2)).exp();
        let offsets = || (0..TAPS as i64).map(|t| t - (TAPS / 2 - 1) as i64);
        let mut blurred = vec![0.0f32; PHASES * rows * n_r];
        blurred.par_chunks_mut(n_r).enumerate().for_each(|(at, out)| {
            let (row, phase) = (at / PHASES, at % PHASES);
            let frac = phase as f64 / PHASES as f64;
            // Normalized over the whole kernel, so that the zero rows beyond a partial scan's edges count.
            let sum: f64 = offsets().map(|o| weight(o, frac)).sum();
            for o in offsets() {
                let r = row as i64 + o;
                if let Some(src) = (0..rows as i64).contains(&r).then(|| source(r as usize)).flatten() {
                    let w = (weight(o, frac) / sum) as f32;
                    out.iter_mut().zip(src).for_each(|(x, v)| *x += w * v);
                }
            }
        });
        let res_m = cost.model.config.resolution_m;
        let far_bins = ((NEAR_M / res_m).ceil() as usize, n_r.saturating_sub(FAR_MARGIN_BINS));
        if far_bins.0 >= far_bins.1 {
            return Err(format!("the planar warp needs more than {} m of range bins", NEAR_M));
        }
        let mut evidence = Vec::new();
        let mut evidence_start = vec![0];
        let mut measured_energy = Vec::with_capacity(n);
        for &i in &cost.azimuths {
            let row = cost.scan.row(i);
            evidence.extend(row.iter().enumerate().filter(|(_, m)| **m != 0.0).map(|(j, m)| (j as u32, *m)));
            evidence_start.push(evidence.len());
            measured_energy.push(row.iter().map(|m| (m * m) as f64).sum());
        }
        let mut warp = PlanarWarp {
            scan: cost.scan,
            azimuths: &cost.azimuths,
            base,
            blurred,
            res_m,
            spacing,
            measured_energy,
            evidence,
            evidence_start,
            moments: Vec::new(),
            far_bins,
        };
        // The moments of the values the sampler returns at the base pose — each node's B-spline blend of its
        // neighbours, not the node itself, which differs by a few per cent of the energy: moments of the raw
        // nodes made the residual jump by that difference wherever a bin crossed between the bin-by-bin sums and
        // the moments' range, a saw-tooth over moves of a bin that pulled the warped minimum by up to a
        // centimetre (measured against `residual_exact`).
        let at_base = warp.rows(&base);
        warp.moments = at_base
            .par_iter()
            .map(|w| {
                let s = warp.sampler(w);
                let mut m = [0.0f64; 3];
                s.each(far_bins.0..far_bins.1 + 1, |j, v, _| {
                    let (e, r) = ((v * v) as f64, j as f64 * res_m);
                    m[0] += e;
                    m[1] += e / r;
                    m[2] += e / (r * r);
                });
                m
            })
            .collect();
        Ok(warp)
    }

    /// The sampling line of every used azimuth at ε (only ε's planar part should differ from the base's).
    fn rows(&self, eps: &Vec6) -> Vec<RowWarp> {
        let d = se3::se3_exp(eps) * se3::inverse(&se3::se3_exp(&self.base));
        let d_inv = se3::inverse(&d);
        self.azimuths
            .iter()
            .enumerate()
            .map(|(k, &i)| {
                let delta = self.scan.delta[i];
                let m = delta * d_inv * se3::inverse(&delta);
                let theta = self.scan.azimuths_rad[i];
                let dir = m.transform_vector3(DVec3::new(theta.cos(), theta.sin(), 0.0));
                let a = m.col(3).truncate();
                let len = dir.truncate().length();
                let (ux, uy) = (dir.x / len, dir.y / len);
                let delta0 = wrap(uy.atan2(ux) - theta);
                RowWarp {
                    k,
                    delta0,
                    step: len * self.res_m,
                    par: a.x * ux + a.y * uy,
                    perp: -a.x * uy + a.y * ux,
                    c_along: a.x * theta.cos() + a.y * theta.sin(),
                    c2: a.x * a.x + a.y * a.y,
                }
            })
            .collect()
    }

    /// Row `w`'s sampling constants.
    fn sampler<'w>(&'w self, w: &RowWarp) -> RowSampler<'w> {
        let rows = self.azimuths.len() + 2 * PAD;
        RowSampler {
            blurred: &self.blurred,
            n_r: self.scan.n_r,
            step: w.step as f32,
            par: w.par as f32,
            perp: w.perp as f32,
            inv_res: 1.0 / self.res_m as f32,
            // In phase units of the padded rows.
            row0: (((w.k + PAD) as f64 + w.delta0 / self.spacing) * PHASES as f64) as f32,
            per_rad: (PHASES as f64 / self.spacing) as f32,
            lo: (TAPS * PHASES) as f32,
            hi: ((rows - TAPS) * PHASES) as f32,
            base_row: &self.blurred[(w.k + PAD) * PHASES * self.scan.n_r..][..self.scan.n_r],
            still_bins: (STILL_M / self.res_m).ceil() as usize,
        }
    }

    /// Writes row `w`'s warped prediction into `out` (`n_r` bins).
    fn warp_row(&self, w: &RowWarp, out: &mut [f32]) {
        self.sampler(w).each(0..out.len(), |j, v, _| out[j] = v);
    }

    /// The predicted waveforms at ε, `[used azimuth][n_r]`, warped from the base prediction.
    pub fn warped(&self, eps: &Vec6) -> Vec<f32> {
        let n_r = self.scan.n_r;
        let mut out = vec![0.0f32; self.azimuths.len() * n_r];
        let rows = self.rows(eps);
        out.par_chunks_mut(n_r).zip(rows.par_iter()).for_each(|(o, w)| self.warp_row(w, o));
        out
    }

    /// `½ Σ‖m̃ − m‖²` at ε from the warped prediction, scaled like [`ScanCost::residual`], bin by bin: the
    /// reference [`Self::residual`] is tested against.
    pub fn residual_exact(&self, eps: &Vec6) -> f64 {
        let n_r = self.scan.n_r;
        let rows = self.rows(eps);
        let sum = crate::runtime::ordered_sum(rows.par_iter().map_init(
            || vec![0.0f32; n_r],
            |buf, w| {
                self.warp_row(w, buf);
                let m = self.scan.row(self.azimuths[w.k]);
                m.iter().zip(buf.iter()).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() as f64
            },
        ));
        super::cost::to_whole_scan(self.scan, self.azimuths.len(), 0.5 * sum)
    }

    /// `½ Σ‖m̃ − m‖²` at ε from the warped prediction, scaled like [`ScanCost::residual`].
    ///
    /// `Σ(m̃ − m)² = Σm̃² − 2Σm̃·m + Σm²`: the first is fixed, the second needs only the ≈ 1 % of bins with
    /// evidence, and the third is an integral of the smooth predicted energy over the polar grid, which a planar
    /// move changes only by the grid's density, `r / |X − c|` at a point X of range r for the radar moved to c:
    /// to second order in c/r, per row, `A₀ + (û·c)·A₁ + (1.5 (û·c)² − 0.5 |c|²)·A₂` with `Aₙ = Σ m²/rⁿ`
    /// computed once. Bins within 10 m of the radar and near the far end, where that expansion or the grid's
    /// edge would not hold, are summed bin by bin.
    pub fn residual(&self, eps: &Vec6) -> f64 {
        let n_r = self.scan.n_r;
        let (j_split, j_end) = self.far_bins;
        let (near_edge, far_edge) = (j_split as f32 - 0.5, j_end as f32 + 0.5);
        let rows = self.rows(eps);
        let sum = crate::runtime::ordered_sum(rows.par_iter().map(|w| {
            let s = self.sampler(w);
            let margin = (w.c2.sqrt() / self.res_m) as usize + 2;
            // A bin reads the cell of one bin about the range r it samples; the part of that cell beyond the
            // moments' range counts here, so that the two sums meet without a gap or an overlap as bins cross
            // the edges (a whole-bin cut made the residual a saw-tooth over moves of a bin: up to ±0.2 on a
            // cost whose minimum is a few units deep, enough to pull the minimum by a centimetre).
            let mut exact = 0.0f32;
            s.each(0..(j_split + margin).min(n_r), |_, v, r| {
                let share = (near_edge - r + 0.5).clamp(0.0, 1.0);
                if share > 0.0 {
                    exact += share * v * v;
                }
            });
            s.each(j_end.saturating_sub(margin)..n_r, |_, v, r| {
                let share = (r + 0.5 - far_edge).clamp(0.0, 1.0);
                if share > 0.0 {
                    exact += share * v * v;
                }
            });
            let (from, to) = (self.evidence_start[w.k], self.evidence_start[w.k + 1]);
            let cross: f32 = self.evidence[from..to].iter().map(|&(j, m)| m * s.at(j as usize).0).sum();
            let [a0, a1, a2] = self.moments[w.k];
            let far = a0 + w.c_along * a1 + (1.5 * w.c_along * w.c_along - 0.5 * w.c2) * a2;
            self.measured_energy[w.k] - 2.0 * cross as f64 + exact as f64 + far
        }));
        super::cost::to_whole_scan(self.scan, self.azimuths.len(), 0.5 * sum)
    }
}

/// One row's sampling of the blurred base prediction.
struct RowSampler<'b> {
    blurred: &'b [f32],
    n_r: usize,
    step: f32,
    par: f32,
    perp: f32,
    inv_res: f32,
    row0: f32,
    per_rad: f32,
    lo: f32,
    hi: f32,
    /// The row's own (blurred) base prediction, and the bins nearer than [`STILL_M`], which are not warped.
    base_row: &'b [f32],
    still_bins: usize,
}

impl RowSampler<'_> {
    /// The warped prediction at bin j and the range it reads, in bins.
    #[inline(always)]
    fn at(&self, j: usize) -> (f32, f32) {
        if j < self.still_bins {
            return (self.base_row[j], j as f32);
        }
        let n_r = self.n_r;
        let u = j as f32 * self.step + self.par;
        let perp = self.perp;
        let rr = u * u + perp * perp;
        let r = rr.sqrt() * self.inv_res;
        if r.is_nan() {
            return (0.0, r);
        }
        // Beyond the base's last bin the prediction is taken as the last bin's (a cut to 0 there would jump as
        // the last bins cross it).
        let r = r.min((n_r - 1) as f32);
        // The line's angle from its direction at infinity; atan2 where it is not small (bins next to the radar).
        let off = if rr < 1e-6 {
            0.0 // the radar itself: no direction
        } else if u > 4.0 * perp.abs() {
            crate::patch::raster::small_atan(perp / u)
        } else {
            perp.atan2(u)
        };
        (self.blend(self.row_at(off), r), r)
    }

    /// The phase row a bin whose line is `off` rad from its direction at infinity reads, clamped to the
    /// padding: only bins within a few metres of the radar can reach that far.
    #[inline(always)]
    fn row_at(&self, off: f32) -> f32 {
        (self.row0 + off * self.per_rad).clamp(self.lo, self.hi)
    }

    /// The blurred base prediction at phase row `s` and range `r` (bins, < `n_r`).
    ///
    /// Quadratic B-splines over the phases and over the bins: linear interpolation would put a kink at every
    /// node, and at the base pose every sample sits on a node at once, which made the base a sticky local
    /// minimum of the warped cost (measured). B-splines of degree 2 have a continuous slope.
    #[inline(always)]
    fn blend(&self, s: f32, r: f32) -> f32 {
        let n_r = self.n_r;
        let s0 = (s + 0.5) as usize;
        let ws = bspline2(s - s0 as f32);
        let j0 = ((r + 0.5) as usize).min(n_r - 1);
        let wr = bspline2(r - j0 as f32);
        let bins = [j0.saturating_sub(1), j0, (j0 + 1).min(n_r - 1)];
        let mut v = 0.0;
        for (t, w) in ws.iter().enumerate() {
            let row = &self.blurred[(s0 + t - 1) * n_r..][..n_r];
            v += w * (wr[0] * row[bins[0]] + wr[1] * row[bins[1]] + wr[2] * row[bins[2]]);
        }
        v
    }

    /// Calls `f(j, v, r)` with [`Self::at`]'s value and range for each bin j of `js`, in order.
    ///
    /// The same values as `at`, bin for bin, computed [`LANES`] bins at a time: the geometry of a lane (range,
    /// angle, phase row) in straight-line arithmetic the compiler turns into vector instructions, and the few
    /// lanes that `at` treats apart — the radar's own bins, a line that passes next to the radar — through
    /// `at` itself. The residual's bin-by-bin sums are most of its time.
    #[inline(always)]
    fn each(&self, js: std::ops::Range<usize>, mut f: impl FnMut(usize, f32, f32)) {
        let mut j = js.start;
        while j < js.end.min(self.still_bins) {
            let (v, r) = self.at(j);
            f(j, v, r);
            j += 1;
        }
        let (last, perp) = ((self.n_r - 1) as f32, self.perp);
        while j + LANES <= js.end {
            let (mut s, mut r, mut plain) = ([0.0f32; LANES], [0.0f32; LANES], [false; LANES]);
            for l in 0..LANES {
                let u = (j + l) as f32 * self.step + self.par;
                let rr = u * u + perp * perp;
                let rl = rr.sqrt() * self.inv_res;
                // What `at` computes where the lane is plain (u > 4|perp|, so |perp/u| < ¼).
                let off = crate::patch::raster::small_atan_within_quarter(perp / u);
                plain[l] = rr >= 1e-6 && u > 4.0 * perp.abs() && !rl.is_nan();
                s[l] = self.row_at(off);
                r[l] = rl.min(last);
            }
            for l in 0..LANES {
                let (v, rl) = if plain[l] { (self.blend(s[l], r[l]), r[l]) } else { self.at(j + l) };
                f(j + l, v, rl);
            }
            j += LANES;
        }
        while j < js.end {
            let (v, r) = self.at(j);
            f(j, v, r);
            j += 1;
        }
    }
}

/// Quadratic B-spline weights of the samples at −1, 0, +1 for a position `t` ∈ [−½, ½] from sample 0.
#[inline(always)]
fn bspline2(t: f32) -> [f32; 3] {
    [0.5 * (0.5 - t) * (0.5 - t), 0.75 - t * t, 0.5 * (0.5 + t) * (0.5 + t)]
}

/// A normalized Gaussian kernel, truncated at 3σ.
fn gaussian_taps(sigma: f64) -> Vec<f32> {
    let half = (3.0 * sigma).ceil() as i64;
    let w: Vec<f64> = (-half..=half).map(|i| (-0.5 * (i as f64 / sigma).powi(2)).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|v| (v / sum) as f32).collect()
}

/// An angle in (−π, π].
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a.rem_euclid(t);
    if w > std::f64::consts::PI { w - t } else { w }
}

/// ε with its planar components (x, y, yaw) replaced.
pub fn with_planar(eps: &Vec6, planar: &[f64]) -> Vec6 {
    let mut e = *eps;
    (e[0], e[1], e[5]) = (planar[0], planar[1], planar[2]);
    e
}

/// ε with its out-of-plane components (z, roll, pitch) replaced.
pub fn with_out_of_plane(eps: &Vec6, oop: &[f64]) -> Vec6 {
    let mut e = *eps;
    (e[2], e[3], e[4]) = (oop[0], oop[1], oop[2]);
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `each`'s batched lanes give `at`'s values bit for bit, for lines far from the radar, next to it (where
    /// `at` takes atan2) and through it, over ranges that start, end and split anywhere.
    #[test]
    fn batched_sampling_is_the_bin_by_bin_sampling() {
        let (n_r, rows) = (300, 40 + 2 * PAD);
        let blurred: Vec<f32> = (0..rows * PHASES * n_r).map(|i| ((i * 7919) % 1009) as f32 / 1009.0).collect();
        let lines = [(1.0, 0.0, 0.0), (0.98, -3.0, 0.4), (1.02, 5.0, -2.5), (1.0, -40.0, 12.0), (0.99, -20.0, 0.0)];
        for (step, par, perp) in lines {
            let s = RowSampler {
                blurred: &blurred,
                n_r,
                step,
                par,
                perp,
                inv_res: 1.0,
                row0: ((20 + PAD) * PHASES) as f32 + 3.3,
                per_rad: 40.0,
                lo: (TAPS * PHASES) as f32,
                hi: ((rows - TAPS) * PHASES) as f32,
                base_row: &blurred[(20 + PAD) * PHASES * n_r..][..n_r],
                still_bins: 5,
            };
            for range in [0..n_r, 3..17, 100..107, 250..n_r, 0..0] {
                let mut got = Vec::new();
                s.each(range.clone(), |j, v, r| got.push((j, v.to_bits(), r.to_bits())));
                let want: Vec<_> =
                    range.map(|j| (j, s.at(j))).map(|(j, (v, r))| (j, v.to_bits(), r.to_bits())).collect();
                assert_eq!(got, want, "line {step} {par} {perp}");
            }
        }
    }

    #[test]
    fn components_split_and_wrap() {
        let e = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(with_planar(&e, &[7.0, 8.0, 9.0]), [7.0, 8.0, 3.0, 4.0, 5.0, 9.0]);
        assert_eq!(with_out_of_plane(&e, &[7.0, 8.0, 9.0]), [1.0, 2.0, 7.0, 8.0, 9.0, 6.0]);
        assert!((wrap(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap(-0.1) + 0.1).abs() < 1e-15);
    }
}
