//! The 3-D scene: what the radar's forward model sees, in the submap's own frame (the teach vertex, z up).
//!
//! Built on the CPU from core data and drawn by [`gpu`] through egui's paint callback:
//! - the active submap's triangles, flat-shaded, or coloured by their range from the radar on request;
//! - the shown (estimated), prior and ground-truth radar poses as axes with the scan plane as a translucent disc;
//! - the selected azimuth's patch: each pixel's hit drawn as its footprint on the surface, in the patch panel's
//!   range colours, a sparse fan of its rays, and the four edge rays of the 61×61 frustum in red (the patch
//!   panel's border colour);
//! - the beam of the selected azimuth in the scan plane.
//!
//! Every hit is `o + range·R(a)·Rz(azimuth)·d(r, c)` with the azimuth's own pose (the scan's motion compensation
//! included), so a footprint sits exactly where the tracer found the patch's pixel.

pub mod gpu;

use crate::figures::{PATCH_COLOUR_MAX_M, colormap};
use crate::localize::inspect::FrameInspection;
use crate::mesh::TriangleMesh;
use crate::se3;
use glam::{DMat3, DMat4, DVec3, Mat4, Vec2, Vec3, Vec4};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// One vertex of the overlay (lines and triangles), with its own colour (sRGB bytes, alpha).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct OverlayVertex {
    pub position: [f32; 3],
    pub colour: [u8; 4],
}

/// A fresh id for what the GPU caches (meshes, point sets): equal ids mean equal contents.
fn next_upload_id() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// A submap for the scene: its display mesh, a coarser one drawn while the camera moves, and every triangle, for
/// the "full detail" option.
pub struct SceneSubmap {
    pub vertex: usize,
    pub display: Arc<SubmapMesh>,
    pub moving: Arc<SubmapMesh>,
    pub full: Arc<SubmapMesh>,
}

impl SceneSubmap {
    pub fn new(vertex: usize, mesh: &TriangleMesh) -> SceneSubmap {
        SceneSubmap {
            vertex,
            display: Arc::new(SubmapMesh::new(vertex, mesh, Detail::Display)),
            moving: Arc::new(SubmapMesh::new(vertex, mesh, Detail::Moving)),
            full: Arc::new(SubmapMesh::new(vertex, mesh, Detail::Full)),
        }
    }

    /// The mesh to draw: while the camera moves, one step coarser than at rest (the display mesh for full detail,
    /// the moving mesh for the display mesh).
    pub fn mesh(&self, full_detail: bool, moving: bool) -> &Arc<SubmapMesh> {
        match (full_detail, moving) {
            (true, false) => &self.full,
            (true, true) | (false, false) => &self.display,
            (false, true) => &self.moving,
        }
    }
}

/// How finely a [`SubmapMesh`] keeps the submap's triangles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Detail {
    /// Every triangle.
    Full,
    /// Vertices merged in [`display_cell`]s.
    Display,
    /// As `Display` within [`DISPLAY_NEAR_M`], cells [`MOVING_FAR_SCALE`] times larger beyond: drawn while the
    /// camera moves, so that orbiting keeps the window's frame rate on a software renderer.
    Moving,
}

/// A submap's triangles, ready for the GPU: merged for display where they are far from the submap's origin
/// (see [`display_cell`]); indexed (the shader shades each triangle flat from its screen-space derivatives).
pub struct SubmapMesh {
    /// Unique per mesh built: what the GPU holds.
    pub id: u64,
    pub vertex: usize,
    pub positions: Vec<[f32; 3]>,
    pub indices: Vec<u32>,
    /// Triangles of the submap, and of what is drawn.
    pub triangles: usize,
    pub drawn_triangles: usize,
    /// Bounding box, vertex frame.
    pub bounds: (Vec3, Vec3),
}

/// Vertices within this distance of the submap's origin merge in cells of [`DISPLAY_CELL_M`] for display …
const DISPLAY_NEAR_M: f32 = 10.0;
/// … and the cell doubles with every doubling of the distance beyond, m. A software renderer draws ≈ 1 µs a
/// triangle here (docs/viewer.md#3-d-scene): a whole submap of ≈ 230 000 would take 5–6 frames a second.
pub const DISPLAY_CELL_M: f32 = 0.2;

