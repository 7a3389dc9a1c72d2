//! Vehicle motion along the road: speed profile, lane offset, and attitude from the terrain plus suspension;
//! the sensor rig; other traffic.

use super::rng::Rng;
use super::world::{MaterialMesh, Route, World};
use crate::se3;
use glam::{DMat3, DMat4, DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// How one drive moves along the road.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct DriveConfig {
    /// Mean lateral offset from the centreline, m (positive left; −1.9 is the right lane).
    pub lane_offset_m: f64,
    /// Amplitude of slow lateral wander within the lane, m.
    pub wander_m: f64,
    /// Road arc length where the drive starts, m.
    pub start_s_m: f64,
    /// Lateral acceleration the driver accepts in curves, m/s².
    pub max_lateral_accel: f64,
    /// Suspension roll and pitch amplitudes, degrees.
    pub suspension_deg: f64,
    /// Suspension heave amplitude, m.
    pub heave_m: f64,
}

impl Default for DriveConfig {
    fn default() -> Self {
        DriveConfig {
            lane_offset_m: -1.9,
            wander_m: 0.15,
            start_s_m: 20.0,
            max_lateral_accel: 2.0,
            suspension_deg: 0.25,
            heave_m: 0.01,
        }
    }
}

/// A drive: arc length over time, sampled every 10 ms, and the lateral offset law.
#[derive(Clone, Debug)]
pub struct Drive {
    /// Time of sample 0, µs.
    pub t0_us: i64,
    dt_s: f64,
    s: Vec<f64>,
    cfg: DriveConfig,
    phases: [f64; 6],
    /// The lane wander runs on arc length (10 m of road a "second") rather than time: a followed recording
    /// stops, and a stopped vehicle does not drift sideways.
    wander_on_arc: bool,
}

impl Drive {
    /// Plans a drive of `duration_s` starting at `t0_us`.
    pub fn plan(world: &World, cfg: DriveConfig, t0_us: i64, duration_s: f64, seed: u64) -> Drive {
        let phases = Drive::phases(seed, t0_us);
        let (vmin, vmax) = world.route.speed_range();
        let cruise = |s: f64| vmin + (vmax - vmin) * (0.5 + 0.5 * (s / 180.0 + phases[0]).sin());
        let curvature = |s: f64| {
            let h = |x: f64| world.road.heading(x);
            let mut d = h(s + 6.0) - h(s - 6.0);
            d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            (d / 12.0).abs()
        };
        let dt = 0.01;
        let n = (duration_s / dt).ceil() as usize + 2;
        let mut s = Vec::with_capacity(n);
        let mut pos = cfg.start_s_m;
        let mut v = cruise(pos).min((cfg.max_lateral_accel / curvature(pos).max(1e-6)).sqrt());
        for _ in 0..n {
            s.push(pos);
            // Look ahead so the driver slows before curves.
            let ahead = (0..5).map(|k| curvature(pos + 8.0 * k as f64)).fold(0.0, f64::max);
            let target = cruise(pos).min((cfg.max_lateral_accel / ahead.max(1e-6)).sqrt()).clamp(5.0, 25.0);
            let a = ((target - v) / 2.0).clamp(-2.5, 1.5);
            v = (v + a * dt).clamp(4.0, 25.0);
            pos += v * dt;
        }
        Drive { t0_us, dt_s: dt, s, cfg, phases, wander_on_arc: false }
    }

    /// A drive whose arc length over time is `profile(t s)` (a recorded speed profile), plus `cfg.start_s_m`;
    /// lateral offset, wander and suspension as [`Drive::plan`]'s.
    pub fn follow(cfg: DriveConfig, t0_us: i64, duration_s: f64, seed: u64, profile: &dyn Fn(f64) -> f64) -> Drive {
        let phases = Drive::phases(seed, t0_us);
        let dt = 0.01;
        let n = (duration_s / dt).ceil() as usize + 2;
        let s = (0..n).map(|i| cfg.start_s_m + profile(i as f64 * dt)).collect();
        Drive { t0_us, dt_s: dt, s, cfg, phases, wander_on_arc: true }
    }

