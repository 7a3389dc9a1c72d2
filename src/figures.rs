//! Figures drawn from core data (never screen grabs), shared by `drlisa export` and the viewer.

use crate::dataset::{LidarScan, RadarPng};
use image::{GrayImage, Luma, Rgb, RgbImage};

/// The polar image as stored: one row per azimuth, one column per range bin, `max_bins` columns at most.
pub fn radar_polar(scan: &RadarPng, max_bins: usize) -> GrayImage {
    let w = scan.bins.min(max_bins);
    GrayImage::from_fn(w as u32, scan.azimuths() as u32, |x, y| Luma([scan.power_row(y as usize)[x as usize]]))
}

/// Bird's-eye Cartesian view of a polar scan in the radar frame: x forward is up, y right is right (Boreas'
/// z-down radar frame, azimuth clockwise from above), `half_extent_m` from the centre to each edge.
pub fn radar_cartesian(
    scan: &RadarPng,
    resolution_m: f64,
    range_offset_m: f64,
    half_extent_m: f64,
    px: u32,
) -> GrayImage {
    let n = scan.azimuths();
    // Rows sorted by azimuth for lookup.
    let mut order: Vec<(f64, usize)> = (0..n).map(|i| (scan.azimuth_rad(i), i)).collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let scale = 2.0 * half_extent_m / px as f64;
    GrayImage::from_fn(px, px, |c, r| {
        let x = half_extent_m - (r as f64 + 0.5) * scale;
        let y = (c as f64 + 0.5) * scale - half_extent_m;
        let range = x.hypot(y);
        let az = y.atan2(x).rem_euclid(std::f64::consts::TAU);
        let k = order.partition_point(|(a, _)| *a < az);
        let (a0, i0) = order[(k + n - 1) % n];
        let (a1, i1) = order[k % n];
        let row = if (az - a0).rem_euclid(std::f64::consts::TAU) <= (a1 - az).rem_euclid(std::f64::consts::TAU) {
            i0
        } else {
            i1
        };
        let b = (range - range_offset_m) / resolution_m;
        if b < 0.0 || b >= (scan.bins - 1) as f64 {
            return Luma([0]);
        }
        let j = b.floor() as usize;
        let t = b - j as f64;
        let p = scan.power_row(row);
        Luma([(p[j] as f64 * (1.0 - t) + p[j + 1] as f64 * t).round() as u8])
    })
}

/// Top-down view of a lidar scan in the lidar frame (x forward up, y left left), coloured by height.
pub fn lidar_bev(scan: &LidarScan, half_extent_m: f64, px: u32) -> RgbImage {
    let mut img = RgbImage::from_pixel(px, px, Rgb([12, 12, 16]));
    let scale = px as f64 / (2.0 * half_extent_m);
    for p in &scan.points {
        let r = ((half_extent_m - p.x as f64) * scale) as i64;
        let c = ((half_extent_m - p.y as f64) * scale) as i64;
        if r < 0 || c < 0 || r >= px as i64 || c >= px as i64 {
            continue;
        }
        // Height from −3 m (blue) to +6 m (yellow).
        let h = ((p.z as f64 + 3.0) / 9.0).clamp(0.0, 1.0);
        let colour = Rgb([(255.0 * h) as u8, (80.0 + 175.0 * h) as u8, (255.0 * (1.0 - h)) as u8]);
        img.put_pixel(c as u32, r as u32, colour);
    }
    img
}

/// Polar and Cartesian side by side (the paper's Fig. 2 layout), polar resampled to the Cartesian height.
pub fn radar_polar_and_cartesian(
    scan: &RadarPng,
    resolution_m: f64,
    range_offset_m: f64,
    max_range_m: f64,
) -> GrayImage {
    let px = 800u32;
    let max_bins = ((max_range_m - range_offset_m) / resolution_m).ceil() as usize;
    let polar = radar_polar(scan, max_bins);
    let polar = image::imageops::resize(&polar, 1600, px, image::imageops::FilterType::Triangle);
    let cart = radar_cartesian(scan, resolution_m, range_offset_m, max_range_m, px);
    let gap = 16;
    let mut out = GrayImage::from_pixel(polar.width() + gap + px, px, Luma([255]));
    image::imageops::replace(&mut out, &polar, 0, 0);
    image::imageops::replace(&mut out, &cart, (polar.width() + gap) as i64, 0);
    out
}

/// A `[rows][bins]` float image as grey levels, `max` mapping to white.
pub fn polar_f32(values: &[f32], bins: usize, max: f32) -> GrayImage {
    let rows = values.len() / bins.max(1);
    GrayImage::from_fn(bins as u32, rows as u32, |x, y| {
        Luma([(255.0 * (values[y as usize * bins + x as usize] / max).clamp(0.0, 1.0)).round() as u8])
    })
}