/// How much larger the moving mesh's cells are than the display mesh's beyond [`DISPLAY_NEAR_M`]: most of a
/// submap's triangles are far from its origin, so this keeps about a thirteenth of the display mesh's, which a
/// software renderer can redraw every frame while the camera moves (docs/viewer.md#3-d-scene has the
/// measurements, and what the coarser far surface costs).
pub const MOVING_FAR_SCALE: f32 = 8.0;

/// The merging cell of display vertices `d` metres from the submap's origin.
pub fn display_cell(d: f32) -> f32 {
    let level = (d / DISPLAY_NEAR_M).max(1.0).log2().floor();
    DISPLAY_CELL_M * level.exp2()
}

impl SubmapMesh {
    /// The display mesh of vertex `vertex`'s submap: vertex clustering in cells that grow with the distance from
    /// the origin (the teach lidar, near which the radar is), each cell's vertices merged into their mean and
    /// triangles that collapse dropped; or every triangle ([`Detail`]).
    pub fn new(vertex: usize, mesh: &TriangleMesh, detail: Detail) -> SubmapMesh {
        let (points, triangles) = match detail {
            Detail::Full => (mesh.vertices.clone(), mesh.triangles.clone()),
            Detail::Display => cluster(mesh, display_cell),
            Detail::Moving => cluster(mesh, |d| {
                let cell = display_cell(d);
                if d > DISPLAY_NEAR_M { MOVING_FAR_SCALE * cell } else { cell }
            }),
        };
        SubmapMesh {
            id: next_upload_id(),
            vertex,
            positions: points.iter().map(|p| p.to_array()).collect(),
            indices: triangles.iter().flatten().copied().collect(),
            triangles: mesh.triangles.len(),
            drawn_triangles: triangles.len(),
            bounds: mesh.bounds(),
        }
    }
}

/// Vertex clustering with cells of `cell(distance from the origin)`: merged points and the triangles that keep
/// three cells.
fn cluster(mesh: &TriangleMesh, cell: impl Fn(f32) -> f32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    use std::collections::{HashMap, HashSet};
    let mut cells: HashMap<(i32, i32, i32, i32), u32> = HashMap::new();
    let mut sums: Vec<(Vec3, f32)> = Vec::new();
    let index: Vec<u32> = mesh
        .vertices
        .iter()
        .map(|p| {
            let cell = cell(p.length());
            let q = (*p / cell).floor();
            let key = (q.x as i32, q.y as i32, q.z as i32, cell.to_bits() as i32);
            let k = *cells.entry(key).or_insert_with(|| {
                sums.push((Vec3::ZERO, 0.0));
                (sums.len() - 1) as u32
            });
            sums[k as usize].0 += *p;
            sums[k as usize].1 += 1.0;
            k
        })
        .collect();
    let points = sums.iter().map(|(s, n)| *s / *n).collect();
    let mut seen = HashSet::new();
    let triangles = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| index[i as usize]))
        .filter(|[a, b, c]| a != b && b != c && a != c)
        .filter(|t| {
            let mut key = *t;
            key.sort_unstable();
            seen.insert(key)
        })
        .collect();
    (points, triangles)
}

/// The teach lidar returns a submap was reconstructed from ([`crate::map::SubmapMap::vertex_points`]), thinned
/// to one a display cell (half of [`display_cell`]) and coloured by height above the vertex's ground.
pub struct TeachPoints {
    pub id: u64,
    pub vertex: usize,
    pub points: Vec<OverlayVertex>,
    /// Returns before thinning.
    pub returns: usize,
}

/// Heights of the teach points' colour ramp, m above the vertex frame's origin (the teach lidar, ≈ 2 m above
/// the ground): ground dark, roofs and canopies light.
const TEACH_HEIGHTS_M: (f32, f32) = (-2.5, 6.0);

impl TeachPoints {
    pub fn new(vertex: usize, returns: &[DVec3]) -> TeachPoints {
        use std::collections::HashSet;
        let mut seen = HashSet::new();
        let (lo, hi) = TEACH_HEIGHTS_M;
        let points = returns
            .iter()
            .map(|p| p.as_vec3())
            .filter(|p| {
                let cell = 0.5 * display_cell(p.length());
                let q = (*p / cell).floor();
                seen.insert((q.x as i32, q.y as i32, q.z as i32, cell.to_bits()))
            })
            .map(|p| {
                let t = ((p.z - lo) / (hi - lo)).clamp(0.0, 1.0);
                let [r, g, b] = colormap::intensity(0.25 + 0.75 * t);
                OverlayVertex { position: p.to_array(), colour: [r, g, b, 255] }
            })
            .collect();
        TeachPoints { id: next_upload_id(), vertex, points, returns: returns.len() }
    }

