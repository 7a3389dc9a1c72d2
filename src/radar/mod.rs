//! The measured side of the alignment: polar scans, range and Doppler corrections, the per-azimuth filter, and
//! CFAR point extraction for the RLT&R-style baseline.
//!
//! Range convention: in a raw Boreas row, bin `j` holds range `j·res + offset` (pyboreas' `radar_offset`, −0.31 m
//! by default). After [`correct_ranges`], bin `j` holds true range `j·res` exactly.

pub mod cfar;
pub mod filter;

pub use cfar::{CfarConfig, CfarMethod, RadarPoint, extract_points};
pub use filter::{FilterConfig, cen_filter_row, preprocess};

use crate::dataset::RadarPng;
use glam::DVec3;

/// A polar scan with power in `[0, 1]` and what each row needs: time, azimuth, chirp.
#[derive(Clone, Debug, PartialEq)]
pub struct PolarScan {
    pub timestamps_us: Vec<i64>,
    pub azimuths_rad: Vec<f64>,
    pub up_chirp: Vec<bool>,
    /// Row-major `[azimuth][bin]`.
    pub power: Vec<f32>,
    pub bins: usize,
    pub resolution_m: f64,
}

impl PolarScan {
    /// From a decoded PNG; `resolution_m` per [`crate::dataset::radar_png::resolution_for_stamp`].
    pub fn from_png(png: &RadarPng, resolution_m: f64) -> PolarScan {
        PolarScan {
            timestamps_us: png.timestamps_us.clone(),
            azimuths_rad: (0..png.azimuths()).map(|i| png.azimuth_rad(i)).collect(),
            up_chirp: (0..png.azimuths()).map(|i| png.is_up_chirp(i)).collect(),
            power: png.power.iter().map(|&b| b as f32 / 255.0).collect(),
            bins: png.bins,
            resolution_m,
        }
    }

    pub fn azimuths(&self) -> usize {
        self.timestamps_us.len()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.power[i * self.bins..(i + 1) * self.bins]
    }

    /// Index of the reference azimuth ⌊N/2⌋−1, whose stamp names the file.
    pub fn reference_index(&self) -> usize {
        (self.azimuths() / 2).saturating_sub(1)
    }

    pub fn reference_time_us(&self) -> i64 {
        self.timestamps_us[self.reference_index()]
    }
}

/// The range shift (m) that Doppler adds to a row: `r_true = r_meas + c·β·(v·û)`, c = +1 for an up-chirp and
/// −1 for a down-chirp, `v` the radar velocity in the radar frame and `û = (cos a, sin a, 0)`.
pub fn doppler_shift_m(up_chirp: bool, beta: f64, velocity: DVec3, azimuth: f64) -> f64 {
    let c = if up_chirp { 1.0 } else { -1.0 };
    c * beta * (velocity.x * azimuth.cos() + velocity.y * azimuth.sin())
}

