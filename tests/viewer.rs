//! The viewer, driven for real: egui_kittest renders the app with wgpu on Mesa's software adapter while its worker
//! threads ray-trace and run the shipped model; and `drlisa view --screenshot` opens the real window under Xvfb.

#![cfg(feature = "viewer")]

use crate::common;

use drlisa::viewer::{Command, PanelKind, QueuedDialogs, Settings, Sources, ViewerApp, ViewerOptions};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use std::path::Path;
use std::time::{Duration, Instant};

fn model_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("assets/models/{}.safetensors", drlisa::model::SHIPPED_MODEL))
}

/// Small and quick: re-localization with 20 azimuths and a 12-evaluation budget; the terrain prior off, so that
/// the parameter panel's checkbox switches it on.
fn test_settings() -> Settings {
    let mut s = Settings::default();
    s.localize.terrain = None;
    s.localize.azimuth_stride = 20;
    s.localize.imfil.budget = 12;
    s.slice_steps = 3;
    s.slice_steps_2d = 3;
    s.export_width = 640;
    s.export_height = 240;
    s
}

fn harness(dialogs: QueuedDialogs) -> Harness<'static, ViewerApp> {
    let w = common::small_world();
    let options = ViewerOptions {
        sources: Sources {
            data: Some(w.out.repeats[0].clone()),
            map: Some(w.map_dir.clone()),
            model: Some(model_path()),
            out_of_plane_model: None,
            ..Sources::default()
        },
        frame: 2,
        screenshot: None,
        localize_all: false,
        settings: Some(test_settings()),
        ..ViewerOptions::default()
    };
    let mut app = ViewerApp::new(options, Box::new(dialogs));
    // The window's GPU, shared with the 3-D scene as eframe shares it (`ViewerApp::attach_gpu`).
    let gpu = egui_kittest::wgpu::create_render_state(
        egui_kittest::wgpu::default_wgpu_setup(),
        eframe::egui_wgpu::RendererOptions::PREDICTABLE,
    );
    app.attach_gpu(Some(&gpu));
    Harness::builder()
        .with_size(egui::Vec2::new(1400.0, 1000.0))
        .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(gpu))
        .build_ui_state(|ui, app: &mut ViewerApp| app.draw(ui), app)
}

/// Steps the UI until `done` holds (the workers run on their own threads), failing after `secs`.
fn step_until(h: &mut Harness<'static, ViewerApp>, secs: u64, what: &str, done: impl Fn(&ViewerApp) -> bool) {
    let start = Instant::now();
    while !done(h.state()) {
        assert!(
            start.elapsed() < Duration::from_secs(secs),
            "timed out waiting for {what}; errors: {:?}",
            h.state().state.errors
        );
        h.step();
        std::thread::sleep(Duration::from_millis(30));
    }
    h.step();
}

/// Moves the pointer to `pos` and clicks there, a step for each event.
fn click(h: &mut Harness<'static, ViewerApp>, pos: egui::Pos2) {
    h.input_mut().events.push(egui::Event::PointerMoved(pos));
    h.step();
    for pressed in [true, false] {
        h.input_mut().events.push(egui::Event::PointerButton {
            pos,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers: egui::Modifiers::NONE,
        });
        h.step();
    }
}

fn inspected(frame: usize) -> impl Fn(&ViewerApp) -> bool {
    move |a: &ViewerApp| a.state.inspection.as_ref().is_some_and(|i| i.frame == frame) && !a.busy()
}

