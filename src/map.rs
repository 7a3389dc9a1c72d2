//! Teach submaps: a chain of vertices along the teach drive (a new one every 10 m or 30°), each with a surface mesh
//! in its lidar frame, reconstructed from the motion-compensated lidar scans around it; `map.json` lists them.
//!
//! Reconstruction (robust and fast rather than NKSR-grade):
//! - every return is placed with the pose at its own firing time, interpolated on the pose table's velocities
//!   ([`PoseTable::pose_at_cubic`]): suspension pitch within a sweep is worth ~0.05°, 9 cm of height at 100 m;
//! - **ground** ([`ground`]): a 2.5-D height grid in the vertex frame, grown outwards from under the vehicle with a
//!   step limit so roofs and canopies never become ground, its heights from a smooth least-squares surface
//!   through the ground returns (grazing rays turn millimetres of height into decimetres of range);
//! - **everything else**: the returns above the ground merged into one layered spherical range image seen from
//!   the vertex (every surface along a cell's ray, not only the nearest: radar poses beside the vertex see behind
//!   what hides from it), short gaps bridged, neighbouring cells' consistent surfaces triangulated.
//!
//! Externally made meshes (NKSR or any OBJ or PLY in the vertex frame) drop in by pointing `mesh` in `map.json` at them.

use crate::dataset::{DatasetError, Frame, LidarScan, PoseTable, Sequence};
use crate::mesh::{MeshError, TriangleMesh};
use crate::progress::{Cancelled, Progress};
use crate::se3;
use glam::{DMat4, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

mod ground;
use ground::GroundGrid;

pub const MAP_VERSION: u32 = 1;

/// Which reconstruction built a map's meshes (`map.json`'s `reconstruction`; maps written before it was recorded
/// read as 1). 2: per-return cubic motion compensation, the smooth ground surface, the layered range image,
/// flat blocks.
pub const RECONSTRUCTION_VERSION: u32 = 2;

fn first_reconstruction() -> u32 {
    1
}

/// Which poses place the lidar scans.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseSource {
    /// Ground-truth applanix lidar poses.
    Gt,
    /// The sequence's radar odometry (computed from its scans, [`crate::odometry::cached`]), anchored at the first
    /// ground-truth pose.
    Odometry,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MapConfig {
    /// A new vertex after this much travel, m. Default 10.
    pub vertex_spacing_m: f64,
    /// … or this much rotation, degrees. Default 30.
    pub vertex_angle_deg: f64,
    /// Scans whose origin lies within this distance of a vertex go into its submap, m. Default 30.
    pub accumulate_radius_m: f64,
    /// Returns farther than this from the vertex are dropped, m. Default 120.
    pub max_range_m: f64,
    /// Ground grid cell, m. Default 1.
    pub ground_cell_m: f64,
    /// Largest height step between neighbouring ground cells, m. Default 0.35.
    pub ground_step_m: f64,
    /// Returns this close above the ground surface belong to it, m. Default 0.25.
    pub ground_band_m: f64,
    /// Angular cell of the object range image, degrees. Default 0.2.
    pub angle_cell_deg: f64,
    /// Cells whose ranges differ by more than `depth_jump_rel · range + 0.3 m` are not connected. Default 0.05.
    pub depth_jump_rel: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        MapConfig {
            vertex_spacing_m: 10.0,
            vertex_angle_deg: 30.0,
            accumulate_radius_m: 30.0,
            max_range_m: 120.0,
            ground_cell_m: 1.0,
            ground_step_m: 0.35,
            ground_band_m: 0.25,
            angle_cell_deg: 0.2,
            depth_jump_rel: 0.05,
        }
    }
}

/// One submap vertex of `map.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapVertex {
    pub id: usize,
    /// Stamp of the teach lidar frame that defines the vertex, µs.
    pub lidar_us: i64,
    /// `T_world_vertex` (world = ENU of the pose source), rows.
    pub t_world_vertex: [[f64; 4]; 4],
    /// Mesh file, relative to the map folder (or absolute).
    pub mesh: String,
}

impl MapVertex {
    pub fn pose(&self) -> DMat4 {
        se3::rows4(self.t_world_vertex)
    }
}

/// `map.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubmapMap {
    pub version: u32,
    #[serde(default = "first_reconstruction")]
    pub reconstruction: u32,
    pub teach_sequence: String,
    pub poses: PoseSource,
    pub config: MapConfig,
    pub vertices: Vec<MapVertex>,
}

