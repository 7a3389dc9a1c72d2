//! One radar scan prepared for registration, after DRO: per-azimuth times and chirp signs, and the row filter
//! (subtract the row's mean plus `z` standard deviations, clip at 0, blur along range, divide by the row's
//! maximum) over the ranges the odometry uses, after removing the scan's mean range profile.

use super::OdometryConfig;
use crate::dataset::RadarPng;
use crate::radar::filter::{convolve_reflect, gaussian_kernel};
use glam::DVec2;
use rayon::prelude::*;

/// Unix time (µs) from which Boreas radar rows carry an up/down chirp byte (`radar-processing.md`); older scans
/// are single-chirp and every row shifts like an up-chirp.
pub const CHIRP_BYTES_SINCE_US: i64 = 1_733_248_400_000_000;

/// A nonzero pixel of the filtered image inside the odometry's range window.
#[derive(Clone, Copy, Debug)]
pub struct Pixel {
    pub row: u32,
    /// Measured range with the calibrated offset applied, m (the Doppler shift is not yet removed).
    pub range_m: f32,
    pub weight: f32,
}

/// A filtered scan and what registration and the map update need of it.
pub struct PreparedScan {
    /// The frame's stamp: the reference azimuth's, as the file name.
    pub stamp_us: i64,
    pub reference_row: usize,
    /// Per-row stamps, µs.
    pub times_us: Vec<i64>,
    /// Per-row seconds since the first azimuth.
    pub tau_s: Vec<f64>,
    /// Per-row beam direction `û = (cos a, sin a)` in the radar frame.
    pub beam: Vec<DVec2>,
    pub azimuth_rad: Vec<f64>,
    /// Per-row sign of the Doppler range shift: +1 up-chirp, −1 down-chirp (single-chirp scans: all +1).
    pub chirp_sign: Vec<f64>,
    /// Filtered power, `[row][bin − first_bin]`, rows × `bins`.
    pub image: Vec<f32>,
    pub bins: usize,
    /// The raw bin of the image's column 0.
    pub first_bin: usize,
    pub resolution_m: f64,
    pub range_offset_m: f64,
    pub pixels: Vec<Pixel>,
}

impl PreparedScan {
    /// Prepares `png`; `Err` says why the scan cannot be registered (azimuth stamps or encoders out of order,
    /// repeated or missing), and the caller flags the frame.
    pub fn new(
        png: &RadarPng,
        resolution_m: f64,
        range_offset_m: f64,
        cfg: &OdometryConfig,
    ) -> Result<PreparedScan, String> {
        let rows = png.azimuths();
        if rows < 16 {
            return Err(format!("{rows} azimuth rows"));
        }
        if let Some(i) = png.timestamps_us.windows(2).position(|w| w[1] <= w[0]) {
            return Err(format!(
                "azimuth stamps not increasing: row {} at {} µs after row {i} at {} µs",
                i + 1,
                png.timestamps_us[i + 1],
                png.timestamps_us[i]
            ));
        }
        let t0 = png.timestamps_us[0];
        let span = png.timestamps_us[rows - 1] - t0;
        let nominal = span as f64 / (rows - 1) as f64;
        if let Some(i) = png.timestamps_us.windows(2).position(|w| (w[1] - w[0]) as f64 > 4.0 * nominal) {
            return Err(format!(
                "azimuth stamps jump {} µs after row {i} (nominal {nominal:.0} µs): rows missing",
                png.timestamps_us[i + 1] - png.timestamps_us[i]
            ));
        }
        // Encoder counts rise through the sweep with at most one wrap.
        let wraps = png.encoders.windows(2).filter(|w| w[1] <= w[0]).count();
        if wraps > 1 {
            return Err(format!("encoder counts out of order ({wraps} decreases in one sweep)"));
        }
        let azimuth_rad: Vec<f64> = (0..rows).map(|i| png.azimuth_rad(i)).collect();
        let beam = azimuth_rad.iter().map(|a| DVec2::new(a.cos(), a.sin())).collect();
        let chirp_sign = (0..rows)
            .map(|i| if png.timestamps_us[i] < CHIRP_BYTES_SINCE_US || png.is_up_chirp(i) { 1.0 } else { -1.0 })
            .collect();

        let first_bin = (((cfg.min_range_m - range_offset_m) / resolution_m).ceil().max(0.0)) as usize;
        let last_bin = (((cfg.max_range_m - range_offset_m) / resolution_m).floor() as usize).min(png.bins);
        if last_bin <= first_bin + 16 {
            return Err(format!("{} bins reach no further than {:.1} m", png.bins, cfg.min_range_m));
        }
        let bins = last_bin - first_bin;
        let kernel = gaussian_kernel(cfg.blur_sigma_bins, 4.0 / cfg.blur_sigma_bins.max(1e-3) + 0.01);
        // The scan's mean power per range bin: what is the same at every azimuth (the receiver's near-range
        // noise, the ground clutter of level terrain) moves with the radar and would pull every registration
        // toward standing still.
        let mut profile = vec![0f32; bins];
        if cfg.subtract_range_profile {
            for i in 0..rows {
                for (p, &b) in profile.iter_mut().zip(&png.power_row(i)[first_bin..last_bin]) {
                    *p += b as f32;
                }
            }
            profile.iter_mut().for_each(|p| *p /= 255.0 * rows as f32);
        }
        let mut image = vec![0f32; rows * bins];
        image.par_chunks_mut(bins).enumerate().for_each(|(i, out)| {
            let raw: Vec<f32> = png.power_row(i)[first_bin..last_bin]
                .iter()
                .zip(&profile)
                .map(|(&b, &p)| b as f32 / 255.0 - p)
                .collect();
            let n = raw.len() as f64;
            let mean = raw.iter().map(|&v| v as f64).sum::<f64>() / n;
            let var = raw.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
            let floor = (mean + cfg.noise_z * var.sqrt()) as f32;
            let clipped: Vec<f32> = raw.iter().map(|&v| (v - floor).max(0.0)).collect();
            convolve_reflect(&clipped, &kernel, out);
            let max = out.iter().cloned().fold(0.0f32, f32::max);
            if max > 0.0 {
                out.iter_mut().for_each(|v| *v /= max);
            }
        });
        let stride = cfg.range_stride.max(1);
        let pixels: Vec<Pixel> = (0..rows)
            .flat_map(|i| {
                let row = &image[i * bins..(i + 1) * bins];
                (0..bins).step_by(stride).filter(move |&j| row[j] > cfg.min_pixel).map(move |j| Pixel {
                    row: i as u32,
                    range_m: ((first_bin + j) as f64 * resolution_m + range_offset_m) as f32,
                    weight: row[j],
                })
            })
            .collect();

        Ok(PreparedScan {
            stamp_us: png.reference_time_us(),
            reference_row: (rows / 2).saturating_sub(1),
            tau_s: png.timestamps_us.iter().map(|&t| (t - t0) as f64 * 1e-6).collect(),
            times_us: png.timestamps_us.clone(),
            beam,
            azimuth_rad,
            chirp_sign,
            image,
            bins,
            first_bin,
            resolution_m,
            range_offset_m,
            pixels,
        })
    }

