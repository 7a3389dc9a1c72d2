//! Cost basins: on frames with ground truth, sweep the pose along each DoF around the truth and ask whether the
//! photometric cost J_radar has its minimum there. The check of a forward model that matters for localization
//! (issue "Forward model", cost basin), run by `drlisa lab basin` for one or more models on the same frames.

use super::quality::BANDS_M;
use crate::dataset::Sequence;
use crate::localize::cost::{ScanCost, half_squared_error};
use crate::localize::slices::{AXIS_NAMES, offsets};
use crate::localize::tracker::{InitialPose, LocalizeConfig, LocalizeError, MapContext, Tracker};
use crate::model::LoadedModel;
use crate::progress::Progress;
use crate::radar::FilterConfig;
use crate::se3::Vec6;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Sweep widths and the tolerance a minimum must fall within. Defaults as the issue asks: ±1 m in x and y,
/// ±0.5 m in z, ±2° in rotation, minimum within 0.1 m / 0.2° of ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BasinConfig {
    /// Half-widths of the sweeps: m for x, y, z; degrees for roll, pitch, yaw.
    pub half: [f64; 6],
    /// Samples per sweep (odd, so ground truth is one of them). Default 21 (0.1 m / 0.05 m / 0.2° spacing).
    pub steps: usize,
    pub tolerance_m: f64,
    pub tolerance_deg: f64,
    /// Speckle draws the oracle's prediction averages ([`oracle_basins`]). Default 8.
    pub oracle_draws: usize,
    /// The range bins the oracle's J_radar sums over. Default all.
    pub oracle_bins: OracleBins,
    /// The oracle's radar ray-traces the frame's submap of the lidar map instead of the simulated world
    /// ([`crate::sim::oracle::Oracle::on_mesh`]): a forward model made of the map and the radar's physics.
    /// Default false.
    pub oracle_on_map: bool,
    /// Each of the oracle's draws renders the beam with fresh sub-rays, not only fresh speckle
    /// ([`crate::sim::oracle::Oracle::draws_resampled`]). Default false.
    pub oracle_resample_beam: bool,
    /// Subtract each bin's sample variance of the draws' mean (`s²/D`) from the oracle's cost: the mean of D
    /// draws is a noisy prediction whose noise adds `Σ s²/D` to J_radar, and that noise depends on the pose
    /// (the filter's threshold zeroes weak bins, so a dimmer prediction is a quieter one), which biases the
    /// plain cost's minimum towards poses that see less. With it, the cost is an unbiased estimate of the cost
    /// of the draws' expectation, the forward model the oracle stands for. Needs 2 draws or more. Default false.
    pub oracle_unbiased: bool,
    /// Prepare the recorded scan and the oracle's draws without the Cen filter (cropped and normalized raw
    /// power, the `--no-filter` ablation's waveform). The filter keeps what stands out of its row and zeroes
    /// the rest, and on open terrain the rest is the ground clutter whose range band moves with z, roll and
    /// pitch. Default false.
    pub oracle_no_filter: bool,
    /// Also take the minima of each range band's part of J_radar ([`crate::model::quality::BANDS_M`]) on the
    /// same sweeps: which ranges put a DoF's minimum where. Models only. Default false.
    pub bands: bool,
}

/// Which bins of a scan the oracle's cost looks at: all of them (as the learned models' cost does), or only the
/// bins the lidar map can tell anything about, or only the others. A diagnostic: where a scan's information on
/// each DoF lies, and whether a forward model fed with the map's range patches could reach it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OracleBins {
    #[default]
    All,
    /// Bins within ±4 (the co-visibility window) of a range of the ground-truth patch (any of its pixels).
    Lidar,
    /// The other bins.
    NoLidar,
}

impl Default for BasinConfig {
    fn default() -> Self {
        BasinConfig {
            half: [1.0, 1.0, 0.5, 2.0, 2.0, 2.0],
            steps: 21,
            tolerance_m: 0.1,
            tolerance_deg: 0.2,
            oracle_draws: 8,
            oracle_bins: OracleBins::All,
            oracle_on_map: false,
            oracle_resample_beam: false,
            oracle_unbiased: false,
            oracle_no_filter: false,
            bands: false,
        }
    }
}

impl BasinConfig {
    fn half_si(&self) -> Vec6 {
        std::array::from_fn(|j| if j >= 3 { self.half[j].to_radians() } else { self.half[j] })
    }

    /// Whether an offset of the minimum (m, rad) is within tolerance on `axis`.
    pub fn within(&self, axis: usize, offset: f64) -> bool {
        // Offsets are multiples of the sample spacing up to rounding: a relative 1e-9 of slack.
        let tol = if axis >= 3 { self.tolerance_deg.to_radians() } else { self.tolerance_m };
        offset.abs() <= tol * (1.0 + 1e-9)
    }
}

impl BasinFrame {
    /// J_radar at the truth: the centre sample of the sweeps' curves (None where none was kept).
    fn cost_at_truth(&self) -> Option<f64> {
        self.costs.first().filter(|c| c.len() % 2 == 1).map(|c| c[c.len() / 2])
    }

    fn new(frame: usize, argmin: Vec6) -> BasinFrame {
        BasinFrame {
            frame,
            argmin,
            argmin_correlation: None,
            argmin_bands: Vec::new(),
            costs: Vec::new(),
            sensitivity: Vec::new(),
        }
    }
}

/// One frame's minima: the offset from ground truth of J_radar's minimum along each axis (m, rad).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BasinFrame {
    pub frame: usize,
    pub argmin: Vec6,
    /// The minimum of the scale-free cost `1 − ⟨m̃, m⟩ / (‖m̃‖‖m‖)` over the same samples (a diagnostic: where the
    /// prediction's shape fits best whatever its overall level). None for the oracle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub argmin_correlation: Option<Vec6>,
    /// With [`BasinConfig::bands`]: the minima of each range band's part of J_radar, band by band.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub argmin_bands: Vec<Vec6>,
    /// J_radar at every sample of every sweep `[6][steps]`, axis by axis, the samples from −half to +half (the
    /// basins' shapes, for plotting and for their depth).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub costs: Vec<Vec<f64>>,
    /// `½ Σ‖m̃(ε) − m̃(0)‖²` at the same samples (models only): how much the prediction moves with the pose. A flat
    /// row is a model blind to that DoF. It splits a curve exactly: `costs − costs[centre] = sensitivity −
    /// ⟨m − m̃(0), m̃(ε) − m̃(0)⟩`, the second term the residual at the truth projected on the prediction's change.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sensitivity: Vec<Vec<f64>>,
}