/// Raw, range-corrected and filtered polar images stacked top to bottom (each resized to `width`×`height`).
pub fn preprocessing_stages(
    raw: &GrayImage,
    corrected: &GrayImage,
    filtered: &GrayImage,
    width: u32,
    height: u32,
) -> GrayImage {
    let gap = 12;
    let mut out = GrayImage::from_pixel(width, 3 * height + 2 * gap, Luma([255]));
    for (k, img) in [raw, corrected, filtered].into_iter().enumerate() {
        let r = image::imageops::resize(img, width, height, image::imageops::FilterType::Triangle);
        image::imageops::replace(&mut out, &r, 0, (k as u32 * (height + gap)) as i64);
    }
    out
}

/// The far end of the range colormap of patches, m: the patch panel, its export and the 3-D scene's hits.
pub const PATCH_COLOUR_MAX_M: f32 = 120.0;

/// Colormaps with explicit ranges, shared by the viewer and the exports so both show the same colours.
pub mod colormap {
    /// Perceptually ordered dark→bright ("inferno"-like) for intensities: `t` in [0, 1].
    pub fn intensity(t: f32) -> [u8; 3] {
        const STOPS: [[f32; 3]; 6] = [
            [0.0, 0.0, 4.0],
            [40.0, 11.0, 84.0],
            [120.0, 28.0, 109.0],
            [203.0, 71.0, 79.0],
            [248.0, 149.0, 64.0],
            [252.0, 255.0, 164.0],
        ];
        ramp(&STOPS, t)
    }

    /// Blue–white–red for signed differences: `t` in [−1, 1].
    pub fn diverging(t: f32) -> [u8; 3] {
        const STOPS: [[f32; 3]; 5] =
            [[5.0, 48.0, 97.0], [103.0, 169.0, 207.0], [247.0, 247.0, 247.0], [239.0, 138.0, 98.0], [103.0, 0.0, 31.0]];
        ramp(&STOPS, 0.5 * (t + 1.0))
    }

    /// Near = yellow, far = dark blue, for range patches: `t` in [0, 1]; misses are drawn black by the caller.
    pub fn range(t: f32) -> [u8; 3] {
        const STOPS: [[f32; 3]; 5] =
            [[253.0, 231.0, 37.0], [94.0, 201.0, 98.0], [33.0, 145.0, 140.0], [59.0, 82.0, 139.0], [68.0, 1.0, 84.0]];
        ramp(&STOPS, t)
    }

    fn ramp<const N: usize>(stops: &[[f32; 3]; N], t: f32) -> [u8; 3] {
        let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
        let x = t * (N - 1) as f32;
        let i = (x.floor() as usize).min(N - 2);
        let f = x - i as f32;
        std::array::from_fn(|c| (stops[i][c] * (1.0 - f) + stops[i + 1][c] * f).round() as u8)
    }
}

/// `[rows][cols]` values through a colormap with the explicit range `[lo, hi]`.
pub fn colorize(values: &[f32], cols: usize, lo: f32, hi: f32, map: fn(f32) -> [u8; 3]) -> RgbImage {
    let rows = values.len() / cols.max(1);
    let span = (hi - lo).max(1e-12);
    RgbImage::from_fn(cols as u32, rows as u32, |x, y| Rgb(map((values[y as usize * cols + x as usize] - lo) / span)))
}

/// Signed values through the diverging map with the symmetric range `±limit`.
pub fn colorize_signed(values: &[f32], cols: usize, limit: f32) -> RgbImage {
    let l = limit.max(1e-12);
    RgbImage::from_fn(cols as u32, (values.len() / cols.max(1)) as u32, |x, y| {
        Rgb(colormap::diverging(values[y as usize * cols + x as usize] / l))
    })
}

/// A range patch (m, 0 = no hit) in the range colormap over `[0, max_range]`, misses black, with a red border.
pub fn range_patch(ranges: &[f32], size: usize, max_range: f32, scale: u32) -> RgbImage {
    let s = scale.max(1);
    let n = size as u32 * s;
    let border = (s / 2).max(2);
    RgbImage::from_fn(n + 2 * border, n + 2 * border, |x, y| {
        if x < border || y < border || x >= n + border || y >= n + border {
            return Rgb([220, 20, 20]);
        }
        let (c, r) = (((x - border) / s) as usize, ((y - border) / s) as usize);
        let v = ranges[r * size + c];
        if v <= 0.0 { Rgb([0, 0, 0]) } else { Rgb(colormap::range(v / max_range)) }
    })
}

/// Bird's-eye Cartesian resampling of `[azimuth][bin]` values (bin j at range j·res), x forward up, y right
/// right; nearest azimuth, linear in range; outside the data 0.
pub fn polar_to_cartesian(
    values: &[f32],
    azimuths_rad: &[f64],
    bins: usize,
    res: f64,
    half_extent_m: f64,
    px: usize,
) -> Vec<f32> {
    let n = azimuths_rad.len();
    let mut order: Vec<(f64, usize)> =
        azimuths_rad.iter().map(|a| a.rem_euclid(std::f64::consts::TAU)).zip(0..n).collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let scale = 2.0 * half_extent_m / px as f64;
    let mut out = vec![0f32; px * px];
    if n == 0 {
        return out;
    }
    for r in 0..px {
        for c in 0..px {
            let x = half_extent_m - (r as f64 + 0.5) * scale;
            let y = (c as f64 + 0.5) * scale - half_extent_m;
            let b = x.hypot(y) / res;
            if b >= (bins - 1) as f64 {
                continue;
            }
            let az = y.atan2(x).rem_euclid(std::f64::consts::TAU);
            let k = order.partition_point(|(a, _)| *a < az);
            let (a0, i0) = order[(k + n - 1) % n];
            let (a1, i1) = order[k % n];
            let tau = std::f64::consts::TAU;
            let row = if (az - a0).rem_euclid(tau) <= (a1 - az).rem_euclid(tau) { i0 } else { i1 };
            let j = b.floor() as usize;
            let t = (b - j as f64) as f32;
            out[r * px + c] = values[row * bins + j] * (1.0 - t) + values[row * bins + j + 1] * t;
        }
    }
    out
}

