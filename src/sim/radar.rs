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
    /// How the beam's solid angle is integrated. Default [`BeamQuadrature::Jittered`] (also what a `sim.json`
    /// without the field means).
    pub beam_quadrature: BeamQuadrature,
}

/// How [`simulate_scan`] integrates the beam pattern over the scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeamQuadrature {
    /// One jittered sub-ray per cell of 9 azimuth columns × 22 elevation strata, each deposited at its hit's
    /// range. A 0.5° stratum of ground at grazing incidence spans tens of metres of range, so the ground return
    /// is a few dozen bumps that move with every draw: Monte-Carlo noise on top of the speckle, which no
    /// forward model can predict and which moves J_radar out of plane more than the pose does (issue 6).
    #[default]
    Jittered,
    /// Per jittered azimuth column, a deterministic elevation grid (0.25° across ±4.5°, the coarse strata
    /// beyond), refined by bisection down to 1/32° where neighbouring samples are not on one surface
    /// (occlusion edges, misses). Between two samples on one surface the cell's power is spread evenly over
    /// the range between their hits: continuous ground clutter, as a real radar sees it, with speckle the
    /// only noise. Volume scattering shifts by its mean depth. About twice the rays of `Jittered`.
    RangeSpread,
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
            beam_quadrature: BeamQuadrature::Jittered,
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

    let azimuth_integral = azimuth_gain_integral(cfg);
    let mut clean = vec![0f64; n * bins];
    clean.par_chunks_mut(bins).enumerate().for_each(|(i, row)| {
        let mut rng = Rng::derive(seed, scan_index, i as u64);
        let pose = &poses[i];
        let c_local_radar = crate::se3::rotation(pose);
        let beam = Beam {
            cfg,
            scenes,
            azimuth: encoders[i] as f64 / ENCODER_SIZE as f64 * std::f64::consts::TAU,
            c_sign: if chirp[i] == 255 { 1.0 } else { -1.0 },
            origin: crate::se3::translation(pose),
            c_local_radar,
            v_local: c_local_radar * motion.velocity(timestamps[i]),
            max_range: bins as f64 * cfg.resolution_m + 2.0,
            azimuth_integral,
        };
        match cfg.beam_quadrature {
            BeamQuadrature::Jittered => beam.jittered(row, &mut rng),
            BeamQuadrature::RangeSpread => beam.range_spread(row, &mut rng),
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

/// One azimuth's beam: where it looks from and how it moves, for integrating the scene's returns into a row.
struct Beam<'a> {
    cfg: &'a RadarConfig,
    scenes: &'a [&'a Scene],
    /// Boresight azimuth, rad.
    azimuth: f64,
    /// +1 up-chirp, −1 down-chirp.
    c_sign: f64,
    origin: DVec3,
    c_local_radar: DMat3,
    /// Radar velocity in the local frame, m/s.
    v_local: DVec3,
    max_range: f64,
    /// `∫G_a² da` over the sampled ±1.35 beamwidths, degrees (`RangeSpread` scales its columns' weights to it).
    azimuth_integral: f64,
}

/// One traced direction of [`BeamQuadrature::RangeSpread`]: its elevation off the beam axis and what it hit.
#[derive(Clone, Copy)]
struct ElevationSample {
    /// Degrees about the beam axis.
    e: f64,
    hit: Option<SampleHit>,
}

#[derive(Clone, Copy)]
struct SampleHit {
    /// Distance along the ray, m.
    t: f64,
    /// Range shift of the hit's Doppler term and its material's mean volume depth: `r_meas = t + shift`.
    shift: f64,
    point: DVec3,
    normal: DVec3,
    material: &'static super::world::Material,
    /// The mirror-path ghost's measured range and power per unit `G²·dΩ`.
    ghost: Option<(f64, f64)>,
}

/// Elevation grid edges of [`BeamQuadrature::RangeSpread`], degrees about the beam axis: the coarse sidelobe
/// strata of `Jittered` outside ±4.5°, 0.25° steps inside.
fn range_spread_edges() -> Vec<f64> {
    let mut edges = vec![-16.0, -12.0, -9.0, -7.0, -5.5];
    edges.extend((0..=36).map(|k| -4.5 + 0.25 * k as f64));
    edges.extend([6.5, 9.0, 12.0]);
    edges
}

/// `∫G_a² da` (two-way azimuth gain, degrees) over the ±1.35 beamwidths both quadratures sample.
fn azimuth_gain_integral(cfg: &RadarConfig) -> f64 {
    let half_az = 1.35 * cfg.beam_azimuth_deg;
    let n = 2000;
    let step = 2.0 * half_az / n as f64;
    (0..n).map(|k| cfg.azimuth_gain(-half_az + step * (k as f64 + 0.5)).powi(2)).sum::<f64>() * step
}

/// Bisection depth of a `RangeSpread` cell whose edges are not on one surface (0.25° → 1/32°).
const REFINE_DEPTH: u32 = 3;
/// Sub-bin resolution at which `RangeSpread` accumulates power before the range point-spread function.
const OVERSAMPLE: usize = 4;

impl Beam<'_> {
    /// Returns the scene along `d` (local frame) from the radar.
    fn trace(&self, d: DVec3) -> Option<super::scene::SurfaceHit> {
        hit_all(self.scenes, self.origin, d, 0.3, self.max_range)
    }

    /// Local-frame direction at `da` degrees off boresight in azimuth and `de` about the beam axis.
    fn direction(&self, da: f64, de: f64) -> DVec3 {
        let elevation = (de + self.cfg.beam_tilt_deg).to_radians();
        // Beam direction in the radar frame (z down: positive elevation is −z).
        let a = self.azimuth + da.to_radians();
        self.c_local_radar * (DMat3::from_rotation_z(a) * DVec3::new(elevation.cos(), 0.0, -elevation.sin()))
    }

    /// The ground-mirror ghost of a ground hit at `t` along `d`: half the total path, and the object's
    /// backscatter and the path's spreading `path²/4`, whose ratio times the ground's reflectance is the ghost's
    /// power per unit weight.
    fn ghost(&self, d: DVec3, hit: &super::scene::SurfaceHit) -> Option<(f64, f64, f64)> {
        // Radar → ground → object → radar: the ghost sits at half the total path.
        let p = self.origin + d * hit.t;
        let n = if hit.normal.z >= 0.0 { hit.normal } else { -hit.normal };
        let refl = d - n * (2.0 * d.dot(n));
        let h2 = hit_all(self.scenes, p + n * 0.02, refl, 0.05, 80.0).filter(|h| !h.material.is_ground)?;
        let q = p + refl * h2.t;
        let path = hit.t + h2.t + (q - self.origin).length();
        Some((0.5 * path, h2.material.radar_backscatter(h2.normal.dot(refl).abs()), 0.25 * path * path))
    }

    /// [`BeamQuadrature::Jittered`]: one jittered sub-ray per beam cell, deposited at its hit.
    fn jittered(&self, row: &mut [f64], rng: &mut Rng) {
        let cfg = self.cfg;
        let bins = row.len();
        let half_az = 1.35 * cfg.beam_azimuth_deg;
        let na = cfg.azimuth_samples.max(1);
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
                let d = self.direction(da, de);
                let Some(hit) = self.trace(d) else { continue };
                let cos_i = hit.normal.dot(d).abs();
                let power = weight * hit.material.radar_backscatter(cos_i) / (hit.t * hit.t);
                // Doppler: the radial velocity of the radar relative to the surface.
                let radial = (self.v_local - hit.velocity).dot(d);
                let depth = hit.material.volume_depth_m * rng.exp1();
                let r_meas = hit.t + depth - self.c_sign * cfg.doppler_beta * radial;
                deposit(row, r_meas, power);
                if cfg.multipath
                    && hit.material.is_ground
                    && weight > 1e-9
                    && let Some((range, backscatter, spreading)) = self.ghost(d, &hit)
                {
                    let ghost = weight * cfg.ground_reflectance * backscatter / spreading;
                    deposit(row, range - self.c_sign * cfg.doppler_beta * radial, ghost);
                }
            }
        }
    }

    /// Traces one `RangeSpread` direction.
    fn sample(&self, da: f64, de: f64) -> ElevationSample {
        let cfg = self.cfg;
        let d = self.direction(da, de);
        let hit = self.trace(d).map(|hit| {
            let doppler = self.c_sign * cfg.doppler_beta * (self.v_local - hit.velocity).dot(d);
            SampleHit {
                t: hit.t,
                shift: hit.material.volume_depth_m - doppler,
                point: self.origin + d * hit.t,
                normal: hit.normal,
                material: hit.material,
                ghost: (cfg.multipath && hit.material.is_ground).then(|| self.ghost(d, &hit)).flatten().map(
                    |(range, backscatter, spreading)| {
                        (range - doppler, cfg.ground_reflectance * backscatter / spreading)
                    },
                ),
            }
        });
        ElevationSample { e: de, hit }
    }

    /// `G_e²·dΩ / dAz` of the elevation cell `[e0, e1]` (two-way gain at its middle; dΩ = dAz·dEl·cos el).
    fn elevation_weight(&self, e0: f64, e1: f64) -> f64 {
        let e_mid = 0.5 * (e0 + e1);
        self.cfg.elevation_gain(e_mid).powi(2)
            * (e1 - e0).to_radians()
            * (e_mid + self.cfg.beam_tilt_deg).to_radians().cos()
    }

    /// [`BeamQuadrature::RangeSpread`]: deterministic elevation samples per jittered azimuth column, each cell's
    /// power spread over the range between its edges where they lie on one surface.
    fn range_spread(&self, row: &mut [f64], rng: &mut Rng) {
        let cfg = self.cfg;
        let half_az = 1.35 * cfg.beam_azimuth_deg;
        let na = cfg.azimuth_samples.max(1);
        let a_w = 2.0 * half_az / na as f64;
        let columns: Vec<f64> = (0..na).map(|ka| -half_az + a_w * (ka as f64 + rng.uniform())).collect();
        // The columns' azimuth weights, scaled to the beam's exact azimuth integral: where the columns fall
        // moves what they see, not how much power the row gets in all.
        let raw: Vec<f64> = columns.iter().map(|&da| cfg.azimuth_gain(da).powi(2) * a_w).collect();
        let scale = self.azimuth_integral / raw.iter().sum::<f64>().max(1e-300);
        let mut acc = SpreadRow::new(row.len(), cfg);
        let edges = range_spread_edges();
        for (&da, &g) in columns.iter().zip(&raw) {
            let g_az = (g * scale).to_radians();
            let samples: Vec<ElevationSample> = edges.iter().map(|&e| self.sample(da, e)).collect();
            for pair in samples.windows(2) {
                self.cell(&mut acc, da, g_az, pair[0], pair[1], REFINE_DEPTH);
            }
        }
        acc.finish(row);
    }

    /// Deposits the elevation cell between samples `a` and `b` (a.e < b.e), bisecting where they are not on one
    /// surface.
    fn cell(&self, acc: &mut SpreadRow, da: f64, g_az: f64, a: ElevationSample, b: ElevationSample, depth: u32) {
        let weight = g_az * self.elevation_weight(a.e, b.e);
        if weight < 1e-16 {
            return;
        }
        match (a.hit, b.hit) {
            (None, None) => {}
            (Some(ha), Some(hb)) if one_surface(&ha, &hb) => {
                self.surface(acc, da, g_az, (a.e, ha), (b.e, hb));
                for h in [ha, hb] {
                    if let Some((range, gain)) = h.ghost {
                        acc.point(range, 0.5 * weight * gain);
                    }
                }
            }
            _ if depth > 0 => {
                let m = self.sample(da, 0.5 * (a.e + b.e));
                self.cell(acc, da, g_az, a, m, depth - 1);
                self.cell(acc, da, g_az, m, b, depth - 1);
            }
            _ => {
                // An edge the finest cell still straddles: each side's half at its own hit.
                for h in [a.hit, b.hit].into_iter().flatten() {
                    let d = (h.point - self.origin) / h.t;
                    let f = h.material.radar_backscatter(h.normal.dot(d).abs()) / (h.t * h.t);
                    acc.point(h.t + h.shift, 0.5 * weight * f);
                    if let Some((range, gain)) = h.ghost {
                        acc.point(range, 0.5 * weight * gain);
                    }
                }
            }
        }
    }

    /// A cell whose edges hit one surface: split into sub-cells of at most [`SUB_CELL_M`] of range each, their
    /// hits on the plane of the lower edge's hit (bent linearly to meet the upper edge's), every sub-cell's power
    /// from its own incidence, range and elevation gain, spread evenly over its range.
    fn surface(&self, acc: &mut SpreadRow, da: f64, g_az: f64, (ea, ha): (f64, SampleHit), (eb, hb): (f64, SampleHit)) {
        let n = ha.normal;
        let along = |e: f64| {
            let d = self.direction(da, e);
            let den = n.dot(d);
            let t = if den.abs() > 1e-9 { n.dot(ha.point - self.origin) / den } else { f64::NAN };
            (d, t)
        };
        let t_plane_b = along(eb).1;
        let bend = if t_plane_b.is_finite() { hb.t - t_plane_b } else { f64::NAN };
        let pieces = ((hb.t - ha.t).abs() / SUB_CELL_M).ceil().clamp(1.0, 256.0) as usize;
        let step = (eb - ea) / pieces as f64;
        let point_at = |k: usize| {
            let s = k as f64 / pieces as f64;
            let e = ea + step * k as f64;
            let (d, t) = along(e);
            // Off the plane (grazing, or behind the radar): the edges' ranges interpolated instead.
            let t = if t.is_finite() && t > 0.0 && bend.is_finite() { t + bend * s } else { ha.t + (hb.t - ha.t) * s };
            (d, t, ha.shift + (hb.shift - ha.shift) * s)
        };
        let mut lo = point_at(0);
        for k in 1..=pieces {
            let hi = point_at(k);
            let weight = g_az * self.elevation_weight(ea + step * (k - 1) as f64, ea + step * k as f64);
            // Backscatter at the sub-cell's middle direction and range, the material the edges agree on.
            let d_mid = (lo.0 + hi.0).normalize();
            let t_mid = 0.5 * (lo.1 + hi.1);
            let f = ha.material.radar_backscatter(n.dot(d_mid).abs()) / (t_mid * t_mid);
            acc.spread(lo.1 + lo.2, hi.1 + hi.2, weight * f);
            lo = hi;
        }
    }
}