#[derive(Clone, Debug, Serialize)]
pub struct BasinReport {
    pub model: String,
    pub config: BasinConfig,
    pub frames: Vec<BasinFrame>,
    /// Per DoF: the fraction of frames whose minimum is within tolerance.
    pub within: [f64; 6],
    /// Per DoF: how many frames that is.
    pub within_frames: [usize; 6],
    /// Per DoF: the 95 % Wilson score interval of that fraction ([`wilson_interval`]). Ten frames decide a
    /// fraction only to about ±0.3, so "most frames" is met for sure only where the interval lies above ½.
    pub within_interval95: [[f64; 2]; 6],
    /// Per DoF: the median |offset| of the minimum (m, °).
    pub median_abs: [f64; 6],
    /// Where the sweeps' curves were kept: the median over frames of J_radar at the truth, and per DoF of its
    /// rise at the sweep's two ends (their mean, less the truth's). Against the unbiased oracle's J_radar at the
    /// truth (the scan's speckle alone), a model's tells its own error's share; the rises tell how deep each basin
    /// is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth: Option<BasinDepth>,
}

/// Medians over frames of a report's curves ([`BasinReport::depth`]).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct BasinDepth {
    pub cost_at_truth: f64,
    pub rise_at_ends: [f64; 6],
}

/// The median (the mean of the middle two of an even count; NaN of none).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

impl BasinDepth {
    /// From frames whose sweeps all kept their curves (None otherwise).
    fn of(frames: &[BasinFrame]) -> Option<BasinDepth> {
        let kept = |f: &BasinFrame| f.costs.len() == 6 && f.costs.iter().all(|c| c.len() >= 3 && c.len() % 2 == 1);
        if frames.is_empty() || !frames.iter().all(kept) {
            return None;
        }
        let cost_at_truth = median(frames.iter().filter_map(BasinFrame::cost_at_truth).collect());
        let rise_at_ends = std::array::from_fn(|j| {
            let c = |f: &BasinFrame| {
                let c = &f.costs[j];
                0.5 * (c[0] + c[c.len() - 1]) - c[c.len() / 2]
            };
            median(frames.iter().map(c).collect())
        });
        Some(BasinDepth { cost_at_truth, rise_at_ends })
    }
}

/// The model column's width: the longest name (the oracle's run long), at least 28.
fn name_width(reports: &[&BasinReport]) -> usize {
    reports.iter().map(|r| r.model.chars().count()).max().unwrap_or(0).max(28)
}

impl BasinReport {
    /// The same sweeps judged by the scale-free correlation cost's minima, where they were computed.
    pub fn correlation(&self) -> Option<BasinReport> {
        let frames: Option<Vec<BasinFrame>> =
            self.frames.iter().map(|f| f.argmin_correlation.map(|a| BasinFrame::new(f.frame, a))).collect();
        Some(BasinReport::from_frames(format!("{} (correlation)", self.model), self.config, frames?))
    }

    /// The same sweeps judged by each range band's part of J_radar, where they were computed: one report a band.
    pub fn bands(&self) -> Vec<BasinReport> {
        let bands = self.frames.first().map_or(0, |f| f.argmin_bands.len());
        (0..bands)
            .map(|b| {
                let (from, to) = BANDS_M[b];
                let frames = self.frames.iter().map(|f| BasinFrame::new(f.frame, f.argmin_bands[b])).collect();
                BasinReport::from_frames(format!("{}, {from:.0}–{to:.0} m", self.model), self.config, frames)
            })
            .collect()
    }

    /// The two-stage localizer's basins (`localize --planar-warp --out-of-plane-model`): `planar`'s minima in x,
    /// y and yaw, `out_of_plane`'s in z, roll and pitch, on the frames both swept. Its J_radar curves are on two
    /// scales, so it keeps none (and no depth).
    pub fn two_stage(planar: &BasinReport, out_of_plane: &BasinReport) -> Option<BasinReport> {
        let frames: Vec<BasinFrame> = planar
            .frames
            .iter()
            .filter_map(|p| {
                let o = out_of_plane.frames.iter().find(|o| o.frame == p.frame)?;
                let (a, b) = (p.argmin, o.argmin);
                Some(BasinFrame::new(p.frame, [a[0], a[1], b[2], b[3], b[4], a[5]]))
            })
            .collect();
        let name = format!("{} + {} (z, roll, pitch)", planar.model, out_of_plane.model);
        (!frames.is_empty()).then(|| BasinReport::from_frames(name, planar.config, frames))
    }

    fn from_frames(model: String, config: BasinConfig, frames: Vec<BasinFrame>) -> BasinReport {
        let n = frames.len();
        let within_frames: [usize; 6] =
            std::array::from_fn(|j| frames.iter().filter(|f| config.within(j, f.argmin[j])).count());
        let within = within_frames.map(|k| k as f64 / n.max(1) as f64);
        let within_interval95 = within_frames.map(|k| wilson_interval(k, n));
        // The upper median, so that an offset stays one of the sweep's samples (as every report gives it).
        let median_abs = std::array::from_fn(|j| {
            let mut v: Vec<f64> = frames
                .iter()
                .map(|f| if j >= 3 { f.argmin[j].to_degrees().abs() } else { f.argmin[j].abs() })
                .collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        });
        let depth = BasinDepth::of(&frames);
        BasinReport { model, config, frames, within, within_frames, within_interval95, median_abs, depth }
    }

    /// Whether this is the unbiased oracle on the simulated world, all bins: its J_radar at the truth is the
    /// scan's speckle alone, the reference a model's own error is measured against.
    fn is_speckle_reference(&self) -> bool {
        let c = &self.config;
        c.oracle_unbiased
            && !c.oracle_on_map
            && !c.oracle_no_filter
            && c.oracle_bins == OracleBins::All
            && self.frames.iter().all(|f| f.sensitivity.is_empty())
    }

    /// The median over the frames both reports swept of this report's J_radar at the truth less `reference`'s
    /// (None where either kept no curves or they share no frame).
    pub fn excess_at_truth(&self, reference: &BasinReport) -> Option<f64> {
        let excess: Vec<f64> = self
            .frames
            .iter()
            .filter_map(|f| {
                let r = reference.frames.iter().find(|r| r.frame == f.frame)?;
                Some(f.cost_at_truth()? - r.cost_at_truth()?)
            })
            .collect();
        (!excess.is_empty()).then(|| median(excess))
    }