#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: String },
    #[error("map building cancelled")]
    Cancelled(#[from] Cancelled),
}

impl SubmapMap {
    pub fn read(dir: &Path) -> Result<SubmapMap, MapError> {
        let path = dir.join("map.json");
        if !path.exists() {
            return Err(DatasetError::Missing { path, what: "map.json of a submap folder" }.into());
        }
        let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
        let map: SubmapMap = serde_json::from_str(&text)
            .map_err(|e| MapError::Invalid { path: path.clone(), problem: format!("not a drlisa map.json: {e}") })?;
        if map.version != MAP_VERSION {
            return Err(MapError::Invalid {
                path,
                problem: format!("map version {} (this build reads {MAP_VERSION})", map.version),
            });
        }
        if let Some(v) = map.vertices.iter().find(|v| !se3::is_rigid(&v.pose(), 1e-6)) {
            return Err(MapError::Invalid {
                path,
                problem: format!("vertex {}: T_world_vertex is not a rigid transform", v.id),
            });
        }
        Ok(map)
    }

    pub fn write(&self, dir: &Path) -> Result<(), MapError> {
        let path = dir.join("map.json");
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        std::fs::write(&path, serde_json::to_string_pretty(self).expect("plain data"))
            .map_err(|e| DatasetError::io(&path, e))?;
        Ok(())
    }

    /// Path of vertex `k`'s mesh.
    pub fn mesh_path(&self, dir: &Path, k: usize) -> PathBuf {
        let m = Path::new(&self.vertices[k].mesh);
        if m.is_absolute() { m.to_path_buf() } else { dir.join(m) }
    }

    /// Loads vertex `k`'s mesh.
    pub fn load_mesh(&self, dir: &Path, k: usize) -> Result<TriangleMesh, MapError> {
        Ok(TriangleMesh::load(&self.mesh_path(dir, k))?.0)
    }

    /// The teach lidar returns vertex `k`'s mesh was reconstructed from, in its frame, placed with the map's own
    /// poses; `teach` is the sequence named by `teach_sequence`. `progress` can cancel it between scans.
    pub fn vertex_points(&self, teach: &Sequence, k: usize, progress: &dyn Progress) -> Result<Vec<DVec3>, MapError> {
        if teach.name != self.teach_sequence {
            return Err(MapError::Invalid {
                path: teach.root.clone(),
                problem: format!("the map was built from {}, not from this sequence", self.teach_sequence),
            });
        }
        let vertex = self.vertices.get(k).ok_or_else(|| MapError::Invalid {
            path: teach.root.clone(),
            problem: format!("the map has {} vertices, no vertex {k}", self.vertices.len()),
        })?;
        let poses = lidar_poses(teach, self.poses)?;
        let frames: Vec<_> = teach.lidar.iter().filter_map(|f| poses.pose_at(f.timestamp_us).map(|p| (f, p))).collect();
        points_around(&frames, &poses, &vertex.pose(), &self.config, progress)
    }

    /// `T_vertex(i)_vertex(j)`, the transform between two submap frames.
    pub fn relative(&self, i: usize, j: usize) -> DMat4 {
        se3::inverse(&self.vertices[i].pose()) * self.vertices[j].pose()
    }

    /// The vertex to localize a lidar-frame pose `t_world_lidar` against: searching forward from `from`, the vertex
    /// minimizing ‖ρ‖ + 7‖φ‖ of `log(T_world_vertex⁻¹ · T_world_lidar)` (the reference's rule), stopping once the
    /// distance grows again for a few vertices.
    pub fn nearest_vertex(&self, t_world_lidar: &DMat4, from: usize) -> usize {
        let score = |k: usize| {
            let xi = se3::se3_log(&(se3::inverse(&self.vertices[k].pose()) * *t_world_lidar));
            let (rho, phi) = se3::split(&xi);
            rho.length() + 7.0 * phi.length()
        };
        let mut best = from.min(self.vertices.len().saturating_sub(1));
        let mut best_score = score(best);
        let mut worse = 0;
        for k in best + 1..self.vertices.len() {
            let s = score(k);
            if s < best_score {
                best = k;
                best_score = s;
                worse = 0;
            } else {
                worse += 1;
                if worse >= 3 {
                    break;
                }
            }
        }
        best
    }
}

