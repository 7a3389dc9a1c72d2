//! `drlisa bench`: timings and accuracy, each against a baseline measured in the same run.

use super::Bar;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Also write the measurements as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Skip the localization section (the faithful and fast configurations; most of the run time).
    #[arg(long)]
    no_localization: bool,
    /// Localize in this many simulated worlds (suburbs seed 7, then industrial 8, regional 9, farm 10, suburbs
    /// 11, …): ≈ 5 min each here, most of it the faithful configuration; the RMSE comparison pools their frames.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=32))]
    worlds: u64,
    /// Forward model the localization section runs with (default: the shipped model).
    #[arg(long, value_name = "MODEL.safetensors", conflicts_with = "no_localization")]
    model: Option<PathBuf>,
    /// Skip the data-root section (`localize --data` over four repeats of three frames, one after the other
    /// and with --jobs 2; ≈ 1.5 min here).
    #[arg(long)]
    no_data_root: bool,
    /// Skip the 3-D scene section (the viewer's wgpu scene of a demo submap, rendered offscreen; ≈ 20 s here
    /// once the demo exists).
    #[arg(long)]
    no_scene: bool,
}

/// The viewer's 3-D scene of a demo submap rendered offscreen on the first wgpu adapter (here Mesa's software
/// one), against an empty scene of the same size in the same run.
#[derive(Debug, serde::Serialize)]
pub struct SceneTiming {
    pub adapter: String,
    pub vertex: usize,
    /// Triangles of the submap and of the viewer's display mesh of it, at rest and while the camera moves.
    pub triangles: usize,
    pub drawn_triangles: usize,
    pub moving_triangles: usize,
    pub sizes: Vec<SceneSize>,
}

/// Frames per second at one image size: the viewer's scene at rest and moving, the same with every triangle, an
/// empty scene.
#[derive(Debug, serde::Serialize)]
pub struct SceneSize {
    pub size: [u32; 2],
    pub fps: f64,
    pub moving_fps: f64,
    pub full_detail_fps: f64,
    pub empty_fps: f64,
}

impl std::fmt::Display for SceneTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "3-D scene, demo submap {} ({} triangles drawn as {} at rest and {} while the camera moves, a patch and \
             three poses), {}:",
            self.vertex, self.triangles, self.drawn_triangles, self.moving_triangles, self.adapter
        )?;
        for s in &self.sizes {
            let [w, h] = s.size;
            write!(
                f,
                "\n  {w}×{h}: {:.1} fps at rest ({:.1} ms a frame; ≥ 30 fps: {}), {:.1} fps moving ({:.1} ms, {:.2}× the \
                 time at rest); every triangle {:.1} fps = {:.2}× the time; the empty scene {:.0} fps",
                s.fps,
                1e3 / s.fps,
                if s.fps >= 30.0 { "yes" } else { "NO" },
                s.moving_fps,
                1e3 / s.moving_fps,
                s.fps / s.moving_fps,
                s.full_detail_fps,
                s.fps / s.full_detail_fps,
                s.empty_fps,
            )?;
        }
        Ok(())
    }
}