    /// A table row per report with curves: the median J_radar at the truth and its median rise at each sweep's
    /// ends (empty when no report kept its curves). With the unbiased oracle in the run, a last column gives
    /// each other row's excess over it at the truth, frame by frame: that forward model's own error.
    pub fn depth_table(reports: &[BasinReport]) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let rows: Vec<&BasinReport> = reports.iter().filter(|r| r.depth.is_some()).collect();
        if rows.is_empty() {
            return s;
        }
        let reference = rows.iter().copied().find(|r| r.is_speckle_reference());
        let c = reports[0].config;
        let _ = writeln!(
            s,
            "J_radar at the truth and its rise at the sweeps' ends (±{} m, ±{} m, ±{} m, ±{}°, ±{}°, ±{}°; medians over frames)",
            c.half[0], c.half[1], c.half[2], c.half[3], c.half[4], c.half[5]
        );
        let w = name_width(&rows);
        let _ = write!(s, "{:<w$} {:>9}", "model", "J(truth)");
        for n in AXIS_NAMES {
            let _ = write!(s, " {n:>8}");
        }
        if reference.is_some() {
            let _ = write!(s, " {:>12}", "over speckle");
        }
        s.push('\n');
        for r in rows {
            let d = r.depth.expect("rows kept their curves");
            let _ = write!(s, "{:<w$} {:>9.2}", r.model, d.cost_at_truth);
            for rise in d.rise_at_ends {
                let _ = write!(s, " {rise:>8.2}");
            }
            match reference.filter(|&o| !std::ptr::eq(o, r)).and_then(|o| r.excess_at_truth(o)) {
                Some(e) => {
                    let _ = write!(s, " {e:>12.2}");
                }
                None if reference.is_some() => {
                    let _ = write!(s, " {:>12}", "–");
                }
                None => {}
            }
            s.push('\n');
        }
        s
    }

    /// A table row per model: fraction within tolerance and median |offset| per DoF.
    pub fn table(reports: &[BasinReport]) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let c = reports.first().map(|r| r.config).unwrap_or_default();
        let _ = writeln!(
            s,
            "J_radar minimum within {} m / {}° of ground truth (fraction of frames; median |offset| in m or °)",
            c.tolerance_m, c.tolerance_deg
        );
        let w = name_width(&reports.iter().collect::<Vec<_>>());
        // One row a report, one 14-character cell a DoF.
        let rows = |s: &mut String, cell: &dyn Fn(&BasinReport, usize) -> String| {
            let _ = write!(s, "{:<w$} {:>6}", "model", "frames");
            for n in AXIS_NAMES {
                let _ = write!(s, " {n:>14}");
            }
            s.push('\n');
            for r in reports {
                let _ = write!(s, "{:<w$} {:>6}", r.model, r.frames.len());
                for j in 0..6 {
                    let _ = write!(s, " {}", cell(r, j));
                }
                s.push('\n');
            }
        };
        rows(&mut s, &|r, j| format!("{:>5.2} ({:>5.2})", r.within[j], r.median_abs[j]));
        let _ = writeln!(
            s,
            "Frames within tolerance, and the 95 % Wilson interval of the fraction (\"most frames\" for sure where it starts above 0.50)"
        );
        rows(&mut s, &|r, j| {
            let [lo, hi] = r.within_interval95[j];
            format!("{:>3} {lo:>4.2}–{hi:<4.2}", r.within_frames[j])
        });
        s
    }
}

/// What [`read_reports`] takes of each report in a `basin --json` file. The fractions, intervals and depths are
/// recomputed from the frames, so they cannot disagree with the minima they summarize.
#[derive(Deserialize)]
struct StoredReport {
    model: String,
    config: BasinConfig,
    frames: Vec<BasinFrame>,
}

/// The reports of a `basin --json` file: each model's, the oracle's, and the rows derived from them.
pub fn read_reports(path: &Path) -> Result<Vec<BasinReport>, LocalizeError> {
    let input = |problem: String| LocalizeError::Input { path: path.to_path_buf(), problem };
    let text = std::fs::read_to_string(path).map_err(|e| input(format!("cannot read the file: {e}")))?;
    let stored: Vec<StoredReport> =
        serde_json::from_str(&text).map_err(|e| input(format!("not a `drlisa lab basin --json` report: {e}")))?;
    if stored.is_empty() {
        return Err(input("the file holds no report".into()));
    }
    stored
        .into_iter()
        .map(|r| {
            let c = &r.config;
            if c.steps < 3 || c.steps % 2 == 0 || !(c.tolerance_m > 0.0 && c.tolerance_deg > 0.0) {
                return Err(input(format!("report `{}`: its sweep settings are not a basin run's", r.model)));
            }
            if r.frames.is_empty() {
                return Err(input(format!("report `{}` has no frames", r.model)));
            }
            Ok(BasinReport::from_frames(r.model, r.config, r.frames))
        })
        .collect()
}

/// The sweep settings that make two reports' counts comparable.
fn sweep_key(c: &BasinConfig) -> ([f64; 6], usize, f64, f64) {
    (c.half, c.steps, c.tolerance_m, c.tolerance_deg)
}

impl BasinReport {
    /// One model's reports on several drives as one: all their frames, judged with the same tolerances. An error
    /// where the reports were swept differently (widths, samples or tolerances), which would make their counts
    /// incomparable. Frame numbers repeat across drives, so the pooled report is for counting only.
    pub fn pooled(name: String, reports: &[&BasinReport]) -> Result<BasinReport, String> {
        let first = reports.first().ok_or("no reports to pool")?;
        if let Some(r) = reports.iter().find(|r| sweep_key(&r.config) != sweep_key(&first.config)) {
            return Err(format!(
                "`{}` and `{}` were swept differently (widths, samples or tolerances)",
                first.model, r.model
            ));
        }
        let frames = reports.iter().flat_map(|r| r.frames.iter().cloned()).collect();
        Ok(BasinReport::from_frames(name, first.config, frames))
    }

    /// Per DoF, how many of `reports` have most of their frames (more than half) within tolerance.
    pub fn with_most_frames(reports: &[&BasinReport]) -> [usize; 6] {
        std::array::from_fn(|j| reports.iter().filter(|r| 2 * r.within_frames[j] > r.frames.len()).count())
    }
}

