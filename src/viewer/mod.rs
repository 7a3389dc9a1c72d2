//! The interactive debugging viewer (egui/eframe on wgpu), behind the `viewer` feature. It only calls the core:
//! the core modules never import egui.
//!
//! One [`AppState`] holds what the panels draw; one [`Command`] enum carries everything the user can ask for
//! (menus, shortcuts, buttons), applied in one place after drawing; heavy work runs on the [`worker`] threads
//! with progress and cancellation, so the UI never blocks and a failed job only shows its error.

pub mod command;
pub mod dialogs;
pub mod panels;
pub mod scene;
pub mod state;
pub mod worker;

pub use command::Command;
pub use dialogs::{Dialogs, NativeDialogs, QueuedDialogs};
pub use state::{PanelKind, Settings};
pub use worker::{Reply, Request, Sources, Worker, WorkspaceInfo};

use crate::figures::colormap;
use crate::localize::FrameRecord;
use crate::localize::inspect::FrameInspection;
use crate::localize::slices::{Slice1d, Slice2d};
use crate::se3;
use egui::TextureHandle;
use glam::DMat4;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How the viewer starts.
#[derive(Clone, Debug, Default)]
pub struct ViewerOptions {
    pub sources: Sources,
    pub frame: usize,
    /// Save a screenshot of the window once `frame` is fully computed, then close.
    pub screenshot: Option<PathBuf>,
    /// Localize the whole sequence in the background (on by default; tests may turn it off).
    pub localize_all: bool,
    /// Use these settings instead of the saved ones (and do not save them).
    pub settings: Option<Settings>,
    /// While a screenshot waits: what it is still waiting for (the watchdog names it when it gives up).
    pub screenshot_waiting: Arc<Mutex<String>>,
}

/// Cost slices of one frame around a pose.
pub struct SliceResult {
    pub frame: usize,
    pub slices: Vec<Slice1d>,
    pub slices_2d: Vec<Slice2d>,
    pub centre: (usize, DMat4),
}

/// Offsets of the prior and the ground truth from a slice centre, ε such that `T = exp(ε^)·T_centre`.
pub struct SliceMarkers {
    pub prior: Option<[f64; 6]>,
    pub truth: Option<[f64; 6]>,
}

/// How long after the last turn, pan or zoom the 3-D scene counts as moving, s.
const SCENE_AT_REST_S: f32 = 0.5;

/// Everything the panels draw.
pub struct AppState {
    pub settings: Settings,
    pub info: Option<WorkspaceInfo>,
    pub frame: usize,
    pub azimuth: usize,
    pub playing: bool,
    pub records: BTreeMap<usize, FrameRecord>,
    pub inspection: Option<FrameInspection>,
    /// J_radar of the current frame before the last parameter change.
    pub previous_cost: Option<f64>,
    pub relocalized: Option<FrameRecord>,
    pub slices: Option<SliceResult>,
    pub errors: Vec<String>,
    pub exported: Vec<PathBuf>,
    pub tracker_done: bool,
    /// The keyboard-shortcut overlay is open.
    pub help: bool,
    /// The 3-D scene's submap (the last vertex predicted at), camera, the patch pixel marked, and whether the view
    /// spins, with the window's frame rate measured while it does.
    pub submap: Option<Arc<scene::SceneSubmap>>,
    /// The teach lidar points of a vertex, or why they could not be read (loaded when the scene shows them).
    pub teach_points: Option<(usize, Result<Arc<scene::TeachPoints>, String>)>,
    pub camera: scene::Camera,
    pub patch_pixel: Option<(usize, usize)>,
    pub scene_spin: bool,
    /// The camera is moving (spinning, or turned in the last [`SCENE_AT_REST_S`]): the scene draws its moving
    /// mesh.
    pub scene_moving: bool,
    pub scene_fps: Option<f64>,
    /// A second output folder's records of the sequence, drawn beside the shown ones: its name and records.
    pub comparison: Option<(String, BTreeMap<usize, FrameRecord>)>,
    /// Logged timings: the last UI frame's CPU time (drawing + applying commands), its running mean, and the time
    /// from the last parameter change to its prediction on screen (the preview, then every azimuth), s.
    pub ui_frame_s: f64,
    pub ui_frame_mean_s: f64,
    /// Window frames drawn since the start.
    pub ui_frames: u64,
    pub repredict_s: Option<f64>,
    pub repredict_full_s: Option<f64>,
    /// Seconds from opening the frame on screen (or the workspace, for the first) to each of its panels'
    /// arrivals: preview, prediction, submap, warped / coarse / complete slices, estimate.
    pub frame_timeline: Vec<(String, f64)>,
}

impl AppState {
    /// The submap mesh of the 3-D scene at rest for the frame on screen (display or full detail): what picking
    /// and the panel's notes see.
    pub fn scene_mesh(&self) -> Option<&Arc<scene::SubmapMesh>> {
        self.scene_mesh_when(false)
    }

    /// The submap mesh the 3-D scene draws now: a coarser one while the camera moves.
    pub fn scene_drawn_mesh(&self) -> Option<&Arc<scene::SubmapMesh>> {
        self.scene_mesh_when(self.scene_moving)
    }

    fn scene_mesh_when(&self, moving: bool) -> Option<&Arc<scene::SubmapMesh>> {
        let v = self.inspection.as_ref()?.vertex;
        Some(self.submap.as_ref().filter(|m| m.vertex == v)?.mesh(self.settings.scene.full_detail, moving))
    }

    /// The teach points the 3-D scene draws for the frame on screen, when it shows them.
    pub fn scene_teach_points(&self) -> Option<&Arc<scene::TeachPoints>> {
        let v = self.inspection.as_ref()?.vertex;
        match &self.teach_points {
            Some((k, Ok(p))) if *k == v && self.settings.scene.show_teach_points => Some(p),
            _ => None,
        }
    }

    pub fn pose_label(&self) -> &'static str {
        match self.records.get(&self.frame) {
            Some(r) if r.status.aligned() => "its estimate",
            Some(_) => "its prior (not aligned)",
            None => "ground truth (not localized yet)",
        }
    }

    /// The pose the current frame is shown at: the estimate when there is one (else ground truth, by the worker).
    pub fn shown_pose(&self) -> Option<(usize, DMat4)> {
        self.records.get(&self.frame).map(|r| (r.vertex, r.estimate_pose()))
    }

    /// The body velocity the shown frame's localization corrected its scan with, where it was not the
    /// odometry's (the motion check).
    pub fn shown_velocity(&self) -> Option<crate::se3::Vec6> {
        self.records.get(&self.frame).and_then(|r| r.velocity)
    }

    pub fn slice_markers(&self) -> SliceMarkers {
        let Some(s) = &self.slices else { return SliceMarkers { prior: None, truth: None } };
        let centre_inv = se3::inverse(&s.centre.1);
        let offset = |t: &DMat4| se3::se3_log(&(*t * centre_inv));
        let rec = self.records.get(&s.frame).filter(|r| r.vertex == s.centre.0);
        let prior = rec.map(|r| offset(&r.prior_pose()));
        let truth = rec.and_then(truth_pose).map(|t| offset(&t));
        SliceMarkers { prior, truth }
    }

    /// World xy of each localized frame's estimate.
    pub fn estimate_xy(&self) -> Vec<(f64, f64)> {
        self.xy_of(&self.records)
    }

    /// World xy of each of `records`' estimates.
    pub fn xy_of(&self, records: &BTreeMap<usize, FrameRecord>) -> Vec<(f64, f64)> {
        let Some(info) = &self.info else { return Vec::new() };
        records
            .values()
            .filter_map(|r| {
                let t_wv = info.vertex_poses.get(r.vertex)?;
                let p = se3::translation(&(*t_wv * se3::inverse(&r.estimate_pose())));
                Some((p.x, p.y))
            })
            .collect()
    }

    /// Height, roll and pitch of every localized frame's estimate and prior next to the ground truth (Fig. 7).
    pub fn tracking_rows(&self) -> Vec<crate::figures::panels::TrackingRow> {
        let Some(info) = &self.info else { return Vec::new() };
        let world = |vertex: usize, t_rv: &DMat4| {
            let t_wv = info.vertex_poses.get(vertex)?;
            Some(se3::z_roll_pitch(&(*t_wv * se3::inverse(t_rv) * info.t_radar_lidar)))
        };
        self.records
            .values()
            .filter_map(|r| {
                Some(crate::figures::panels::TrackingRow {
                    frame: r.frame,
                    estimate: world(r.vertex, &r.estimate_pose())?,
                    prior: world(r.vertex, &r.prior_pose()),
                    truth: info.gt_attitude.get(r.frame).copied().flatten(),
                })
            })
            .collect()
    }

    /// The prior and ground truth of the inspected frame's record, as `T_radar←vertex` of the inspection's vertex.
    pub fn scene_poses(&self) -> scene::ScenePoses {
        let (Some(fi), Some(info)) = (&self.inspection, &self.info) else { return Default::default() };
        let Some(r) = self.records.get(&fi.frame) else { return Default::default() };
        // T_r←v(fi) = T_r←v(r) · T_v(r)←w · T_w←v(fi)
        let to_fi = |t_rv: DMat4| {
            if r.vertex == fi.vertex {
                return Some(t_rv);
            }
            let (a, b) = (info.vertex_poses.get(r.vertex)?, info.vertex_poses.get(fi.vertex)?);
            Some(t_rv * se3::inverse(a) * *b)
        };
        let truth = truth_pose(r).and_then(to_fi);
        scene::ScenePoses { prior: to_fi(r.prior_pose()), truth }
    }

    pub fn errors_by_frame(&self) -> Vec<(usize, [f64; 6])> {
        errors_of(&self.records)
    }

    /// The compared folder's name and its per-frame errors.
    pub fn compared_errors(&self) -> Option<(&str, Vec<crate::figures::panels::FrameError>)> {
        self.comparison.as_ref().map(|(label, r)| (label.as_str(), errors_of(r)))
    }
}

