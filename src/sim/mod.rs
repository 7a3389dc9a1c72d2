//! The simulator: seeded procedural worlds and Boreas-layout teach/repeat sequences (SPEC §8).
//!
//! `simulate` writes, under the output root:
//! ```text
//! sim-<route>-s<seed>-world/      ground-truth meshes (static.obj, <sequence>-changeable.obj) and sim.json
//! sim-<route>-s<seed>-teach/      radar/, lidar/, applanix/, imu/, calib/, sim.json, synthetic_odometry.csv
//! sim-<route>-s<seed>-repeat<k>/  radar/, applanix/, imu/, calib/ (lidar/ with `repeat_lidar`), sim.json,
//!                                 synthetic_odometry.csv
//! ```
//! A sequence holds what a downloaded Boreas one does plus the simulator's files: `sim.json` and
//! [`SYNTHETIC_ODOMETRY`], the true motion with drift and noise, which nothing reads unless asked to
//! (`localize --odometry`), so that every command computes its radar odometry as on real data.
//! The output is a deterministic function of the configuration: the same seed gives byte-identical files.

pub mod demo;
pub mod drive;
pub mod gyro;
pub mod lidar;
pub mod odometry;
pub mod oracle;
pub mod radar;
pub mod recorded;
pub use crate::rng;
pub mod scene;
pub mod world;

pub use world::Route;

/// The simulator's synthetic radar odometry (true motion plus drift and noise), in drlisa's odometry format.
pub const SYNTHETIC_ODOMETRY: &str = "synthetic_odometry.csv";

use crate::dataset::{Calibration, DatasetError, MiscCalibration, PoseRecord, PoseTable};
use crate::mesh::MeshError;
use crate::progress::{Cancelled, Progress};
use crate::se3;
pub use drive::DriveConfig;
use drive::{Drive, Rig, Traffic};
use glam::{DMat4, DVec3};
use rng::Rng;
use scene::Scene;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use world::{MaterialMesh, World, WorldConfig};

/// Version of the sensor and world models: bump it when generated data changes for the same configuration, so
/// that cached demo data is regenerated.
pub const GENERATOR_VERSION: u32 = 2;

/// Everything that determines a simulation. Serialized to `sim.json` next to the data.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    pub route: Route,
    pub seed: u64,
    /// Radar frames per sequence. Default 40.
    pub frames: usize,
    /// Repeat sequences. Default 1.
    pub repeats: usize,
    /// Write lidar for repeat sequences too (teach always has it). Default false.
    pub repeat_lidar: bool,
    /// Start time of the teach sequence, µs (after 2024-12-03 so pyboreas reads 0.04381 m bins and chirps).
    pub t0_us: i64,
    /// Days between the teach and each repeat.
    pub repeat_gap_days: i64,
    /// ENU coordinates of the world's local origin (easting, northing, altitude).
    pub enu_origin: [f64; 3],
    /// Parked cars in a repeat: probability removed, probability moved (by 1–4 m along the road).
    pub p_removed: f64,
    pub p_moved: f64,
    /// Moving vehicles in each repeat (seen by radar, absent from the map).
    pub traffic: usize,
    /// Largest lateral offset of a repeat's lane from the teach's, m.
    pub max_lateral_offset_m: f64,
    pub world: WorldConfig,
    pub drive: DriveConfig,
    pub radar: radar::RadarConfig,
    pub lidar: lidar::LidarConfig,
    pub odometry: odometry::OdometryConfig,
    pub gyro: gyro::GyroConfig,
    /// Drive a recorded trajectory instead of a generated road (`--trajectory`); the world around it is still
    /// generated for `route`, and `enu_origin` becomes the recording's position where the road starts.
    pub trajectory: Option<recorded::TrajectorySource>,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            route: Route::Suburbs,
            seed: 0,
            frames: 40,
            repeats: 1,
            repeat_lidar: false,
            t0_us: 1_733_300_000_000_000,
            repeat_gap_days: 1,
            enu_origin: [620_000.0, 4_840_000.0, 150.0],
            p_removed: 0.3,
            p_moved: 0.25,
            traffic: 6,
            max_lateral_offset_m: 0.8,
            world: WorldConfig::default(),
            drive: DriveConfig::default(),
            radar: radar::RadarConfig::default(),
            lidar: lidar::LidarConfig::default(),
            odometry: odometry::OdometryConfig::default(),
            gyro: gyro::GyroConfig::default(),
            trajectory: None,
        }
    }
}

