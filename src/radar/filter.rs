//! The per-azimuth waveform filter of the authors' pipeline (`cen_filter_2d`, Cen 2018 family), then the crop to
//! the model's range window and normalization. It matters more than anything else in the paper's ablation.
//!
//! Per row `s` (power in [0, 1]):
//! 1. `q = s − mean(s)` (mean over the whole row);
//! 2. `p = G_σ * q` over the first `output_bins + 4σ` bins (Gaussian, reflected borders, truncated at 4σ);
//! 3. `σ_q = noise_scale · √(2·mean(q² | q < 0))` from the whole row (0.034 when no bin is negative);
//! 4. `y = q(1 − N(q − p)) + p(N(q − p) − N(p))` with `N(x) = exp(−½ (x/σ_q)²)`;
//! 5. `y ≤ z_q·σ_q → 0`; bins nearer than `min_range_m` → 0; keep `output_bins`; divide by `normalization`.

use super::PolarScan;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FilterConfig {
    /// Apply the Cen filter (off: the `--no-filter` ablation keeps the cropped, normalized raw power). Default on.
    pub enabled: bool,
    /// Gaussian smoothing σ, bins. Default 15.
    pub sigma_bins: f64,
    /// Scale on the noise σ estimated from the negative residuals. Default 0.5 (the reference's value; other
    /// versions of the code use 1, 0.1 or the plain standard deviation).
    pub noise_scale: f64,
    /// Threshold in noise σ. Default 2.5.
    pub z_q: f64,
    /// Bins nearer than this are zeroed, m. Default 7.
    pub min_range_m: f64,
    /// Output bins (from range 0): the model's N_r. Default 2736 (119.86 m at 0.04381 m).
    pub output_bins: usize,
    /// The filtered waveform is divided by this (the model file's normalization scale). Default 1.
    pub normalization: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            enabled: true,
            sigma_bins: 15.0,
            noise_scale: 0.5,
            z_q: 2.5,
            min_range_m: 7.0,
            output_bins: 2736,
            normalization: 1.0,
        }
    }
}

/// Noise σ used when a row has no negative residual (the reference's fallback).
pub const FALLBACK_SIGMA: f64 = 0.034;

/// The normalized Gaussian kernel, truncated at `truncate·σ` like scipy's `gaussian_filter1d`.
pub fn gaussian_kernel(sigma: f64, truncate: f64) -> Vec<f32> {
    let radius = (truncate * sigma + 0.5) as usize;
    let mut k: Vec<f64> =
        (0..=2 * radius).map(|i| (-0.5 * ((i as f64 - radius as f64) / sigma).powi(2)).exp()).collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    k.into_iter().map(|v| v as f32).collect()
}

/// Convolves `x` with the odd-length `kernel`, borders reflected as scipy's `mode='reflect'`
/// (`d c b a | a b c d | d c b a`). Written as one multiply-add sweep per tap so it vectorizes.
pub fn convolve_reflect(x: &[f32], kernel: &[f32], out: &mut [f32]) {
    let n = x.len();
    let r = kernel.len() / 2;
    let reflect = |i: isize| -> f32 {
        // Half-sample symmetric reflection, repeated for very short rows.
        let period = 2 * n as isize;
        let mut k = i.rem_euclid(period);
        if k >= n as isize {
            k = period - 1 - k;
        }
        x[k as usize]
    };
    let mut padded = Vec::with_capacity(n + 2 * r);
    padded.extend((0..r).map(|i| reflect(i as isize - r as isize)));
    padded.extend_from_slice(x);
    padded.extend((0..r).map(|i| reflect((n + i) as isize)));
    out[..n].fill(0.0);
    for (t, &w) in kernel.iter().enumerate() {
        for (o, &v) in out[..n].iter_mut().zip(&padded[t..t + n]) {
            *o += w * v;
        }
    }
}

