//! Measured | predicted | difference scans with one shared, locked colour range and a colorbar; polar or
//! Cartesian; hover shows azimuth, range and the raw values; click selects an azimuth.

use crate::figures::colormap;
use crate::viewer::{AppState, Command, Textures};
use egui::{Color32, Pos2, Rect, Sense, Stroke, Vec2};

/// Draws the three scans; returns where each image went.
pub fn ui(state: &AppState, tex: &Textures, ui: &mut egui::Ui, cmds: &mut Vec<Command>) -> [Option<Rect>; 3] {
    let mut rects = [None; 3];
    let Some(fi) = &state.inspection else {
        ui.label("waiting for the frame's prediction…");
        return rects;
    };
    ui.horizontal(|ui| {
        ui.strong(format!("frame {} at {}", fi.frame, state.pose_label()));
        ui.label(format!("J_radar {:.2}", fi.cost.radar));
        if let Some(before) = state.previous_cost {
            ui.label(format!("(before the change {before:.2})"));
        }
        if fi.preview_stride > 1 {
            ui.colored_label(
                Color32::from_rgb(200, 120, 0),
                format!("preview: every {}th azimuth, all of them follow", fi.preview_stride),
            );
        }
        if fi.reused_prediction {
            ui.label("prediction reused (frame, pose and patch geometry unchanged)")
                .on_hover_text("only the measured scan and the cost were computed again");
        }
        ui.separator();
        if ui.selectable_label(state.settings.cartesian, "Cartesian").clicked() {
            cmds.push(Command::ToggleCartesian);
        }
        if ui.button("auto range").on_hover_text("set the shared colour range from this scan, then keep it").clicked() {
            cmds.push(Command::AutoRange);
        }
    });
    let vmax = state.settings.colour_max;
    let width = (ui.available_width() - 90.0) / 3.0;
    let height = if state.settings.cartesian { width } else { (width * 0.55).clamp(120.0, 320.0) };
    ui.horizontal(|ui| {
        for (k, (name, handle)) in [("measured", &tex.measured), ("predicted", &tex.predicted), ("difference", &tex.difference)]
            .into_iter()
            .enumerate()
        {
            ui.vertical(|ui| {
                ui.label(name);
                let Some(handle) = handle else {
                    ui.label("…");
                    return;
                };
                let resp = ui.add(egui::Image::new((handle.id(), Vec2::new(width, height))).sense(Sense::click()));
                let rect = resp.rect;
                rects[k] = Some(rect);
                let az_of = |p: Pos2| -> Option<(usize, f64)> { locate(state, rect, p) };
                if k == 1 {
                    draw_azimuth(state, ui, rect);
                }
                if let Some(p) = resp.hover_pos()
                    && let Some((a, r)) = az_of(p)
                {
                    let j = (r / fi.resolution_m) as usize;
                    let v = |v: &[f32]| v.get(a * fi.n_r + j).copied().unwrap_or(0.0);
                    resp.clone().on_hover_text(format!(
                        "azimuth {a} ({:.1}°), range {r:.2} m (bin {j})\nmeasured {:.3}, predicted {:.3}, difference {:+.3}",
                        fi.azimuths_rad[a].to_degrees(),
                        v(&fi.measured),
                        v(&fi.predicted),
                        v(&fi.measured) - v(&fi.predicted)
                    ));
                }
                if resp.clicked()
                    && let Some(p) = resp.interact_pointer_pos()
                    && let Some((a, _)) = az_of(p)
                {
                    cmds.push(Command::SelectAzimuth(a));
                }
            });
        }
        colorbar(ui, vmax, height);
    });
    rects
}

/// Azimuth index and range under a point of an image rect.
fn locate(state: &AppState, rect: Rect, p: Pos2) -> Option<(usize, f64)> {
    let fi = state.inspection.as_ref()?;
    let n = fi.azimuths();
    let max_r = fi.n_r as f64 * fi.resolution_m;
    let u = ((p.x - rect.left()) / rect.width()) as f64;
    let v = ((p.y - rect.top()) / rect.height()) as f64;
    if !(0.0..=1.0).contains(&u) || !(0.0..=1.0).contains(&v) || n == 0 {
        return None;
    }
    if state.settings.cartesian {
        // x forward up, y right right, ±max_r.
        let x = (0.5 - v) * 2.0 * max_r;
        let y = (u - 0.5) * 2.0 * max_r;
        let az = y.atan2(x).rem_euclid(std::f64::consts::TAU);
        let a = (0..n).min_by(|&i, &j| {
            let d = |k: usize| (fi.azimuths_rad[k].rem_euclid(std::f64::consts::TAU) - az).abs();
            d(i).total_cmp(&d(j))
        })?;
        Some((a, x.hypot(y).min(max_r - fi.resolution_m)))
    } else {
        Some((((v * n as f64) as usize).min(n - 1), u * max_r))
    }
}

/// The red dashed line at the selected azimuth.
fn draw_azimuth(state: &AppState, ui: &egui::Ui, rect: Rect) {
    let Some(fi) = &state.inspection else { return };
    let n = fi.azimuths().max(1);
    let a = state.azimuth.min(n - 1);
    let stroke = Stroke::new(1.5, Color32::RED);
    let pts = if state.settings.cartesian {
        let az = fi.azimuths_rad[a];
        let c = rect.center();
        let r = rect.width() / 2.0;
        // x forward is up, y right is right.
        [c, c + Vec2::new(az.sin() as f32 * r, -(az.cos() as f32) * r)]
    } else {
        let y = rect.top() + (a as f32 + 0.5) / n as f32 * rect.height();
        [Pos2::new(rect.left(), y), Pos2::new(rect.right(), y)]
    };
    ui.painter().extend(egui::Shape::dashed_line(&pts, stroke, 6.0, 4.0));
}

fn colorbar(ui: &mut egui::Ui, vmax: f32, height: f32) {
    ui.vertical(|ui| {
        ui.label(format!("{vmax:.2}"));
        let (rect, _) = ui.allocate_exact_size(Vec2::new(16.0, height - 40.0), Sense::hover());
        let steps = 32;
        for s in 0..steps {
            let t = 1.0 - (s as f32 + 0.5) / steps as f32;
            let c = colormap::intensity(t);
            let y0 = rect.top() + rect.height() * s as f32 / steps as f32;
            let r = Rect::from_min_max(
                Pos2::new(rect.left(), y0),
                Pos2::new(rect.right(), y0 + rect.height() / steps as f32 + 0.5),
            );
            ui.painter().rect_filled(r, 0.0, Color32::from_rgb(c[0], c[1], c[2]));
        }
        ui.label("0");
        ui.small(format!("diff ±{vmax:.2}"));
    });
}
