//! Background work for the viewer. Two threads own the heavy state (sequence, map tracers, model): the *workspace*
//! thread answers requests for the current frame (predictions, cost slices, one-frame re-localization), the
//! *tracker* thread localizes the whole sequence and sends each frame's record as it finishes. The UI thread only
//! sends requests and drains replies; every job reports progress and can be cancelled.

use crate::Sequence;
use crate::dataset::Odometry;
use crate::localize::inspect::{FrameInspection, InspectionCache};
use crate::localize::slices::{
    SampleErrors, Slice1d, Slice2d, WarpedSlicesError, default_half_widths, slice_2d, slices_1d, slices_warped,
};
use crate::localize::{FrameRecord, InitialPose, LocalizeConfig, MapContext, Method, Tracker};
use crate::model::LoadedModel;
use crate::progress::{CancelFlag, Progress};
use crate::se3::{self, Vec6};
use crate::viewer::scene::SceneSubmap;
use glam::{DMat4, DVec3};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

/// What to open: a repeat sequence, its teach map and a model (None: the built-in demo).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sources {
    /// A sequence folder, or a data root with several.
    pub data: Option<PathBuf>,
    /// In a data root: the sequence to open, by folder name [default: the first repeat in name order].
    pub sequence: Option<String>,
    /// A `drlisa localize` output folder: its records of the sequence are shown instead of localizing it.
    pub results: Option<PathBuf>,
    /// A second output folder whose records of the sequence are drawn beside the shown ones.
    pub compare: Option<PathBuf>,
    pub map: Option<PathBuf>,
    pub model: Option<PathBuf>,
    /// The planar warp's z, roll, pitch model (`localize --out-of-plane-model`): used by re-localization and the
    /// background localization while the planar warp has an out-of-plane budget.
    pub out_of_plane_model: Option<PathBuf>,
}

/// Progress of one job, shared with the UI.
#[derive(Default)]
pub struct JobProgress {
    pub stage: Mutex<String>,
    pub done: AtomicU64,
    pub total: AtomicU64,
    pub cancel: Arc<CancelFlag>,
}

impl Progress for JobProgress {
    fn update(&self, stage: &str, done: u64, total: u64) {
        if let Ok(mut s) = self.stage.lock() {
            s.clear();
            s.push_str(stage);
        }
        self.done.store(done, Ordering::Relaxed);
        self.total.store(total, Ordering::Relaxed);
    }
    fn cancelled(&self) -> bool {
        self.cancel.is_set()
    }
}