impl SimConfig {
    pub fn prefix(&self) -> String {
        format!("sim-{}-s{}", self.route.name(), self.seed)
    }

    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::Config(m));
        if self.frames == 0 {
            return bad("--frames must be at least 1".into());
        }
        if self.radar.azimuths == 0 || 5600 % self.radar.azimuths != 0 {
            return bad(format!("{} azimuths do not divide the 5600 encoder counts", self.radar.azimuths));
        }
        if self.radar.bins == 0 || self.radar.bins > crate::dataset::radar_png::MAX_BINS {
            return bad(format!("radar bins {} out of range", self.radar.bins));
        }
        if self.t0_us < 1_733_248_400_000_000 {
            return bad("t0_us must be after 2024-12-03 (pyboreas reads chirps and 0.04381 m bins after it)".into());
        }
        if !(self.lidar.rate_hz > 0.0 && self.radar.rotation_hz > 0.0) {
            return bad("sensor rates must be positive".into());
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("simulation settings: {0}")]
    Config(String),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("simulation cancelled")]
    Cancelled(#[from] Cancelled),
}

/// What a simulation wrote.
#[derive(Clone, Debug)]
pub struct SimOutput {
    pub world_dir: PathBuf,
    pub teach: PathBuf,
    pub repeats: Vec<PathBuf>,
    /// With `--trajectory`: the distance the recording drove over the simulated span, m.
    pub recorded_distance_m: Option<f64>,
}

/// One drive of the world: its plan, the mesh it sees, traffic.
struct DriveSetup {
    name: String,
    drive: Drive,
    mesh: MaterialMesh,
    changeable: MaterialMesh,
    traffic: Option<Traffic>,
    with_lidar: bool,
    t0_us: i64,
}

struct Motion<'a> {
    world: &'a World,
    drive: &'a Drive,
    t_vehicle_radar: DMat4,
}

impl radar::RadarMotion for Motion<'_> {
    fn pose(&self, t_us: i64) -> DMat4 {
        self.drive.vehicle_pose(self.world, t_us) * self.t_vehicle_radar
    }
    fn velocity(&self, t_us: i64) -> DVec3 {
        self.drive.sensor_velocity(self.world, &self.t_vehicle_radar, t_us).0
    }
}

/// The world and its drives, everything a simulation's sensors look at; regenerated the same from the same
/// configuration (the oracle relies on it).
struct Plan {
    /// The configuration, with a recorded drive's ENU origin.
    cfg: SimConfig,
    world: World,
    setups: Vec<DriveSetup>,
    recorded_distance_m: Option<f64>,
}

