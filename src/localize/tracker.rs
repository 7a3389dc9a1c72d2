//! The sequence tracker: per radar frame, the odometry prior, the active submap, the alignment (Dr-LiSA or the
//! RLT&R-style baseline), pose gating with failure recovery, and a per-frame record.
//!
//! State: `T̂_rv`, the radar pose in the active submap vertex's lidar frame v, and the vertex index.
//! 1. Prior `Ť_rv,k = T_{r_k←r_{k−1}} · T̂_rv,k−1` from the odometry; the first frame from ground truth or a pose.
//! 2. Submap: the vertex nearest the prior (‖ρ‖ + 7‖φ‖, forward search); on a switch `Ť ← Ť · T_{v←v′}`.
//! 3. Align (bounded ε around the prior), then gate: an implausible jump or a collapsed prediction is rejected
//!    and the prior kept; three rejections in a row switch to recovery (λ lowered, jumps allowed), two clean
//!    accepts switch back.

pub use super::config::{CoarseStage, GatingConfig, LocalizeConfig, Method, MotionCheck, PlanarWarpStage, Preset};
use super::cost::{EvalTimes, MeasuredScan, Prior, ScanCost};
use super::covariance::{axis_curvature, from_curvature};
use super::imfil::{ImfilOptions, minimize};
pub use super::record::{
    Coverage, FRAMES_CSV_HEADER, FrameRecord, FrameStatus, FrameTimes, MOTION_CHECK_REASON, Summary, TERRAIN_REASON,
    TrackState, frames_csv, frames_csv_row, result_rows,
};
pub(crate) use super::record::{percentile, rms};
use super::rltr::{RltrMap, align_se2};
use super::solve::{Objective, PlanarWarpSolve, same_point};
use super::terrain::{MountCalibration, TerrainFusion, TerrainPrior, fuse, vertex_mount};
use crate::dataset::radar_png::resolution_for_stamp;
use crate::dataset::{DatasetError, Odometry, Sequence};
use crate::map::{MapError, SubmapMap};
use crate::mesh::{Tracer, TriangleMesh};
use crate::model::LoadedModel;
use crate::progress::{Cancelled, Progress};
use crate::radar::{CfarConfig, PolarScan, correct_ranges, extract_points};
use crate::se3::{self, Mat6, Vec6};
use glam::DMat4;
use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("{}: {problem}", path.display())]
    Input { path: PathBuf, problem: String },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Odometry(#[from] crate::odometry::OdometryError),
    #[error("localization cancelled")]
    Cancelled(#[from] Cancelled),
}

/// How the first frame is placed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InitialPose {
    /// The ground-truth radar pose of the first frame (the reference's choice).
    GroundTruth,
    /// A given `T_world_radar` (world: the map's frame).
    Given(DMat4),
}

/// A loaded map with its ray tracers built on demand.
pub struct MapContext {
    pub map: SubmapMap,
    pub dir: PathBuf,
    /// Meshes as loaded, kept with their tracers (the 3-D scene draws the same one).
    meshes: HashMap<usize, Arc<TriangleMesh>>,
    tracers: HashMap<usize, Tracer>,
    rltr: HashMap<usize, RltrMap>,
    /// Per vertex, the teach radar's pose on its submap's ground (`T_Gr`), for the terrain prior's footprint.
    mounts: HashMap<usize, Option<DMat4>>,
    /// What the mounts were calibrated with: the footprint and the radar–lidar calibration.
    mount_key: Option<([f64; 2], DMat4)>,
}

impl MapContext {
    pub fn open(dir: &Path) -> Result<MapContext, LocalizeError> {
        let map = SubmapMap::read(dir)?;
        if map.vertices.is_empty() {
            return Err(LocalizeError::Input { path: dir.join("map.json"), problem: "the map has no vertices".into() });
        }
        Ok(MapContext {
            map,
            dir: dir.to_path_buf(),
            meshes: HashMap::new(),
            tracers: HashMap::new(),
            rltr: HashMap::new(),
            mounts: HashMap::new(),
            mount_key: None,
        })
    }

    /// Vertex `k`'s mesh (read once while its tracer is kept).
    pub fn mesh(&mut self, k: usize) -> Result<Arc<TriangleMesh>, LocalizeError> {
        if let Some(m) = self.meshes.get(&k) {
            return Ok(m.clone());
        }
        let mesh = Arc::new(self.map.load_mesh(&self.dir, k)?);
        self.meshes.insert(k, mesh.clone());
        Ok(mesh)
    }

    /// The BVH of vertex `k`'s mesh (built once).
    pub fn tracer(&mut self, k: usize) -> Result<&Tracer, LocalizeError> {
        if !self.tracers.contains_key(&k) {
            let mesh = self.mesh(k)?;
            self.tracers.insert(k, Tracer::new(&mesh));
        }
        Ok(&self.tracers[&k])
    }

    fn rltr_map(&mut self, k: usize) -> Result<&RltrMap, LocalizeError> {
        if !self.rltr.contains_key(&k) {
            let mesh = self.mesh(k)?;
            self.rltr.insert(k, RltrMap::new(&mesh));
        }
        Ok(&self.rltr[&k])
    }

    /// Keeps at most the `keep` most recent vertices' tracers around `k` (memory: ≈16 MB each).
    fn evict(&mut self, k: usize, keep: usize) {
        self.meshes.retain(|&v, _| v + keep > k && v <= k + keep);
        self.tracers.retain(|&v, _| v + keep > k && v <= k + keep);
        self.rltr.retain(|&v, _| v + keep > k && v <= k + keep);
    }