/// A record's ground-truth `T_rv`: its estimate corrected by its recorded error (error = log(T̂·T_gt⁻¹)).
fn truth_pose(r: &FrameRecord) -> Option<DMat4> {
    let e = r.error?;
    let xi = [e[0], e[1], e[2], e[3].to_radians(), e[4].to_radians(), e[5].to_radians()];
    Some(se3::inverse(&se3::se3_exp(&xi)) * r.estimate_pose())
}

fn errors_of(records: &BTreeMap<usize, FrameRecord>) -> Vec<(usize, [f64; 6])> {
    records.values().filter_map(|r| r.error.map(|e| (r.frame, e))).collect()
}

/// GPU textures of the current frame, rebuilt when what they show changes.
#[derive(Default)]
pub struct Textures {
    pub measured: Option<TextureHandle>,
    pub predicted: Option<TextureHandle>,
    pub difference: Option<TextureHandle>,
    pub patch: Option<TextureHandle>,
    /// The 2-D cost slices' heatmaps, in the order of `SliceResult::slices_2d`.
    pub slices_2d: Vec<TextureHandle>,
    /// Where the measured, predicted and difference images were last drawn (for pointer tests and hit checks).
    pub scan_rects: [Option<egui::Rect>; 3],
    scans_key: Option<(u64, u32, bool)>,
    patch_key: Option<(u64, usize)>,
    slices_key: Option<u64>,
}

/// What the overlay shows: inspection, azimuth, marked pixel, options, whether the frame has its record.
type OverlayKey = (u64, usize, Option<(usize, usize)>, scene::SceneOptions, bool);

/// The 3-D scene's GPU-side inputs, rebuilt when what they show changes.
pub struct SceneCache {
    /// Whether the window's wgpu renderer carries the scene's (else why not).
    pub gpu: Result<(), String>,
    pub overlay: Option<(u64, Arc<scene::Overlay>)>,
    /// Where the scene was last drawn (for pointer tests).
    pub rect: Option<egui::Rect>,
    key: Option<OverlayKey>,
    next_id: u64,
}

impl Default for SceneCache {
    fn default() -> Self {
        SceneCache {
            gpu: Err("the 3-D scene needs the wgpu renderer, and this window has none".into()),
            overlay: None,
            rect: None,
            key: None,
            next_id: 0,
        }
    }
}

struct Screenshot {
    path: PathBuf,
    requested: bool,
    ready_frames: u32,
    /// The 3-D scene spun for its frame-rate measurement: since when, the window frames drawn since, and
    /// whether that is over.
    spin_since: Option<Instant>,
    spin_frames: u32,
    spun: bool,
    done: Arc<Mutex<Option<Result<(), String>>>>,
    waiting_for: Arc<Mutex<String>>,
}

/// A vertex's teach points being read on a thread of their own: where they will arrive, and its cancel flag
/// (raised when another vertex's are wanted, the scene stops showing them, or the workspace changes).
struct TeachPointsJob {
    vertex: usize,
    rx: std::sync::mpsc::Receiver<Result<scene::TeachPoints, String>>,
    progress: Arc<worker::JobProgress>,
}

impl Drop for TeachPointsJob {
    fn drop(&mut self) {
        self.progress.cancel.cancel();
    }
}

/// The viewer application.
pub struct ViewerApp {
    pub state: AppState,
    worker: Worker,
    textures: Textures,
    scene: SceneCache,
    /// The reading of a vertex's teach points, while it runs.
    teach_points_job: Option<TeachPointsJob>,
    /// The window's GPU (the 3-D scene's export renders on it), and whether it is a software renderer.
    gpu: Option<eframe::egui_wgpu::RenderState>,
    software_renderer: bool,
    last_spin_frame: Option<Instant>,
    dialogs: Box<dyn Dialogs>,
    sources: Sources,
    persist: bool,
    localize_all: bool,
    saved: Settings,
    inspection_id: u64,
    waiting: bool,
    last_play: Instant,
    screenshot: Option<Screenshot>,
    /// Set when a screenshot was written (or failed): read by `run` for the exit status.
    pub screenshot_result: Arc<Mutex<Option<Result<(), String>>>>,
    pending: Vec<Command>,
    params_changed_at: Option<Instant>,
    /// The first prediction after a parameter change has not arrived yet.
    repredict_pending: bool,
    slices_id: u64,
    frame_opened_at: Instant,
    /// Cost slices are being computed; they were cancelled as stale (the error that follows is not shown).
    slices_in_flight: bool,
    slices_cancelled: bool,
    /// When the 3-D scene's camera last moved: the background localization waits while it is being turned.
    scene_turned_at: Option<Instant>,
    tracker_held: bool,
}

impl ViewerApp {
    pub fn new(options: ViewerOptions, dialogs: Box<dyn Dialogs>) -> ViewerApp {
        let (settings, note, persist) = match options.settings.clone() {
            Some(s) => (s, None, false),
            None => {
                let (s, n) = Settings::load();
                (s, n, true)
            }
        };
        // With a screenshot to take, localize from the frame before it so that its estimate arrives soon.
        let first = if options.screenshot.is_some() { options.frame.saturating_sub(1) } else { 0 };
        let worker = Worker::start(options.sources.clone(), settings.config(), first, options.localize_all);
        let result = Arc::new(Mutex::new(None));
        let mut app = ViewerApp {
            state: AppState {
                settings: settings.clone(),
                info: None,
                frame: options.frame,
                azimuth: 0,
                playing: false,
                records: BTreeMap::new(),
                inspection: None,
                previous_cost: None,
                relocalized: None,
                slices: None,
                errors: note.into_iter().collect(),
                exported: Vec::new(),
                tracker_done: !options.localize_all,
                help: false,
                submap: None,
                teach_points: None,
                camera: scene::Camera::default(),
                patch_pixel: None,
                scene_spin: false,
                scene_moving: false,
                scene_fps: None,
                comparison: None,
                ui_frame_s: 0.0,
                ui_frame_mean_s: 0.0,
                ui_frames: 0,
                repredict_s: None,
                repredict_full_s: None,
                frame_timeline: Vec::new(),
            },
            worker,
            textures: Textures::default(),
            scene: SceneCache::default(),
            teach_points_job: None,
            gpu: None,
            software_renderer: false,
            last_spin_frame: None,
            dialogs,
            sources: options.sources.clone(),
            persist,
            localize_all: options.localize_all,
            saved: settings,
            inspection_id: 0,
            waiting: false,
            last_play: Instant::now(),
            screenshot: options.screenshot.map(|path| Screenshot {
                path,
                requested: false,
                ready_frames: 0,
                spin_since: None,
                spin_frames: 0,
                spun: false,
                waiting_for: options.screenshot_waiting.clone(),
                done: result.clone(),
            }),
            screenshot_result: result,
            pending: Vec::new(),
            params_changed_at: None,
            repredict_pending: false,
            slices_id: 0,
            frame_opened_at: Instant::now(),
            slices_in_flight: false,
            slices_cancelled: false,
            scene_turned_at: None,
            tracker_held: false,
        };
        app.state.azimuth = 100;
        app
    }