#[cfg(feature = "viewer")]
fn scene(bar: &Bar) -> Result<SceneTiming> {
    use drlisa::progress::Progress;
    use drlisa::viewer::scene::{self, BeamPatch, Camera, Detail, Overlay, SceneOptions, ScenePoses, SubmapMesh, gpu};
    let (_, map_dir, _) = drlisa::viewer::worker::demo_sources(bar).map_err(|e| anyhow::anyhow!("{e}"))?;
    let map = drlisa::map::SubmapMap::read(&map_dir)?;
    let vertex = map.vertices.len() / 2;
    let mesh = map.load_mesh(&map_dir, vertex)?;
    // The radar on the vertex's lidar frame, 0.2 m up (its mount), looking at azimuth 100 like the viewer.
    let t_rv = drlisa::se3::inverse(&glam::DMat4::from_translation(glam::DVec3::new(0.0, 0.0, 0.2)));
    let config = drlisa::patch::PatchConfig { radar_z_down: false, ..Default::default() };
    let tracer = drlisa::mesh::Tracer::new(&mesh);
    let azimuth_rad = 100.0 * std::f64::consts::TAU / 400.0;
    let ranges = drlisa::patch::PatchRenderer::new(&tracer, config).render(&t_rv, azimuth_rad);
    let bp = BeamPatch { pose: t_rv, beam_pose: t_rv, azimuth_rad, config: &config, ranges: &ranges };
    let shifted = |dz: f64| t_rv * glam::DMat4::from_translation(glam::DVec3::new(0.3, -0.2, dz));
    let poses = ScenePoses { prior: Some(shifted(0.1)), truth: Some(shifted(-0.05)) };
    let overlay = scene::overlay_of(&bp, None, &poses, &SceneOptions::default());
    let submap = SubmapMesh::new(vertex, &mesh, Detail::Display);
    let moving = SubmapMesh::new(vertex, &mesh, Detail::Moving);
    let full = SubmapMesh::new(vertex, &mesh, Detail::Full);
    let (device, queue, adapter) = gpu::headless_device().map_err(|e| anyhow::anyhow!("{e}"))?;
    let frames = 60;
    let mut sizes = Vec::new();
    for size in [[620u32, 250u32], [1280, 720]] {
        let mut fps = [0.0; 4];
        let meshes =
            [("", Some(&submap)), (", moving", Some(&moving)), (", every triangle", Some(&full)), (", empty", None)];
        for (k, (what, mesh)) in meshes.into_iter().enumerate() {
            bar.update(&format!("3-D scene {}×{}{what}", size[0], size[1]), k as u64, 4);
            let mut r = gpu::SceneRenderer::new(&device, &queue, None);
            r.set_mesh(&device, mesh);
            match mesh {
                Some(_) => r.set_overlay(&device, 1, &overlay),
                None => r.set_overlay(&device, 1, &Overlay::default()),
            }
            let mut cam = Camera::default();
            let mut frame = |cam: &Camera| {
                let view = gpu::View {
                    view_proj: cam.view_proj(size[0] as f32 / size[1] as f32, overlay.radar, overlay.beam),
                    radar: overlay.radar,
                    colour_by_range: false,
                    size,
                };
                let mut encoder = device.create_command_encoder(&Default::default());
                r.render(&device, &queue, &mut encoder, &view);
                queue.submit([encoder.finish()]);
                device.poll(wgpu::PollType::wait_indefinitely()).map(|_| ())
            };
            // Two frames to warm up (shader compilation, the first upload), then the timed ones, orbiting.
            for _ in 0..2 {
                cam.orbit(6.0, 0.0);
                frame(&cam).map_err(|e| anyhow::anyhow!("the GPU did not finish: {e}"))?;
            }
            let t0 = std::time::Instant::now();
            for _ in 0..frames {
                cam.orbit(6.0, 0.0);
                frame(&cam).map_err(|e| anyhow::anyhow!("the GPU did not finish: {e}"))?;
            }
            fps[k] = frames as f64 / t0.elapsed().as_secs_f64();
        }
        sizes.push(SceneSize { size, fps: fps[0], moving_fps: fps[1], full_detail_fps: fps[2], empty_fps: fps[3] });
    }
    Ok(SceneTiming {
        adapter,
        vertex,
        triangles: submap.triangles,
        drawn_triangles: submap.drawn_triangles,
        moving_triangles: moving.drawn_triangles,
        sizes,
    })
}

#[cfg(not(feature = "viewer"))]
fn scene(_: &Bar) -> Result<SceneTiming> {
    anyhow::bail!("the 3-D scene section needs the viewer feature (or pass --no-scene)")
}

/// `localize --data` over a teach and four repeats: one after the other, then two at a time.
#[derive(Debug, serde::Serialize)]
pub struct DataRootTiming {
    pub repeats: usize,
    pub frames_per_repeat: usize,
    pub sequential_s: f64,
    pub jobs2_s: f64,
    /// CPU seconds (user + system) of the sequential run's process over its wall time: the cores it kept busy.
    pub sequential_cores_busy: f64,
    pub cores: usize,
    /// Every repeat's pyboreas file is the same byte for byte in both runs.
    pub identical: bool,
}

impl std::fmt::Display for DataRootTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "localize --data, {} repeats × {} frames: --jobs 2 {:.1} s against {:.1} s one after the other = {:.2} of \
             the time; outputs identical: {}",
            self.repeats,
            self.frames_per_repeat,
            self.jobs2_s,
            self.sequential_s,
            self.jobs2_s / self.sequential_s,
            if self.identical { "yes" } else { "NO" }
        )?;
        write!(
            f,
            "  one after the other kept {:.2} of {} cores busy, so two at a time can take at best {:.2} of its time",
            self.sequential_cores_busy,
            self.cores,
            (self.sequential_cores_busy / self.cores as f64).min(1.0)
        )
    }
}

