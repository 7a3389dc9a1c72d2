//! Timeline: slider over scans, play/pause, step buttons, the frame's time and tracker state.

use crate::viewer::{AppState, Command};

pub fn ui(state: &AppState, ui: &mut egui::Ui, cmds: &mut Vec<Command>) {
    let Some(info) = &state.info else {
        ui.label("opening…");
        return;
    };
    let last = info.frames.saturating_sub(1);
    ui.horizontal(|ui| {
        if ui.button("« −10").on_hover_text("Shift+Left").clicked() {
            cmds.push(Command::Step(-10));
        }
        if ui.button("<").on_hover_text("Left").clicked() {
            cmds.push(Command::Step(-1));
        }
        let play = if state.playing { "pause" } else { "play" };
        if ui.button(play).on_hover_text("Space").clicked() {
            cmds.push(Command::TogglePlay);
        }
        if ui.button(">").on_hover_text("Right").clicked() {
            cmds.push(Command::Step(1));
        }
        if ui.button("+10 »").on_hover_text("Shift+Right").clicked() {
            cmds.push(Command::Step(10));
        }
        let mut k = state.frame;
        let slider = egui::Slider::new(&mut k, 0..=last).text("frame");
        if ui.add_sized([ui.available_width().min(600.0), 18.0], slider).changed() {
            cmds.push(Command::SetFrame(k));
        }
    });
    ui.horizontal(|ui| {
        let t = info.stamps_us.get(state.frame).copied().unwrap_or(0);
        let t0 = info.stamps_us.first().copied().unwrap_or(0);
        ui.label(format!(
            "{} · frame {}/{} · {} µs (+{:.2} s)",
            info.sequence,
            state.frame,
            last,
            t,
            (t - t0) as f64 * 1e-6
        ));
        ui.separator();
        match state.records.get(&state.frame) {
            Some(r) => {
                let colour = if r.status.aligned() || r.status == crate::localize::FrameStatus::Initialized {
                    egui::Color32::from_rgb(60, 170, 60)
                } else {
                    egui::Color32::from_rgb(220, 120, 30)
                };
                ui.colored_label(colour, format!("{:?} · {}", r.state, r.status.name()));
                ui.label(format!("{} evaluations, {:.1} s", r.evaluations, r.times.frame_s));
                if !r.reasons.is_empty() {
                    ui.label(r.reasons.join("; "));
                }
            }
            None => {
                ui.label(format!("not localized yet ({} of {} done)", state.records.len(), info.frames));
            }
        }
    });
}