    /// The terrain pose under the prior `Ť_rv` of `vertex`, fused with it (None where the map has no ground
    /// there). The radar's mount on the ground is the mean over the teach vertices whose tracers the tracker keeps
    /// (two behind, three ahead): one vertex's would carry its moment's suspension pitch.
    pub fn terrain_fusion(
        &mut self,
        vertex: usize,
        prior_rv: &DMat4,
        t_radar_lidar: &DMat4,
        odometry_sigmas: &Vec6,
        cfg: &TerrainPrior,
    ) -> Result<Option<TerrainFusion>, LocalizeError> {
        let key = Some(([cfg.half_length_m, cfg.half_width_m], *t_radar_lidar));
        if self.mount_key != key {
            self.mounts.clear();
            self.mount_key = key;
        }
        let mut calibration = MountCalibration::default();
        let last = self.map.vertices.len() - 1;
        for v in vertex.saturating_sub(2)..=(vertex + 3).min(last) {
            if !self.mounts.contains_key(&v) {
                let mount = vertex_mount(self.tracer(v)?, t_radar_lidar, cfg);
                self.mounts.insert(v, mount);
            }
            if let Some(m) = self.mounts[&v] {
                calibration.add(m);
            }
        }
        let Some(mount) = calibration.mean() else { return Ok(None) };
        Ok(fuse(self.tracer(vertex)?, prior_rv, &mount, odometry_sigmas, cfg))
    }

    /// ‖ρ‖ + 7‖φ‖ between the lidar pose and vertex k.
    pub fn vertex_distance(&self, t_world_lidar: &DMat4, k: usize) -> f64 {
        let xi = se3::se3_log(&(se3::inverse(&self.map.vertices[k].pose()) * *t_world_lidar));
        let (rho, phi) = se3::split(&xi);
        rho.length() + 7.0 * phi.length()
    }
}

/// Aligns the frames of one repeat sequence.
pub struct Tracker<'a> {
    pub seq: &'a Sequence,
    pub odometry: Odometry,
    pub model: Option<&'a LoadedModel>,
    /// The planar warp's z, roll, pitch solve's own forward model and scan preparation (its sidecar's filter),
    /// where it is not `model` ([`Tracker::with_out_of_plane_model`]).
    pub out_of_plane_model: Option<&'a LoadedModel>,
    pub config: LocalizeConfig,
    pub cfar: CfarConfig,
    state: TrackState,
    rejections: usize,
    accepts: usize,
    /// Last frame's estimate and its vertex.
    last: Option<(usize, usize, DMat4)>,
    /// σ of the last estimate per axis (for `propagate_prior`).
    last_sigma: Option<Vec6>,
    /// Frames in a row up to the last one that the localizer placed (initialized or accepted), not dead-reckoned.
    located_run: usize,
    /// The radar's body velocity `[v; ω]` between the last two frames, both placed by the localizer: the motion
    /// check's constant-velocity step.
    velocity: Option<Vec6>,
    /// A frame whose scan [`Tracker::measured_scan`] prepares with this body velocity instead of the odometry's
    /// ([`Tracker::set_scan_velocity`]).
    scan_velocity: Option<(usize, Vec6)>,
    /// Asked to stop: the optimizer's remaining evaluations return at once and the frame is flagged.
    cancel: Option<std::sync::Arc<crate::progress::CancelFlag>>,
    /// While set, the optimizer waits before each evaluation (the viewer gives its frame jobs both cores).
    pause: Option<std::sync::Arc<crate::progress::CancelFlag>>,
}

/// What the tracker carries from one frame to the next. Restored after frame k ([`Tracker::restore`]), the
/// tracker localizes frame k+1 exactly as it would have without stopping.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackerState {
    pub mode: TrackState,
    pub rejections: usize,
    pub accepts: usize,
    /// The last frame, its vertex and its estimate `T̂_rv` (rows).
    pub last: Option<(usize, usize, [[f64; 4]; 4])>,
    pub last_sigma: Option<Vec6>,
    #[serde(default)]
    pub located_run: usize,
    /// The localizer's body velocity over the last two frames ([`super::MotionCheck`]).
    #[serde(default)]
    pub velocity: Option<Vec6>,
}

/// The sequence's radar odometry, computed from its scans (and gyro) on first use and cached
/// ([`crate::odometry::cached`]).
pub fn read_odometry(seq: &Sequence) -> Result<Odometry, LocalizeError> {
    Ok(crate::odometry::cached(seq, &crate::progress::Silent)?)
}