/// `drlisa lab basin-summary`: the reports of several `basin --json` files, one `(label, reports)` a drive, grouped
/// by model. Each model gets a row a drive, then, where it was swept on two drives or more, the row of all its
/// frames pooled, and a last table says on how many of its drives it has most frames on each DoF. An error where
/// the files' sweeps differ.
pub fn summary(files: &[(String, Vec<BasinReport>)]) -> Result<String, String> {
    use std::fmt::Write as _;
    let all: Vec<(&str, &BasinReport)> =
        files.iter().flat_map(|(label, rs)| rs.iter().map(move |r| (label.as_str(), r))).collect();
    let Some(&(first_label, first)) = all.first() else { return Err("no reports to summarize".into()) };
    if let Some((label, r)) = all.iter().find(|(_, r)| sweep_key(&r.config) != sweep_key(&first.config)) {
        return Err(format!(
            "{label} (`{}`) was swept differently from {first_label} (`{}`): widths, samples or tolerances",
            r.model, first.model
        ));
    }
    let mut models: Vec<&str> = Vec::new();
    for (_, r) in &all {
        if !models.contains(&r.model.as_str()) {
            models.push(&r.model);
        }
    }
    let (mut rows, mut most) = (Vec::new(), Vec::new());
    for m in models {
        let mine: Vec<(&str, &BasinReport)> = all.iter().copied().filter(|(_, r)| r.model == m).collect();
        for (label, r) in &mine {
            rows.push(BasinReport { model: format!("{m} @ {label}"), ..(*r).clone() });
        }
        if mine.len() >= 2 {
            let reports: Vec<&BasinReport> = mine.iter().map(|&(_, r)| r).collect();
            rows.push(BasinReport::pooled(format!("{m}, pooled ({} drives)", mine.len()), &reports)?);
            most.push((m, reports.len(), BasinReport::with_most_frames(&reports)));
        }
    }
    let mut s = BasinReport::table(&rows);
    if !most.is_empty() {
        let w = most.iter().map(|(m, ..)| m.chars().count()).max().unwrap_or(0).max(28);
        let _ = writeln!(s, "Drives with most frames (more than half) within tolerance");
        let _ = write!(s, "{:<w$} {:>6}", "model", "drives");
        for n in AXIS_NAMES {
            let _ = write!(s, " {n:>6}");
        }
        s.push('\n');
        for (m, n, k) in most {
            let _ = write!(s, "{m:<w$} {n:>6}");
            for k in k {
                let _ = write!(s, " {:>6}", format!("{k}/{n}"));
            }
            s.push('\n');
        }
    }
    Ok(s)
}

/// The 95 % Wilson score interval of a fraction `k / n` (z = 1.96): unlike `p ± z·√(p(1−p)/n)` it stays within
/// [0, 1] and does not shrink to nothing at 0 or n of n. `[0, 1]` for no frames.
pub fn wilson_interval(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    const Z: f64 = 1.959_963_984_540_054;
    let (n, p) = (n as f64, k.min(n) as f64 / n as f64);
    let z2 = Z * Z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// One frame's share of the whole run's progress.
struct FramePart<'a> {
    inner: &'a dyn Progress,
    frame: usize,
    index: u64,
    of: u64,
}

impl Progress for FramePart<'_> {
    fn update(&self, stage: &str, done: u64, total: u64) {
        self.inner.update(&format!("frame {}: {stage}", self.frame), self.index * total + done, self.of * total);
    }
    fn cancelled(&self) -> bool {
        self.inner.cancelled()
    }
}

/// Sweeps J_radar around ground truth on each of `frames` of `seq` (every `config.azimuth_stride`-th azimuth),
/// with `loaded`'s model against the map in `maps`. Frames without ground truth are skipped.
#[allow(clippy::too_many_arguments)]
pub fn cost_basins(
    seq: &Sequence,
    maps: &mut MapContext,
    loaded: &LoadedModel,
    name: &str,
    frames: &[usize],
    config: &LocalizeConfig,
    basin: &BasinConfig,
    progress: &dyn Progress,
) -> Result<BasinReport, LocalizeError> {
    let tracker = Tracker::new(seq, Some(loaded), *config)?;
    let half = basin.half_si();
    let mut out = Vec::new();
    for (n, &k) in frames.iter().enumerate() {
        if k >= seq.radar.len() {
            return Err(LocalizeError::Config(format!(
                "frame {k} is beyond the sequence's {} frames",
                seq.radar.len()
            )));
        }
        let (vertex, _) = tracker.prior(maps, k, InitialPose::GroundTruth)?;
        let Some(gt) = tracker.ground_truth(maps, k, vertex) else { continue };
        let (_, scan) = tracker.measured_scan(k)?;
        let tracer = maps.tracer(vertex)?;
        // The plain sum over the azimuths evaluated, as the oracle's cost and the sensitivity are: the curves
        // and depths of models and oracle are then in the same units (a scale moves no minimum).
        let cost = ScanCost { scale_to_scan: false, ..ScanCost::new(tracer, loaded, &scan, gt, config) };
        let part = FramePart { inner: progress, frame: k, index: n as u64, of: frames.len() as u64 };
        // The radar term only: the prior is centred on the sweep's centre and would pull every minimum there.
        let (mut argmin, mut argmin_correlation) = ([0.0; 6], [0.0; 6]);
        let mut argmin_bands = vec![[0.0; 6]; if basin.bands { BANDS_M.len() } else { 0 }];
        let band_bins = BANDS_M.map(|(a, b)| {
            let bin = |m: f64| ((m / loaded.model.config.resolution_m).ceil() as usize).min(scan.n_r);
            (bin(a), bin(b))
        });
        let steps = basin.steps.max(2) | 1;
        let (_, at_truth, _) = cost.predict(&cost.pose(&[0.0; 6]));
        let (mut costs, mut sensitivity) = (vec![vec![0.0; steps]; 6], vec![vec![0.0; steps]; 6]);
        for j in 0..6 {
            let (mut best, mut best_c) = ((f64::INFINITY, 0.0), (f64::INFINITY, 0.0));
            let mut best_bands = vec![(f64::INFINITY, 0.0); argmin_bands.len()];
            for (i, o) in offsets(half[j], steps).into_iter().enumerate() {
                if part.cancelled() {
                    return Err(crate::progress::Cancelled.into());
                }
                let mut eps = [0.0; 6];
                eps[j] = o;
                let (_, pred, _) = cost.predict(&cost.pose(&eps));
                let radar = cost.residual(&pred);
                costs[j][i] = radar;
                sensitivity[j][i] = half_squared_change(&at_truth, &pred);
                let c = 1.0 - correlation(&scan, &cost.azimuths, &pred);
                if radar < best.0 {
                    best = (radar, o);
                }
                if c < best_c.0 {
                    best_c = (c, o);
                }
                for (b, &(from, to)) in best_bands.iter_mut().zip(&band_bins) {
                    let part = band_error(&scan, &cost.azimuths, &pred, from..to);
                    if part < b.0 {
                        *b = (part, o);
                    }
                }
                part.update(&format!("cost slice {}", AXIS_NAMES[j]), (j * steps + i + 1) as u64, 6 * steps as u64);
            }
            (argmin[j], argmin_correlation[j]) = (best.1, best_c.1);
            argmin_bands.iter_mut().zip(&best_bands).for_each(|(a, b)| a[j] = b.1);
        }
        out.push(BasinFrame {
            frame: k,
            argmin,
            argmin_correlation: Some(argmin_correlation),
            argmin_bands,
            costs,
            sensitivity,
        });
    }
    if out.is_empty() {
        return Err(LocalizeError::Config(format!(
            "{}: none of the {} frames asked for has a ground-truth pose to sweep around",
            seq.root.display(),
            frames.len()
        )));
    }
    Ok(BasinReport::from_frames(name.to_string(), *basin, out))
}