#[test]
fn step_frames_select_an_azimuth_change_a_parameter_and_export() {
    let dir = tempfile::tempdir().unwrap();
    let export_png = dir.path().join("waveform.png");
    let export_svg = dir.path().join("scans.svg");
    let mut h = harness(QueuedDialogs(vec![export_png.clone()].into()));
    step_until(&mut h, 240, "the first prediction", inspected(2));
    assert!(h.state().state.errors.is_empty(), "{:?}", h.state().state.errors);
    assert!(h.state().textures().predicted.is_some(), "the predicted scan is on screen");

    // → steps one frame, Shift+← goes back ten (clamped at 0).
    h.key_press(egui::Key::ArrowRight);
    h.step();
    assert_eq!(h.state().state.frame, 3);
    step_until(&mut h, 120, "frame 3's prediction", inspected(3));
    h.key_press_modifiers(egui::Modifiers::SHIFT, egui::Key::ArrowLeft);
    h.step();
    assert_eq!(h.state().state.frame, 0);
    // End and Home go to the last and the first frame; ? lists the shortcuts, Esc closes the list.
    h.key_press(egui::Key::End);
    h.step();
    assert_eq!(h.state().state.frame, 9);
    h.key_press(egui::Key::Home);
    h.step();
    assert_eq!(h.state().state.frame, 0);
    h.key_press(egui::Key::Questionmark);
    h.run_steps(2);
    assert!(h.state().state.help);
    h.get_by_label("first / last frame");
    h.key_press(egui::Key::Escape);
    h.run_steps(2);
    assert!(!h.state().state.help);
    h.get_by_label(">").click();
    h.step();
    assert_eq!(h.state().state.frame, 1);
    step_until(&mut h, 120, "frame 1's prediction", inspected(1));

    // Click the predicted scan a quarter of the way down: that azimuth's patch and waveform are shown.
    let rect = h.state().textures().scan_rects[1].expect("the predicted image was drawn");
    let pos = egui::Pos2::new(rect.center().x, rect.top() + 0.25 * rect.height());
    click(&mut h, pos);
    h.step();
    let a = h.state().state.azimuth;
    assert!((95..=105).contains(&a), "clicked a quarter down the 400 azimuths, selected {a}");
    let fi = h.state().state.inspection.as_ref().unwrap();
    h.get_by_label_contains(&format!("range patch, azimuth {a} "));
    assert!(fi.patches.patch(a).iter().any(|r| *r > 0.0), "the selected azimuth's patch has hits");

    // A stricter filter threshold changes the measured side and so the cost; the old cost is shown beside it.
    let before = fi.cost.radar;
    let measured_before: f32 = fi.measured.iter().sum();
    h.state_mut().state.settings.filter.z_q = 5.0;
    h.state_mut().send(Command::ParamsChanged);
    step_until(&mut h, 120, "the re-prediction", |a| {
        a.state.inspection.as_ref().is_some_and(|i| i.cost.radar != before) && !a.busy()
    });
    let fi = h.state().state.inspection.as_ref().unwrap();
    assert!(fi.measured.iter().sum::<f32>() < measured_before, "z_q 5 keeps less of the scan");
    assert!(fi.reused_prediction, "a filter change leaves the prediction as it was");
    assert_eq!(fi.preview_stride, 1, "the full prediction on screen answered at once");
    let filter_change = h.state().state.repredict_full_s.expect("the re-prediction is timed");
    assert_eq!(h.state().state.previous_cost, Some(before));
    h.get_by_label_contains("before the change");
    h.get_by_label_contains("prediction reused");

    // A nearer far range changes the patches: the prediction is made again, a preview first.
    let predicted_before: f32 = fi.predicted.iter().sum();
    h.state_mut().state.settings.localize.patch_range_m = Some([7.0, 40.0]);
    h.state_mut().send(Command::ParamsChanged);
    step_until(&mut h, 120, "the re-prediction of new patches", |a| {
        a.state.inspection.as_ref().is_some_and(|i| !i.reused_prediction && i.preview_stride == 1) && !a.busy()
    });
    let fi = h.state().state.inspection.as_ref().unwrap();
    assert!(fi.predicted.iter().sum::<f32>() != predicted_before, "patches cut at 40 m predict otherwise");
    let repredict = h.state().state.repredict_s.expect("the re-prediction is timed");
    let full = h.state().state.repredict_full_s.expect("the full re-prediction is timed");
    println!(
        "parameter change → prediction on screen: a filter change (prediction reused) {filter_change:.3} s; a \
         patch range change: preview (every {}th azimuth) {repredict:.2} s, all 400 azimuths {full:.2} s (fast \
         model, software wgpu; the worker's own time for all 400: {:.2} s)",
        h.state().state.settings.preview_stride,
        fi.seconds
    );
    assert!(repredict <= full);

    // Motion compensation with the turn rate changing places each azimuth's patch otherwise: predicted again.
    let seen = h.state().inspections();
    let flag = h.state().state.settings.localize.yaw_acceleration;
    h.state_mut().state.settings.localize.yaw_acceleration = !flag;
    h.state_mut().send(Command::ParamsChanged);
    step_until(&mut h, 120, "the prediction with the other motion compensation", |a| {
        a.inspections() > seen && a.state.inspection.as_ref().is_some_and(|i| i.preview_stride == 1) && !a.busy()
    });
    assert!(!h.state().state.inspection.as_ref().unwrap().reused_prediction, "the yaw acceleration is not reused");

    // Browsing computed frames: the UI's own time per frame (drawing and commands; the GPU upload is amortized).
    let (mut worst, mut sum) = (0f64, 0f64);
    for _ in 0..30 {
        h.step();
        worst = worst.max(h.state().state.ui_frame_s);
        sum += h.state().state.ui_frame_s;
    }
    println!(
        "UI frame time while idle on a computed frame, 30 frames: mean {:.1} ms, worst {:.1} ms",
        1e3 * sum / 30.0,
        1e3 * worst
    );

    // Export through the File menu (the dialog seam answers with a path) and directly.
    h.get_by_label("File").click();
    h.run_steps(3);
    h.get_by_label("Export").hover();
    h.run_steps(3);
    h.get_by_label("waveform…").click();
    h.run_steps(3);
    assert!(export_png.exists(), "errors: {:?}", h.state().state.errors);
    let img = image::open(&export_png).unwrap();
    assert_eq!((img.width(), img.height()), (640, 240));
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("waveform.png.json")).unwrap()).unwrap();
    assert_eq!(sidecar["panel"], "waveform");
    assert_eq!(sidecar["azimuth"], a);
    h.state_mut().send(Command::Export(PanelKind::Scans, Some(export_svg.clone())));
    h.step();
    let svg = std::fs::read_to_string(&export_svg).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("data:image/png;base64,"));

    // Cost slices run in the background and fill the panel.
    h.get_by_label("compute").click();
    step_until(&mut h, 180, "the cost slices", |a| a.state.slices.is_some() && !a.busy());
    let s = h.state().state.slices.as_ref().unwrap();
    assert_eq!(s.slices.len(), 6);
    assert!(s.slices.iter().all(|x| x.radar.iter().all(|v| v.is_finite())));
    // The default 2-D pairs: x–y, yaw–x, pitch–z, each 3×3 here, drawn as heatmaps.
    let pairs: Vec<_> = s.slices_2d.iter().map(|x| x.axes).collect();
    assert_eq!(pairs, vec![(0, 1), (5, 0), (4, 2)]);
    assert!(s.slices_2d.iter().all(|x| x.radar.len() == 3 && x.radar.iter().flatten().all(|v| v.is_finite())));
    assert_eq!(h.state().textures().slices_2d.len(), 3);
    // x, y, yaw and the planar pairs from one prediction moved by the planar warp; z, roll, pitch on the model.
    let warped: Vec<bool> = s.slices.iter().map(|x| x.warped).collect();
    assert_eq!(warped, vec![true, true, false, false, false, true]);
    assert_eq!(s.slices_2d.iter().map(|x| x.warped).collect::<Vec<_>>(), vec![true, true, false]);
    let cost_svg = dir.path().join("cost.svg");
    h.state_mut().send(Command::Export(PanelKind::Cost, Some(cost_svg.clone())));
    h.step();
    let svg = std::fs::read_to_string(&cost_svg).unwrap();
    assert_eq!(svg.matches("J radar over").count(), 3, "the 2-D slices are in the exported figure");
    assert_eq!(svg.matches("(warped)").count(), 5, "the exported figure says which slices were warped");
    // The toggle puts every slice on the model, for comparison.
    h.get_by_label("x, y, yaw on the model").click();
    h.run_steps(2);
    h.get_by_label("compute").click();
    step_until(&mut h, 300, "the slices on the model", |a| {
        a.state.slices.as_ref().is_some_and(|s| s.slices.iter().all(|x| !x.warped)) && !a.busy()
    });
    assert!(h.state().state.slices.as_ref().unwrap().slices_2d.iter().all(|x| !x.warped));

    // The terrain prior, switched on in the parameter panel, goes into the re-localization.
    h.get_by_label("pose prior").click();
    h.run_steps(3);
    h.get_by_label("terrain prior (z, roll, pitch from the map's ground)").click();
    h.run_steps(3);
    assert!(h.state().state.settings.localize.terrain.is_some());
    step_until(&mut h, 120, "the re-prediction after the switch", |a| !a.busy());

    // Re-localize this frame: its record feeds the Fig. 7 tracking plots, exported headless-style.
    h.state_mut().send(Command::Relocalize);
    step_until(&mut h, 180, "the re-localization", |a| a.state.relocalized.is_some() && !a.busy());
    let rec = h.state().state.relocalized.clone().unwrap();
    assert!(rec.reasons.iter().any(|r| r.starts_with("terrain: z")), "{:?}", rec.reasons);
    h.state_mut().state.records.insert(rec.frame, rec);
    let rows = h.state().state.tracking_rows();
    assert_eq!(rows.len(), 1);
    let truth = rows[0].truth.expect("the simulated sequence has ground truth");
    assert!((rows[0].estimate[0] - truth[0]).abs() < 1.0, "{rows:?}");
    let tracking = dir.path().join("tracking.png");
    h.state_mut().send(Command::Export(PanelKind::Tracking, Some(tracking.clone())));
    h.step();
    assert_eq!(image::open(&tracking).unwrap().width(), 640);
}

