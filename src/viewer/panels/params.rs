//! The parameter panel: prior σ and λ, σ propagation and the terrain prior, IMFIL budget and scales, azimuth
//! stride, the coarse stage and the planar warp, filter σ,
//! z_q and range crop, patch range limits and method, preview and slice sampling.
//! Any change re-predicts the current frame; "re-localize" re-runs its alignment.

use crate::localize::terrain::TerrainPrior;
use crate::localize::{CoarseStage, MotionCheck, PlanarWarpStage};
use crate::patch::PatchMethod;
use crate::viewer::{Command, Settings};

/// `model` and `out_of_plane_model` name the workspace's forward models, for the panel to show where each acts.
pub fn ui(
    settings: &mut Settings,
    model: &str,
    out_of_plane_model: Option<&str>,
    ui: &mut egui::Ui,
    cmds: &mut Vec<Command>,
) {
    let before = settings.clone();
    ui.heading("parameters");
    ui.collapsing("pose prior", |ui| pose_prior(settings, ui));
    ui.collapsing("optimizer (IMFIL)", |ui| optimizer(settings, out_of_plane_model, ui));
    ui.collapsing("radar filter", |ui| radar_filter(settings, ui));
    ui.collapsing("patch geometry", |ui| patch_geometry(settings, ui));
    ui.collapsing("display", |ui| display(settings, ui));
    ui.collapsing("model", |ui| models(model, out_of_plane_model, ui, cmds));
    keep_consistent(settings);
    if *settings != before {
        cmds.push(Command::ParamsChanged);
    }
    ui.separator();
    if ui.button("re-localize this frame").on_hover_text("run the alignment again with these parameters").clicked() {
        cmds.push(Command::Relocalize);
    }
    if ui.button("reset to defaults").clicked() {
        *settings = Settings::default();
        cmds.push(Command::ParamsChanged);
    }
}

fn pose_prior(settings: &mut Settings, ui: &mut egui::Ui) {
    let p = &mut settings.localize.prior;
    ui.add(egui::Slider::new(&mut p.lambda, 0.0..=10.0).text("λ"));
    for (j, n) in ["σ x (m)", "σ y (m)", "σ z (m)"].iter().enumerate() {
        ui.add(egui::Slider::new(&mut p.sigma_m[j], 0.01..=2.0).logarithmic(true).text(*n));
    }
    for (j, n) in ["σ roll (°)", "σ pitch (°)", "σ yaw (°)"].iter().enumerate() {
        ui.add(egui::Slider::new(&mut p.sigma_deg[j], 0.01..=5.0).logarithmic(true).text(*n));
    }
    ui.checkbox(&mut settings.localize.propagate_prior, "grow σ from the last estimate's").on_hover_text(
        "σ² of the last estimate (from its cost curvature) plus the σ² above, capped at half the box: axes the \
         radar does not constrain loosen frame by frame (an extension: the paper's σ is fixed)",
    );
    let mut terrain = settings.localize.terrain.is_some();
    if ui
        .checkbox(&mut terrain, "terrain prior (z, roll, pitch from the map's ground)")
        .on_hover_text(
            "fuse the teach map's ground plane under the odometry prior into its z, roll and pitch, the radar \
             mounted on it as on the teach drive (an extension: the paper carries them over from the last \
             estimate)",
        )
        .changed()
    {
        settings.localize.terrain = terrain.then(TerrainPrior::default);
    }
    if let Some(t) = &mut settings.localize.terrain {
        ui.add(egui::Slider::new(&mut t.sigma_z_m, 0.005..=0.5).logarithmic(true).text("terrain σ z (m)"));
        ui.add(
            egui::Slider::new(&mut t.sigma_tilt_deg, 0.02..=3.0).logarithmic(true).text("terrain σ roll, pitch (°)"),
        );
    }
    let mut check = settings.localize.motion_check.is_some();
    if ui
        .checkbox(&mut check, "motion check (the odometry against the localizer's own motion)")
        .on_hover_text(
            "where the odometry's step to a frame parts from the constant-velocity step of the last two localized \
             frames by more than the threshold, the prior and the scan's velocity take the localizer's step (an \
             extension; it applies to the background localization and re-localization)",
        )
        .changed()
    {
        settings.localize.motion_check = check.then(MotionCheck::default);
    }
    if let Some(m) = &mut settings.localize.motion_check {
        ui.add(egui::Slider::new(&mut m.threshold_m, 0.02..=1.0).logarithmic(true).text("motion check threshold (m)"));
    }
    ui.checkbox(&mut settings.localize.yaw_acceleration, "yaw acceleration (the turn rate changing in the sweep)")
        .on_hover_text(
            "motion-compensate each scan with its yaw rate changing through the sweep, at the rate the odometry's \
             neighbouring frames give, instead of a constant velocity (an extension; it reads the next frame's \
             odometry)",
        );
}

