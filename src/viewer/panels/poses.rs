//! Trajectory (estimate, odometry, ground truth), the 6-DoF errors over time, and height / roll / pitch tracking
//! like the paper's Fig. 7; a compared output folder's track and errors beside them (dashed). Captions name the
//! lines, so no legend covers them.

use super::line;
use crate::viewer::AppState;

/// The compared run's track.
const COMPARED_RGB: [u8; 3] = [150, 60, 200];

pub fn ui(state: &AppState, ui: &mut egui::Ui) {
    let Some(info) = &state.info else { return };
    let gt: Vec<[f64; 2]> = info.gt_xy.iter().flatten().map(|(x, y)| [*x, *y]).collect();
    let odo: Vec<[f64; 2]> = info.odometry_xy.iter().map(|(x, y)| [*x, *y]).collect();
    let est: Vec<[f64; 2]> = state.estimate_xy().iter().map(|(x, y)| [*x, *y]).collect();
    let here = info.gt_xy.get(state.frame).copied().flatten();
    let compared = state.comparison.as_ref().map(|(label, records)| {
        let xy: Vec<[f64; 2]> = state.xy_of(records).iter().map(|(x, y)| [*x, *y]).collect();
        (label.clone(), xy)
    });
    let other_errs = state.compared_errors();
    ui.horizontal(|ui| {
        ui.vertical(|ui| {
            ui.horizontal_wrapped(|ui| {
                ui.set_width((ui.available_width() * 0.45).max(160.0));
                ui.small("trajectory:");
                let mut keys = vec![
                    ("ground truth", [200, 150, 0]),
                    ("odometry (dashed)", [40, 160, 40]),
                    ("estimate", [220, 60, 40]),
                    ("vertices", [120, 120, 200]),
                ];
                if let Some((label, _)) = &compared {
                    keys.push((label.as_str(), COMPARED_RGB));
                }
                for (n, c) in keys {
                    ui.colored_label(super::rgb(c), egui::RichText::new(n).small());
                }
            });
            egui_plot::Plot::new("trajectory")
                .data_aspect(1.0)
                .width((ui.available_width() * 0.45).max(160.0))
                .height(170.0)
                .show(ui, |p| {
                    p.line(line("ground truth", [200, 150, 0], gt));
                    p.line(line("odometry", [40, 160, 40], odo).style(egui_plot::LineStyle::dashed_loose()));
                    if let Some((label, xy)) = &compared {
                        p.line(line(label, COMPARED_RGB, xy.clone()));
                    }
                    p.line(line("estimate", [220, 60, 40], est));
                    let v: Vec<[f64; 2]> = info.vertices_xy.iter().map(|(x, y)| [*x, *y]).collect();
                    p.points(
                        egui_plot::Points::new("submap vertices", v).radius(2.0).color(super::rgb([120, 120, 200])),
                    );
                    if let Some((x, y)) = here {
                        p.points(
                            egui_plot::Points::new("this frame", vec![[x, y]]).radius(5.0).color(egui::Color32::RED),
                        );
                    }
                });
        });
        let errs = state.errors_by_frame();
        ui.vertical(|ui| {
            if let Some((label, other)) = &other_errs {
                let mean = |e: &[(usize, [f64; 6])], rot: bool| {
                    let b = if rot { 3 } else { 0 };
                    let n = e.len().max(1) as f64;
                    e.iter().map(|(_, v)| (v[b] * v[b] + v[b + 1] * v[b + 1] + v[b + 2] * v[b + 2]).sqrt()).sum::<f64>()
                        / n
                };
                ui.small(format!(
                    "mean error: shown {:.3} m, {:.3}° ({} frames) · dashed {label} {:.3} m, {:.3}° ({} frames)",
                    mean(&errs, false),
                    mean(&errs, true),
                    errs.len(),
                    mean(other, false),
                    mean(other, true),
                    other.len()
                ));
            }
            for (rot, title, names) in [
                (false, "translation error (m):", ["x", "y", "z"]),
                (true, "rotation error (°):", ["roll", "pitch", "yaw"]),
            ] {
                // Small plots: a coloured caption instead of a legend that would cover the lines.
                ui.horizontal(|ui| {
                    ui.small(title);
                    for (n, c) in names.iter().zip([[200, 40, 40], [40, 140, 40], [40, 80, 200]]) {
                        ui.colored_label(super::rgb(c), egui::RichText::new(*n).small());
                    }
                });
                egui_plot::Plot::new(("errors", rot)).height(58.0).show(ui, |p| {
                    let base = if rot { 3 } else { 0 };
                    for (j, (name, c)) in
                        [("x", [200, 40, 40]), ("y", [40, 140, 40]), ("z", [40, 80, 200])].iter().enumerate()
                    {
                        let names = if rot { ["roll", "pitch", "yaw"][j] } else { name };
                        let pts = errs.iter().map(|(k, e)| [*k as f64, e[base + j]]).collect();
                        p.line(line(names, *c, pts));
                        if let Some((label, other)) = &other_errs {
                            let pts = other.iter().map(|(k, e)| [*k as f64, e[base + j]]).collect();
                            p.line(
                                line(&format!("{names} ({label})"), *c, pts)
                                    .style(egui_plot::LineStyle::dashed_loose()),
                            );
                        }
                    }
                    p.vline(egui_plot::VLine::new("frame", state.frame as f64).color(egui::Color32::GRAY));
                });
            }
        });
    });
    ui.horizontal(|ui| {
        ui.small("height / roll / pitch of the lidar frame in the world (Fig. 7):");
        for (n, c) in [("ground truth", [200, 150, 0]), ("prior", [40, 160, 40]), ("estimate", [220, 60, 40])] {
            ui.colored_label(super::rgb(c), egui::RichText::new(n).small());
        }
    });
    let rows = state.tracking_rows();
    ui.horizontal(|ui| {
        let w = (ui.available_width() / 3.0 - 8.0).max(100.0);
        for (k, (name, unit)) in [("z", "m"), ("roll", "°"), ("pitch", "°")].into_iter().enumerate() {
            let scale = |v: f64| if k == 0 { v } else { v.to_degrees() };
            let pts = |f: &dyn Fn(&crate::figures::panels::TrackingRow) -> Option<[f64; 3]>| -> Vec<[f64; 2]> {
                rows.iter().filter_map(|r| f(r).map(|v| [r.frame as f64, scale(v[k])])).collect()
            };
            ui.vertical(|ui| {
                ui.small(format!("{name} ({unit})"));
                egui_plot::Plot::new(("tracking", k)).width(w).height(80.0).show(ui, |p| {
                    p.line(line("ground truth", [200, 150, 0], pts(&|r| r.truth)));
                    p.line(line("prior", [40, 160, 40], pts(&|r| r.prior)).style(egui_plot::LineStyle::dashed_loose()));
                    p.line(line("estimate", [220, 60, 40], pts(&|r| Some(r.estimate))));
                    p.vline(egui_plot::VLine::new("frame", state.frame as f64).color(egui::Color32::GRAY));
                });
            });
        }
    });
}