/// `½ Σ‖m̃ − m‖²` over the range bins `bins` of `azimuths` of `scan` (predictions in their order).
fn band_error(
    scan: &crate::localize::cost::MeasuredScan,
    azimuths: &[usize],
    pred: &[f32],
    bins: std::ops::Range<usize>,
) -> f64 {
    let n_r = scan.n_r;
    let sum: f64 = azimuths
        .iter()
        .enumerate()
        .map(|(k, &i)| {
            let p = &pred[k * n_r + bins.start..k * n_r + bins.end];
            scan.row(i)[bins.clone()].iter().zip(p).map(|(a, b)| ((a - b) * (a - b)) as f64).sum::<f64>()
        })
        .sum();
    0.5 * sum
}

/// `½ Σ‖b − a‖²` of two predictions of the same azimuths.
fn half_squared_change(a: &[f32], b: &[f32]) -> f64 {
    0.5 * a.iter().zip(b).map(|(x, y)| ((x - y) * (x - y)) as f64).sum::<f64>()
}

/// `⟨m̃, m⟩ / (‖m̃‖‖m‖)` over `azimuths` of `scan` (predictions in their order), 0 where either is empty.
fn correlation(scan: &crate::localize::cost::MeasuredScan, azimuths: &[usize], pred: &[f32]) -> f64 {
    let n_r = scan.n_r;
    let (mut mf, mut mm, mut ff) = (0.0, 0.0, 0.0);
    for (k, &i) in azimuths.iter().enumerate() {
        for (a, b) in scan.row(i).iter().zip(&pred[k * n_r..(k + 1) * n_r]) {
            let (a, b) = (*a as f64, *b as f64);
            (mf, mm, ff) = (mf + a * b, mm + a * a, ff + b * b);
        }
    }
    if mm > 0.0 && ff > 0.0 { mf / (mm * ff).sqrt() } else { 0.0 }
}

/// The same sweeps with the simulator as the forward model ([`crate::sim::oracle`]): J_radar between the
/// recorded scan and the mean of `basin.oracle_draws` re-renderings at each swept pose (fresh speckle each), all
/// prepared as the localizer prepares a scan (with `loaded`'s normalization; `loaded`'s network is not used).
/// Frame by frame it says whether the scan itself puts its minimum at ground truth. Checks first that the oracle
/// re-renders the recorded scan byte for byte, so that it is the world the sequence was recorded in.
#[allow(clippy::too_many_arguments)]
pub fn oracle_basins(
    seq: &Sequence,
    oracle: &crate::sim::oracle::Oracle,
    mut maps: Option<&mut MapContext>,
    loaded: &LoadedModel,
    frames: &[usize],
    config: &LocalizeConfig,
    basin: &BasinConfig,
    progress: &dyn Progress,
) -> Result<BasinReport, LocalizeError> {
    let draws = basin.oracle_draws.max(1);
    let config = &match basin.oracle_no_filter {
        // The model's crop and normalization, without the filter.
        true => LocalizeConfig { filter: Some(FilterConfig { enabled: false, ..loaded.sidecar.filter }), ..*config },
        false => *config,
    };
    let tracker = Tracker::new(seq, Some(loaded), *config)?;
    let half = basin.half_si();
    let steps = basin.steps.max(2) | 1;
    let mut out = Vec::new();
    for (n, &k) in frames.iter().enumerate() {
        if k >= seq.radar.len() || k >= oracle.frames() {
            return Err(LocalizeError::Config(format!(
                "frame {k} is beyond the sequence's {} frames",
                seq.radar.len().min(oracle.frames())
            )));
        }
        if oracle.stamp(k) != seq.radar[k].timestamp_us {
            return Err(LocalizeError::Input {
                path: seq.root.clone(),
                problem: format!(
                    "frame {k} is stamped {}, the simulation's configuration says {}",
                    seq.radar[k].timestamp_us,
                    oracle.stamp(k)
                ),
            });
        }
        let recorded = seq.radar_scan(k)?;
        let same_world = oracle.materials_recorded() && !basin.oracle_on_map;
        if n == 0 && same_world && oracle.scan(k, &[0.0; 6]).power != recorded.power {
            return Err(LocalizeError::Input {
                path: seq.root.clone(),
                problem: format!(
                    "the simulator no longer renders frame {k} as recorded (the generator changed since the \
                     sequence was written); simulate it again for an oracle"
                ),
            });
        }
        let (_, measured) = tracker.prepare_scan(k, &recorded)?;
        let used = crate::localize::cost::strided_azimuths(measured.azimuths(), config.azimuth_stride);
        let n_r = measured.n_r;
        let mask = match basin.oracle_bins {
            OracleBins::All => None,
            bins => {
                let maps = maps.as_deref_mut().ok_or_else(|| {
                    LocalizeError::Config("the oracle's lidar bins need the map (none was given)".into())
                })?;
                let seen = lidar_bins(&tracker, maps, loaded, &measured, k, config)?;
                Some(seen.into_iter().map(|s| s == (bins == OracleBins::Lidar)).collect::<Vec<bool>>())
            }
        };
        let on_map = match basin.oracle_on_map {
            false => None,
            true => {
                let maps = maps.as_deref_mut().ok_or_else(|| {
                    LocalizeError::Config("the oracle on the map needs the map (none was given)".into())
                })?;
                let (vertex, _) = tracker.prior(maps, k, InitialPose::GroundTruth)?;
                let mesh = maps.map.load_mesh(&maps.dir, vertex)?;
                Some(oracle.on_mesh(&mesh, &maps.map.vertices[vertex].pose()))
            }
        };
        let part = FramePart { inner: progress, frame: k, index: n as u64, of: frames.len() as u64 };
        let mut argmin = [0.0; 6];
        let mut costs = vec![vec![0.0; steps]; 6];
        for (j, a) in argmin.iter_mut().enumerate() {
            let offs = offsets(half[j], steps);
            let mut best = (f64::INFINITY, 0.0);
            for (s, &o) in offs.iter().enumerate() {
                if part.cancelled() {
                    return Err(crate::progress::Cancelled.into());
                }
                let mut eps = [0.0; 6];
                eps[j] = o;
                // The prediction: the mean prepared waveform over fresh speckle draws at ε.
                let receptions = match &on_map {
                    Some(o) => o.draws(k, &eps, draws, basin.oracle_resample_beam),
                    None if basin.oracle_resample_beam => oracle.draws_resampled(k, &eps, draws),
                    None => oracle.draws(k, &eps, draws),
                };
                let mut waveforms = Vec::with_capacity(draws);
                for png in receptions {
                    waveforms.push(tracker.prepare_scan(k, &png)?.1.waveforms);
                }
                let (mut pred, mut noise) = draws_mean_and_noise(&waveforms);
                if let Some(mask) = &mask {
                    // Bins outside the mask cost nothing: the prediction there is the measurement.
                    for (u, &i) in used.iter().enumerate() {
                        for b in 0..n_r {
                            if !mask[u * n_r + b] {
                                pred[i * n_r + b] = measured.row(i)[b];
                                noise[i * n_r + b] = 0.0;
                            }
                        }
                    }
                }
                let mut j_radar = half_squared_error(&measured, &used, |_, i| &pred[i * n_r..(i + 1) * n_r]);
                if basin.oracle_unbiased {
                    let rows = used.iter().map(|&i| &noise[i * n_r..(i + 1) * n_r]);
                    j_radar -= 0.5 * rows.flatten().map(|&v| v as f64).sum::<f64>();
                }
                costs[j][s] = j_radar;
                if j_radar < best.0 {
                    best = (j_radar, o);
                }
                part.update(&format!("oracle sweep {}", AXIS_NAMES[j]), (j * steps + s + 1) as u64, 6 * steps as u64);
            }
            *a = best.1;
        }
        out.push(BasinFrame { costs, ..BasinFrame::new(k, argmin) });
    }
    if out.is_empty() {
        return Err(LocalizeError::Config(format!("{}: no frames asked for", seq.root.display())));
    }
    let mut name = match basin.oracle_bins {
        OracleBins::All => "oracle (simulator)",
        OracleBins::Lidar => "oracle, lidar bins",
        OracleBins::NoLidar => "oracle, other bins",
    }
    .to_string();
    if basin.oracle_resample_beam {
        name += ", beam resampled";
    }
    if basin.oracle_unbiased {
        name += ", unbiased";
    }
    if basin.oracle_no_filter {
        name += ", no filter";
    }
    if basin.oracle_on_map {
        name += ", on the map (2 materials)";
    } else if !oracle.materials_recorded() {
        name += ", 2 materials";
    }
    Ok(BasinReport::from_frames(name, *basin, out))
}