/// Filters one row (power in [0, 1]) into `out` (`cfg.output_bins` long). `kernel` from [`gaussian_kernel`].
pub fn cen_filter_row(row: &[f32], cfg: &FilterConfig, kernel: &[f32], resolution_m: f64, out: &mut [f32]) {
    let n_out = cfg.output_bins;
    out[..n_out].fill(0.0);
    let first = ((cfg.min_range_m / resolution_m).ceil() as usize).min(n_out);
    let scale = (1.0 / cfg.normalization) as f32;
    if !cfg.enabled {
        for (o, &s) in out[first..n_out].iter_mut().zip(row.iter().skip(first)) {
            *o = s * scale;
        }
        return;
    }
    let mean = (row.iter().map(|&v| v as f64).sum::<f64>() / row.len() as f64) as f32;
    let (mut neg2, mut nneg) = (0.0f64, 0usize);
    for &s in row {
        let q = (s - mean) as f64;
        if q < 0.0 {
            neg2 += q * q;
            nneg += 1;
        }
    }
    let sigma = if nneg > 0 { cfg.noise_scale * (2.0 * neg2 / nneg as f64).sqrt() } else { FALLBACK_SIGMA };
    let w = (n_out + kernel.len() / 2).min(row.len());
    let q: Vec<f32> = row[..w].iter().map(|&s| s - mean).collect();
    let mut p = vec![0f32; w];
    convolve_reflect(&q, kernel, &mut p);
    let inv = (1.0 / (sigma + 1e-8)) as f32;
    let threshold = (cfg.z_q * sigma) as f32;
    let n = |x: f32| (-0.5 * (x * inv) * (x * inv)).exp();
    for j in first..n_out.min(w) {
        let (qj, pj) = (q[j], p[j]);
        let nqp = n(qj - pj);
        let y = qj * (1.0 - nqp) + pj * (nqp - n(pj));
        out[j] = if y > threshold { y * scale } else { 0.0 };
    }
}

/// Filters every row of a (range-corrected) scan: `[azimuth][output_bins]`.
pub fn preprocess(scan: &PolarScan, cfg: &FilterConfig) -> Vec<f32> {
    let kernel = gaussian_kernel(cfg.sigma_bins, 4.0);
    let mut out = vec![0f32; scan.azimuths() * cfg.output_bins];
    out.par_chunks_mut(cfg.output_bins)
        .enumerate()
        .for_each(|(i, o)| cen_filter_row(scan.row(i), cfg, &kernel, scan.resolution_m, o));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_padding_by_hand() {
        // Kernel [1, 0, 0] picks x[j−1]: at j = 0 the reflected neighbour is x[0] itself.
        let mut out = [0f32; 4];
        convolve_reflect(&[1., 2., 3., 4.], &[0., 0., 1.], &mut out);
        assert_eq!(out, [2., 3., 4., 4.]);
        convolve_reflect(&[1., 2., 3., 4.], &[1., 0., 0.], &mut out);
        assert_eq!(out, [1., 1., 2., 3.]);
        let k = gaussian_kernel(15.0, 4.0);
        assert_eq!(k.len(), 121);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn filter_by_hand_on_a_small_row() {
        // A flat row with one strong target: the target survives, the flat part is zeroed.
        let cfg = FilterConfig { sigma_bins: 1.0, min_range_m: 0.0, output_bins: 9, ..FilterConfig::default() };
        let row = [0.2f32, 0.2, 0.2, 0.2, 0.9, 0.2, 0.2, 0.2, 0.2];
        let mut out = [0f32; 9];
        cen_filter_row(&row, &cfg, &gaussian_kernel(1.0, 4.0), 1.0, &mut out);
        assert!(out[4] > 0.5, "{out:?}");
        assert!(out.iter().enumerate().all(|(j, &v)| j == 4 || v == 0.0), "{out:?}");
        // A constant row has no structure at all.
        cen_filter_row(&[0.3; 9], &cfg, &gaussian_kernel(1.0, 4.0), 1.0, &mut out);
        assert!(out.iter().all(|&v| v == 0.0));
        // The minimum range zeroes near bins; the ablation passes raw power through.
        let cfg2 = FilterConfig { enabled: false, min_range_m: 2.0, output_bins: 9, normalization: 2.0, ..cfg };
        cen_filter_row(&row, &cfg2, &[1.0], 1.0, &mut out);
        assert_eq!(out[..3], [0.0, 0.0, 0.1]);
        assert_eq!(out[4], 0.45);
    }
}