    pub fn rows(&self) -> usize {
        self.times_us.len()
    }
}

/// The radar's velocity from the Doppler separation of consecutive up- and down-chirp rows (after Lisus et al.):
/// the same scene appears `2β(v·û)` further in a down-chirp row than in the up-chirp row beside it. Every
/// opposite pair's cross-correlation over the plausible shifts is computed once; the velocity is the one whose
/// predicted shifts collect the most correlation over all pairs together (a grid over forward and lateral speed,
/// then a finer one around its best). Summing correlation instead of fitting each pair's peak keeps speckle and
/// ground clutter, whose single-pair peaks are noise, from pulling the speed toward zero. `None` on a
/// single-chirp scan or with too few pairs.
pub fn doppler_velocity(scan: &PreparedScan, beta: f64, max_speed: f64) -> Option<DVec2> {
    if beta <= 0.0 {
        return None;
    }
    let max_lag = ((2.0 * beta * max_speed / scan.resolution_m).ceil() as usize + 2).min(scan.bins / 4) as i64;
    let rows = scan.rows();
    let pairs: Vec<(DVec2, f64, Vec<f64>)> = (0..rows - 1)
        .into_par_iter()
        .filter(|&i| scan.chirp_sign[i] != scan.chirp_sign[i + 1])
        .map(|i| {
            let a = &scan.image[i * scan.bins..(i + 1) * scan.bins];
            let b = &scan.image[(i + 1) * scan.bins..(i + 2) * scan.bins];
            let corr = |lag: i64| -> f64 {
                let (a0, b0) = if lag >= 0 { (0, lag as usize) } else { ((-lag) as usize, 0) };
                let n = scan.bins - lag.unsigned_abs() as usize;
                a[a0..a0 + n].iter().zip(&b[b0..b0 + n]).map(|(x, y)| (x * y) as f64).sum()
            };
            let c: Vec<f64> = (-max_lag..=max_lag).map(corr).collect();
            let norm = c.iter().cloned().fold(0.0, f64::max);
            let c = if norm > 0.0 { c.into_iter().map(|v| v / norm).collect() } else { c };
            let u = (scan.beam[i] + scan.beam[i + 1]).normalize_or_zero();
            // Bins of shift per m/s along û.
            (u, 2.0 * scan.chirp_sign[i] * beta / scan.resolution_m, c)
        })
        .collect();
    if pairs.len() < 20 {
        return None;
    }
    let score = |v: DVec2| -> f64 {
        pairs
            .iter()
            .map(|(u, k, c)| {
                let x = k * u.dot(v) + max_lag as f64;
                let j = x.floor();
                if j < 0.0 || j as usize + 1 >= c.len() {
                    return 0.0;
                }
                let t = x - j;
                c[j as usize] * (1.0 - t) + c[j as usize + 1] * t
            })
            .sum()
    };
    let mut best = (f64::MIN, DVec2::ZERO);
    let mut search = |centre: DVec2, step: DVec2, n: (i64, i64)| {
        let mut b = best;
        for i in -n.0..=n.0 {
            for j in -n.1..=n.1 {
                let v = centre + DVec2::new(i as f64 * step.x, j as f64 * step.y);
                let s = score(v);
                if s > b.0 {
                    b = (s, v);
                }
            }
        }
        best = b;
        b.1
    };
    let half = max_speed / 2.0;
    let c = search(DVec2::new(half, 0.0), DVec2::new(0.25, 0.5), ((half / 0.25) as i64, 4));
    let c = search(c, DVec2::new(0.05, 0.1), (5, 5));
    let v = search(c, DVec2::new(0.01, 0.02), (5, 5));
    v.is_finite().then_some(v)
}
