//! Cost-surface slices: the objective along each DoF (1-D) or over a pair of DoFs (2-D) around a pose, for the
//! viewer's cost panel, `drlisa export --figure cost` and basin checks.

use super::cost::{ScanCost, half_squared_error};
use crate::progress::{Cancelled, Progress};
use crate::se3::Vec6;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};

pub const AXIS_NAMES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// Every how many azimuths `drlisa export --figure cost` slices on the model by default (100 of 400 azimuths); the
/// viewer's slices pass through it on their way to every azimuth.
pub const FIGURE_AZIMUTH_STRIDE: usize = 4;

/// J_radar and the prior along one axis: `eps = centre + offsets[k]·e_axis`.
#[derive(Clone, Debug, Serialize)]
pub struct Slice1d {
    pub axis: usize,
    /// m for x, y, z; rad for the angles.
    pub offsets: Vec<f64>,
    pub radar: Vec<f64>,
    pub prior: Vec<f64>,
    /// From one prediction at the centre resampled by the planar warp ([`slices_warped`]), not the model.
    pub warped: bool,
    /// The model predicted every n-th azimuth (1: all of them; J is scaled up to the whole scan).
    pub azimuth_stride: usize,
}

impl Slice1d {
    /// The offset with the lowest total cost.
    pub fn argmin(&self) -> f64 {
        let k = (0..self.offsets.len())
            .min_by(|&a, &b| (self.radar[a] + self.prior[a]).total_cmp(&(self.radar[b] + self.prior[b])))
            .unwrap_or(0);
        self.offsets.get(k).copied().unwrap_or(0.0)
    }
}

/// A 2-D slice over axes `(a, b)`: `values[i][j]` at `(offsets_a[i], offsets_b[j])`, radar term only.
#[derive(Clone, Debug, Serialize)]
pub struct Slice2d {
    pub axes: (usize, usize),
    pub offsets_a: Vec<f64>,
    pub offsets_b: Vec<f64>,
    pub radar: Vec<Vec<f64>>,
    /// From the planar warp, as [`Slice1d::warped`].
    pub warped: bool,
    /// As [`Slice1d::azimuth_stride`].
    pub azimuth_stride: usize,
}

/// How a slice was computed, for titles: "warped", "every 8th azimuth" (on the model from every n-th azimuth),
/// or "" (on the model, every azimuth).
pub fn how_computed(warped: bool, azimuth_stride: usize) -> String {
    match (warped, azimuth_stride) {
        (true, _) => "warped".into(),
        (false, 0 | 1) => String::new(),
        (false, n) => format!("every {} azimuth", ordinal(n)),
    }
}

/// "2nd", "3rd", "8th", "21st", …
pub fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

/// Symmetric offsets `−half … +half` in `steps` (odd: the centre is included). The centre is exactly 0 and the
/// ends exactly ±half, so that slices of different step counts share those samples ([`SampleErrors`]).
pub fn offsets(half: f64, steps: usize) -> Vec<f64> {
    let steps = steps.max(2) | 1;
    let m = (steps - 1) as i64;
    (0..steps as i64).map(|k| half * ((2 * k - m) as f64 / m as f64)).collect()
}

/// Each slice sample's error per azimuth on the model, `½‖m̃ᵢ − mᵢ‖²`, kept from one slice pass to the next: a
/// pass from every 2nd azimuth after one from every 8th predicts only the azimuths the first did not, and a
/// sample two slices share (the centre, the ends of the z and pitch slices on the pitch–z plane) is predicted once.
/// Valid for one scan, centre pose and patch geometry: the caller starts a new one when any of them changes.
#[derive(Clone, Debug, Default)]
pub struct SampleErrors {
    samples: HashMap<[i64; 6], BTreeMap<usize, f64>>,
}

impl SampleErrors {
    /// Samples are the same where their offsets agree to a nanometre / nanoradian.
    fn key(eps: &Vec6) -> [i64; 6] {
        eps.map(|v| (v * 1e9).round() as i64)
    }

    /// Adds a prediction `[k][n_r]` of `cost.azimuths[k]` at `eps` (the viewer's prediction of the frame at the
    /// slices' centre).
    pub fn insert(&mut self, cost: &ScanCost, eps: &Vec6, pred: &[f32]) {
        let known = self.samples.entry(Self::key(eps)).or_default();
        record(known, cost, &cost.azimuths, pred);
    }

