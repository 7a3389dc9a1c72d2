//! The Dr-LiSA objective for one radar scan (paper §III-C, SPEC §2):
//!
//! `J(ε) = ½ Σᵢ ‖m̃ᵢ − mᵢ(ΔTᵢ · exp(ε^) · Ť_rm)‖² + λ Σⱼ (εⱼ/σⱼ)²`
//!
//! with `m̃ᵢ` the preprocessed measured waveform of azimuth i, `mᵢ` the forward model's prediction from the patch
//! rendered at that azimuth's pose, `ΔTᵢ` the fixed intra-scan motion and ε = [ρ; φ] a left perturbation of the
//! prior `Ť_rm` (T_radar←map, the map being the active submap's lidar vertex frame).

use crate::model::{ForwardModel, predict_between};
use crate::patch::{PatchRenderer, PatchStack};
use crate::radar::{FilterConfig, PolarScan, correct_ranges, preprocess};
use crate::se3::{self, Vec6};
use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The SE(3) prior `λ Σⱼ (εⱼ/σⱼ)²` (no ½, as the reference writes it).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Prior {
    /// σ of x, y, z, m. Default (0.5, 0.2, 0.2) — the paper's: the longitudinal axis is the least certain.
    pub sigma_m: [f64; 3],
    /// σ of roll, pitch, yaw about the radar axes, degrees. Default (1, 1, 0.05).
    pub sigma_deg: [f64; 3],
    /// Weight λ. Default 2.5 (the reference's tracking value; it uses 1 in recovery).
    pub lambda: f64,
}

impl Default for Prior {
    fn default() -> Self {
        Prior { sigma_m: [0.5, 0.2, 0.2], sigma_deg: [1.0, 1.0, 0.05], lambda: 2.5 }
    }
}

impl Prior {
    /// σ per component of ε, in m and rad.
    pub fn sigmas(&self) -> Vec6 {
        std::array::from_fn(|j| if j < 3 { self.sigma_m[j] } else { self.sigma_deg[j - 3].to_radians() })
    }

    pub fn cost(&self, eps: &Vec6) -> f64 {
        let s = self.sigmas();
        self.lambda * (0..6).map(|j| (eps[j] / s[j]).powi(2)).sum::<f64>()
    }

    /// The prior's (constant, diagonal) Hessian `2λ/σⱼ²`.
    pub fn curvature(&self) -> Vec6 {
        let s = self.sigmas();
        std::array::from_fn(|j| 2.0 * self.lambda / (s[j] * s[j]))
    }

    pub fn validate(&self) -> Result<(), String> {
        let s = self.sigmas();
        if !(s.iter().all(|v| v.is_finite() && *v > 0.0)) {
            return Err(format!("prior σ must be positive, got {:?} m and {:?}°", self.sigma_m, self.sigma_deg));
        }
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(format!("prior λ must be ≥ 0, got {}", self.lambda));
        }
        Ok(())
    }
}

/// A radar scan ready for alignment: per-azimuth filtered waveforms on the model's range grid and the intra-scan
/// motion `ΔTᵢ = T_{rᵢ←r_ref}` of each azimuth.
#[derive(Clone, Debug)]
pub struct MeasuredScan {
    /// Stamp of the reference azimuth, µs (the file's name).
    pub time_us: i64,
    pub azimuths_rad: Vec<f64>,
    /// `[azimuth][n_r]`, normalized by the model's scale and clipped to [0, 1] like its training targets.
    pub waveforms: Vec<f32>,
    pub n_r: usize,
    pub delta: Vec<DMat4>,
    /// Bins with evidence (> 0) in the whole scan; a scan without any cannot be aligned.
    pub evidence_bins: usize,
}