/// The mean of D prepared waveforms and, per bin, the variance of that mean as an estimate of the expectation:
/// the sample variance over D − 1, divided by D (zero with a single draw, which cannot tell).
fn draws_mean_and_noise(waveforms: &[Vec<f32>]) -> (Vec<f32>, Vec<f32>) {
    let d = waveforms.len();
    let len = waveforms.first().map_or(0, Vec::len);
    let mut mean = vec![0f64; len];
    for w in waveforms {
        mean.iter_mut().zip(w).for_each(|(m, &x)| *m += x as f64 / d as f64);
    }
    let mut noise = vec![0f64; len];
    if d >= 2 {
        for w in waveforms {
            noise.iter_mut().zip(w).zip(&mean).for_each(|((v, &x), m)| *v += (x as f64 - m).powi(2));
        }
        noise.iter_mut().for_each(|v| *v /= ((d - 1) * d) as f64);
    }
    (mean.into_iter().map(|m| m as f32).collect(), noise.into_iter().map(|v| v as f32).collect())
}

/// Per used azimuth of frame `k` and range bin (`[azimuth][n_r]`): whether the bin lies within the co-visibility
/// window (±4 bins) of a range of the frame's ground-truth patch.
fn lidar_bins(
    tracker: &Tracker,
    maps: &mut MapContext,
    loaded: &LoadedModel,
    measured: &crate::localize::cost::MeasuredScan,
    k: usize,
    config: &LocalizeConfig,
) -> Result<Vec<bool>, LocalizeError> {
    let (vertex, _) = tracker.prior(maps, k, InitialPose::GroundTruth)?;
    let gt = tracker.ground_truth(maps, k, vertex).ok_or_else(|| {
        LocalizeError::Config(format!("frame {k} has no ground-truth pose to take the lidar's bins at"))
    })?;
    let tracer = maps.tracer(vertex)?;
    let stack = ScanCost::new(tracer, loaded, measured, gt, config).render(&gt);
    let (n_r, res) = (loaded.model.config.n_r, loaded.model.config.resolution_m);
    let s = stack.size as i64;
    let x = tch::Tensor::from_slice(&stack.ranges).view([stack.len() as i64, 1, s, s]);
    let occ = crate::model::occupancy(&x, n_r, res);
    let occ = Vec::<f32>::try_from(occ.flatten(0, 1)).expect("float tensor");
    Ok(widened(&occ, n_r as usize, 4))
}