impl JobProgress {
    pub fn fraction(&self) -> f32 {
        let t = self.total.load(Ordering::Relaxed);
        if t == 0 { 0.0 } else { self.done.load(Ordering::Relaxed) as f32 / t as f32 }
    }
    pub fn cancel_flag(&self) -> Arc<CancelFlag> {
        self.cancel.clone()
    }
    pub fn stage(&self) -> String {
        self.stage.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

/// What the workspace knows once it is open: enough to draw the timeline and trajectories without asking again.
#[derive(Clone, Debug)]
pub struct WorkspaceInfo {
    pub sequence: String,
    pub frames: usize,
    pub stamps_us: Vec<i64>,
    /// Ground-truth radar positions in the map's world (when the sequence has them).
    pub gt_xy: Vec<Option<(f64, f64)>>,
    /// Odometry positions anchored at the first ground-truth pose.
    pub odometry_xy: Vec<(f64, f64)>,
    pub vertices_xy: Vec<(f64, f64)>,
    pub vertex_poses: Vec<DMat4>,
    /// Ground-truth height, roll and pitch of the lidar frame (z up) per radar frame: `[z (m), roll, pitch (rad)]`.
    pub gt_attitude: Vec<Option<[f64; 3]>>,
    /// `T_radar←lidar` of the sequence's calibration.
    pub t_radar_lidar: DMat4,
    pub model: String,
    pub out_of_plane_model: Option<String>,
    pub map: PathBuf,
    /// The data root the sequence lies in (its folder's parent), and its sequences for the picker.
    pub root: Option<PathBuf>,
    pub sequences: Vec<SequenceEntry>,
    /// Where the shown records came from, when they were loaded rather than computed.
    pub results: Option<PathBuf>,
}

/// A sequence of the open data root.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceEntry {
    pub name: String,
    pub frames: usize,
    /// The map's teach sequence (not localized against itself).
    pub teach: bool,
    /// The results folder holds a localization of it.
    pub localized: bool,
}

/// Requests to the workspace thread.
pub enum Request {
    /// Predict frame k at the best pose known: the given one, else ground truth.
    /// With `preview_stride` n > 1, a preview from every n-th azimuth first, then the full prediction.
    Inspect {
        frame: usize,
        pose: Option<(usize, DMat4)>,
        /// The body velocity of the frame's record, where the motion check replaced the odometry's.
        velocity: Option<Vec6>,
        config: LocalizeConfig,
        preview_stride: usize,
    },
    /// 1-D slices along every DoF (`steps` samples) and 2-D slices over `pairs` (`steps_2d`² samples).
    Slices {
        frame: usize,
        pose: Option<(usize, DMat4)>,
        /// As in [`Request::Inspect`].
        velocity: Option<Vec6>,
        config: LocalizeConfig,
        steps: usize,
        pairs: Vec<(usize, usize)>,
        steps_2d: usize,
        /// Every slice on the model, x, y and yaw too (for comparison with the warped ones).
        on_model: bool,
        pass: SlicePass,
    },
    /// Re-localize frame k from the previous frame's estimate (or ground truth) with new parameters.
    Relocalize {
        frame: usize,
        /// The records of the frames just before it, oldest first ([`Tracker::history_needed`] of them where
        /// the sequence has them): it is re-run as the sequence's localization ran it.
        previous: Vec<FrameRecord>,
        config: LocalizeConfig,
    },
}

/// The passes of one cost-slice job, each sent as it finishes: x, y, yaw (and the pairs among them) from one
/// prediction moved by the planar warp; then the rest on the model from every [`MODEL_SLICE_STRIDES`]-th azimuth
/// in turn, and last at the configuration's stride. Each model pass predicts only the azimuths that the passes
/// before it did not ([`SampleErrors`]), so the early passes add nothing to when the last one lands. The later
/// passes carry the warped slices along.
#[derive(Clone, Debug)]
pub enum SlicePass {
    /// With the frame's prediction at the slices' centre (`[azimuth][n_r]`, every azimuth) when the UI has it:
    /// the warp then starts at once, and the model passes start from it.
    Warped(Option<Arc<Vec<f32>>>),
    /// On the model from every `stride`-th azimuth.
    Model { stride: usize, have: Box<(Vec<Slice1d>, Vec<Slice2d>)>, errors: Box<SampleErrors> },
}

/// The strides of the model passes before the configuration's own: 50 of 400 azimuths, then 100 (the exported
/// cost figure's), then 200.
pub const MODEL_SLICE_STRIDES: [usize; 3] = [8, crate::localize::slices::FIGURE_AZIMUTH_STRIDE, 2];

/// The model pass after the one from every `after`-th azimuth (None: the first) under a configuration that
/// predicts every `config_stride`-th.
fn next_slice_stride(after: Option<usize>, config_stride: usize) -> usize {
    MODEL_SLICE_STRIDES.into_iter().find(|&s| s > config_stride && after.is_none_or(|a| s < a)).unwrap_or(config_stride)
}

/// The slices of every axis and of `pairs` not in `have`, on `cost`'s model, added to `have` in axis order.
#[allow(clippy::too_many_arguments)]
fn model_slices(
    cost: &crate::localize::ScanCost,
    have: (Vec<Slice1d>, Vec<Slice2d>),
    steps: usize,
    pairs: &[(usize, usize)],
    steps_2d: usize,
    half: &crate::se3::Vec6,
    errors: &mut SampleErrors,
    job: &JobProgress,
) -> Result<(Vec<Slice1d>, Vec<Slice2d>), String> {
    let cancelled = |_| "cost slices cancelled".to_string();
    let (mut slices, mut slices_2d) = have;
    let axes: Vec<usize> = (0..6).filter(|&a| !slices.iter().any(|s| s.axis == a)).collect();
    slices.extend(slices_1d(cost, &[0.0; 6], &axes, half, steps, errors, job).map_err(cancelled)?);
    slices.sort_by_key(|s| s.axis);
    for &p in pairs {
        if !slices_2d.iter().any(|s| s.axes == p) {
            slices_2d.push(slice_2d(cost, &[0.0; 6], p, half, steps_2d, errors, job).map_err(cancelled)?);
        }
    }
    slices_2d.sort_by_key(|s| pairs.iter().position(|p| *p == s.axes));
    Ok((slices, slices_2d))
}

/// Replies to the UI.
pub enum Reply {
    Ready(Box<WorkspaceInfo>),
    Inspection(Box<FrameInspection>),
    Slices {
        frame: usize,
        slices: Vec<Slice1d>,
        slices_2d: Vec<Slice2d>,
        centre: (usize, DMat4),
        /// False for the passes before the last (see [`SlicePass`]).
        complete: bool,
    },
    Record(Box<FrameRecord>),
    /// The compared output folder's records of the sequence.
    Comparison {
        label: String,
        records: Vec<FrameRecord>,
    },
    /// The submap of the vertex the last prediction was made at, for the 3-D scene (sent once per vertex).
    Submap(Arc<SceneSubmap>),
    Relocalized(Box<FrameRecord>),
    /// A job failed: shown, and the app keeps running.
    Error(String),
    TrackerDone,
}

/// How long the workspace thread waits for the UI's next request before the background localization resumes.
const UI_QUIET: std::time::Duration = std::time::Duration::from_secs(1);

/// When the background localization waits: while the workspace thread answers the UI, and while the UI holds it
/// (the 3-D scene being turned, whose frames need the cores more than the next frame's estimate does).
#[derive(Default)]
pub struct TrackerPause {
    flag: Arc<CancelFlag>,
    busy: std::sync::atomic::AtomicBool,
    held: std::sync::atomic::AtomicBool,
}

impl TrackerPause {
    fn job_started(&self) {
        self.busy.store(true, Ordering::SeqCst);
        self.flag.cancel();
    }