    /// Phases of the drive's cruise speed, lane wander and suspension, from its seed and start.
    fn phases(seed: u64, t0_us: i64) -> [f64; 6] {
        let mut rng = Rng::derive(seed, 0xD21E, t0_us as u64);
        std::array::from_fn(|_| rng.range(0.0, std::f64::consts::TAU))
    }

    /// Road arc length needed for a drive of `duration_s` on `route` (upper bound).
    pub fn road_needed(route: Route, cfg: &DriveConfig, duration_s: f64) -> f64 {
        cfg.start_s_m + route.speed_range().1 * duration_s + 60.0
    }

    fn t_s(&self, t_us: i64) -> f64 {
        (t_us - self.t0_us) as f64 * 1e-6
    }

    /// Arc length at time `t_us`.
    pub fn arc_length(&self, t_us: i64) -> f64 {
        let f = (self.t_s(t_us) / self.dt_s).clamp(0.0, (self.s.len() - 2) as f64);
        let i = f.floor() as usize;
        self.s[i] + (self.s[i + 1] - self.s[i]) * (f - i as f64)
    }

    fn lateral(&self, t: f64) -> f64 {
        let p = &self.phases;
        self.cfg.lane_offset_m + self.cfg.wander_m * ((t / 7.0 + p[1]).sin() + 0.5 * (t / 2.3 + p[2]).sin())
    }

    /// `T_local_vehicle` at `t_us`: vehicle frame x forward, y left, z up, origin on the ground under the rear
    /// axle.
    pub fn vehicle_pose(&self, world: &World, t_us: i64) -> DMat4 {
        let t = self.t_s(t_us);
        let s = self.arc_length(t_us);
        let on_arc = |t_us: i64| 0.1 * self.arc_length(t_us);
        let lat = self.lateral(if self.wander_on_arc { on_arc(t_us) } else { t });
        let (p2, tan) = world.road.at(s);
        let normal2 = DVec2::new(-tan.y, tan.x);
        let xy = p2 + normal2 * lat;
        // Heading follows the road plus the lane drift.
        let ds = (self.arc_length(t_us + 10_000) - self.arc_length(t_us - 10_000)).max(1e-3);
        let dlat = if self.wander_on_arc {
            self.lateral(on_arc(t_us + 10_000)) - self.lateral(on_arc(t_us - 10_000))
        } else {
            self.lateral(t + 0.01) - self.lateral(t - 0.01)
        };
        let yaw = tan.y.atan2(tan.x) + (dlat / ds).atan();
        // Attitude: the terrain plane under the vehicle, then suspension.
        let up = world.terrain.normal(xy.x, xy.y);
        let fwd_flat = DVec3::new(yaw.cos(), yaw.sin(), 0.0);
        let x_axis = (fwd_flat - up * fwd_flat.dot(up)).normalize();
        let y_axis = up.cross(x_axis);
        let c_terrain = DMat3::from_cols(x_axis, y_axis, up);
        let a = self.cfg.suspension_deg.to_radians();
        let p = &self.phases;
        let roll = a * (std::f64::consts::TAU * 1.1 * t + p[3]).sin();
        let pitch = 0.8 * a * (std::f64::consts::TAU * 1.4 * t + p[4]).sin();
        let c = c_terrain * DMat3::from_rotation_x(roll) * DMat3::from_rotation_y(pitch);
        let z = world.terrain.height(xy.x, xy.y) + self.cfg.heave_m * (std::f64::consts::TAU * 2.0 * t + p[5]).sin();
        se3::from_rt(c, DVec3::new(xy.x, xy.y, z))
    }

