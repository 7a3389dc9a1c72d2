//! What the simulated sensors ray-trace: layers of meshes (the static world, the cars of this drive, traffic at
//! this instant) with a material, a normal and a velocity per triangle.

use super::world::{MATERIALS, Material, MaterialMesh};
use crate::mesh::Tracer;
use glam::{DVec3, Vec3A};

/// A surface hit with what the sensor models need.
#[derive(Clone, Copy, Debug)]
pub struct SurfaceHit {
    pub t: f64,
    /// Unit geometric normal (either side).
    pub normal: DVec3,
    pub material: &'static Material,
    /// World velocity of the surface, m/s.
    pub velocity: DVec3,
}

struct Layer {
    tracer: Tracer,
    material: Vec<u16>,
    normals: Vec<DVec3>,
    velocity: Vec<DVec3>,
}

/// A set of layers traced together (closest hit wins).
#[derive(Default)]
pub struct Scene {
    layers: Vec<Layer>,
}

impl Scene {
    /// Adds a mesh; `velocity` is per triangle (empty for a static layer). Empty meshes are skipped.
    pub fn add(&mut self, mesh: &MaterialMesh, velocity: Vec<DVec3>) {
        if mesh.mesh.triangles.is_empty() {
            return;
        }
        let normals = (0..mesh.mesh.triangles.len())
            .map(|k| {
                let [a, b, c] = mesh.mesh.triangle(k);
                let n = (b - a).cross(c - a).as_dvec3();
                if n.length() > 0.0 { n.normalize() } else { DVec3::Z }
            })
            .collect();
        self.layers.push(Layer { tracer: Tracer::new(&mesh.mesh), material: mesh.material.clone(), normals, velocity });
    }

    pub fn with(mut self, mesh: &MaterialMesh, velocity: Vec<DVec3>) -> Scene {
        self.add(mesh, velocity);
        self
    }

    /// Closest hit along `o + t·d` (`d` unit) with `tmin ≤ t ≤ tmax`.
    pub fn hit(&self, o: DVec3, d: DVec3, tmin: f64, tmax: f64) -> Option<SurfaceHit> {
        let (of, df): (Vec3A, Vec3A) = (o.as_vec3().into(), d.as_vec3().into());
        let mut best: Option<SurfaceHit> = None;
        let mut limit = tmax as f32;
        for layer in &self.layers {
            if let Some(h) = layer.tracer.closest_hit(of, df, tmin as f32, limit) {
                let k = h.triangle as usize;
                limit = h.t;
                best = Some(SurfaceHit {
                    t: h.t as f64,
                    normal: layer.normals[k],
                    material: &MATERIALS[layer.material[k] as usize],
                    velocity: layer.velocity.get(k).copied().unwrap_or(DVec3::ZERO),
                });
            }
        }
        best
    }
}

/// Closest hit over several scenes (e.g. the static world and the traffic of this instant).
pub fn hit_all(scenes: &[&Scene], o: DVec3, d: DVec3, tmin: f64, tmax: f64) -> Option<SurfaceHit> {
    let mut best: Option<SurfaceHit> = None;
    let mut limit = tmax;
    for s in scenes {
        if let Some(h) = s.hit(o, d, tmin, limit) {
            limit = h.t;
            best = Some(h);
        }
    }
    best
}