    /// Gives the 3-D scene the window's GPU: its renderer goes into egui's callback resources. Without one (a
    /// window on another renderer) the scene panel says so and the others work as before.
    pub fn attach_gpu(&mut self, render_state: Option<&eframe::egui_wgpu::RenderState>) {
        match render_state {
            Some(rs) => {
                self.software_renderer = rs.adapter.get_info().device_type == wgpu::DeviceType::Cpu;
                scene::gpu::install(rs);
                self.gpu = Some(rs.clone());
                self.scene.gpu = Ok(());
            }
            None => self.scene.gpu = Err("no wgpu render state in this window: the 3-D scene is off".into()),
        }
    }

    pub fn scene(&self) -> &SceneCache {
        &self.scene
    }

    /// Inspections of a frame received so far (previews and full predictions).
    pub fn inspections(&self) -> u64 {
        self.inspection_id
    }

    /// Images of the 3-D scene the window's GPU has rendered (an unchanged scene is not rendered again).
    pub fn scene_renders(&self) -> u64 {
        let Some(gpu) = &self.gpu else { return 0 };
        gpu.renderer.read().callback_resources.get::<scene::gpu::SceneRenderer>().map_or(0, |r| r.renders)
    }

    /// Queues a command as if a menu, key or button had sent it (tests drive the app this way too).
    pub fn send(&mut self, c: Command) {
        self.pending.push(c);
    }

    /// Whether a frame job (prediction, slices, re-localization) is running.
    pub fn busy(&self) -> bool {
        self.waiting
    }

    pub fn textures(&self) -> &Textures {
        &self.textures
    }

    fn request_inspection(&mut self) {
        if self.state.info.is_none() {
            return;
        }
        let config = self.state.settings.config();
        let _ = self.worker.requests.send(Request::Inspect {
            frame: self.state.frame,
            pose: self.state.shown_pose(),
            velocity: self.state.shown_velocity(),
            config,
            preview_stride: self.state.settings.preview_stride.max(1),
        });
        self.waiting = true;
    }

    /// Notes when a panel of the frame on screen arrived (see [`AppState::frame_timeline`]).
    fn arrived(&mut self, what: impl Into<String>) {
        let t = self.frame_opened_at.elapsed().as_secs_f64();
        self.state.frame_timeline.push((what.into(), t));
    }

    /// Drains the worker's replies into the state.
    fn poll(&mut self) {
        while let Ok(reply) = self.worker.replies.try_recv() {
            match reply {
                Reply::Ready(info) => {
                    self.state.frame = self.state.frame.min(info.frames.saturating_sub(1));
                    self.state.info = Some(*info);
                    self.frame_opened_at = Instant::now();
                    self.state.frame_timeline.clear();
                    self.request_inspection();
                }
                Reply::Inspection(fi) => {
                    // Whatever the cancelled slices were doing has ended by now.
                    self.slices_cancelled = false;
                    if fi.frame == self.state.frame {
                        if self.state.inspection.as_ref().is_some_and(|old| old.frame != fi.frame) {
                            self.state.previous_cost = None;
                        }
                        self.state.azimuth = self.state.azimuth.min(fi.azimuths().saturating_sub(1));
                        let full = fi.preview_stride == 1;
                        let first_full = full && !self.state.frame_timeline.iter().any(|(w, _)| *w == "prediction");
                        if first_full {
                            self.arrived("prediction");
                        } else if !full && self.state.frame_timeline.is_empty() {
                            self.arrived("preview");
                        }
                        self.state.inspection = Some(*fi);
                        self.inspection_id += 1;
                        // A preview is followed by the full prediction: the job is still running.
                        self.waiting = !full;
                        if let Some(t) = self.params_changed_at {
                            let s = t.elapsed().as_secs_f64();
                            if self.repredict_pending {
                                self.state.repredict_s = Some(s);
                                self.repredict_pending = false;
                            }
                            if full {
                                self.state.repredict_full_s = Some(s);
                                self.params_changed_at = None;
                            }
                        }
                        // Asked for as the prediction they start from lands, not a window frame later (one
                        // frame with new scan textures costs the software renderer about half a second).
                        self.screenshot_slices();
                    }
                }
                Reply::Slices { frame, slices, slices_2d, centre, complete } => {
                    if frame == self.state.frame {
                        let model_pass = slices.iter().filter(|s| !s.warped).map(|s| s.azimuth_stride).min();
                        self.arrived(match (complete, model_pass) {
                            (true, _) => "slices".into(),
                            (false, Some(n)) => format!("slices, {}", crate::localize::slices::how_computed(false, n)),
                            (false, None) => "slices, warped".into(),
                        });
                    }
                    self.state.slices = Some(SliceResult { frame, slices, slices_2d, centre });
                    self.slices_id += 1;
                    // The warped slices come first; the model's passes, from fewer azimuths to all, follow in the same
                    // job.
                    self.waiting = !complete;
                    self.slices_in_flight = !complete;
                }
                Reply::Record(r) => {
                    let current = r.frame == self.state.frame;
                    if current && !self.state.records.contains_key(&r.frame) {
                        self.arrived("estimate");
                    }
                    self.state.records.insert(r.frame, *r);
                    // The frame on screen was shown at ground truth: show it at its estimate now.
                    if current {
                        self.request_inspection();
                    }
                }
                Reply::Comparison { label, records } => {
                    self.state.comparison = Some((label, records.into_iter().map(|r| (r.frame, r)).collect()));
                }
                Reply::Submap(m) => {
                    self.arrived("submap");
                    self.state.submap = Some(m);
                }
                Reply::Relocalized(r) => {
                    self.state.relocalized = Some(*r);
                    self.waiting = false;
                }
                Reply::Error(e) => {
                    // The slices this app cancelled itself (a new frame or parameter) are no error to show, and
                    // the job that replaced them is still running.
                    if std::mem::take(&mut self.slices_cancelled) && e.contains("cancelled") {
                        continue;
                    }
                    self.state.errors.push(e);
                    self.slices_in_flight = false;
                    self.waiting = false;
                }
                Reply::TrackerDone => self.state.tracker_done = true,
            }
        }
    }

    /// Stops the cost slices being computed: a new frame or parameter makes them stale.
    fn cancel_stale_slices(&mut self) {
        if self.slices_in_flight {
            self.worker.frame_job.cancel.cancel();
            self.slices_in_flight = false;
            self.slices_cancelled = true;
        }
    }

    fn set_frame(&mut self, k: usize) {
        let n = self.state.info.as_ref().map_or(0, |i| i.frames);
        let k = k.min(n.saturating_sub(1));
        if k != self.state.frame {
            self.cancel_stale_slices();
            self.state.frame = k;
            self.frame_opened_at = Instant::now();
            self.state.frame_timeline.clear();
            self.state.previous_cost = None;
            self.state.relocalized = None;
            self.request_inspection();
        }
    }