    /// Velocity of a frame rigidly attached at `t_vehicle_sensor`, in that sensor frame, by central differences.
    pub fn sensor_velocity(&self, world: &World, t_vehicle_sensor: &DMat4, t_us: i64) -> (DVec3, DVec3) {
        let h = 1_000;
        let a = self.vehicle_pose(world, t_us - h) * *t_vehicle_sensor;
        let b = self.vehicle_pose(world, t_us + h) * *t_vehicle_sensor;
        let mid = self.vehicle_pose(world, t_us) * *t_vehicle_sensor;
        let dt = 2.0 * h as f64 * 1e-6;
        let v_local = (se3::translation(&b) - se3::translation(&a)) / dt;
        let v = se3::rotation(&mid).transpose() * v_local;
        let w = se3::so3_log(se3::rotation(&a).transpose() * se3::rotation(&b)) / dt;
        (v, w)
    }
}

/// Sensor extrinsics of the simulated platform, modelled on Boreas.
#[derive(Clone, Copy, Debug)]
pub struct Rig {
    /// Lidar on the roof: x forward, y left, z up.
    pub t_vehicle_lidar: DMat4,
    /// Boreas' radar calibration: x forward, y right, z down, ≈2.25° yaw, 0.21 m offset.
    pub t_radar_lidar: DMat4,
    /// Applanix frame: x right, y forward, z up (as Boreas, where pyboreas reads y as longitudinal).
    pub t_applanix_lidar: DMat4,
}

impl Default for Rig {
    fn default() -> Self {
        let t_radar_lidar = se3::rows4([
            [0.9992278543886064, 0.03928988437170594, 0.0, 0.0],
            [0.03928988437170594, -0.9992278543886064, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.21],
            [0.0, 0.0, 0.0, 1.0],
        ]);
        // C_applanix_lidar maps lidar x (forward) to applanix y, lidar y (left) to applanix −x.
        let c_al = se3::rows3([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        Rig {
            t_vehicle_lidar: se3::from_rt(DMat3::IDENTITY, DVec3::new(0.6, 0.0, 1.95)),
            t_radar_lidar,
            t_applanix_lidar: se3::from_rt(c_al, DVec3::new(0.0, 0.0, -0.3)),
        }
    }
}

impl Rig {
    pub fn t_vehicle_radar(&self) -> DMat4 {
        self.t_vehicle_lidar * se3::inverse(&self.t_radar_lidar)
    }
}

/// Other vehicles driving the road (present in repeat drives, never in the map).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Traffic {
    /// (arc length at t0 m, speed m/s signed along the road, lateral offset m, length m).
    pub cars: Vec<[f64; 4]>,
    pub t0_us: i64,
}

impl Traffic {
    pub fn generate(world: &World, count: usize, around_s: f64, t0_us: i64, seed: u64) -> Traffic {
        let mut rng = Rng::derive(seed, 0x7AFF, t0_us as u64);
        let cars = (0..count)
            .map(|_| {
                let oncoming = rng.chance(0.6);
                let speed = rng.range(7.0, 14.0);
                let s0 = around_s + rng.range(20.0, 250.0);
                let lat = if oncoming { 1.9 } else { -1.9 };
                [s0, if oncoming { -speed } else { speed * 0.8 }, lat, rng.range(4.0, 5.0)]
            })
            .filter(|c| c[0] < world.road.length() - 10.0)
            .collect();
        Traffic { cars, t0_us }
    }

    /// Meshes of the cars at `t_us` and the world velocity of each triangle's car.
    pub fn at(&self, world: &World, t_us: i64) -> (MaterialMesh, Vec<DVec3>) {
        let t = (t_us - self.t0_us) as f64 * 1e-6;
        let mut mesh = MaterialMesh::default();
        let mut vel = Vec::new();
        for c in &self.cars {
            let s = (c[0] + c[1] * t).clamp(1.0, world.road.length() - 1.0);
            let (p, yaw) = world.ground_point(s, c[2]);
            let before = mesh.material.len();
            super::world::car(&mut mesh, p, yaw, c[3]);
            let v = DVec3::new(yaw.cos(), yaw.sin(), 0.0) * c[1];
            vel.extend(std::iter::repeat_n(v, mesh.material.len() - before));
        }
        (mesh, vel)
    }
}