/// Lidar poses of the sequence from the chosen source, as a table of `T_world_lidar`.
fn lidar_poses(seq: &Sequence, source: PoseSource) -> Result<PoseTable, MapError> {
    let gt = seq.lidar_poses.as_ref().ok_or_else(|| DatasetError::Missing {
        path: seq.root.join("applanix/lidar_poses.csv"),
        what: "lidar ground-truth poses",
    })?;
    match source {
        PoseSource::Gt => Ok(gt.clone()),
        PoseSource::Odometry => {
            let path = seq.root.join("radar");
            let odo = crate::odometry::cached(seq, &crate::progress::Silent)
                .map_err(|e| MapError::Invalid { path: path.clone(), problem: format!("radar odometry: {e}") })?;
            let first =
                odo.rows.first().ok_or_else(|| MapError::Invalid { path: path.clone(), problem: "no rows".into() })?;
            let radar_gt = seq.radar_poses.as_ref().ok_or_else(|| DatasetError::Missing {
                path: seq.root.join("applanix/radar_poses.csv"),
                what: "radar ground-truth pose to anchor the odometry",
            })?;
            let anchor = radar_gt.pose_at(first.time_us).ok_or_else(|| MapError::Invalid {
                path: path.clone(),
                problem: "the first odometry row is outside the ground-truth time span".into(),
            })?;
            // Odometry poses of the radar, re-expressed for the lidar and placed in the world by the anchor.
            let radar_table = PoseTable {
                rows: odo
                    .rows
                    .iter()
                    .map(|r| {
                        crate::dataset::PoseRecord::from_pose(r.time_us, &(anchor * r.pose()), DVec3::ZERO, DVec3::ZERO)
                    })
                    .collect(),
            };
            let rows = gt
                .rows
                .iter()
                .filter_map(|g| {
                    let t = radar_table.pose_at(g.time_us)? * seq.calib.t_radar_lidar;
                    Some(crate::dataset::PoseRecord::from_pose(g.time_us, &t, g.vel_enu, g.angvel))
                })
                .collect();
            Ok(PoseTable { rows })
        }
    }
}

/// Builds the submaps of a teach sequence into `out` (`map.json` + `<id>.obj`).
pub fn build_map(
    seq: &Sequence,
    source: PoseSource,
    cfg: &MapConfig,
    out: &Path,
    progress: &dyn Progress,
) -> Result<SubmapMap, MapError> {
    let poses = lidar_poses(seq, source)?;
    let frames: Vec<_> = seq.lidar.iter().filter_map(|f| poses.pose_at(f.timestamp_us).map(|p| (f, p))).collect();
    if frames.is_empty() {
        return Err(MapError::Invalid {
            path: seq.root.join("lidar"),
            problem: "no lidar scan has a pose: a teach sequence needs lidar scans inside its pose table".into(),
        });
    }
    // Vertices every 10 m or 30° along the drive.
    let mut vertex_frames = vec![0usize];
    for (k, (_, p)) in frames.iter().enumerate().skip(1) {
        let last = &frames[*vertex_frames.last().expect("one vertex")].1;
        let rel = se3::inverse(last) * *p;
        let (rho, phi) = se3::split(&se3::se3_log(&rel));
        if rho.length() >= cfg.vertex_spacing_m || phi.length().to_degrees() >= cfg.vertex_angle_deg {
            vertex_frames.push(k);
        }
    }
    std::fs::create_dir_all(out).map_err(|e| DatasetError::io(out, e))?;
    let total = vertex_frames.len() as u64;
    let done = std::sync::atomic::AtomicU64::new(0);
    let vertices: Result<Vec<MapVertex>, MapError> = vertex_frames
        .par_iter()
        .enumerate()
        .map(|(id, &k)| {
            if progress.cancelled() {
                return Err(Cancelled.into());
            }
            let (frame, t_world_vertex) = &frames[k];
            let points = points_around(&frames, &poses, t_world_vertex, cfg, progress)?;
            let mesh = reconstruct(&points, cfg);
            let name = format!("{id:04}.obj");
            if mesh.triangles.is_empty() {
                return Err(MapError::Invalid {
                    path: frame.path.clone(),
                    problem: "no surface could be reconstructed around this scan".into(),
                });
            }
            mesh.save_obj(&out.join(&name))?;
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress.update("reconstructing submaps", n, total);
            Ok(MapVertex {
                id,
                lidar_us: frame.timestamp_us,
                t_world_vertex: se3::to_rows4(t_world_vertex),
                mesh: name,
            })
        })
        .collect();
    let map = SubmapMap {
        version: MAP_VERSION,
        reconstruction: RECONSTRUCTION_VERSION,
        teach_sequence: seq.name.clone(),
        poses: source,
        config: *cfg,
        vertices: vertices?,
    };
    map.write(out)?;
    Ok(map)
}

