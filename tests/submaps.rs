//! Teach submaps from simulated lidar against the simulator's ground-truth world: agreement of rendered range
//! patches, radial distance of the reconstructed surface, map.json round trip and submap selection.

use drlisa::Sequence;
use drlisa::map::{MapConfig, PoseSource, SubmapMap, build_map};
use drlisa::mesh::{Tracer, TriangleMesh};
use drlisa::patch::{PatchConfig, PatchRenderer};
use drlisa::progress::Silent;
use drlisa::se3;
use drlisa::sim::{Route, SimConfig, simulate};
use glam::{DMat4, DVec3};

fn teach(route: Route, seed: u64, frames: usize) -> (tempfile::TempDir, drlisa::sim::SimOutput, SimConfig) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = SimConfig { route, seed, frames, repeats: 0, ..SimConfig::default() };
    cfg.radar.bins = 600; // radar is not used here
    cfg.lidar.columns = 512;
    cfg.lidar.rate_hz = 5.0;
    let out = simulate(&cfg, dir.path(), &Silent).unwrap();
    (dir, out, cfg)
}

/// The ground-truth world of the teach drive in the frame of a vertex at ENU pose `t_world_vertex`.
fn gt_mesh_in_vertex(out: &drlisa::sim::SimOutput, cfg: &SimConfig, t_world_vertex: &DMat4) -> TriangleMesh {
    let mut world = TriangleMesh::load_obj(&out.world_dir.join("static.obj")).unwrap().0;
    let changeable = out.world_dir.join(format!("{}-teach-changeable.obj", cfg.prefix()));
    if changeable.exists() {
        world.append(&TriangleMesh::load_obj(&changeable).unwrap().0);
    }
    let t_enu_local = se3::from_rt(glam::DMat3::IDENTITY, DVec3::from_array(cfg.enu_origin));
    world.transformed(&(se3::inverse(t_world_vertex) * t_enu_local))
}

