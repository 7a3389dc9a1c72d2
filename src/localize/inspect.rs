//! Everything needed to look at one frame: the measured and predicted polar scans on the model's range grid, the
//! skip branch's occupancy, the range patch of every azimuth, and the cost at the pose shown. The viewer and
//! `drlisa export` draw from this; nothing here knows about drawing.

use super::cost::{EvalTimes, Evaluation, ScanCost};
use super::tracker::{LocalizeConfig, LocalizeError, MapContext, Tracker};
use crate::model::LoadedModel;
use crate::patch::PatchStack;
use glam::DMat4;
use std::time::Instant;

/// One frame, predicted at one pose.
#[derive(Clone, Debug)]
pub struct FrameInspection {
    pub frame: usize,
    pub radar_us: i64,
    pub vertex: usize,
    /// `T_radar←vertex` the prediction was made at.
    pub pose: DMat4,
    /// `T_radar←vertex` of each azimuth's patch: `pose` moved by the scan's motion compensation to the moment
    /// the azimuth was measured (so a patch's pixel r, c looks along `R_vr(a)·Rz(azimuth)·direction(r, c)`).
    pub beam_poses: Vec<DMat4>,
    pub azimuths_rad: Vec<f64>,
    pub n_r: usize,
    pub resolution_m: f64,
    /// `[azimuth][n_r]`: preprocessed measurement (normalized), prediction, and what the skip branch feeds the
    /// fusion (the patch's occupancy, or the beam's gain of a `Pattern` model).
    pub measured: Vec<f32>,
    pub predicted: Vec<f32>,
    pub occupancy: Vec<f32>,
    pub patches: PatchStack,
    /// The patches' geometry (the model's): which direction each pixel looks along.
    pub patch: crate::patch::PatchConfig,
    pub cost: Evaluation,
    pub seconds: f64,
    /// 1: every azimuth was predicted. n > 1: a preview from every n-th azimuth, each of the others showing the
    /// prediction and patch of its nearest predicted azimuth (and `cost` from the predicted ones, scaled).
    pub preview_stride: usize,
    /// The patches and predictions were those of the last inspection (see [`InspectionCache`]): only the
    /// measured side and the cost were computed.
    pub reused_prediction: bool,
}

impl FrameInspection {
    pub fn azimuths(&self) -> usize {
        self.azimuths_rad.len()
    }
    pub fn row<'a>(&self, v: &'a [f32], i: usize) -> &'a [f32] {
        &v[i * self.n_r..(i + 1) * self.n_r]
    }
}

/// Predicts frame `k` at `pose` (vertex, `T_rv`) with all azimuths, under `config`'s prior (ε = 0 at `pose`);
/// with `preview_stride` n > 1 only every n-th azimuth is rendered and predicted (see
/// [`FrameInspection::preview_stride`]), for a first look in a fraction of the time.
#[allow(clippy::too_many_arguments)]
pub fn inspect_frame(
    tracker: &Tracker,
    maps: &mut MapContext,
    loaded: &LoadedModel,
    k: usize,
    vertex: usize,
    pose: &DMat4,
    config: &LocalizeConfig,
    preview_stride: usize,
) -> Result<FrameInspection, LocalizeError> {
    let t0 = Instant::now();
    let (_, scan) = tracker.measured_scan(k)?;
    let tracer = maps.tracer(vertex)?;
    let stride = preview_stride.max(1);
    let cost = ScanCost::new(tracer, loaded, &scan, *pose, &LocalizeConfig { azimuth_stride: stride, ..*config });
    let patch = *cost.renderer.config();
    let (patches, predicted, mut times) = cost.predict(pose);
    let tr = Instant::now();
    let radar = cost.residual(&predicted);
    times.residual_s = tr.elapsed().as_secs_f64();
    let (patches, predicted) = if stride > 1 {
        expand_to_all_azimuths(&cost.azimuths, scan.azimuths(), patches, &predicted, scan.n_r)
    } else {
        (patches, predicted)
    };
    let mc = &loaded.model.config;
    let s = patches.size as i64;
    let x = tch::Tensor::from_slice(&patches.ranges).view([patches.len() as i64, 1, s, s]);
    // What the skip branch feeds the fusion: the beam's gain for a `Pattern` model, else the occupancy.
    let occupancy: Vec<f32> =
        Vec::try_from(tch::no_grad(|| loaded.model.skip_waveform(&x)).flatten(0, 1)).unwrap_or_default();
    Ok(FrameInspection {
        frame: k,
        radar_us: tracker.seq.radar[k].timestamp_us,
        vertex,
        pose: *pose,
        beam_poses: scan.delta.iter().map(|d| *d * *pose).collect(),
        azimuths_rad: scan.azimuths_rad.clone(),
        n_r: scan.n_r,
        resolution_m: mc.resolution_m,
        measured: scan.waveforms.clone(),
        predicted,
        occupancy,
        patches,
        patch,
        cost: Evaluation { radar, prior: 0.0, times: EvalTimes { ..times } },
        seconds: t0.elapsed().as_secs_f64(),
        preview_stride: stride,
        reused_prediction: false,
    })
}

