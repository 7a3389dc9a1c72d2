//! The parameter panel: prior σ and λ, IMFIL budget and scales, azimuth stride, filter σ, z_q and range crop.
//! Any change re-predicts the current frame; "re-localize" re-runs its alignment.

use crate::viewer::{Command, Settings};

pub fn ui(settings: &mut Settings, model: &str, ui: &mut egui::Ui, cmds: &mut Vec<Command>) {
    let before = settings.clone();
    ui.heading("parameters");
    ui.collapsing("prior", |ui| {
        let p = &mut settings.localize.prior;
        ui.add(egui::Slider::new(&mut p.lambda, 0.0..=10.0).text("λ"));
        for (j, n) in ["σ x (m)", "σ y (m)", "σ z (m)"].iter().enumerate() {
            ui.add(egui::Slider::new(&mut p.sigma_m[j], 0.01..=2.0).logarithmic(true).text(*n));
        }
        for (j, n) in ["σ roll (°)", "σ pitch (°)", "σ yaw (°)"].iter().enumerate() {
            ui.add(egui::Slider::new(&mut p.sigma_deg[j], 0.01..=5.0).logarithmic(true).text(*n));
        }
    });
    ui.collapsing("optimizer (IMFIL)", |ui| {
        let o = &mut settings.localize.imfil;
        ui.add(egui::Slider::new(&mut o.budget, 6..=400).text("budget (evaluations)"));
        ui.add(egui::Slider::new(&mut o.scale_start, 0..=4).text("first scale k (h = 2^−k)"));
        ui.add(egui::Slider::new(&mut o.scale_depth, 1..=10).text("last scale k"));
        ui.add(egui::Slider::new(&mut settings.localize.azimuth_stride, 1..=20).text("azimuth stride"));
        ui.checkbox(&mut settings.localize.gating.enabled, "pose gating");
    });
    ui.collapsing("radar filter", |ui| {
        let f = &mut settings.filter;
        ui.checkbox(&mut f.enabled, "Cen filter");
        ui.add(egui::Slider::new(&mut f.sigma_bins, 1.0..=40.0).text("σ (bins)"));
        ui.add(egui::Slider::new(&mut f.z_q, 0.5..=6.0).text("z_q"));
        ui.add(egui::Slider::new(&mut f.min_range_m, 0.0..=30.0).text("min range (m)"));
    });
    ui.collapsing("model", |ui| {
        ui.label(model);
        if ui.button("open model…").clicked() {
            cmds.push(Command::OpenModel);
        }
    });
    if settings.localize.imfil.scale_depth < settings.localize.imfil.scale_start {
        settings.localize.imfil.scale_depth = settings.localize.imfil.scale_start;
    }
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