#[test]
fn reconstructed_submaps_match_the_ground_truth_world() {
    let (_dir, out, cfg) = teach(Route::Suburbs, 11, 48);
    let seq = Sequence::open(&out.teach).unwrap();
    let map_dir = tempfile::tempdir().unwrap();
    let map = build_map(&seq, PoseSource::Gt, &MapConfig::default(), map_dir.path(), &Silent).unwrap();
    assert!(map.vertices.len() >= 5, "{} vertices", map.vertices.len());
    assert_eq!(SubmapMap::read(map_dir.path()).unwrap(), map);
    assert_eq!(map.reconstruction, drlisa::map::RECONSTRUCTION_VERSION);
    // A map.json from before the reconstruction was recorded reads as the first one.
    let old = tempfile::tempdir().unwrap();
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(map_dir.path().join("map.json")).unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("reconstruction");
    std::fs::write(old.path().join("map.json"), json.to_string()).unwrap();
    assert_eq!(SubmapMap::read(old.path()).unwrap().reconstruction, 1);

    // The teach returns a submap was built from (what the viewer's 3-D scene shows) lie on its mesh: a ray from
    // the vertex towards a return meets the mesh by the return's range (at it, or at a nearer surface).
    let (mut on_mesh, mut sampled) = (0usize, 0usize);
    for k in 0..2 {
        let points = map.vertex_points(&seq, k, &drlisa::progress::Silent).unwrap();
        let tracer = Tracer::new(&map.load_mesh(map_dir.path(), k).unwrap());
        for p in points.iter().step_by(97).map(|p| p.as_vec3a()).filter(|p| p.length() > 2.0) {
            sampled += 1;
            let r = p.length();
            on_mesh += tracer.closest_hit(glam::Vec3A::ZERO, p / r, 0.5, r + 0.3).is_some() as usize;
        }
    }
    println!("teach returns on their submap's mesh: {on_mesh} of {sampled}");
    assert!(sampled > 1000 && on_mesh as f64 > 0.9 * sampled as f64, "{on_mesh} of {sampled}");
    let other = Sequence { name: "another".into(), ..Sequence::open(&out.teach).unwrap() };
    assert!(
        map.vertex_points(&other, 0, &drlisa::progress::Silent).unwrap_err().to_string().contains("was built from")
    );
    // A cancelled read stops at its first scan (the viewer cancels the read of a vertex it no longer shows).
    let cancelled = drlisa::viewer::worker::JobProgress::default();
    cancelled.cancel.cancel();
    let e = map.vertex_points(&seq, 0, &cancelled).unwrap_err();
    assert!(matches!(e, drlisa::map::MapError::Cancelled(_)), "{e}");

    let radar_poses = seq.radar_poses.as_ref().unwrap();
    let pcfg = PatchConfig::default();
    // A lowered, wider patch (rows +2° … −10°, columns ±6°) must rasterize as exactly.
    let low = PatchConfig { resolution_deg: 0.2, elevation_deg: -4.0, ..pcfg };
    let (mut within, mut valid, mut spurious, mut empty_gt, mut holes) = (0usize, 0usize, 0usize, 0usize, 0usize);
    let mut radial = Vec::new();
    // The rasterizing renderer against tracing every ray, on both meshes: (pixels compared, pixels off by > 1 mm).
    let (mut compared, mut off) = (0usize, 0usize);
    for k in 0..map.vertices.len() {
        let t_wv = map.vertices[k].pose();
        let recon = map.load_mesh(map_dir.path(), k).unwrap();
        let gt = gt_mesh_in_vertex(&out, &cfg, &t_wv);
        let (tr, tg) = (Tracer::new(&recon), Tracer::new(&gt));
        let (rr, rg) = (PatchRenderer::new(&tr, pcfg), PatchRenderer::new(&tg, pcfg));
        let rl = PatchRenderer::new(&tr, low);
        // Radar scans whose pose selects this vertex.
        for row in &radar_poses.rows {
            let t_world_lidar = row.pose() * seq.calib.t_radar_lidar;
            if map.nearest_vertex(&t_world_lidar, 0) != k {
                continue;
            }
            let t_rm = se3::inverse(&row.pose()) * t_wv;
            for i in (0..400).step_by(8) {
                let az = i as f64 / 400.0 * std::f64::consts::TAU;
                let (a, b) = (rr.render(&t_rm, az), rg.render(&t_rm, az));
                if i % 40 == 0 {
                    let l = rl.render(&t_rm, az);
                    let pairs = [
                        (&a, rr.render_by_rays(&t_rm, az)),
                        (&b, rg.render_by_rays(&t_rm, az)),
                        (&l, rl.render_by_rays(&t_rm, az)),
                    ];
                    for (fast, by_rays) in pairs {
                        compared += fast.len();
                        off += fast.iter().zip(&by_rays).filter(|(x, y)| (*x - *y).abs() > 1e-3).count();
                    }
                }
                for (x, y) in a.iter().zip(&b) {
                    if *y > 0.0 {
                        valid += 1;
                        if (x - y).abs() < 0.2 {
                            within += 1;
                        }
                        if *x > 0.0 {
                            radial.push((x - y).abs());
                        } else {
                            holes += 1;
                        }
                    } else {
                        empty_gt += 1;
                        spurious += (*x > 0.0) as usize;
                    }
                }
            }
        }
    }
    radial.sort_by(|a, b| a.total_cmp(b));
    let q = |f: f64| radial[((radial.len() - 1) as f64 * f) as usize];
    let frac = within as f64 / valid as f64;
    println!(
        "submaps vs ground truth: {:.1} % of {valid} patch pixels within 0.2 m (7–120 m), {:.1} % holes; radial distance median {:.3} m, p90 {:.3} m; {:.2} % spurious hits where the world has none",
        100.0 * frac,
        100.0 * holes as f64 / valid as f64,
        q(0.5),
        q(0.9),
        100.0 * spurious as f64 / empty_gt.max(1) as f64
    );
    println!("rasterized patches vs ray tracing: {off} of {compared} pixels differ by more than 1 mm");
    // Rays that graze a crack between triangles can fall either way with different rounding; nothing else may.
    assert!(compared > 100_000 && off as f64 <= 1e-4 * compared as f64, "{off} of {compared} pixels differ");
    assert!(valid > 10_000);
    // The aim. This reconstruction prints 93.7 %; the per-scan straight-line motion compensation, per-cell
    // ground means and a single-surface range image printed 80.5 %.
    assert!(frac > 0.9, "only {:.1} % of patch pixels agree within 0.2 m", 100.0 * frac);
    assert!(q(0.5) < 0.1);
}

#[test]
fn submap_selection_walks_forward_along_the_chain() {
    let (_dir, out, _) = teach(Route::Industrial, 4, 40);
    let seq = Sequence::open(&out.teach).unwrap();
    let map_dir = tempfile::tempdir().unwrap();
    let map = build_map(&seq, PoseSource::Gt, &MapConfig::default(), map_dir.path(), &Silent).unwrap();
    let mut last = 0;
    for row in &seq.lidar_poses.as_ref().unwrap().rows {
        let k = map.nearest_vertex(&row.pose(), last);
        assert!(k >= last, "selection went backwards");
        let d = se3::translation(&map.relative(k, k)).length();
        assert!(d < 1e-9);
        let dist = (se3::translation(&row.pose()) - se3::translation(&map.vertices[k].pose())).length();
        assert!(dist < 10.0, "selected vertex {k} is {dist} m away");
        last = k;
    }
    // Neighbouring vertices are about the spacing apart.
    for k in 1..map.vertices.len() {
        let d = se3::translation(&map.relative(k - 1, k)).length();
        assert!((9.0..16.0).contains(&d) || se3::so3_log(se3::rotation(&map.relative(k - 1, k))).length() > 0.4, "{d}");
    }
}