/// The pixels of `img` (the harness's render, physical pixels) inside `rect` (points) whose colour is in `colours`.
fn count_colours(
    img: &image::RgbaImage,
    rect: egui::Rect,
    ppp: f32,
    colours: &std::collections::HashSet<[u8; 3]>,
) -> usize {
    let (x0, y0) = ((rect.left() * ppp) as u32, (rect.top() * ppp) as u32);
    let (x1, y1) = (((rect.right() * ppp) as u32).min(img.width()), ((rect.bottom() * ppp) as u32).min(img.height()));
    (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let p = img.get_pixel(x, y).0;
            colours.contains(&[p[0], p[1], p[2]])
        })
        .count()
}

#[test]
fn the_3d_scene_shows_the_submap_and_the_patch_hits_and_picks_a_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(QueuedDialogs::default());
    step_until(&mut h, 240, "the prediction and its submap", |a| {
        inspected(2)(a) && a.state.submap.as_ref().is_some_and(|m| m.display.triangles > 0)
    });
    let a = h.state().state.azimuth;
    let hits: Vec<_> = h.state().scene().overlay.as_ref().unwrap().1.hits.clone();
    let fi = h.state().state.inspection.as_ref().unwrap();
    assert_eq!(hits.len(), fi.patches.patch(a).iter().filter(|v| **v > 0.0).count(), "one hit per patch pixel hit");
    // Each hit lies on the submap: tracing its pixel's ray from the azimuth's own pose finds the same range.
    let mesh = drlisa::map::SubmapMap::read(&common::small_world().map_dir)
        .unwrap()
        .load_mesh(&common::small_world().map_dir, fi.vertex)
        .unwrap();
    let tracer = drlisa::mesh::Tracer::new(&mesh);
    let t_vr = drlisa::se3::inverse(&fi.beam_poses[a]);
    let origin = drlisa::se3::translation(&t_vr).as_vec3();
    for hit in hits.iter().step_by(97) {
        let d = (hit.position - origin).normalize();
        let t = tracer.closest_hit(origin.into(), d.into(), fi.patch.min_range_m, fi.patch.max_range_m).unwrap().t;
        assert!((t - hit.range_m).abs() < 0.02, "pixel {},{}: traced {t} m, patch {} m", hit.row, hit.col, hit.range_m);
    }

    // Rendered through egui's paint callback: the footprints show in the patch panel's exact colours.
    let colours: std::collections::HashSet<[u8; 3]> = hits
        .iter()
        .map(|h| drlisa::figures::colormap::range(h.range_m / drlisa::figures::PATCH_COLOUR_MAX_M))
        .collect();
    h.state_mut()
        .send(Command::SetSceneCamera(drlisa::viewer::scene::Camera { from_radar: true, ..Default::default() }));
    h.run_steps(2);
    let rect = h.state().scene().rect.expect("the scene was drawn");
    let ppp = h.ctx.pixels_per_point();
    let img = h.render().unwrap();
    let seen = count_colours(&img, rect, ppp, &colours);
    assert!(seen > 500, "{seen} pixels of the patch's colours in the scene looking from the radar");

    // Click where the hit nearest the patch's centre is drawn: that pixel is marked, in the patch panel too.
    let s = fi_size(&h);
    let target = *hits.iter().min_by_key(|p| p.row.abs_diff(s / 2) + p.col.abs_diff(s / 2)).unwrap();
    let overlay = h.state().scene().overlay.as_ref().unwrap().1.clone();
    let vp = h.state().state.camera.view_proj(rect.width() / rect.height(), overlay.radar, overlay.beam);
    let at = drlisa::viewer::scene::project(&vp, glam::Vec2::new(rect.width(), rect.height()), target.position)
        .expect("the hit is in front of the radar");
    let pos = rect.left_top() + egui::vec2(at.x, at.y);
    assert!(rect.contains(pos), "the centre hit is in view");
    click(&mut h, pos);
    let (r, c) = h.state().state.patch_pixel.expect("a hit was picked");
    assert!(r.abs_diff(target.row) <= 1 && c.abs_diff(target.col) <= 1, "picked {r},{c}, clicked {target:?}");
    let centre = drlisa::viewer::scene::project(
        &vp,
        glam::Vec2::new(rect.width(), rect.height()),
        overlay.radar + 30.0 * overlay.beam,
    );
    assert!(
        centre
            .is_some_and(|c| (c - glam::Vec2::new(rect.width(), rect.height()) / 2.0).length() < 0.05 * rect.height()),
        "looking along the beam"
    );

    // Orbit by dragging: the camera turns and the scene is drawn again.
    let renders_before = h.state().scene_renders();
    let yaw = h.state().state.camera.yaw;
    h.input_mut().events.push(egui::Event::PointerButton {
        pos,
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: egui::Modifiers::NONE,
    });
    for k in 1..=5 {
        h.input_mut().events.push(egui::Event::PointerMoved(pos + egui::vec2(12.0 * k as f32, 0.0)));
        h.step();
    }
    h.input_mut().events.push(egui::Event::PointerButton {
        pos: pos + egui::vec2(60.0, 0.0),
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: egui::Modifiers::NONE,
    });
    h.step();
    assert!(!h.state().state.camera.from_radar && h.state().state.camera.yaw != yaw, "the drag orbits");
    let _ = h.render().unwrap();
    assert!(h.state().scene_renders() > renders_before);
    // While it turns, the scene draws its coarser moving mesh; once the camera rests, the display mesh again.
    let at_rest = h.state().state.scene_mesh().unwrap().clone();
    let drawn = h.state().state.scene_drawn_mesh().unwrap().clone();
    assert!(h.state().state.scene_moving, "the camera turned a moment ago");
    assert!(
        drawn.drawn_triangles < at_rest.drawn_triangles,
        "moving: {} triangles, at rest {}",
        drawn.drawn_triangles,
        at_rest.drawn_triangles
    );
    std::thread::sleep(std::time::Duration::from_millis(600));
    let renders_before = h.state().scene_renders();
    h.run_steps(2);
    let _ = h.render().unwrap();
    assert!(!h.state().state.scene_moving, "at rest half a second after the drag");
    assert!(std::sync::Arc::ptr_eq(h.state().state.scene_drawn_mesh().unwrap(), &at_rest));
    assert!(h.state().scene_renders() > renders_before, "drawn again at rest");

    // Export: the same scene rendered at the export size.
    let png = dir.path().join("scene.png");
    h.state_mut().send(Command::Export(PanelKind::Scene, Some(png.clone())));
    h.step();
    let img = image::open(&png).unwrap_or_else(|e| panic!("{e}; errors {:?}", h.state().state.errors)).to_rgba8();
    assert_eq!(img.dimensions(), (640, 240));
    let distinct: std::collections::HashSet<_> = img.pixels().map(|p| p.0).collect();
    assert!(distinct.len() > 50, "a rendered scene, not a blank image ({} colours)", distinct.len());

    // The teach lidar returns the submap was built from, and every triangle of it: both arrive and are drawn.
    let mut opts = h.state().state.settings.scene;
    (opts.show_teach_points, opts.full_detail) = (true, true);
    h.state_mut().send(Command::SetSceneOptions(opts));
    step_until(&mut h, 240, "the teach points", |a| a.state.teach_points.is_some());
    let points = h.state().state.scene_teach_points().cloned();
    let points = points.unwrap_or_else(|| {
        panic!("no teach points: {:?}", h.state().state.teach_points.as_ref().map(|t| t.1.as_ref().err()))
    });
    assert!(points.points.len() > 1000 && points.returns > points.points.len(), "{} points", points.points.len());
    let mesh = h.state().state.scene_mesh().unwrap().clone();
    assert_eq!(mesh.drawn_triangles, mesh.triangles, "full detail draws every triangle");
    let renders_before = h.state().scene_renders();
    h.run_steps(2);
    let _ = h.render().unwrap();
    assert!(h.state().scene_renders() > renders_before);
}