/// One line of a plot.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub rgb: [u8; 3],
    pub points: Vec<(f64, f64)>,
    /// Dashed (markers for priors, ground truth …).
    pub dashed: bool,
}

/// A raster drawn under a plot's lines, filling `x` × `y` (plot units, outer edges of the cells); row 0 of the
/// image is the top (largest y).
#[derive(Clone, Debug)]
pub struct Heatmap {
    pub image: RgbImage,
    pub x: (f64, f64),
    pub y: (f64, f64),
    /// The value range the colours span, for the caption.
    pub range: (f64, f64),
}

/// A line plot: title, axis labels, series, optional vertical markers `(x, name, rgb)`, an optional heatmap
/// underneath and point markers `(x, y, name, rgb)` on top.
#[derive(Clone, Debug, Default)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub markers: Vec<(f64, String, [u8; 3])>,
    pub heatmap: Option<Heatmap>,
    pub points: Vec<(f64, f64, String, [u8; 3])>,
}

impl LinePlot {
    fn bounds(&self) -> (f64, f64, f64, f64) {
        if let Some(h) = &self.heatmap {
            return (h.x.0, h.x.1, h.y.0, h.y.1);
        }
        let pts = self.series.iter().flat_map(|s| s.points.iter()).filter(|p| p.0.is_finite() && p.1.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        for (x, _, _) in &self.markers {
            (x0, x1) = (x0.min(*x), x1.max(*x));
        }
        if x0 > x1 {
            return (0.0, 1.0, 0.0, 1.0);
        }
        let pad = |a: f64, b: f64| if b - a < 1e-12 { (a - 0.5, b + 0.5) } else { (a, b) };
        let (x0, x1) = pad(x0, x1);
        let (y0, y1) = pad(y0, y1);
        let m = 0.05 * (y1 - y0);
        (x0, x1, y0 - m, y1 + m)
    }

    /// The plot as an SVG document of `w`×`h` px.
    pub fn to_svg(&self, w: u32, h: u32) -> String {
        use std::fmt::Write as _;
        let (x0, x1, y0, y1) = self.bounds();
        let (l, r, t, b) = (70.0, 20.0, 36.0, 50.0);
        let (pw, ph) = (w as f64 - l - r, h as f64 - t - b);
        let sx = |x: f64| l + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| t + (1.0 - (y - y0) / (y1 - y0)) * ph;
        let esc = |s: &str| s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;");
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
             font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
        );
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">{}</text>",
            w / 2,
            esc(&self.title)
        );
        if let Some(hm) = &self.heatmap {
            let mut png = Vec::new();
            if hm.image.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).is_ok() {
                let _ = writeln!(
                    s,
                    "<image x=\"{l}\" y=\"{t}\" width=\"{pw}\" height=\"{ph}\" preserveAspectRatio=\"none\" \
                     style=\"image-rendering:pixelated\" href=\"data:image/png;base64,{}\"/>",
                    base64(&png)
                );
            }
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" font-size=\"11\">colour: {} … {}</text>",
                l + pw,
                t - 4.0,
                tick(hm.range.0),
                tick(hm.range.1)
            );
        }
        let _ = writeln!(s, "<rect x=\"{l}\" y=\"{t}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#444\"/>");
        for k in 0..=4 {
            let (xv, yv) = (x0 + (x1 - x0) * k as f64 / 4.0, y0 + (y1 - y0) * k as f64 / 4.0);
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                sx(xv),
                t + ph + 16.0,
                tick(xv)
            );
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                l - 6.0,
                sy(yv) + 4.0,
                tick(yv)
            );
        }
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            l + pw / 2.0,
            h - 12,
            esc(&self.x_label)
        );
        let _ = writeln!(
            s,
            "<text x=\"16\" y=\"{:.1}\" text-anchor=\"middle\" transform=\"rotate(-90 16 {:.1})\">{}</text>",
            t + ph / 2.0,
            t + ph / 2.0,
            esc(&self.y_label)
        );
        for (x, name, c) in &self.markers {
            let _ = writeln!(
                s,
                "<line x1=\"{0:.1}\" y1=\"{t}\" x2=\"{0:.1}\" y2=\"{1:.1}\" stroke=\"rgb({2},{3},{4})\" stroke-dasharray=\"5,4\"><title>{5}</title></line>",
                sx(*x),
                t + ph,
                c[0],
                c[1],
                c[2],
                esc(name)
            );
        }
        for (k, ser) in self.series.iter().enumerate() {
            let pts: Vec<String> = ser
                .points
                .iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .map(|&(x, y)| format!("{:.2},{:.2}", sx(x), sy(y)))
                .collect();
            let c = ser.rgb;
            let dash = if ser.dashed { " stroke-dasharray=\"6,4\"" } else { "" };
            let _ = writeln!(
                s,
                "<polyline fill=\"none\" stroke=\"rgb({},{},{})\" stroke-width=\"1.5\"{dash} points=\"{}\"/>",
                c[0],
                c[1],
                c[2],
                pts.join(" ")
            );
            let ly = t + 14.0 + 16.0 * k as f64;
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{ly:.1}\" fill=\"rgb({},{},{})\">{}</text>",
                l + 8.0,
                c[0],
                c[1],
                c[2],
                esc(&ser.name)
            );
        }
        for (k, (x, y, name, c)) in self.points.iter().enumerate() {
            let _ = writeln!(
                s,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"5\" fill=\"none\" stroke=\"rgb({},{},{})\" stroke-width=\"2\"><title>{}</title></circle>",
                sx(*x),
                sy(*y),
                c[0],
                c[1],
                c[2],
                esc(name)
            );
            let ly = t + 14.0 + 16.0 * (self.series.len() + k) as f64;
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{ly:.1}\" fill=\"rgb({},{},{})\">o {}</text>",
                l + 8.0,
                c[0],
                c[1],
                c[2],
                esc(name)
            );
        }
        s.push_str("</svg>\n");
        s
    }

    /// The plot rasterized to a PNG-ready image, laid out as the SVG: title, ticks, axis labels and legend included.
    pub fn to_image(&self, w: u32, h: u32) -> RgbImage {
        let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
        let (x0, x1, y0, y1) = self.bounds();
        let (l, r, t, b) = (70.0, 20.0, 36.0, 50.0);
        let (pw, ph) = ((w as f64 - l - r).max(1.0), (h as f64 - t - b).max(1.0));
        let sx = |x: f64| l + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| t + (1.0 - (y - y0) / (y1 - y0)) * ph;
        const INK: [u8; 3] = [0, 0, 0];
        text::draw(&mut img, w as f64 / 2.0, 22.0, &self.title, 15.0, INK, 0.5, false);
        if let Some(hm) = &self.heatmap {
            let (iw, ih) = hm.image.dimensions();
            for py in t as u32..(t + ph) as u32 {
                for px in l as u32..(l + pw) as u32 {
                    let u = (((px as f64 - l) / pw) * iw as f64) as u32;
                    let v = (((py as f64 - t) / ph) * ih as f64) as u32;
                    if px < w && py < h {
                        img.put_pixel(px, py, *hm.image.get_pixel(u.min(iw - 1), v.min(ih - 1)));
                    }
                }
            }
            let range = format!("colour: {} … {}", tick(hm.range.0), tick(hm.range.1));
            text::draw(&mut img, l + pw, t - 4.0, &range, 11.0, INK, 1.0, false);
        }
        let frame = [(l, t, l + pw, t), (l + pw, t, l + pw, t + ph), (l + pw, t + ph, l, t + ph), (l, t + ph, l, t)];
        for (a, b2, c, d) in frame {
            draw_line(&mut img, (a, b2), (c, d), [68, 68, 68], false);
        }
        for k in 0..=4 {
            let (xv, yv) = (x0 + (x1 - x0) * k as f64 / 4.0, y0 + (y1 - y0) * k as f64 / 4.0);
            text::draw(&mut img, sx(xv), t + ph + 16.0, &tick(xv), 12.0, INK, 0.5, false);
            text::draw(&mut img, l - 6.0, sy(yv) + 4.0, &tick(yv), 12.0, INK, 1.0, false);
        }
        text::draw(&mut img, l + pw / 2.0, h as f64 - 12.0, &self.x_label, 12.0, INK, 0.5, false);
        text::draw(&mut img, 16.0, t + ph / 2.0, &self.y_label, 12.0, INK, 0.5, true);
        for (x, _, c) in &self.markers {
            draw_line(&mut img, (sx(*x), t), (sx(*x), t + ph), *c, true);
        }
        for (k, ser) in self.series.iter().enumerate() {
            for w2 in ser.points.windows(2) {
                let (p, q) = (w2[0], w2[1]);
                if [p.0, p.1, q.0, q.1].iter().all(|v| v.is_finite()) {
                    draw_line(&mut img, (sx(p.0), sy(p.1)), (sx(q.0), sy(q.1)), ser.rgb, ser.dashed);
                }
            }
            text::draw(&mut img, l + 8.0, t + 14.0 + 16.0 * k as f64, &ser.name, 12.0, ser.rgb, 0.0, false);
        }
        for (k, (x, y, name, c)) in self.points.iter().enumerate() {
            let (cx, cy) = (sx(*x), sy(*y));
            for d in [-1.0, 0.0, 1.0] {
                draw_line(&mut img, (cx - 6.0, cy + d), (cx + 6.0, cy + d), *c, false);
                draw_line(&mut img, (cx + d, cy - 6.0), (cx + d, cy + 6.0), *c, false);
            }
            let ly = t + 14.0 + 16.0 * (self.series.len() + k) as f64;
            text::draw(&mut img, l + 8.0, ly, &format!("o {name}"), 12.0, *c, 0.0, false);
        }
        img
    }
}

