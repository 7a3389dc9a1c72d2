//! SE(2) radar odometry from the scans alone, after DRO (Lisus et al.): each sweep's constant body velocity is
//! found by direct registration of its filtered, Doppler-corrected and motion-compensated pixels against a dense
//! local map built from the sweeps before it. With a gyro the yaw comes from the gyro (bias estimated while
//! standing still) and only the velocity is registered.
//!
//! Per sweep, top to bottom ([`Estimator::push`]):
//! 1. prepare the scan ([`scan`]): per-azimuth times and chirp signs, DRO's row filter;
//! 2. predict its start pose from the previous sweep's velocity;
//! 3. register its velocity against the map ([`register`]); at a moving start, search the speed first;
//! 4. guards: an implausible yaw rate is re-solved with the previous one, an implausible acceleration falls back
//!    to the constant-velocity prediction; a sweep slower than the standstill speed holds still;
//! 5. blend the undistorted sweep into the map ([`local_map`]);
//! 6. report the pose at the frame's stamp (its reference azimuth).
//!
//! The estimator reads nothing but the radar, the gyro and the calibration: never ground truth.

pub mod gyro;
pub mod local_map;
pub mod motion;
pub mod output;
pub mod register;
pub mod scan;

pub use gyro::Gyro;
pub use output::{OdometryRun, cached, load_or_compute};

use crate::dataset::odometry::{Odometry, OdometryRecord};
use crate::dataset::radar_png::resolution_for_stamp;
use crate::dataset::{DatasetError, Sequence};
use crate::progress::Progress;
use glam::DVec2;
use local_map::LocalMap;
use motion::{Pose2, State};
use register::Sweep;
use scan::PreparedScan;
use serde::{Deserialize, Serialize};

/// Every setting of the odometry, with its default. `Default` is the configuration the docs measure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryConfig {
    /// Range window of the pixels registered and of the map, m. Defaults 4 and 120 (DRO's old-Boreas window).
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Subtract the scan's mean power per range bin before the row filter. Default true.
    pub subtract_range_profile: bool,
    /// Row filter: subtract mean + `noise_z`·std of the row. Default 2.
    pub noise_z: f64,
    /// Row filter: Gaussian blur along range, σ in bins. Default 3.
    pub blur_sigma_bins: f64,
    /// Register every n-th bin of the filtered rows (the blur makes neighbours redundant). Default 2.
    pub range_stride: usize,
    /// Filtered pixels at or below this are not registered. Default 0.02.
    pub min_pixel: f32,
    /// Map cell, m. Default 0.2.
    pub map_cell_m: f64,
    /// Weight of a new sweep in the map, `M ← (1−α)M + αS`. Default 0.1 (DRO).
    pub map_alpha: f32,
    /// Levenberg–Marquardt passes per sweep at most. Default 20.
    pub max_iterations: usize,
    /// Guard: the largest plausible change of speed, m/s². Default 10 (DRO).
    pub max_acceleration: f64,
    /// Guard: the largest plausible yaw rate, rad/s, at and below `slow_speed` and at and above `fast_speed`
    /// (linear between). Defaults 1.0 at 10 m/s and 0.15 at 20 m/s (DRO).
    pub max_yaw_rate_slow: f64,
    pub max_yaw_rate_fast: f64,
    pub slow_speed: f64,
    pub fast_speed: f64,
    /// A sweep registered slower than this holds still (and estimates the gyro's bias), m/s. Default 0.1.
    pub standstill_speed: f64,
    /// Weight of a standstill sweep's mean rate in the gyro bias after the first. Default 0.1.
    pub gyro_bias_alpha: f64,
    /// A gyro gap longer than this within a sweep registers that sweep without the gyro, ms. Default 50.
    pub max_gyro_gap_ms: f64,
    /// Moving start: the forward speeds searched, 0 to this in `search_step` steps, m/s, then a grid 4× finer
    /// around the best. Defaults 40 and 1.
    pub search_max_speed: f64,
    pub search_step: f64,
    /// Moving start without a gyro: the yaw rates searched, ± this in `search_yaw_step` steps, rad/s.
    /// Defaults 0.4 and 0.1.
    pub search_max_yaw_rate: f64,
    pub search_yaw_step: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        OdometryConfig {
            min_range_m: 4.0,
            max_range_m: 120.0,
            subtract_range_profile: true,
            noise_z: 2.0,
            blur_sigma_bins: 3.0,
            range_stride: 2,
            min_pixel: 0.02,
            map_cell_m: 0.2,
            map_alpha: 0.1,
            max_iterations: 20,
            max_acceleration: 10.0,
            max_yaw_rate_slow: 1.0,
            max_yaw_rate_fast: 0.15,
            slow_speed: 10.0,
            fast_speed: 20.0,
            standstill_speed: 0.1,
            gyro_bias_alpha: 0.1,
            max_gyro_gap_ms: 50.0,
            search_max_speed: 40.0,
            search_step: 1.0,
            search_max_yaw_rate: 0.4,
            search_yaw_step: 0.1,
        }
    }
}

