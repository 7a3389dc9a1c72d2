//! The viewer's panels, one file each. A panel's `ui` only draws from the app state and pushes commands.

pub mod cost;
pub mod params;
pub mod patch;
pub mod poses;
pub mod scans;
pub mod scene;
pub mod timeline;
pub mod waveform;

use egui::Color32;

pub fn rgb(c: [u8; 3]) -> Color32 {
    Color32::from_rgb(c[0], c[1], c[2])
}

/// An egui plot line from points.
pub fn line(name: &str, c: [u8; 3], pts: Vec<[f64; 2]>) -> egui_plot::Line<'static> {
    egui_plot::Line::new(name.to_string(), egui_plot::PlotPoints::from(pts)).color(rgb(c))
}