impl MeasuredScan {
    /// Corrects the range offset and Doppler (from the body velocity `[v; ω]` of the radar, radar frame),
    /// filters, normalizes, and derives `ΔTᵢ = exp(−(tᵢ − t_ref)·ϖ^)` under constant body velocity, or, with a
    /// `yaw_acceleration` α ≠ 0 (rad/s²), with the yaw rate changing through the scan as `ω + α·(t − t_ref)`.
    pub fn prepare(
        scan: &PolarScan,
        range_offset_m: f64,
        doppler_beta: f64,
        body_velocity: &Vec6,
        yaw_acceleration: f64,
        filter: &FilterConfig,
    ) -> MeasuredScan {
        let v = DVec3::new(body_velocity[0], body_velocity[1], body_velocity[2]);
        let vel = move |_: usize| v;
        let corrected = correct_ranges(scan, range_offset_m, doppler_beta, Some(&vel));
        let mut waveforms = preprocess(&corrected, filter);
        // The filter divided by the normalization; the model's targets were also clipped at 1.
        waveforms.iter_mut().for_each(|w| *w = w.min(1.0));
        let evidence_bins = waveforms.iter().filter(|&&w| w > 0.0).count();
        let t_ref = scan.reference_time_us();
        let delta = scan
            .timestamps_us
            .iter()
            .map(|&t| intra_scan_motion_turning(body_velocity, yaw_acceleration, t - t_ref))
            .collect();
        MeasuredScan {
            time_us: t_ref,
            azimuths_rad: scan.azimuths_rad.clone(),
            waveforms,
            n_r: filter.output_bins,
            delta,
            evidence_bins,
        }
    }

    pub fn azimuths(&self) -> usize {
        self.azimuths_rad.len()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.waveforms[i * self.n_r..(i + 1) * self.n_r]
    }
}

/// `T_{r(t_ref+dt)←r(t_ref)}` for constant body velocity ϖ: the pose moves as `T_wr(t) = T_wr(t_ref)·exp(dt·ϖ^)`.
pub fn intra_scan_motion(body_velocity: &Vec6, dt_us: i64) -> DMat4 {
    let dt = dt_us as f64 * 1e-6;
    se3::se3_exp(&body_velocity.map(|v| -v * dt))
}

/// [`intra_scan_motion`] with the yaw rate changing at `yaw_acceleration` (rad/s²) from its value ω at the
/// reference: the yaw turned by `ω·dt + ½α·dt²`, the velocity taken as constant at the step's mean yaw rate.
pub fn intra_scan_motion_turning(body_velocity: &Vec6, yaw_acceleration: f64, dt_us: i64) -> DMat4 {
    let mut v = *body_velocity;
    v[5] += 0.5 * yaw_acceleration * dt_us as f64 * 1e-6;
    intra_scan_motion(&v, dt_us)
}

/// Wall-clock split of one evaluation, s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalTimes {
    pub render_s: f64,
    pub inference_s: f64,
    pub residual_s: f64,
}

impl std::ops::AddAssign for EvalTimes {
    fn add_assign(&mut self, o: EvalTimes) {
        self.render_s += o.render_s;
        self.inference_s += o.inference_s;
        self.residual_s += o.residual_s;
    }
}

/// One evaluation of the objective.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// `½ Σ‖m̃ − m‖²` over the used azimuths, scaled to all azimuths as [`ScanCost::residual`] says.
    pub radar: f64,
    pub prior: f64,
    pub times: EvalTimes,
}

impl Evaluation {
    pub fn total(&self) -> f64 {
        self.radar + self.prior
    }
}

/// The objective of one scan against one submap, with the model that predicts waveforms.
pub struct ScanCost<'a> {
    pub renderer: PatchRenderer<'a>,
    pub model: &'a ForwardModel,
    pub device: tch::Device,
    pub scan: &'a MeasuredScan,
    pub prior: Prior,
    /// `Ť_rm`: the pose that ε perturbs.
    pub t_prior: DMat4,
    /// The azimuths that enter the cost (all of them in the paper).
    pub azimuths: Vec<usize>,
    /// Patches per inference batch.
    pub batch: usize,
    /// Scale the residual over the used azimuths up to the whole scan (default), so that a strided stage weighs
    /// its evidence against the prior as the full scan would; false: the plain sum over the azimuths evaluated,
    /// the evidence actually looked at.
    pub scale_to_scan: bool,
}

