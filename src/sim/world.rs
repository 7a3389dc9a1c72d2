//! Procedural worlds: a heightfield terrain, a road, and objects along it, as one triangle mesh with a material
//! per triangle. Everything is in a local metric frame (x east, y north, z up) near the origin; the ENU offset is
//! added only when poses are written.

use super::rng::Rng;
use crate::mesh::TriangleMesh;
use glam::{DVec2, DVec3, Vec3};
use serde::{Deserialize, Serialize};

/// Which kind of world to generate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Route {
    Suburbs,
    Industrial,
    Regional,
    Farm,
}

impl Route {
    pub fn name(self) -> &'static str {
        match self {
            Route::Suburbs => "suburbs",
            Route::Industrial => "industrial",
            Route::Regional => "regional",
            Route::Farm => "farm",
        }
    }

    /// Typical cruising speed range, m/s.
    pub fn speed_range(self) -> (f64, f64) {
        match self {
            Route::Suburbs => (8.0, 13.0),
            Route::Industrial => (6.0, 11.0),
            Route::Regional => (19.0, 25.0),
            Route::Farm => (12.0, 18.0),
        }
    }
}

/// How a surface scatters radar and lidar.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Material {
    pub name: &'static str,
    /// Diffuse radar reflectivity (for the ground: γ of the constant-γ clutter model).
    pub radar_diffuse: f64,
    /// Exponent on cos(incidence) of the diffuse term: 1 is Lambertian, 0 the constant-γ ground.
    pub diffuse_exp: f64,
    /// Specular radar reflectivity and its lobe exponent on cos(incidence).
    pub radar_specular: f64,
    pub specular_exp: f64,
    /// Lidar reflectivity in [0, 1].
    pub lidar_reflectivity: f64,
    /// Whether this is terrain (the multipath mirror and ground returns).
    pub is_ground: bool,
    /// Mean depth below the surface that radar echoes come from, m: rough surfaces and vegetation return from
    /// a volume, which thickens and speckles their returns.
    pub volume_depth_m: f64,
}

impl Material {
    /// Radar backscatter per unit solid angle for incidence cosine `cos_i` (the footprint factor included).
    pub fn radar_backscatter(&self, cos_i: f64) -> f64 {
        let c = cos_i.clamp(1e-3, 1.0);
        self.radar_diffuse * c.powf(self.diffuse_exp) + self.radar_specular * c.powf(self.specular_exp)
    }
}

/// `radar` is (diffuse, diffuse exponent, specular, specular exponent).
const fn mat(name: &'static str, radar: [f64; 4], lidar: f64, ground: bool, depth: f64) -> Material {
    let [d, de, s, se] = radar;
    Material {
        volume_depth_m: depth,
        name,
        radar_diffuse: d,
        diffuse_exp: de,
        radar_specular: s,
        specular_exp: se,
        lidar_reflectivity: lidar,
        is_ground: ground,
    }
}

/// The material table; objects refer to it by index.
pub const MATERIALS: [Material; 11] = [
    mat("grass", [0.15, 0.0, 0.0, 1.0], 0.35, true, 0.05),
    mat("asphalt", [0.012, 0.0, 0.0, 1.0], 0.12, true, 0.02),
    mat("wall", [0.3, 1.0, 1.2, 20.0], 0.55, false, 0.12),
    mat("roof", [0.2, 1.0, 0.6, 20.0], 0.3, false, 0.1),
    mat("car", [0.5, 1.0, 3.0, 8.0], 0.6, false, 0.25),
    mat("metal", [0.5, 1.0, 2.5, 6.0], 0.7, false, 0.05),
    mat("wood", [0.2, 1.0, 0.3, 10.0], 0.45, false, 0.08),
    mat("foliage", [0.45, 0.3, 0.0, 1.0], 0.4, false, 0.8),
    mat("curb", [0.25, 1.0, 0.5, 10.0], 0.5, false, 0.05),
    mat("hedge", [0.4, 0.3, 0.0, 1.0], 0.35, false, 0.5),
    mat("guardrail", [0.4, 1.0, 3.0, 30.0], 0.8, false, 0.05),
];

pub const GRASS: u16 = 0;
pub const ASPHALT: u16 = 1;
pub const WALL: u16 = 2;
pub const ROOF: u16 = 3;
pub const CAR: u16 = 4;
pub const METAL: u16 = 5;
pub const WOOD: u16 = 6;
pub const FOLIAGE: u16 = 7;
pub const CURB: u16 = 8;
pub const HEDGE: u16 = 9;
pub const GUARDRAIL: u16 = 10;