/// What a frame's patches and predictions depend on. The measured side's filter, the prior and the optimizer
/// are not in it: changing them leaves the prediction as it was.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PredictionKey {
    frame: usize,
    vertex: usize,
    pose: DMat4,
    /// The body velocity of the scan's motion compensation, which places each azimuth's patch, and whether it
    /// turns at a changing rate ([`LocalizeConfig::yaw_acceleration`]).
    velocity: crate::se3::Vec6,
    yaw_acceleration: bool,
    patch: crate::patch::PatchConfig,
    method: crate::patch::PatchMethod,
}

/// The last inspection, kept so that a request differing from it only in what the prediction does not depend on
/// (a filter threshold, a prior σ, a budget) costs the measured scan and the residual, not a ray trace and a
/// model pass. One per model: a cache must not outlive the model it was filled with.
#[derive(Default)]
pub struct InspectionCache {
    last: Option<(PredictionKey, FrameInspection)>,
}

impl InspectionCache {
    /// [`inspect_frame`], reusing the last inspection's patches and predictions when the frame, vertex, pose and
    /// patch geometry are the same and it predicted at least the azimuths asked for (a full prediction answers
    /// a preview request too, with `preview_stride` 1).
    #[allow(clippy::too_many_arguments)]
    pub fn inspect(
        &mut self,
        tracker: &Tracker,
        maps: &mut MapContext,
        loaded: &LoadedModel,
        k: usize,
        vertex: usize,
        pose: &DMat4,
        config: &LocalizeConfig,
        preview_stride: usize,
    ) -> Result<FrameInspection, LocalizeError> {
        let key = PredictionKey {
            frame: k,
            vertex,
            pose: *pose,
            velocity: tracker.scan_velocity(k)?,
            yaw_acceleration: config.yaw_acceleration,
            patch: super::cost::patch_config(loaded, config),
            method: config.patch_method,
        };
        let stride = preview_stride.max(1);
        if let Some((last, fi)) = &self.last
            && *last == key
            && (fi.preview_stride == 1 || fi.preview_stride == stride)
        {
            let t0 = Instant::now();
            let (_, scan) = tracker.measured_scan(k)?;
            if scan.n_r == fi.n_r && scan.azimuths() == fi.azimuths() {
                let mut fi = fi.clone();
                let used = super::cost::strided_azimuths(scan.azimuths(), fi.preview_stride);
                let radar = super::cost::scan_residual(&scan, &used, |_, i| fi.row(&fi.predicted, i));
                fi.cost = Evaluation { radar, prior: 0.0, times: EvalTimes::default() };
                fi.measured = scan.waveforms;
                fi.seconds = t0.elapsed().as_secs_f64();
                fi.reused_prediction = true;
                return Ok(fi);
            }
        }
        let fi = inspect_frame(tracker, maps, loaded, k, vertex, pose, config, stride)?;
        self.last = Some((key, fi.clone()));
        Ok(fi)
    }
}

/// Fills every azimuth's patch and prediction from the nearest of the predicted azimuths `used` (sorted).
fn expand_to_all_azimuths(
    used: &[usize],
    n: usize,
    patches: PatchStack,
    predicted: &[f32],
    n_r: usize,
) -> (PatchStack, Vec<f32>) {
    let px = patches.size * patches.size;
    let (mut ranges, mut pred) = (Vec::with_capacity(n * px), Vec::with_capacity(n * n_r));
    for i in 0..n {
        let j = used.partition_point(|&u| u < i);
        let j = match (j.checked_sub(1), used.get(j)) {
            (Some(a), Some(&b)) if i - used[a] <= b - i => a,
            (Some(a), None) => a,
            _ => j.min(used.len().saturating_sub(1)),
        };
        ranges.extend_from_slice(&patches.ranges[j * px..(j + 1) * px]);
        pred.extend_from_slice(&predicted[j * n_r..(j + 1) * n_r]);
    }
    (PatchStack { size: patches.size, ranges }, pred)
}
