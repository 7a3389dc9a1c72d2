//! Closest-hit ray casting on an obvhs compressed-wide BVH, and volume queries (which triangles may lie inside a
//! convex region) on the binary BVH it is built from. One tracer per mesh, built once, shared (it is plain data)
//! by the patch renderer and the simulator, and traced in parallel with rayon.

use super::TriangleMesh;
use glam::Vec3A;
use obvhs::{
    BvhBuildParams, aabb::Aabb, bvh2::Bvh2, bvh2::reinsertion::ReinsertionOptimizer, cwbvh::CwBvh,
    cwbvh::bvh2_to_cwbvh::bvh2_to_cwbvh, ploc::PlocBuilder, ray::Ray, ray::RayHit, triangle::Triangle,
};
use std::time::Duration;

/// Most triangles in a leaf of the binary BVH used for volume queries.
const LEAF_TRIANGLES: u32 = 4;

/// The closest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) direction, m.
    pub t: f32,
    /// Index of the triangle in the input mesh.
    pub triangle: u32,
}

/// A BVH over one mesh.
pub struct Tracer {
    bvh: CwBvh,
    /// Triangles in BVH leaf order, so a leaf's primitive id indexes them directly.
    tris: Vec<Triangle>,
    /// The binary BVH the wide one was converted from, kept for volume queries (its nodes hold plain boxes).
    bvh2: Bvh2,
    /// Triangles in the binary BVH's leaf order.
    tris2: Vec<Triangle>,
    triangle_count: usize,
    /// Time the BVH build took.
    pub build_time: Duration,
}

impl Tracer {
    /// Builds the BVH: obvhs' medium-quality PLOC build (parallel) and reinsertion pass into a binary BVH, then
    /// the wide BVH from it — what `build_cwbvh_from_tris` does, keeping the binary one.
    pub fn new(mesh: &TriangleMesh) -> Tracer {
        let start = std::time::Instant::now();
        let input: Vec<Triangle> = (0..mesh.triangles.len())
            .map(|k| {
                let [a, b, c] = mesh.triangle(k);
                Triangle { v0: a.into(), v1: b.into(), v2: c.into() }
            })
            .collect();
        let params = BvhBuildParams::medium_build();
        let mut bvh2 = PlocBuilder::with_capacity(input.len()).build(
            params.ploc_search_distance,
            &input,
            (0..input.len() as u32).collect(),
            params.sort_precision,
            params.search_depth_threshold,
        );
        ReinsertionOptimizer::default().run(&mut bvh2, params.reinsertion_batch_ratio, None);
        let bvh = bvh2_to_cwbvh(&bvh2, params.max_prims_per_leaf.clamp(1, 3), true, false);
        // Volume queries visit whole leaves: a few triangles a leaf quarters the nodes (and their cache misses).
        obvhs::bvh2::leaf_collapser::collapse(&mut bvh2, LEAF_TRIANGLES, params.collapse_traversal_cost);
        let tris = bvh.primitive_indices.iter().map(|&i| input[i as usize]).collect();
        let tris2 = bvh2.primitive_indices.iter().map(|&i| input[i as usize]).collect();
        Tracer { bvh, tris, bvh2, tris2, triangle_count: input.len(), build_time: start.elapsed() }
    }

    pub fn triangle_count(&self) -> usize {
        self.triangle_count
    }

    /// Bytes held by both BVHs and their triangles.
    pub fn memory_bytes(&self) -> usize {
        self.bvh.nodes.len() * std::mem::size_of::<obvhs::cwbvh::node::CwBvhNode>()
            + self.bvh.primitive_indices.len() * 4
            + self.bvh2.nodes.len() * std::mem::size_of::<obvhs::bvh2::node::Bvh2Node>()
            + self.bvh2.primitive_indices.len() * 4
            + (self.tris.len() + self.tris2.len()) * std::mem::size_of::<Triangle>()
    }

    /// Calls `visit` with every triangle in a leaf whose box `overlaps` accepts, descending only into nodes whose
    /// boxes it accepts: a volume query (`overlaps` must be conservative — never reject a box that holds part of
    /// the volume).
    pub fn for_each_triangle_in(&self, overlaps: impl Fn(&Aabb) -> bool, mut visit: impl FnMut(&Triangle)) {
        let nodes = &self.bvh2.nodes;
        if nodes.is_empty() {
            return;
        }
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(i) = stack.pop() {
            let node = &nodes[i as usize];
            if !overlaps(node.aabb()) {
                continue;
            }
            let first = node.first_index as usize;
            if node.is_leaf() {
                self.tris2[first..first + node.prim_count as usize].iter().for_each(&mut visit);
            } else {
                stack.push(first as u32 + 1);
                stack.push(first as u32);
            }
        }
    }

