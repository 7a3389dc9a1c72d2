//! The simulator as a perfect forward model. For a simulated drive it re-renders scan k with the radar's whole
//! trajectory moved by a pose perturbation ε, from the same world, traffic and random streams that made the
//! recorded scan, received with the recorded speckle or with fresh draws of it. Its cost basins (`drlisa lab basin
//! --oracle`) say how much a scan itself tells about each DoF: what a forward model could at best find.

use super::radar::RadarMotion;
use super::scene::Scene;
use super::{DriveSetup, Motion, SimConfig, SimError, World, plan};
use crate::dataset::RadarPng;
use crate::mesh::TriangleMesh;
use crate::se3::{self, Vec6};
use glam::{DMat4, DVec3};
use std::path::Path;

/// One simulated drive, regenerated from its `sim.json`.
pub struct Oracle {
    cfg: SimConfig,
    world: World,
    setup: DriveSetup,
    static_scene: Scene,
    t_vehicle_radar: DMat4,
    /// False after [`Oracle::with_two_materials`]: its renders are no longer the recorded scans.
    materials_recorded: bool,
}

/// The drive's motion with a constant correction applied on the left (`C·T_local_radar(t)`).
struct Moved<'a> {
    base: Motion<'a>,
    c: DMat4,
}

impl RadarMotion for Moved<'_> {
    fn pose(&self, t_us: i64) -> DMat4 {
        self.c * self.base.pose(t_us)
    }
    fn velocity(&self, t_us: i64) -> DVec3 {
        // A radar-frame velocity: the rigid correction leaves it as it is.
        self.base.velocity(t_us)
    }
}

