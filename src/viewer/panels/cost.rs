//! Cost-surface slices around the shown pose, computed in the background: 1-D along each DoF and 2-D over chosen
//! pairs (x–y, yaw–x, pitch–z by default), with the centre, the prior and the ground truth marked.

use super::line;
use crate::localize::slices::AXIS_NAMES;
use crate::viewer::{AppState, Command, Textures};

/// The pairs offered as toggles (the paper's pairs of interest).
const PAIRS: [(usize, usize); 3] = [(0, 1), (5, 0), (4, 2)];

const PRIOR_RGB: [u8; 3] = [40, 160, 40];
const TRUTH_RGB: [u8; 3] = [200, 150, 0];

fn unit(axis: usize, v: f64) -> f64 {
    if axis >= 3 { v.to_degrees() } else { v }
}

/// " · warped", " · every 8th azimuth" (a coarse pass, refined after) or nothing, for a slice's title.
fn how(warped: bool, stride: usize) -> String {
    let h = crate::localize::slices::how_computed(warped, stride);
    if h.is_empty() { h } else { format!(" · {h}") }
}

fn unit_name(axis: usize) -> &'static str {
    if axis >= 3 { "°" } else { "m" }
}

pub fn ui(state: &AppState, textures: &Textures, ui: &mut egui::Ui, cmds: &mut Vec<Command>) {
    ui.horizontal(|ui| {
        ui.strong("cost slices");
        if ui.button("compute").on_hover_text("J along each DoF and over the chosen pairs (background)").clicked() {
            cmds.push(Command::ComputeSlices);
        }
        ui.label("2-D:");
        for pair in PAIRS {
            let mut on = state.settings.slice_pairs.contains(&pair);
            let label = format!("{}-{}", AXIS_NAMES[pair.0], AXIS_NAMES[pair.1]);
            if ui.checkbox(&mut on, label).changed() {
                cmds.push(Command::ToggleSlicePair(pair));
            }
        }
        let mut on_model = state.settings.slices_on_model;
        if ui
            .checkbox(&mut on_model, "x, y, yaw on the model")
            .on_hover_text("off: from one prediction at the centre moved by the planar warp (seconds, marked warped)")
            .changed()
        {
            cmds.push(Command::ToggleSlicesOnModel);
        }
        match &state.slices {
            Some(s) if s.frame == state.frame => ui.label("current frame"),
            Some(s) => ui.label(format!("from frame {}", s.frame)),
            None => ui.label("not computed"),
        };
    });
    let Some(s) = &state.slices else { return };
    let marks = state.slice_markers();
    let w1 = (ui.available_width() / 3.0 - 10.0).clamp(120.0, 220.0);
    egui::Grid::new("slices-1d").spacing([6.0, 2.0]).show(ui, |ui| {
        for (k, sl) in s.slices.iter().enumerate() {
            if k == 3 {
                ui.end_row();
            }
            let a = sl.axis;
            let radar: Vec<[f64; 2]> = sl.offsets.iter().zip(&sl.radar).map(|(o, r)| [unit(a, *o), *r]).collect();
            let total: Vec<[f64; 2]> =
                sl.offsets.iter().enumerate().map(|(i, o)| [unit(a, *o), sl.radar[i] + sl.prior[i]]).collect();
            ui.vertical(|ui| {
                ui.small(format!("{} ({}){}", AXIS_NAMES[a], unit_name(a), how(sl.warped, sl.azimuth_stride)));
                egui_plot::Plot::new(("slice", k)).width(w1).height(72.0).show_axes([true, false]).show(ui, |p| {
                    p.line(line("J radar", [220, 60, 40], radar));
                    p.line(line("J + prior", [30, 110, 200], total));
                    p.vline(egui_plot::VLine::new("centre", 0.0).color(egui::Color32::BLACK));
                    if let Some(pr) = marks.prior.map(|m| m[a]) {
                        p.vline(egui_plot::VLine::new("prior", unit(a, pr)).color(super::rgb(PRIOR_RGB)));
                    }
                    if let Some(gt) = marks.truth.map(|m| m[a]) {
                        p.vline(egui_plot::VLine::new("truth", unit(a, gt)).color(super::rgb(TRUTH_RGB)));
                    }
                });
            });
        }
    });
    ui.horizontal(|ui| {
        for (k, (s2, tex)) in s.slices_2d.iter().zip(&textures.slices_2d).enumerate() {
            let (a, b) = s2.axes;
            let edges = |offs: &[f64], axis: usize| {
                let (e0, e1) = crate::localize::slices::cell_edges(offs);
                (unit(axis, e0), unit(axis, e1))
            };
            let ((x0, x1), (y0, y1)) = (edges(&s2.offsets_a, a), edges(&s2.offsets_b, b));
            let (lo, hi) = s2
                .radar
                .iter()
                .flatten()
                .filter(|v| v.is_finite())
                .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
            ui.vertical(|ui| {
                ui.small(format!(
                    "{} ({}) across, {} ({}) up{}",
                    AXIS_NAMES[a],
                    unit_name(a),
                    AXIS_NAMES[b],
                    unit_name(b),
                    how(s2.warped, s2.azimuth_stride)
                ))
                .on_hover_text(format!("J radar from {lo:.3} (dark) to {hi:.3} (bright)"));
                egui_plot::Plot::new(("slice2d", k)).width(w1).height(120.0).show(ui, |p| {
                    let centre = egui_plot::PlotPoint::new(0.5 * (x0 + x1), 0.5 * (y0 + y1));
                    let size = egui::vec2((x1 - x0) as f32, (y1 - y0) as f32);
                    p.image(egui_plot::PlotImage::new("J radar", tex.id(), centre, size));
                    let mark = |name: &str, c: [u8; 3], v: Option<[f64; 6]>| {
                        v.map(|v| {
                            egui_plot::Points::new(name.to_string(), vec![[unit(a, v[a]), unit(b, v[b])]])
                                .radius(4.0)
                                .color(super::rgb(c))
                        })
                    };
                    p.points(
                        egui_plot::Points::new("centre", vec![[0.0, 0.0]]).radius(3.0).color(egui::Color32::WHITE),
                    );
                    if let Some(m) = mark("prior", PRIOR_RGB, marks.prior) {
                        p.points(m);
                    }
                    if let Some(m) = mark("truth", TRUTH_RGB, marks.truth) {
                        p.points(m);
                    }
                });
            });
        }
    });
}