/// Resamples every row so that bin `j` holds true range `j·res`: removes the calibrated range offset and, when
/// `velocity(i)` is given, the chirp's Doppler shift. Sub-bin shifts are linearly interpolated, not rounded; bins
/// whose source lies outside the row are 0.
pub fn correct_ranges(
    scan: &PolarScan,
    range_offset_m: f64,
    beta: f64,
    velocity: Option<&(dyn Fn(usize) -> DVec3 + Sync)>,
) -> PolarScan {
    use rayon::prelude::*;
    let bins = scan.bins;
    // Every output bin is written below: allocate, don't copy the input's power.
    let mut out = PolarScan {
        timestamps_us: scan.timestamps_us.clone(),
        azimuths_rad: scan.azimuths_rad.clone(),
        up_chirp: scan.up_chirp.clone(),
        power: vec![0.0; scan.power.len()],
        bins,
        resolution_m: scan.resolution_m,
    };
    out.power.par_chunks_mut(bins).enumerate().for_each(|(i, dst)| {
        let doppler = velocity.map_or(0.0, |v| doppler_shift_m(scan.up_chirp[i], beta, v(i), scan.azimuths_rad[i]));
        // Measured bin b holds r_meas = b·res + offset and r_true = r_meas + doppler; so true bin j came from
        // b = j − (offset + doppler)/res: one fractional shift per row.
        let shift = (range_offset_m + doppler) / scan.resolution_m;
        let src = scan.row(i);
        let whole = shift.floor();
        let t = (shift - whole) as f32;
        // b = j − shift = (j − whole − 1) + (1 − t): interpolate between src[k] and src[k + 1], k = j − whole − 1.
        let offset = -(whole as i64) - 1;
        // Output bins whose sources k = j + offset and k + 1 both lie in the row (when t = 0 only k + 1 is read);
        // the rest stay 0. The loop over them is branch-free so it vectorizes.
        let lo = (-offset - if t == 0.0 { 1 } else { 0 }).clamp(0, bins as i64) as usize;
        let hi = (bins as i64 - 1 - offset).clamp(lo as i64, bins as i64) as usize;
        if lo == hi {
            // Shifted entirely out of the row: all zero.
        } else if t == 0.0 {
            // Whole-bin shift: b = k + 1 exactly.
            let start = (lo as i64 + offset + 1) as usize;
            dst[lo..hi].copy_from_slice(&src[start..start + (hi - lo)]);
        } else {
            let start = (lo as i64 + offset) as usize;
            for (d, pair) in dst[lo..hi].iter_mut().zip(src[start..].windows(2)) {
                *d = pair[0] * t + pair[1] * (1.0 - t);
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(rows: Vec<Vec<f32>>, up: Vec<bool>, az: Vec<f64>) -> PolarScan {
        let bins = rows[0].len();
        PolarScan {
            timestamps_us: (0..rows.len() as i64).collect(),
            azimuths_rad: az,
            up_chirp: up,
            power: rows.concat(),
            bins,
            resolution_m: 0.5,
        }
    }

    #[test]
    fn offset_and_doppler_by_hand() {
        // One spike at measured bin 4 of 8 (res 0.5 m, offset −0.5 m): true range 1.5 m → corrected bin 3.
        let s = scan(vec![vec![0., 0., 0., 0., 1., 0., 0., 0.]], vec![true], vec![0.0]);
        let c = correct_ranges(&s, -0.5, 0.05, None);
        assert_eq!(c.row(0), &[0., 0., 0., 1., 0., 0., 0., 0.]);
        // Up-chirp moving at 5 m/s along the beam: +β·5 = +0.25 m = half a bin further, split between bins 3 and 4.
        let v = |_: usize| DVec3::new(5.0, 0.0, 0.0);
        let c = correct_ranges(&s, -0.5, 0.05, Some(&v));
        assert_eq!(c.row(0), &[0., 0., 0., 0.5, 0.5, 0., 0., 0.]);
        // Down-chirp: half a bin nearer.
        let s = scan(vec![vec![0., 0., 0., 0., 1., 0., 0., 0.]], vec![false], vec![0.0]);
        let c = correct_ranges(&s, -0.5, 0.05, Some(&v));
        assert_eq!(c.row(0), &[0., 0., 0.5, 0.5, 0., 0., 0., 0.]);
        // Row ends: bins whose source falls outside the row are 0, fractional and whole shifts alike.
        let flat = scan(vec![vec![1.0; 8]], vec![true], vec![0.0]);
        assert_eq!(correct_ranges(&flat, 1.25, 0.0, None).row(0), &[0., 0., 0., 1., 1., 1., 1., 1.]);
        assert_eq!(correct_ranges(&flat, -1.25, 0.0, None).row(0), &[1., 1., 1., 1., 1., 0., 0., 0.]);
        assert_eq!(correct_ranges(&flat, 1.0, 0.0, None).row(0), &[0., 0., 1., 1., 1., 1., 1., 1.]);
        assert_eq!(correct_ranges(&flat, -1.0, 0.0, None).row(0), &[1., 1., 1., 1., 1., 1., 0., 0.]);
        assert!(correct_ranges(&flat, 9.0, 0.0, None).row(0).iter().all(|&v| v == 0.0));
        // Beam perpendicular to the motion: no Doppler.
        assert!(doppler_shift_m(true, 0.05, DVec3::new(5.0, 0.0, 0.0), std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }
}
