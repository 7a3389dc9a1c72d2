//! Measured vs predicted waveform of the selected azimuth, with the skip branch's occupancy.

use super::line;
use crate::figures::panels::{MEASURED_RGB, OCCUPANCY_RGB, PREDICTED_RGB};
use crate::viewer::AppState;

pub fn ui(state: &AppState, ui: &mut egui::Ui) {
    let Some(fi) = &state.inspection else { return };
    let a = state.azimuth.min(fi.azimuths().saturating_sub(1));
    egui_plot::Plot::new("waveform")
        .height(ui.available_height().clamp(120.0, 220.0))
        .legend(egui_plot::Legend::default())
        .x_axis_label("range (m)")
        .show(ui, |p| {
            // Thinned to the plot's pixel columns as it was last drawn (zooming in brings the points back).
            let column = 1.0 / p.transform().dpos_dvalue_x() / f64::from(p.ctx().pixels_per_point());
            let pts = |v: &[f32]| -> Vec<[f64; 2]> {
                let all: Vec<[f64; 2]> =
                    fi.row(v, a).iter().enumerate().map(|(j, y)| [j as f64 * fi.resolution_m, *y as f64]).collect();
                super::decimate(&all, column)
            };
            p.line(line("measured", MEASURED_RGB, pts(&fi.measured)));
            p.line(line("predicted", PREDICTED_RGB, pts(&fi.predicted)));
            p.line(line("skip branch", OCCUPANCY_RGB, pts(&fi.occupancy)).style(egui_plot::LineStyle::dashed_loose()));
        });
}