    /// Vertex `vertex`'s teach points: the map at `map_dir` names its teach sequence, looked for in `roots`
    /// (the data root) and beside the map folder.
    pub fn load(
        map_dir: &std::path::Path,
        roots: &[std::path::PathBuf],
        vertex: usize,
        progress: &dyn crate::progress::Progress,
    ) -> Result<TeachPoints, String> {
        let map = crate::map::SubmapMap::read(map_dir).map_err(|e| e.to_string())?;
        let mut places: Vec<std::path::PathBuf> = roots.iter().map(|r| r.join(&map.teach_sequence)).collect();
        if let Some(parent) = map_dir.parent() {
            places.push(parent.join(&map.teach_sequence));
        }
        let Some(root) = places.iter().find(|p| crate::dataset::is_sequence_folder(p)) else {
            let looked: Vec<String> = places.iter().map(|p| p.display().to_string()).collect();
            return Err(format!(
                "the map's teach sequence {} was not found (looked in {})",
                map.teach_sequence,
                looked.join(", ")
            ));
        };
        let teach = crate::dataset::Sequence::open(root).map_err(|e| e.to_string())?;
        let returns = map.vertex_points(&teach, vertex, progress).map_err(|e| e.to_string())?;
        Ok(TeachPoints::new(vertex, &returns))
    }
}

/// What the scene shows (persisted with the viewer's settings).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SceneOptions {
    /// Colour the submap by each point's range from the shown radar pose (the patch colormap), else grey.
    pub colour_by_range: bool,
    /// The patch's hit footprints and rays.
    pub show_patch: bool,
    /// Prior and ground-truth poses beside the shown one.
    pub show_other_poses: bool,
    /// Radius of the scan-plane discs, m.
    pub disc_radius_m: f32,
    /// Every n-th row and column of the patch drawn as a ray.
    pub ray_stride: usize,
    /// The teach lidar returns the submap was built from.
    pub show_teach_points: bool,
    /// Every triangle of the submap instead of the display mesh (slower to draw).
    pub full_detail: bool,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions {
            colour_by_range: false,
            show_patch: true,
            show_other_poses: true,
            disc_radius_m: 20.0,
            ray_stride: 10,
            show_teach_points: false,
            full_detail: false,
        }
    }
}

/// The radar poses to draw, each `T_radar←vertex` in the inspection's vertex frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct ScenePoses {
    pub prior: Option<DMat4>,
    pub truth: Option<DMat4>,
}

/// A patch pixel's hit, for picking.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchHit {
    pub row: usize,
    pub col: usize,
    pub position: Vec3,
    pub range_m: f32,
}

/// The overlay of one frame and azimuth: everything but the mesh.
#[derive(Default)]
pub struct Overlay {
    /// Opaque triangles: the patch's hit footprints.
    pub footprints: Vec<OverlayVertex>,
    /// Line list: axes, rays, disc rims, the beam.
    pub lines: Vec<OverlayVertex>,
    /// Translucent triangles: the scan-plane discs.
    pub translucent: Vec<OverlayVertex>,
    pub hits: Vec<PatchHit>,
    /// The radar's position and the selected beam's direction when that azimuth was measured, vertex frame.
    pub radar: Vec3,
    pub beam: Vec3,
    /// Pixels of the patch and how many hit.
    pub pixels: usize,
}

/// Colours of the three poses: shown (estimate), prior, ground truth.
pub const SHOWN_COLOUR: [u8; 3] = [240, 140, 30];
pub const PRIOR_COLOUR: [u8; 3] = [70, 130, 230];
pub const TRUTH_COLOUR: [u8; 3] = [40, 190, 80];
/// The patch's frustum edges and the picked pixel: the patch panel's red border.
const PATCH_RED: [u8; 3] = [220, 20, 20];

fn rgba(c: [u8; 3], a: u8) -> [u8; 4] {
    [c[0], c[1], c[2], a]
}

fn vtx(p: DVec3, colour: [u8; 4]) -> OverlayVertex {
    OverlayVertex { position: p.as_vec3().to_array(), colour }
}