/// Whether an object stays, may change between drives, or moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Permanence {
    Static,
    Changeable,
    Dynamic,
}

/// A placed object: a footprint frame on the terrain and its parts.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Object {
    pub kind: String,
    pub permanence: Permanence,
    /// Centre of the footprint (local frame, on the terrain) and heading of its long axis.
    pub position: [f64; 3],
    pub heading: f64,
    /// Road arc length and lateral offset it was placed at.
    pub s: f64,
    pub lateral: f64,
}

/// A mesh with one material index per triangle.
#[derive(Clone, Debug, Default)]
pub struct MaterialMesh {
    pub mesh: TriangleMesh,
    pub material: Vec<u16>,
}

impl MaterialMesh {
    pub fn append(&mut self, other: &MaterialMesh) {
        self.mesh.append(&other.mesh);
        self.material.extend_from_slice(&other.material);
    }

    fn push_tri(&mut self, a: DVec3, b: DVec3, c: DVec3, m: u16) {
        let base = self.mesh.vertices.len() as u32;
        self.mesh.vertices.extend([a.as_vec3(), b.as_vec3(), c.as_vec3()]);
        self.mesh.triangles.push([base, base + 1, base + 2]);
        self.material.push(m);
    }

    fn push_quad(&mut self, a: DVec3, b: DVec3, c: DVec3, d: DVec3, m: u16) {
        self.push_tri(a, b, c, m);
        self.push_tri(a, c, d, m);
    }

    /// A flat square of ground at z = 0, `half` metres from the origin to each edge.
    pub fn flat_ground(half: f64, m: u16) -> MaterialMesh {
        let mut g = MaterialMesh::default();
        let h = half;
        g.push_quad(DVec3::new(-h, -h, 0.0), DVec3::new(h, -h, 0.0), DVec3::new(h, h, 0.0), DVec3::new(-h, h, 0.0), m);
        g
    }

    /// An oriented box: centre of the bottom face `c`, heading `yaw`, size (length, width, height).
    pub fn add_box(&mut self, c: DVec3, yaw: f64, size: DVec3, m: u16) {
        let (s, co) = yaw.sin_cos();
        let fwd = DVec3::new(co, s, 0.0) * (size.x / 2.0);
        let left = DVec3::new(-s, co, 0.0) * (size.y / 2.0);
        let up = DVec3::Z * size.z;
        let p = |i: f64, j: f64, k: f64| c + fwd * i + left * j + up * k;
        let v = [
            p(-1., -1., 0.),
            p(1., -1., 0.),
            p(1., 1., 0.),
            p(-1., 1., 0.),
            p(-1., -1., 1.),
            p(1., -1., 1.),
            p(1., 1., 1.),
            p(-1., 1., 1.),
        ];
        for [a, b, cc, d] in [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]] {
            self.push_quad(v[a], v[b], v[cc], v[d], m);
        }
    }

    /// A vertical cylinder (open at the bottom).
    pub fn add_cylinder(&mut self, c: DVec3, radius: f64, height: f64, segments: usize, m: u16) {
        for k in 0..segments {
            let a0 = k as f64 / segments as f64 * std::f64::consts::TAU;
            let a1 = (k + 1) as f64 / segments as f64 * std::f64::consts::TAU;
            let p0 = c + DVec3::new(a0.cos(), a0.sin(), 0.0) * radius;
            let p1 = c + DVec3::new(a1.cos(), a1.sin(), 0.0) * radius;
            let up = DVec3::Z * height;
            self.push_quad(p0, p1, p1 + up, p0 + up, m);
            self.push_tri(c + up, p0 + up, p1 + up, m);
        }
    }

    /// An ellipsoidal blob (tree crown, bush) from a UV sphere with 6 × 8 facets.
    pub fn add_blob(&mut self, c: DVec3, radii: DVec3, m: u16) {
        let (nu, nv) = (8usize, 6usize);
        let pt = |i: usize, j: usize| {
            let u = i as f64 / nu as f64 * std::f64::consts::TAU;
            let v = j as f64 / nv as f64 * std::f64::consts::PI;
            c + DVec3::new(v.sin() * u.cos() * radii.x, v.sin() * u.sin() * radii.y, v.cos() * radii.z)
        };
        for i in 0..nu {
            for j in 0..nv {
                let (a, b, cc, d) = (pt(i, j), pt(i + 1, j), pt(i + 1, j + 1), pt(i, j + 1));
                if j == 0 {
                    self.push_tri(a, cc, d, m);
                } else if j == nv - 1 {
                    self.push_tri(a, b, cc, m);
                } else {
                    self.push_quad(a, b, cc, d, m);
                }
            }
        }
    }

    /// A gable roof prism over a box footprint, starting at height `z0` above `c`.
    pub fn add_gable(&mut self, c: DVec3, yaw: f64, size: DVec3, z0: f64, rise: f64, m: u16) {
        let (s, co) = yaw.sin_cos();
        let fwd = DVec3::new(co, s, 0.0) * (size.x / 2.0);
        let left = DVec3::new(-s, co, 0.0) * (size.y / 2.0);
        let base = c + DVec3::Z * z0;
        let ridge = DVec3::Z * rise;
        let (a, b, cc, d) = (base - fwd - left, base + fwd - left, base + fwd + left, base - fwd + left);
        let (r0, r1) = (base - fwd + ridge, base + fwd + ridge);
        self.push_quad(a, b, r1, r0, m);
        self.push_quad(d, cc, r1, r0, m);
        self.push_tri(a, d, r0, WALL);
        self.push_tri(b, cc, r1, WALL);
    }
}

