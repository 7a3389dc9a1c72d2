//! The 61×61 lidar range patch of the selected azimuth, red-bordered, in the range colormap; the pixel marked
//! (here by a click, or in the 3-D scene) has a white ring.

use crate::viewer::{AppState, Command, Textures};
use egui::Vec2;

pub fn ui(state: &AppState, tex: &Textures, ui: &mut egui::Ui, cmds: &mut Vec<Command>) {
    let Some(fi) = &state.inspection else { return };
    let a = state.azimuth.min(fi.azimuths().saturating_sub(1));
    ui.label(format!("range patch, azimuth {a} ({:.1}°)", fi.azimuths_rad.get(a).copied().unwrap_or(0.0).to_degrees()));
    if let Some(h) = &tex.patch {
        let side = ui.available_width().min(220.0);
        let resp = ui.add(egui::Image::new((h.id(), Vec2::splat(side))).sense(egui::Sense::click()));
        let s = fi.patches.size;
        // The texture is `figures::range_patch` at 4 texels a patch pixel inside a red border 2 texels wide.
        let texel = side / (4.0 * s as f32 + 4.0);
        let (px, inner) = (4.0 * texel, resp.rect.shrink(2.0 * texel));
        if let Some((r, c)) = state.patch_pixel.filter(|&(r, c)| r < s && c < s) {
            let centre = inner.left_top() + Vec2::new((c as f32 + 0.5) * px, (r as f32 + 0.5) * px);
            ui.painter().circle_stroke(centre, 0.5 * px + 3.0, egui::Stroke::new(2.0, egui::Color32::WHITE));
        }
        let cell = |p: egui::Pos2| {
            let c = ((p.x - inner.left()) / px).floor();
            let r = ((p.y - inner.top()) / px).floor();
            (r >= 0.0 && c >= 0.0 && (r as usize) < s && (c as usize) < s).then_some((r as usize, c as usize))
        };
        if resp.clicked()
            && let Some(p) = resp.interact_pointer_pos()
        {
            cmds.push(Command::PickPatchPixel(cell(p)));
        }
        if let Some((r, c)) = resp.hover_pos().and_then(cell) {
            let v = fi.patches.at(a, r, c);
            let txt = if v > 0.0 { format!("{v:.2} m") } else { "no hit".into() };
            let (el, th) = (fi.patch.row_angle(r).to_degrees(), fi.patch.column_angle(c).to_degrees());
            resp.on_hover_text(format!("row {r} (elevation {el:+.1}°), column {c} ({th:+.1}° from the beam): {txt}"));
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