/// One azimuth's patch and where it was seen from.
pub struct BeamPatch<'a> {
    /// `T_radar←vertex` of the scan (the shown pose) and of this azimuth's moment.
    pub pose: DMat4,
    pub beam_pose: DMat4,
    pub azimuth_rad: f64,
    pub config: &'a crate::patch::PatchConfig,
    /// `size × size` ranges, row-major; 0 is a miss. Empty: no patch.
    pub ranges: &'a [f32],
}

impl<'a> BeamPatch<'a> {
    /// Azimuth `azimuth` of an inspected frame.
    pub fn of(fi: &'a FrameInspection, azimuth: usize) -> BeamPatch<'a> {
        let a = azimuth.min(fi.azimuths().saturating_sub(1));
        BeamPatch {
            pose: fi.pose,
            beam_pose: fi.beam_poses.get(a).copied().unwrap_or(fi.pose),
            azimuth_rad: fi.azimuths_rad.get(a).copied().unwrap_or(0.0),
            config: &fi.patch,
            ranges: if fi.patches.is_empty() { &[] } else { fi.patches.patch(a) },
        }
    }
}

/// The overlay of `fi` with azimuth `azimuth` selected and `picked` (row, column) of its patch marked.
pub fn overlay(
    fi: &FrameInspection,
    azimuth: usize,
    picked: Option<(usize, usize)>,
    poses: &ScenePoses,
    opts: &SceneOptions,
) -> Overlay {
    overlay_of(&BeamPatch::of(fi, azimuth), picked, poses, opts)
}

/// The overlay of one beam's patch.
pub fn overlay_of(bp: &BeamPatch, picked: Option<(usize, usize)>, poses: &ScenePoses, opts: &SceneOptions) -> Overlay {
    let mut o = Overlay::default();
    let az = bp.azimuth_rad;
    // The selected beam leaves the radar where it was when that azimuth was measured.
    let t_beam = se3::inverse(&bp.beam_pose);
    let (beam_origin, r_beam) = (se3::translation(&t_beam), se3::rotation(&t_beam) * DMat3::from_rotation_z(az));
    o.radar = beam_origin.as_vec3();
    o.beam = (r_beam * DVec3::X).as_vec3();
    pose_marks(&mut o, &bp.pose, SHOWN_COLOUR, opts.disc_radius_m as f64, true);
    if opts.show_other_poses {
        for (t, c) in [(poses.prior, PRIOR_COLOUR), (poses.truth, TRUTH_COLOUR)] {
            if let Some(t) = t {
                pose_marks(&mut o, &t, c, opts.disc_radius_m as f64, false);
            }
        }
    }
    // The selected beam in the scan plane, to the patch's far limit.
    let p = bp.config;
    let far = p.max_range_m as f64;
    let origin = o.radar.as_dvec3();
    o.lines.extend([vtx(origin, rgba(PATCH_RED, 255)), vtx(origin + far * o.beam.as_dvec3(), rgba(PATCH_RED, 255))]);
    let s = p.size;
    if bp.ranges.len() != s * s || s == 0 {
        return o;
    }
    o.pixels = s * s;
    let ranges = bp.ranges;
    let half = 0.5 * p.resolution_deg.to_radians();
    for r in 0..s {
        for c in 0..s {
            let v = ranges[r * s + c];
            if v <= 0.0 {
                continue;
            }
            let d = r_beam * p.pixel_direction(r, c);
            let hit = beam_origin + v as f64 * d;
            o.hits.push(PatchHit { row: r, col: c, position: hit.as_vec3(), range_m: v });
            if !opts.show_patch {
                continue;
            }
            // The pixel's footprint: its four angular corners at the hit's range, brought towards the radar by
            // half the display mesh's cell there (so that the merged surface does not cover it).
            let (th, ph) = (p.column_angle(c), p.row_angle(r));
            let lift = 0.03 + 0.5 * display_cell(hit.as_vec3().length()) as f64;
            let at = |dt: f64, dp: f64| beam_origin + (v as f64 - lift) * (r_beam * p.direction(th + dt, ph + dp));
            let col = rgba(colormap::range(v / PATCH_COLOUR_MAX_M), 255);
            let q = [at(-half, half), at(half, half), at(half, -half), at(-half, -half)];
            o.footprints.extend([q[0], q[1], q[2], q[0], q[2], q[3]].map(|x| vtx(x, col)));
        }
    }
    if opts.show_patch {
        // A sparse fan of rays, each from the radar to its hit (misses to the far limit, faint).
        let step = opts.ray_stride.max(1);
        let mut rays: Vec<(usize, usize)> = Vec::new();
        for r in (0..s).step_by(step) {
            for c in (0..s).step_by(step) {
                rays.push((r, c));
            }
        }
        for (r, c) in rays {
            let v = ranges[r * s + c];
            let d = r_beam * p.pixel_direction(r, c);
            let (end, col) = if v > 0.0 {
                (beam_origin + v as f64 * d, rgba(colormap::range(v / PATCH_COLOUR_MAX_M), 200))
            } else {
                (beam_origin + far * d, [200, 200, 200, 60])
            };
            o.lines.extend([vtx(beam_origin, [255, 255, 255, 90]), vtx(end, col)]);
        }
        // The frustum's four edges: the corner pixels' rays, to their hit or the far limit.
        for (r, c) in [(0, 0), (0, s - 1), (s - 1, s - 1), (s - 1, 0)] {
            let v = ranges[r * s + c];
            let len = if v > 0.0 { v as f64 } else { far };
            let end = beam_origin + len * (r_beam * p.pixel_direction(r, c));
            o.lines.extend([vtx(beam_origin, rgba(PATCH_RED, 255)), vtx(end, rgba(PATCH_RED, 255))]);
        }
    }
    if let Some((r, c)) = picked.filter(|&(r, c)| r < s && c < s) {
        let v = ranges[r * s + c];
        let len = if v > 0.0 { v as f64 } else { far };
        let d = r_beam * p.pixel_direction(r, c);
        let white = [255, 255, 255, 255];
        o.lines.extend([vtx(beam_origin, white), vtx(beam_origin + len * d, white)]);
        // A cross around the picked pixel, three pixels wide each way.
        let (th, ph) = (p.column_angle(c), p.row_angle(r));
        let w = 3.0 * p.resolution_deg.to_radians();
        let at = |dt: f64, dp: f64| beam_origin + (len - 0.05) * (r_beam * p.direction(th + dt, ph + dp));
        o.lines.extend([
            vtx(at(-w, 0.0), white),
            vtx(at(w, 0.0), white),
            vtx(at(0.0, -w), white),
            vtx(at(0.0, w), white),
        ]);
    }
    o
}

/// Axes (x red, y green, z blue, 3 m) of the radar pose `t_rv`, and its scan plane as a disc in `colour`.
fn pose_marks(o: &mut Overlay, t_rv: &DMat4, colour: [u8; 3], radius: f64, filled: bool) {
    let t_vr = se3::inverse(t_rv);
    let origin = se3::translation(&t_vr);
    let rot = se3::rotation(&t_vr);
    for (axis, c) in [(DVec3::X, [230, 40, 40]), (DVec3::Y, [40, 200, 40]), (DVec3::Z, [60, 90, 240])] {
        o.lines.extend([vtx(origin, rgba(c, 255)), vtx(origin + 3.0 * (rot * axis), rgba(c, 255))]);
    }
    const SEGMENTS: usize = 72;
    let rim = |k: usize| {
        let t = std::f64::consts::TAU * k as f64 / SEGMENTS as f64;
        origin + radius * (rot * DVec3::new(t.cos(), t.sin(), 0.0))
    };
    for k in 0..SEGMENTS {
        o.lines.extend([vtx(rim(k), rgba(colour, 230)), vtx(rim(k + 1), rgba(colour, 230))]);
        if filled {
            o.translucent.extend([
                vtx(origin, rgba(colour, 50)),
                vtx(rim(k), rgba(colour, 50)),
                vtx(rim(k + 1), rgba(colour, 50)),
            ]);
        }
    }
}

/// An orbit camera around a target, or the radar's own view along the selected beam.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Camera {
    /// The point orbited, vertex frame; None: the shown radar pose.
    pub target: Option<[f32; 3]>,
    /// Azimuth of the eye around the target and its elevation above the target's horizontal plane, radians.
    pub yaw: f32,
    pub pitch: f32,
    pub distance: f32,
    /// Look from the radar along the selected beam (the other fields are kept for going back).
    pub from_radar: bool,
    /// Vertical field of view, degrees.
    pub fov_deg: f32,
}

