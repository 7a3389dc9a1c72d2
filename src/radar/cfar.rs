//! Point extraction for the RLT&R-style baseline: modified CA/GO-CFAR, k-strongest and BFAR detectors on each
//! azimuth, contiguous detections merged into one point at their power centroid, and motion compensation of the
//! points to the scan's reference time.

use super::PolarScan;
use crate::se3;
use glam::{DVec3, DVec4};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CfarMethod {
    /// vtr3's `ModifiedCACFAR` (a GO-CFAR): `T = a·max(L, R) + b·row mean + c`.
    ModifiedCaCfar,
    /// The k strongest bins per azimuth above a static threshold.
    KStrongest,
    /// BFAR (Alhashimi): `T = a·(L + R)/2 + b`.
    Bfar,
}

/// Detector parameters, with the RLT&R paper-era defaults (`radar_lidar_config.yaml`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CfarConfig {
    pub method: CfarMethod,
    /// Window width in bins, guard cells included (odd). Default 101.
    pub width: usize,
    /// Guard cells on each side of the cell under test. Default 5.
    pub guard: usize,
    /// `a`, `b`, `c` of the threshold (see [`CfarMethod`]); k-strongest uses `c` as its static threshold.
    /// Defaults 1.0, 0.0, 0.09.
    pub a: f64,
    pub b: f64,
    pub c: f64,
    /// Points per azimuth for k-strongest. Default 12.
    pub k: usize,
    /// Range window, m. Defaults 2 and 80.
    pub min_range_m: f64,
    pub max_range_m: f64,
}

impl Default for CfarConfig {
    fn default() -> Self {
        CfarConfig {
            method: CfarMethod::ModifiedCaCfar,
            width: 101,
            guard: 5,
            a: 1.0,
            b: 0.0,
            c: 0.09,
            k: 12,
            min_range_m: 2.0,
            max_range_m: 80.0,
        }
    }
}

/// One detection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadarPoint {
    /// Azimuth row it came from.
    pub azimuth_index: usize,
    /// Range of the power centroid (true range: the scan is expected range-corrected), m.
    pub range_m: f64,
    /// Time of the azimuth, µs.
    pub time_us: i64,
    /// Position in the radar frame at the azimuth's time, `(r cos a, r sin a, 0)`.
    pub position: DVec3,
    /// Peak power of the run.
    pub power: f32,
}

/// Runs the detector on every azimuth of a range-corrected scan.
pub fn extract_points(scan: &PolarScan, cfg: &CfarConfig) -> Vec<RadarPoint> {
    let res = scan.resolution_m;
    let lo = (cfg.min_range_m / res).ceil().max(0.0) as usize;
    let hi = ((cfg.max_range_m / res).floor() as usize).min(scan.bins);
    let mut points = Vec::new();
    for i in 0..scan.azimuths() {
        let row = scan.row(i);
        let detected = detect_row(row, lo, hi, cfg);
        // Contiguous runs become one point at their power centroid.
        let mut j = lo;
        while j < hi {
            if !detected[j - lo] {
                j += 1;
                continue;
            }
            let start = j;
            while j < hi && detected[j - lo] {
                j += 1;
            }
            let (mut s, mut w, mut peak) = (0.0f64, 0.0f64, 0.0f32);
            for (k, &p) in row.iter().enumerate().take(j).skip(start) {
                s += k as f64 * p as f64;
                w += p as f64;
                peak = peak.max(p);
            }
            let centroid = if w > 0.0 { s / w } else { (start + j - 1) as f64 / 2.0 };
            let range = centroid * res;
            let a = scan.azimuths_rad[i];
            points.push(RadarPoint {
                azimuth_index: i,
                range_m: range,
                time_us: scan.timestamps_us[i],
                position: DVec3::new(range * a.cos(), range * a.sin(), 0.0),
                power: peak,
            });
        }
    }
    points
}