/// CPU seconds of this process's finished, waited-for children (Linux `/proc/self/stat` cutime + cstime, in
/// the kernel's fixed 100 ticks a second); 0 elsewhere.
fn children_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return 0.0 };
    // Fields after the command name in parentheses: state is field 3, cutime 16, cstime 17.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { return 0.0 };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i - 3).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(16) + ticks(17)) / 100.0
}

/// Simulates a teach and four repeats, maps the teach, and times `localize --data` over them one after the
/// other and with `--jobs 2`, each a process of this executable.
fn data_root(bar: &Bar) -> Result<DataRootTiming> {
    use drlisa::progress::{Progress, Silent};
    const REPEATS: usize = 4;
    const FRAMES: usize = 3;
    let dir = drlisa::bench::scratch_dir("drlisa-bench-data");
    bar.update("data root: simulating", 0, 3);
    let mut sim = drlisa::sim::SimConfig {
        route: drlisa::sim::Route::Suburbs,
        seed: 7,
        frames: FRAMES + 1,
        repeats: REPEATS,
        ..Default::default()
    };
    sim.lidar.columns = 512;
    sim.lidar.rate_hz = 5.0;
    let root = dir.join("root");
    let out = drlisa::sim::simulate(&sim, &root, &Silent).map_err(|e| anyhow::anyhow!("{e}"))?;
    let map = dir.join("map");
    let teach = drlisa::Sequence::open(&out.teach)?;
    drlisa::map::build_map(&teach, drlisa::map::PoseSource::Gt, &Default::default(), &map, &Silent)?;
    let exe = std::env::current_exe()?;
    let run = |name: &str, extra: &[&str]| -> Result<(f64, f64)> {
        let cpu = children_cpu_s();
        let t = std::time::Instant::now();
        let status = std::process::Command::new(&exe)
            .args(["localize", "--frames", &format!("0..{FRAMES}"), "--ref", &teach.name])
            .arg("--data")
            .arg(&root)
            .arg("--map")
            .arg(&map)
            .arg("--out")
            .arg(dir.join(name))
            .args(extra)
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(dir.join(format!("{name}.log")))?)
            .status()?;
        anyhow::ensure!(
            status.success(),
            "localize --data {extra:?} failed: {}",
            dir.join(format!("{name}.log")).display()
        );
        Ok((t.elapsed().as_secs_f64(), children_cpu_s() - cpu))
    };
    bar.update("data root: one after the other", 1, 3);
    let (sequential_s, cpu_s) = run("sequential", &[])?;
    bar.update("data root: --jobs 2", 2, 3);
    let (jobs2_s, _) = run("jobs2", &["--jobs", "2"])?;
    let identical = out.repeats.iter().all(|r| {
        let name = format!("{}.txt", r.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let a = std::fs::read(dir.join("sequential").join(&name));
        let b = std::fs::read(dir.join("jobs2").join(&name));
        matches!((a, b), (Ok(a), Ok(b)) if a == b)
    });
    let _ = std::fs::remove_dir_all(&dir);
    Ok(DataRootTiming {
        repeats: REPEATS,
        frames_per_repeat: FRAMES,
        sequential_s,
        jobs2_s,
        sequential_cores_busy: cpu_s / sequential_s,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        identical,
    })
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let bar = Bar::new();
    let report =
        drlisa::bench::run(&bar, if args.no_localization { 0 } else { args.worlds as usize }, args.model.as_deref())
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    let data = if args.no_data_root { None } else { Some(data_root(&bar)?) };
    let scene = if args.no_scene { None } else { Some(scene(&bar)?) };
    bar.finish();
    println!("{report}");
    if let Some(d) = &data {
        println!("{d}");
    }
    if let Some(s) = &scene {
        println!("{s}");
    }
    if let Some(path) = &args.json {
        let mut value = serde_json::to_value(&report)?;
        value["data_root"] = serde_json::to_value(&data)?;
        value["scene"] = serde_json::to_value(&scene)?;
        std::fs::write(path, serde_json::to_string_pretty(&value)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