    fn job_done(&self) {
        self.busy.store(false, Ordering::SeqCst);
        if !self.held.load(Ordering::SeqCst) {
            self.flag.reset();
        }
    }

    /// Holds the background localization (`true`) or lets it go on once no job of the UI's runs.
    pub fn hold(&self, on: bool) {
        self.held.store(on, Ordering::SeqCst);
        if on {
            self.flag.cancel();
        } else if !self.busy.load(Ordering::SeqCst) {
            self.flag.reset();
        }
    }
}

/// Wakes the UI's event loop from the background threads, once the UI has handed over its context: the window
/// repaints when something changed, not on a timer (with Mesa's software renderer a window frame costs CPU time
/// the jobs need, docs/viewer.md#what-a-window-frame-costs).
#[derive(Default)]
pub struct UiWaker(std::sync::OnceLock<egui::Context>);

impl UiWaker {
    pub fn set(&self, ctx: &egui::Context) {
        let _ = self.0.set(ctx.clone());
    }

    pub fn wake(&self) {
        if let Some(ctx) = self.0.get() {
            ctx.request_repaint();
        }
    }
}

/// The background threads' end of the reply channel: every reply wakes the UI.
#[derive(Clone)]
pub struct ReplySender {
    tx: Sender<Reply>,
    ui: Arc<UiWaker>,
}

/// The UI has gone (its window closed): replies have nowhere to go.
#[derive(Debug)]
pub struct UiClosed;

impl ReplySender {
    pub fn send(&self, reply: Reply) -> Result<(), UiClosed> {
        let sent = self.tx.send(reply).map_err(|_| UiClosed);
        self.ui.wake();
        sent
    }
}

/// The UI's handle on the background threads.
pub struct Worker {
    pub requests: Sender<Request>,
    pub replies: Receiver<Reply>,
    pub waker: Arc<UiWaker>,
    pub setup: Arc<JobProgress>,
    pub frame_job: Arc<JobProgress>,
    pub tracker_job: Arc<JobProgress>,
    pub tracker_pause: Arc<TrackerPause>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Worker {
    /// Stops every job and waits for the threads: libtorch must not be mid-inference while the process exits.
    fn drop(&mut self) {
        self.setup.cancel.cancel();
        self.frame_job.cancel.cancel();
        self.tracker_job.cancel.cancel();
        let (tx, _) = channel();
        drop(std::mem::replace(&mut self.requests, tx));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Workspace {
    seq: Sequence,
    /// The sequence's radar odometry, computed (or read from the cache) once when the workspace opens.
    odometry: Odometry,
    maps: MapContext,
    model: LoadedModel,
    out_of_plane: Option<LoadedModel>,
    /// The last prediction shown, reused while only the measured side, the prior or the optimizer change.
    inspections: InspectionCache,
}

/// A tracker with the workspace's models: the out-of-plane model joins only where the configuration can use it
/// (the drlisa method's planar warp with a z, roll, pitch budget), so that turning the warp off in the
/// parameter panel does not fail every job.
fn tracker<'a>(
    seq: &'a Sequence,
    odometry: &Odometry,
    model: Option<&'a LoadedModel>,
    out_of_plane: Option<&'a LoadedModel>,
    config: LocalizeConfig,
) -> Result<Tracker<'a>, String> {
    let tracker = Tracker::with_odometry(seq, model, config, odometry.clone()).map_err(|e| e.to_string())?;
    match out_of_plane {
        Some(m) if uses_out_of_plane_model(&config) => tracker.with_out_of_plane_model(m).map_err(|e| e.to_string()),
        _ => Ok(tracker),
    }
}

/// Whether `config` solves z, roll, pitch in a stage of its own, where an out-of-plane model is used.
pub fn uses_out_of_plane_model(config: &LocalizeConfig) -> bool {
    config.method == Method::Drlisa && config.planar_warp.is_some_and(|w| w.out_of_plane_budget > 0)
}

/// The demo's repeat sequence, map and shipped model, generated or built on first use.
pub fn demo_sources(progress: &dyn Progress) -> Result<(PathBuf, PathBuf, PathBuf), String> {
    let out = crate::sim::demo::ensure(progress).map_err(|e| format!("demo data: {e}"))?;
    let repeat = out.repeats.first().cloned().ok_or("the demo has no repeat sequence")?;
    let map_dir = crate::sim::demo::demo_dir().join("map");
    // Built again when an earlier reconstruction made it.
    let current =
        crate::map::SubmapMap::read(&map_dir).is_ok_and(|m| m.reconstruction == crate::map::RECONSTRUCTION_VERSION);
    if !current {
        let _ = std::fs::remove_dir_all(&map_dir);
        let teach = Sequence::open(&out.teach).map_err(|e| e.to_string())?;
        let tmp = map_dir.with_extension("partial");
        let _ = std::fs::remove_dir_all(&tmp);
        crate::map::build_map(&teach, crate::map::PoseSource::Gt, &Default::default(), &tmp, progress)
            .map_err(|e| format!("demo map: {e}"))?;
        std::fs::rename(&tmp, &map_dir).map_err(|e| format!("{}: {e}", map_dir.display()))?;
    }
    Ok((repeat, map_dir, crate::model::shipped_model()?))
}

/// A dataset root or a sequence folder → the sequence to localize: `chosen` by name, else the first with radar
/// that is not the map's teach sequence.
fn pick_sequence(data: &std::path::Path, map: &std::path::Path, chosen: Option<&str>) -> Result<PathBuf, String> {
    if data.join("radar").is_dir() {
        return Ok(data.to_path_buf());
    }
    if let Some(name) = chosen {
        let p = data.join(name);
        return if p.join("radar").is_dir() {
            Ok(p)
        } else {
            Err(format!("{}: no sequence {name} with radar/ in it", data.display()))
        };
    }
    let teach = crate::map::SubmapMap::read(map).map(|m| m.teach_sequence).unwrap_or_default();
    crate::dataset::sequence_folders(data)
        .map_err(|e| e.to_string())?
        .into_iter()
        .find(|p| p.join("radar").is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy() != teach))
        .ok_or_else(|| format!("{}: no sequence folder with radar/ in it", data.display()))
}

fn open_workspace(sources: &Sources, progress: &JobProgress) -> Result<Workspace, String> {
    let (seq_dir, map_dir, model_path) = match (&sources.data, &sources.map) {
        (None, None) => {
            let (s, m, w) = demo_sources(progress)?;
            (s, m, sources.model.clone().unwrap_or(w))
        }
        (Some(d), Some(m)) => {
            let model = match &sources.model {
                Some(p) => p.clone(),
                None => crate::model::shipped_model()?,
            };
            (pick_sequence(d, m, sources.sequence.as_deref())?, m.clone(), model)
        }
        (Some(_), None) => return Err("a dataset needs its teach map too (--map)".into()),
        (None, Some(_)) => return Err("a map needs the sequence to localize (--data)".into()),
    };
    progress.update("opening", 0, 1);
    let seq = Sequence::open(&seq_dir).map_err(|e| e.to_string())?;
    // Computed once here, with progress; every job's tracker takes a copy.
    let odometry = crate::odometry::cached(&seq, progress).map_err(|e| e.to_string())?;
    let maps = MapContext::open(&map_dir).map_err(|e| e.to_string())?;
    let model = load_model(&model_path)?;
    let out_of_plane = sources.out_of_plane_model.as_deref().map(load_model).transpose()?;
    Ok(Workspace { seq, odometry, maps, model, out_of_plane, inspections: InspectionCache::default() })
}

fn load_model(path: &std::path::Path) -> Result<LoadedModel, String> {
    crate::model::load(path, crate::runtime::device()).map_err(|e| e.to_string())
}

/// The sequences beside `seq` in its data root ([`crate::dataset::sequence_folders`]), with frame counts (0 without
/// radar) and whether `results` holds a localization of each.
fn sequence_entries(seq: &Sequence, teach: &str, results: Option<&std::path::Path>) -> Vec<SequenceEntry> {
    let localized = |name: &str| results.is_some_and(|r| crate::localize::run::RunFiles::new(r, name).records.exists());
    let entry =
        |name: String, frames: usize| SequenceEntry { teach: name == teach, localized: localized(&name), name, frames };
    let root = seq.root.parent().filter(|p| !p.as_os_str().is_empty());
    let mut entries: Vec<SequenceEntry> = root
        .and_then(|r| crate::dataset::sequence_folders(r).ok())
        .unwrap_or_default()
        .into_iter()
        .filter_map(|p| {
            let frames = std::fs::read_dir(p.join("radar")).map_or(0, |d| d.filter(|e| e.is_ok()).count());
            Some(entry(p.file_name()?.to_string_lossy().into_owned(), frames))
        })
        .collect();
    if !entries.iter().any(|e| e.name == seq.name) {
        entries.push(entry(seq.name.clone(), seq.radar.len()));
    }
    entries.sort_by(|a, b| a.name.cmp(&b.name));
    entries
}

fn workspace_info(s: &Workspace, model: &str, sources: &Sources) -> WorkspaceInfo {
    let out_of_plane_model = sources.out_of_plane_model.as_deref();
    let gt: Vec<Option<DMat4>> =
        s.seq.radar.iter().map(|f| s.seq.gt_pose(crate::dataset::Sensor::Radar, f.timestamp_us)).collect();
    let gt_xy = gt.iter().map(|t| t.as_ref().map(xy)).collect();
    let t_radar_lidar = s.seq.calib.t_radar_lidar;
    let gt_attitude = gt.iter().map(|t| t.map(|t| se3::z_roll_pitch(&(t * t_radar_lidar)))).collect();
    let odometry_xy = match s.seq.radar.first() {
        Some(first) => {
            let anchor = s.seq.gt_pose(crate::dataset::Sensor::Radar, first.timestamp_us).unwrap_or(DMat4::IDENTITY);
            let rows = &s.odometry.rows;
            let base = rows.first().map(|r| se3::inverse(&r.pose())).unwrap_or(DMat4::IDENTITY);
            rows.iter().map(|r| xy(&(anchor * base * r.pose()))).collect()
        }
        None => Vec::new(),
    };
    let vertex_poses: Vec<DMat4> = s.maps.map.vertices.iter().map(|v| v.pose()).collect();
    WorkspaceInfo {
        sequence: s.seq.name.clone(),
        frames: s.seq.radar.len(),
        stamps_us: s.seq.radar.iter().map(|f| f.timestamp_us).collect(),
        gt_xy,
        odometry_xy,
        vertices_xy: vertex_poses.iter().map(xy).collect(),
        vertex_poses,
        gt_attitude,
        t_radar_lidar,
        model: model.to_string(),
        out_of_plane_model: out_of_plane_model.map(|p| p.display().to_string()),
        map: s.maps.dir.clone(),
        root: s.seq.root.parent().filter(|p| !p.as_os_str().is_empty()).map(PathBuf::from),
        sequences: sequence_entries(&s.seq, &s.maps.map.teach_sequence, sources.results.as_deref()),
        results: sources.results.clone(),
    }
}

fn xy(t: &DMat4) -> (f64, f64) {
    let p: DVec3 = se3::translation(t);
    (p.x, p.y)
}

/// A tracker on the workspace's odometry that prepares frame k's scan with `velocity` where its record has one.
fn scan_tracker<'a>(
    seq: &'a Sequence,
    model: &'a LoadedModel,
    odometry: &Odometry,
    config: LocalizeConfig,
    k: usize,
    velocity: Option<Vec6>,
) -> Result<Tracker<'a>, String> {
    let mut tracker = Tracker::with_odometry(seq, Some(model), config, odometry.clone()).map_err(|e| e.to_string())?;
    tracker.set_scan_velocity(velocity.map(|v| (k, v)));
    Ok(tracker)
}