    fn apply(&mut self, c: Command) {
        match c {
            Command::Step(d) => self.set_frame((self.state.frame as i64 + d).max(0) as usize),
            Command::SetFrame(k) => self.set_frame(k),
            Command::TogglePlay => self.state.playing = !self.state.playing,
            Command::ToggleHelp => self.state.help = !self.state.help,
            Command::SelectAzimuth(a) => self.state.azimuth = a,
            Command::PickPatchPixel(p) => self.state.patch_pixel = p,
            Command::SetSceneCamera(c) => {
                self.state.camera = c;
                self.scene_turned_at = Some(Instant::now());
            }
            Command::SetSceneOptions(o) => self.state.settings.scene = o,
            Command::ToggleSceneSpin => {
                self.state.scene_spin = !self.state.scene_spin;
                self.last_spin_frame = None;
            }
            Command::AutoRange => {
                if let Some(fi) = &self.state.inspection {
                    self.state.settings.colour_max = crate::figures::panels::auto_range(fi);
                }
            }
            Command::ToggleCartesian => self.state.settings.cartesian = !self.state.settings.cartesian,
            Command::ParamsChanged => {
                self.cancel_stale_slices();
                self.params_changed_at = Some(Instant::now());
                self.repredict_pending = true;
                self.state.previous_cost = self.state.inspection.as_ref().map(|i| i.cost.radar);
                self.request_inspection();
            }
            Command::Relocalize => {
                let config = self.state.settings.config();
                let frame = self.state.frame;
                // The records just before the frame, consecutive, oldest first.
                let mut previous: Vec<_> = (1..=crate::localize::Tracker::history_needed(&config))
                    .map_while(|back| frame.checked_sub(back).and_then(|k| self.state.records.get(&k)).cloned())
                    .collect();
                previous.reverse();
                let _ = self.worker.requests.send(Request::Relocalize { frame, previous, config });
                self.waiting = true;
            }
            Command::ComputeSlices => {
                self.slices_in_flight = true;
                // The prediction on screen, when it is this frame's at the current parameters, is the warped
                // slices' centre: they start from it instead of predicting it again.
                let current = self.state.inspection.as_ref().filter(|fi| {
                    fi.frame == self.state.frame && fi.preview_stride == 1 && self.params_changed_at.is_none()
                });
                let pose = current.map(|fi| (fi.vertex, fi.pose)).or(self.state.shown_pose());
                let known = current.map(|fi| Arc::new(fi.predicted.clone()));
                let _ = self.worker.requests.send(Request::Slices {
                    frame: self.state.frame,
                    pose,
                    velocity: self.state.shown_velocity(),
                    config: self.state.settings.config(),
                    steps: self.state.settings.slice_steps,
                    pairs: self.state.settings.slice_pairs.clone(),
                    steps_2d: self.state.settings.slice_steps_2d,
                    on_model: self.state.settings.slices_on_model,
                    pass: worker::SlicePass::Warped(known),
                });
                self.waiting = true;
            }
            Command::ToggleSlicesOnModel => {
                self.state.settings.slices_on_model = !self.state.settings.slices_on_model;
            }
            Command::ToggleSlicePair(pair) => {
                let pairs = &mut self.state.settings.slice_pairs;
                match pairs.iter().position(|p| *p == pair) {
                    Some(k) => {
                        pairs.remove(k);
                    }
                    None => pairs.push(pair),
                }
            }
            Command::CancelFrameJob => self.worker.frame_job.cancel.cancel(),
            Command::CancelTracker => self.worker.tracker_job.cancel.cancel(),
            Command::Export(kind, path) => {
                let name = format!("{}-frame{:04}-{}.png", self.sequence_name(), self.state.frame, kind.name());
                let path = match path {
                    Some(p) => Some(p),
                    None => self.dialogs.save_file("Export panel", &name),
                };
                if let Some(p) = path {
                    match self.export(kind, &p) {
                        Ok(()) => {
                            self.state.settings.last_export_dir = p.parent().map(Path::to_path_buf);
                            self.state.exported.push(p);
                        }
                        Err(e) => self.state.errors.push(format!("export {}: {e}", p.display())),
                    }
                }
            }
            Command::OpenData
            | Command::OpenSequence(_)
            | Command::OpenResults(_)
            | Command::OpenComparison(_)
            | Command::OpenMap
            | Command::OpenModel
            | Command::OpenOutOfPlaneModel
            | Command::ClearOutOfPlaneModel => self.open(c),
            Command::UsePreset(preset) => {
                self.state.settings.localize = crate::localize::LocalizeConfig::preset(preset);
                self.apply(Command::ParamsChanged);
            }
            Command::SaveConfig(path) => {
                let path =
                    path.or_else(|| self.dialogs.save_file("Save the localization configuration", "localize.json"));
                if let Some(p) = path
                    && let Err(e) = save_config(&self.state.settings.config(), &p)
                {
                    self.state.errors.push(e);
                }
            }
            Command::LoadConfig(path) => {
                let path = path.or_else(|| self.dialogs.pick_file("Load a localization configuration", &["json"]));
                if let Some(p) = path {
                    // Laid over the `best` preset, as `drlisa localize --config FILE` does.
                    match crate::localize::LocalizeConfig::default().overlay_file(&p) {
                        Ok(cfg) => {
                            if let Some(f) = cfg.filter {
                                self.state.settings.filter = f;
                            }
                            self.state.settings.localize = crate::localize::LocalizeConfig { filter: None, ..cfg };
                            self.apply(Command::ParamsChanged);
                        }
                        Err(e) => self.state.errors.push(e),
                    }
                }
            }
        }
    }

    fn sequence_name(&self) -> String {
        self.state.info.as_ref().map_or("drlisa".into(), |i| i.sequence.clone())
    }

    /// Changes the sources (a dialog's pick, or dropping the out-of-plane model) and restarts the workspace on them.
    fn open(&mut self, c: Command) {
        let mut s = self.sources.clone();
        match c {
            Command::OpenData => match self.dialogs.pick_folder("Open a sequence or dataset root") {
                Some(p) => {
                    s.data = Some(p);
                    s.sequence = None;
                }
                None => return,
            },
            Command::OpenSequence(name) => {
                if s.sequence.as_deref() == Some(name.as_str()) && self.state.info.is_some() {
                    return;
                }
                // A lone sequence folder, or the demo in its cache folder: open the root it lies in, with the
                // map that is open.
                let lone = s.data.as_ref().is_none_or(|d| d.join("radar").is_dir());
                if let Some(info) = self.state.info.as_ref().filter(|_| lone) {
                    s.data = info.root.clone();
                    s.map = Some(info.map.clone());
                }
                s.sequence = Some(name);
            }
            Command::OpenResults(dir) => {
                match dir.or_else(|| self.dialogs.pick_folder("Open a `drlisa localize` output folder")) {
                    Some(p) => s.results = Some(p),
                    None => return,
                }
            }
            Command::OpenComparison(dir) => {
                match dir.or_else(|| self.dialogs.pick_folder("Compare with a `drlisa localize` output folder")) {
                    Some(p) => s.compare = Some(p),
                    None => return,
                }
            }
            Command::OpenMap => match self.dialogs.pick_folder("Open a submap folder (map.json)") {
                Some(p) => s.map = Some(p),
                None => return,
            },
            Command::OpenOutOfPlaneModel => {
                match self.dialogs.pick_file("Open the z, roll, pitch model (planar warp)", &["safetensors"]) {
                    Some(p) => s.out_of_plane_model = Some(p),
                    None => return,
                }
            }
            Command::ClearOutOfPlaneModel => {
                if s.out_of_plane_model.take().is_none() {
                    return;
                }
            }
            _ => match self.dialogs.pick_file("Open a forward model", &["safetensors"]) {
                Some(p) => s.model = Some(p),
                None => return,
            },
        }
        if s.data.is_some() != s.map.is_some() {
            // Wait for the other half before restarting.
            self.sources = s;
            self.state.errors.push("open both a sequence (File > Open data) and its map (File > Open map)".into());
            return;
        }
        self.worker.tracker_job.cancel.cancel();
        self.sources = s.clone();
        self.worker = Worker::start(s, self.state.settings.config(), 0, self.localize_all);
        self.tracker_held = false;
        self.state.info = None;
        self.state.records.clear();
        self.state.comparison = None;
        self.state.inspection = None;
        self.state.slices = None;
        self.state.tracker_done = false;
        self.textures = Textures::default();
        self.scene = SceneCache { gpu: self.scene.gpu.clone(), ..SceneCache::default() };
        self.state.submap = None;
        self.state.teach_points = None;
        self.teach_points_job = None;
    }

