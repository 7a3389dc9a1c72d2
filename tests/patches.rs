//! Range patches on analytic scenes: closed-form ranges to 1 mm, the min-range rule and orientation conventions;
//! meshes read from OBJ and PLY files.

use drlisa::mesh::{Tracer, TriangleMesh};
use drlisa::patch::{PatchConfig, PatchRenderer};
use drlisa::se3;
use glam::{DMat4, DVec3, Vec3};

/// A square of half-size `h` centred at `c`, spanned by unit vectors `u`, `v`.
fn square(c: DVec3, u: DVec3, v: DVec3, h: f64) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let p = |a: f64, b: f64| (c + u * a + v * b).as_vec3();
    (vec![p(-h, -h), p(h, -h), p(h, h), p(-h, h)], vec![[0, 1, 2], [0, 2, 3]])
}

fn mesh_of(parts: Vec<(Vec<Vec3>, Vec<[u32; 3]>)>) -> TriangleMesh {
    let mut mesh = TriangleMesh::default();
    for (v, t) in parts {
        mesh.append(&TriangleMesh { vertices: v, triangles: t });
    }
    TriangleMesh::validated(mesh.vertices, mesh.triangles, "test").unwrap().0
}

/// The pixel's unit direction in the radar frame, written out from the SPEC §3 formulas independently of the
/// renderer (z-up radar frame).
fn pixel_dir(cfg: &PatchConfig, azimuth: f64, r: usize, c: usize) -> DVec3 {
    let theta = (-3.0 + 0.1 * c as f64).to_radians();
    let phi = (3.0 - 0.1 * r as f64).to_radians();
    let s = if cfg.radar_z_down { -1.0 } else { 1.0 };
    let d = DVec3::new(phi.cos() * theta.cos(), phi.cos() * theta.sin(), s * phi.sin());
    glam::DMat3::from_rotation_z(azimuth) * d
}

/// Checks every pixel of the patch against `expected(origin, dir) -> Option<t>` (in the map frame).
fn check(mesh: &TriangleMesh, t_rm: &DMat4, azimuth: f64, expected: impl Fn(DVec3, DVec3) -> Option<f64>) -> usize {
    let cfg = PatchConfig { radar_z_down: false, ..PatchConfig::default() };
    let tracer = Tracer::new(mesh);
    let patch = PatchRenderer::new(&tracer, cfg).render(t_rm, azimuth);
    let t_mr = se3::inverse(t_rm);
    let o = se3::translation(&t_mr);
    let mut hits = 0;
    for r in 0..61 {
        for c in 0..61 {
            let d = se3::rotation(&t_mr) * pixel_dir(&cfg, azimuth, r, c);
            let want = expected(o, d).filter(|t| (7.0..=120.0).contains(t)).unwrap_or(0.0);
            let got = patch[r * 61 + c] as f64;
            assert!((got - want).abs() < 1e-3, "pixel ({r},{c}): got {got} want {want}");
            hits += (want > 0.0) as usize;
        }
    }
    hits
}

#[test]
fn tilted_plane_matches_closed_form() {
    let n = DVec3::new(1.0, 0.3, 0.2).normalize();
    let dist = 20.0;
    let u = n.cross(DVec3::Z).normalize();
    let v = n.cross(u);
    let mesh = mesh_of(vec![square(n * dist, u, v, 300.0)]);
    for (azimuth, pose) in
        [(0.0, DMat4::IDENTITY), (0.3, DMat4::IDENTITY), (-0.2, se3::se3_exp(&[0.5, -1.0, 0.3, 0.01, -0.02, 0.1]))]
    {
        let hits = check(&mesh, &pose, azimuth, |o, d| {
            let den = n.dot(d);
            (den.abs() > 1e-9).then(|| (dist - n.dot(o)) / den).filter(|t| *t > 0.0)
        });
        assert_eq!(hits, 61 * 61);
    }
}

