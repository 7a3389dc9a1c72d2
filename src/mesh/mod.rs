//! Triangle meshes: the submaps the forward model sees the world through, and the simulator's worlds.
//!
//! Coordinates are f32 in a local metric frame (a submap vertex's lidar frame, or a world's local frame), never
//! raw UTM/ENU coordinates: f32 has only ~6 cm of resolution at 600 km.

pub mod ply;
pub mod tracer;

pub use tracer::{Hit, Tracer};

use glam::{DMat4, DVec3, Vec3};
use std::fmt::Write as _;
use std::path::Path;

/// Coordinates beyond this (m) are refused: they are not a local frame and f32 would lose centimetres.
pub const MAX_ABS_COORD: f32 = 100_000.0;

/// A problem with a mesh. `origin` names the file (or says the mesh was built in memory).
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("{origin}: {problem}")]
    Invalid { origin: String, problem: String },
    #[error("{}: {err}", path.display())]
    Io {
        path: std::path::PathBuf,
        #[source]
        err: std::io::Error,
    },
}

impl MeshError {
    fn invalid(source: &str, problem: impl Into<String>) -> MeshError {
        MeshError::Invalid { origin: source.to_string(), problem: problem.into() }
    }
}

/// What validation dropped or noticed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshReport {
    /// Triangles with repeated indices or (near-)zero area, dropped.
    pub dropped_degenerate: usize,
}