impl<'a> Tracker<'a> {
    /// A tracker on the sequence's computed radar odometry ([`read_odometry`]).
    pub fn new(
        seq: &'a Sequence,
        model: Option<&'a LoadedModel>,
        config: LocalizeConfig,
    ) -> Result<Tracker<'a>, LocalizeError> {
        Self::check(model, &config)?;
        Tracker::with_odometry(seq, model, config, read_odometry(seq)?)
    }

    fn check(model: Option<&LoadedModel>, config: &LocalizeConfig) -> Result<(), LocalizeError> {
        config.validate().map_err(LocalizeError::Config)?;
        if config.method == Method::Drlisa && model.is_none() {
            return Err(LocalizeError::Config("the drlisa method needs a forward model (--model)".into()));
        }
        Ok(())
    }

    /// A tracker whose prior between frames comes from `odometry` (one row per radar frame, e.g. a file of
    /// `drlisa odometry` or the simulator's synthetic odometry).
    pub fn with_odometry(
        seq: &'a Sequence,
        model: Option<&'a LoadedModel>,
        config: LocalizeConfig,
        odometry: Odometry,
    ) -> Result<Tracker<'a>, LocalizeError> {
        Self::check(model, &config)?;
        Ok(Tracker {
            seq,
            odometry,
            model,
            out_of_plane_model: None,
            config,
            cfar: CfarConfig::default(),
            state: TrackState::Tracking,
            rejections: 0,
            accepts: 0,
            last: None,
            last_sigma: None,
            located_run: 0,
            velocity: None,
            scan_velocity: None,
            cancel: None,
            pause: None,
        })
    }

    /// Solves z, roll and pitch with `model` instead of the main one: the planar warp's second stage then renders
    /// `model`'s patches and compares its predictions with the scan prepared as `model` was trained (its sidecar's
    /// filter settings, e.g. a model trained with `--no-filter` on the raw power, whose ground clutter carries
    /// what a 2-D radar says out of plane). The gating's coverage stays the main model's, from one more
    /// evaluation of it at the estimate. Needs the planar warp with an out-of-plane budget.
    pub fn with_out_of_plane_model(mut self, model: &'a LoadedModel) -> Result<Tracker<'a>, LocalizeError> {
        match self.config.planar_warp {
            Some(w) if self.config.method == Method::Drlisa && w.out_of_plane_budget > 0 => {}
            _ => {
                return Err(LocalizeError::Config(
                    "an out-of-plane model needs the drlisa method's planar warp with a z, roll, pitch budget \
                     above 0 (--planar-warp STRIDE:BUDGET)"
                        .into(),
                ));
            }
        }
        self.out_of_plane_model = Some(model);
        Ok(self)
    }

    /// Lets `flag` interrupt a frame's optimization (the viewer's cancel button, closing the window).
    pub fn set_cancel(&mut self, flag: std::sync::Arc<crate::progress::CancelFlag>) {
        self.cancel = Some(flag);
    }

    /// While `flag` is set the optimizer waits before each evaluation; the time waited is recorded as the
    /// frame's `paused_s` and left out of its `frame_s`.
    pub fn set_pause(&mut self, flag: std::sync::Arc<crate::progress::CancelFlag>) {
        self.pause = Some(flag);
    }

    fn cancelled(&self) -> bool {
        self.cancel.as_ref().is_some_and(|c| c.is_set())
    }

    /// The state to resume from after the frame just stepped.
    pub fn checkpoint(&self) -> TrackerState {
        TrackerState {
            mode: self.state,
            rejections: self.rejections,
            accepts: self.accepts,
            last: self.last.map(|(k, v, t)| (k, v, se3::to_rows4(&t))),
            last_sigma: self.last_sigma,
            located_run: self.located_run,
            velocity: self.velocity,
        }
    }

    /// Continues from a [`Tracker::checkpoint`].
    pub fn restore(&mut self, s: &TrackerState) {
        self.state = s.mode;
        self.rejections = s.rejections;
        self.accepts = s.accepts;
        self.last = s.last.map(|(k, v, t)| (k, v, se3::rows4(t)));
        self.last_sigma = s.last_sigma;
        self.located_run = s.located_run;
        self.velocity = s.velocity;
    }

    /// Continues after `history`, the records of the frames just before the next one (consecutive, oldest
    /// first), to re-run the next frame as the sequence's localization ran it: from the last estimate with its σ
    /// and state, and with the motion check's velocity and run of placed frames, which a history of
    /// [`Self::history_needed`] frames gives exactly (the gating's counts of rejections and accepts in a row are
    /// not in a record). An empty history changes nothing.
    pub fn resume_after(&mut self, maps: &MapContext, history: &[FrameRecord]) {
        let Some(last) = history.last() else { return };
        self.state = last.state;
        self.last = Some((last.frame, last.vertex, last.estimate_pose()));
        self.last_sigma = Some(estimate_sigma(last));
        self.located_run = history.iter().rev().take_while(|r| located(&r.status)).count();
        self.velocity = match history {
            [.., b, a] if self.located_run >= 2 => {
                let dt = (a.radar_us - b.radar_us) as f64 * 1e-6;
                localized_velocity(maps, (b.vertex, &b.estimate_pose()), (a.vertex, &a.estimate_pose()), dt)
            }
            _ => None,
        };
    }

    /// How many frames of history [`Self::resume_after`] needs to resume exactly.
    pub fn history_needed(config: &LocalizeConfig) -> usize {
        config.motion_check.map_or(1, |m| m.after_frames.max(2))
    }

    fn odometry_index(&self, k: usize) -> Result<usize, LocalizeError> {
        let t = self.seq.radar[k].timestamp_us;
        self.odometry.rows.binary_search_by_key(&t, |r| r.time_us).map_err(|_| LocalizeError::Input {
            path: self.seq.root.join("radar"),
            problem: format!("the radar odometry has no row for radar frame {k} ({t} µs)"),
        })
    }

    /// Ground-truth `T_radar←vertex` of frame k, when the sequence has radar poses.
    pub fn ground_truth(&self, maps: &MapContext, k: usize, vertex: usize) -> Option<DMat4> {
        let t_wr = self.seq.gt_pose(crate::dataset::Sensor::Radar, self.seq.radar[k].timestamp_us)?;
        Some(se3::inverse(&t_wr) * maps.map.vertices[vertex].pose())
    }

    /// The prior of frame `k` and its vertex, before alignment.
    pub fn prior(&self, maps: &MapContext, k: usize, init: InitialPose) -> Result<(usize, DMat4), LocalizeError> {
        if k >= self.seq.radar.len() {
            return Err(LocalizeError::Input {
                path: self.seq.root.join("radar"),
                problem: format!("no radar frame {k}: the sequence has {}", self.seq.radar.len()),
            });
        }
        let t_rl = self.seq.calib.t_radar_lidar;
        match self.last {
            Some((k_prev, v, t_rv)) => {
                let (a, b) = (self.odometry_index(k)?, self.odometry_index(k_prev)?);
                let prior = self.odometry.delta(a, b) * t_rv;
                let t_wl = maps.map.vertices[v].pose() * se3::inverse(&prior) * t_rl;
                let v2 = maps.map.nearest_vertex(&t_wl, v);
                Ok((v2, prior * maps.map.relative(v, v2)))
            }
            None => {
                let t_wr = match init {
                    InitialPose::Given(t) => t,
                    InitialPose::GroundTruth => {
                        let t = self.seq.radar[k].timestamp_us;
                        self.seq.gt_pose(crate::dataset::Sensor::Radar, t).ok_or_else(|| LocalizeError::Input {
                            path: self.seq.root.join("applanix/radar_poses.csv"),
                            problem: format!("no ground-truth pose at the first frame ({t} µs) to initialize from"),
                        })?
                    }
                };
                // The forward search of later frames may stop early: the first frame scans the whole map.
                let t_wl = t_wr * t_rl;
                let v = (0..maps.map.vertices.len())
                    .min_by(|&a, &b| maps.vertex_distance(&t_wl, a).total_cmp(&maps.vertex_distance(&t_wl, b)))
                    .unwrap_or(0);
                Ok((v, se3::inverse(&t_wr) * maps.map.vertices[v].pose()))
            }
        }
    }

    /// Reads and prepares frame k's scan (range offset, Doppler from the odometry velocity, filter, ΔTᵢ).
    pub fn measured_scan(&self, k: usize) -> Result<(PolarScan, MeasuredScan), LocalizeError> {
        self.measured_scan_moving(k, &self.scan_velocity(k)?)
    }

    /// The body velocity [`Self::measured_scan`] prepares frame k's scan with: the odometry's, or the record's
    /// ([`Self::set_scan_velocity`]).
    pub fn scan_velocity(&self, k: usize) -> Result<Vec6, LocalizeError> {
        match self.scan_velocity {
            Some((f, v)) if f == k => Ok(v),
            _ => self.odometry_velocity(k),
        }
    }

    /// Prepares frame k's scan with the body velocity v instead of the odometry's (`Some((k, v))`): as its
    /// localization did where the motion check replaced the odometry's ([`FrameRecord::velocity`]).
    pub fn set_scan_velocity(&mut self, frame_velocity: Option<(usize, Vec6)>) {
        self.scan_velocity = frame_velocity;
    }

    /// [`Self::measured_scan`] with the body velocity `[v; ω]` given (the one a frame's record names, where the
    /// motion check aligned it on the localizer's own velocity).
    pub fn measured_scan_moving(&self, k: usize, velocity: &Vec6) -> Result<(PolarScan, MeasuredScan), LocalizeError> {
        let png = self.seq.radar_scan(k)?;
        Ok(self.prepare_scan_moving(k, &png, velocity))
    }

    /// The odometry's body velocity `[v; ω]` at frame k.
    pub fn odometry_velocity(&self, k: usize) -> Result<Vec6, LocalizeError> {
        Ok(self.odometry.rows[self.odometry_index(k)?].body_velocity())
    }

    /// Frame `k`'s scan from `png` instead of its file (an oracle's rendering), prepared as the file's would be.
    pub fn prepare_scan(
        &self,
        k: usize,
        png: &crate::dataset::RadarPng,
    ) -> Result<(PolarScan, MeasuredScan), LocalizeError> {
        Ok(self.prepare_scan_moving(k, png, &self.scan_velocity(k)?))
    }

    /// [`Self::prepare_scan`] with the body velocity given.
    fn prepare_scan_moving(
        &self,
        k: usize,
        png: &crate::dataset::RadarPng,
        velocity: &Vec6,
    ) -> (PolarScan, MeasuredScan) {
        let polar = PolarScan::from_png(png, resolution_for_stamp(self.seq.radar[k].timestamp_us));
        let scan = self.prepare_polar(&polar, &self.filter(), velocity);
        (polar, scan)
    }

    /// The measured scans' filter: the configuration's, on the model's normalization and range grid, else the
    /// model's own.
    fn filter(&self) -> crate::radar::FilterConfig {
        let base = match self.model {
            Some(m) => m.sidecar.filter,
            None => crate::radar::FilterConfig::default(),
        };
        match self.config.filter {
            Some(f) => {
                crate::radar::FilterConfig { normalization: base.normalization, output_bins: base.output_bins, ..f }
            }
            None => base,
        }
    }

    /// A polar scan corrected and filtered with `filter`, Doppler and ΔTᵢ from the body velocity `velocity` (and
    /// the odometry's yaw acceleration, with [`LocalizeConfig::yaw_acceleration`]).
    fn prepare_polar(&self, polar: &PolarScan, filter: &crate::radar::FilterConfig, velocity: &Vec6) -> MeasuredScan {
        let misc = &self.seq.calib.misc;
        let yaw_acceleration = if self.config.yaw_acceleration { self.yaw_acceleration(polar) } else { 0.0 };
        MeasuredScan::prepare(polar, misc.radar_offset, misc.radar_doppler_beta, velocity, yaw_acceleration, filter)
    }

    /// The yaw rate's change through a scan, rad/s²: the central difference of the odometry's yaw rates at the
    /// frames before and after it (0 at the sequence's ends, or for a scan the odometry has no row for).
    fn yaw_acceleration(&self, polar: &PolarScan) -> f64 {
        let rows = &self.odometry.rows;
        match rows.binary_search_by_key(&polar.reference_time_us(), |r| r.time_us) {
            Ok(i) if i > 0 && i + 1 < rows.len() => {
                let dt = (rows[i + 1].time_us - rows[i - 1].time_us) as f64 * 1e-6;
                if dt > 0.0 { (rows[i + 1].omega - rows[i - 1].omega) / dt } else { 0.0 }
            }
            _ => 0.0,
        }
    }

    /// The prior a frame is aligned with: the odometry's pose and the configured σ, the σ grown from the last
    /// estimate's (`propagate_prior`), the terrain fused into z, roll, pitch (`terrain`); with the terrain's reason.
    fn frame_prior(
        &self,
        maps: &mut MapContext,
        vertex: usize,
        odometry_prior: &DMat4,
        first: bool,
    ) -> Result<(DMat4, Prior, Option<String>), LocalizeError> {
        let mut frame_prior = self.config.prior;
        if self.config.propagate_prior
            && !first
            && let Some(last) = self.last_sigma
        {
            let odo = frame_prior.sigmas();
            let (_, hi) = self.config.bounds();
            let grown: Vec6 = std::array::from_fn(|j| (last[j].powi(2) + odo[j].powi(2)).sqrt().min(hi[j] / 2.0));
            frame_prior.sigma_m = [grown[0], grown[1], grown[2]];
            frame_prior.sigma_deg = [grown[3].to_degrees(), grown[4].to_degrees(), grown[5].to_degrees()];
        }
        let Some(t) = self.config.terrain.filter(|_| !first) else {
            return Ok((*odometry_prior, frame_prior, None));
        };
        let t_rl = self.seq.calib.t_radar_lidar;
        Ok(match maps.terrain_fusion(vertex, odometry_prior, &t_rl, &frame_prior.sigmas(), &t)? {
            Some(f) => {
                frame_prior.sigma_m[2] = f.sigmas[0];
                frame_prior.sigma_deg[0] = f.sigmas[1].to_degrees();
                frame_prior.sigma_deg[1] = f.sigmas[2].to_degrees();
                let o = f.terrain_offset;
                let reason = format!(
                    "{TERRAIN_REASON} {:+.3} m, roll {:+.3}°, pitch {:+.3}° from the odometry prior",
                    o[0],
                    o[1].to_degrees(),
                    o[2].to_degrees()
                );
                (f.prior, frame_prior, Some(reason))
            }
            None => {
                (*odometry_prior, frame_prior, Some("terrain: no ground under the prior, odometry prior kept".into()))
            }
        })
    }

    /// Localizes frame `k` (frames must come in increasing order; the first one is initialized).
    pub fn step(&mut self, maps: &mut MapContext, k: usize, init: InitialPose) -> Result<FrameRecord, LocalizeError> {
        let t0 = Instant::now();
        let first = self.last.is_none();
        let (vertex, odometry_prior) = self.prior(maps, k, init)?;
        maps.evict(vertex, 3);
        let mut velocity = self.odometry_velocity(k)?;
        let mut prior = odometry_prior;
        let step = self.constant_velocity_step(maps, k, vertex, &odometry_prior, &velocity);
        if let Some(s) = &step {
            (prior, velocity) = (s.prior, s.velocity);
        }
        let mut rec = self.localize_from(maps, k, vertex, &prior, &velocity, first)?;
        if let Some(s) = step {
            rec.velocity = Some(s.velocity);
            rec.reasons.push(format!(
                "{MOTION_CHECK_REASON} the odometry's step is {:.2} m from the constant-velocity one, which is used",
                s.gap_m
            ));
        }
        let prior = rec.prior_pose();
        if let Some(gt) = self.ground_truth(maps, k, vertex) {
            rec.prior_error = Some(pose_error(&prior, &gt));
            rec.error = Some(pose_error(&rec.estimate_pose(), &gt));
        }
        rec.state = self.state;
        let now_located = located(&rec.status);
        self.velocity = match self.last {
            Some((k_prev, v_prev, t_prev)) if now_located && self.located_run > 0 => {
                let dt = (rec.radar_us - self.seq.radar[k_prev].timestamp_us) as f64 * 1e-6;
                localized_velocity(maps, (v_prev, &t_prev), (vertex, &rec.estimate_pose()), dt)
            }
            _ => None,
        };
        self.located_run = if now_located { self.located_run + 1 } else { 0 };
        self.last = Some((k, vertex, rec.estimate_pose()));
        self.last_sigma = Some(estimate_sigma(&rec));
        rec.times.frame_s = (t0.elapsed().as_secs_f64() - rec.times.paused_s).max(0.0);
        let e = &rec.times.eval;
        rec.times.optimizer_s =
            (rec.times.frame_s - rec.times.preprocess_s - e.render_s - e.inference_s - e.residual_s).max(0.0);
        Ok(rec)
    }

    /// The motion check's alternative for frame `k` ([`MotionCheck`]): the step of the localizer's own velocity
    /// from the last frame, turning as the odometry's step turns, where it parts from `odometry_prior` by more than the
    /// threshold. None where the check is off, the last two frames were not both placed by the localizer, or
    /// the two steps agree.
    fn constant_velocity_step(
        &self,
        maps: &MapContext,
        k: usize,
        vertex: usize,
        odometry_prior: &DMat4,
        odometry_velocity: &Vec6,
    ) -> Option<ConstantVelocityStep> {
        let check = self.config.motion_check.filter(|_| self.config.method == Method::Drlisa)?;
        if self.located_run < check.after_frames {
            return None;
        }
        let (Some(v), Some((k_prev, v_prev, t_prev))) = (self.velocity, self.last) else { return None };
        let dt = (self.seq.radar[k].timestamp_us - self.seq.radar[k_prev].timestamp_us) as f64 * 1e-6;
        // A constant velocity says little over more than a second.
        if !(dt > 0.0 && dt <= 1.0) {
            return None;
        }
        // The odometry's turn over the step, with the localizer's velocity along it.
        let (a, b) = (self.odometry_index(k).ok()?, self.odometry_index(k_prev).ok()?);
        let turn = se3::se3_log(&se3::inverse(&self.odometry.delta(a, b)))[5];
        let t_step = se3::inverse(&se3::se3_exp(&[v[0] * dt, v[1] * dt, 0.0, 0.0, 0.0, turn]));
        let prior = t_step * t_prev * maps.map.relative(v_prev, vertex);
        let velocity = [v[0], v[1], 0.0, 0.0, 0.0, odometry_velocity[5]];
        let gap_m = se3::translation(&(*odometry_prior * se3::inverse(&prior))).length();
        (gap_m > check.threshold_m).then_some(ConstantVelocityStep { prior, velocity, gap_m })
    }

    /// Frame `k` aligned from `odometry_prior` against `vertex`, its scan corrected with the body velocity
    /// `velocity`; the record without the ground-truth errors.
    fn localize_from(
        &mut self,
        maps: &mut MapContext,
        k: usize,
        vertex: usize,
        odometry_prior: &DMat4,
        velocity: &Vec6,
        first: bool,
    ) -> Result<FrameRecord, LocalizeError> {
        let radar_us = self.seq.radar[k].timestamp_us;
        let t_rl = self.seq.calib.t_radar_lidar;
        let (prior, frame_prior, terrain_reason) = self.frame_prior(maps, vertex, odometry_prior, first)?;
        let mut rec = FrameRecord {
            frame: k,
            radar_us,
            vertex,
            ref_lidar_us: maps.map.vertices[vertex].lidar_us,
            state: self.state,
            status: FrameStatus::Initialized,
            reasons: Vec::new(),
            prior: se3::to_rows4(&prior),
            estimate: se3::to_rows4(&prior),
            eps: [0.0; 6],
            cost_prior: f64::NAN,
            cost_final: f64::NAN,
            evaluations: 0,
            cache_hits: 0,
            warped_evaluations: 0,
            times: FrameTimes::default(),
            coverage_prior: Coverage::default(),
            coverage_final: Coverage::default(),
            inv_cov: None,
            prior_error: None,
            prior_sigma: [0.0; 6],
            error: None,
            velocity: None,
        };
        let t_wl = maps.map.vertices[vertex].pose() * se3::inverse(&prior) * t_rl;
        let near = maps.vertex_distance(&t_wl, vertex);
        rec.prior_sigma = frame_prior.sigmas();
        rec.reasons.extend(terrain_reason);
        if first {
            rec.reasons.push("initial pose".into());
        } else if near > self.config.max_submap_distance_m {
            rec.status = FrameStatus::NoSubmap;
            rec.reasons.push(format!("nearest vertex {vertex} is {near:.1} m away"));
        } else {
            match self.config.method {
                Method::Drlisa => self.align_drlisa(maps, k, &prior, velocity, &frame_prior, &mut rec)?,
                Method::Rltr => self.align_rltr(maps, k, &prior, &mut rec)?,
            }
        }
        Ok(rec)
    }

    fn lambda(&self) -> f64 {
        match self.state {
            TrackState::Tracking => self.config.prior.lambda,
            TrackState::Recovery => self.config.gating.recovery_lambda,
        }
    }

    fn align_drlisa(
        &mut self,
        maps: &mut MapContext,
        k: usize,
        prior: &DMat4,
        velocity: &Vec6,
        frame_prior: &Prior,
        rec: &mut FrameRecord,
    ) -> Result<(), LocalizeError> {
        let loaded = self.model.expect("checked in new");
        let tp = Instant::now();
        let (polar, scan) = self.measured_scan_moving(k, velocity)?;
        // The out-of-plane model's own view of the same scan (prepared as it was trained).
        let oop_scan = self.out_of_plane_model.map(|m| (m, self.prepare_polar(&polar, &m.sidecar.filter, velocity)));
        rec.times.preprocess_s = tp.elapsed().as_secs_f64();
        if scan.evidence_bins == 0 {
            rec.status = FrameStatus::EmptyScan;
            rec.reasons.push("no bin above the filter threshold".into());
            return Ok(());
        }
        let tracer = maps.tracer(rec.vertex)?;
        let lambda = self.lambda();
        let model_cost = |model, scan, config: &LocalizeConfig| {
            let mut cost = ScanCost::new(tracer, model, scan, *prior, config);
            cost.prior = Prior { lambda, ..*frame_prior };
            cost
        };
        let stage_cost = |config: &LocalizeConfig| model_cost(loaded, &scan, config);
        let cost = stage_cost(&self.config);
        let gating = self.config.gating;
        let times = RefCell::new(EvalTimes::default());
        let coverage: RefCell<Vec<(Vec6, Coverage)>> = RefCell::new(Vec::new());
        let (cancel, pause) = (self.cancel.clone(), self.pause.clone());
        let paused = std::cell::Cell::new(0.0);
        let objective = |cost, record_coverage| Objective {
            cost,
            record_coverage,
            active_level: gating.active_level,
            times: &times,
            coverage: &coverage,
            paused: &paused,
            cancel: cancel.clone(),
            pause: pause.clone(),
        };
        let (lo, hi) = self.config.bounds();
        let imfil = self.config.imfil;
        let mut curvature = None;
        let mut warped_evaluations = 0;
        let (result, cost_prior) = match (self.config.planar_warp, self.config.coarse) {
            (Some(w), _) => {
                let oop_config = LocalizeConfig { azimuth_stride: w.out_of_plane_stride, ..self.config };
                let mut oop_cost = match &oop_scan {
                    Some((m, s)) => model_cost(m, s, &oop_config),
                    None => stage_cost(&oop_config),
                };
                oop_cost.scale_to_scan = w.out_of_plane_scaled_to_scan;
                let separate = oop_scan.is_some();
                let solve = PlanarWarpSolve {
                    stage: w,
                    fine: &objective(&cost, true),
                    // The gating's coverage is the main model's: another model's activity means another thing.
                    out_of_plane: &objective(&oop_cost, !separate),
                    separate_out_of_plane: separate,
                    imfil,
                    bounds: (lo, hi),
                    times: &times,
                };
                let s = solve.run()?;
                curvature = Some(s.curvature);
                warped_evaluations = s.warped_evaluations;
                (s.result, s.cost_prior)
            }
            (None, None) => {
                let f = objective(&cost, true);
                let r = minimize(|x| f.eval(x), &[0.0; 6], &lo, &hi, &imfil).map_err(LocalizeError::Config)?;
                let prior_value = r.history.first().map_or(f64::NAN, |h| h.1);
                (r, prior_value)
            }
            (None, Some(c)) => {
                let coarse_cost = stage_cost(&LocalizeConfig { azimuth_stride: c.azimuth_stride, ..self.config });
                let coarse_opt = ImfilOptions { scale_depth: c.last_scale, budget: c.budget, ..imfil };
                let coarse_f = objective(&coarse_cost, false);
                let coarse =
                    minimize(|x| coarse_f.eval(x), &[0.0; 6], &lo, &hi, &coarse_opt).map_err(LocalizeError::Config)?;
                // On the full stride's azimuths the coarse estimate can be worse than the prior (the sparse cost
                // is noisier): the fine stage starts from whichever of the two is better there.
                let fine_f = objective(&cost, true);
                let zero = vec![0.0; 6];
                let at_prior = fine_f.eval(&zero);
                let at_coarse = if same_point(&coarse.x, &zero) { at_prior } else { fine_f.eval(&coarse.x) };
                let known = [(zero, at_prior), (coarse.x.clone(), at_coarse)];
                let start = if known[1].1 < known[0].1 { &known[1] } else { &known[0] };
                let repeats = std::cell::Cell::new(0);
                let fine_eval = |x: &[f64]| match known.iter().find(|(p, _)| same_point(p, x)) {
                    Some((_, v)) => {
                        repeats.set(repeats.get() + 1);
                        *v
                    }
                    None => fine_f.eval(x),
                };
                let left = imfil.budget.saturating_sub(coarse.evaluations + 2).max(13);
                let fine_opt = ImfilOptions { scale_start: c.last_scale + 1, budget: left, ..imfil };
                let mut fine = minimize(fine_eval, &start.0, &lo, &hi, &fine_opt).map_err(LocalizeError::Config)?;
                let extra = if same_point(&coarse.x, &known[0].0) { 1 } else { 2 };
                fine.evaluations += coarse.evaluations + extra - repeats.get();
                fine.cache_hits += coarse.cache_hits + repeats.get();
                fine.iterations += coarse.iterations;
                for (x, v) in &known {
                    if !fine.history.iter().any(|h| same_point(&h.0, x)) {
                        fine.history.push((x.clone(), *v));
                    }
                }
                (fine, known[0].1)
            }
        };
        if self.cancelled() {
            return Err(Cancelled.into());
        }
        rec.times.eval = *times.borrow();
        rec.times.paused_s = paused.get();
        rec.evaluations = result.evaluations;
        rec.cache_hits = result.cache_hits;
        rec.warped_evaluations = warped_evaluations;
        rec.cost_prior = cost_prior;
        rec.cost_final = result.f;
        let eps: Vec6 = std::array::from_fn(|j| result.x[j]);
        rec.eps = eps;
        let cov = coverage.borrow();
        let find = |e: &Vec6| cov.iter().find(|(x, _)| same_point(x, e)).map(|c| c.1).unwrap_or_default();
        rec.coverage_prior = find(&[0.0; 6]);
        rec.coverage_final = find(&eps);
        if !rec.cost_prior.is_finite() || rec.cost_prior >= f64::MAX / 8.0 {
            rec.status = FrameStatus::NanCost;
            rec.reasons.push("the cost at the prior is not finite".into());
            return Ok(());
        }
        let curvature = curvature.unwrap_or_else(|| {
            let c = axis_curvature(&result.history, &eps, result.f);
            std::array::from_fn(|i| c[i])
        });
        if self.config.covariance
            && let Some((m, fallback)) = from_curvature(&curvature, &cost.prior)
        {
            rec.inv_cov = Some(m);
            if fallback.iter().any(|f| *f) {
                rec.reasons.push(format!("covariance: prior curvature on axes {:?}", axes(&fallback)));
            }
        }
        let prediction_reasons = gating.prediction_reasons(&rec.coverage_prior, &rec.coverage_final);
        self.gate(prior, &eps, prediction_reasons, rec);
        Ok(())
    }

    fn align_rltr(
        &mut self,
        maps: &mut MapContext,
        k: usize,
        prior: &DMat4,
        rec: &mut FrameRecord,
    ) -> Result<(), LocalizeError> {
        let tp = Instant::now();
        let png = self.seq.radar_scan(k)?;
        let polar = PolarScan::from_png(&png, resolution_for_stamp(self.seq.radar[k].timestamp_us));
        let odo = self.odometry.rows[self.odometry_index(k)?];
        let vel = odo.body_velocity();
        let v = glam::DVec3::new(vel[0], vel[1], vel[2]);
        let misc = &self.seq.calib.misc;
        let velocity = move |_: usize| v;
        let corrected = correct_ranges(&polar, misc.radar_offset, misc.radar_doppler_beta, Some(&velocity));
        let points = extract_points(&corrected, &self.cfar);
        let points = crate::radar::cfar::motion_compensate(&points, &vel, polar.reference_time_us());
        rec.times.preprocess_s = tp.elapsed().as_secs_f64();
        if points.len() < self.config.rltr.min_points {
            rec.status = FrameStatus::EmptyScan;
            rec.reasons.push(format!("{} CFAR points", points.len()));
            return Ok(());
        }
        let cfg = self.config.rltr;
        let map = maps.rltr_map(rec.vertex)?;
        let te = Instant::now();
        let fit = align_se2(&points, map, prior, &cfg);
        rec.times.eval.residual_s = te.elapsed().as_secs_f64();
        rec.evaluations = fit.iterations;
        rec.cost_prior = fit.cost_initial;
        rec.cost_final = fit.cost_final;
        if fit.matched < cfg.min_points {
            rec.status = FrameStatus::Rejected;
            rec.reasons.push(format!("ICP matched {} of {} points", fit.matched, points.len()));
            self.reject(rec);
            return Ok(());
        }
        rec.eps = fit.eps;
        rec.inv_cov = fit.inv_cov;
        self.gate(prior, &fit.eps, Vec::new(), rec);
        Ok(())
    }

    /// Applies the jump gate and the state machine; `prediction_reasons` reject in both states.
    fn gate(&mut self, prior: &DMat4, eps: &Vec6, prediction_reasons: Vec<String>, rec: &mut FrameRecord) {
        let g = self.config.gating;
        let mut jump = Vec::new();
        for (j, name) in ["x", "y", "z", "roll", "pitch", "yaw"].iter().enumerate() {
            let (v, limit) = if j < 3 { (eps[j], g.max_jump_m) } else { (eps[j].to_degrees(), g.max_jump_deg) };
            if v.abs() > limit {
                jump.push(format!("jump: {name} {v:+.3} beyond ±{limit}"));
            }
        }
        let reject =
            g.enabled && (!prediction_reasons.is_empty() || (self.state == TrackState::Tracking && !jump.is_empty()));
        rec.reasons.extend(prediction_reasons);
        rec.reasons.extend(jump.iter().cloned());
        if reject {
            rec.status = FrameStatus::Rejected;
            self.reject(rec);
            return;
        }
        rec.status = FrameStatus::Accepted;
        rec.estimate = se3::to_rows4(&(se3::se3_exp(eps) * *prior));
        self.rejections = 0;
        if self.state == TrackState::Recovery {
            self.accepts = if jump.is_empty() { self.accepts + 1 } else { 0 };
            if self.accepts >= g.accepts_to_track {
                self.state = TrackState::Tracking;
                self.accepts = 0;
            }
        }
    }

    fn reject(&mut self, rec: &mut FrameRecord) {
        self.rejections += 1;
        self.accepts = 0;
        if self.state == TrackState::Tracking && self.rejections >= self.config.gating.rejections_to_recover {
            self.state = TrackState::Recovery;
        }
        rec.inv_cov = None;
    }
}

