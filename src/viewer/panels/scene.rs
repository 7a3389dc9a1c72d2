//! The 3-D scene: the submap around the radar, the shown, prior and ground-truth poses with their scan planes,
//! and the selected azimuth's patch rays and hits. Drag to orbit, right-drag or Shift-drag to pan, scroll to
//! zoom; click a hit to mark its pixel in the patch panel.

use crate::viewer::scene::gpu::{SceneCallback, View};
use crate::viewer::scene::{self, Camera, PRIOR_COLOUR, SHOWN_COLOUR, TRUTH_COLOUR};
use crate::viewer::{AppState, Command, SceneCache};
use egui::{Color32, Sense, Vec2};

/// Draws the panel; returns where the scene was drawn.
pub fn ui(state: &AppState, cache: &SceneCache, ui: &mut egui::Ui, cmds: &mut Vec<Command>) -> Option<egui::Rect> {
    let mut opts = state.settings.scene;
    let cam = state.camera;
    ui.horizontal_wrapped(|ui| {
        let what = match (state.scene_drawn_mesh(), state.inspection.as_ref()) {
            (Some(m), _) => {
                format!("3-D scene, submap {} ({} triangles, {} drawn)", m.vertex, m.triangles, m.drawn_triangles)
            }
            (None, Some(_)) => "3-D scene (loading the submap)".into(),
            _ => "3-D scene".into(),
        };
        ui.label(what);
        if ui.selectable_label(cam.from_radar, "look from the radar").clicked() {
            cmds.push(Command::SetSceneCamera(Camera { from_radar: !cam.from_radar, ..cam }));
        }
        if ui.button("top view").clicked() {
            cmds.push(Command::SetSceneCamera(Camera { pitch: 1.5, from_radar: false, ..cam }));
        }
        if ui.button("reset view").clicked() {
            cmds.push(Command::SetSceneCamera(Camera::default()));
        }
        ui.checkbox(&mut opts.colour_by_range, "range colours");
        ui.checkbox(&mut opts.show_patch, "patch rays");
        ui.checkbox(&mut opts.show_other_poses, "prior, truth");
        ui.checkbox(&mut opts.show_teach_points, "teach points")
            .on_hover_text("the teach lidar returns the submap was built from");
        ui.checkbox(&mut opts.full_detail, "full detail")
            .on_hover_text("every triangle of the submap, not the display mesh merged with distance");
        ui.add(egui::DragValue::new(&mut opts.disc_radius_m).range(2.0..=120.0).speed(0.5).suffix(" m disc"));
        ui.add(egui::DragValue::new(&mut opts.ray_stride).range(1..=61).prefix("a ray every ").suffix(" px"));
        if ui
            .selectable_label(state.scene_spin, "spin")
            .on_hover_text("turn the view and measure the frame rate")
            .clicked()
        {
            cmds.push(Command::ToggleSceneSpin);
        }
        if let Some(fps) = state.scene_fps {
            ui.small(format!("{fps:.0} fps"));
        }
    });
    if opts != state.settings.scene {
        cmds.push(Command::SetSceneOptions(opts));
    }
    if let Err(why) = &cache.gpu {
        ui.colored_label(Color32::LIGHT_RED, why);
        return None;
    }
    let width = ui.available_width().max(120.0);
    let (rect, resp) = ui.allocate_exact_size(Vec2::new(width, 250.0), Sense::click_and_drag());
    ui.painter().rect_filled(rect, 0.0, Color32::from_gray(28));
    let (Some(fi), Some((overlay_id, overlay))) = (&state.inspection, &cache.overlay) else { return Some(rect) };
    let aspect = rect.width() / rect.height().max(1.0);
    let view_proj = cam.view_proj(aspect, overlay.radar, overlay.beam);
    // Input: orbit, pan, zoom, pick.
    let shift = ui.input(|i| i.modifiers.shift);
    if resp.dragged_by(egui::PointerButton::Primary) && !shift {
        let d = resp.drag_delta();
        let mut c = cam;
        c.orbit(d.x, d.y);
        cmds.push(Command::SetSceneCamera(c));
    } else if resp.dragged_by(egui::PointerButton::Secondary) || (resp.dragged() && shift) {
        let d = resp.drag_delta();
        let mut c = cam;
        c.pan(d.x, d.y, rect.height(), overlay.radar, overlay.beam);
        cmds.push(Command::SetSceneCamera(c));
    }
    if resp.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            let mut c = cam;
            c.zoom((-scroll / 200.0).exp());
            cmds.push(Command::SetSceneCamera(c));
        }
    }
    if resp.clicked()
        && let Some(p) = resp.interact_pointer_pos()
    {
        let at = glam::Vec2::new(p.x - rect.left(), p.y - rect.top());
        let size = glam::Vec2::new(rect.width(), rect.height());
        let eye = cam.eye_and_centre(overlay.radar, overlay.beam).0;
        let occluder = state.scene_mesh().map(|m| &**m);
        cmds.push(Command::PickPatchPixel(scene::pick(&view_proj, size, at, &overlay.hits, 10.0, eye, occluder)));
    }
    let ppp = ui.ctx().pixels_per_point();
    let size = [(rect.width() * ppp).round() as u32, (rect.height() * ppp).round() as u32];
    let view = View { view_proj, radar: overlay.radar, colour_by_range: state.settings.scene.colour_by_range, size };
    let callback = SceneCallback {
        mesh: state.scene_drawn_mesh().cloned(),
        points: state.scene_teach_points().cloned(),
        overlay: (*overlay_id, overlay.clone()),
        view,
        origin_px: [(rect.left() * ppp).round(), (rect.top() * ppp).round()],
    };
    ui.painter().add(eframe::egui_wgpu::Callback::new_paint_callback(rect, callback));
    // What the scene cannot show, said over it.
    let far = fi.patch.max_range_m;
    let mut notes = Vec::new();
    if let Some(m) = state.scene_mesh() {
        let (lo, hi) = m.bounds;
        let nearest = overlay.radar.clamp(lo, hi).distance(overlay.radar);
        if m.triangles == 0 || nearest > far {
            notes.push(format!("the submap has no triangles within {far:.0} m of the radar"));
        }
    }
    if overlay.pixels > 0 && overlay.hits.is_empty() {
        notes.push(format!(
            "every ray of azimuth {} misses the submap",
            state.azimuth.min(fi.azimuths().saturating_sub(1))
        ));
    }
    if opts.show_teach_points {
        match &state.teach_points {
            Some((v, Err(why))) if *v == fi.vertex => notes.push(format!("no teach points: {why}")),
            Some((v, Ok(_))) if *v == fi.vertex => {}
            _ => notes.push("reading the teach points…".into()),
        }
    }
    for n in notes {
        ui.colored_label(Color32::from_rgb(255, 190, 90), n);
    }
    ui.horizontal_wrapped(|ui| {
        let key = |ui: &mut egui::Ui, c: [u8; 3], t: &str| {
            ui.colored_label(super::rgb(c), t);
        };
        key(ui, SHOWN_COLOUR, "shown pose");
        key(ui, PRIOR_COLOUR, "prior");
        key(ui, TRUTH_COLOUR, "ground truth");
        key(ui, [220, 20, 20], "beam and patch frustum");
        ui.small(format!("{} hits in the patch colours", overlay.hits.len()));
        if let Some(p) = state.scene_teach_points() {
            ui.small(format!("{} teach points shown of {} returns, by height", p.points.len(), p.returns));
        }
    });
    Some(rect)
}