impl Oracle {
    /// The drive of sequence folder `seq` (a simulated one: its `sim.json` names the configuration and the
    /// drive is the one named like the folder).
    pub fn open(seq: &Path) -> Result<Oracle, SimError> {
        let path = seq.join("sim.json");
        let text = std::fs::read_to_string(&path).map_err(|source| SimError::Io { path: path.clone(), source })?;
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| SimError::Config(format!("{}: not JSON ({e})", path.display())))?;
        let cfg: SimConfig = json
            .get("config")
            .cloned()
            .ok_or_else(|| {
                SimError::Config(format!("{}: no `config` (not written by drlisa simulate)", path.display()))
            })
            .and_then(|c| {
                serde_json::from_value(c)
                    .map_err(|e| SimError::Config(format!("{}: bad `config` ({e})", path.display())))
            })?;
        let name = seq.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        let plan = plan(&cfg)?;
        let Some(setup) = plan.setups.into_iter().find(|s| s.name == name) else {
            return Err(SimError::Config(format!(
                "{}: the configuration has no drive named `{name}` (was the folder renamed?)",
                path.display()
            )));
        };
        let static_scene = Scene::default().with(&setup.mesh, Vec::new());
        Ok(Oracle {
            t_vehicle_radar: super::Rig::default().t_vehicle_radar(),
            cfg: plan.cfg,
            world: plan.world,
            setup,
            static_scene,
            materials_recorded: true,
        })
    }

    /// The same drive with the static world's materials reduced to two, every ground triangle grass and every
    /// other one wood: what a forward model could predict that knows the map's geometry exactly but not what
    /// its surfaces are made of (a lidar range patch carries no reflectivity). The traffic keeps its own.
    /// Its renders are no longer the recorded scans, so nothing checks them against those.
    pub fn with_two_materials(mut self) -> Oracle {
        use super::world::{GRASS, MATERIALS, WOOD};
        for m in self.setup.mesh.material.iter_mut() {
            *m = if MATERIALS[*m as usize].is_ground { GRASS } else { WOOD };
        }
        self.static_scene = Scene::default().with(&self.setup.mesh, Vec::new());
        self.materials_recorded = false;
        self
    }

    /// The same drive with the radar's beam integrated by `quadrature` instead of the recorded one. Unless it is
    /// the recorded quadrature, its renders are no longer the recorded scans (nothing checks them against those).
    pub fn with_beam_quadrature(mut self, quadrature: super::radar::BeamQuadrature) -> Oracle {
        if quadrature != self.cfg.radar.beam_quadrature {
            self.cfg.radar.beam_quadrature = quadrature;
            self.materials_recorded = false;
        }
        self
    }

    /// Whether the static world keeps the materials the drive was recorded with (not [`Oracle::with_two_materials`]).
    pub fn materials_recorded(&self) -> bool {
        self.materials_recorded
    }

    /// The drive's radar in another static world: `mesh` (in the frame `t_world_mesh` places in the dataset's
    /// world frame, as a teach map's submap and its vertex pose), every triangle whose normal is within 35° of
    /// vertical grass and every other one wood, and no traffic. With a lidar map's submap it is a forward model
    /// built from nothing but what the localizer has (the map's geometry, the radar's physics), and no training.
    pub fn on_mesh(&self, mesh: &TriangleMesh, t_world_mesh: &DMat4) -> OnMesh<'_> {
        use super::world::{GRASS, MaterialMesh, WOOD};
        let t_local_world = se3::from_rt(glam::DMat3::IDENTITY, -DVec3::from_array(self.cfg.enu_origin));
        let t = (t_local_world * *t_world_mesh).as_mat4();
        let vertices: Vec<glam::Vec3> = mesh.vertices.iter().map(|v| t.transform_point3(*v)).collect();
        let material = mesh
            .triangles
            .iter()
            .map(|&[a, b, c]| {
                let [a, b, c] = [a, b, c].map(|i| vertices[i as usize]);
                let n = (b - a).cross(c - a).normalize_or_zero();
                if n.z.abs() > 35f32.to_radians().cos() { GRASS } else { WOOD }
            })
            .collect();
        let mesh = MaterialMesh { mesh: TriangleMesh { vertices, triangles: mesh.triangles.clone() }, material };
        OnMesh { oracle: self, scene: Scene::default().with(&mesh, Vec::new()) }
    }

    /// Radar frames of the drive.
    pub fn frames(&self) -> usize {
        self.cfg.frames
    }

    /// The stamp of scan `k` (its file name).
    pub fn stamp(&self, k: usize) -> i64 {
        super::scan_stamp(&self.cfg, &self.setup, k)
    }

    /// Scan `k` rendered with `T_radar←world` perturbed on the left by ε at the scan's reference (file) time, the
    /// localizer's convention (`exp(ε^)·T_rm`), every azimuth's pose moved with it, and received with the
    /// recorded scan's speckle stream: at ε = 0 it is the recorded scan byte for byte.
    pub fn scan(&self, k: usize, eps: &Vec6) -> RadarPng {
        self.render(k, eps).png
    }

    /// Scan `k` at ε received `draws` times, each with its own speckle stream (none of them the recorded one):
    /// samples of what the radar could have recorded there, whose mean after preprocessing is the best
    /// prediction of the recorded scan in the least-squares sense.
    pub fn draws(&self, k: usize, eps: &Vec6, draws: usize) -> Vec<RadarPng> {
        self.receive_draws(k, &self.render(k, eps), draws)
    }

    /// [`Oracle::draws`] at one render, or None when that render's recorded reception is not `recorded` byte for
    /// byte (the sequence was not written from this `sim.json` by this simulator).
    pub fn draws_checked(&self, k: usize, eps: &Vec6, draws: usize, recorded: &[u8]) -> Option<Vec<RadarPng>> {
        let scan = self.render(k, eps);
        if scan.png.power != recorded {
            return None;
        }
        Some(self.receive_draws(k, &scan, draws))
    }

    fn receive_draws(&self, k: usize, scan: &super::radar::SimulatedScan, draws: usize) -> Vec<RadarPng> {
        let total: Vec<f64> = scan.total.iter().map(|&p| p as f64).collect();
        let seed = self.cfg.seed ^ self.setup.t0_us as u64;
        (1..=draws as u64)
            .map(|d| RadarPng {
                power: super::radar::receive(
                    &self.cfg.radar,
                    &total,
                    scan.png.bins,
                    seed ^ d.wrapping_mul(DRAW_SALT),
                    k as u64,
                ),
                ..scan.png.clone()
            })
            .collect()
    }

    /// The drive's radar motion with scan `k`'s pose moved by ε at its reference time.
    fn moved(&self, k: usize, eps: &Vec6) -> Moved<'_> {
        let base = Motion { world: &self.world, drive: &self.setup.drive, t_vehicle_radar: self.t_vehicle_radar };
        let t_ref = base.pose(self.stamp(k));
        // T_local←radar' = T_local←radar · exp(−ε): the same as C·T_local←radar with C = T·exp(−ε)·T⁻¹.
        let c = t_ref * se3::se3_exp(&eps.map(|v| -v)) * t_ref.inverse();
        Moved { base, c }
    }

    /// [`Oracle::scan`] with what produced it (the clean power, the per-azimuth poses).
    pub fn render(&self, k: usize, eps: &Vec6) -> super::radar::SimulatedScan {
        let moved = self.moved(k, eps);
        super::radar_scan(&self.cfg, &self.cfg.radar, &self.world, &self.setup, &self.static_scene, &moved, k, 0)
    }

    /// [`Oracle::draws`] with the beam's sub-rays drawn anew for every draw, not only the speckle. The recorded
    /// scan integrates the beam with 9 × 22 jittered sub-rays an azimuth, so its ground return is a few dozen
    /// range-spread bumps at the sub-rays' hits; [`Oracle::draws`] shares those sub-rays, and its prediction at
    /// ε = 0 has the bumps where the scan has them, which no forward model of the physics could know. The mean
    /// of these draws is the beam's integral instead (slower: one ray-traced render a draw).
    pub fn draws_resampled(&self, k: usize, eps: &Vec6, draws: usize) -> Vec<RadarPng> {
        let moved = self.moved(k, eps);
        (1..=draws as u64)
            .map(|d| {
                let salt = d.wrapping_mul(JITTER_SALT);
                let (cfg, world, setup) = (&self.cfg, &self.world, &self.setup);
                super::radar_scan(cfg, &cfg.radar, world, setup, &self.static_scene, &moved, k, salt).png
            })
            .collect()
    }

    /// [`Oracle::draws_resampled`] received without speckle: each draw's power arriving at the receiver plus the
    /// noise floor's mean, so the draws differ by their sub-rays alone. Two poses' draws of the same number share
    /// their sub-rays; the change between them is the beam integral's change, sampled (the speckle of a
    /// reception does not move with a return that shifts in range, so a speckled draw's change is mostly noise).
    pub fn expected_draws_resampled(&self, k: usize, eps: &Vec6, draws: usize) -> Vec<RadarPng> {
        let moved = self.moved(k, eps);
        let quiet = super::radar::RadarConfig { speckle: false, ..self.cfg.radar };
        (1..=draws as u64)
            .map(|d| {
                let salt = d.wrapping_mul(JITTER_SALT);
                let (cfg, world, setup) = (&self.cfg, &self.world, &self.setup);
                let scan = super::radar_scan(cfg, &cfg.radar, world, setup, &self.static_scene, &moved, k, salt);
                let total: Vec<f64> = scan.total.iter().map(|&p| p as f64).collect();
                RadarPng { power: super::radar::receive(&quiet, &total, scan.png.bins, 0, k as u64), ..scan.png }
            })
            .collect()
    }
}