impl<'a> ScanCost<'a> {
    /// The cost of `scan` against the submap behind `tracer` with `loaded`'s model, ε perturbing `t_prior`, under
    /// `config`'s prior, azimuth stride, batch and patch range override (else the model's patch geometry).
    pub fn new(
        tracer: &'a crate::mesh::Tracer,
        loaded: &'a crate::model::LoadedModel,
        scan: &'a MeasuredScan,
        t_prior: DMat4,
        config: &super::LocalizeConfig,
    ) -> ScanCost<'a> {
        ScanCost {
            renderer: PatchRenderer::new(tracer, patch_config(loaded, config)).with_method(config.patch_method),
            model: &loaded.model,
            device: loaded.vs.device(),
            scan,
            prior: config.prior,
            t_prior,
            azimuths: strided_azimuths(scan.azimuths(), config.azimuth_stride),
            batch: config.batch,
            scale_to_scan: true,
        }
    }

    /// The pose `exp(ε^)·Ť_rm` of a perturbation.
    pub fn pose(&self, eps: &Vec6) -> DMat4 {
        se3::se3_exp(eps) * self.t_prior
    }

    /// Renders the used azimuths' patches at `t_rm` (per-azimuth poses `ΔTᵢ·T_rm`).
    pub fn render(&self, t_rm: &DMat4) -> PatchStack {
        self.render_azimuths(t_rm, &self.azimuths)
    }

    /// Renders the patches of `azimuths` (any of the scan's) at `t_rm`.
    pub fn render_azimuths(&self, t_rm: &DMat4, azimuths: &[usize]) -> PatchStack {
        let poses: Vec<DMat4> = azimuths.iter().map(|&i| self.scan.delta[i] * *t_rm).collect();
        let az: Vec<f64> = azimuths.iter().map(|&i| self.scan.azimuths_rad[i]).collect();
        self.renderer.render_scan(&poses, &az)
    }

    /// Predicted waveforms `[used azimuth][n_r]` and the patches they came from.
    pub fn predict(&self, t_rm: &DMat4) -> (PatchStack, Vec<f32>, EvalTimes) {
        self.predict_between(t_rm, || 0.0)
    }

    /// Predicted waveforms `[k][n_r]` of `azimuths[k]` (any of the scan's) at `t_rm`.
    pub fn predict_azimuths(&self, t_rm: &DMat4, azimuths: &[usize]) -> Vec<f32> {
        let patches = self.render_azimuths(t_rm, azimuths);
        predict_between(self.model, &patches, self.device, self.batch, || {})
    }

    /// [`Self::predict`], calling `between` before every inference batch but the first; the seconds it returns
    /// (time it waited) are left out of the inference time.
    pub fn predict_between(&self, t_rm: &DMat4, mut between: impl FnMut() -> f64) -> (PatchStack, Vec<f32>, EvalTimes) {
        let t0 = Instant::now();
        let patches = self.render(t_rm);
        let t1 = Instant::now();
        let mut waited = 0.0;
        let pred = predict_between(self.model, &patches, self.device, self.batch, || waited += between());
        let t2 = Instant::now();
        let inference_s = ((t2 - t1).as_secs_f64() - waited).max(0.0);
        let times = EvalTimes { render_s: (t1 - t0).as_secs_f64(), inference_s, residual_s: 0.0 };
        (patches, pred, times)
    }

    /// `½ Σ‖m̃ − m‖²` of predictions for the used azimuths, scaled up to the whole scan unless
    /// [`Self::scale_to_scan`] is off.
    pub fn residual(&self, pred: &[f32]) -> f64 {
        let n_r = self.scan.n_r;
        self.scaled(half_squared_error(self.scan, &self.azimuths, |k: usize, _| &pred[k * n_r..(k + 1) * n_r]))
    }

    /// A half squared error summed over the used azimuths, scaled up to the whole scan unless
    /// [`Self::scale_to_scan`] is off.
    pub fn scaled(&self, sum: f64) -> f64 {
        if self.scale_to_scan { to_whole_scan(self.scan, self.azimuths.len(), sum) } else { sum }
    }

    /// J(ε).
    pub fn evaluate(&self, eps: &Vec6) -> Evaluation {
        let (_, pred, mut times) = self.predict(&self.pose(eps));
        let t = Instant::now();
        let radar = self.residual(&pred);
        times.residual_s = t.elapsed().as_secs_f64();
        Evaluation { radar, prior: self.prior.cost(eps), times }
    }
}