/// The motion check's alternative prior of a frame.
struct ConstantVelocityStep {
    /// `T_rv` one constant-velocity step from the last estimate.
    prior: DMat4,
    /// The body velocity of that step: the localizer's `v`, the odometry's ω.
    velocity: Vec6,
    /// How far apart the odometry's and this step put the radar, m.
    gap_m: f64,
}

/// The planar body velocity `[vx, vy, 0, 0, 0, ω]` that moves the radar from estimate `a` to estimate `b` (each
/// a vertex and `T_rv`) in `dt` seconds; None for no time.
fn localized_velocity(maps: &MapContext, a: (usize, &DMat4), b: (usize, &DMat4), dt: f64) -> Option<Vec6> {
    let t_ba = *b.1 * maps.map.relative(b.0, a.0) * se3::inverse(a.1);
    let xi = se3::se3_log(&se3::inverse(&t_ba));
    (dt > 0.0).then(|| [xi[0] / dt, xi[1] / dt, 0.0, 0.0, 0.0, xi[5] / dt])
}

/// σ of a frame's estimate per axis: from its inverse covariance, else its prior's.
fn estimate_sigma(rec: &FrameRecord) -> Vec6 {
    match &rec.inv_cov {
        Some(m) => std::array::from_fn(|j| 1.0 / m.0[j][j].max(1e-300).sqrt()),
        None => rec.prior_sigma,
    }
}