/// Text for the PNG figures: the Ubuntu Light font egui ships, rasterized with ab_glyph.
mod text {
    use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
    use image::RgbImage;
    use std::sync::OnceLock;

    fn font() -> &'static FontRef<'static> {
        static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
        FONT.get_or_init(|| FontRef::try_from_slice(epaint_default_fonts::UBUNTU_LIGHT).expect("a valid embedded font"))
    }

    /// Draws `s` at `px` pixels with its baseline at `y`, `align` of its width left of `x` (0 start, 0.5 middle,
    /// 1 end, as SVG's text-anchor); `vertical` turns it 90° anticlockwise about (x, y), reading upwards.
    #[allow(clippy::too_many_arguments)]
    pub fn draw(img: &mut RgbImage, x: f64, y: f64, s: &str, px: f32, rgb: [u8; 3], align: f64, vertical: bool) {
        let font = font().as_scaled(PxScale::from(px * 1.2));
        let mut glyphs = Vec::new();
        let mut pen = 0.0f32;
        let mut last = None;
        for c in s.chars() {
            let id = font.glyph_id(c);
            if let Some(prev) = last {
                pen += font.kern(prev, id);
            }
            glyphs.push(id.with_scale_and_position(font.scale(), ab_glyph::point(pen, 0.0)));
            pen += font.h_advance(id);
            last = Some(id);
        }
        let start = -(pen as f64) * align;
        let (w, h) = (img.width() as i64, img.height() as i64);
        for g in glyphs {
            let Some(outline) = font.outline_glyph(g) else { continue };
            let bb = outline.px_bounds();
            outline.draw(|gx, gy, coverage| {
                // Glyph pixel relative to the text's origin on its baseline.
                let (u, v) = (start + bb.min.x as f64 + gx as f64, bb.min.y as f64 + gy as f64);
                let (qx, qy) = if vertical { (x + v, y - u) } else { (x + u, y + v) };
                let (qx, qy) = (qx.round() as i64, qy.round() as i64);
                if coverage > 0.0 && (0..w).contains(&qx) && (0..h).contains(&qy) {
                    let p = img.get_pixel_mut(qx as u32, qy as u32);
                    let a = coverage.min(1.0);
                    for (c, ink) in p.0.iter_mut().zip(rgb) {
                        *c = (*c as f32 * (1.0 - a) + ink as f32 * a).round() as u8;
                    }
                }
            });
        }
    }
}