impl Default for Camera {
    fn default() -> Self {
        Camera { target: None, yaw: -2.2, pitch: 0.55, distance: 70.0, from_radar: false, fov_deg: 50.0 }
    }
}

impl Camera {
    /// The eye and the point it looks at, given the radar position and beam direction.
    pub fn eye_and_centre(&self, radar: Vec3, beam: Vec3) -> (Vec3, Vec3) {
        if self.from_radar {
            let ahead = Vec3::new(beam.x, beam.y, 0.0).normalize_or(Vec3::X);
            return (radar, radar + ahead);
        }
        let target = self.target.map_or(radar, Vec3::from_array);
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        (target + self.distance * Vec3::new(cp * cy, cp * sy, sp), target)
    }

    /// World (vertex frame) → clip space, wgpu's depth range [0, 1].
    pub fn view_proj(&self, aspect: f32, radar: Vec3, beam: Vec3) -> Mat4 {
        let (eye, centre) = self.eye_and_centre(radar, beam);
        let fov = if self.from_radar { self.fov_deg.min(30.0) } else { self.fov_deg };
        let near = if self.from_radar { 0.5 } else { (0.01 * self.distance).clamp(0.1, 5.0) };
        perspective(fov.to_radians(), aspect.max(1e-3), near, 3000.0) * look_at(eye, centre, Vec3::Z)
    }