impl OdometryConfig {
    /// The yaw-rate guard at speed `v`.
    pub fn max_yaw_rate(&self, v: f64) -> f64 {
        let t = ((v - self.slow_speed) / (self.fast_speed - self.slow_speed)).clamp(0.0, 1.0);
        self.max_yaw_rate_slow + t * (self.max_yaw_rate_fast - self.max_yaw_rate_slow)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum OdometryError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{}: {problem}", path.display())]
    Input { path: std::path::PathBuf, problem: String },
    #[error("cancelled")]
    Cancelled,
}

/// What happened to one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FrameStatus {
    pub frame: usize,
    pub time_us: i64,
    pub vx: f64,
    pub vy: f64,
    pub omega: f64,
    pub iterations: usize,
    /// Registered pixels that landed on the map.
    pub on_map: usize,
    pub pixels: usize,
    /// The yaw came from the gyro.
    pub gyro: bool,
    /// The gyro bias in use, rad/s.
    pub gyro_bias: f64,
    pub standstill: bool,
    /// The yaw-rate guard fired (re-solved with the previous rate).
    pub yaw_rate_guard: bool,
    /// The acceleration guard fired.
    pub acceleration_guard: bool,
    /// The frame continues on the constant-velocity prediction.
    pub predicted: bool,
    /// Why, when the scan could not be used (unreadable file, bad azimuth stamps) or the gyro was not.
    pub problem: String,
    pub seconds: f64,
}

/// Runs sweep by sweep; [`Estimator::push`] takes the next frame.
pub struct Estimator<'a> {
    pub config: OdometryConfig,
    gyro: Option<&'a Gyro>,
    beta: f64,
    range_offset_m: f64,
    map: Option<LocalMap>,
    /// The last sweep: its first-azimuth time and pose, its state.
    last: Option<(i64, Pose2, State)>,
    /// The first sweep, kept until the speed search at the second.
    first_scan: Option<PreparedScan>,
    gyro_bias: f64,
    bias_samples: usize,
    /// The pose at frame 0's stamp: output poses are relative to it.
    origin: Option<Pose2>,
    /// The last two reference (mid-sweep) poses and their times, for [`Estimator::predict`].
    references: Vec<(i64, Pose2)>,
}