/// Placed by the localizer: initialized or accepted.
fn located(status: &FrameStatus) -> bool {
    matches!(status, FrameStatus::Initialized | FrameStatus::Accepted)
}

fn axes(flags: &[bool; 6]) -> Vec<&'static str> {
    ["x", "y", "z", "roll", "pitch", "yaw"].iter().zip(flags).filter(|(_, f)| **f).map(|(n, _)| *n).collect()
}

/// Coverage of a prediction: active azimuths (≥ 3 bins above `level`) and the measured evidence outside them.
pub fn prediction_coverage(cost: &ScanCost, pred: &[f32], level: f32) -> Coverage {
    let n_r = cost.scan.n_r;
    let (mut active, mut evidence, mut missed) = (0usize, 0f64, 0f64);
    for (k, &i) in cost.azimuths.iter().enumerate() {
        let on = pred[k * n_r..(k + 1) * n_r].iter().filter(|&&p| p > level).count() >= 3;
        let e: f64 = cost.scan.row(i).iter().map(|&v| v as f64).sum();
        evidence += e;
        if on {
            active += 1;
        } else {
            missed += e;
        }
    }
    Coverage {
        active_fraction: active as f64 / cost.azimuths.len().max(1) as f64,
        mismatch: if evidence > 0.0 { missed / evidence } else { 0.0 },
    }
}