    /// Drag by (dx, dy) points: orbit.
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        self.from_radar = false;
        self.yaw -= 0.008 * dx;
        self.pitch = (self.pitch + 0.008 * dy).clamp(-1.5, 1.5);
    }

    /// Drag by (dx, dy) points over a view `height` points high: move the target in the view plane.
    pub fn pan(&mut self, dx: f32, dy: f32, height: f32, radar: Vec3, beam: Vec3) {
        let (eye, centre) = self.eye_and_centre(radar, beam);
        let fwd = (centre - eye).normalize_or(Vec3::X);
        let right = fwd.cross(Vec3::Z).normalize_or(Vec3::Y);
        let up = right.cross(fwd);
        let scale = 2.0 * self.distance * (0.5 * self.fov_deg.to_radians()).tan() / height.max(1.0);
        let target = self.target.map_or(radar, Vec3::from_array);
        self.target = Some((target - scale * (dx * right - dy * up)).to_array());
        self.from_radar = false;
    }

    /// Scroll: zoom by `factor` (> 1 moves away).
    pub fn zoom(&mut self, factor: f32) {
        self.distance = (self.distance * factor).clamp(1.0, 2000.0);
    }
}

/// Right-handed perspective projection onto wgpu's clip space (depth 0 at `near`, 1 at `far`).
fn perspective(fov_y: f32, aspect: f32, near: f32, far: f32) -> Mat4 {
    let f = 1.0 / (0.5 * fov_y).tan();
    let d = far / (near - far);
    Mat4::from_cols(
        Vec4::new(f / aspect, 0.0, 0.0, 0.0),
        Vec4::new(0.0, f, 0.0, 0.0),
        Vec4::new(0.0, 0.0, d, -1.0),
        Vec4::new(0.0, 0.0, near * d, 0.0),
    )
}

/// Right-handed view matrix: the eye at `eye` looking at `centre`, `up` upwards.
fn look_at(eye: Vec3, centre: Vec3, up: Vec3) -> Mat4 {
    let f = (centre - eye).normalize_or(Vec3::X);
    let s = f.cross(up).normalize_or(Vec3::Y);
    let u = s.cross(f);
    Mat4::from_cols(
        Vec4::new(s.x, u.x, -f.x, 0.0),
        Vec4::new(s.y, u.y, -f.y, 0.0),
        Vec4::new(s.z, u.z, -f.z, 0.0),
        Vec4::new(-s.dot(eye), -u.dot(eye), f.dot(eye), 1.0),
    )
}

/// Where `p` lands in a view of `size` points (top-left origin), or None behind the eye.
pub fn project(view_proj: &Mat4, size: Vec2, p: Vec3) -> Option<Vec2> {
    let c = *view_proj * Vec4::new(p.x, p.y, p.z, 1.0);
    if c.w <= 1e-6 {
        return None;
    }
    let ndc = c.truncate() / c.w;
    Some(Vec2::new((ndc.x + 1.0) * 0.5 * size.x, (1.0 - ndc.y) * 0.5 * size.y))
}