    /// J_radar at `eps` over `cost`'s azimuths (scaled as [`ScanCost::residual`]), predicting only the azimuths
    /// not known yet; the same value as `cost.evaluate(eps).radar`.
    pub fn radar(&mut self, cost: &ScanCost, eps: &Vec6) -> f64 {
        let known = self.samples.entry(Self::key(eps)).or_default();
        let missing: Vec<usize> = cost.azimuths.iter().copied().filter(|i| !known.contains_key(i)).collect();
        if !missing.is_empty() {
            record(known, cost, &missing, &cost.predict_azimuths(&cost.pose(eps), &missing));
        }
        cost.scaled(cost.azimuths.iter().map(|i| known[i]).sum())
    }

    /// Patches predicted so far, over every sample.
    pub fn predicted(&self) -> usize {
        self.samples.values().map(BTreeMap::len).sum()
    }
}

/// Each azimuth's `½‖m̃ᵢ − mᵢ‖²` of a prediction `[k][n_r]` of `azimuths[k]`, into `known`.
fn record(known: &mut BTreeMap<usize, f64>, cost: &ScanCost, azimuths: &[usize], pred: &[f32]) {
    let n_r = cost.scan.n_r;
    for (&i, row) in azimuths.iter().zip(pred.chunks_exact(n_r)) {
        known.insert(i, half_squared_error(cost.scan, &[i], |_, _| row));
    }
}

/// The outer edges of the cells centred on evenly spaced `offsets` (half a spacing beyond the first and last), for
/// drawing a 2-D slice as an image.
pub fn cell_edges(offsets: &[f64]) -> (f64, f64) {
    let (o0, o1) = (offsets.first().copied().unwrap_or(-1.0), offsets.last().copied().unwrap_or(1.0));
    let half = if offsets.len() > 1 { 0.5 * (o1 - o0) / (offsets.len() - 1) as f64 } else { 0.5 };
    (o0 - half, o1 + half)
}

/// Half-widths used by default: ±1 m and ±3° (the optimizer's box).
pub fn default_half_widths() -> Vec6 {
    let r = 3f64.to_radians();
    [1.0, 1.0, 1.0, r, r, r]
}

/// Every how many azimuths `cost` predicts.
fn stride(cost: &ScanCost) -> usize {
    cost.scan.azimuths().div_ceil(cost.azimuths.len().max(1))
}

/// The slice along `axis` through `centre`, `eval` giving J radar and the prior at a pose.
fn along<E>(
    axis: usize,
    centre: &Vec6,
    half: &Vec6,
    steps: usize,
    warped: bool,
    mut eval: impl FnMut(&Vec6) -> Result<(f64, f64), E>,
) -> Result<Slice1d, E> {
    let offs = offsets(half[axis], steps);
    let (mut radar, mut prior) = (Vec::new(), Vec::new());
    for &o in &offs {
        let mut eps = *centre;
        eps[axis] += o;
        let (r, p) = eval(&eps)?;
        radar.push(r);
        prior.push(p);
    }
    Ok(Slice1d { axis, offsets: offs, radar, prior, warped, azimuth_stride: 1 })
}

/// The slice over `axes` through `centre`, `eval` giving J radar at a pose.
fn over<E>(
    axes: (usize, usize),
    centre: &Vec6,
    half: &Vec6,
    steps: usize,
    warped: bool,
    mut eval: impl FnMut(&Vec6) -> Result<f64, E>,
) -> Result<Slice2d, E> {
    let (oa, ob) = (offsets(half[axes.0], steps), offsets(half[axes.1], steps));
    let mut radar = Vec::new();
    for &a in &oa {
        let mut row = Vec::new();
        for &b in &ob {
            let mut eps = *centre;
            eps[axes.0] += a;
            eps[axes.1] += b;
            row.push(eval(&eps)?);
        }
        radar.push(row);
    }
    Ok(Slice2d { axes, offsets_a: oa, offsets_b: ob, radar, warped, azimuth_stride: 1 })
}