/// The vertex and ground-truth `T_rv` of frame k.
fn gt_pose(s: &Workspace, tracker: &Tracker, k: usize) -> Option<(usize, DMat4)> {
    let t_wr = s.seq.gt_pose(crate::dataset::Sensor::Radar, s.seq.radar.get(k)?.timestamp_us)?;
    let t_wl = t_wr * s.seq.calib.t_radar_lidar;
    let v = (0..s.maps.map.vertices.len())
        .min_by(|&a, &b| s.maps.vertex_distance(&t_wl, a).total_cmp(&s.maps.vertex_distance(&t_wl, b)))?;
    tracker.ground_truth(&s.maps, k, v).map(|t| (v, t))
}

impl Worker {
    /// Starts the workspace thread (which opens the sources, then starts the tracker thread from `first_frame`).
    pub fn start(sources: Sources, tracker_config: LocalizeConfig, first_frame: usize, localize_all: bool) -> Worker {
        let (req_tx, req_rx) = channel::<Request>();
        let (rep_tx, rep_rx) = channel::<Reply>();
        let waker = Arc::new(UiWaker::default());
        let rep_tx = ReplySender { tx: rep_tx, ui: waker.clone() };
        let setup = Arc::new(JobProgress::default());
        let frame_job = Arc::new(JobProgress::default());
        let tracker_job = Arc::new(JobProgress::default());
        let (s2, f2, t2) = (setup.clone(), frame_job.clone(), tracker_job.clone());
        let tracker_pause = Arc::new(TrackerPause::default());
        let p2 = tracker_pause.clone();
        let thread = std::thread::Builder::new()
            .name("drlisa-workspace".into())
            .spawn(move || {
                workspace_thread(sources, tracker_config, first_frame, localize_all, req_rx, rep_tx, s2, f2, t2, p2)
            })
            .ok();
        Worker { requests: req_tx, replies: rep_rx, waker, setup, frame_job, tracker_job, tracker_pause, thread }
    }
}