/// The hit nearest to `at` (points, top-left origin of a view of `size`) within `radius` points that the camera at
/// `eye` sees: with `occluder`, a hit behind the drawn mesh is passed over for the next nearest.
pub fn pick(
    view_proj: &Mat4,
    size: Vec2,
    at: Vec2,
    hits: &[PatchHit],
    radius: f32,
    eye: Vec3,
    occluder: Option<&SubmapMesh>,
) -> Option<(usize, usize)> {
    let mut near: Vec<(f32, &PatchHit)> = hits
        .iter()
        .filter_map(|h| Some((project(view_proj, size, h.position)?.distance(at), h)))
        .filter(|(d, _)| *d <= radius)
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    near.into_iter().find(|(_, h)| occluder.is_none_or(|m| visible(m, eye, h.position))).map(|(_, h)| (h.row, h.col))
}

/// Whether no triangle of `mesh` crosses the segment from `eye` to `p`, short of the lift that raises a footprint
/// off the display mesh there (and a few centimetres).
fn visible(mesh: &SubmapMesh, eye: Vec3, p: Vec3) -> bool {
    let span = p - eye;
    let len = span.length();
    let slack = 0.08 + 0.5 * display_cell(p.length());
    if len <= slack {
        return true;
    }
    let (dir, t_max) = (span / len, len - slack);
    let at = |i: u32| Vec3::from(mesh.positions[i as usize]);
    !mesh.indices.chunks_exact(3).any(|t| ray_hits_triangle(eye, dir, t_max, at(t[0]), at(t[1]), at(t[2])))
}