/// The returns of every scan in `frames` whose origin lies within `accumulate_radius_m` of `t_world_vertex`, in
/// the vertex frame: what a submap is reconstructed from.
fn points_around(
    frames: &[(&Frame, DMat4)],
    poses: &PoseTable,
    t_world_vertex: &DMat4,
    cfg: &MapConfig,
    progress: &dyn Progress,
) -> Result<Vec<DVec3>, MapError> {
    let centre = se3::translation(t_world_vertex);
    let t_vertex_world = se3::inverse(t_world_vertex);
    let mut points = Vec::new();
    for (f, p) in frames {
        if (se3::translation(p) - centre).length() <= cfg.accumulate_radius_m {
            // Checked per scan read: a vertex gathers tens of them.
            if progress.cancelled() {
                return Err(Cancelled.into());
            }
            let scan = LidarScan::read(&f.path)?;
            accumulate(&scan, poses, &t_vertex_world, cfg.max_range_m, &mut points);
        }
    }
    Ok(points)
}

/// Adds the returns of `scan` to `out` in the vertex frame, each placed with the pose at its own firing time
/// ([`PoseTable::pose_at_cubic`]; the scan's stamp is the middle of its sweep).
pub fn accumulate(scan: &LidarScan, poses: &PoseTable, t_vertex_world: &DMat4, max_range: f64, out: &mut Vec<DVec3>) {
    let Some(mid) = poses.pose_at(scan.timestamp_us) else { return };
    let origin = (*t_vertex_world * mid).col(3).truncate();
    // A column's returns share one firing time: one pose per distinct time.
    let mut last: Option<(f32, DMat4)> = None;
    for p in &scan.points {
        let pose = match last {
            Some((t, pose)) if t == p.time_offset_s => pose,
            _ => {
                let t = scan.timestamp_us + (p.time_offset_s as f64 * 1e6).round() as i64;
                let pose = *t_vertex_world * poses.pose_at_cubic(t).unwrap_or(mid);
                last = Some((p.time_offset_s, pose));
                pose
            }
        };
        let q = pose.transform_point3(DVec3::new(p.x as f64, p.y as f64, p.z as f64));
        if (q - origin).length() < 1.0 {
            continue;
        }
        if q.length() <= max_range {
            out.push(q);
        }
    }
}

/// The ground-plus-objects reconstruction of points given in the vertex frame.
pub fn reconstruct(points: &[DVec3], cfg: &MapConfig) -> TriangleMesh {
    let mut mesh = TriangleMesh::default();
    let ground = GroundGrid::build(points, cfg);
    ground.triangulate(&mut mesh);
    let objects: Vec<DVec3> = points
        .iter()
        .copied()
        .filter(|p| ground.height(p.x, p.y).is_none_or(|z| p.z > z + cfg.ground_band_m))
        .collect();
    triangulate_range_image(&objects, cfg, &mut mesh);
    mesh.without_unused_vertices()
}

/// Surfaces kept per cell of the range image: the nearest and up to three behind it.
const MAX_LAYERS: usize = 4;
/// Largest block of range-image cells triangulated as one quad, cells (a power of two).
const BLOCK_CELLS: usize = 8;
/// A block's cells may lie this far from its two triangles, along their rays from the vertex, m.
const BLOCK_FLAT_M: f64 = 0.03;

/// Calls `visit(point, a, b, f)` for every grid point strictly inside an edge of the `size`-cell block at (r, c):
/// the edge runs from corner `a` to corner `b`, the point lies at fraction `f` along it. Both meshers move these
/// points onto the edge — where a block meets smaller ones, that leaves no crack.
fn for_each_edge_point(
    r: usize,
    c: usize,
    size: usize,
    mut visit: impl FnMut((usize, usize), (usize, usize), (usize, usize), f64),
) {
    let corners = [(r, c), (r + size, c), (r + size, c + size), (r, c + size)];
    for e in 0..4 {
        let (a, b) = (corners[e], corners[(e + 1) % 4]);
        for t in 1..size {
            let step = |u: usize, v: usize| (u as i64 + (v as i64 - u as i64) * t as i64 / size as i64) as usize;
            visit((step(a.0, b.0), step(a.1, b.1)), a, b, t as f64 / size as f64);
        }
    }
}