#[allow(clippy::too_many_arguments)]
fn workspace_thread(
    sources: Sources,
    tracker_config: LocalizeConfig,
    first_frame: usize,
    localize_all: bool,
    requests: Receiver<Request>,
    replies: ReplySender,
    setup: Arc<JobProgress>,
    frame_job: Arc<JobProgress>,
    tracker_job: Arc<JobProgress>,
    tracker_pause: Arc<TrackerPause>,
) {
    let mut workspace = match open_workspace(&sources, &setup) {
        Ok(s) => s,
        Err(e) => {
            let _ = replies.send(Reply::Error(format!("could not open the data: {e}")));
            return;
        }
    };
    let model_name =
        sources.model.as_ref().map_or(format!("shipped {}", crate::model::SHIPPED_MODEL), |p| p.display().to_string());
    setup.update("ready", 1, 1);
    let info = workspace_info(&workspace, &model_name, &sources);
    let _ = replies.send(Reply::Ready(Box::new(info)));
    let mut tracker_handle = None;
    let pause = tracker_pause.flag.clone();
    // A results folder with this sequence's records: they are shown, and nothing is localized again.
    let loaded = match &sources.results {
        Some(dir) => load_results(dir, &workspace.seq.name, &replies),
        None => false,
    };
    if let Some(dir) = &sources.compare {
        let path = crate::localize::run::RunFiles::new(dir, &workspace.seq.name).records;
        let reply = match crate::localize::run::read_records(&path) {
            Ok(records) => Reply::Comparison {
                label: dir.file_name().map_or(dir.display().to_string(), |n| n.to_string_lossy().into_owned()),
                records,
            },
            Err(e) => Reply::Error(format!("nothing to compare with: {e}")),
        };
        let _ = replies.send(reply);
    }
    if localize_all && !loaded {
        let paths = TrackerPaths {
            seq: workspace.seq.root.clone(),
            odometry: workspace.odometry.clone(),
            map: workspace.maps.dir.clone(),
            model: workspace_model_path(&sources),
            out_of_plane_model: sources.out_of_plane_model.clone(),
        };
        let replies = replies.clone();
        let (job, pause) = (tracker_job.clone(), pause.clone());
        tracker_handle = std::thread::Builder::new()
            .name("drlisa-tracker".into())
            .spawn(move || {
                lower_priority();
                if let Err(e) = tracker_thread(&paths, tracker_config, first_frame, &replies, &job, pause) {
                    let _ = replies.send(Reply::Error(format!("localization stopped: {e}")));
                }
                let _ = replies.send(Reply::TrackerDone);
            })
            .ok();
    }
    let mut submap_sent = None;
    'workspace: while let Ok(first) = requests.recv() {
        let mut next = Some(first);
        // The background localization waits while the UI's job runs: that job is what the user is looking at.
        tracker_pause.job_started();
        loop {
            while let Some(mut req) = next.take() {
                // Only the newest request of a burst matters (the slider moves faster than predictions).
                while let Ok(newer) = requests.try_recv() {
                    req = newer;
                }
                frame_job.cancel_reset();
                let (reply, follow_up) = handle(&mut workspace, req, &frame_job);
                let vertex = match &reply {
                    Reply::Inspection(i) => Some(i.vertex),
                    _ => None,
                };
                if replies.send(reply).is_err() {
                    break 'workspace; // the window closed
                }
                // The 3-D scene's submap, once per vertex, after the prediction it belongs to.
                if let Some(v) = vertex.filter(|&v| submap_sent != Some(v)) {
                    submap_sent = Some(v);
                    let reply = match workspace.maps.mesh(v) {
                        Ok(m) => Reply::Submap(Arc::new(SceneSubmap::new(v, &m))),
                        Err(e) => Reply::Error(format!("the 3-D scene's submap {v}: {e}")),
                    };
                    if replies.send(reply).is_err() {
                        break 'workspace;
                    }
                }
                next = follow_up;
            }
            // The UI often asks again at once (a frame's cost slices once its prediction is drawn, the next frame
            // while stepping): the background localization resumes only after a quiet moment, since a model
            // evaluation it starts in between runs to its end beside the next request (it took the warped slices
            // from 0.3 s to 1 s).
            match requests.recv_timeout(UI_QUIET) {
                Ok(req) => next = Some(req),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => break,
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break 'workspace,
            }
        }
        tracker_pause.job_done();
    }
    tracker_job.cancel.cancel();
    if let Some(t) = tracker_handle {
        let _ = t.join();
    }
}