fn detect_row(row: &[f32], lo: usize, hi: usize, cfg: &CfarConfig) -> Vec<bool> {
    let n = hi.saturating_sub(lo);
    let mut out = vec![false; n];
    match cfg.method {
        CfarMethod::KStrongest => {
            let mut idx: Vec<usize> = (lo..hi).filter(|&j| row[j] as f64 > cfg.c).collect();
            idx.sort_by(|a, b| row[*b].total_cmp(&row[*a]));
            for &j in idx.iter().take(cfg.k) {
                out[j - lo] = true;
            }
        }
        CfarMethod::ModifiedCaCfar | CfarMethod::Bfar => {
            let half = cfg.width / 2;
            // Prefix sums for O(1) window sums.
            let mut prefix = vec![0f64; row.len() + 1];
            for (k, &v) in row.iter().enumerate() {
                prefix[k + 1] = prefix[k] + v as f64;
            }
            let sum = |a: usize, b: usize| prefix[b.min(row.len())] - prefix[a.min(row.len())];
            let row_mean = prefix[row.len()] / row.len().max(1) as f64;
            for j in lo..hi {
                // Training cells beyond the guards on each side (clipped at the row ends).
                let l_hi = j.saturating_sub(cfg.guard);
                let l_lo = j.saturating_sub(half);
                let r_lo = j + cfg.guard + 1;
                let r_hi = j + half + 1;
                let nl = l_hi.saturating_sub(l_lo).max(1) as f64;
                let nr = r_hi.min(row.len()).saturating_sub(r_lo.min(row.len())).max(1) as f64;
                let (l, r) = (sum(l_lo, l_hi) / nl, sum(r_lo, r_hi) / nr);
                let t = match cfg.method {
                    CfarMethod::ModifiedCaCfar => cfg.a * l.max(r) + cfg.b * row_mean + cfg.c,
                    _ => cfg.a * 0.5 * (l + r) + cfg.b,
                };
                out[j - lo] = row[j] as f64 > t;
            }
        }
    }
    out
}

/// Moves every point to the radar frame at `t_ref_us`, with a constant body velocity `[v; ω]` (radar frame):
/// `p_ref = exp((t − t_ref)·ϖ^) · p`.
pub fn motion_compensate(points: &[RadarPoint], body_velocity: &se3::Vec6, t_ref_us: i64) -> Vec<DVec3> {
    points
        .iter()
        .map(|p| {
            let dt = (p.time_us - t_ref_us) as f64 * 1e-6;
            let t = se3::se3_exp(&body_velocity.map(|x| x * dt));
            (t * DVec4::new(p.position.x, p.position.y, p.position.z, 1.0)).truncate()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan_with(row: Vec<f32>) -> PolarScan {
        PolarScan {
            timestamps_us: vec![0],
            azimuths_rad: vec![0.0],
            up_chirp: vec![true],
            bins: row.len(),
            power: row,
            resolution_m: 0.1,
        }
    }

    #[test]
    fn cfar_finds_a_run_at_its_centroid() {
        let mut row = vec![0.05f32; 400];
        row[200] = 0.6;
        row[201] = 0.6;
        let s = scan_with(row);
        let cfg = CfarConfig { min_range_m: 0.0, max_range_m: 40.0, ..CfarConfig::default() };
        let pts = extract_points(&s, &cfg);
        assert_eq!(pts.len(), 1);
        assert!((pts[0].range_m - 20.05).abs() < 1e-9);
        let k = extract_points(&s, &CfarConfig { method: CfarMethod::KStrongest, k: 1, ..cfg });
        assert_eq!(k.len(), 1);
        let b = extract_points(&s, &CfarConfig { method: CfarMethod::Bfar, a: 4.0, b: 0.05, ..cfg });
        assert_eq!(b.len(), 1);
    }

    #[test]
    fn motion_compensation_moves_points_with_the_sensor() {
        let p = RadarPoint {
            azimuth_index: 0,
            range_m: 10.0,
            time_us: 1_000_000,
            position: DVec3::new(10.0, 0.0, 0.0),
            power: 1.0,
        };
        // Driving forward at 10 m/s: a point seen 0.1 s after the reference is 1 m further ahead of the
        // reference frame.
        let out = motion_compensate(&[p], &[10.0, 0.0, 0.0, 0.0, 0.0, 0.0], 900_000);
        assert!((out[0] - DVec3::new(11.0, 0.0, 0.0)).length() < 1e-12);
    }
}