fn tick(v: f64) -> String {
    let a = v.abs();
    if v != 0.0 && !(1e-2..1e5).contains(&a) {
        return format!("{v:.2e}");
    }
    // Five significant digits at most, so that the y ticks leave room for the axis label.
    let decimals = if a >= 1000.0 {
        0
    } else if a >= 100.0 {
        1
    } else if a >= 10.0 {
        2
    } else {
        3
    };
    format!("{v:.decimals$}")
}

/// A 1-px line by uniform sampling (dashed: 6 on, 4 off).
fn draw_line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), rgb: [u8; 3], dashed: bool) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 100_000);
    for k in 0..=n {
        if dashed && k % 10 >= 6 {
            continue;
        }
        let f = k as f64 / n as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, Rgb(rgb));
        }
    }
}

/// Writes a plot as PNG or SVG by the file's extension.
pub fn save_plot(plot: &LinePlot, path: &std::path::Path, w: u32, h: u32) -> std::io::Result<()> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("svg") => std::fs::write(path, plot.to_svg(w, h)),
        _ => plot.to_image(w, h).save(path).map_err(std::io::Error::other),
    }
}

/// Panels built from a frame inspection, shared by the viewer's export and `drlisa export`.
pub mod panels {
    use super::{Heatmap, LinePlot, Series, colorize, colorize_signed, colormap, polar_to_cartesian};
    use crate::localize::inspect::FrameInspection;
    use crate::localize::slices::{AXIS_NAMES, Slice1d, Slice2d, how_computed};

    /// One localized frame's height and attitude in the world (z-up lidar frame): `[z (m), roll, pitch (rad)]`.
    #[derive(Clone, Debug, PartialEq)]
    pub struct TrackingRow {
        pub frame: usize,
        pub estimate: [f64; 3],
        /// Known in the viewer; not kept in the pyboreas result file `drlisa export` reads.
        pub prior: Option<[f64; 3]>,
        pub truth: Option<[f64; 3]>,
    }
    use image::{Rgb, RgbImage};

    pub const MEASURED_RGB: [u8; 3] = [30, 110, 200];
    pub const PREDICTED_RGB: [u8; 3] = [220, 60, 40];
    pub const OCCUPANCY_RGB: [u8; 3] = [120, 120, 120];