/// Terrain height as a sum of sinusoids (deterministic from the seed).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Terrain {
    /// (amplitude m, wavelength m, direction rad, phase rad) per component.
    pub waves: Vec<[f64; 4]>,
}

impl Terrain {
    fn generate(route: Route, rng: &mut Rng) -> Terrain {
        let (amp, lambda, n) = match route {
            Route::Suburbs => (0.6, 260.0, 3),
            Route::Industrial => (0.25, 400.0, 2),
            Route::Regional => (1.2, 420.0, 3),
            // Rolling fields: slopes of several degrees, so the vehicle really rolls and pitches.
            Route::Farm => (1.7, 190.0, 4),
        };
        let waves = (0..n)
            .map(|k| {
                let scale = 1.0 / (1.0 + 0.6 * k as f64);
                [
                    amp * scale * rng.range(0.7, 1.0),
                    lambda * scale.sqrt() * rng.range(0.8, 1.2),
                    rng.range(0.0, 6.3),
                    rng.range(0.0, 6.3),
                ]
            })
            .collect();
        Terrain { waves }
    }

    pub fn height(&self, x: f64, y: f64) -> f64 {
        self.waves
            .iter()
            .map(|[a, l, dir, ph]| {
                let u = x * dir.cos() + y * dir.sin();
                a * (std::f64::consts::TAU * u / l + ph).sin()
            })
            .sum()
    }

    /// Upward unit normal.
    pub fn normal(&self, x: f64, y: f64) -> DVec3 {
        let e = 0.05;
        let dx = (self.height(x + e, y) - self.height(x - e, y)) / (2.0 * e);
        let dy = (self.height(x, y + e) - self.height(x, y - e)) / (2.0 * e);
        DVec3::new(-dx, -dy, 1.0).normalize()
    }
}

/// The road centreline, sampled every metre.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Road {
    pub points: Vec<[f64; 2]>,
    pub step: f64,
    /// Half-width of the paved road, m.
    pub half_width: f64,
}

impl Road {
    fn generate(route: Route, length: f64, rng: &mut Rng) -> Road {
        let step = 1.0;
        let mut pts = vec![[0.0, 0.0]];
        let mut heading = rng.range(-0.3, 0.3);
        let mut p = DVec2::ZERO;
        let mut curvature = 0.0;
        let mut left_in_segment = 0.0;
        let mut travelled = 0.0;
        while travelled < length {
            if left_in_segment <= 0.0 {
                // Alternate straights and arcs, with route-typical radii.
                let straight = curvature != 0.0 || rng.chance(0.3);
                let (rmin, rmax, amin, amax, lmin, lmax) = match route {
                    Route::Suburbs => (25.0, 60.0, 0.9, 1.7, 60.0, 180.0),
                    Route::Industrial => (20.0, 40.0, 1.4, 1.7, 80.0, 220.0),
                    Route::Regional => (400.0, 1500.0, 0.2, 0.6, 300.0, 900.0),
                    Route::Farm => (120.0, 400.0, 0.3, 0.9, 150.0, 400.0),
                };
                if straight {
                    curvature = 0.0;
                    left_in_segment = rng.range(lmin, lmax);
                } else {
                    let r = rng.range(rmin, rmax);
                    let angle = rng.range(amin, amax);
                    curvature = if rng.chance(0.5) { 1.0 / r } else { -1.0 / r };
                    left_in_segment = r * angle;
                }
            }
            heading += curvature * step;
            p += DVec2::new(heading.cos(), heading.sin()) * step;
            pts.push([p.x, p.y]);
            travelled += step;
            left_in_segment -= step;
        }
        Road { points: pts, step, half_width: Road::half_width_for(route) }
    }

