//! The two solves of one frame's alignment on the model: the objective J(ε) as IMFIL sees it (timed, pausable,
//! cancellable, recording the prediction's coverage for the gating), and the planar-warp solve (x, y, yaw on
//! one warped prediction, then z, roll, pitch on the model). The tracker runs the 6-D solve, optionally with a
//! coarse first stage, or this one.

use super::PlanarWarpStage;
use super::cost::{EvalTimes, ScanCost};
use super::covariance::axis_curvature;
use super::imfil::{ImfilOptions, minimize};
use super::record::Coverage;
use super::tracker::{LocalizeError, prediction_coverage};
use super::warp::{with_out_of_plane, with_planar};
use crate::se3::Vec6;
use std::cell::RefCell;
use std::time::Instant;

fn is_set(flag: &Option<std::sync::Arc<crate::progress::CancelFlag>>) -> bool {
    flag.as_ref().is_some_and(|c| c.is_set())
}

/// The same ε up to rounding: IMFIL hands its points back through the unit box.
pub(super) fn same_point(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-12)
}

/// J(ε) = J_radar + prior on one optimization stage's azimuths, timing every evaluation, waiting while the
/// tracker is paused and giving up (∞) once it is cancelled; the full stride's evaluations also record the
/// prediction's coverage for the gating.
pub(super) struct Objective<'c, 'a> {
    pub(super) cost: &'c ScanCost<'a>,
    pub(super) record_coverage: bool,
    pub(super) active_level: f32,
    pub(super) times: &'c RefCell<EvalTimes>,
    pub(super) coverage: &'c RefCell<Vec<(Vec6, Coverage)>>,
    pub(super) paused: &'c std::cell::Cell<f64>,
    pub(super) cancel: Option<std::sync::Arc<crate::progress::CancelFlag>>,
    pub(super) pause: Option<std::sync::Arc<crate::progress::CancelFlag>>,
}

impl Objective<'_, '_> {
    pub(super) fn eval(&self, x: &[f64]) -> f64 {
        let eps: Vec6 = std::array::from_fn(|j| x[j]);
        self.predict(&eps).1
    }

    /// Waits while the tracker is paused (the time goes to `paused`); false once it is cancelled.
    pub(super) fn proceed(&self) -> bool {
        self.wait_out_pause();
        !is_set(&self.cancel)
    }