    /// The closest hit with `tmin ≤ t ≤ tmax` along `origin + t·dir` (`dir` unit length, so `t` is metres).
    /// Surfaces nearer than `tmin` are passed through, as the patch renderer's minimum-range rule wants.
    #[inline]
    pub fn closest_hit(&self, origin: Vec3A, dir: Vec3A, tmin: f32, tmax: f32) -> Option<Hit> {
        // −0 → +0: obvhs' slab test misses everything along a ray with a negative-zero component (its inverse is
        // −∞), e.g. `-Vec3A::Z` straight down.
        let ray = Ray::new(origin, dir + Vec3A::ZERO, tmin, tmax);
        let mut hit = RayHit::none();
        if self.bvh.ray_traverse(ray, &mut hit, |r, id| intersect(&self.tris[id], r)) {
            Some(Hit { t: hit.t, triangle: self.bvh.primitive_indices[hit.primitive_id as usize] })
        } else {
            None
        }
    }

    /// Whether anything lies between `tmin` and `tmax` along the ray (shadow/visibility rays).
    pub fn occluded(&self, origin: Vec3A, dir: Vec3A, tmin: f32, tmax: f32) -> bool {
        self.closest_hit(origin, dir, tmin, tmax).is_some()
    }
}

/// Barycentric slack that closes the cracks between triangles sharing an edge: obvhs' own Möller–Trumbore test
/// can let a ray that runs exactly along a shared edge miss both triangles, which axis-aligned synthetic scenes
/// hit systematically. Overlapping by a hair is harmless for closest-hit queries.
pub(crate) const EDGE_SLACK: f32 = 1e-6;

/// Möller–Trumbore ray/triangle intersection, two-sided, with [`EDGE_SLACK`]; `f32::INFINITY` on a miss.
#[inline(always)]
fn intersect(tri: &Triangle, ray: &Ray) -> f32 {
    let e1 = tri.v1 - tri.v0;
    let e2 = tri.v2 - tri.v0;
    let p = ray.direction.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-14 {
        return f32::INFINITY;
    }
    let inv = 1.0 / det;
    let s = ray.origin - tri.v0;
    let u = s.dot(p) * inv;
    if !(-EDGE_SLACK..=1.0 + EDGE_SLACK).contains(&u) {
        return f32::INFINITY;
    }
    let q = s.cross(e1);
    let v = ray.direction.dot(q) * inv;
    if v < -EDGE_SLACK || u + v > 1.0 + EDGE_SLACK {
        return f32::INFINITY;
    }
    let t = e2.dot(q) * inv;
    if t >= ray.tmin && t <= ray.tmax { t } else { f32::INFINITY }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn hits_the_nearest_of_two_planes_and_honours_tmin() {
        // Two squares facing −x at x = 5 and x = 20.
        let mut v = Vec::new();
        let mut t = Vec::new();
        for (k, x) in [5.0f32, 20.0].into_iter().enumerate() {
            let b = 4 * k as u32;
            v.extend([
                Vec3::new(x, -10.0, -10.0),
                Vec3::new(x, 10.0, -10.0),
                Vec3::new(x, 10.0, 10.0),
                Vec3::new(x, -10.0, 10.0),
            ]);
            t.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
        }
        let (mesh, _) = TriangleMesh::validated(v, t, "test").unwrap();
        let tracer = Tracer::new(&mesh);
        let o = Vec3A::ZERO;
        let d = Vec3A::X;
        let near = tracer.closest_hit(o, d, 0.0, 100.0).unwrap();
        assert!((near.t - 5.0).abs() < 1e-5 && near.triangle < 2);
        let far = tracer.closest_hit(o, d, 7.0, 100.0).unwrap();
        assert!((far.t - 20.0).abs() < 1e-5 && far.triangle >= 2);
        assert!(tracer.closest_hit(o, d, 7.0, 15.0).is_none());
        assert!(tracer.closest_hit(o, -d, 0.0, 100.0).is_none());
        assert!(tracer.memory_bytes() > 0);
        // Straight back from beyond the far square, with negative-zero components (−X = (−1, −0, −0)).
        let back = tracer.closest_hit(Vec3A::new(30.0, 0.0, 0.0), -Vec3A::X, 0.0, 100.0).unwrap();
        assert!((back.t - 10.0).abs() < 1e-5, "{back:?}");
    }
}