/// The longest range one `RangeSpread` sub-cell spreads its power over, m: power per unit range falls as R⁻²
/// within a grazing cell, and this keeps that change inside a sub-cell below 2 % at 50 m.
const SUB_CELL_M: f64 = 0.5;

/// Whether two hits of neighbouring elevations lie on one continuous surface: the same material and each on
/// the other's tangent plane, within 0.1 m plus 2 % of their distance. Fails at occlusion edges,
/// crests with ground hidden behind them, and between an object and the ground at its foot.
fn one_surface(a: &SampleHit, b: &SampleHit) -> bool {
    let gap = b.point - a.point;
    let tol = 0.1 + 0.02 * gap.length();
    a.material == b.material && a.normal.dot(gap).abs() <= tol && b.normal.dot(gap).abs() <= tol
}

/// A row's power at `1/OVERSAMPLE`-bin resolution, before the range point-spread function: points and evenly
/// spread segments go in, one convolution with [`psf`] at the end.
struct SpreadRow {
    fine: Vec<f64>,
    /// Difference array of the segments' densities (per fine cell).
    slope: Vec<f64>,
    offset_m: f64,
    resolution_m: f64,
}

impl SpreadRow {
    fn new(bins: usize, cfg: &RadarConfig) -> SpreadRow {
        let n = bins * OVERSAMPLE;
        SpreadRow {
            fine: vec![0.0; n],
            slope: vec![0.0; n + 1],
            offset_m: cfg.range_offset_m,
            resolution_m: cfg.resolution_m,
        }
    }