    /// Waits while the tracker is paused and not cancelled; the seconds waited, also added to `paused`.
    fn wait_out_pause(&self) -> f64 {
        let waited = Instant::now();
        while is_set(&self.pause) && !is_set(&self.cancel) {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let s = waited.elapsed().as_secs_f64();
        self.paused.set(self.paused.get() + s);
        s
    }

    /// The prediction at ε and J(ε), after waiting out a pause (also between its inference batches, so that a
    /// pause holds an evaluation already under way); no prediction and ∞ once cancelled.
    pub(super) fn predict(&self, eps: &Vec6) -> (Vec<f32>, f64) {
        if !self.proceed() {
            return (Vec::new(), f64::INFINITY);
        }
        let (_, pred, mut t) = self.cost.predict_between(&self.cost.pose(eps), || self.wait_out_pause());
        let tr = Instant::now();
        let radar = self.cost.residual(&pred);
        if self.record_coverage {
            self.coverage.borrow_mut().push((*eps, prediction_coverage(self.cost, &pred, self.active_level)));
        }
        t.residual_s = tr.elapsed().as_secs_f64();
        *self.times.borrow_mut() += t;
        (pred, radar + self.cost.prior.cost(eps))
    }
}

/// The planar-warp solve of one frame (see [`PlanarWarpStage`]).
pub(super) struct PlanarWarpSolve<'c, 'a> {
    pub(super) stage: PlanarWarpStage,
    /// The objective on the used azimuths: its predictions are warped.
    pub(super) fine: &'c Objective<'c, 'a>,
    /// The objective of the z, roll, pitch solve.
    pub(super) out_of_plane: &'c Objective<'c, 'a>,
    /// `out_of_plane` has its own model and scan: none of `fine`'s predictions is one of its evaluations, and
    /// `fine` is evaluated once more at the estimate for the gating's coverage there.
    pub(super) separate_out_of_plane: bool,
    pub(super) imfil: ImfilOptions,
    pub(super) bounds: (Vec6, Vec6),
    pub(super) times: &'c RefCell<EvalTimes>,
}

pub(super) struct PlanarWarpOutcome {
    /// ε over all six axes; `f` and the counts are the model's (the warped evaluations are counted apart).
    pub(super) result: super::imfil::ImfilResult,
    /// J at the prior on the out-of-plane solve's azimuths, the ones `result.f` is on.
    pub(super) cost_prior: f64,
    pub(super) warped_evaluations: usize,
    /// Per axis, from the last round's planar and out-of-plane solves.
    pub(super) curvature: [Option<f64>; 6],
}

impl PlanarWarpSolve<'_, '_> {
    pub(super) fn run(&self) -> Result<PlanarWarpOutcome, LocalizeError> {
        let (lo, hi) = self.bounds;
        let (plo, phi) = ([lo[0], lo[1], lo[5]], [hi[0], hi[1], hi[5]]);
        let (olo, ohi) = ([lo[2], lo[3], lo[4]], [hi[2], hi[3], hi[4]]);
        let planar_opt = ImfilOptions { budget: self.stage.planar_budget, ..self.imfil };
        let oop_opt = ImfilOptions {
            scale_start: self.stage.out_of_plane_scale_start,
            budget: self.stage.out_of_plane_budget,
            ..self.imfil
        };
        let cancelled = || self.fine.cancel.as_ref().is_some_and(|c| c.is_set());
        let fine = self.fine.cost;
        let zero = [0.0; 6];
        let (mut pred, _) = self.fine.predict(&zero);
        let mut evaluations = 1;
        // The prior's cost on the out-of-plane azimuths: from the prediction in hand when they are among its rows.
        let rows: Option<Vec<usize>> = match self.separate_out_of_plane {
            true => None,
            false => self.out_of_plane.cost.azimuths.iter().map(|i| fine.azimuths.binary_search(i).ok()).collect(),
        };
        let n_r = fine.scan.n_r;
        let cost_prior = match rows {
            Some(rows) if !pred.is_empty() => {
                let sub: Vec<f32> = rows.iter().flat_map(|&k| pred[k * n_r..(k + 1) * n_r].iter().copied()).collect();
                self.out_of_plane.cost.residual(&sub)
            }
            _ => {
                evaluations += 1;
                self.out_of_plane.eval(&zero)
            }
        };
        let (mut eps, mut warped, mut cache_hits, mut iterations) = (zero, 0, 0, 0);
        let mut curvature = [None; 6];
        let mut last = None;
        for round in 0..self.stage.rounds {
            if round > 0 {
                pred = self.fine.predict(&eps).0;
                evaluations += 1;
            }
            if cancelled() {
                break;
            }
            let warp =
                super::warp::PlanarWarp::new(fine, eps, std::mem::take(&mut pred)).map_err(LocalizeError::Config)?;
            let planar_f = |x: &[f64]| {
                if !self.fine.proceed() {
                    return f64::INFINITY;
                }
                let t = Instant::now();
                let e = with_planar(&eps, x);
                let v = warp.residual(&e) + fine.prior.cost(&e);
                self.times.borrow_mut().residual_s += t.elapsed().as_secs_f64();
                v
            };
            let planar = minimize(planar_f, &[eps[0], eps[1], eps[5]], &plo, &phi, &planar_opt)
                .map_err(LocalizeError::Config)?;
            warped += planar.evaluations;
            eps = with_planar(&eps, &planar.x);
            let base = eps;
            let oop_f = |x: &[f64]| self.out_of_plane.eval(&with_out_of_plane(&base, x));
            let start = [eps[2], eps[3], eps[4]];
            let oop = if self.stage.out_of_plane_budget == 0 {
                let f = oop_f(&start);
                super::imfil::ImfilResult {
                    x: start.to_vec(),
                    f,
                    evaluations: 1,
                    cache_hits: 0,
                    iterations: 0,
                    stop: super::imfil::StopReason::Budget,
                    history: vec![(start.to_vec(), f)],
                }
            } else {
                minimize(oop_f, &start, &olo, &ohi, &oop_opt).map_err(LocalizeError::Config)?
            };
            evaluations += oop.evaluations;
            cache_hits += oop.cache_hits;
            iterations += planar.iterations + oop.iterations;
            eps = with_out_of_plane(&eps, &oop.x);
            let (pc, oc) =
                (axis_curvature(&planar.history, &planar.x, planar.f), axis_curvature(&oop.history, &oop.x, oop.f));
            curvature = [pc[0], pc[1], oc[0], oc[1], oc[2], pc[2]];
            last = Some((oop.f, oop.stop));
        }
        let (f, stop) = last.unwrap_or((f64::INFINITY, super::imfil::StopReason::Budget));
        if self.separate_out_of_plane && !cancelled() && !same_point(&eps, &zero) {
            self.fine.predict(&eps);
            evaluations += 1;
        }
        let result = super::imfil::ImfilResult {
            x: eps.to_vec(),
            f,
            evaluations,
            cache_hits,
            iterations,
            stop,
            history: Vec::new(),
        };
        Ok(PlanarWarpOutcome { result, cost_prior, warped_evaluations: warped, curvature })
    }
}