/// `out_of_plane_model`: the z, roll, pitch model's name, when the workspace has one.
fn optimizer(settings: &mut Settings, out_of_plane_model: Option<&str>, ui: &mut egui::Ui) {
    let o = &mut settings.localize.imfil;
    ui.add(egui::Slider::new(&mut o.budget, 6..=400).text("budget (evaluations)"));
    ui.add(egui::Slider::new(&mut o.scale_start, 0..=4).text("first scale k (h = 2^−k)"));
    ui.add(egui::Slider::new(&mut o.scale_depth, 1..=10).text("last scale k"));
    ui.add(egui::Slider::new(&mut settings.localize.azimuth_stride, 1..=20).text("azimuth stride"));
    let mut coarse = settings.localize.coarse.is_some();
    if ui
        .checkbox(&mut coarse, "coarse stage first")
        .on_hover_text("IMFIL's coarse scales on fewer azimuths, then the finer scales on the stride above")
        .changed()
    {
        settings.localize.coarse = coarse.then(CoarseStage::default);
        if coarse {
            settings.localize.planar_warp = None;
        }
    }
    let (first, last) = (settings.localize.imfil.scale_start, settings.localize.imfil.scale_depth);
    if let Some(c) = &mut settings.localize.coarse {
        ui.add(egui::Slider::new(&mut c.azimuth_stride, 2..=64).text("coarse azimuth stride"));
        ui.add(egui::Slider::new(&mut c.last_scale, first..=(last - 1).max(first)).text("coarse: last scale k"));
        ui.add(egui::Slider::new(&mut c.budget, 6..=200).text("coarse budget"));
    }
    let mut warp = settings.localize.planar_warp.is_some();
    if ui
        .checkbox(&mut warp, "planar warp (x, y, yaw on one warped prediction)")
        .on_hover_text(
            "predict once, solve x, y, yaw on that prediction resampled (ms an evaluation), then z, roll, pitch \
             on the model at a sparser stride; replaces the coarse stage",
        )
        .changed()
    {
        settings.localize.planar_warp = warp.then(PlanarWarpStage::default);
        if warp {
            settings.localize.coarse = None;
        }
    }
    let used = crate::viewer::worker::uses_out_of_plane_model(&settings.localize);
    if let Some(w) = &mut settings.localize.planar_warp {
        settings.localize.coarse = None;
        ui.add(egui::Slider::new(&mut w.out_of_plane_stride, 1..=64).text("z, roll, pitch: azimuth stride"));
        ui.add(
            egui::Slider::new(&mut w.out_of_plane_budget, 0..=120).text("z, roll, pitch: budget (0: keep the prior's)"),
        );
        ui.add(egui::Slider::new(&mut w.out_of_plane_scale_start, first..=last).text("z, roll, pitch: first scale k"));
        ui.checkbox(&mut w.out_of_plane_scaled_to_scan, "z, roll, pitch: residual scaled up to the scan")
            .on_hover_text("Off: the prior meets the sum over the azimuths the solve evaluated");
        if let Some(name) = out_of_plane_model {
            let what = if used { "z, roll, pitch model" } else { "z, roll, pitch model (unused: budget 0)" };
            ui.label(format!("{what}: {name}")).on_hover_text(
                "re-localization and the background localization solve z, roll, pitch with it, on the \
                 scan prepared as it was trained; x, y, yaw, the gating and the inspected prediction stay with \
                 the main model",
            );
        }
        ui.add(egui::Slider::new(&mut w.planar_budget, 6..=1000).text("x, y, yaw: warped budget"));
        ui.add(egui::Slider::new(&mut w.rounds, 1..=4).text("rounds"));
    }
    ui.checkbox(&mut settings.localize.gating.enabled, "pose gating");
    let mut by_rays = settings.localize.patch_method == PatchMethod::RayByRay;
    if ui.checkbox(&mut by_rays, "trace patches ray by ray (reference, slower)").changed() {
        settings.localize.patch_method = if by_rays { PatchMethod::RayByRay } else { PatchMethod::Raster };
    }
}

