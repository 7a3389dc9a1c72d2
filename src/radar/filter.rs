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
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for (checked just above).
        unsafe { taps_avx2(&padded, kernel, &mut out[..n]) };
        return;
    }
    taps(&padded, kernel, &mut out[..n]);
}

/// The convolution proper: blocks of 32 outputs held in registers while every tap is applied, so the work is
/// multiply-adds rather than loads and stores; the tail is done tap by tap.
#[inline(always)]
fn taps(padded: &[f32], kernel: &[f32], out: &mut [f32]) {
    const B: usize = 32;
    let n = out.len();
    let blocks = n / B;
    for b in 0..blocks {
        let mut acc = [0f32; B];
        for (t, &w) in kernel.iter().enumerate() {
            let src: &[f32; B] = padded[b * B + t..b * B + t + B].try_into().expect("block");
            for l in 0..B {
                acc[l] += w * src[l];
            }
        }
        out[b * B..(b + 1) * B].copy_from_slice(&acc);
    }
    for j in blocks * B..n {
        out[j] = kernel.iter().enumerate().map(|(t, &w)| w * padded[j + t]).sum();
    }
}

/// [`taps`] compiled for AVX2 + FMA (8 lanes), chosen at run time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn taps_avx2(padded: &[f32], kernel: &[f32], out: &mut [f32]) {
    taps(padded, kernel, out)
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
    let (mean, neg2, nneg) = row_stats(row);
    let sigma = if nneg > 0 { cfg.noise_scale * (2.0 * neg2 / nneg as f64).sqrt() } else { FALLBACK_SIGMA };
    let w = (n_out + kernel.len() / 2).min(row.len());
    let q: Vec<f32> = row[..w].iter().map(|&s| s - mean).collect();
    let mut p = vec![0f32; w];
    convolve_reflect(&q, kernel, &mut p);
    let inv = (1.0 / (sigma + 1e-8)) as f32;
    let threshold = (cfg.z_q * sigma) as f32;
    let end = n_out.min(w);
    if first < end {
        reweight(&q[first..end], &p[first..end], inv, threshold, scale, &mut out[first..end]);
    }
}

/// Row mean and the sum of squares and count of the negative residuals, in f64, branch-free with independent
/// accumulators (a branch on the sign of noise mispredicts half the time).
fn row_stats(row: &[f32]) -> (f32, f64, usize) {
    const L: usize = 8;
    let chunks = row.chunks_exact(L);
    let rest = chunks.remainder();
    let mut acc = [0f64; L];
    for c in chunks.clone() {
        for l in 0..L {
            acc[l] += c[l] as f64;
        }
    }
    let sum: f64 = acc.iter().sum::<f64>() + rest.iter().map(|&v| v as f64).sum::<f64>();
    let mean = (sum / row.len() as f64) as f32;
    let (mut sq, mut cnt) = ([0f64; L], [0usize; L]);
    for c in chunks {
        for l in 0..L {
            let q = (c[l] - mean) as f64;
            let neg = q.min(0.0);
            sq[l] += neg * neg;
            cnt[l] += (q < 0.0) as usize;
        }
    }
    let (mut neg2, mut nneg) = (sq.iter().sum::<f64>(), cnt.iter().sum::<usize>());
    for &v in rest {
        let q = (v - mean) as f64;
        if q < 0.0 {
            neg2 += q * q;
            nneg += 1;
        }
    }
    (mean, neg2, nneg)
}

/// Steps 4–5 over a slice: `y = q(1 − N(q − p)) + p(N(q − p) − N(p))`, thresholded and scaled.
fn reweight(q: &[f32], p: &[f32], inv: f32, threshold: f32, scale: f32, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for (checked just above).
        unsafe { reweight_avx2(q, p, inv, threshold, scale, out) };
        return;
    }
    reweight_body(q, p, inv, threshold, scale, out);
}

#[inline(always)]
fn reweight_body(q: &[f32], p: &[f32], inv: f32, threshold: f32, scale: f32, out: &mut [f32]) {
    let n = |x: f32| exp_neg(-0.5 * (x * inv) * (x * inv));
    for ((o, &qj), &pj) in out.iter_mut().zip(q).zip(p) {
        let nqp = n(qj - pj);
        let y = qj * (1.0 - nqp) + pj * (nqp - n(pj));
        *o = if y > threshold { y * scale } else { 0.0 };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn reweight_avx2(q: &[f32], p: &[f32], inv: f32, threshold: f32, scale: f32, out: &mut [f32]) {
    reweight_body(q, p, inv, threshold, scale, out)
}

/// `exp(x)` for `x ≤ 0`, to ~3e-7 relative error, in plain arithmetic the compiler can vectorize (libm's `expf`
/// is a call per element and dominated the filter's time).
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    let x = x.max(-87.0);
    // 2^(x·log2 e) = 2^i · 2^f with i the nearest integer, so f ∈ [−½, ½] and a degree-6 Taylor polynomial
    // of e^(f·ln 2) is good to ~1.2e-7.
    let y = x * std::f32::consts::LOG2_E;
    // Round to nearest with the 1.5·2²³ trick: plain adds, which vectorize on any x86-64 (`round` is a libm call
    // without SSE4.1).
    const MAGIC: f32 = 12_582_912.0;
    let shifted = y + MAGIC;
    let i = shifted - MAGIC;
    let f = y - i;
    // The integer i sits in the low mantissa bits of `shifted`; build 2^i's exponent from it without a
    // (saturating, non-vectorizing) float-to-int cast.
    let two_i = f32::from_bits((shifted.to_bits().wrapping_sub(0x4B40_0000).wrapping_add(127)) << 23);
    // Taylor coefficients (ln 2)ᵏ/k!.
    const C: [f32; 6] =
        [std::f32::consts::LN_2, 0.240_226_5, 0.055_504_11, 0.009_618_129, 0.001_333_355_8, 0.000_154_035_3];
    let p = 1.0 + f * (C[0] + f * (C[1] + f * (C[2] + f * (C[3] + f * (C[4] + f * C[5])))));
    two_i * p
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
    fn fast_exp_is_accurate() {
        // Relative error on [−20, 0] (where the filter's weights matter), absolute error everywhere: f32 argument
        // reduction limits the relative accuracy of tiny results, which the filter multiplies by O(1) values.
        let (mut rel_worst, mut abs_worst) = (0f64, 0f64);
        for k in 0..400_000 {
            let x = -(k as f32) * 0.0002;
            let (ours, exact) = (exp_neg(x) as f64, (x as f64).exp());
            abs_worst = abs_worst.max((ours - exact).abs());
            if x >= -20.0 {
                rel_worst = rel_worst.max((ours - exact).abs() / exact);
            }
        }
        assert!(rel_worst < 2e-6 && abs_worst < 2e-7, "relative {rel_worst}, absolute {abs_worst}");
        assert!(exp_neg(-1000.0) < 1e-37);
    }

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