    /// Half-width of the paved road on `route`, m.
    pub fn half_width_for(route: Route) -> f64 {
        if route == Route::Regional { 5.5 } else { 4.0 }
    }

    pub fn length(&self) -> f64 {
        (self.points.len() - 1) as f64 * self.step
    }

    /// Point and unit tangent at arc length `s` (clamped to the road).
    pub fn at(&self, s: f64) -> (DVec2, DVec2) {
        let n = self.points.len();
        let f = (s / self.step).clamp(0.0, (n - 2) as f64);
        let i = f.floor() as usize;
        let t = f - i as f64;
        let a = DVec2::from(self.points[i]);
        let b = DVec2::from(self.points[i + 1]);
        let p = a + (b - a) * t;
        // Smooth tangent: blend neighbouring segment directions.
        let dir = |k: usize| {
            let k = k.min(n - 2);
            (DVec2::from(self.points[k + 1]) - DVec2::from(self.points[k])).normalize()
        };
        let tan = (dir(i) * (1.0 - t) + dir(i + 1) * t).normalize();
        (p, tan)
    }

    /// Heading of the tangent at `s`.
    pub fn heading(&self, s: f64) -> f64 {
        let (_, t) = self.at(s);
        t.y.atan2(t.x)
    }

    /// Distance from `p` to the centreline (coarse: nearest sample).
    pub fn distance(&self, p: DVec2) -> f64 {
        self.points.iter().map(|q| p.distance_squared(DVec2::from(*q))).fold(f64::INFINITY, f64::min).sqrt()
    }
}

/// A generated world.
#[derive(Clone, Debug)]
pub struct World {
    pub route: Route,
    pub seed: u64,
    pub terrain: Terrain,
    pub road: Road,
    pub objects: Vec<Object>,
    /// Terrain and static objects.
    pub static_mesh: MaterialMesh,
    /// One mesh per changeable object, in `objects` order (index into `objects` alongside).
    pub changeable: Vec<(usize, MaterialMesh)>,
}

/// Parameters of world generation.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct WorldConfig {
    /// Terrain grid spacing, m. Default 2.5.
    pub terrain_step_m: f64,
    /// Terrain extends this far from the road, m. Default 140.
    pub terrain_margin_m: f64,
    /// Farm roads: a pole line and fence lines (see `World::place_rural_roadside`). Default true; false gives
    /// farm roads with a fence post every ≈ 75 m and little else in radar range (one of the shipped model's
    /// training worlds is such a farm).
    pub rural_roadside: bool,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig { terrain_step_m: 2.5, terrain_margin_m: 140.0, rural_roadside: true }
    }
}

impl World {
    /// Generates a world with a road of at least `road_length` m.
    pub fn generate(route: Route, seed: u64, road_length: f64, cfg: &WorldConfig) -> World {
        let mut rng = Rng::derive(seed, 0x5EED, route as u64);
        let terrain = Terrain::generate(route, &mut rng);
        let road = Road::generate(route, road_length, &mut rng);
        World::build(route, seed, terrain, road, rng, cfg)
    }

    /// Generates a world of `route`'s kind around a given road (a recorded path, see [`super::recorded`]).
    pub fn generate_along(route: Route, seed: u64, road: Road, cfg: &WorldConfig) -> World {
        let mut rng = Rng::derive(seed, 0x5EED, route as u64);
        let terrain = Terrain::generate(route, &mut rng);
        World::build(route, seed, terrain, road, rng, cfg)
    }

    fn build(route: Route, seed: u64, terrain: Terrain, road: Road, mut rng: Rng, cfg: &WorldConfig) -> World {
        let mut world = World {
            route,
            seed,
            terrain,
            road,
            objects: Vec::new(),
            static_mesh: MaterialMesh::default(),
            changeable: Vec::new(),
        };
        world.static_mesh = world.terrain_mesh(cfg);
        world.place_objects(&mut rng);
        if route == Route::Farm && cfg.rural_roadside {
            // Its own stream, so the objects above stay those of earlier versions of the generator.
            world.place_rural_roadside(&mut Rng::derive(seed, 0xF00D, route as u64));
        }
        world
    }