    /// The measured, predicted and difference images of a frame (`[azimuth][bin]`, or Cartesian `px`×`px`),
    /// with the shared range `[0, vmax]` (difference: ±vmax).
    pub fn scan_images(fi: &FrameInspection, vmax: f32, cartesian: Option<usize>) -> [RgbImage; 3] {
        let diff: Vec<f32> = fi.measured.iter().zip(&fi.predicted).map(|(m, p)| m - p).collect();
        let (m, p, d, cols) = match cartesian {
            Some(px) => {
                let c = |v: &[f32]| {
                    polar_to_cartesian(
                        v,
                        &fi.azimuths_rad,
                        fi.n_r,
                        fi.resolution_m,
                        fi.n_r as f64 * fi.resolution_m,
                        px,
                    )
                };
                (c(&fi.measured), c(&fi.predicted), c(&diff), px)
            }
            None => (fi.measured.clone(), fi.predicted.clone(), diff, fi.n_r),
        };
        [
            colorize(&m, cols, 0.0, vmax, colormap::intensity),
            colorize(&p, cols, 0.0, vmax, colormap::intensity),
            colorize_signed(&d, cols, vmax),
        ]
    }

    /// The three scan images side by side at `w`×`h` overall, with a dashed red line at the selected azimuth on
    /// the predicted one (polar layout).
    pub fn scan_triptych(fi: &FrameInspection, vmax: f32, azimuth: usize, w: u32, h: u32) -> RgbImage {
        let imgs = scan_images(fi, vmax, None);
        let gap = 8;
        let each = (w.saturating_sub(2 * gap) / 3).max(1);
        let mut out = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
        for (k, img) in imgs.iter().enumerate() {
            let mut r = image::imageops::resize(img, each, h, image::imageops::FilterType::Triangle);
            if k == 1 && fi.azimuths() > 0 {
                let y = ((azimuth as f64 + 0.5) / fi.azimuths() as f64 * h as f64) as u32;
                for x in (0..each).filter(|x| x % 10 < 6) {
                    r.put_pixel(x, y.min(h - 1), Rgb([255, 0, 0]));
                }
            }
            image::imageops::replace(&mut out, &r, (k as u32 * (each + gap)) as i64, 0);
        }
        out
    }

    /// The shared colour range a scan suggests: the 99.5th percentile of measured and predicted values above 0.
    pub fn auto_range(fi: &FrameInspection) -> f32 {
        let mut v: Vec<f32> = fi.measured.iter().chain(&fi.predicted).copied().filter(|x| *x > 0.0).collect();
        if v.is_empty() {
            return 1.0;
        }
        let k = ((v.len() - 1) as f64 * 0.995) as usize;
        let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
        x.max(1e-3)
    }

    /// Measured vs predicted waveform and the skip branch's input of one azimuth over range.
    pub fn waveform_plot(fi: &FrameInspection, azimuth: usize) -> LinePlot {
        let a = azimuth.min(fi.azimuths().saturating_sub(1));
        let line = |v: &[f32], name: &str, rgb, dashed| Series {
            name: name.into(),
            rgb,
            points: fi.row(v, a).iter().enumerate().map(|(j, &y)| (j as f64 * fi.resolution_m, y as f64)).collect(),
            dashed,
        };
        LinePlot {
            title: format!("frame {} azimuth {a} ({:.1}°)", fi.frame, fi.azimuths_rad[a].to_degrees()),
            x_label: "range (m)".into(),
            y_label: "normalized intensity".into(),
            series: vec![
                line(&fi.measured, "measured", MEASURED_RGB, false),
                line(&fi.predicted, "predicted", PREDICTED_RGB, false),
                line(&fi.occupancy, "skip branch (occupancy or beam gain)", OCCUPANCY_RGB, true),
            ],
            ..Default::default()
        }
    }

    /// One 1-D cost slice with markers at the centre (0), the prior and the ground truth offsets when known.
    /// A frame's pose error: frame, `[x, y, z (m), roll, pitch, yaw (°)]`.
    pub type FrameError = (usize, [f64; 6]);

    /// " (warped)" and the like, or nothing.
    fn paren(how: &str) -> String {
        if how.is_empty() { String::new() } else { format!(" ({how})") }
    }

    pub fn cost_plot(s: &Slice1d, prior: Option<f64>, truth: Option<f64>) -> LinePlot {
        let angular = s.axis >= 3;
        let unit = |v: f64| if angular { v.to_degrees() } else { v };
        let mut markers = vec![(0.0, "centre".to_string(), [0, 0, 0])];
        if let Some(p) = prior {
            markers.push((unit(p), "prior".into(), [40, 160, 40]));
        }
        if let Some(t) = truth {
            markers.push((unit(t), "ground truth".into(), [200, 150, 0]));
        }
        let pts = |f: &dyn Fn(usize) -> f64| s.offsets.iter().enumerate().map(|(k, &o)| (unit(o), f(k))).collect();
        LinePlot {
            title: format!("cost along {}{}", AXIS_NAMES[s.axis], paren(&how_computed(s.warped, s.azimuth_stride))),
            x_label: if angular { "offset (°)".into() } else { "offset (m)".into() },
            y_label: "J".into(),
            series: vec![
                Series { name: "J radar".into(), rgb: PREDICTED_RGB, points: pts(&|k| s.radar[k]), dashed: false },
                Series {
                    name: "J radar + prior".into(),
                    rgb: MEASURED_RGB,
                    points: pts(&|k| s.radar[k] + s.prior[k]),
                    dashed: true,
                },
            ],
            markers,
            ..Default::default()
        }
    }