    /// Writes a panel from core data (PNG or SVG by extension) and a JSON sidecar of what it shows.
    pub fn export(&self, kind: PanelKind, path: &Path) -> Result<(), String> {
        use crate::figures::{self, panels as fp};
        let s = &self.state;
        let (w, h) = (s.settings.export_width.max(64), s.settings.export_height.max(64));
        let fi = s.inspection.as_ref();
        let need = || fi.ok_or_else(|| "the frame is not computed yet".to_string());
        let io = |e: std::io::Error| e.to_string();
        match kind {
            PanelKind::Scans => {
                figures::save_raster(&fp::scan_triptych(need()?, s.settings.colour_max, s.azimuth, w, h), path)
                    .map_err(io)?
            }
            PanelKind::Patch => {
                let fi = need()?;
                let a = s.azimuth.min(fi.azimuths().saturating_sub(1));
                let scale = (w.min(h) / fi.patches.size as u32).max(1);
                figures::save_raster(
                    &figures::range_patch(fi.patches.patch(a), fi.patches.size, figures::PATCH_COLOUR_MAX_M, scale),
                    path,
                )
                .map_err(io)?
            }
            PanelKind::Waveform => {
                figures::save_plot(&fp::waveform_plot(need()?, s.azimuth), path, w, h).map_err(io)?
            }
            PanelKind::Cost => {
                let sl = s.slices.as_ref().ok_or("no cost slices computed for this frame")?;
                let m = s.slice_markers();
                let mut plots: Vec<_> = sl
                    .slices
                    .iter()
                    .map(|x| fp::cost_plot(x, m.prior.map(|p| p[x.axis]), m.truth.map(|t| t[x.axis])))
                    .collect();
                let pair = |v: Option<[f64; 6]>, (a, b): (usize, usize)| v.map(|v| (v[a], v[b]));
                plots.extend(
                    sl.slices_2d.iter().map(|x| fp::slice_2d_plot(x, pair(m.prior, x.axes), pair(m.truth, x.axes))),
                );
                figures::save_plot_grid(&plots, 3, path, w, h).map_err(io)?
            }
            PanelKind::Trajectory => {
                let info = s.info.as_ref().ok_or("no data open")?;
                let gt: Vec<_> = info.gt_xy.iter().flatten().copied().collect();
                figures::save_plot(&fp::trajectory_plot(&gt, &info.odometry_xy, &s.estimate_xy()), path, w, h)
                    .map_err(io)?
            }
            PanelKind::Tracking => {
                let rows = s.tracking_rows();
                let plots: Vec<_> = (0..3).map(|k| fp::tracking_plot(&rows, k)).collect();
                figures::save_plot_grid(&plots, 1, path, w, h).map_err(io)?
            }
            PanelKind::Scene => {
                if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg")) {
                    return Err("the 3-D scene exports as PNG only".into());
                }
                self.scene_image(w, h)?.save(path).map_err(|e| e.to_string())?
            }
            PanelKind::Errors => {
                let e = s.errors_by_frame();
                let other = s.compared_errors();
                let other = other.as_ref().map(|(l, e)| (*l, e.as_slice()));
                let plots = [fp::error_plot(&e, other, false), fp::error_plot(&e, other, true)];
                figures::save_plot_grid(&plots, 1, path, w, h).map_err(io)?
            }
        }
        let sidecar = serde_json::json!({
            "panel": kind,
            "sequence": self.sequence_name(),
            "frame": s.frame,
            "azimuth": s.azimuth,
            "radar_us": fi.map(|f| f.radar_us),
            "pose_t_radar_vertex": fi.map(|f| se3::to_rows4(&f.pose)),
            "vertex": fi.map(|f| f.vertex),
            "settings": s.settings,
            "size": [w, h],
        });
        let side = path.with_extension(format!("{}.json", path.extension().and_then(|e| e.to_str()).unwrap_or("png")));
        std::fs::write(&side, serde_json::to_string_pretty(&sidecar).unwrap_or_default())
            .map_err(|e| format!("{}: {e}", side.display()))
    }

    /// Rebuilds the 3-D scene's overlay when the frame, azimuth, marked pixel, options or record changed; starts
    /// reading the vertex's teach points when the scene shows them.
    fn update_scene(&mut self) {
        self.update_teach_points();
        let Some(fi) = &self.state.inspection else {
            self.scene.overlay = None;
            return;
        };
        let s = &self.state;
        let key = (self.inspection_id, s.azimuth, s.patch_pixel, s.settings.scene, s.records.contains_key(&fi.frame));
        if self.scene.key == Some(key) {
            return;
        }
        let o = scene::overlay(fi, s.azimuth, s.patch_pixel, &s.scene_poses(), &s.settings.scene);
        self.scene.next_id += 1;
        self.scene.overlay = Some((self.scene.next_id, Arc::new(o)));
        self.scene.key = Some(key);
    }

    /// The teach points of the vertex on screen, read on a thread of their own (tens of lidar scans) when the
    /// scene shows them.
    fn update_teach_points(&mut self) {
        if let Some(job) = &self.teach_points_job
            && let Ok(r) = job.rx.try_recv()
        {
            self.state.teach_points = Some((job.vertex, r.map(Arc::new)));
            self.teach_points_job = None;
        }
        let (Some(fi), Some(info)) = (&self.state.inspection, &self.state.info) else { return };
        let v = fi.vertex;
        let have = self.state.teach_points.as_ref().is_some_and(|(k, _)| *k == v);
        if !self.state.settings.scene.show_teach_points || have {
            // Dropping a running job cancels it.
            self.teach_points_job = None;
            return;
        }
        if self.teach_points_job.as_ref().is_some_and(|j| j.vertex == v) {
            return;
        }
        let (map, roots) = (info.map.clone(), info.root.iter().cloned().collect::<Vec<_>>());
        let (tx, rx) = std::sync::mpsc::channel();
        let progress = Arc::new(worker::JobProgress::default());
        let flag = progress.clone();
        let spawned = std::thread::Builder::new().name("teach points".into()).spawn(move || {
            let r = scene::TeachPoints::load(&map, &roots, v, &*flag);
            // A cancelled read has nobody waiting for it.
            if !crate::progress::Progress::cancelled(&*flag) {
                let _ = tx.send(r);
            }
        });
        match spawned {
            // Replacing a running job (another vertex's) cancels it.
            Ok(_) => self.teach_points_job = Some(TeachPointsJob { vertex: v, rx, progress }),
            Err(e) => self.state.teach_points = Some((v, Err(format!("could not start reading them: {e}")))),
        }
    }

    /// Renders the 3-D scene at the export size, on the window's GPU or a device of its own.
    fn scene_image(&self, w: u32, h: u32) -> Result<image::RgbaImage, String> {
        self.state.inspection.as_ref().ok_or("the frame is not computed yet")?;
        let (_, overlay) = self.scene.overlay.as_ref().ok_or("the frame is not computed yet")?;
        let own;
        let (device, queue) = match &self.gpu {
            Some(rs) => (&rs.device, &rs.queue),
            None => {
                own = scene::gpu::headless_device()?;
                (&own.0, &own.1)
            }
        };
        let mut r = scene::gpu::SceneRenderer::new(device, queue, None);
        r.set_mesh(device, self.state.scene_mesh().map(|m| &**m));
        r.set_points(device, self.state.scene_teach_points().map(|p| &**p));
        r.set_overlay(device, 1, overlay);
        let view_proj = self.state.camera.view_proj(w as f32 / h as f32, overlay.radar, overlay.beam);
        let view = scene::gpu::View {
            view_proj,
            radar: overlay.radar,
            colour_by_range: self.state.settings.scene.colour_by_range,
            size: [w, h],
        };
        r.render_image(device, queue, &view)
    }

    fn update_textures(&mut self, ctx: &egui::Context) {
        if let Some(sl) = &self.state.slices
            && self.textures.slices_key != Some(self.slices_id)
        {
            self.textures.slices_2d = sl
                .slices_2d
                .iter()
                .enumerate()
                .filter_map(|(k, s2)| {
                    let img = crate::figures::panels::slice_2d_plot(s2, None, None).heatmap?.image;
                    let c = egui::ColorImage::from_rgb([img.width() as usize, img.height() as usize], img.as_raw());
                    Some(ctx.load_texture(format!("slice2d-{k}"), c, egui::TextureOptions::NEAREST))
                })
                .collect();
            self.textures.slices_key = Some(self.slices_id);
        }
        let Some(fi) = &self.state.inspection else { return };
        let key = (self.inspection_id, self.state.settings.colour_max.to_bits(), self.state.settings.cartesian);
        if self.textures.scans_key != Some(key) {
            let imgs = crate::figures::panels::scan_images(
                fi,
                self.state.settings.colour_max,
                self.state.settings.cartesian.then_some(600),
            );
            let max_side = ctx.input(|i| i.max_texture_side);
            let tex = |name: &str, img: &image::RgbImage| {
                // Zero's colour: black-ish for the scans, white for the difference.
                let zero = if name == "difference" { colormap::diverging(0.0) } else { colormap::intensity(0.0) };
                let img = fit_texture(img, max_side, zero);
                let c = egui::ColorImage::from_rgb([img.width() as usize, img.height() as usize], img.as_raw());
                ctx.load_texture(name, c, egui::TextureOptions::LINEAR)
            };
            self.textures.measured = Some(tex("measured", &imgs[0]));
            self.textures.predicted = Some(tex("predicted", &imgs[1]));
            self.textures.difference = Some(tex("difference", &imgs[2]));
            self.textures.scans_key = Some(key);
        }
        let a = self.state.azimuth.min(fi.azimuths().saturating_sub(1));
        if self.textures.patch_key != Some((self.inspection_id, a)) {
            let img = crate::figures::range_patch(
                fi.patches.patch(a),
                fi.patches.size,
                crate::figures::PATCH_COLOUR_MAX_M,
                4,
            );
            let c = egui::ColorImage::from_rgb([img.width() as usize, img.height() as usize], img.as_raw());
            self.textures.patch = Some(ctx.load_texture("patch", c, egui::TextureOptions::NEAREST));
            self.textures.patch_key = Some((self.inspection_id, a));
        }
    }

    /// The keys of [`command::SHORTCUTS`] as commands.
    fn keyboard(&mut self, ctx: &egui::Context) {
        let (left, right, space, shift) = ctx.input(|i| {
            (
                i.key_pressed(egui::Key::ArrowLeft),
                i.key_pressed(egui::Key::ArrowRight),
                i.key_pressed(egui::Key::Space),
                i.modifiers.shift,
            )
        });
        let (home, end, help, escape) = ctx.input(|i| {
            (
                i.key_pressed(egui::Key::Home),
                i.key_pressed(egui::Key::End),
                i.key_pressed(egui::Key::Questionmark),
                i.key_pressed(egui::Key::Escape),
            )
        });
        if home {
            self.pending.push(Command::SetFrame(0));
        }
        if end {
            self.pending.push(Command::SetFrame(usize::MAX));
        }
        if help || (escape && self.state.help) {
            self.pending.push(Command::ToggleHelp);
        }
        let step = if shift { 10 } else { 1 };
        if left {
            self.pending.push(Command::Step(-step));
        }
        if right {
            self.pending.push(Command::Step(step));
        }
        if space {
            self.pending.push(Command::TogglePlay);
        }
    }

    fn menu(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.button("Open data…").clicked() {
                    self.pending.push(Command::OpenData);
                }
                if ui.button("Open map…").clicked() {
                    self.pending.push(Command::OpenMap);
                }
                if ui
                    .button("Open localization results…")
                    .on_hover_text("a `drlisa localize --out` folder: its estimates are shown, not recomputed")
                    .clicked()
                {
                    self.pending.push(Command::OpenResults(None));
                }
                if ui
                    .button("Compare with results…")
                    .on_hover_text("a second `drlisa localize --out` folder: its errors and track beside these")
                    .clicked()
                {
                    self.pending.push(Command::OpenComparison(None));
                }
                if ui.button("Open model…").clicked() {
                    self.pending.push(Command::OpenModel);
                }
                if ui
                    .button("Open z, roll, pitch model…")
                    .on_hover_text("the planar warp's out-of-plane stage")
                    .clicked()
                {
                    self.pending.push(Command::OpenOutOfPlaneModel);
                }
                ui.separator();
                ui.menu_button("Localization configuration", |ui| {
                    for p in crate::localize::Preset::ALL {
                        if ui.button(format!("{p} preset")).clicked() {
                            self.pending.push(Command::UsePreset(p));
                        }
                    }
                    if ui.button("Save…").on_hover_text("the JSON `drlisa localize --config` reads").clicked() {
                        self.pending.push(Command::SaveConfig(None));
                    }
                    if ui.button("Load…").clicked() {
                        self.pending.push(Command::LoadConfig(None));
                    }
                });
                ui.separator();
                ui.menu_button("Export", |ui| {
                    ui.horizontal(|ui| {
                        let set = &mut self.state.settings;
                        ui.label("size");
                        ui.add(egui::DragValue::new(&mut set.export_width).range(64..=8000).suffix(" px"));
                        ui.label("×");
                        ui.add(egui::DragValue::new(&mut set.export_height).range(64..=8000).suffix(" px"));
                    });
                    for k in PanelKind::ALL {
                        if ui.button(format!("{}…", k.name())).clicked() {
                            self.pending.push(Command::Export(k, None));
                        }
                    }
                });
            });
            if let Some(info) = &self.state.info {
                ui.menu_button("Sequence", |ui| {
                    for e in &info.sequences {
                        let mark = if e.name == info.sequence { "(open) " } else { "" };
                        let what = match (e.teach, e.localized) {
                            (true, _) => ", teach",
                            (false, true) => ", localized",
                            (false, false) => "",
                        };
                        let label = format!("{mark}{} ({} frames{what})", e.name, e.frames);
                        let hover =
                            if e.teach { "the map's teach drive: not localized against itself" } else { "open it" };
                        if ui.add_enabled(!e.teach, egui::Button::new(label)).on_hover_text(hover).clicked() {
                            self.pending.push(Command::OpenSequence(e.name.clone()));
                        }
                    }
                });
            }
            ui.menu_button("View", |ui| {
                if ui.button("Cartesian / polar").clicked() {
                    self.pending.push(Command::ToggleCartesian);
                }
                if ui.button("Auto colour range").clicked() {
                    self.pending.push(Command::AutoRange);
                }
            });
            ui.menu_button("Help", |ui| {
                if ui.button("Keyboard shortcuts (?)").clicked() {
                    self.pending.push(Command::ToggleHelp);
                }
            });
        });
    }

    fn jobs(&mut self, ui: &mut egui::Ui) {
        let w = &self.worker;
        if self.state.info.is_none() {
            ui.horizontal(|ui| {
                ui.label(format!("setting up: {}", w.setup.stage()));
                ui.add(egui::ProgressBar::new(w.setup.fraction()).desired_width(300.0).show_percentage());
            });
        }
        if self.waiting {
            ui.horizontal(|ui| {
                ui.label(w.frame_job.stage());
                ui.add(egui::ProgressBar::new(w.frame_job.fraction()).desired_width(200.0).show_percentage());
                if ui.button("cancel").clicked() {
                    self.pending.push(Command::CancelFrameJob);
                }
            });
        }
        if self.state.info.is_some() && !self.state.tracker_done {
            ui.horizontal(|ui| {
                ui.label(w.tracker_job.stage());
                ui.add(egui::ProgressBar::new(w.tracker_job.fraction()).desired_width(200.0).show_percentage());
                if ui.button("stop localizing").clicked() {
                    self.pending.push(Command::CancelTracker);
                }
            });
        }
        if let Some(dir) = self.state.info.as_ref().and_then(|i| i.results.as_ref()) {
            ui.label(format!("estimates loaded from {} ({} frames)", dir.display(), self.state.records.len()));
        }
        let mut dismiss = None;
        for (k, e) in self.state.errors.iter().enumerate() {
            ui.horizontal(|ui| {
                ui.colored_label(egui::Color32::from_rgb(220, 50, 50), format!("error: {e}"));
                if ui.small_button("dismiss").clicked() {
                    dismiss = Some(k);
                }
            });
        }
        if let Some(k) = dismiss {
            self.state.errors.remove(k);
        }
        ui.horizontal(|ui| {
            ui.small(format!("UI {:.1} ms/frame", 1e3 * self.state.ui_frame_mean_s));
            if let Some(t) = self.state.repredict_s {
                let full = self.state.repredict_full_s.map_or(String::new(), |f| format!(", every azimuth {f:.2} s"));
                ui.small(format!("· last parameter change to prediction: first view {t:.2} s{full}"));
            }
            if !self.state.frame_timeline.is_empty() {
                ui.small(format!("· this frame's panels after {}", timeline(&self.state.frame_timeline)));
            }
            if let Some(p) = self.state.exported.last() {
                ui.small(format!("· exported {}", p.display()));
            }
        });
    }

    fn relocalized(&self, ui: &mut egui::Ui) {
        let Some(r) = &self.state.relocalized else { return };
        let before = self.state.records.get(&r.frame);
        let fmt = |e: Option<[f64; 6]>| {
            e.map_or("—".into(), |e| format!("x {:+.3} y {:+.3} z {:+.3} m, yaw {:+.3}°", e[0], e[1], e[2], e[5]))
        };
        ui.label(format!("re-localized frame {}: {} ({} evaluations)", r.frame, r.status.name(), r.evaluations));
        ui.small(format!("before: {}", fmt(before.and_then(|b| b.error))));
        ui.small(format!("after:  {}", fmt(r.error)));
    }

    /// A screenshot waits for every panel, the cost slices too: they are asked for once the frame's full
    /// prediction is in and none are on screen or on their way.
    fn screenshot_slices(&mut self) {
        let s = &self.state;
        let predicted = s.inspection.as_ref().is_some_and(|i| i.frame == s.frame && i.preview_stride == 1);
        if self.screenshot.is_some()
            && s.info.is_some()
            && predicted
            && s.slices.is_none()
            && !self.waiting
            && !self.slices_in_flight
        {
            self.apply(Command::ComputeSlices);
        }
    }

    fn screenshot_step(&mut self, ctx: &egui::Context) {
        self.screenshot_slices();
        let Some(shot) = &mut self.screenshot else { return };
        let s = &self.state;
        let failed = !s.errors.is_empty() && s.info.is_none();
        let conditions = [
            ("the workspace", s.info.is_some()),
            (
                "the frame's prediction",
                s.inspection.as_ref().is_some_and(|i| i.frame == s.frame && i.preview_stride == 1),
            ),
            ("the cost slices", s.slices.as_ref().is_some_and(|x| x.frame == s.frame)),
            ("the frame's estimate", s.tracker_done || s.records.contains_key(&s.frame)),
            ("the frame job", !self.waiting),
            ("the scan images", self.textures.measured.is_some()),
            (
                "the 3-D scene's submap",
                self.scene.gpu.is_err()
                    || s.submap.as_ref().zip(s.inspection.as_ref()).is_some_and(|(m, i)| m.vertex == i.vertex),
            ),
        ];
        let missing: Vec<&str> = conditions.iter().filter(|c| !c.1).map(|c| c.0).collect();
        if let Ok(mut w) = shot.waiting_for.lock() {
            *w = missing.join(", ");
            if !s.errors.is_empty() {
                *w += &format!(" (the window shows: {})", s.errors.join("; "));
            }
        }
        let ready = failed || missing.is_empty();
        if !ready {
            shot.ready_frames = 0;
            return;
        }
        shot.ready_frames += 1;
        if shot.requested {
            return;
        }
        // Everything is in: the frames before the shot follow one another, not the busy once-a-second repaint.
        ctx.request_repaint();
        if shot.ready_frames < 3 {
            return;
        }
        // Before the shot, the 3-D scene spins for two seconds: the window's frame rate while it re-renders the
        // scene every frame is printed (the measurement of docs/viewer.md), then the view goes back.
        if self.scene.gpu.is_ok() && !shot.spun {
            match shot.spin_since {
                None => {
                    shot.spin_since = Some(Instant::now());
                    self.state.scene_spin = true;
                    self.last_spin_frame = None;
                    self.state.scene_fps = None;
                }
                Some(t) if t.elapsed() >= Duration::from_secs(2) => {
                    shot.spun = true;
                    shot.ready_frames = 0;
                    self.state.scene_spin = false;
                    self.state.camera = scene::Camera::default();
                    let tris = self.state.scene_mesh_when(true).map_or(0, |m| m.drawn_triangles);
                    let adapter = self.gpu.as_ref().map(|g| g.adapter.get_info());
                    eprintln!(
                        "3-D scene: {:.1} fps while spinning ({} window frames in {:.2} s; {tris} triangles drawn while moving, {} px \
                         wide panel; {})",
                        shot.spin_frames as f64 / t.elapsed().as_secs_f64(),
                        shot.spin_frames,
                        t.elapsed().as_secs_f64(),
                        self.scene.rect.map_or(0.0, |r| r.width()),
                        adapter.map_or("no adapter".into(), |a| format!("{} {:?}", a.name, a.backend)),
                    );
                }
                Some(_) => shot.spin_frames += 1,
            }
            return;
        }
        shot.requested = true;
        eprintln!(
            "frame {} panels, s after the frame was opened: {}; {} window frames drawn since the start",
            self.state.frame,
            timeline(&self.state.frame_timeline),
            self.state.ui_frames
        );
        let (path, done) = (shot.path.clone(), shot.done.clone());
        let ctx2 = ctx.clone();
        ctx.request_screenshot(move |img: Arc<egui::ColorImage>| {
            let [w, h] = img.size;
            let bytes: Vec<u8> = img.pixels.iter().flat_map(|c| c.to_array()).collect();
            let r = image::RgbaImage::from_raw(w as u32, h as u32, bytes)
                .ok_or_else(|| "bad screenshot buffer".to_string())
                .and_then(|i| i.save(&path).map_err(|e| format!("{}: {e}", path.display())));
            if let Ok(mut d) = done.lock() {
                *d = Some(r);
            }
            ctx2.send_viewport_cmd(egui::ViewportCommand::Close);
            ctx2.request_repaint();
        });
    }

    /// Draws one frame of the UI and applies the commands it produced.
    pub fn draw(&mut self, ui: &mut egui::Ui) {
        let started = Instant::now();
        let ctx = ui.ctx().clone();
        self.poll();
        self.keyboard(&ctx);
        if self.state.playing && self.last_play.elapsed().as_secs_f32() >= 1.0 / self.state.settings.play_fps.max(0.1) {
            self.last_play = Instant::now();
            let n = self.state.info.as_ref().map_or(0, |i| i.frames);
            if self.state.frame + 1 >= n {
                self.state.playing = false;
            } else {
                self.pending.push(Command::Step(1));
            }
        }
        self.update_textures(&ctx);
        self.update_scene();
        if self.state.scene_spin {
            self.state.camera.orbit(4.0, 0.0);
            let now = Instant::now();
            if let Some(t) = self.last_spin_frame {
                let fps = 1.0 / now.duration_since(t).as_secs_f64().max(1e-6);
                self.state.scene_fps = Some(self.state.scene_fps.map_or(fps, |f| 0.9 * f + 0.1 * fps));
            }
            self.last_spin_frame = Some(now);
            ctx.request_repaint();
        }
        // While the 3-D scene spins or was turned in the last half second, it draws its moving mesh and its frames
        // get the cores; a frame once it rests draws the mesh at rest again.
        let since_turned = self.scene_turned_at.map(|t| t.elapsed().as_secs_f32());
        let turning = self.state.scene_spin || since_turned.is_some_and(|t| t < SCENE_AT_REST_S);
        if let Some(t) = since_turned.filter(|&t| t < SCENE_AT_REST_S) {
            ctx.request_repaint_after(Duration::from_secs_f32(SCENE_AT_REST_S - t + 0.01));
        }
        self.state.scene_moving = turning;
        if turning != self.tracker_held {
            self.worker.tracker_pause.hold(turning);
            self.tracker_held = turning;
        }
        let mut cmds = std::mem::take(&mut self.pending);
        egui::Panel::top("menu").show(ui, |ui| self.menu(ui));
        if self.state.help {
            let mut open = true;
            egui::Window::new("Keyboard shortcuts").open(&mut open).collapsible(false).show(&ctx, |ui| {
                egui::Grid::new("shortcuts").striped(true).show(ui, |ui| {
                    for (key, what) in command::SHORTCUTS {
                        ui.strong(key);
                        ui.label(what);
                        ui.end_row();
                    }
                });
            });
            if !open {
                cmds.push(Command::ToggleHelp);
            }
        }
        egui::Panel::bottom("timeline").show(ui, |ui| {
            panels::timeline::ui(&self.state, ui, &mut cmds);
            self.jobs(ui);
        });
        egui::Panel::left("params").default_size(260.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                let info = self.state.info.as_ref();
                let model = info.map_or(String::new(), |i| i.model.clone());
                let out_of_plane = info.and_then(|i| i.out_of_plane_model.clone());
                panels::params::ui(&mut self.state.settings, &model, out_of_plane.as_deref(), ui, &mut cmds);
                self.relocalized(ui);
            });
        });
        egui::CentralPanel::default().show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                self.textures.scan_rects = panels::scans::ui(&self.state, &self.textures, ui, &mut cmds);
                ui.separator();
                ui.horizontal(|ui| {
                    ui.vertical(|ui| {
                        ui.set_width(230.0);
                        panels::patch::ui(&self.state, &self.textures, ui, &mut cmds);
                    });
                    let rest = ui.available_width();
                    ui.vertical(|ui| {
                        ui.set_width(0.42 * rest);
                        panels::waveform::ui(&self.state, ui);
                    });
                    let rect = ui.vertical(|ui| panels::scene::ui(&self.state, &self.scene, ui, &mut cmds)).inner;
                    self.scene.rect = rect;
                });
                ui.separator();
                // Cost slices beside the poses, so one window shows every panel.
                ui.columns(2, |cols| {
                    panels::cost::ui(&self.state, &self.textures, &mut cols[0], &mut cmds);
                    panels::poses::ui(&self.state, &mut cols[1]);
                });
            });
        });
        // Menu commands were pushed onto self.pending while drawing.
        cmds.append(&mut self.pending);
        for c in cmds {
            self.apply(c);
        }
        if self.persist && self.state.settings != self.saved {
            if let Err(e) = self.state.settings.save() {
                self.state.errors.push(format!("settings not saved: {e}"));
            }
            self.saved = self.state.settings.clone();
        }
        self.screenshot_step(&ctx);
        self.state.ui_frames += 1;
        self.state.ui_frame_s = started.elapsed().as_secs_f64();
        self.state.ui_frame_mean_s = 0.9 * self.state.ui_frame_mean_s + 0.1 * self.state.ui_frame_s;
        // Repaint on input and on every reply (the workers wake the UI); while a job runs, often enough for its
        // progress bar: once a second on a software renderer, whose window frames take CPU the jobs need.
        self.worker.waker.set(&ctx);
        let busy = self.waiting
            || self.state.info.is_none()
            || self.teach_points_job.is_some()
            || self.screenshot.as_ref().is_some_and(|s| !s.requested);
        if self.state.playing {
            ctx.request_repaint_after(Duration::from_millis(16));
        } else if busy {
            ctx.request_repaint_after(Duration::from_millis(if self.software_renderer { 1000 } else { 100 }));
        }
    }
}

impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        // The panels' background is the window's clear colour, not a fill of their own: on a software renderer
        // every layer drawn over the whole window costs (a full-window fill about 12 ms on two cores).
        ui.visuals_mut().panel_fill = egui::Color32::TRANSPARENT;
        self.draw(ui);
    }

    fn clear_color(&self, visuals: &egui::Visuals) -> [f32; 4] {
        visuals.panel_fill.to_normalized_gamma_f32()
    }
}

/// Opens the window (wgpu renderer) and runs until it is closed; with a screenshot, until it is saved.
pub fn run(options: ViewerOptions) -> Result<(), String> {
    let native = eframe::NativeOptions {
        renderer: eframe::Renderer::Wgpu,
        viewport: egui::ViewportBuilder::default().with_inner_size([1440.0, 960.0]).with_title("drlisa"),
        ..Default::default()
    };
    let screenshot = options.screenshot.clone();
    let result: Arc<Mutex<Option<Result<(), String>>>> = Arc::new(Mutex::new(None));
    if let Some(path) = &screenshot {
        // A headless run must end: a stalled display server (seen once under Xvfb, the event loop blocked in an
        // X11 reply) would otherwise hold a CI job until its own limit.
        let limit_s: u64 =
            std::env::var("DRLISA_SCREENSHOT_TIMEOUT_S").ok().and_then(|v| v.parse().ok()).unwrap_or(600);
        let (path, watched, waiting) = (path.clone(), result.clone(), options.screenshot_waiting.clone());
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(limit_s));
            if watched.lock().map(|r| r.is_none()).unwrap_or(true) {
                let what = waiting.lock().map(|w| w.clone()).unwrap_or_default();
                let what = if what.is_empty() { "the window to draw".to_string() } else { what };
                eprintln!(
                    "error: {}: no screenshot after {limit_s} s (DRLISA_SCREENSHOT_TIMEOUT_S), still waiting for \
                     {what}; giving up",
                    path.display()
                );
                // SAFETY: `_exit` ends the process at once without running destructors or atexit handlers,
                // which is the point: `exit` ran the Vulkan driver's teardown under the live render thread and
                // crashed (SIGSEGV) instead of reporting this error's status.
                unsafe { libc::_exit(2) };
            }
        });
    }
    let r2 = result.clone();
    eframe::run_native(
        "drlisa",
        native,
        Box::new(move |cc| {
            let mut app = ViewerApp::new(options, Box::new(NativeDialogs));
            app.attach_gpu(cc.wgpu_render_state.as_ref());
            let shared = app.screenshot_result.clone();
            // Hand the screenshot outcome back to the caller.
            std::thread::spawn(move || {
                loop {
                    std::thread::sleep(Duration::from_millis(50));
                    if let Ok(v) = shared.lock()
                        && let Some(r) = v.clone()
                    {
                        if let Ok(mut o) = r2.lock() {
                            *o = Some(r);
                        }
                        return;
                    }
                }
            });
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| format!("could not open the window: {e}"))?;
    if let Some(p) = screenshot {
        // The callback may still be finishing its write.
        for _ in 0..40 {
            if let Ok(v) = result.lock()
                && let Some(r) = v.clone()
            {
                return r;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        return Err(format!("{}: the window closed before the screenshot was taken", p.display()));
    }
    Ok(())
}

/// `img` within the GPU's largest texture side (a scan of 2736 range bins on a device that takes 2048): where it
/// is larger, each block of whole factors per axis keeps its pixel farthest from `zero`, the colour of no
/// signal, so that no peak of the scan disappears.
fn fit_texture(img: &image::RgbImage, max_side: usize, zero: [u8; 3]) -> std::borrow::Cow<'_, image::RgbImage> {
    let max_side = max_side.max(1) as u32;
    let (fx, fy) = (img.width().div_ceil(max_side), img.height().div_ceil(max_side));
    if fx <= 1 && fy <= 1 {
        return std::borrow::Cow::Borrowed(img);
    }
    let (w, h) = (img.width().div_ceil(fx), img.height().div_ceil(fy));
    std::borrow::Cow::Owned(image::RgbImage::from_fn(w, h, |x, y| {
        let away = |p: [u8; 3]| (0..3).map(|c| (p[c] as i32 - zero[c] as i32).abs()).sum::<i32>();
        let mut best = zero;
        for yy in y * fy..((y + 1) * fy).min(img.height()) {
            for xx in x * fx..((x + 1) * fx).min(img.width()) {
                let p = img.get_pixel(xx, yy).0;
                if away(p) > away(best) {
                    best = p;
                }
            }
        }
        image::Rgb(best)
    }))
}

/// "prediction 2.1 s, submap 2.4 s, …".
fn timeline(events: &[(String, f64)]) -> String {
    events.iter().map(|(w, t)| format!("{w} {t:.1} s")).collect::<Vec<_>>().join(", ")
}

/// Writes `cfg` as the JSON `drlisa localize --config` reads.
fn save_config(cfg: &crate::localize::LocalizeConfig, path: &Path) -> Result<(), String> {
    let text = serde_json::to_string_pretty(cfg).map_err(|e| e.to_string())?;
    std::fs::write(path, text + "\n").map_err(|e| format!("saving the configuration to {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_texture_wider_than_the_gpu_takes_keeps_its_peaks() {
        let zero = colormap::intensity(0.0);
        let mut img = image::RgbImage::from_pixel(2736, 4, image::Rgb(zero));
        img.put_pixel(2001, 2, image::Rgb(colormap::intensity(1.0)));
        let fit = fit_texture(&img, 2048, zero);
        assert_eq!(fit.dimensions(), (1368, 4));
        assert_eq!(fit.get_pixel(1000, 2).0, colormap::intensity(1.0));
        assert!(matches!(fit_texture(&img, 4096, zero), std::borrow::Cow::Borrowed(_)));
    }
}