    /// What lines a rural road besides fields: a pole line on one side (wooden poles every 35–50 m, 5–7 m off
    /// the road edge, 9–12 m tall with a cross-arm) and fence lines along a third of the field edges (posts every
    /// 3–4 m; the wire is invisible to both sensors). Without them a simulated farm road held a post every ≈ 75 m
    /// and little else within radar range.
    fn place_rural_roadside(&mut self, rng: &mut Rng) {
        let len = self.road.length();
        let hw = self.road.half_width;
        let pole_side = if rng.chance(0.5) { 1.0 } else { -1.0 };
        let mut s = rng.range(5.0, 40.0);
        while s < len - 5.0 {
            let (h, lat) = (rng.range(9.0, 12.0), hw + rng.range(5.0, 7.0));
            self.place_object("utility pole", Permanence::Static, s, pole_side * lat, 0.5, &|m, p, yaw| {
                m.add_cylinder(p - DVec3::Z * 0.5, 0.15, h + 0.5, 8, WOOD);
                m.add_box(p + DVec3::Z * (h - 0.6), yaw, DVec3::new(0.12, 2.4, 0.12), WOOD);
            });
            s += rng.range(35.0, 50.0);
        }
        for side in [-1.0f64, 1.0] {
            let mut s = 3.0;
            let lat = hw + rng.range(3.5, 5.0);
            while s < len - 3.0 {
                // A fence runs along this side's 150 m stretch with probability 1/3, the same for all its posts.
                let stretch = (s / 150.0).floor() as u64;
                let fenced = Rng::derive(self.seed, 0xFE7CE, stretch * 2 + (side > 0.0) as u64).chance(1.0 / 3.0);
                if fenced {
                    self.place_object("fence post", Permanence::Static, s, side * lat, 0.3, &|m, p, _| {
                        m.add_cylinder(p - DVec3::Z * 0.2, 0.07, 1.4, 6, WOOD);
                    });
                }
                s += rng.range(3.0, 4.0);
            }
        }
    }