/// Gives the calling thread (and the threads it starts, libtorch's among them) a lower scheduling priority: the
/// background localization then takes the cores the window and its software renderer leave, instead of starving
/// them (with Mesa's renderer, drawing a frame is CPU work too).
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain system calls on this thread's id, with no memory handed over.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
}

/// Sends the records `drlisa localize` wrote for `sequence` in `dir`, then the tracker's end; false (and an
/// error shown) when there are none or they cannot be read.
fn load_results(dir: &std::path::Path, sequence: &str, replies: &ReplySender) -> bool {
    let path = crate::localize::run::RunFiles::new(dir, sequence).records;
    if !path.exists() {
        let _ = replies.send(Reply::Error(format!(
            "{}: no localization of {sequence} there ({} missing): localizing it instead",
            dir.display(),
            path.display()
        )));
        return false;
    }
    match crate::localize::run::read_records(&path) {
        Ok(records) => {
            for r in records {
                if replies.send(Reply::Record(Box::new(r))).is_err() {
                    return true;
                }
            }
            let _ = replies.send(Reply::TrackerDone);
            true
        }
        Err(e) => {
            let _ = replies.send(Reply::Error(format!("could not load the results: {e}; localizing instead")));
            false
        }
    }
}

fn workspace_model_path(sources: &Sources) -> PathBuf {
    sources.model.clone().or_else(|| crate::model::shipped_model().ok()).unwrap_or_default()
}