fn plan(cfg: &SimConfig) -> Result<Plan, SimError> {
    cfg.validate()?;
    let scan_us = cfg.radar.scan_period_us();
    let duration_s = (cfg.frames as i64 * scan_us) as f64 * 1e-6 + 0.5;
    let recorded = match &cfg.trajectory {
        None => None,
        Some(src) => {
            let table = crate::dataset::PoseTable::read(&src.path)?;
            let forward = crate::se3::translation(&Rig::default().t_vehicle_radar()).x;
            let half_width = world::Road::half_width_for(cfg.route);
            let path = recorded::RecordedPath::from_table(
                &table,
                src.start_s,
                duration_s + 1.0,
                cfg.drive.lane_offset_m,
                half_width,
                forward,
            )
            .map_err(|e| SimError::Config(format!("{}: {e}", src.path.display())))?;
            Some(path)
        }
    };
    let world = match &recorded {
        None => {
            let road = Drive::road_needed(cfg.route, &cfg.drive, duration_s) + 2.0 * cfg.drive.start_s_m;
            World::generate(cfg.route, cfg.seed, road, &cfg.world)
        }
        Some(path) => World::generate_along(cfg.route, cfg.seed, path.road.clone(), &cfg.world),
    };
    // A recorded drive is written where it was recorded.
    let mut cfg = cfg.clone();
    if let Some(path) = &recorded {
        cfg.enu_origin = path.enu_origin;
    }
    let prefix = cfg.prefix();

    // The drives: teach sees every changeable object where it was placed; each repeat removes and moves some,
    // drives another lateral offset and meets traffic.
    let mut setups = Vec::new();
    for k in 0..=cfg.repeats {
        let mut rng = Rng::derive(cfg.seed, 0xD1, k as u64);
        let t0 = cfg.t0_us + k as i64 * cfg.repeat_gap_days * 86_400_000_000;
        let mut dcfg = cfg.drive;
        let name = if k == 0 { format!("{prefix}-teach") } else { format!("{prefix}-repeat{k}") };
        let keep: Vec<Option<f64>> = (0..world.objects.len())
            .map(|_| {
                if k == 0 {
                    return Some(0.0);
                }
                let u = rng.uniform();
                if u < cfg.p_removed {
                    None
                } else if u < cfg.p_removed + cfg.p_moved {
                    Some(rng.range(1.0, 4.0) * if rng.chance(0.5) { 1.0 } else { -1.0 })
                } else {
                    Some(0.0)
                }
            })
            .collect();
        if k > 0 {
            dcfg.lane_offset_m += rng.range(-cfg.max_lateral_offset_m, cfg.max_lateral_offset_m);
            dcfg.start_s_m += rng.range(-3.0, 3.0);
        }
        let drive = match &recorded {
            None => Drive::plan(&world, dcfg, t0, duration_s + 1.0, cfg.seed),
            Some(path) => {
                // The recording's own start, jittered like a generated drive's for repeats.
                dcfg.start_s_m -= cfg.drive.start_s_m;
                Drive::follow(dcfg, t0, duration_s + 1.0, cfg.seed, &|t| path.arc_length(t))
            }
        };
        let changeable = world.changeable_mesh(&|i| keep[i]);
        let mut full = world.static_mesh.clone();
        full.append(&changeable);
        let traffic = (k > 0 && cfg.traffic > 0)
            .then(|| Traffic::generate(&world, cfg.traffic, drive.arc_length(t0), t0, cfg.seed ^ k as u64));
        setups.push(DriveSetup {
            name,
            drive,
            mesh: full,
            changeable,
            traffic,
            with_lidar: k == 0 || cfg.repeat_lidar,
            t0_us: t0,
        });
    }
    Ok(Plan { recorded_distance_m: recorded.map(|p| p.distance_m), cfg, world, setups })
}

/// Generates the world and every sequence of `cfg` under `out`.
pub fn simulate(cfg: &SimConfig, out: &Path, progress: &dyn Progress) -> Result<SimOutput, SimError> {
    progress.update("generating world", 0, 1);
    let Plan { cfg, world, setups, recorded_distance_m } = plan(cfg)?;
    let cfg = &cfg;
    let rig = Rig::default();
    let scan_us = cfg.radar.scan_period_us();
    let world_dir = out.join(format!("{}-world", cfg.prefix()));

    // Ground-truth meshes.
    world.static_mesh.mesh.save_obj(&world_dir.join("static.obj"))?;
    for s in &setups {
        if !s.changeable.mesh.triangles.is_empty() {
            s.changeable.mesh.save_obj(&world_dir.join(format!("{}-changeable.obj", s.name)))?;
        }
    }
    write_json(&world_dir.join("sim.json"), &sim_json(cfg, &world, &setups))?;

    let lidar_per_drive =
        if cfg.lidar.rate_hz > 0.0 { ((cfg.frames as i64 * scan_us) / cfg.lidar.period_us()) as u64 } else { 0 };
    let total: u64 = setups.iter().map(|s| cfg.frames as u64 + if s.with_lidar { lidar_per_drive } else { 0 }).sum();
    let mut done = 0u64;
    let mut paths = Vec::new();
    for s in &setups {
        let dir = out.join(&s.name);
        write_drive(cfg, &world, &rig, s, &dir, progress, &mut done, total, lidar_per_drive)?;
        write_json(&dir.join("sim.json"), &sim_json(cfg, &world, &setups))?;
        paths.push(dir);
    }
    progress.update("done", total, total);
    let teach = paths.remove(0);
    Ok(SimOutput { world_dir, teach, repeats: paths, recorded_distance_m })
}