/// `[x, y, z (m), roll, pitch, yaw (°)]` of `log(T · T_gt⁻¹)`.
pub fn pose_error(t: &DMat4, gt: &DMat4) -> [f64; 6] {
    let xi = se3::se3_log(&(*t * se3::inverse(gt)));
    [xi[0], xi[1], xi[2], xi[3].to_degrees(), xi[4].to_degrees(), xi[5].to_degrees()]
}

/// Runs the tracker over `frames` of the sequence.
pub fn localize_sequence(
    seq: &Sequence,
    maps: &mut MapContext,
    model: Option<&LoadedModel>,
    config: LocalizeConfig,
    frames: std::ops::Range<usize>,
    init: InitialPose,
    progress: &dyn Progress,
) -> Result<Vec<FrameRecord>, LocalizeError> {
    let mut tracker = Tracker::new(seq, model, config)?;
    let frames = frames.start.min(seq.radar.len())..frames.end.min(seq.radar.len());
    if frames.is_empty() {
        return Err(LocalizeError::Input {
            path: seq.root.join("radar"),
            problem: format!("no radar frames in the requested range (the sequence has {})", seq.radar.len()),
        });
    }
    let total = frames.len() as u64;
    let mut out = Vec::with_capacity(frames.len());
    for (n, k) in frames.enumerate() {
        if progress.cancelled() {
            return Err(Cancelled.into());
        }
        progress.update(&format!("{}: frame {k}", seq.name), n as u64, total);
        out.push(tracker.step(maps, k, init)?);
    }
    progress.update(&format!("{}: done", seq.name), total, total);
    Ok(out)
}