impl JobProgress {
    fn cancel_reset(&self) {
        self.cancel.reset();
        self.update("", 0, 0);
    }
}

/// Answers one request; a preview prediction comes with its follow-up (the full prediction), which the workspace
/// loop runs next unless a newer request has arrived by then.
fn handle(s: &mut Workspace, req: Request, job: &JobProgress) -> (Reply, Option<Request>) {
    match req {
        Request::Inspect { frame, pose, velocity, config, preview_stride } => {
            let what = if preview_stride > 1 { "preview of frame" } else { "predicting frame" };
            job.update(&format!("{what} {frame}"), 0, 1);
            let r = (|| {
                let tracker = scan_tracker(&s.seq, &s.model, &s.odometry, config, frame, velocity)?;
                let (v, t) = pose
                    .or_else(|| gt_pose(s, &tracker, frame))
                    .ok_or_else(|| format!("frame {frame}: no pose to predict at (no estimate and no ground truth)"))?;
                s.inspections
                    .inspect(&tracker, &mut s.maps, &s.model, frame, v, &t, &config, preview_stride)
                    .map_err(|e| format!("frame {frame}: {e}"))
            })();
            job.update("prediction done", 1, 1);
            match r {
                Ok(i) => {
                    let follow_up = (i.preview_stride > 1).then_some(Request::Inspect {
                        frame,
                        pose: Some((i.vertex, i.pose)),
                        velocity,
                        config,
                        preview_stride: 1,
                    });
                    (Reply::Inspection(Box::new(i)), follow_up)
                }
                Err(e) => (Reply::Error(e), None),
            }
        }
        Request::Slices { frame, pose, velocity, config, steps, pairs, steps_2d, on_model, pass } => {
            let next = |pass| Request::Slices {
                frame,
                pose,
                velocity,
                config,
                steps,
                pairs: pairs.clone(),
                steps_2d,
                on_model,
                pass,
            };
            let r = (|| {
                let tracker = scan_tracker(&s.seq, &s.model, &s.odometry, config, frame, velocity)?;
                let (v, t) = pose
                    .or_else(|| gt_pose(s, &tracker, frame))
                    .ok_or_else(|| format!("frame {frame}: no pose for the cost slices"))?;
                let (_, scan) = tracker.measured_scan(frame).map_err(|e| e.to_string())?;
                let tracer = s.maps.tracer(v).map_err(|e| e.to_string())?;
                let half = default_half_widths();
                let centre = (v, t);
                let model_pass = |stride: usize,
                                  have: (Vec<Slice1d>, Vec<Slice2d>),
                                  mut errors: Box<SampleErrors>|
                 -> Result<(Reply, Option<Request>), String> {
                    let cfg = LocalizeConfig { azimuth_stride: stride, ..config };
                    let cost = crate::localize::ScanCost::new(tracer, &s.model, &scan, t, &cfg);
                    let (slices, slices_2d) =
                        model_slices(&cost, have.clone(), steps, &pairs, steps_2d, &half, &mut errors, job)?;
                    let complete = stride <= config.azimuth_stride;
                    let follow_up = (!complete).then(|| {
                        let stride = next_slice_stride(Some(stride), config.azimuth_stride);
                        next(SlicePass::Model { stride, have: Box::new(have), errors })
                    });
                    Ok((Reply::Slices { frame, slices, slices_2d, centre, complete }, follow_up))
                };
                match pass {
                    // x, y, yaw from one prediction warped (seconds), sent at once; where the warp cannot be
                    // built, or is not wanted, everything on the model.
                    SlicePass::Warped(known) => {
                        let cost = crate::localize::ScanCost::new(tracer, &s.model, &scan, t, &config);
                        // The UI's prediction of every azimuth, cut to the ones this configuration uses.
                        let n_r = scan.n_r;
                        let known: Option<Vec<f32>> = known.filter(|p| p.len() == scan.azimuths() * n_r).map(|p| {
                            cost.azimuths.iter().flat_map(|&i| p[i * n_r..(i + 1) * n_r].iter().copied()).collect()
                        });
                        // The model passes start from the centre's prediction too.
                        let mut errors = Box::<SampleErrors>::default();
                        if let Some(p) = &known {
                            errors.insert(&cost, &[0.0; 6], p);
                        }
                        let warped = match on_model {
                            true => None,
                            false => {
                                match slices_warped(&cost, &[0.0; 6], &half, steps, &pairs, steps_2d, known, job) {
                                    Ok(w) => Some(w),
                                    Err(WarpedSlicesError::Cancelled) => {
                                        return Err("cost slices cancelled".to_string());
                                    }
                                    Err(WarpedSlicesError::Warp(_)) => None,
                                }
                            }
                        };
                        let stride = next_slice_stride(None, config.azimuth_stride);
                        match warped {
                            Some((slices, slices_2d)) => {
                                let have = Box::new((slices.clone(), slices_2d.clone()));
                                Ok((
                                    Reply::Slices { frame, slices, slices_2d, centre, complete: false },
                                    Some(next(SlicePass::Model { stride, have, errors })),
                                ))
                            }
                            // Straight on to the model's passes.
                            None => model_pass(stride, Default::default(), errors),
                        }
                    }
                    SlicePass::Model { stride, have, errors } => model_pass(stride, *have, errors),
                }
            })();
            match r {
                Ok(x) => x,
                Err(e) => (Reply::Error(e), None),
            }
        }
        Request::Relocalize { frame, previous, config } => {
            job.update(&format!("re-localizing frame {frame}"), 0, 1);
            let mut tracker = match tracker(&s.seq, &s.odometry, Some(&s.model), s.out_of_plane.as_ref(), config) {
                Ok(t) => t,
                Err(e) => return (Reply::Error(e), None),
            };
            tracker.set_cancel(job.cancel_flag());
            let init = match previous.last() {
                Some(p) if p.frame + 1 == frame => {
                    tracker.resume_after(&s.maps, &previous);
                    InitialPose::GroundTruth
                }
                _ => {
                    // No previous estimate: start one frame earlier at ground truth.
                    if frame == 0 {
                        return (Reply::Error("frame 0 is the initial frame: it is placed, not aligned".into()), None);
                    }
                    if let Err(e) = tracker.step(&mut s.maps, frame - 1, InitialPose::GroundTruth) {
                        return (Reply::Error(e.to_string()), None);
                    }
                    InitialPose::GroundTruth
                }
            };
            let r = tracker.step(&mut s.maps, frame, init);
            job.update("re-localized", 1, 1);
            let reply = match r {
                Ok(rec) => Reply::Relocalized(Box::new(rec)),
                Err(e) => Reply::Error(format!("frame {frame}: {e}")),
            };
            (reply, None)
        }
    }
}

