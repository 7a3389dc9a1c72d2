//! A spinning FMCW radar like the Navtech RAS6 of Boreas-RT.
//!
//! Per azimuth (its own pose, since the vehicle moves during the 0.25 s sweep), stratified, jittered sub-rays
//! sample a two-way Gaussian azimuth beam and an elevation fan beam with sidelobes. Each hit returns
//! `G_a²·G_e²·dΩ·f(material, incidence)/R²`: sampling by solid angle makes beam-filling surfaces fall as R⁻²,
//! pulse-limited ground as R⁻³ and small targets as R⁻⁴ without special cases. Returns are deposited at
//! fractional bins with a windowed-FFT point-spread function, shifted by the chirp's Doppler term
//! `r_meas = R − c·β·(v·û)` (c = +1 up-chirp, −1 down) and the calibrated range offset. Ground hits spawn a
//! mirror-path multipath ghost. Then azimuth sidelobes of strong returns, fully developed speckle (Exp(1)), a
//! noise floor that rises at short range, and dB compression to 8 bits with saturation.

use super::rng::Rng;
use super::scene::{Scene, hit_all};
use crate::dataset::RadarPng;
use crate::dataset::radar_png::ENCODER_SIZE;
use glam::{DMat3, DMat4, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Radar model parameters.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct RadarConfig {
    /// Range bins per azimuth (Boreas-RT: up to 6848). Default 3000 (131 m), enough for the 7–120 m crop.
    pub bins: usize,
    /// Bin size, m. Default 0.04381.
    pub resolution_m: f64,
    /// Azimuths per revolution. Default 400.
    pub azimuths: usize,
    /// Revolutions per second. Default 4.
    pub rotation_hz: f64,
    /// One-way half-power azimuth beamwidth, degrees. Default 1.8.
    pub beam_azimuth_deg: f64,
    /// One-way half-power elevation beamwidth of the fan beam's main lobe, degrees. Default 3.
    pub beam_elevation_deg: f64,
    /// Elevation of the beam axis above the radar's horizontal plane, degrees. Default 0.
    pub beam_tilt_deg: f64,
    /// One-way elevation sidelobe level, dB. Default −15.
    pub elevation_sidelobe_db: f64,
    /// Two-way azimuth sidelobe level of strong returns, dB. Default −28.
    pub azimuth_sidelobe_db: f64,
    /// Sub-rays per azimuth across the beam. Default 9.
    pub azimuth_samples: usize,
    /// Doppler range-shift factor β. Default 0.05024.
    pub doppler_beta: f64,
    /// Calibrated range offset, m: bin j holds range j·res + offset. Default −0.31.
    pub range_offset_m: f64,
    /// Noise floor (linear power). Default 1e-10.
    pub noise_floor: f64,
    /// Power mapped to byte 0 and 255, dB. Defaults −115 and −50.
    pub db_min: f64,
    pub db_max: f64,
    /// Add the ground-mirror multipath ghost. Default true.
    pub multipath: bool,
    /// Power reflectance of the ground for the mirror path. Default 0.3.
    pub ground_reflectance: f64,
    /// Multiply by Exp(1) speckle. Default true.
    pub speckle: bool,
}

impl Default for RadarConfig {
    fn default() -> Self {
        RadarConfig {
            bins: 3000,
            resolution_m: 0.04381,
            azimuths: 400,
            rotation_hz: 4.0,
            beam_azimuth_deg: 1.8,
            beam_elevation_deg: 3.0,
            beam_tilt_deg: 0.0,
            elevation_sidelobe_db: -15.0,
            azimuth_sidelobe_db: -28.0,
            azimuth_samples: 9,
            doppler_beta: 0.05024,
            range_offset_m: -0.31,
            noise_floor: 1e-10,
            db_min: -115.0,
            db_max: -50.0,
            multipath: true,
            ground_reflectance: 0.3,
            speckle: true,
        }
    }
}

/// Elevation strata (degrees about the beam axis): fine in the main lobe, coarse in the sidelobes.
const ELEVATION_STRATA: [(f64, f64); 22] = [
    (-16.0, -12.0),
    (-12.0, -9.0),
    (-9.0, -7.0),
    (-7.0, -5.5),
    (-5.5, -4.25),
    (-4.25, -3.0),
    (-3.0, -2.5),
    (-2.5, -2.0),
    (-2.0, -1.5),
    (-1.5, -1.0),
    (-1.0, -0.5),
    (-0.5, 0.0),
    (0.0, 0.5),
    (0.5, 1.0),
    (1.0, 1.5),
    (1.5, 2.0),
    (2.0, 2.5),
    (2.5, 3.0),
    (3.0, 4.5),
    (4.5, 6.5),
    (6.5, 9.0),
    (9.0, 12.0),
];

impl RadarConfig {
    /// One-way elevation power pattern at `e` degrees off the beam axis.
    pub fn elevation_gain(&self, e: f64) -> f64 {
        let main = (-4.0 * std::f64::consts::LN_2 * (e / self.beam_elevation_deg).powi(2)).exp();
        let side = 10f64.powf(self.elevation_sidelobe_db / 10.0) / (1.0 + (e / 6.0).powi(2));
        main.max(side)
    }

    /// One-way azimuth power pattern at `a` degrees off the beam axis.
    pub fn azimuth_gain(&self, a: f64) -> f64 {
        (-4.0 * std::f64::consts::LN_2 * (a / self.beam_azimuth_deg).powi(2)).exp()
    }

    pub fn azimuth_period_us(&self) -> i64 {
        (1e6 / (self.rotation_hz * self.azimuths as f64)).round() as i64
    }

    pub fn scan_period_us(&self) -> i64 {
        self.azimuth_period_us() * self.azimuths as i64
    }

    fn byte(&self, p: f64) -> u8 {
        let db = 10.0 * p.max(1e-30).log10();
        (255.0 * (db - self.db_min) / (self.db_max - self.db_min)).round().clamp(0.0, 255.0) as u8
    }
}

/// Range point-spread function of a Hann-windowed FFT: mainlobe (≈2.6 bins half-power, as the RAS6's ≈0.1 m range resolution spread over 4.4 cm bins) and far sidelobes.
fn psf(delta_bins: f64) -> f64 {
    const SIGMA: f64 = 1.1;
    let norm = SIGMA * (2.0 * std::f64::consts::PI).sqrt();
    (-delta_bins * delta_bins / (2.0 * SIGMA * SIGMA)).exp() / norm + 1e-3 / (1.0 + (delta_bins / 2.0).powi(2))
}
const PSF_HALF_WIDTH: i64 = 10;

/// One simulated scan and what produced it.
pub struct SimulatedScan {
    pub png: RadarPng,
    /// Noise- and speckle-free received power per `[azimuth][bin]` (linear), for tests and truth.
    pub clean: Vec<f32>,
    /// `clean` with the azimuth sidelobes: the power arriving at the receiver, before speckle and noise.
    pub total: Vec<f32>,
    /// Per-azimuth pose `T_local_radar` used.
    pub poses: Vec<DMat4>,
}

/// Everything the radar needs about the platform's motion.
pub trait RadarMotion: Sync {
    /// `T_local_radar` at `t_us`.
    fn pose(&self, t_us: i64) -> DMat4;
    /// Radar velocity in the radar frame at `t_us`, m/s.
    fn velocity(&self, t_us: i64) -> DVec3;
}

/// A radar at one pose with a constant velocity (velocity only enters the Doppler shift): for tests and
/// controlled experiments.
#[derive(Clone, Copy, Debug)]
pub struct FixedMotion {
    /// `T_local_radar`.
    pub pose: DMat4,
    /// Radar velocity in the radar frame, m/s.
    pub velocity: DVec3,
}

impl RadarMotion for FixedMotion {
    fn pose(&self, _: i64) -> DMat4 {
        self.pose
    }
    fn velocity(&self, _: i64) -> DVec3 {
        self.velocity
    }
}

/// Simulates one revolution starting at `t_start_us`. `scan_index` and `seed` pick the random streams.
pub fn simulate_scan(
    cfg: &RadarConfig,
    scenes: &[&Scene],
    motion: &dyn RadarMotion,
    t_start_us: i64,
    scan_index: u64,
    seed: u64,
) -> SimulatedScan {
    let n = cfg.azimuths;
    let bins = cfg.bins;
    let dt = cfg.azimuth_period_us();
    let timestamps: Vec<i64> = (0..n as i64).map(|i| t_start_us + i * dt).collect();
    let step = ENCODER_SIZE as usize / n;
    let encoders: Vec<u16> = (0..n).map(|i| ((i * step) % ENCODER_SIZE as usize) as u16).collect();
    // The chirp parity alternates per row and swaps between scans, as DRO's checkChirp expects.
    let chirp: Vec<u8> = (0..n).map(|i| if (i as u64 + scan_index).is_multiple_of(2) { 255 } else { 0 }).collect();
    let poses: Vec<DMat4> = timestamps.iter().map(|&t| motion.pose(t)).collect();

    let mut clean = vec![0f64; n * bins];
    clean.par_chunks_mut(bins).enumerate().for_each(|(i, row)| {
        let mut rng = Rng::derive(seed, scan_index, i as u64);
        let azimuth = encoders[i] as f64 / ENCODER_SIZE as f64 * std::f64::consts::TAU;
        let c_sign = if chirp[i] == 255 { 1.0 } else { -1.0 };
        let pose = &poses[i];
        let origin = crate::se3::translation(pose);
        let c_local_radar = crate::se3::rotation(pose);
        let v_radar = motion.velocity(timestamps[i]);
        let v_local = c_local_radar * v_radar;
        let half_az = 1.35 * cfg.beam_azimuth_deg;
        let na = cfg.azimuth_samples.max(1);
        let max_range = bins as f64 * cfg.resolution_m + 2.0;
        let deposit = |row: &mut [f64], range: f64, power: f64| {
            let b = (range - cfg.range_offset_m) / cfg.resolution_m;
            let centre = b.round() as i64;
            for j in (centre - PSF_HALF_WIDTH).max(0)..=(centre + PSF_HALF_WIDTH).min(bins as i64 - 1) {
                row[j as usize] += power * psf(j as f64 - b);
            }
        };
        for ka in 0..na {
            let a_lo = -half_az + 2.0 * half_az * ka as f64 / na as f64;
            let a_w = 2.0 * half_az / na as f64;
            for &(e_lo, e_hi) in &ELEVATION_STRATA {
                let da = a_lo + a_w * rng.uniform();
                let de = e_lo + (e_hi - e_lo) * rng.uniform();
                let elevation = (de + cfg.beam_tilt_deg).to_radians();
                let d_omega = a_w.to_radians() * (e_hi - e_lo).to_radians() * elevation.cos();
                let weight = (cfg.azimuth_gain(da) * cfg.elevation_gain(de)).powi(2) * d_omega;
                // Beam direction in the radar frame (z down: positive elevation is −z).
                let a = azimuth + da.to_radians();
                let d_radar = DMat3::from_rotation_z(a) * DVec3::new(elevation.cos(), 0.0, -elevation.sin());
                let d = c_local_radar * d_radar;
                let Some(hit) = hit_all(scenes, origin, d, 0.3, max_range) else { continue };
                let cos_i = hit.normal.dot(d).abs();
                let power = weight * hit.material.radar_backscatter(cos_i) / (hit.t * hit.t);
                // Doppler: the radial velocity of the radar relative to the surface.
                let radial = (v_local - hit.velocity).dot(d);
                let depth = hit.material.volume_depth_m * rng.exp1();
                let r_meas = hit.t + depth - c_sign * cfg.doppler_beta * radial;
                deposit(row, r_meas, power);
                if cfg.multipath && hit.material.is_ground && weight > 1e-9 {
                    // Radar → ground → object → radar: the ghost sits at half the total path.
                    let p = origin + d * hit.t;
                    let n = if hit.normal.z >= 0.0 { hit.normal } else { -hit.normal };
                    let refl = d - n * (2.0 * d.dot(n));
                    if let Some(h2) = hit_all(scenes, p + n * 0.02, refl, 0.05, 80.0)
                        && !h2.material.is_ground
                    {
                        let q = p + refl * h2.t;
                        let back = (q - origin).length();
                        let path = hit.t + h2.t + back;
                        let ghost =
                            weight * cfg.ground_reflectance * h2.material.radar_backscatter(h2.normal.dot(refl).abs())
                                / (0.25 * path * path);
                        deposit(row, 0.5 * path - c_sign * cfg.doppler_beta * radial, ghost);
                    }
                }
            }
        }
    });

    // Azimuth sidelobes: strong returns leak into neighbouring azimuths beyond the sampled main beam.
    let peak = clean.iter().cloned().fold(0.0, f64::max);
    let threshold = peak * 1e-4;
    let sidelobe = 10f64.powf(cfg.azimuth_sidelobe_db / 10.0);
    let mut total = clean.clone();
    let strong: Vec<(usize, usize, f64)> = clean
        .par_chunks(bins)
        .enumerate()
        .flat_map_iter(|(i, row)| row.iter().enumerate().filter(|(_, p)| **p > threshold).map(move |(j, p)| (i, j, *p)))
        .collect();
    for (i, j, p) in strong {
        for k in 3..=15i64 {
            let s = sidelobe / (1.0 + (k as f64 / 4.0).powi(2));
            for sgn in [-1i64, 1] {
                let r = (i as i64 + sgn * k).rem_euclid(n as i64) as usize;
                total[r * bins + j] += p * s;
            }
        }
    }

    let power = receive(cfg, &total, bins, seed, scan_index);
    SimulatedScan {
        png: RadarPng { timestamps_us: timestamps, encoders, chirp, power, bins },
        clean: clean.into_iter().map(|p| p as f32).collect(),
        total: total.into_iter().map(|p| p as f32).collect(),
        poses,
    }
}

/// What the receiver records of the power arriving at it (`[azimuth][bin]`, linear): speckle, the noise floor
/// and quantization, per row with its own stream of (`seed`, `scan_index`).
pub fn receive(cfg: &RadarConfig, total: &[f64], bins: usize, seed: u64, scan_index: u64) -> Vec<u8> {
    let mut power = vec![0u8; total.len()];
    power.par_chunks_mut(bins).enumerate().for_each(|(i, out)| {
        let mut rng = Rng::derive(seed ^ 0x5BEC_C1E5, scan_index, i as u64);
        for (j, o) in out.iter_mut().enumerate() {
            let floor = cfg.noise_floor * (1.0 + 25.0 * (-(j as f64) / 40.0).exp());
            let p = total[i * bins + j];
            let p = if cfg.speckle { p * rng.exp1() + floor * rng.exp1() } else { p + floor };
            *o = cfg.byte(p);
        }
    });
    power
}
