//! `drlisa export`: a figure from core data, headless, as PNG or SVG.

use super::Bar;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Figure {
    /// The radar scan in polar and Cartesian form, side by side.
    Polar,
    /// Measured | predicted | difference at ground truth (needs --map), colour range from the scan.
    Scans,
    Patch,
    /// 1-D cost slices at ground truth (needs --map); 2-D slices x–y, yaw–x, pitch–z with --pairs.
    Cost,
    Trajectory,
    /// Per-frame errors of the estimates in --pred against ground truth (needs --map).
    Errors,
    /// Height, roll and pitch of the estimates in --pred and of ground truth (Fig. 7; needs --map).
    Tracking,
    Waveform,
    /// Bird's-eye view of the lidar scan nearest the radar frame.
    Lidar,
    /// The radar scan raw, range/Doppler-corrected and filtered, stacked (0–120 m).
    Filtered,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Sequence folder.
    #[arg(long)]
    seq: PathBuf,
    /// Radar frame index.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Which figure.
    #[arg(long, value_enum)]
    figure: Figure,
    /// Output file; the extension picks PNG or SVG.
    #[arg(long, value_name = "FILE.png|.svg")]
    out: PathBuf,
    /// Teach map (patch, waveform, cost; trajectory with --pred).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Forward model for patch, waveform and cost [default: the shipped model].
    #[arg(long)]
    model: Option<PathBuf>,
    /// Azimuth index for patch and waveform.
    #[arg(long, default_value_t = 100)]
    azimuth: usize,
    /// Use every n-th azimuth in the cost slices.
    #[arg(long, default_value_t = drlisa::localize::slices::FIGURE_AZIMUTH_STRIDE)]
    azimuth_stride: usize,
    /// Localization output folder whose <sequence>.txt adds the estimates to the trajectory figure.
    #[arg(long)]
    pred: Option<PathBuf>,
    /// Figure size in pixels, WxH.
    #[arg(long, default_value = "1600x600")]
    size: String,
    /// 2-D cost slices to add to the cost figure, as DoF pairs (x, y, z, roll, pitch, yaw), e.g. x-y,yaw-x,pitch-z.
    #[arg(long, value_delimiter = ',')]
    pairs: Vec<String>,
}