/// Möller–Trumbore: whether the ray `o + t·d`, 0 < t < `t_max`, crosses the triangle `a b c`.
fn ray_hits_triangle(o: Vec3, d: Vec3, t_max: f32, a: Vec3, b: Vec3, c: Vec3) -> bool {
    let (e1, e2) = (b - a, c - a);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-9 {
        return false;
    }
    let inv = 1.0 / det;
    let s = o - a;
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let q = s.cross(e1);
    let v = d.dot(q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return false;
    }
    let t = e2.dot(q) * inv;
    t > 1e-4 && t < t_max
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_projects_its_target_to_the_centre_and_picks_the_nearest_hit() {
        let cam = Camera::default();
        let radar = Vec3::new(5.0, -3.0, 1.0);
        let vp = cam.view_proj(1.5, radar, Vec3::X);
        let size = Vec2::new(600.0, 400.0);
        let c = project(&vp, size, radar).unwrap();
        assert!((c - Vec2::new(300.0, 200.0)).length() < 1e-3, "{c}");
        let hits = [
            PatchHit { row: 1, col: 2, position: radar, range_m: 10.0 },
            PatchHit { row: 3, col: 4, position: radar + Vec3::new(0.0, 0.0, 20.0), range_m: 10.0 },
        ];
        let eye = cam.eye_and_centre(radar, Vec3::X).0;
        assert_eq!(pick(&vp, size, Vec2::new(303.0, 198.0), &hits, 8.0, eye, None), Some((1, 2)));
        assert_eq!(pick(&vp, size, Vec2::new(10.0, 10.0), &hits, 8.0, eye, None), None);
        // A wall across the line of sight hides the hit at the radar: a hit in front of the wall, a little
        // farther from the click, is picked instead.
        let mid = 0.5 * (eye + radar);
        let n = (radar - eye).normalize();
        let u = n.any_orthonormal_vector();
        let v = n.cross(u);
        let corner = |deg: f32| mid + 60.0 * (deg.to_radians().cos() * u + deg.to_radians().sin() * v);
        let wall =
            TriangleMesh { vertices: vec![corner(0.0), corner(120.0), corner(240.0)], triangles: vec![[0, 1, 2]] };
        let wall = SubmapMesh::new(0, &wall, Detail::Full);
        let depth = 0.25 * (radar - eye).length();
        let front = PatchHit { row: 7, col: 8, position: eye + depth * n + 0.005 * depth * u, range_m: 10.0 };
        let centre = Vec2::new(300.0, 200.0);
        assert_eq!(pick(&vp, size, centre, &[hits[0], front], 8.0, eye, None), Some((1, 2)));
        assert_eq!(pick(&vp, size, centre, &[hits[0], front], 8.0, eye, Some(&wall)), Some((7, 8)));
        assert_eq!(pick(&vp, size, centre, &hits[..1], 8.0, eye, Some(&wall)), None);
        // Looking from the radar along the beam: a point ahead on the beam is at the centre.
        let from = Camera { from_radar: true, ..cam };
        let beam = Vec3::new(0.0, 1.0, 0.0);
        let vp = from.view_proj(1.5, radar, beam);
        let c = project(&vp, size, radar + 30.0 * beam).unwrap();
        assert!((c - Vec2::new(300.0, 200.0)).length() < 1e-2, "{c}");
        assert!(project(&vp, size, radar - 30.0 * beam).is_none(), "behind the eye");
    }

    #[test]
    fn display_mesh_merges_far_vertices_and_keeps_near_ones() {
        // A 200 m × 200 m grid of 0.25 m squares around the origin.
        let n = 801;
        let mut mesh = TriangleMesh { vertices: Vec::new(), triangles: Vec::new() };
        for j in 0..n {
            for i in 0..n {
                mesh.vertices.push(Vec3::new(-100.0 + 0.25 * i as f32, -100.0 + 0.25 * j as f32, 0.0));
            }
        }
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let k = (j * n + i) as u32;
                mesh.triangles.push([k, k + 1, k + n as u32 + 1]);
                mesh.triangles.push([k, k + n as u32 + 1, k + n as u32]);
            }
        }
        let full = SubmapMesh::new(0, &mesh, Detail::Full);
        let shown = SubmapMesh::new(0, &mesh, Detail::Display);
        assert_eq!(full.drawn_triangles, mesh.triangles.len());
        assert!(
            shown.drawn_triangles * 5 < full.drawn_triangles,
            "{} of {}",
            shown.drawn_triangles,
            full.drawn_triangles
        );
        assert_eq!(display_cell(5.0), DISPLAY_CELL_M);
        assert_eq!(display_cell(45.0), 4.0 * DISPLAY_CELL_M);
        // Still the plane z = 0, every index in range.
        assert!(shown.positions.iter().all(|p| p[2] == 0.0));
        assert!(shown.indices.iter().all(|&i| (i as usize) < shown.positions.len()));
        assert_eq!(shown.indices.len(), 3 * shown.drawn_triangles);
        // The moving mesh: the display mesh's vertices within 10 m, far fewer triangles beyond.
        let moving = SubmapMesh::new(0, &mesh, Detail::Moving);
        let near = |m: &SubmapMesh| {
            let mut v: Vec<[i32; 2]> = m
                .positions
                .iter()
                .filter(|p| p[0].hypot(p[1]) < 9.5)
                .map(|p| [(p[0] * 1e3).round() as i32, (p[1] * 1e3).round() as i32])
                .collect();
            v.sort_unstable();
            v
        };
        assert_eq!(near(&moving), near(&shown));
        assert!(
            moving.drawn_triangles * 3 < shown.drawn_triangles,
            "{} of {}",
            moving.drawn_triangles,
            shown.drawn_triangles
        );
    }

    #[test]
    fn teach_points_keep_one_return_a_cell_and_colour_by_height() {
        // 1 000 returns in one 2 cm cube near the origin, and two far apart at 50 m, high and low.
        let mut returns: Vec<DVec3> = (0..1000).map(|i| DVec3::new(3.0 + 1e-5 * i as f64, 1.0, -1.5)).collect();
        returns.extend([DVec3::new(50.0, 0.0, -2.5), DVec3::new(50.0, 0.0, 6.0)]);
        let p = TeachPoints::new(4, &returns);
        assert_eq!((p.vertex, p.returns, p.points.len()), (4, 1002, 3));
        let (low, high) = (p.points[1].colour, p.points[2].colour);
        let brightness = |c: [u8; 4]| c[0] as u32 + c[1] as u32 + c[2] as u32;
        assert!(brightness(high) > brightness(low) + 200, "{low:?} {high:?}");
        assert_ne!(p.id, TeachPoints::new(4, &returns).id);
    }

    #[test]
    fn orbit_pan_zoom_stay_bounded() {
        let mut cam = Camera::default();
        cam.orbit(100.0, 1e6);
        assert!(cam.pitch <= 1.5);
        cam.zoom(1e9);
        assert_eq!(cam.distance, 2000.0);
        cam.pan(10.0, 0.0, 400.0, Vec3::ZERO, Vec3::X);
        assert!(cam.target.is_some_and(|t| t.iter().all(|v| v.is_finite())));
    }
}
