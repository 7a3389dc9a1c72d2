//! 1-D cost-surface slices per DoF around the shown pose, computed in the background, with the centre, the
//! prior and the ground truth marked.

use super::line;
use crate::localize::slices::AXIS_NAMES;
use crate::viewer::{AppState, Command};

pub fn ui(state: &AppState, ui: &mut egui::Ui, cmds: &mut Vec<Command>) {
    ui.horizontal(|ui| {
        ui.strong("cost slices");
        if ui.button("compute").on_hover_text("J along each DoF around the shown pose (background)").clicked() {
            cmds.push(Command::ComputeSlices);
        }
        match &state.slices {
            Some(s) if s.frame == state.frame => ui.label("current frame"),
            Some(s) => ui.label(format!("from frame {}", s.frame)),
            None => ui.label("not computed"),
        };
    });
    let Some(s) = &state.slices else { return };
    let marks = state.slice_markers();
    ui.horizontal_wrapped(|ui| {
        for (k, sl) in s.slices.iter().enumerate() {
            let angular = sl.axis >= 3;
            let unit = |v: f64| if angular { v.to_degrees() } else { v };
            let radar: Vec<[f64; 2]> = sl.offsets.iter().zip(&sl.radar).map(|(o, r)| [unit(*o), *r]).collect();
            let total: Vec<[f64; 2]> =
                sl.offsets.iter().enumerate().map(|(i, o)| [unit(*o), sl.radar[i] + sl.prior[i]]).collect();
            ui.vertical(|ui| {
                ui.small(format!("{} ({})", AXIS_NAMES[sl.axis], if angular { "°" } else { "m" }));
                egui_plot::Plot::new(("slice", k)).width(170.0).height(120.0).show_axes([true, false]).show(ui, |p| {
                    p.line(line("J radar", [220, 60, 40], radar));
                    p.line(line("J + prior", [30, 110, 200], total));
                    p.vline(egui_plot::VLine::new("centre", 0.0).color(egui::Color32::BLACK));
                    if let Some(pr) = marks.prior.map(|m| m[sl.axis]) {
                        p.vline(egui_plot::VLine::new("prior", unit(pr)).color(egui::Color32::from_rgb(40, 160, 40)));
                    }
                    if let Some(gt) = marks.truth.map(|m| m[sl.axis]) {
                        p.vline(egui_plot::VLine::new("truth", unit(gt)).color(egui::Color32::from_rgb(200, 150, 0)));
                    }
                });
            });
        }
    });
}