/// The stamp of drive `s`'s scan `k` (its file name): the time of its middle azimuth.
fn scan_stamp(cfg: &SimConfig, s: &DriveSetup, k: usize) -> i64 {
    let mid_index = (cfg.radar.azimuths / 2).saturating_sub(1) as i64;
    s.t0_us + k as i64 * cfg.radar.scan_period_us() + mid_index * cfg.radar.azimuth_period_us()
}

/// Drive `s`'s radar scan `k` as `radar` sees it from `motion`: the static scene and the traffic of mid-scan,
/// with the drive's random streams (the same scan for the same inputs; `salt` 0 is the recorded scan's, another
/// draws the beam's sub-rays and the speckle anew).
#[allow(clippy::too_many_arguments)]
fn radar_scan(
    cfg: &SimConfig,
    radar: &radar::RadarConfig,
    world: &World,
    s: &DriveSetup,
    static_scene: &Scene,
    motion: &dyn radar::RadarMotion,
    k: usize,
    salt: u64,
) -> radar::SimulatedScan {
    let scan_us = cfg.radar.scan_period_us();
    let t_start = s.t0_us + k as i64 * scan_us;
    let traffic_scene = s.traffic.as_ref().map(|tr| {
        let (mesh, vel) = tr.at(world, t_start + scan_us / 2);
        Scene::default().with(&mesh, vel)
    });
    let mut scenes = vec![static_scene];
    if let Some(t) = &traffic_scene {
        scenes.push(t);
    }
    radar::simulate_scan(radar, &scenes, motion, t_start, k as u64, cfg.seed ^ s.t0_us as u64 ^ salt)
}