impl<'a> Estimator<'a> {
    pub fn new(config: OdometryConfig, seq: &Sequence, gyro: Option<&'a Gyro>) -> Estimator<'a> {
        Estimator {
            config,
            gyro,
            beta: seq.calib.misc.radar_doppler_beta,
            range_offset_m: seq.calib.misc.radar_offset,
            map: None,
            last: None,
            first_scan: None,
            gyro_bias: 0.0,
            bias_samples: 0,
            origin: None,
            references: Vec::new(),
        }
    }

    /// The gyro's yaw over `times` (µs) with the bias removed, if it covers them.
    fn gyro_yaw(&self, times: &[i64]) -> Option<motion::GyroYaw> {
        let g = self.gyro?;
        let gap = (self.config.max_gyro_gap_ms * 1000.0) as i64;
        g.covers(*times.first()?, *times.last()?, gap)
            .then(|| motion::integrate_yaw(times, &|t| g.rate_at(t) - self.gyro_bias))
    }

    /// The pose at `t_us` from the last sweep's start, its velocity and (when it covers) the gyro.
    fn predict(&self, t_us: i64) -> Pose2 {
        if let [(ta, a), (tb, b)] = self.references[..] {
            return self.extrapolate((ta, a), (tb, b), t_us);
        }
        let Some((t0, start, s)) = self.last else { return Pose2::default() };
        let tau = (t_us - t0) as f64 * 1e-6;
        match self.gyro_yaw(&[t0, t_us]) {
            Some(y) if s.v != DVec2::ZERO => start.compose(&motion::gyro(&s, &y, 1).0),
            _ => start.compose(&motion::constant_rate(&s, tau).0),
        }
    }

    /// The pose at `t_us` continuing the motion between the last two reference poses (the mid-sweep poses,
    /// which registration determines best), the yaw from the gyro where it covers. Predicting from a sweep's
    /// start and its registered velocity instead turns a start error `e` into `−e` at the next sweep (the
    /// velocity absorbs it), an oscillation that never decays.
    fn extrapolate(&self, (ta, a): (i64, Pose2), (tb, b): (i64, Pose2), t_us: i64) -> Pose2 {
        let Some(s) = velocity_between((ta, a), (tb, b)) else { return b };
        let tau = (t_us - tb) as f64 * 1e-6;
        match self.gyro_yaw(&[tb, t_us]) {
            Some(y) if tau > 0.0 => b.compose(&motion::gyro(&s, &y, 1).0),
            _ => b.compose(&motion::constant_rate(&s, tau).0),
        }
    }

    fn remember_reference(&mut self, t_us: i64, pose: Pose2) {
        self.references.push((t_us, pose));
        if self.references.len() > 2 {
            self.references.remove(0);
        }
    }

    /// Registers frame `frame` (`scan` as read, or why it could not be) and returns its pose at `stamp_us`
    /// relative to frame 0's, and its status.
    pub fn push(
        &mut self,
        frame: usize,
        stamp_us: i64,
        scan: Result<&crate::dataset::RadarPng, String>,
    ) -> (OdometryRecord, FrameStatus) {
        let clock = std::time::Instant::now();
        let mut st = FrameStatus { frame, time_us: stamp_us, gyro_bias: self.gyro_bias, ..FrameStatus::default() };
        let prepared = scan
            .and_then(|png| PreparedScan::new(png, resolution_for_stamp(stamp_us), self.range_offset_m, &self.config));
        let pose = match prepared {
            Err(problem) => {
                st.problem = problem;
                st.predicted = true;
                let s = self.last.map_or(State { v: DVec2::ZERO, omega: 0.0 }, |l| l.2);
                (st.vx, st.vy, st.omega) = (s.v.x, s.v.y, s.omega);
                let pose = self.predict(stamp_us);
                self.remember_reference(stamp_us, pose);
                pose
            }
            Ok(p) => self.register(p, &mut st),
        };
        let origin = *self.origin.get_or_insert(pose);
        let rel = origin.inverse().compose(&pose);
        st.seconds = clock.elapsed().as_secs_f64();
        let rec = OdometryRecord {
            time_us: stamp_us,
            x: rel.p.x,
            y: rel.p.y,
            yaw: rel.yaw,
            vx: st.vx,
            vy: st.vy,
            omega: st.omega,
        };
        (rec, st)
    }

    fn register(&mut self, scan: PreparedScan, st: &mut FrameStatus) -> Pose2 {
        let cfg = self.config;
        let t0 = scan.times_us[0];
        st.pixels = scan.pixels.len();
        let gyro_yaw = self.gyro_yaw(&scan.times_us);
        if self.gyro.is_some() && gyro_yaw.is_none() {
            st.problem = "the gyro does not cover this sweep: its yaw is registered".into();
        }
        st.gyro = gyro_yaw.is_some();
        let first_sweep = self.map.is_none() || self.last.is_none();
        let mut corrected_start = None;
        let mut state = if first_sweep {
            State { v: DVec2::ZERO, omega: 0.0 }
        } else {
            let init = match self.first_scan.take() {
                Some(first) => self.search_speed(&first, &scan, gyro_yaw.as_ref()),
                None => self.last.map(|l| l.2).unwrap_or(State { v: DVec2::ZERO, omega: 0.0 }),
            };
            let sweep = Sweep { scan: &scan, start: self.predict(t0), gyro: gyro_yaw.as_ref(), beta: self.beta };
            let (s, start) = self.solve(&sweep, init, st);
            corrected_start = Some(start);
            s
        };
        if !first_sweep && state.v.length() < cfg.standstill_speed {
            st.standstill = true;
            state = State { v: DVec2::ZERO, omega: 0.0 };
            self.update_gyro_bias(t0, *scan.times_us.last().unwrap_or(&t0));
        }
        // Standing still, the gyro's yaw is its noise: the pose holds.
        let yaw = if st.standstill { None } else { gyro_yaw.as_ref() };
        let start = if st.standstill { self.predict(t0) } else { corrected_start.unwrap_or_else(|| self.predict(t0)) };
        let sweep = Sweep { scan: &scan, start, gyro: yaw, beta: self.beta };
        let geometry = sweep.geometry(&state);
        let last_tau = *scan.tau_s.last().unwrap_or(&0.0);
        st.omega = match yaw {
            Some(y) if last_tau > 0.0 => y.theta[y.theta.len() - 1] / last_tau,
            Some(_) => 0.0,
            None => state.omega,
        };
        (st.vx, st.vy) = (state.v.x, state.v.y);
        let centre = geometry.pose[scan.reference_row].p;
        if first_sweep || !(st.standstill || st.predicted) {
            let map = self.map.get_or_insert_with(|| LocalMap::new(cfg.map_cell_m, cfg.max_range_m, 20.0, centre));
            map.recentre(centre);
            map.update(&scan, &geometry.pose, &geometry.doppler_m, cfg.map_alpha);
        }
        let pose = geometry.pose[scan.reference_row];
        self.last = Some((t0, sweep.start, state));
        self.remember_reference(scan.times_us[scan.reference_row], pose);
        if first_sweep {
            self.first_scan = Some(scan);
        }
        pose
    }

    /// Registers `sweep` and applies the guards; its velocity and corrected start pose. The sweep is first
    /// registered rigidly (its start pose corrected, the motion within it held at `init`); the velocity is then
    /// the motion from the last reference pose to this sweep's, and a second registration deskews with it.
    fn solve(&self, sweep: &Sweep, init: State, st: &mut FrameStatus) -> (State, Pose2) {
        let cfg = &self.config;
        let Some(map) = self.map.as_ref() else { return (init, sweep.start) };
        let rigid = [false, false, false, true, true, sweep.gyro.is_none()];
        let first = register::register(sweep, map, init, rigid, cfg.max_iterations);
        let reference = sweep.scan.reference_row;
        let mid = Sweep { start: first.start, ..*sweep }.geometry(&init).pose[reference];
        let t_mid = sweep.scan.times_us[reference];
        let mut v = self.references.last().and_then(|&a| velocity_between(a, (t_mid, mid))).unwrap_or(init);
        if sweep.gyro.is_none() && v.omega.abs() > cfg.max_yaw_rate(v.v.length()) {
            st.yaw_rate_guard = true;
            v.omega = init.omega;
        }
        let dt = self.references.last().map_or(0.25, |&(t, _)| (t_mid - t) as f64 * 1e-6);
        if !(v.v.is_finite() && v.omega.is_finite())
            || (v.v.length() - init.v.length()).abs() > cfg.max_acceleration * dt.max(0.05)
        {
            st.acceleration_guard = true;
            v = init;
        }
        let second = register::register(&Sweep { start: first.start, ..*sweep }, map, v, rigid, cfg.max_iterations);
        st.iterations = first.iterations + second.iterations;
        st.on_map = second.on_map;
        if !(second.start.p.is_finite() && second.start.yaw.is_finite()) {
            st.predicted = true;
            return (init, sweep.start);
        }
        (v, second.start)
    }

    /// A standstill sweep's mean gyro rate is the bias: the first sets it, later ones blend in.
    fn update_gyro_bias(&mut self, a: i64, b: i64) {
        let Some(m) = self.gyro.and_then(|g| g.mean(a, b)) else { return };
        self.gyro_bias = if self.bias_samples == 0 {
            m
        } else {
            (1.0 - self.config.gyro_bias_alpha) * self.gyro_bias + self.config.gyro_bias_alpha * m
        };
        self.bias_samples += 1;
    }

    /// Moving start: the forward speed at which the first two sweeps agree best, each undistorted at that
    /// speed (the map of the first is rebuilt at the winner).
    fn search_speed(&mut self, first: &PreparedScan, second: &PreparedScan, yaw: Option<&motion::GyroYaw>) -> State {
        let cfg = self.config;
        let t_first = first.times_us[0];
        let t_second = second.times_us[0];
        let first_yaw = self.gyro_yaw(&first.times_us);
        let build = |s: &State, cell: f64| {
            let sweep = Sweep { scan: first, start: Pose2::default(), gyro: first_yaw.as_ref(), beta: self.beta };
            let g = sweep.geometry(s);
            let mut m = LocalMap::new(cell, cfg.max_range_m, 20.0, g.pose[first.reference_row].p);
            m.update(first, &g.pose, &g.doppler_m, 1.0);
            m
        };
        let start_of = |s: &State| {
            let tau = (t_second - t_first) as f64 * 1e-6;
            match self.gyro_yaw(&[t_first, t_second]) {
                Some(y) => motion::gyro(s, &y, 1).0,
                None => motion::constant_rate(s, tau).0,
            }
        };
        let score = |s: &State| {
            let map = build(s, 2.5 * cfg.map_cell_m);
            let sweep = Sweep { scan: second, start: start_of(s), gyro: yaw, beta: self.beta };
            register::score(&sweep, &map, s)
        };
        // A coarse grid of forward speed and (without a gyro) yaw rate, then a finer one around its best.
        let yaw_rates = |centre: f64, step: f64, n: i64| -> Vec<f64> {
            if yaw.is_some() { vec![0.0] } else { (-n..=n).map(|k| centre + k as f64 * step).collect() }
        };
        let mut best = (f64::MIN, State { v: DVec2::ZERO, omega: 0.0 });
        // With alternating chirps the Doppler separation gives the velocity: only the yaw rate is searched.
        let doppler = scan::doppler_velocity(first, self.beta, cfg.search_max_speed);
        let steps = (cfg.search_max_speed / cfg.search_step).round() as i64;
        let coarse: Vec<f64> = match doppler {
            Some(v) => vec![v.x],
            None => (0..=steps).map(|k| k as f64 * cfg.search_step).collect(),
        };
        for vx in coarse {
            for &w in &yaw_rates(0.0, cfg.search_yaw_step, (cfg.search_max_yaw_rate / cfg.search_yaw_step) as i64) {
                let s = State { v: doppler.unwrap_or(DVec2::new(vx, 0.0)), omega: w };
                let v = score(&s);
                if v > best.0 {
                    best = (v, s);
                }
            }
        }
        let centre = best.1;
        let speeds = if doppler.is_some() { 0..=0 } else { -4..=4 };
        for k in speeds {
            let vx = centre.v.x + k as f64 * cfg.search_step / 4.0;
            for &w in &yaw_rates(centre.omega, cfg.search_yaw_step / 4.0, 4) {
                let v = if doppler.is_some() { centre.v } else { DVec2::new(vx.max(0.0), 0.0) };
                let s = State { v, omega: w };
                let v = score(&s);
                if v > best.0 {
                    best = (v, s);
                }
            }
        }
        let s = best.1;
        self.map = Some(build(&s, cfg.map_cell_m));
        self.last = Some((t_first, Pose2::default(), s));
        // The first sweep's reference pose, and with it the output's origin, at the speed found.
        let sweep = Sweep { scan: first, start: Pose2::default(), gyro: first_yaw.as_ref(), beta: self.beta };
        let reference = sweep.geometry(&s).pose[first.reference_row];
        self.references = vec![(first.times_us[first.reference_row], reference)];
        self.origin = Some(reference);
        s
    }
}

/// The constant body velocity and yaw rate that move pose `a` to pose `b` (stamped µs) along an arc.
fn velocity_between((ta, a): (i64, Pose2), (tb, b): (i64, Pose2)) -> Option<State> {
    let dt = (tb - ta) as f64 * 1e-6;
    if dt <= 0.0 {
        return None;
    }
    let delta = a.inverse().compose(&b);
    let half = 0.5 * delta.yaw;
    let sinc = if half.abs() < 1e-6 { 1.0 } else { half.sin() / half };
    let v = glam::DMat2::from_angle(-half) * delta.p / (dt * sinc);
    Some(State { v, omega: delta.yaw / dt })
}

/// The radar odometry of every frame of `seq`.
pub fn estimate(
    seq: &Sequence,
    config: &OdometryConfig,
    gyro: Option<&Gyro>,
    progress: &dyn Progress,
) -> Result<(Odometry, Vec<FrameStatus>), OdometryError> {
    if seq.radar.is_empty() {
        return Err(OdometryError::Input { path: seq.root.join("radar"), problem: "no radar scans".into() });
    }
    let mut est = Estimator::new(*config, seq, gyro);
    let mut rows = Vec::with_capacity(seq.radar.len());
    let mut status = Vec::with_capacity(seq.radar.len());
    let total = seq.radar.len() as u64;
    for (k, f) in seq.radar.iter().enumerate() {
        if progress.cancelled() {
            return Err(OdometryError::Cancelled);
        }
        let png = seq.radar_scan(k).map_err(|e| e.to_string());
        let (rec, st) = est.push(k, f.timestamp_us, png.as_ref().map_err(Clone::clone));
        rows.push(rec);
        status.push(st);
        progress.update("radar odometry", k as u64 + 1, total);
    }
    Ok((Odometry { rows }, status))
}
