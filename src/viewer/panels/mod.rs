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

/// `pts` (sorted by x) thinned to the lowest and the highest point of each `column`-wide span of x, in x order, and
/// the first and last point: drawn as a line `column` apart per pixel, it covers the same pixels as every point
/// does, with a fraction of the segments (a 2736-bin waveform in a 400-px plot: ≤ 800 instead of 2736, each of
/// which a software renderer draws as feathered triangles every window frame). A `column` that is not a positive
/// finite number keeps every point.
pub fn decimate(pts: &[[f64; 2]], column: f64) -> Vec<[f64; 2]> {
    if !(column.is_finite() && column > 0.0) || pts.len() < 3 {
        return pts.to_vec();
    }
    let mut out = Vec::with_capacity(pts.len().min(4 * (pts.len() / 2 + 1)));
    out.push(pts[0]);
    let mut k = 1;
    while k + 1 < pts.len() {
        let cell = (pts[k][0] / column).floor();
        let (mut lo, mut hi) = (k, k);
        let mut j = k + 1;
        while j + 1 < pts.len() && (pts[j][0] / column).floor() == cell {
            if pts[j][1] < pts[lo][1] {
                lo = j;
            }
            if pts[j][1] > pts[hi][1] {
                hi = j;
            }
            j += 1;
        }
        out.push(pts[lo.min(hi)]);
        if lo != hi {
            out.push(pts[lo.max(hi)]);
        }
        k = j;
    }
    out.push(pts[pts.len() - 1]);
    out
}

#[cfg(test)]
mod tests {
    use super::decimate;

    #[test]
    fn decimation_keeps_each_columns_extremes_in_order() {
        // A 2736-bin waveform with one narrow peak, thinned to 0.5 m columns of a 0.0438 m bin spacing.
        let pts: Vec<[f64; 2]> =
            (0..2736).map(|j| [j as f64 * 0.0438, if j == 1000 { 5.0 } else { (j as f64 * 0.37).sin() }]).collect();
        let thin = decimate(&pts, 0.5);
        assert!(thin.len() < 2 * 2736 / 11 + 4, "{} points", thin.len());
        assert_eq!((thin[0], thin[thin.len() - 1]), (pts[0], pts[2735]));
        assert!(thin.contains(&pts[1000]), "the peak survives");
        assert!(thin.windows(2).all(|w| w[0][0] < w[1][0]), "x order kept");
        // Every column's range of y is what the points had there.
        for c in 1..239 {
            let of = |v: &[[f64; 2]]| {
                let ys: Vec<f64> = v.iter().filter(|p| (p[0] / 0.5).floor() == c as f64).map(|p| p[1]).collect();
                (ys.iter().copied().fold(f64::INFINITY, f64::min), ys.iter().copied().fold(f64::NEG_INFINITY, f64::max))
            };
            assert_eq!(of(&thin), of(&pts), "column {c}");
        }
        assert_eq!(decimate(&pts, 0.0), pts);
        assert_eq!(decimate(&pts, f64::NAN), pts);
    }
}
