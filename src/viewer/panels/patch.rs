//! The 61×61 lidar range patch of the selected azimuth, red-bordered, in the range colormap.

use crate::viewer::{AppState, Textures};
use egui::Vec2;

pub fn ui(state: &AppState, tex: &Textures, ui: &mut egui::Ui) {
    let Some(fi) = &state.inspection else { return };
    let a = state.azimuth.min(fi.azimuths().saturating_sub(1));
    ui.label(format!("range patch, azimuth {a} ({:.1}°)", fi.azimuths_rad.get(a).copied().unwrap_or(0.0).to_degrees()));
    if let Some(h) = &tex.patch {
        let side = ui.available_width().min(220.0);
        let resp = ui.add(egui::Image::new((h.id(), Vec2::splat(side))).sense(egui::Sense::hover()));
        if let Some(p) = resp.hover_pos() {
            let s = fi.patches.size;
            let c = (((p.x - resp.rect.left()) / side) * s as f32) as usize;
            let r = (((p.y - resp.rect.top()) / side) * s as f32) as usize;
            if r < s && c < s {
                let v = fi.patches.at(a, r, c);
                let txt = if v > 0.0 { format!("{v:.2} m") } else { "no hit".into() };
                let (el, th) = (fi.patch.row_angle(r).to_degrees(), fi.patch.column_angle(c).to_degrees());
                resp.on_hover_text(format!(
                    "row {r} (elevation {el:+.1}°), column {c} ({th:+.1}° from the beam): {txt}"
                ));
            }
        }
    }
    let hits = fi.patches.patch(a).iter().filter(|v| **v > 0.0).count();
    let p = &fi.patch;
    ui.small(format!(
        "{hits} of {} rays hit; ±{:.1}° wide, elevation {:+.1}° … {:+.1}°; 0–{:.0} m, yellow near",
        fi.patches.size * fi.patches.size,
        p.half_fov_deg(),
        p.top_deg(),
        p.top_deg() - 2.0 * p.half_fov_deg(),
        p.max_range_m
    ));
}