fn fi_size(h: &Harness<'static, ViewerApp>) -> usize {
    h.state().state.inspection.as_ref().map_or(0, |f| f.patches.size)
}

/// A window on the small world's repeat with `map` and `out_of_plane_model`, stepped until it shows an error.
fn failed_workspace(
    map: &Path,
    out_of_plane_model: Option<std::path::PathBuf>,
    dialogs: QueuedDialogs,
) -> Harness<'static, ViewerApp> {
    let options = ViewerOptions {
        sources: Sources {
            data: Some(common::small_world().out.repeats[0].clone()),
            map: Some(map.to_path_buf()),
            model: Some(model_path()),
            out_of_plane_model,
            ..Sources::default()
        },
        frame: 0,
        screenshot: None,
        localize_all: false,
        settings: Some(test_settings()),
        ..ViewerOptions::default()
    };
    let app = ViewerApp::new(options, Box::new(dialogs));
    let mut h = Harness::builder()
        .with_size(egui::Vec2::new(1200.0, 800.0))
        .wgpu()
        .build_ui_state(|ui, app: &mut ViewerApp| app.draw(ui), app);
    step_until(&mut h, 60, "the error", |a| !a.state.errors.is_empty());
    h
}

#[test]
fn a_failed_job_shows_its_error_and_the_app_keeps_running() {
    let dir = tempfile::tempdir().unwrap();
    // A map folder without map.json: the workspace cannot open, the window says why.
    let mut h = failed_workspace(dir.path(), None, QueuedDialogs::default());
    h.get_by_label_contains("map.json");
    // Without the wgpu renderer the 3-D scene says why; the other panels are drawn as usual.
    h.get_by_label_contains("the 3-D scene needs the wgpu renderer");
    h.state_mut().send(Command::Export(PanelKind::Scene, Some(dir.path().join("scene.png"))));
    h.run_steps(2);
    assert!(h.state().state.errors.iter().any(|e| e.contains("scene.png") && e.contains("not computed")));
    // Still running: commands on an empty workspace do nothing harmful, and a cancelled dialog changes nothing.
    h.state_mut().send(Command::Step(1));
    h.state_mut().send(Command::Export(PanelKind::Waveform, None));
    h.state_mut().send(Command::OpenModel);
    h.run_steps(3);
    assert!(h.state().state.errors.iter().any(|e| e.contains("map.json")));

    // The localization configuration: switched to a preset, saved as the JSON `localize --config` reads, changed,
    // loaded back; a file with an unknown setting is an error naming it, and the settings stay as they were.
    use drlisa::localize::{LocalizeConfig, Preset};
    h.state_mut().send(Command::UsePreset(Preset::Paper));
    h.run_steps(2);
    assert_eq!(h.state().state.settings.localize, LocalizeConfig::paper());
    let saved = dir.path().join("localize.json");
    h.state_mut().send(Command::SaveConfig(Some(saved.clone())));
    h.state_mut().send(Command::UsePreset(Preset::Best));
    h.run_steps(2);
    assert_eq!(h.state().state.settings.localize, LocalizeConfig::best());
    let on_disk: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&saved).unwrap()).unwrap();
    let via_cli = LocalizeConfig::best().overlay_json(&on_disk).unwrap();
    assert_eq!(LocalizeConfig { filter: None, ..via_cli }, LocalizeConfig::paper());
    h.state_mut().send(Command::LoadConfig(Some(saved)));
    h.run_steps(2);
    assert_eq!(h.state().state.settings.localize, LocalizeConfig::paper());
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{ "planar_warpp": null }"#).unwrap();
    h.state_mut().send(Command::LoadConfig(Some(bad)));
    h.run_steps(2);
    let errors = &h.state().state.errors;
    assert!(errors.iter().any(|e| e.contains("bad.json") && e.contains("planar_warpp")), "{errors:?}");
    assert_eq!(h.state().state.settings.localize, LocalizeConfig::paper());

    // A missing out-of-plane model fails the workspace the same way, naming the file; File ▸ Open z, roll, pitch
    // model then opens a good one and the workspace comes up with it.
    let missing = dir.path().join("no-such-model.safetensors");
    let mut h =
        failed_workspace(&common::small_world().map_dir, Some(missing), QueuedDialogs(vec![model_path()].into()));
    let errors = &h.state().state.errors;
    assert!(errors.iter().any(|e| e.contains("no-such-model.safetensors")), "{errors:?}");
    h.state_mut().send(Command::OpenOutOfPlaneModel);
    step_until(&mut h, 60, "the workspace on the opened model", |a| a.state.info.is_some());
    let name = h.state().state.info.as_ref().and_then(|i| i.out_of_plane_model.clone());
    assert_eq!(name.as_deref(), Some(model_path().display().to_string().as_str()));
    h.state_mut().send(Command::ClearOutOfPlaneModel);
    step_until(&mut h, 60, "the workspace without it", |a| {
        a.state.info.as_ref().is_some_and(|i| i.out_of_plane_model.is_none())
    });
}