/// The blocks (first row, first column, size in cells) covering the `size`-cell square of quads at (r, c): itself
/// when every cell holds a single surface within [`BLOCK_FLAT_M`] of its two triangles, else its quarters; none at
/// size 1 (single quads are triangulated surface by surface).
fn range_blocks(
    layers: &[Vec<DVec3>],
    cols: usize,
    rows: usize,
    r: usize,
    c: usize,
    size: usize,
    out: &mut Vec<(usize, usize, usize)>,
) {
    if size == 1 || r >= rows - 1 {
        return;
    }
    if r + size < rows && range_block_is_flat(layers, cols, r, c, size) {
        out.push((r, c, size));
        return;
    }
    let h = size / 2;
    for (a, b) in [(r, c), (r + h, c), (r, c + h), (r + h, c + h)] {
        range_blocks(layers, cols, rows, a, b, h, out);
    }
}

fn range_block_is_flat(layers: &[Vec<DVec3>], cols: usize, r: usize, c: usize, size: usize) -> bool {
    let cell = |a: usize, b: usize| -> Option<DVec3> {
        let l = &layers[(r + a) * cols + (c + b) % cols];
        (l.len() == 1).then(|| l[0])
    };
    let (Some(p00), Some(p10), Some(p11), Some(p01)) = (cell(0, 0), cell(size, 0), cell(size, size), cell(0, size))
    else {
        return false;
    };
    // The quad's two triangles as (vertex, normal); a cell at (u, w) of the block lies over the first when u ≥ w.
    let planes = [(p00, (p10 - p00).cross(p11 - p00)), (p00, (p11 - p00).cross(p01 - p00))];
    for a in 0..=size {
        for b in 0..=size {
            let Some(p) = cell(a, b) else { return false };
            let (origin, n) = planes[(a < b) as usize];
            let r = p.length();
            let along = n.dot(p / r);
            if along.abs() < 1e-3 * n.length() {
                return false; // the triangle seen edge-on from the vertex
            }
            if (n.dot(origin) / along - r).abs() > BLOCK_FLAT_M {
                return false;
            }
        }
    }
    true
}