fn radar_filter(settings: &mut Settings, ui: &mut egui::Ui) {
    let f = &mut settings.filter;
    ui.checkbox(&mut f.enabled, "Cen filter");
    ui.add(egui::Slider::new(&mut f.sigma_bins, 1.0..=40.0).text("σ (bins)"));
    ui.add(egui::Slider::new(&mut f.z_q, 0.5..=6.0).text("z_q"));
    ui.add(egui::Slider::new(&mut f.min_range_m, 0.0..=30.0).text("min range (m)"));
}

fn patch_geometry(settings: &mut Settings, ui: &mut egui::Ui) {
    ui.small("61×61 at 0.1° is the model's input; the range limits can be overridden to see their effect");
    let mut on = settings.localize.patch_range_m.is_some();
    if ui.checkbox(&mut on, "override near / far range").changed() {
        settings.localize.patch_range_m = on.then_some([7.0, 120.0]);
    }
    if let Some([near, far]) = &mut settings.localize.patch_range_m {
        ui.add(egui::Slider::new(near, 0.0..=30.0).text("near (m)"));
        ui.add(egui::Slider::new(far, 20.0..=200.0).text("far (m)"));
        *far = far.max(*near + 1.0);
    }
}

fn display(settings: &mut Settings, ui: &mut egui::Ui) {
    ui.add(egui::Slider::new(&mut settings.preview_stride, 1..=10).text("preview: every n-th azimuth first"));
    ui.add(egui::Slider::new(&mut settings.slice_steps, 3..=41).text("1-D slice samples"));
    ui.add(egui::Slider::new(&mut settings.slice_steps_2d, 3..=21).text("2-D slice samples per side"));
}

fn models(model: &str, out_of_plane_model: Option<&str>, ui: &mut egui::Ui, cmds: &mut Vec<Command>) {
    ui.label(model);
    if let Some(name) = out_of_plane_model {
        ui.label(format!("z, roll, pitch (planar warp): {name}"));
    }
    ui.horizontal_wrapped(|ui| {
        if ui.button("open model…").clicked() {
            cmds.push(Command::OpenModel);
        }
        if ui.button("open z, roll, pitch model…").clicked() {
            cmds.push(Command::OpenOutOfPlaneModel);
        }
        if out_of_plane_model.is_some() && ui.button("use the main model").clicked() {
            cmds.push(Command::ClearOutOfPlaneModel);
        }
    });
}

/// Settings that depend on each other stay valid: the last IMFIL scale not before the first, the planar warp's
/// and the coarse stage's scales within them.
fn keep_consistent(settings: &mut Settings) {
    if settings.localize.imfil.scale_depth < settings.localize.imfil.scale_start {
        settings.localize.imfil.scale_depth = settings.localize.imfil.scale_start;
    }
    // The coarse stage must leave the fine one a scale; without room for both it is off.
    let o = settings.localize.imfil;
    if let Some(w) = &mut settings.localize.planar_warp {
        w.out_of_plane_scale_start = w.out_of_plane_scale_start.clamp(o.scale_start, o.scale_depth);
    }
    if let Some(c) = &mut settings.localize.coarse {
        c.last_scale = c.last_scale.clamp(o.scale_start, o.scale_depth - 1);
        if o.scale_depth <= o.scale_start {
            settings.localize.coarse = None;
        }
    }
}