#[test]
fn view_screenshot_opens_the_real_window_under_xvfb() {
    let xvfb = std::process::Command::new("sh").args(["-c", "command -v xvfb-run"]).output().unwrap();
    assert!(
        xvfb.status.success(),
        "xvfb-run is missing: `make test` installs it (scripts/display-env.sh), or apt-get install xvfb"
    );
    let w = common::small_world();
    let dir = tempfile::tempdir().unwrap();
    // The window reads its settings from the cache folder: small ones keep the frame's alignment short.
    let cache = dir.path().join("cache");
    std::fs::create_dir_all(&cache).unwrap();
    std::fs::write(cache.join("viewer-settings.json"), serde_json::to_string(&test_settings()).unwrap()).unwrap();
    let runtime = dir.path().join("xdg");
    std::fs::create_dir_all(&runtime).unwrap();
    let shot = dir.path().join("shot.png");
    let run = || {
        std::process::Command::new("xvfb-run")
            .args(["-a", "-s", "-screen 0 1600x1000x24"])
            .arg(env!("CARGO_BIN_EXE_drlisa"))
            .args(["view", "--frame", "3", "--data"])
            .arg(&w.out.repeats[0])
            .arg("--map")
            .arg(&w.map_dir)
            .arg("--model")
            .arg(model_path())
            .arg("--screenshot")
            .arg(&shot)
            .env("DRLISA_CACHE", &cache)
            .env("XDG_RUNTIME_DIR", &runtime)
            // ≈ 10–20 s normally; a stalled display fails the try instead of holding CI.
            .env("DRLISA_SCREENSHOT_TIMEOUT_S", "150")
            .output()
            .unwrap()
    };
    // Beside the other viewer tests the window has once in a while made no screenshot at all (300 s in `make
    // test`, the same run alone 9 s): a second try, and both outputs if both fail.
    let first = run();
    let ok = if first.status.success() {
        first
    } else {
        let second = run();
        assert!(
            second.status.success(),
            "first try:\n{}\nsecond try:\n{}\n{}",
            String::from_utf8_lossy(&first.stderr),
            String::from_utf8_lossy(&second.stdout),
            String::from_utf8_lossy(&second.stderr)
        );
        second
    };
    // The window's own measurements: the 3-D scene's frame rate while spinning, and when each panel arrived.
    let stderr = String::from_utf8_lossy(&ok.stderr);
    let measured: Vec<&str> =
        stderr.lines().filter(|l| l.starts_with("3-D scene:") || l.contains("panels, s after")).collect();
    assert_eq!(measured.len(), 2, "{stderr}");
    for l in measured {
        println!("view --screenshot (under Xvfb): {l}");
    }
    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (1440, 960), "the window's size");
    // Not blank: many distinct colours (images, plots, text), and the predicted scan's intensity colours.
    let mut colours = std::collections::HashSet::new();
    for p in img.pixels().step_by(7) {
        colours.insert(p.0);
    }
    assert!(colours.len() > 500, "only {} colours: blank window?", colours.len());
    let red = img.pixels().filter(|p| p.0[0] > 200 && p.0[1] < 40 && p.0[2] < 40).count();
    assert!(red > 200, "the red azimuth line and patch border are missing ({red} red pixels)");
}

