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