/// `diag(1/σⱼ²)`: what is known about a frame that was only dead-reckoned (optimistic: drift is not modelled).
pub fn prior_information(prior: &Prior) -> Mat6 {
    let s = prior.sigmas();
    let mut m = [[0.0; 6]; 6];
    for j in 0..6 {
        m[j][j] = 1.0 / (s[j] * s[j]);
    }
    Mat6(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cov(active_fraction: f64, mismatch: f64) -> Coverage {
        Coverage { active_fraction, mismatch }
    }

    #[test]
    fn the_prediction_gate_blames_the_estimate_only_for_what_it_made_worse() {
        let g = GatingConfig::default();
        // Plausible: as much coverage as the prior, little evidence missed.
        assert!(g.prediction_reasons(&cov(0.8, 0.1), &cov(0.8, 0.1)).is_empty());
        // The prediction moved off the evidence: mismatch above 0.6 and 0.1 above the prior's.
        let r = g.prediction_reasons(&cov(0.8, 0.3), &cov(0.8, 0.7));
        assert_eq!(r, ["observed mismatch: 0.70 of the evidence unpredicted, 0.30 at the prior"]);
        // Open terrain: the model predicts no return at the prior either; the estimate changed nothing of that.
        assert!(g.prediction_reasons(&cov(0.1, 0.9), &cov(0.1, 0.92)).is_empty());
        // The reference's absolute test is a negative rise.
        let reference = GatingConfig { max_mismatch_rise: -1.0, ..g };
        assert_eq!(reference.prediction_reasons(&cov(0.1, 0.9), &cov(0.1, 0.92)).len(), 1);
        // Coverage collapse: below 0.75 of the prior's and more than 0.2 lower.
        let r = g.prediction_reasons(&cov(0.9, 0.1), &cov(0.6, 0.1));
        assert_eq!(r, ["coverage collapse: 0.60 of azimuths active, 0.90 at the prior"]);
        assert!(g.prediction_reasons(&cov(0.3, 0.1), &cov(0.2, 0.1)).is_empty(), "a drop of 0.1 is no collapse");
    }
}