/// The background localization takes `view --out-of-plane-model` into the planar warp's z, roll, pitch stage:
/// with a copy of the shipped model whose sidecar turns the Cen filter off, the stage's cost is on the raw power
/// (as `tests/localize.rs` checks for the tracker itself), far above the one-model run's.
#[test]
fn the_background_localization_solves_z_roll_pitch_with_the_out_of_plane_model() {
    use drlisa::localize::{LocalizeConfig, PlanarWarpStage};
    let w = common::small_world();
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw.safetensors");
    std::fs::copy(model_path(), &raw).unwrap();
    let mut sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model_path().with_extension("json")).unwrap()).unwrap();
    sidecar["filter"]["enabled"] = serde_json::Value::Bool(false);
    std::fs::write(raw.with_extension("json"), sidecar.to_string()).unwrap();
    let warp = PlanarWarpStage { out_of_plane_stride: 20, out_of_plane_budget: 8, ..PlanarWarpStage::default() };
    let config = LocalizeConfig { azimuth_stride: 4, planar_warp: Some(warp), ..LocalizeConfig::paper() };
    let records = |out_of_plane_model: Option<std::path::PathBuf>| {
        let sources = Sources {
            data: Some(w.out.repeats[0].clone()),
            map: Some(w.map_dir.clone()),
            model: Some(model_path()),
            out_of_plane_model,
            ..Sources::default()
        };
        let worker = drlisa::viewer::Worker::start(sources, config, 2, true);
        let mut records = Vec::new();
        while records.len() < 3 {
            match worker.replies.recv_timeout(Duration::from_secs(120)).expect("a reply within 2 min") {
                drlisa::viewer::Reply::Record(r) => records.push(r),
                drlisa::viewer::Reply::Error(e) => panic!("{e}"),
                _ => {}
            }
        }
        records
    };
    let one = records(None);
    let two = records(Some(raw));
    for (a, b) in one[1..].iter().zip(&two[1..]) {
        assert_eq!(a.frame, b.frame);
        assert!(b.cost_prior > 2.0 * a.cost_prior, "frame {}: {} against {}", a.frame, b.cost_prior, a.cost_prior);
    }
}