#[allow(clippy::too_many_arguments)]
fn write_drive(
    cfg: &SimConfig,
    world: &World,
    rig: &Rig,
    s: &DriveSetup,
    dir: &Path,
    progress: &dyn Progress,
    done: &mut u64,
    total: u64,
    lidar_frames: u64,
) -> Result<(), SimError> {
    let static_scene = Scene::default().with(&s.mesh, Vec::new());
    let t_enu_local = se3::from_rt(glam::DMat3::IDENTITY, DVec3::from_array(cfg.enu_origin));
    let t_vehicle_radar = rig.t_vehicle_radar();
    let motion = Motion { world, drive: &s.drive, t_vehicle_radar };
    let record = |t_us: i64, t_vehicle_sensor: &DMat4| {
        let t_local_sensor = s.drive.vehicle_pose(world, t_us) * *t_vehicle_sensor;
        let (v, w) = s.drive.sensor_velocity(world, t_vehicle_sensor, t_us);
        let vel_enu = se3::rotation(&t_local_sensor) * v;
        PoseRecord::from_pose(t_us, &(t_enu_local * t_local_sensor), vel_enu, w)
    };
    let mut radar_rows = Vec::new();
    let mut odo_times = Vec::new();
    let mut odo_poses = Vec::new();
    let mut odo_vel = Vec::new();
    for k in 0..cfg.frames {
        if progress.cancelled() {
            return Err(Cancelled.into());
        }
        let scan = radar_scan(cfg, &cfg.radar, world, s, &static_scene, &motion, k, 0);
        let stamp = scan_stamp(cfg, s, k);
        scan.png.write(&dir.join("radar").join(format!("{stamp}.png")))?;
        radar_rows.push(record(stamp, &t_vehicle_radar));
        odo_times.push(stamp);
        odo_poses.push(s.drive.vehicle_pose(world, stamp) * t_vehicle_radar);
        odo_vel.push(s.drive.sensor_velocity(world, &t_vehicle_radar, stamp));
        *done += 1;
        progress.update(&format!("{}: radar", s.name), *done, total);
    }
    PoseTable { rows: radar_rows }.write(&dir.join("applanix/radar_poses.csv"))?;
    odometry::simulate(&cfg.odometry, &odo_times, &odo_poses, &odo_vel, cfg.seed ^ s.t0_us as u64)
        .write(&dir.join(SYNTHETIC_ODOMETRY))?;
    if cfg.gyro.enabled {
        let t_vehicle_applanix = rig.t_vehicle_lidar * se3::inverse(&rig.t_applanix_lidar);
        let end = s.t0_us + cfg.frames as i64 * cfg.radar.scan_period_us();
        let rows = gyro::simulate(
            &cfg.gyro,
            s.t0_us,
            end,
            &|t| s.drive.vehicle_pose(world, t) * t_vehicle_applanix,
            &|t| s.drive.sensor_velocity(world, &t_vehicle_applanix, t).1,
            cfg.seed ^ s.t0_us as u64,
        );
        crate::odometry::gyro::write(&dir.join(crate::odometry::gyro::RELATIVE_PATH), &rows)?;
        crate::dataset::calib::write_matrix4(&dir.join(crate::odometry::gyro::CALIB_PATH), &DMat4::IDENTITY)?;
    }

    if s.with_lidar {
        let period = cfg.lidar.period_us();
        let mut lidar_rows = Vec::new();
        for k in 0..lidar_frames {
            if progress.cancelled() {
                return Err(Cancelled.into());
            }
            let stamp = s.t0_us + period / 2 + k as i64 * period;
            let traffic_scene = s.traffic.as_ref().map(|tr| {
                let (mesh, vel) = tr.at(world, stamp);
                Scene::default().with(&mesh, vel)
            });
            let mut scenes = vec![&static_scene];
            if let Some(t) = &traffic_scene {
                scenes.push(t);
            }
            let pose = |t: i64| s.drive.vehicle_pose(world, t) * rig.t_vehicle_lidar;
            let scan = lidar::simulate_scan(&cfg.lidar, &scenes, &pose, stamp, k, cfg.seed ^ s.t0_us as u64);
            scan.write(&dir.join("lidar").join(format!("{stamp}.bin")))?;
            lidar_rows.push(record(stamp, &rig.t_vehicle_lidar));
            *done += 1;
            progress.update(&format!("{}: lidar", s.name), *done, total);
        }
        PoseTable { rows: lidar_rows }.write(&dir.join("applanix/lidar_poses.csv"))?;
    }
    Calibration {
        t_radar_lidar: rig.t_radar_lidar,
        t_applanix_lidar: rig.t_applanix_lidar,
        misc: MiscCalibration {
            radar_offset: cfg.radar.range_offset_m,
            radar_doppler_beta: cfg.radar.doppler_beta,
            ..MiscCalibration::default()
        },
        has_misc: true,
    }
    .write(&dir.join("calib"))?;
    Ok(())
}

fn sim_json(cfg: &SimConfig, world: &World, setups: &[DriveSetup]) -> serde_json::Value {
    serde_json::json!({
        "generator": format!("drlisa {} (models v{GENERATOR_VERSION})", env!("CARGO_PKG_VERSION")),
        "config": cfg,
        "materials": world::MATERIALS,
        "terrain": world.terrain,
        "road_length_m": world.road.length(),
        "objects": world.objects,
        "sequences": setups.iter().map(|s| serde_json::json!({
            "name": s.name,
            "t0_us": s.t0_us,
            "lidar": s.with_lidar,
            "traffic": s.traffic,
        })).collect::<Vec<_>>(),
    })
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<(), SimError> {
    let text = serde_json::to_string_pretty(v).expect("JSON of plain data");
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|source| SimError::Io { path: d.to_path_buf(), source })?;
    }
    std::fs::write(path, text).map_err(|source| SimError::Io { path: path.to_path_buf(), source })
}