    /// A 2-D slice of J_radar as a heatmap (low cost dark) with the centre, the prior and the ground truth
    /// marked; offsets in m and ° (angles), first axis across.
    pub fn slice_2d_plot(s: &Slice2d, prior: Option<(f64, f64)>, truth: Option<(f64, f64)>) -> LinePlot {
        let (a, b) = s.axes;
        let unit = |axis: usize, v: f64| if axis >= 3 { v.to_degrees() } else { v };
        let (na, nb) = (s.offsets_a.len(), s.offsets_b.len());
        let values: Vec<f32> = (0..nb)
            .rev()
            .flat_map(|j| (0..na).map(move |i| (i, j)))
            .map(|(i, j)| s.radar.get(i).and_then(|r| r.get(j)).copied().unwrap_or(f64::NAN) as f32)
            .collect();
        let finite = values.iter().copied().filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let (lo, hi) = if lo <= hi { (lo, hi.max(lo + 1e-6)) } else { (0.0, 1.0) };
        let image = colorize(&values, na.max(1), lo, hi, colormap::intensity);
        let edges = |offs: &[f64], axis: usize| {
            let (e0, e1) = crate::localize::slices::cell_edges(offs);
            (unit(axis, e0), unit(axis, e1))
        };
        let mut points = vec![(0.0, 0.0, "centre".to_string(), [255, 255, 255])];
        if let Some((pa, pb)) = prior {
            points.push((unit(a, pa), unit(b, pb), "prior".into(), [40, 200, 40]));
        }
        if let Some((ta, tb)) = truth {
            points.push((unit(a, ta), unit(b, tb), "ground truth".into(), [255, 190, 0]));
        }
        let label = |axis: usize| format!("{} offset ({})", AXIS_NAMES[axis], if axis >= 3 { "°" } else { "m" });
        LinePlot {
            title: format!(
                "J radar over {}–{}{}",
                AXIS_NAMES[a],
                AXIS_NAMES[b],
                paren(&how_computed(s.warped, s.azimuth_stride))
            ),
            x_label: label(a),
            y_label: label(b),
            heatmap: Some(Heatmap {
                image,
                x: edges(&s.offsets_a, a),
                y: edges(&s.offsets_b, b),
                range: (lo as f64, hi as f64),
            }),
            points,
            ..Default::default()
        }
    }

    /// One of height (m), roll or pitch (°) over the frames, like the paper's Fig. 7: `rows` are
    /// `(frame, estimate, prior, ground truth)`, each `[z (m), roll, pitch (rad)]`; `which` picks 0, 1 or 2.
    pub fn tracking_plot(rows: &[TrackingRow], which: usize) -> LinePlot {
        let which = which.min(2);
        let unit = |v: f64| if which == 0 { v } else { v.to_degrees() };
        let pts = |f: &dyn Fn(&TrackingRow) -> Option<[f64; 3]>| {
            rows.iter().filter_map(|r| f(r).map(|v| (r.frame as f64, unit(v[which])))).collect()
        };
        let name = ["height", "roll", "pitch"][which];
        LinePlot {
            title: format!("{name} tracking"),
            x_label: "frame".into(),
            y_label: if which == 0 { "z (m)".into() } else { format!("{name} (°)") },
            series: vec![
                Series { name: "ground truth".into(), rgb: [200, 150, 0], points: pts(&|r| r.truth), dashed: false },
                Series { name: "prior".into(), rgb: [40, 160, 40], points: pts(&|r| r.prior), dashed: true },
                Series {
                    name: "estimate".into(),
                    rgb: PREDICTED_RGB,
                    points: pts(&|r| Some(r.estimate)),
                    dashed: false,
                },
            ],
            ..Default::default()
        }
    }

    /// Trajectories in the map's world plane: ground truth, odometry, estimates.
    /// Map coordinates are UTM-sized (millions of metres), so the axes are relative to the first point drawn:
    /// ticks then read in metres of the drive.
    pub fn trajectory_plot(gt: &[(f64, f64)], odometry: &[(f64, f64)], estimate: &[(f64, f64)]) -> LinePlot {
        let (x0, y0) = gt.first().or(estimate.first()).or(odometry.first()).copied().unwrap_or_default();
        let shift = |p: &[(f64, f64)]| p.iter().map(|(x, y)| (x - x0, y - y0)).collect::<Vec<_>>();
        LinePlot {
            title: "trajectory".into(),
            x_label: format!("east (m) from {x0:.1}"),
            y_label: format!("north (m) from {y0:.1}"),
            series: vec![
                Series { name: "ground truth".into(), rgb: [200, 150, 0], points: shift(gt), dashed: false },
                Series { name: "odometry".into(), rgb: [40, 160, 40], points: shift(odometry), dashed: true },
                Series { name: "estimate".into(), rgb: PREDICTED_RGB, points: shift(estimate), dashed: false },
            ],
            ..Default::default()
        }
    }