/// An indexed triangle mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Validates and cleans a mesh: refuses no vertices, no triangles, non-finite or absurd coordinates and
    /// out-of-range indices; drops degenerate triangles and counts them. `source` names the origin in errors.
    pub fn validated(
        vertices: Vec<Vec3>,
        triangles: Vec<[u32; 3]>,
        source: &str,
    ) -> Result<(TriangleMesh, MeshReport), MeshError> {
        if vertices.is_empty() {
            return Err(MeshError::invalid(source, "mesh has no vertices"));
        }
        if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
            return Err(MeshError::invalid(source, format!("vertex {i} is not finite ({})", vertices[i])));
        }
        if let Some(i) = vertices.iter().position(|v| v.abs().max_element() > MAX_ABS_COORD) {
            return Err(MeshError::invalid(
                source,
                format!(
                    "vertex {i} at {} is more than {MAX_ABS_COORD} m from the origin: meshes must be in a local frame",
                    vertices[i]
                ),
            ));
        }
        let n = vertices.len() as u32;
        if let Some((k, t)) = triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&i| i >= n)) {
            return Err(MeshError::invalid(
                source,
                format!("triangle {k} has index {} but there are {n} vertices", t.iter().max().unwrap_or(&0)),
            ));
        }
        let before = triangles.len();
        let triangles: Vec<[u32; 3]> = triangles
            .into_iter()
            .filter(|t| {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                let area2 = (b - a).cross(c - a).length();
                t[0] != t[1] && t[1] != t[2] && t[0] != t[2] && area2 > 1e-10
            })
            .collect();
        let report = MeshReport { dropped_degenerate: before - triangles.len() };
        if triangles.is_empty() {
            return Err(MeshError::invalid(
                source,
                format!("mesh has no usable triangles ({before} given, {} degenerate)", report.dropped_degenerate),
            ));
        }
        Ok((TriangleMesh { vertices, triangles }, report))
    }

    /// Loads an OBJ file (all objects merged, polygons triangulated).
    pub fn load_obj(path: &Path) -> Result<(TriangleMesh, MeshReport), MeshError> {
        let source = path.display().to_string();
        if !path.exists() {
            return Err(MeshError::invalid(&source, "missing (mesh file)"));
        }
        let opts = tobj::LoadOptions { triangulate: true, single_index: true, ignore_points: true, ignore_lines: true };
        let (models, _materials) =
            tobj::load_obj(path, &opts).map_err(|e| MeshError::invalid(&source, format!("not a readable OBJ: {e}")))?;
        let mut vertices = Vec::new();
        let mut triangles = Vec::new();
        for m in &models {
            let base = vertices.len() as u32;
            vertices.extend(m.mesh.positions.chunks_exact(3).map(|p| Vec3::new(p[0], p[1], p[2])));
            triangles.extend(m.mesh.indices.chunks_exact(3).map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        }
        TriangleMesh::validated(vertices, triangles, &source)
    }

    /// Loads a PLY file (ASCII or binary; polygons fanned into triangles).
    pub fn load_ply(path: &Path) -> Result<(TriangleMesh, MeshReport), MeshError> {
        let source = path.display().to_string();
        if !path.exists() {
            return Err(MeshError::invalid(&source, "missing (mesh file)"));
        }
        let bytes = std::fs::read(path).map_err(|err| MeshError::Io { path: path.to_path_buf(), err })?;
        let (vertices, triangles) = ply::parse(&bytes).map_err(|e| MeshError::invalid(&source, e))?;
        TriangleMesh::validated(vertices, triangles, &source)
    }

    /// Loads an `.obj` or `.ply` mesh by the file's extension.
    pub fn load(path: &Path) -> Result<(TriangleMesh, MeshReport), MeshError> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("ply") => Self::load_ply(path),
            Some("obj") => Self::load_obj(path),
            _ => Err(MeshError::invalid(&path.display().to_string(), "unknown mesh format: expected .obj or .ply")),
        }
    }

    /// The OBJ text (1-based indices, millimetre-exact coordinates).
    pub fn to_obj(&self) -> String {
        let mut s = String::with_capacity(self.vertices.len() * 32 + self.triangles.len() * 24);
        for v in &self.vertices {
            let _ = writeln!(s, "v {} {} {}", v.x, v.y, v.z);
        }
        for t in &self.triangles {
            let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        s
    }

    /// The binary little-endian PLY bytes (float vertices, int triangles), as MeshLab or Open3D read them.
    pub fn to_ply(&self) -> Vec<u8> {
        let mut b = format!(
            "ply\nformat binary_little_endian 1.0\ncomment drlisa\nelement vertex {}\nproperty float x\n\
             property float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
            self.vertices.len(),
            self.triangles.len()
        )
        .into_bytes();
        for v in &self.vertices {
            for c in [v.x, v.y, v.z] {
                b.extend(c.to_le_bytes());
            }
        }
        for t in &self.triangles {
            b.push(3);
            for i in t {
                b.extend((*i as i32).to_le_bytes());
            }
        }
        b
    }

    /// Saves as `.ply` (binary) or `.obj` by the file's extension.
    pub fn save(&self, path: &Path) -> Result<(), MeshError> {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("ply")) {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|err| MeshError::Io { path: dir.to_path_buf(), err })?;
            }
            return std::fs::write(path, self.to_ply()).map_err(|err| MeshError::Io { path: path.to_path_buf(), err });
        }
        self.save_obj(path)
    }

    pub fn save_obj(&self, path: &Path) -> Result<(), MeshError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|err| MeshError::Io { path: dir.to_path_buf(), err })?;
        }
        std::fs::write(path, self.to_obj()).map_err(|err| MeshError::Io { path: path.to_path_buf(), err })
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.vertices
            .iter()
            .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), v| (lo.min(*v), hi.max(*v)))
    }

    /// The mesh with every vertex mapped by `t_ab` (from this mesh's frame b to frame a).
    pub fn transformed(&self, t_ab: &DMat4) -> TriangleMesh {
        let vertices = self
            .vertices
            .iter()
            .map(|v| t_ab.transform_point3(DVec3::new(v.x as f64, v.y as f64, v.z as f64)).as_vec3())
            .collect();
        TriangleMesh { vertices, triangles: self.triangles.clone() }
    }

    /// Appends another mesh's triangles.
    pub fn append(&mut self, other: &TriangleMesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// The three corners of triangle `k`.
    /// Drops the vertices no triangle uses, keeping the others in order.
    pub fn without_unused_vertices(mut self) -> TriangleMesh {
        let mut remap = vec![u32::MAX; self.vertices.len()];
        for t in &self.triangles {
            for &v in t {
                remap[v as usize] = 0;
            }
        }
        let mut kept = 0u32;
        let mut vertices = Vec::with_capacity(self.vertices.len());
        for (v, r) in self.vertices.iter().zip(remap.iter_mut()) {
            if *r == 0 {
                *r = kept;
                kept += 1;
                vertices.push(*v);
            }
        }
        for t in &mut self.triangles {
            *t = t.map(|v| remap[v as usize]);
        }
        self.vertices = vertices;
        self
    }

    pub fn triangle(&self, k: usize) -> [Vec3; 3] {
        self.triangles[k].map(|i| self.vertices[i as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> (Vec<Vec3>, Vec<[u32; 3]>) {
        (
            vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(1.0, 1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    #[test]
    fn unused_vertices_are_dropped_and_triangles_keep_their_corners() {
        let (mut v, _) = quad();
        v.insert(1, Vec3::splat(9.0));
        v.push(Vec3::splat(7.0));
        let m = TriangleMesh { vertices: v, triangles: vec![[0, 2, 3], [0, 3, 4]] };
        let before: Vec<[Vec3; 3]> = (0..2).map(|k| m.triangle(k)).collect();
        let m = m.without_unused_vertices();
        assert_eq!(m.vertices, quad().0);
        assert_eq!((0..2).map(|k| m.triangle(k)).collect::<Vec<_>>(), before);
    }

    #[test]
    fn validation() {
        let (v, mut t) = quad();
        t.push([0, 0, 1]); // repeated index
        t.push([0, 1, 1]);
        let (m, report) = TriangleMesh::validated(v.clone(), t, "test").unwrap();
        assert_eq!(m.triangles.len(), 2);
        assert_eq!(report.dropped_degenerate, 2);
        let e = TriangleMesh::validated(v.clone(), vec![[0, 1, 9]], "test").unwrap_err().to_string();
        assert!(e.contains("triangle 0 has index 9"), "{e}");
        let mut nan = v.clone();
        nan[2].y = f32::NAN;
        assert!(TriangleMesh::validated(nan, quad().1, "test").unwrap_err().to_string().contains("vertex 2"));
        let mut far = v.clone();
        far[1].x = 623_425.5;
        assert!(TriangleMesh::validated(far, quad().1, "test").unwrap_err().to_string().contains("local frame"));
        assert!(TriangleMesh::validated(vec![], vec![], "x").unwrap_err().to_string().contains("no vertices"));
        let collinear = vec![Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
        let e = TriangleMesh::validated(collinear, vec![[0, 1, 2]], "x").unwrap_err().to_string();
        assert!(e.contains("no usable triangles (1 given, 1 degenerate)"), "{e}");
    }

    #[test]
    fn obj_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let (v, t) = quad();
        let (m, _) = TriangleMesh::validated(v, t, "test").unwrap();
        let path = dir.path().join("sub/quad.obj");
        m.save_obj(&path).unwrap();
        let (back, report) = TriangleMesh::load_obj(&path).unwrap();
        assert_eq!(back, m);
        assert_eq!(report.dropped_degenerate, 0);
        std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n").unwrap();
        let e = TriangleMesh::load_obj(&path).unwrap_err().to_string();
        assert!(e.contains("quad.obj"), "{e}");
        std::fs::write(&path, "").unwrap();
        assert!(TriangleMesh::load_obj(&path).unwrap_err().to_string().contains("no vertices"));
        let missing = dir.path().join("none.obj");
        assert!(TriangleMesh::load_obj(&missing).unwrap_err().to_string().contains("missing"));
    }
}