#[test]
fn box_matches_slab_intersection() {
    let (lo, hi) = (DVec3::new(15.0, -2.0, -1.0), DVec3::new(25.0, 2.5, 1.5));
    let c = (lo + hi) * 0.5;
    let e = (hi - lo) * 0.5;
    let mut parts = Vec::new();
    for (axis, (u, v)) in
        [(DVec3::X, (DVec3::Y, DVec3::Z)), (DVec3::Y, (DVec3::Z, DVec3::X)), (DVec3::Z, (DVec3::X, DVec3::Y))]
    {
        for sgn in [-1.0, 1.0] {
            // A face: square of the right half-sizes (scale u, v by the box extents).
            let centre = c + axis * sgn * e.dot(axis);
            let (hu, hv) = (e.dot(u), e.dot(v));
            let p = |a: f64, b: f64| (centre + u * a * hu + v * b * hv).as_vec3();
            parts.push((vec![p(-1., -1.), p(1., -1.), p(1., 1.), p(-1., 1.)], vec![[0, 1, 2], [0, 2, 3]]));
        }
    }
    let mesh = mesh_of(parts);
    // The same box through a binary PLY file (as external reconstruction tools write them) and an OBJ file; the
    // patch below is rendered from the PLY.
    let dir = tempfile::tempdir().unwrap();
    for name in ["box.ply", "box.obj"] {
        let p = dir.path().join(name);
        mesh.save(&p).unwrap();
        assert_eq!(TriangleMesh::load(&p).unwrap().0, mesh, "{name}");
    }
    let e = TriangleMesh::load(&dir.path().join("box.stl")).unwrap_err().to_string();
    assert!(e.contains("box.stl") && e.contains(".obj or .ply"), "{e}");
    let mesh = TriangleMesh::load(&dir.path().join("box.ply")).unwrap().0;
    let hits = check(&mesh, &DMat4::IDENTITY, 0.05, |o, d| {
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in 0..3 {
            let (a, b) = ((lo[i] - o[i]) / d[i], (hi[i] - o[i]) / d[i]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        (t0 <= t1 && t0 > 0.0).then_some(t0)
    });
    assert!(hits > 300, "the box covers part of the patch ({hits} pixels)");
}

#[test]
fn cylinder_matches_closed_form() {
    let (cx, cy, radius, z0, z1) = (30.0f64, 1.0f64, 3.0f64, -2.0f64, 2.0f64);
    let segments = 4096;
    let mut v = Vec::new();
    let mut t = Vec::new();
    for k in 0..segments {
        let a = k as f64 / segments as f64 * std::f64::consts::TAU;
        v.push(Vec3::new((cx + radius * a.cos()) as f32, (cy + radius * a.sin()) as f32, z0 as f32));
        v.push(Vec3::new((cx + radius * a.cos()) as f32, (cy + radius * a.sin()) as f32, z1 as f32));
        let (i, j) = (2 * k as u32, 2 * ((k + 1) % segments) as u32);
        t.push([i, j, j + 1]);
        t.push([i, j + 1, i + 1]);
    }
    let mesh = mesh_of(vec![(v, t)]);
    let hits = check(&mesh, &DMat4::IDENTITY, 0.0, |o, d| {
        // |(o + t d − c)_xy| = R: the nearer root, within the height.
        let (px, py) = (o.x - cx, o.y - cy);
        let a = d.x * d.x + d.y * d.y;
        let b = 2.0 * (px * d.x + py * d.y);
        let c = px * px + py * py - radius * radius;
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / (2.0 * a);
        let z = o.z + t * d.z;
        (t > 0.0 && (z0..=z1).contains(&z)).then_some(t)
    });
    assert!(hits > 500, "{hits}");
}

#[test]
fn min_range_rule_and_max_range() {
    // A small wall at 5 m hides the beam centre; behind it a large wall at 20 m; far right a wall at 130 m.
    let mesh = mesh_of(vec![
        square(DVec3::new(5.0, 0.0, 0.0), DVec3::Y, DVec3::Z, 0.1),
        square(DVec3::new(20.0, 0.0, 0.0), DVec3::Y, DVec3::Z, 100.0),
    ]);
    let cfg = PatchConfig { radar_z_down: false, ..PatchConfig::default() };
    let tracer = Tracer::new(&mesh);
    let patch = PatchRenderer::new(&tracer, cfg).render(&DMat4::IDENTITY, 0.0);
    assert!((patch[30 * 61 + 30] - 20.0).abs() < 1e-3, "centre sees through the 5 m wall: {}", patch[30 * 61 + 30]);
    let far = mesh_of(vec![square(DVec3::new(130.0, 0.0, 0.0), DVec3::Y, DVec3::Z, 100.0)]);
    let tracer = Tracer::new(&far);
    assert!(PatchRenderer::new(&tracer, cfg).render(&DMat4::IDENTITY, 0.0).iter().all(|&r| r == 0.0));
}

/// Rows and columns where a small target shows up, for a radar mounted like Boreas' (z down) above a z-up map.
fn target_pixels(target: DVec3) -> Vec<(usize, usize)> {
    // T_radar_lidar with exactly diag(1, −1, −1) rotation: radar x forward, y right, z down.
    let t_rl = se3::rows4([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]);
    let h = 0.05;
    let mesh = mesh_of(vec![square(target, DVec3::Y, DVec3::Z, h)]);
    let tracer = Tracer::new(&mesh);
    let cfg = PatchConfig::default();
    assert!(cfg.radar_z_down && drlisa::patch::radar_z_down(&t_rl));
    let patch = PatchRenderer::new(&tracer, cfg).render(&t_rl, 0.0);
    (0..61).flat_map(|r| (0..61).map(move |c| (r, c))).filter(|&(r, c)| patch[r * 61 + c] > 0.0).collect()
}

#[test]
fn orientation_conventions() {
    // 2° above the horizon, straight ahead: top half, centre column.
    let up = target_pixels(DVec3::new(20.0, 0.0, 20.0 * 2f64.to_radians().tan()));
    assert!(!up.is_empty());
    assert!(up.iter().all(|&(r, c)| (9..=11).contains(&r) && (29..=31).contains(&c)), "{up:?}");
    // At +2° azimuth: Boreas azimuths grow clockwise seen from above (about z down), i.e. towards the lidar's
    // −y (right). The target appears right of the centre column, at column 30 + 20.
    let right = target_pixels(DVec3::new(20.0, -20.0 * 2f64.to_radians().tan(), 0.0));
    assert!(right.iter().all(|&(r, c)| (29..=31).contains(&r) && (49..=51).contains(&c)), "{right:?}");
}

#[test]
fn scan_rendering_matches_single_patches() {
    let mesh = mesh_of(vec![
        square(DVec3::new(0.0, 0.0, -1.9), DVec3::X, DVec3::Y, 150.0),
        square(DVec3::new(30.0, 0.0, 0.0), DVec3::Y, DVec3::Z, 8.0),
    ]);
    let tracer = Tracer::new(&mesh);
    let renderer = PatchRenderer::new(&tracer, PatchConfig { radar_z_down: false, ..PatchConfig::default() });
    let azimuths: Vec<f64> = (0..400).map(|i| i as f64 / 400.0 * std::f64::consts::TAU).collect();
    let poses: Vec<DMat4> = (0..400).map(|i| se3::se3_exp(&[-0.01 * i as f64, 0.0, 0.0, 0.0, 0.0, 0.0])).collect();
    let stack = renderer.render_scan(&poses, &azimuths);
    assert_eq!(stack.len(), 400);
    for i in [0, 7, 199, 399] {
        assert_eq!(stack.patch(i), renderer.render(&poses[i], azimuths[i]).as_slice());
    }
    // Ground 1.9 m below the radar: the bottom row sees it at 1.9/sin(3°) ≈ 36.3 m wherever it looks.
    let bottom = stack.at(123, 60, 30);
    assert!((bottom as f64 - 1.9 / 3f64.to_radians().sin()).abs() < 1e-3, "{bottom}");
}