    /// Per-frame errors of one DoF group (translation m or rotation °), and dashed those of a compared run
    /// (its name, its errors).
    pub fn error_plot(
        frames: &[(usize, [f64; 6])],
        compared: Option<(&str, &[FrameError])>,
        rotation: bool,
    ) -> LinePlot {
        let base = if rotation { 3 } else { 0 };
        let colours = [[200, 40, 40], [40, 140, 40], [40, 80, 200]];
        let series = |frames: &[(usize, [f64; 6])], suffix: &str, dashed: bool| {
            (0..3)
                .map(|j| Series {
                    name: format!("{}{suffix}", AXIS_NAMES[base + j]),
                    rgb: colours[j],
                    points: frames.iter().map(|(k, e)| (*k as f64, e[base + j])).collect(),
                    dashed,
                })
                .collect::<Vec<_>>()
        };
        let mut all = series(frames, "", false);
        if let Some((name, other)) = compared {
            all.extend(series(other, &format!(" ({name})"), true));
        }
        LinePlot {
            title: if rotation { "rotation error".into() } else { "translation error".into() },
            x_label: "frame".into(),
            y_label: if rotation { "°".into() } else { "m".into() },
            series: all,
            ..Default::default()
        }
    }
}

/// Minimal base64 (for PNG images embedded in SVG exports of raster panels).
pub fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// Saves a raster figure as PNG, or as SVG with the PNG embedded, by the file's extension.
pub fn save_raster(img: &RgbImage, path: &std::path::Path) -> std::io::Result<()> {
    let svg = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    if !svg {
        return img.save(path).map_err(std::io::Error::other);
    }
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).map_err(std::io::Error::other)?;
    let (w, h) = img.dimensions();
    std::fs::write(
        path,
        format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\"><image width=\"{w}\" height=\"{h}\" \
             href=\"data:image/png;base64,{}\"/></svg>\n",
            base64(&png)
        ),
    )
}

/// Several plots tiled `cols` wide into one `w`×`h` PNG or SVG (by the file's extension).
pub fn save_plot_grid(plots: &[LinePlot], cols: usize, path: &std::path::Path, w: u32, h: u32) -> std::io::Result<()> {
    let cols = cols.clamp(1, plots.len().max(1));
    let rows = plots.len().div_ceil(cols).max(1);
    let (cw, ch) = (w / cols as u32, h / rows as u32);
    let svg = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    if svg {
        let mut s = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\">\n");
        for (k, p) in plots.iter().enumerate() {
            let (x, y) = ((k % cols) as u32 * cw, (k / cols) as u32 * ch);
            let inner = p.to_svg(cw, ch).replacen("<svg ", &format!("<svg x=\"{x}\" y=\"{y}\" "), 1);
            s.push_str(&inner);
        }
        s.push_str("</svg>\n");
        return std::fs::write(path, s);
    }
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    for (k, p) in plots.iter().enumerate() {
        let tile = p.to_image(cw, ch);
        image::imageops::replace(&mut img, &tile, ((k % cols) as u32 * cw) as i64, ((k / cols) as u32 * ch) as i64);
    }
    img.save(path).map_err(std::io::Error::other)
}

#[cfg(test)]
mod tests {
    #[test]
    fn png_plots_carry_their_text() {
        use super::{LinePlot, Series};
        let plot = |title: &str, label: &str| LinePlot {
            title: title.into(),
            x_label: label.into(),
            series: vec![Series { name: String::new(), rgb: [200, 0, 0], dashed: false, points: vec![(0.0, 0.0)] }],
            ..Default::default()
        };
        // Dark pixels in a band of the image: the title's (above the frame) or the x label's (below the ticks).
        let ink = |img: &image::RgbImage, rows: std::ops::Range<u32>| {
            rows.flat_map(|y| (0..img.width()).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0[0] < 128)
                .count()
        };
        let bare = plot("", "").to_image(400, 300);
        let labelled = plot("cost along x", "offset (m)").to_image(400, 300);
        assert_eq!(ink(&bare, 0..30), 0);
        assert!(ink(&labelled, 0..30) > 40, "title: {}", ink(&labelled, 0..30));
        assert_eq!(ink(&bare, 275..300), 0);
        assert!(ink(&labelled, 275..300) > 30, "x label: {}", ink(&labelled, 275..300));
        // The y tick labels are there either way, left of the frame (x = 70).
        let left = (36..250).flat_map(|y| (0..60).map(move |x| (x, y)));
        assert!(left.filter(|&(x, y)| bare.get_pixel(x, y).0[0] < 128).count() > 20);
    }

    #[test]
    fn base64_by_hand() {
        assert_eq!(super::base64(b"Man"), "TWFu");
        assert_eq!(super::base64(b"Ma"), "TWE=");
        assert_eq!(super::base64(b"M"), "TQ==");
    }
}