/// 1-D slices through `centre` for the given axes, the model's errors at each sample kept in `errors`.
pub fn slices_1d(
    cost: &ScanCost,
    centre: &Vec6,
    axes: &[usize],
    half: &Vec6,
    steps: usize,
    errors: &mut SampleErrors,
    progress: &dyn Progress,
) -> Result<Vec<Slice1d>, Cancelled> {
    let total = (axes.len() * (steps.max(2) | 1)) as u64;
    let mut done = 0;
    let n = stride(cost);
    let how = if n > 1 { format!(" ({})", how_computed(false, n)) } else { String::new() };
    axes.iter()
        .map(|&axis| {
            along(axis, centre, half, steps, false, |eps| {
                if progress.cancelled() {
                    return Err(Cancelled);
                }
                let radar = errors.radar(cost, eps);
                done += 1;
                progress.update(&format!("cost slice {}{how}", AXIS_NAMES[axis]), done, total);
                Ok((radar, cost.prior.cost(eps)))
            })
            .map(|s| Slice1d { azimuth_stride: n, ..s })
        })
        .collect()
}

/// A 2-D slice of the radar term through `centre` over axes `(a, b)`, the model's errors kept in `errors`.
pub fn slice_2d(
    cost: &ScanCost,
    centre: &Vec6,
    axes: (usize, usize),
    half: &Vec6,
    steps: usize,
    errors: &mut SampleErrors,
    progress: &dyn Progress,
) -> Result<Slice2d, Cancelled> {
    let n = steps.max(2) | 1;
    let total = (n * n) as u64;
    let mut done = 0;
    let stride = stride(cost);
    let name = format!("cost slice {}–{}", AXIS_NAMES[axes.0], AXIS_NAMES[axes.1]);
    over(axes, centre, half, steps, false, |eps| {
        if progress.cancelled() {
            return Err(Cancelled);
        }
        done += 1;
        progress.update(&name, done, total);
        Ok(errors.radar(cost, eps))
    })
    .map(|s| Slice2d { azimuth_stride: stride, ..s })
}

/// Why [`slices_warped`] gave nothing.
#[derive(Debug, thiserror::Error)]
pub enum WarpedSlicesError {
    #[error("cost slices cancelled")]
    Cancelled,
    /// The warp cannot be built on this cost's azimuths (not evenly spaced): slice on the model instead.
    #[error("no planar warp: {0}")]
    Warp(String),
}

/// Whether an axis lies in the radar's plane (x, y, yaw): the planar warp can move a prediction along it.
pub fn planar(axis: usize) -> bool {
    matches!(axis, 0 | 1 | 5)
}

/// The slices of x, y and yaw, and of the pairs among `pairs` that lie in the plane, from one prediction at
/// `centre` resampled by the planar warp ([`super::warp::PlanarWarp`]): one model evaluation, then
/// milliseconds a sample, where the model takes seconds. `known`: that prediction (`[used azimuth][n_r]`) when the
/// caller has it already (the viewer's inspection of the frame), so that not even the one evaluation is needed.
#[allow(clippy::too_many_arguments)]
pub fn slices_warped(
    cost: &ScanCost,
    centre: &Vec6,
    half: &Vec6,
    steps: usize,
    pairs: &[(usize, usize)],
    steps_2d: usize,
    known: Option<Vec<f32>>,
    progress: &dyn Progress,
) -> Result<(Vec<Slice1d>, Vec<Slice2d>), WarpedSlicesError> {
    let pred = match known {
        Some(p) => p,
        None => {
            progress.update("cost slices: predicting the centre", 0, 1);
            cost.predict(&cost.pose(centre)).1
        }
    };
    if progress.cancelled() {
        return Err(WarpedSlicesError::Cancelled);
    }
    let warp = super::warp::PlanarWarp::new(cost, *centre, pred).map_err(WarpedSlicesError::Warp)?;
    let axes: Vec<usize> = (0..6).filter(|&a| planar(a)).collect();
    let mut out = Vec::new();
    for &axis in &axes {
        let warped = along(axis, centre, half, steps, true, |eps| {
            Ok::<_, WarpedSlicesError>((warp.residual(eps), cost.prior.cost(eps)))
        })?;
        out.push(warped);
        progress.update(&format!("cost slice {} (warped)", AXIS_NAMES[axis]), out.len() as u64, axes.len() as u64);
    }
    let mut out_2d = Vec::new();
    for &p in pairs.iter().filter(|(a, b)| planar(*a) && planar(*b)) {
        if progress.cancelled() {
            return Err(WarpedSlicesError::Cancelled);
        }
        out_2d.push(over(p, centre, half, steps_2d, true, |eps| Ok::<_, WarpedSlicesError>(warp.residual(eps)))?);
    }
    let n = stride(cost);
    out.iter_mut().for_each(|s| s.azimuth_stride = n);
    out_2d.iter_mut().for_each(|s| s.azimuth_stride = n);
    Ok((out, out_2d))
}