/// What the background localization opens for itself.
struct TrackerPaths {
    seq: PathBuf,
    odometry: Odometry,
    map: PathBuf,
    model: PathBuf,
    out_of_plane_model: Option<PathBuf>,
}

/// Localizes the sequence from `first_frame` on, sending each frame's record.
fn tracker_thread(
    paths: &TrackerPaths,
    config: LocalizeConfig,
    first_frame: usize,
    replies: &ReplySender,
    job: &JobProgress,
    pause: Arc<CancelFlag>,
) -> Result<(), String> {
    let seq = Sequence::open(&paths.seq).map_err(|e| e.to_string())?;
    let mut maps = MapContext::open(&paths.map).map_err(|e| e.to_string())?;
    let model = match config.method {
        Method::Drlisa => Some(load_model(&paths.model)?),
        Method::Rltr => None,
    };
    let out_of_plane = match &paths.out_of_plane_model {
        Some(p) if uses_out_of_plane_model(&config) => Some(load_model(p)?),
        _ => None,
    };
    let mut tracker = tracker(&seq, &paths.odometry, model.as_ref(), out_of_plane.as_ref(), config)?;
    tracker.set_cancel(job.cancel_flag());
    tracker.set_pause(pause);
    let n = seq.radar.len();
    for k in first_frame.min(n)..n {
        if job.cancelled() {
            return Err("cancelled".into());
        }
        job.update(&format!("localizing frame {k}"), (k - first_frame) as u64, (n - first_frame) as u64);
        let rec = tracker.step(&mut maps, k, InitialPose::GroundTruth).map_err(|e| format!("frame {k}: {e}"))?;
        if replies.send(Reply::Record(Box::new(rec))).is_err() {
            return Ok(());
        }
    }
    job.update("sequence localized", 1, 1);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::next_slice_stride;

    /// The model passes a configuration's cost slices run through, first to last.
    fn passes(config_stride: usize) -> Vec<usize> {
        let mut out = vec![next_slice_stride(None, config_stride)];
        while *out.last().unwrap() > config_stride {
            out.push(next_slice_stride(out.last().copied(), config_stride));
        }
        out
    }

    #[test]
    fn slice_passes_refine_down_to_the_configurations_stride() {
        assert_eq!(passes(1), [8, 4, 2, 1]);
        assert_eq!(passes(2), [8, 4, 2]);
        assert_eq!(passes(3), [8, 4, 3]);
        assert_eq!(passes(8), [8]);
        assert_eq!(passes(16), [16]);
    }
}