/// Rows of `n` bins: whether each bin lies within `window` bins of an occupied one (the paper's region R, C
/// widened).
fn widened(occupancy: &[f32], n: usize, window: usize) -> Vec<bool> {
    (0..occupancy.len())
        .map(|i| {
            let (row, b) = (i / n, i % n);
            (b.saturating_sub(window)..(b + window + 1).min(n)).any(|c| occupancy[row * n + c] > 0.0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::{
        BasinConfig, BasinFrame, BasinReport, band_error, correlation, draws_mean_and_noise, half_squared_change,
        half_squared_error, read_reports, summary, widened, wilson_interval,
    };

    #[test]
    fn depth_is_the_median_cost_at_the_truth_and_rise_at_the_ends() {
        // Three frames of 3-sample sweeps: costs (end, truth, end) = (t + a·j, t, t + b·j) on axis j.
        let frame = |k: usize, t: f64, a: f64, b: f64| BasinFrame {
            costs: (0..6).map(|j| vec![t + a * j as f64, t, t + b * j as f64]).collect(),
            ..BasinFrame::new(k, [0.0; 6])
        };
        let frames = vec![frame(0, 10.0, 1.0, 3.0), frame(1, 30.0, 0.0, 0.0), frame(2, 20.0, 2.0, 4.0)];
        let r = BasinReport::from_frames("m".into(), BasinConfig::default(), frames.clone());
        // Of an even count, the mean of the middle two: truths 10, 20, 30, 50 give 25.
        let four = [frames.clone(), vec![frame(3, 50.0, 0.0, 0.0)]].concat();
        let d4 = BasinReport::from_frames("m".into(), BasinConfig::default(), four).depth.unwrap();
        assert_eq!(d4.cost_at_truth, 25.0);
        let d = r.depth.expect("every frame kept its curves");
        assert_eq!(d.cost_at_truth, 20.0);
        // Rises 2j, 0 and 3j: the median is 2j.
        assert_eq!(d.rise_at_ends, std::array::from_fn(|j| 2.0 * j as f64));
        let table = BasinReport::depth_table(std::slice::from_ref(&r));
        assert!(table.lines().nth(2).is_some_and(|l| l.starts_with('m') && l.contains("20.00")), "{table}");
        // A report without curves (the bands', the correlation's) has no depth and no row.
        let bare = BasinReport::from_frames("b".into(), BasinConfig::default(), vec![BasinFrame::new(0, [0.0; 6])]);
        assert!(bare.depth.is_none() && BasinReport::depth_table(&[bare]).is_empty());
        assert_eq!(half_squared_change(&[1.0, 2.0], &[1.0, 4.0]), 2.0);

        // With the unbiased oracle in the run, each model's excess over it at the truth, on the frames both swept.
        let unbiased = BasinConfig { oracle_unbiased: true, ..BasinConfig::default() };
        let oracle = BasinReport::from_frames(
            "o".into(),
            unbiased,
            vec![frame(0, 4.0, 1.0, 1.0), frame(2, 5.0, 1.0, 1.0), frame(7, 1.0, 1.0, 1.0)],
        );
        // Frames 0 and 2 shared: excesses 6 and 15, median 10.5; frame 1 has no oracle frame.
        assert_eq!(r.excess_at_truth(&oracle), Some(10.5));
        let table = BasinReport::depth_table(&[r.clone(), oracle.clone()]);
        let lines: Vec<&str> = table.lines().collect();
        assert!(lines[1].ends_with("over speckle"), "{table}");
        assert!(lines[2].starts_with('m') && lines[2].ends_with("10.50"), "{table}");
        assert!(lines[3].starts_with('o') && lines[3].ends_with('–'), "{table}");
        // A plain oracle is no speckle reference: no such column.
        let plain = BasinReport { config: BasinConfig::default(), ..oracle };
        assert!(!BasinReport::depth_table(&[r, plain]).contains("over speckle"));
    }

    /// Three azimuths of three bins: rows (0, 0.5, 1), (0, 0.2, 0), (0.3, 0, 0).
    fn three_by_three() -> crate::localize::cost::MeasuredScan {
        crate::localize::cost::MeasuredScan {
            time_us: 0,
            azimuths_rad: vec![0.0, 1.0, 2.0],
            waveforms: vec![0.0, 0.5, 1.0, 0.0, 0.2, 0.0, 0.3, 0.0, 0.0],
            n_r: 3,
            delta: Vec::new(),
            evidence_bins: 5,
        }
    }

    #[test]
    fn the_two_stage_row_takes_each_stage_its_axes_on_the_shared_frames() {
        let config = BasinConfig::default();
        let report = |name: &str, frames: &[(usize, crate::se3::Vec6)]| {
            let frames = frames.iter().map(|&(k, a)| BasinFrame::new(k, a)).collect();
            BasinReport::from_frames(name.into(), config, frames)
        };
        let d = 0.5f64.to_radians();
        let planar = report("A", &[(1, [0.0, 0.05, 0.4, d, d, 0.0]), (5, [0.3, 0.0, 0.4, d, d, 0.0])]);
        let oop = report("B", &[(1, [0.6, 0.6, 0.0, 0.0, 0.1f64.to_radians(), d]), (9, [0.0; 6])]);
        let two = BasinReport::two_stage(&planar, &oop).unwrap();
        assert_eq!(two.model, "A + B (z, roll, pitch)");
        assert_eq!(two.frames.len(), 1, "only frame 1 was swept by both");
        assert_eq!(two.frames[0].argmin, [0.0, 0.05, 0.0, 0.0, 0.1f64.to_radians(), 0.0]);
        assert_eq!(two.within, [1.0; 6]);
        assert!(two.depth.is_none());
        assert!(BasinReport::two_stage(&planar, &report("C", &[(7, [0.0; 6])])).is_none());
    }

    #[test]
    fn fractions_come_with_their_counts_and_wilson_intervals() {
        let close = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 5e-4 && (a[1] - b[1]).abs() < 5e-4;
        // 11 of 23: 0.292–0.670, so "half the frames" cannot be told from "most".
        assert!(close(wilson_interval(11, 23), [0.2924, 0.6704]), "{:?}", wilson_interval(11, 23));
        // The ends stay inside [0, 1] and keep a width: 0 of 10 is not "never".
        assert!(close(wilson_interval(0, 10), [0.0, 0.2775]), "{:?}", wilson_interval(0, 10));
        assert!(close(wilson_interval(10, 10), [0.7225, 1.0]), "{:?}", wilson_interval(10, 10));
        assert_eq!(wilson_interval(0, 0), [0.0, 1.0]);

        // Three frames: z within tolerance (0.1 m) on two, roll (0.2°) on one.
        let a = |z: f64, roll_deg: f64| [0.0, 0.0, z, roll_deg.to_radians(), 0.0, 0.0];
        let frames = [a(0.05, 0.4), a(-0.1, 0.2), a(0.15, -0.6)];
        let frames = frames.iter().enumerate().map(|(k, &m)| BasinFrame::new(k, m)).collect();
        let r = BasinReport::from_frames("m".into(), BasinConfig::default(), frames);
        assert_eq!(r.within_frames, [3, 3, 2, 1, 3, 3]);
        assert_eq!(r.within[2], 2.0 / 3.0);
        assert_eq!(r.within_interval95[2], wilson_interval(2, 3));
        let table = BasinReport::table(std::slice::from_ref(&r));
        print!("{table}");
        let row = table.lines().last().unwrap();
        assert!(row.starts_with('m') && row.contains("  2 0.21–0.94") && row.contains("  1 0.06–0.79"), "{table}");
    }

    #[test]
    fn drives_pool_into_one_count_and_a_count_of_drives() {
        // z offsets of two drives' frames: within 0.1 m on 2 of 3 and on 1 of 4.
        let report = |name: &str, z: &[f64]| {
            let frames = z.iter().enumerate().map(|(k, &z)| BasinFrame::new(k, [0.0, 0.0, z, 0.0, 0.0, 0.0])).collect();
            BasinReport::from_frames(name.into(), BasinConfig::default(), frames)
        };
        let (a, b) = (report("m", &[0.0, 0.1, 0.3]), report("m", &[0.0, 0.2, -0.4, 0.5]));
        let pooled = BasinReport::pooled("m, pooled".into(), &[&a, &b]).unwrap();
        assert_eq!(pooled.frames.len(), 7);
        assert_eq!(pooled.within_frames, [7, 7, 3, 7, 7, 7]);
        assert_eq!(pooled.within_interval95[2], wilson_interval(3, 7));
        assert_eq!(BasinReport::with_most_frames(&[&a, &b]), [2, 2, 1, 2, 2, 2]);
        let wider = BasinReport { config: BasinConfig { tolerance_m: 0.2, ..BasinConfig::default() }, ..b.clone() };
        assert!(BasinReport::pooled("p".into(), &[&a, &wider]).unwrap_err().contains("swept differently"));

        // Through `basin --json` files: written, read back with the counts recomputed, summarized.
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let write = |name: &str, reports: &[BasinReport]| {
            let path = dir.join(name);
            std::fs::write(&path, serde_json::to_string_pretty(reports).unwrap()).unwrap();
            path
        };
        let other = report("o", &[0.0]);
        let files =
            [("one", write("one.json", &[a.clone(), other])), ("two", write("two.json", std::slice::from_ref(&b)))];
        let files: Vec<(String, Vec<BasinReport>)> =
            files.iter().map(|(label, p)| (label.to_string(), read_reports(p).unwrap())).collect();
        assert_eq!(files[0].1[0].within_frames, a.within_frames);
        let text = summary(&files).unwrap();
        print!("{text}");
        let line = |start: &str| text.lines().rfind(|l| l.starts_with(start)).unwrap().to_string();
        assert!(line("m, pooled (2 drives)").contains("  3 0.16–0.75"), "{text}");
        assert!(line("m @ two").contains("  1 0.05–0.70"), "{text}");
        assert!(!text.contains("o, pooled"), "one drive is nothing to pool: {text}");
        let most = line("m ");
        assert!(
            most.split_whitespace().collect::<Vec<_>>() == ["m", "2", "2/2", "2/2", "1/2", "2/2", "2/2", "2/2"],
            "{text}"
        );
        let mixed = vec![files[0].clone(), ("wide".into(), vec![wider])];
        assert!(summary(&mixed).unwrap_err().contains("wide (`m`) was swept differently"));

        // Bad files name themselves and the problem.
        let bad = write("bad.json", &[]);
        let e = read_reports(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.json") && e.contains("no report"), "{e}");
        std::fs::write(&bad, "{\"model\": 1}").unwrap();
        let e = read_reports(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.json") && e.contains("not a `drlisa lab basin --json` report"), "{e}");
        let e = read_reports(&dir.join("missing.json")).unwrap_err().to_string();
        assert!(e.contains("missing.json") && e.contains("cannot read"), "{e}");
    }

    #[test]
    fn correlation_is_scale_free_and_zero_without_energy() {
        let scan = three_by_three();
        // Azimuths 0 and 2; the prediction twice the measurement: a perfect shape, whatever its level.
        let twice = [0.0, 1.0, 2.0, 0.6, 0.0, 0.0];
        assert!((correlation(&scan, &[0, 2], &twice) - 1.0).abs() < 1e-12);
        // Energy only where the measurement has none: orthogonal.
        assert_eq!(correlation(&scan, &[0, 2], &[1.0, 0.0, 0.0, 0.0, 0.4, 0.7]), 0.0);
        // Only the stronger of azimuth 0's two returns predicted: 1 / √(0.5² + 1²).
        let m = correlation(&scan, &[0], &[0.0, 0.0, 1.0]);
        assert!((m - 1.0 / 1.25f64.sqrt()).abs() < 1e-12, "{m}");
        assert_eq!(correlation(&scan, &[0, 2], &[0.0; 6]), 0.0, "no prediction: no fit");
    }

    #[test]
    fn band_errors_split_the_whole_error() {
        let scan = three_by_three();
        // Azimuths 0 and 2, each row's own errors: 0.1, 0, 0.5 and −0.3, 0.2, 0.
        let pred = [0.1, 0.5, 0.5, 0.0, 0.2, 0.0];
        let whole = half_squared_error(&scan, &[0, 2], |k, _| &pred[k * 3..k * 3 + 3]);
        let (near, far) = (band_error(&scan, &[0, 2], &pred, 0..1), band_error(&scan, &[0, 2], &pred, 1..3));
        assert!((near - 0.5 * (0.01 + 0.09)).abs() < 1e-7, "{near}");
        assert!((far - 0.5 * (0.25 + 0.04)).abs() < 1e-7, "{far}");
        assert!((near + far - whole).abs() < 1e-7);
    }

    #[test]
    fn the_draws_noise_is_the_variance_of_their_mean() {
        // Two bins: one that never changes, one that alternates 0, 2, 0, 2 (sample variance 4/3).
        let draws: Vec<Vec<f32>> = [0.0, 2.0, 0.0, 2.0].iter().map(|&x| vec![0.5, x]).collect();
        let (mean, noise) = draws_mean_and_noise(&draws);
        assert_eq!(mean, vec![0.5, 1.0]);
        assert_eq!(noise[0], 0.0);
        assert!((noise[1] - 4.0 / 3.0 / 4.0).abs() < 1e-6, "{noise:?}");
        // A single draw says nothing of its own noise.
        assert_eq!(draws_mean_and_noise(&draws[..1]).1, vec![0.0, 0.0]);
    }

    #[test]
    fn the_lidar_window_widens_each_row_on_its_own() {
        // Two rows of 12 bins; row 0 occupied at bin 5, row 1 at bin 0 and 11.
        let mut occ = vec![0.0f32; 24];
        occ[5] = 1.0;
        occ[12] = 1.0;
        occ[23] = 0.5;
        let w = widened(&occ, 12, 2);
        let row0: Vec<usize> = (0..12).filter(|&b| w[b]).collect();
        let row1: Vec<usize> = (0..12).filter(|&b| w[12 + b]).collect();
        assert_eq!(row0, [3, 4, 5, 6, 7]);
        // Row 0's window does not spill into row 1, nor row 1's edges past the row.
        assert_eq!(row1, [0, 1, 2, 9, 10, 11]);
        assert!(widened(&[0.0; 12], 12, 4).iter().all(|&b| !b));
    }
}