/// The patch geometry a cost under `config` renders: the model's, with `config`'s near/far range override.
pub fn patch_config(loaded: &crate::model::LoadedModel, config: &super::LocalizeConfig) -> crate::patch::PatchConfig {
    let mut patch = loaded.sidecar.patch;
    if let Some([near, far]) = config.patch_range_m {
        (patch.min_range_m, patch.max_range_m) = (near, far);
    }
    patch
}

/// `½ Σᵢ ‖m̃ᵢ − mᵢ‖²` over `azimuths` of `scan`; `pred(k, i)` is the prediction of the k-th of them, azimuth i.
pub fn half_squared_error<'p>(
    scan: &MeasuredScan,
    azimuths: &[usize],
    pred: impl Fn(usize, usize) -> &'p [f32],
) -> f64 {
    let sum: f64 = azimuths
        .iter()
        .enumerate()
        .map(|(k, &i)| scan.row(i).iter().zip(pred(k, i)).map(|(a, b)| ((a - b) * (a - b)) as f64).sum::<f64>())
        .sum();
    0.5 * sum
}

/// [`half_squared_error`] over `azimuths`, scaled up to the whole scan (as [`ScanCost::residual`] by default).
pub fn scan_residual<'p>(scan: &MeasuredScan, azimuths: &[usize], pred: impl Fn(usize, usize) -> &'p [f32]) -> f64 {
    to_whole_scan(scan, azimuths.len(), half_squared_error(scan, azimuths, pred))
}

/// A sum over `used` of `scan`'s azimuths scaled up to all of them.
pub fn to_whole_scan(scan: &MeasuredScan, used: usize, sum: f64) -> f64 {
    sum * scan.azimuths() as f64 / used.max(1) as f64
}

/// Every `stride`-th azimuth starting at the reference-friendly offset 0.
pub fn strided_azimuths(n: usize, stride: usize) -> Vec<usize> {
    (0..n).step_by(stride.max(1)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prior_is_the_weighted_square() {
        let p = Prior::default();
        assert_eq!(p.cost(&[0.0; 6]), 0.0);
        // One σ on x and one σ on yaw: λ·(1 + 1).
        let eps = [0.5, 0.0, 0.0, 0.0, 0.0, 0.05f64.to_radians()];
        assert!((p.cost(&eps) - 5.0).abs() < 1e-12);
        // The curvature is the second derivative of the cost along each axis.
        let h = 1e-3;
        for j in 0..6 {
            let mut e = [0.0; 6];
            e[j] = h;
            let numeric = 2.0 * p.cost(&e) / (h * h);
            assert!((numeric - p.curvature()[j]).abs() < 1e-6 * numeric, "axis {j}");
        }
        assert!(Prior { lambda: -1.0, ..p }.validate().is_err());
        assert!(Prior { sigma_m: [0.5, 0.0, 0.2], ..p }.validate().is_err());
    }

    #[test]
    fn intra_scan_motion_is_identity_at_the_reference_and_follows_the_velocity() {
        let v = [10.0, 0.5, 0.0, 0.0, 0.0, 0.3];
        assert!(se3::max_abs_diff4(&intra_scan_motion(&v, 0), &DMat4::IDENTITY) < 1e-15);
        // 0.1 s later the radar moved ≈1 m forward: a map point ahead is ≈1 m closer.
        let d = intra_scan_motion(&v, 100_000);
        let p = d.transform_point3(DVec3::new(20.0, 0.0, 0.0));
        assert!((p.x - 19.0).abs() < 0.1, "{p}");
        // Going forward then back is the identity.
        let back = intra_scan_motion(&v, -100_000);
        assert!(se3::max_abs_diff4(&(d * back), &DMat4::IDENTITY) < 1e-12);
        // A yaw rate rising at 2 rad/s² turns the radar by ω·dt + ½α·dt² either side of the reference.
        for dt_us in [100_000i64, -100_000] {
            let dt = dt_us as f64 * 1e-6;
            let t = intra_scan_motion_turning(&v, 2.0, dt_us);
            let yaw = -se3::se3_log(&t)[5];
            assert!((yaw - (0.3 * dt + dt * dt)).abs() < 1e-12, "{dt}: {yaw}");
        }
        assert_eq!(intra_scan_motion_turning(&v, 0.0, 100_000), d);
    }
}