    /// Fine-cell coordinate of a measured range.
    fn coord(&self, range: f64) -> f64 {
        (range - self.offset_m) / self.resolution_m * OVERSAMPLE as f64
    }

    fn point(&mut self, range: f64, power: f64) {
        let u = self.coord(range).floor();
        if u >= 0.0 && (u as usize) < self.fine.len() {
            self.fine[u as usize] += power;
        }
    }

    /// `power` spread evenly over the measured ranges between `r0` and `r1`.
    fn spread(&mut self, r0: f64, r1: f64, power: f64) {
        let (a, b) = {
            let (u0, u1) = (self.coord(r0), self.coord(r1));
            (u0.min(u1), u0.max(u1))
        };
        if b - a < 1.0 {
            return self.point(0.5 * (r0 + r1), power);
        }
        let n = self.fine.len() as f64;
        let density = power / (b - a);
        // The part inside the row only: power beyond it is out of range.
        let (a, b) = (a.max(0.0), b.min(n));
        if b <= a {
            return;
        }
        let (ua, ub) = (a.floor() as usize, b.floor() as usize);
        if ua == ub {
            self.fine[ua] += density * (b - a);
            return;
        }
        self.fine[ua] += density * (ua as f64 + 1.0 - a);
        if ub < self.fine.len() {
            self.fine[ub] += density * (b - ub as f64);
        }
        self.slope[ua + 1] += density;
        self.slope[ub] -= density;
    }

    /// Adds the accumulated power, blurred by the range point-spread function, to `row`.
    fn finish(mut self, row: &mut [f64]) {
        let mut run = 0.0;
        for (f, s) in self.fine.iter_mut().zip(&self.slope) {
            run += s;
            *f += run;
        }
        // psf taps per sub-bin phase: a fine cell's centre sits at bin (u + ½) / OVERSAMPLE.
        let taps: Vec<Vec<f64>> = (0..OVERSAMPLE)
            .map(|phase| {
                let frac = (phase as f64 + 0.5) / OVERSAMPLE as f64;
                (-PSF_HALF_WIDTH..=PSF_HALF_WIDTH).map(|k| psf(k as f64 - frac)).collect()
            })
            .collect();
        let bins = row.len() as i64;
        for (u, &p) in self.fine.iter().enumerate() {
            if p == 0.0 {
                continue;
            }
            let base = (u / OVERSAMPLE) as i64;
            for (k, t) in (-PSF_HALF_WIDTH..=PSF_HALF_WIDTH).zip(&taps[u % OVERSAMPLE]) {
                let j = base + k;
                if (0..bins).contains(&j) {
                    row[j as usize] += p * t;
                }
            }
        }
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