/// A data root with several sequences: the Sequence menu lists them with their frame counts, the teach not
/// selectable and the localized one marked; a `drlisa localize` output folder's records are shown instead of
/// being recomputed; a sequence that is not there is an error, and the viewer goes on to open another.
#[test]
fn the_sequence_picker_and_a_results_folder() {
    let w = common::small_world();
    let repeat = w.out.repeats[0].file_name().unwrap().to_string_lossy().into_owned();
    let teach = w.out.teach.file_name().unwrap().to_string_lossy().into_owned();
    let root = w.out.repeats[0].parent().unwrap().to_path_buf();
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("results");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_drlisa"))
        .args(["localize", "--frames", "0..3", "--azimuth-stride", "20", "--budget", "12"])
        .arg("--seq")
        .arg(&w.out.repeats[0])
        .arg("--map")
        .arg(&w.map_dir)
        .arg("--out")
        .arg(&results)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let expected = drlisa::localize::run::read_records(&results.join(format!("{repeat}.records.jsonl"))).unwrap();
    assert_eq!(expected.len(), 3);

    let options = ViewerOptions {
        sources: Sources {
            data: Some(root),
            results: Some(results.clone()),
            map: Some(w.map_dir.clone()),
            model: Some(model_path()),
            ..Sources::default()
        },
        frame: 1,
        screenshot: None,
        localize_all: true,
        settings: Some(test_settings()),
        ..ViewerOptions::default()
    };
    let app = ViewerApp::new(options, Box::new(QueuedDialogs::default()));
    let mut h = Harness::builder()
        .with_size(egui::Vec2::new(1400.0, 1000.0))
        .wgpu()
        .build_ui_state(|ui, app: &mut ViewerApp| app.draw(ui), app);
    step_until(&mut h, 120, "the loaded records", |a| a.state.tracker_done && a.state.records.len() == 3);
    h.run_steps(5);
    // The file's estimates, and no more: the tracker, had it run, would go on through all ten frames.
    assert_eq!(h.state().state.records.len(), 3);
    for r in &expected {
        assert_eq!(h.state().state.records[&r.frame].estimate, r.estimate, "frame {}", r.frame);
        assert_eq!(h.state().state.records[&r.frame].error, r.error, "frame {}", r.frame);
    }
    h.get_by_label_contains("estimates loaded from");
    // The menu draws every entry: the open repeat marked and localized, the teach greyed out.
    h.get_by_label("Sequence").click();
    h.run_steps(2);
    h.get_by_label(&format!("(open) {repeat} (10 frames, localized)"));
    h.get_by_label(&format!("{teach} (10 frames, teach)"));
    h.key_press(egui::Key::Escape);
    h.run_steps(2);
    let info = h.state().state.info.clone().unwrap();
    assert_eq!(info.sequence, repeat);
    let entry = |name: &str| info.sequences.iter().find(|e| e.name == name).unwrap_or_else(|| panic!("{name}"));
    assert!(entry(&teach).teach && !entry(&teach).localized);
    assert!(!entry(&repeat).teach && entry(&repeat).localized);
    assert_eq!(entry(&repeat).frames, 10);
    assert_eq!(info.sequences.len(), 2, "the world and map folders are not sequences: {:?}", info.sequences);

    h.state_mut().send(Command::OpenSequence("no-such-sequence".into()));
    step_until(&mut h, 60, "the error", |a| a.state.errors.iter().any(|e| e.contains("no-such-sequence")));
    h.state_mut().send(Command::OpenSequence(repeat.clone()));
    step_until(&mut h, 120, "the repeat again", |a| {
        a.state.info.as_ref().is_some_and(|i| i.sequence == repeat) && a.state.records.len() == 3
    });
}