/// The drive's radar in another static world ([`Oracle::on_mesh`]).
pub struct OnMesh<'a> {
    oracle: &'a Oracle,
    scene: Scene,
}

impl OnMesh<'_> {
    /// Scan `k` at ε in this world received `draws` times, as [`Oracle::draws`] (`resampled`: as
    /// [`Oracle::draws_resampled`]).
    pub fn draws(&self, k: usize, eps: &Vec6, draws: usize, resampled: bool) -> Vec<RadarPng> {
        let o = self.oracle;
        let moved = o.moved(k, eps);
        let radar = &o.cfg.radar;
        let t_start = o.setup.t0_us + k as i64 * radar.scan_period_us();
        let seed = o.cfg.seed ^ o.setup.t0_us as u64;
        let render =
            |salt: u64| super::radar::simulate_scan(radar, &[&self.scene], &moved, t_start, k as u64, seed ^ salt);
        match resampled {
            false => o.receive_draws(k, &render(0), draws),
            true => (1..=draws as u64).map(|d| render(d.wrapping_mul(JITTER_SALT)).png).collect(),
        }
    }
}

/// Spreads the draw number over the seed's bits.
const DRAW_SALT: u64 = 0x9E37_79B9_7F4A_7C15;
/// The same for the sub-rays' draws ([`Oracle::draws_resampled`]).
const JITTER_SALT: u64 = 0xC2B2_AE3D_27D4_EB4F;