    /// The terrain as a grid over the road's surroundings; cells near the centreline are asphalt.
    fn terrain_mesh(&self, cfg: &WorldConfig) -> MaterialMesh {
        let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
        for p in &self.road.points {
            lo = lo.min(DVec2::from(*p));
            hi = hi.max(DVec2::from(*p));
        }
        let m = cfg.terrain_margin_m;
        let (lo, hi) = (lo - DVec2::splat(m), hi + DVec2::splat(m));
        let step = cfg.terrain_step_m;
        let nx = ((hi.x - lo.x) / step).ceil() as usize + 1;
        let ny = ((hi.y - lo.y) / step).ceil() as usize + 1;
        // Distance to the road per grid vertex, from a coarse spatial hash of centreline samples.
        let cell = 20.0;
        let mut buckets: std::collections::HashMap<(i64, i64), Vec<DVec2>> = Default::default();
        for p in &self.road.points {
            let q = DVec2::from(*p);
            buckets.entry(((q.x / cell).floor() as i64, (q.y / cell).floor() as i64)).or_default().push(q);
        }
        let near_road = |p: DVec2, radius: f64| -> f64 {
            let (cx, cy) = ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
            let r = (radius / cell).ceil() as i64;
            let mut best = f64::INFINITY;
            for i in -r..=r {
                for j in -r..=r {
                    if let Some(v) = buckets.get(&(cx + i, cy + j)) {
                        for q in v {
                            best = best.min(p.distance_squared(*q));
                        }
                    }
                }
            }
            best.sqrt()
        };
        let mut mesh = MaterialMesh::default();
        let mut index = vec![u32::MAX; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let p = DVec2::new(lo.x + i as f64 * step, lo.y + j as f64 * step);
                if near_road(p, m + step * 2.0) <= m + step * 2.0 {
                    index[j * nx + i] = mesh.mesh.vertices.len() as u32;
                    mesh.mesh.vertices.push(Vec3::new(p.x as f32, p.y as f32, self.terrain.height(p.x, p.y) as f32));
                }
            }
        }
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let ids =
                    [index[j * nx + i], index[j * nx + i + 1], index[(j + 1) * nx + i + 1], index[(j + 1) * nx + i]];
                if ids.contains(&u32::MAX) {
                    continue;
                }
                let centre = DVec2::new(lo.x + (i as f64 + 0.5) * step, lo.y + (j as f64 + 0.5) * step);
                let m = if near_road(centre, self.road.half_width + step) <= self.road.half_width + 0.3 * step {
                    ASPHALT
                } else {
                    GRASS
                };
                mesh.mesh.triangles.push([ids[0], ids[1], ids[2]]);
                mesh.mesh.triangles.push([ids[0], ids[2], ids[3]]);
                mesh.material.extend([m, m]);
            }
        }
        mesh
    }

    /// Ground point at road arc length `s` and lateral offset `lat` (positive left).
    pub fn ground_point(&self, s: f64, lat: f64) -> (DVec3, f64) {
        let (p, t) = self.road.at(s);
        let q = p + DVec2::new(-t.y, t.x) * lat;
        (DVec3::new(q.x, q.y, self.terrain.height(q.x, q.y)), t.y.atan2(t.x))
    }

    /// Whether a footprint of radius `r` at `p` stays off the road (curves can bring the far side close).
    fn clear_of_road(&self, p: DVec3, r: f64) -> bool {
        self.road.distance(p.truncate()) > self.road.half_width + 0.5 + r
    }

    fn place_objects(&mut self, rng: &mut Rng) {
        let len = self.road.length();
        let hw = self.road.half_width;
        let mut s = 5.0;
        let route = self.route;
        // Curbs along suburban and industrial roads; guardrails on the regional highway.
        let mut k = 0.0;
        while k < len - 4.0 {
            for side in [-1.0, 1.0] {
                let (p, yaw) = self.ground_point(k + 2.0, side * (hw + 0.2));
                match route {
                    Route::Suburbs | Route::Industrial => {
                        self.static_mesh.add_box(p - DVec3::Z * 0.05, yaw, DVec3::new(4.05, 0.3, 0.2), CURB)
                    }
                    Route::Regional => {
                        let (p, yaw) = self.ground_point(k + 2.0, side * (hw + 1.0));
                        self.static_mesh.add_box(p + DVec3::Z * 0.45, yaw, DVec3::new(4.05, 0.08, 0.35), GUARDRAIL);
                        self.static_mesh.add_box(p, yaw, DVec3::new(0.15, 0.15, 0.8), METAL);
                    }
                    Route::Farm => {}
                }
            }
            k += 4.0;
        }
        while s < len - 5.0 {
            for side in [-1.0f64, 1.0] {
                self.place_at(rng, s, side);
            }
            s += match route {
                Route::Suburbs => rng.range(14.0, 24.0),
                Route::Industrial => rng.range(22.0, 40.0),
                Route::Regional => rng.range(35.0, 70.0),
                Route::Farm => rng.range(25.0, 50.0),
            };
        }
    }

    fn add_object(&mut self, object: Object, mesh: MaterialMesh) {
        let changeable = object.permanence == Permanence::Changeable;
        self.objects.push(object);
        if changeable {
            self.changeable.push((self.objects.len() - 1, mesh));
        } else {
            self.static_mesh.append(&mesh);
        }
    }

    /// An object on the ground at (`s`, `lateral`), built by `build(mesh, point, heading)`, unless it would stand
    /// within `radius` of the road.
    fn place_object(
        &mut self,
        kind: &str,
        permanence: Permanence,
        s: f64,
        lateral: f64,
        radius: f64,
        build: &dyn Fn(&mut MaterialMesh, DVec3, f64),
    ) {
        let (p, heading) = self.ground_point(s, lateral);
        if !self.clear_of_road(p, radius) {
            return;
        }
        let mut m = MaterialMesh::default();
        build(&mut m, p, heading);
        let object = Object { kind: kind.into(), permanence, position: p.to_array(), heading, s, lateral };
        self.add_object(object, m);
    }

    fn place_at(&mut self, rng: &mut Rng, s: f64, side: f64) {
        let hw = self.road.half_width;
        let place = |w: &mut World,
                     kind: &str,
                     perm: Permanence,
                     lat: f64,
                     radius: f64,
                     build: &dyn Fn(&mut MaterialMesh, DVec3, f64)| {
            w.place_object(kind, perm, s, side * lat, radius, build)
        };
        match self.route {
            Route::Suburbs => {
                let house = DVec3::new(rng.range(9.0, 14.0), rng.range(8.0, 11.0), rng.range(5.0, 7.5));
                let lat_house = rng.range(16.0, 24.0);
                let rise = rng.range(2.0, 3.5);
                place(self, "house", Permanence::Static, lat_house, house.x.max(house.y) / 2.0, &|m, p, yaw| {
                    m.add_box(p - DVec3::Z * 0.5, yaw, house + DVec3::Z * 0.5, WALL);
                    m.add_gable(p, yaw, house, house.z, rise, ROOF);
                });
                if rng.chance(0.6) {
                    let fence_len = rng.range(8.0, 14.0);
                    let hedge = rng.chance(0.4);
                    place(
                        self,
                        if hedge { "hedge" } else { "fence" },
                        Permanence::Static,
                        rng.range(9.0, 11.0),
                        1.0,
                        &|m, p, yaw| {
                            if hedge {
                                m.add_box(p - DVec3::Z * 0.3, yaw, DVec3::new(fence_len, 1.0, 1.8), HEDGE);
                            } else {
                                m.add_box(p - DVec3::Z * 0.3, yaw, DVec3::new(fence_len, 0.06, 1.5), WOOD);
                            }
                        },
                    );
                }
                if rng.chance(0.7) {
                    let (h, r) = (rng.range(3.0, 5.0), rng.range(2.0, 3.5));
                    place(self, "tree", Permanence::Static, rng.range(7.5, 13.0), r, &|m, p, _| tree(m, p, h, r));
                }
                if rng.chance(0.35) {
                    place(self, "pole", Permanence::Static, hw + 1.8, 0.3, &|m, p, _| {
                        m.add_cylinder(p - DVec3::Z * 0.3, 0.14, 8.5, 10, METAL)
                    });
                }
                if rng.chance(0.45) {
                    let len = rng.range(4.2, 4.9);
                    place(self, "parked car", Permanence::Changeable, hw + 1.3, 1.5, &|m, p, yaw| car(m, p, yaw, len));
                }
            }
            Route::Industrial => {
                if rng.chance(0.7) {
                    let b = DVec3::new(rng.range(25.0, 50.0), rng.range(20.0, 35.0), rng.range(8.0, 14.0));
                    let lat = rng.range(22.0, 35.0) + b.y / 2.0;
                    place(self, "warehouse", Permanence::Static, lat, b.x.max(b.y) / 2.0, &|m, p, yaw| {
                        m.add_box(p - DVec3::Z * 0.5, yaw, b + DVec3::Z * 0.5, WALL)
                    });
                } else {
                    let n = (rng.uniform() * 4.0) as usize + 1;
                    let lat = rng.range(14.0, 22.0);
                    let stack = rng.chance(0.5);
                    place(self, "containers", Permanence::Changeable, lat, 7.0, &|m, p, yaw| {
                        for i in 0..n {
                            let off = DVec3::new(-yaw.sin(), yaw.cos(), 0.0) * (i as f64 * 2.6);
                            m.add_box(p + off - DVec3::Z * 0.2, yaw, DVec3::new(12.2, 2.44, 2.8), METAL);
                            if stack && i % 2 == 0 {
                                m.add_box(p + off + DVec3::Z * 2.6, yaw, DVec3::new(12.2, 2.44, 2.6), METAL);
                            }
                        }
                    });
                }
                if rng.chance(0.5) {
                    place(self, "fence", Permanence::Static, rng.range(10.0, 12.0), 1.0, &|m, p, yaw| {
                        m.add_box(p - DVec3::Z * 0.3, yaw, DVec3::new(20.0, 0.05, 2.2), METAL)
                    });
                }
                if rng.chance(0.4) {
                    place(self, "pole", Permanence::Static, hw + 2.0, 0.3, &|m, p, _| {
                        m.add_cylinder(p - DVec3::Z * 0.3, 0.18, 10.0, 10, METAL)
                    });
                }
                if rng.chance(0.3) {
                    let len = rng.range(6.0, 9.0);
                    place(self, "parked truck", Permanence::Changeable, hw + 1.8, 3.0, &|m, p, yaw| {
                        m.add_box(p + DVec3::Z * 0.3, yaw, DVec3::new(len, 2.5, 3.0), CAR)
                    });
                }
            }
            Route::Regional => {
                if rng.chance(0.15) {
                    place(self, "sign", Permanence::Static, hw + 3.0, 1.5, &|m, p, yaw| {
                        m.add_cylinder(p - DVec3::Z * 0.3, 0.12, 5.5, 10, METAL);
                        m.add_box(
                            p + DVec3::Z * 4.0,
                            yaw + std::f64::consts::FRAC_PI_2,
                            DVec3::new(2.5, 0.08, 1.5),
                            METAL,
                        );
                    });
                }
                if rng.chance(0.45) {
                    let (h, r) = (rng.range(3.0, 6.0), rng.range(2.0, 4.0));
                    place(self, "tree", Permanence::Static, rng.range(14.0, 45.0), r, &|m, p, _| tree(m, p, h, r));
                }
                if rng.chance(0.08) {
                    let b = DVec3::new(rng.range(12.0, 25.0), rng.range(10.0, 20.0), rng.range(5.0, 9.0));
                    place(
                        self,
                        "building",
                        Permanence::Static,
                        rng.range(35.0, 70.0),
                        b.x.max(b.y) / 2.0,
                        &|m, p, yaw| m.add_box(p - DVec3::Z * 0.5, yaw, b + DVec3::Z * 0.5, WALL),
                    );
                }
            }
            Route::Farm => {
                if rng.chance(0.1) {
                    let b = DVec3::new(rng.range(15.0, 30.0), rng.range(10.0, 16.0), rng.range(5.0, 8.0));
                    let rise = rng.range(3.0, 5.0);
                    place(self, "barn", Permanence::Static, rng.range(25.0, 60.0), b.x.max(b.y) / 2.0, &|m, p, yaw| {
                        m.add_box(p - DVec3::Z * 0.8, yaw, b + DVec3::Z * 0.8, WOOD);
                        m.add_gable(p, yaw, b, b.z, rise, ROOF);
                    });
                }
                // Tree lines along stretches of the road.
                let phase = ((s / 150.0).floor() as u64 + (side > 0.0) as u64) % 3;
                if phase == 0 {
                    let (h, r) = (rng.range(4.0, 7.0), rng.range(2.5, 4.0));
                    place(self, "tree", Permanence::Static, rng.range(12.0, 16.0), r, &|m, p, _| tree(m, p, h, r));
                }
                if rng.chance(0.5) {
                    place(self, "fence post", Permanence::Static, hw + 4.0, 0.2, &|m, p, _| {
                        m.add_cylinder(p - DVec3::Z * 0.2, 0.08, 1.4, 6, WOOD)
                    });
                }
                if rng.chance(0.06) {
                    let len = rng.range(4.0, 6.0);
                    place(self, "parked vehicle", Permanence::Changeable, hw + 2.0, 2.0, &|m, p, yaw| {
                        car(m, p, yaw, len)
                    });
                }
            }
        }
    }

    /// The mesh of the world as one drive sees it: static parts plus the changeable objects that `keep` maps
    /// (object index → Some(offset along the road, m) to keep it, shifted; None to remove it).
    pub fn mesh_with(&self, keep: &dyn Fn(usize) -> Option<f64>) -> MaterialMesh {
        let mut out = self.static_mesh.clone();
        out.append(&self.changeable_mesh(keep));
        out
    }

    /// The changeable objects alone, as [`World::mesh_with`] places them.
    pub fn changeable_mesh(&self, keep: &dyn Fn(usize) -> Option<f64>) -> MaterialMesh {
        let mut out = MaterialMesh::default();
        for (idx, m) in &self.changeable {
            if let Some(shift) = keep(*idx) {
                if shift == 0.0 {
                    out.append(m);
                } else {
                    let o = &self.objects[*idx];
                    let (p, _) = self.ground_point(o.s + shift, o.lateral);
                    let d = p - DVec3::from_array(o.position);
                    let mut moved = m.clone();
                    for v in &mut moved.mesh.vertices {
                        *v += d.as_vec3();
                    }
                    out.append(&moved);
                }
            }
        }
        out
    }
}

/// A tree: trunk and crown.
fn tree(m: &mut MaterialMesh, p: DVec3, height: f64, radius: f64) {
    m.add_cylinder(p - DVec3::Z * 0.3, 0.2, height + 0.3, 8, WOOD);
    m.add_blob(p + DVec3::Z * (height + radius * 0.7), DVec3::new(radius, radius, radius * 0.9), FOLIAGE);
}

/// A car: body and cabin.
pub fn car(m: &mut MaterialMesh, p: DVec3, yaw: f64, len: f64) {
    m.add_box(p + DVec3::Z * 0.25, yaw, DVec3::new(len, 1.8, 0.8), CAR);
    m.add_box(p + DVec3::Z * 1.05, yaw, DVec3::new(len * 0.55, 1.6, 0.55), CAR);
}