/// Merges `points` (vertex frame) into a layered spherical range image from the origin and triangulates it.
///
/// A cell keeps every surface along its ray, not only the nearest: the returns come from scans up to 30 m
/// around the vertex, and a radar pose beside the vertex sees surfaces that a nearer one hides from the vertex
/// (the far side of a parked car, a fence behind a bush). Layers of neighbouring cells at consistent ranges are
/// triangulated together.
fn triangulate_range_image(points: &[DVec3], cfg: &MapConfig, mesh: &mut TriangleMesh) {
    let res = cfg.angle_cell_deg.to_radians();
    let (el_min, el_max) = (-40f64.to_radians(), 50f64.to_radians());
    let cols = (std::f64::consts::TAU / res).ceil() as usize;
    let rows = ((el_max - el_min) / res).ceil() as usize;
    let cell = |p: &DVec3| -> Option<(usize, f64)> {
        let r = p.length();
        let el = (p.z / r).asin();
        if !(el_min..el_max).contains(&el) {
            return None;
        }
        let az = p.y.atan2(p.x).rem_euclid(std::f64::consts::TAU);
        let (row, col) = (((el - el_min) / res) as usize, ((az / res) as usize) % cols);
        Some((row * cols + col, r))
    };
    let gap = |r: f64| cfg.depth_jump_rel * r + 0.3;
    let consistent = |a: DVec3, b: DVec3| {
        let (ra, rb) = (a.length(), b.length());
        (ra - rb).abs() <= gap(ra.min(rb))
    };
    // The returns by cell and range; a run of ranges without a jump is one surface, at its returns' mean.
    let mut keyed: Vec<(u32, f32, u32)> =
        points.iter().enumerate().filter_map(|(i, p)| cell(p).map(|(k, r)| (k as u32, r as f32, i as u32))).collect();
    keyed.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut layers: Vec<Vec<DVec3>> = vec![Vec::new(); rows * cols];
    for run in keyed.chunk_by(|a, b| a.0 == b.0) {
        let surfaces = &mut layers[run[0].0 as usize];
        let (mut sum, mut count, mut last) = (DVec3::ZERO, 0u32, run[0].1);
        for &(_, r, i) in run {
            if count > 0 && (r - last) as f64 > gap(last as f64) {
                surfaces.push(sum / count as f64);
                (sum, count) = (DVec3::ZERO, 0);
                if surfaces.len() == MAX_LAYERS {
                    break;
                }
            }
            sum += points[i as usize];
            count += 1;
            last = r;
        }
        if count > 0 && surfaces.len() < MAX_LAYERS {
            surfaces.push(sum / count as f64);
        }
    }
    // The surface of `of` at a range consistent with `p`, nearest in range.
    let matching = |of: &[DVec3], p: DVec3| -> Option<usize> {
        let r = p.length();
        of.iter()
            .enumerate()
            .filter(|(_, q)| consistent(p, **q))
            .min_by(|a, b| (a.1.length() - r).abs().total_cmp(&(b.1.length() - r).abs()))
            .map(|(l, _)| l)
    };
    // Bridge vertical gaps of up to 3 cells between lidar beams, and single horizontal gaps.
    for c in 0..cols {
        let mut last: Option<usize> = None;
        for r in 0..rows {
            if layers[r * cols + c].is_empty() {
                continue;
            }
            if let Some(lr) = last
                && r - lr > 1
                && r - lr <= 4
            {
                let (below, above) = (layers[lr * cols + c].clone(), layers[r * cols + c].clone());
                for p in above {
                    if let Some(l) = matching(&below, p) {
                        let lp = below[l];
                        for g in lr + 1..r {
                            let t = (g - lr) as f64 / (r - lr) as f64;
                            layers[g * cols + c].push(lp + (p - lp) * t);
                        }
                    }
                }
            }
            last = Some(r);
        }
    }
    for r in 0..rows {
        for c in 0..cols {
            let k = r * cols + c;
            if !layers[k].is_empty() {
                continue;
            }
            let (a, b) = (r * cols + (c + cols - 1) % cols, r * cols + (c + 1) % cols);
            let filled: Vec<DVec3> =
                layers[a].iter().filter_map(|&p| matching(&layers[b], p).map(|l| (p + layers[b][l]) * 0.5)).collect();
            layers[k] = filled;
        }
    }
    // Flat stretches (walls, fronts) as blocks of up to BLOCK_CELLS² cells: two triangles each. A patch's cost
    // grows with the triangles in its view, and the returns' noise is no surface detail worth keeping.
    let mut blocks = Vec::new();
    for r in (0..rows - 1).step_by(BLOCK_CELLS) {
        for c in (0..cols).step_by(BLOCK_CELLS) {
            range_blocks(&layers, cols, rows, r, c, BLOCK_CELLS, &mut blocks);
        }
    }
    blocks.sort_by_key(|&(_, _, size)| std::cmp::Reverse(size));
    let mut covered = vec![false; rows * cols];
    for &(r0, c0, size) in &blocks {
        for r in r0..r0 + size {
            for c in c0..c0 + size {
                covered[r * cols + c % cols] = true;
            }
        }
        // Cells on the block's edges onto the edges (larger blocks first): no cracks where it meets smaller ones.
        for_each_edge_point(r0, c0, size, |(r, c), (ra, ca), (rb, cb), f| {
            let (pa, pb) = (layers[ra * cols + ca % cols][0], layers[rb * cols + cb % cols][0]);
            layers[r * cols + c % cols][0] = pa + (pb - pa) * f;
        });
    }
    let mut first = vec![0u32; rows * cols];
    for k in 0..rows * cols {
        first[k] = mesh.vertices.len() as u32;
        mesh.vertices.extend(layers[k].iter().map(|p| p.as_vec3()));
    }
    for &(r0, c0, size) in &blocks {
        let v = |r: usize, c: usize| first[r * cols + c % cols];
        let q = [v(r0, c0), v(r0 + size, c0), v(r0 + size, c0 + size), v(r0, c0 + size)];
        mesh.triangles.extend([[q[0], q[1], q[2]], [q[0], q[2], q[3]]]);
    }
    // Each surface of a cell with the consistent surfaces of its neighbours.
    let mut triangle = |a: usize, b: usize, c: usize| {
        for (la, &pa) in layers[a].iter().enumerate() {
            let (Some(lb), Some(lc)) = (matching(&layers[b], pa), matching(&layers[c], pa)) else { continue };
            if consistent(layers[b][lb], layers[c][lc]) {
                mesh.triangles.push([first[a] + la as u32, first[b] + lb as u32, first[c] + lc as u32]);
            }
        }
    };
    for r in 0..rows - 1 {
        for c in 0..cols {
            if covered[r * cols + c] {
                continue;
            }
            let c1 = (c + 1) % cols;
            let (a, b, cc, d) = (r * cols + c, (r + 1) * cols + c, (r + 1) * cols + c1, r * cols + c1);
            triangle(a, b, cc);
            triangle(a, cc, d);
        }
    }
}