pub fn run(args: &ExportArgs) -> Result<()> {
    let seq = drlisa::Sequence::open(&args.seq)?;
    let ext = args.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("png" | "svg")) {
        bail!("{}: the extension must be .png or .svg", args.out.display());
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let (w, h) = args
        .size
        .split_once('x')
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .filter(|(a, b)| (64..=8192).contains(a) && (64..=8192).contains(b))
        .with_context(|| format!("--size {:?}: expected WxH between 64 and 8192", args.size))?;
    let frame = seq.radar.get(args.frame).with_context(|| {
        format!("{}: no radar frame {} (the sequence has {})", seq.root.display(), args.frame, seq.radar.len())
    })?;
    let img: image::DynamicImage = match args.figure {
        Figure::Polar => {
            let scan = drlisa::dataset::RadarPng::read(&frame.path)?;
            let res = drlisa::dataset::radar_png::resolution_for_stamp(frame.timestamp_us);
            drlisa::figures::radar_polar_and_cartesian(&scan, res, seq.calib.misc.radar_offset, 80.0).into()
        }
        Figure::Lidar => {
            let nearest = seq
                .lidar
                .iter()
                .min_by_key(|l| (l.timestamp_us - frame.timestamp_us).abs())
                .with_context(|| format!("{}: the sequence has no lidar scans", seq.root.display()))?;
            let scan = drlisa::dataset::LidarScan::read(&nearest.path)?;
            drlisa::figures::lidar_bev(&scan, 80.0, 800).into()
        }
        Figure::Filtered => {
            use drlisa::radar::{FilterConfig, PolarScan, correct_ranges, preprocess};
            let png = drlisa::dataset::RadarPng::read(&frame.path)?;
            let res = drlisa::dataset::radar_png::resolution_for_stamp(frame.timestamp_us);
            let scan = PolarScan::from_png(&png, res);
            // Doppler from the sequence's radar odometry.
            let odo = drlisa::localize::tracker::read_odometry(&seq)?;
            let velocity = odo.find(frame.timestamp_us).map(|r| glam::DVec3::new(r.vx, r.vy, 0.0));
            let v = |_: usize| velocity.unwrap_or_default();
            let misc = seq.calib.misc;
            let corrected = correct_ranges(
                &scan,
                misc.radar_offset,
                misc.radar_doppler_beta,
                velocity.map(|_| &v as &(dyn Fn(usize) -> glam::DVec3 + Sync)),
            );
            let cfg = FilterConfig::default();
            let filtered = preprocess(&corrected, &cfg);
            let n = cfg.output_bins.min(scan.bins);
            let crop = |s: &PolarScan| -> Vec<f32> { (0..s.azimuths()).flat_map(|i| s.row(i)[..n].to_vec()).collect() };
            let fmax = filtered.iter().cloned().fold(0.0f32, f32::max).max(1e-6);
            let f: Vec<f32> = (0..scan.azimuths())
                .flat_map(|i| filtered[i * cfg.output_bins..i * cfg.output_bins + n].to_vec())
                .collect();
            drlisa::figures::preprocessing_stages(
                &drlisa::figures::polar_f32(&crop(&scan), n, 1.0),
                &drlisa::figures::polar_f32(&crop(&corrected), n, 1.0),
                &drlisa::figures::polar_f32(&f, n, fmax),
                1600,
                400,
            )
            .into()
        }
        Figure::Patch | Figure::Waveform | Figure::Cost | Figure::Scans => {
            return export_model_figure(args, &seq, w, h);
        }
        Figure::Trajectory => return export_trajectory(args, &seq, w, h),
        Figure::Errors | Figure::Tracking => return export_estimates(args, &seq, w, h),
    };
    drlisa::figures::save_raster(&img.to_rgb8(), &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Patch, waveform and cost figures: the frame predicted at its ground-truth pose against the map.
fn export_model_figure(args: &ExportArgs, seq: &drlisa::Sequence, w: u32, h: u32) -> Result<()> {
    use drlisa::localize::{LocalizeConfig, MapContext, Tracker, inspect, slices};
    let map_dir = args.map.as_ref().context("--map is required for patch, waveform and cost figures")?;
    let mut maps = MapContext::open(map_dir)?;
    let model_path = match &args.model {
        Some(p) => p.clone(),
        None => drlisa::model::shipped_model().map_err(|e| anyhow::anyhow!(e))?,
    };
    let loaded = drlisa::model::load(&model_path, drlisa::runtime::device())?;
    let cfg = LocalizeConfig { azimuth_stride: args.azimuth_stride.max(1), ..LocalizeConfig::default() };
    let tracker = Tracker::new(seq, Some(&loaded), cfg)?;
    let (vertex, _) = tracker.prior(&maps, args.frame, drlisa::localize::InitialPose::GroundTruth)?;
    let gt = tracker
        .ground_truth(&maps, args.frame, vertex)
        .with_context(|| format!("{}: frame {} has no ground-truth pose", seq.root.display(), args.frame))?;
    let fi = inspect::inspect_frame(&tracker, &mut maps, &loaded, args.frame, vertex, &gt, &cfg, 1)?;
    let a = args.azimuth.min(fi.azimuths() - 1);
    let io = |e: std::io::Error| anyhow::anyhow!("writing {}: {e}", args.out.display());
    match args.figure {
        Figure::Patch => {
            let scale = (w.min(h) / fi.patches.size as u32).max(1);
            let img = drlisa::figures::range_patch(
                fi.patches.patch(a),
                fi.patches.size,
                drlisa::figures::PATCH_COLOUR_MAX_M,
                scale,
            );
            drlisa::figures::save_raster(&img, &args.out).map_err(io)?;
        }
        Figure::Waveform => {
            drlisa::figures::save_plot(&drlisa::figures::panels::waveform_plot(&fi, a), &args.out, w, h).map_err(io)?
        }
        Figure::Scans => {
            let vmax = drlisa::figures::panels::auto_range(&fi);
            let img = drlisa::figures::panels::scan_triptych(&fi, vmax, a, w, h);
            drlisa::figures::save_raster(&img, &args.out).map_err(io)?;
        }
        _ => {
            let axis = |n: &str| slices::AXIS_NAMES.iter().position(|a| *a == n);
            let pairs = args
                .pairs
                .iter()
                .map(|p| {
                    p.split_once('-')
                        .and_then(|(a, b)| Some((axis(a)?, axis(b)?)))
                        .with_context(|| format!("--pairs: `{p}` is not two of x, y, z, roll, pitch, yaw"))
                })
                .collect::<Result<Vec<_>>>()?;
            let (_, scan) = tracker.measured_scan(args.frame)?;
            let tracer = maps.tracer(vertex)?;
            let cost = drlisa::localize::ScanCost::new(tracer, &loaded, &scan, gt, &cfg);
            let bar = Bar::new();
            // The samples the slices share (the centre, the ends) are predicted once.
            let mut errors = slices::SampleErrors::default();
            let half = slices::default_half_widths();
            let s = slices::slices_1d(&cost, &[0.0; 6], &[0, 1, 2, 3, 4, 5], &half, 11, &mut errors, &bar)?;
            let mut plots: Vec<_> = s.iter().map(|x| drlisa::figures::panels::cost_plot(x, None, Some(0.0))).collect();
            for &(a, b) in &pairs {
                let s2 = slices::slice_2d(&cost, &[0.0; 6], (a, b), &half, 9, &mut errors, &bar)?;
                plots.push(drlisa::figures::panels::slice_2d_plot(&s2, None, Some((0.0, 0.0))));
            }
            bar.finish();
            drlisa::figures::save_plot_grid(&plots, 3, &args.out, w, h).map_err(io)?;
            for x in &s {
                let (k, unit) = if x.axis >= 3 { (180.0 / std::f64::consts::PI, "°") } else { (1.0, " m") };
                let half = x.offsets.last().unwrap_or(&0.0) * k;
                println!(
                    "{:>5}: minimum at {:+.3}{unit} of ±{half:.3}{unit}",
                    slices::AXIS_NAMES[x.axis],
                    x.argmin() * k
                );
            }
        }
    }
    println!("wrote {} (frame {}, azimuth {a}, at ground truth)", args.out.display(), args.frame);
    Ok(())
}

/// Ground truth, odometry and (with --pred and --map) the estimates of a localized run.
fn export_trajectory(args: &ExportArgs, seq: &drlisa::Sequence, w: u32, h: u32) -> Result<()> {
    use drlisa::se3;
    let xy = |t: &glam::DMat4| {
        let p = se3::translation(t);
        (p.x, p.y)
    };
    let gt: Vec<(f64, f64)> =
        seq.radar_poses.as_ref().map(|p| p.rows.iter().map(|r| xy(&r.pose())).collect()).unwrap_or_default();
    let odo = drlisa::localize::tracker::read_odometry(seq).ok();
    let anchor =
        seq.radar_poses.as_ref().and_then(|p| p.rows.first()).map(|r| r.pose()).unwrap_or(glam::DMat4::IDENTITY);
    let odometry: Vec<(f64, f64)> = odo
        .map(|o| {
            let base = o.rows.first().map(|r| se3::inverse(&r.pose())).unwrap_or(glam::DMat4::IDENTITY);
            o.rows.iter().map(|r| xy(&(anchor * base * r.pose()))).collect()
        })
        .unwrap_or_default();
    let mut estimate = Vec::new();
    if let Some(pred) = &args.pred {
        let map_dir = args.map.as_ref().context("--pred needs --map to place the estimates")?;
        let map = drlisa::map::SubmapMap::read(map_dir)?;
        let results = drlisa::dataset::LocalizationResults::read(&pred.join(format!("{}.txt", seq.name)))?;
        for r in &results.rows {
            let v = map.vertices.iter().find(|v| v.lidar_us == r.ref_lidar_us).with_context(|| {
                format!("{}: reference {} µs is not a vertex of the map", pred.display(), r.ref_lidar_us)
            })?;
            estimate.push(xy(&(v.pose() * r.t_s1_s2)));
        }
    }
    if gt.is_empty() && odometry.is_empty() && estimate.is_empty() {
        bail!("{}: no ground truth, odometry or estimates to draw", seq.root.display());
    }
    let plot = drlisa::figures::panels::trajectory_plot(&gt, &odometry, &estimate);
    drlisa::figures::save_plot(&plot, &args.out, w, h).with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Errors and Fig.-7 tracking of the estimates in `--pred` against the sequence's ground truth.
fn export_estimates(args: &ExportArgs, seq: &drlisa::Sequence, w: u32, h: u32) -> Result<()> {
    use drlisa::figures::panels::{self, TrackingRow};
    use drlisa::se3;
    let pred = args.pred.as_ref().context("--pred (a localization output folder) is required for this figure")?;
    let map_dir = args.map.as_ref().context("--map is required to place the estimates")?;
    let map = drlisa::map::SubmapMap::read(map_dir)?;
    let results = drlisa::dataset::LocalizationResults::read(&pred.join(format!("{}.txt", seq.name)))?;
    let t_rl = seq.calib.t_radar_lidar;
    let frame_of: std::collections::HashMap<i64, usize> =
        seq.radar.iter().enumerate().map(|(k, f)| (f.timestamp_us, k)).collect();
    let (mut errors, mut rows) = (Vec::new(), Vec::new());
    for r in &results.rows {
        let v = map.vertices.iter().find(|v| v.lidar_us == r.ref_lidar_us).with_context(|| {
            format!("{}: reference {} µs is not a vertex of the map", pred.display(), r.ref_lidar_us)
        })?;
        let k = *frame_of
            .get(&r.radar_us)
            .with_context(|| format!("{}: {} µs is not a radar frame of {}", pred.display(), r.radar_us, seq.name))?;
        let t_wr = v.pose() * r.t_s1_s2;
        let gt = seq.gt_pose(drlisa::dataset::Sensor::Radar, r.radar_us);
        if let Some(gt) = gt {
            // As the per-frame CSV: log(T̂_rv · T_rv,gt⁻¹), translation m, rotation °.
            let xi = se3::se3_log(&(se3::inverse(&t_wr) * gt));
            errors.push((k, std::array::from_fn(|j| if j >= 3 { xi[j].to_degrees() } else { xi[j] })));
        }
        rows.push(TrackingRow {
            frame: k,
            estimate: se3::z_roll_pitch(&(t_wr * t_rl)),
            prior: None,
            truth: gt.map(|g| se3::z_roll_pitch(&(g * t_rl))),
        });
    }
    let plots: Vec<_> = match args.figure {
        Figure::Errors => vec![panels::error_plot(&errors, None, false), panels::error_plot(&errors, None, true)],
        _ => (0..3).map(|j| panels::tracking_plot(&rows, j)).collect(),
    };
    drlisa::figures::save_plot_grid(&plots, 1, &args.out, w, h)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}
