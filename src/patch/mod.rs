//! Lidar range patches (SPEC §5): what the forward model sees of the map for one radar azimuth.
//!
//! A patch is a `size × size` spherical grid (default 61 × 61, ±3° at 0.1°) centred on the azimuth's beam, or
//! below it by `elevation_deg` (rows reaching the ground nearer the radar, where its height shows most).
//! Pixel (row r, column c) looks along
//!
//! ```text
//! θ = −half + res·c          (column 0 at −3°; θ grows with the azimuth angle)
//! φ = e + half − res·r       (row 0 looks physically up; e = elevation_deg, 0 by default)
//! d = Rz(a) · (cos φ cos θ, cos φ sin θ, s · sin φ)      in the radar frame
//! ```
//! where `a` is the azimuth and `s = −1` when the radar frame's z axis points down (Boreas: x forward, y right,
//! z down), `+1` when it points up. So a target above the horizon lands in the top rows whatever the frame, and a
//! target at a larger azimuth angle lands right of the centre column: with Boreas' z-down frame, azimuth angles
//! grow clockwise seen from above, so "right" in the patch is right as seen from the radar looking out along its
//! beam — the convention of the paper's figures.
//!
//! A pixel holds the Euclidean distance to the closest mesh hit. Hits nearer than `min_range_m` are passed through
//! (the ray continues to farther surfaces); hits beyond `max_range_m` and misses give 0.
//!
//! Patches are rendered by [`raster`] (one frustum-culled BVH descent per patch, each triangle tested against the
//! pixels it can cover); [`PatchRenderer::render_into_by_rays`] traces every pixel's ray on its own and is the
//! reference it is tested and benchmarked against.

pub mod raster;

use crate::mesh::Tracer;
use glam::{DMat3, DMat4, DVec3, Mat3A, Vec3A};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Patch geometry. Defaults are the paper's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PatchConfig {
    /// Pixels per side (odd, so one column and one row sit on the beam axis). Default 61.
    pub size: usize,
    /// Angular spacing of pixels, degrees. Default 0.1 (so 61 pixels span ±3°).
    pub resolution_deg: f64,
    /// Hits nearer than this are skipped and the ray continues, m. Default 7.
    pub min_range_m: f32,
    /// Hits beyond this give 0, m. Default 120.
    pub max_range_m: f32,
    /// Whether the radar frame's z axis points down (Boreas). Default true.
    pub radar_z_down: bool,
    /// Elevation of the centre row above the beam's plane, degrees; negative looks down. Default 0 (the paper's
    /// patch, centred on the beam). Within ±half the field of view, so that the patch still holds the beam.
    pub elevation_deg: f64,
}

impl Default for PatchConfig {
    fn default() -> Self {
        PatchConfig {
            size: 61,
            resolution_deg: 0.1,
            min_range_m: 7.0,
            max_range_m: 120.0,
            radar_z_down: true,
            elevation_deg: 0.0,
        }
    }
}

impl PatchConfig {
    pub fn pixels(&self) -> usize {
        self.size * self.size
    }

    /// Half the field of view, degrees.
    pub fn half_fov_deg(&self) -> f64 {
        self.resolution_deg * (self.size as f64 - 1.0) / 2.0
    }

    /// Azimuth offset θ of column `c`, radians.
    pub fn column_angle(&self, c: usize) -> f64 {
        (-self.half_fov_deg() + self.resolution_deg * c as f64).to_radians()
    }

    /// Elevation φ of row `r` (positive is physically up), radians.
    pub fn row_angle(&self, r: usize) -> f64 {
        (self.top_deg() - self.resolution_deg * r as f64).to_radians()
    }

    /// Elevation of the top row, degrees.
    pub fn top_deg(&self) -> f64 {
        self.elevation_deg + self.half_fov_deg()
    }

    /// Checks the geometry makes sense.
    pub fn validate(&self) -> Result<(), String> {
        if self.size == 0 || self.size.is_multiple_of(2) {
            return Err(format!("patch size must be odd and positive, got {}", self.size));
        }
        if !(self.resolution_deg > 0.0 && self.half_fov_deg() < 45.0) {
            return Err(format!("patch resolution {}° gives a field of view beyond ±45°", self.resolution_deg));
        }
        // The raster's pyramid holds the top (bottom) row only while it looks above (below) the beam's plane.
        if !(self.elevation_deg.abs() <= self.half_fov_deg() + 1e-9
            && self.elevation_deg.abs() + self.half_fov_deg() < 45.0)
        {
            return Err(format!(
                "patch elevation {}° must lie within half the field of view (±{}°) and keep the rows within ±45°",
                self.elevation_deg,
                self.half_fov_deg()
            ));
        }
        if !(self.min_range_m >= 0.0 && self.max_range_m > self.min_range_m) {
            return Err(format!("range limits {}..{} m are not increasing", self.min_range_m, self.max_range_m));
        }
        Ok(())
    }

    /// Unit direction at azimuth offset θ and elevation φ (radians, φ physically up) in the radar frame of
    /// azimuth 0: `(cos φ cos θ, cos φ sin θ, s · sin φ)`.
    pub fn direction(&self, theta: f64, phi: f64) -> DVec3 {
        let s = if self.radar_z_down { -1.0 } else { 1.0 };
        let ((sp, cp), (st, ct)) = (phi.sin_cos(), theta.sin_cos());
        DVec3::new(cp * ct, cp * st, s * sp)
    }

    /// The direction pixel (row r, column c) looks along, in the radar frame of azimuth 0.
    pub fn pixel_direction(&self, r: usize, c: usize) -> DVec3 {
        self.direction(self.column_angle(c), self.row_angle(r))
    }

    /// Unit directions of every pixel in the frame of azimuth 0 (row-major).
    fn local_directions(&self) -> Vec<Vec3A> {
        (0..self.pixels()).map(|i| self.pixel_direction(i / self.size, i % self.size).as_vec3().into()).collect()
    }
}

/// Whether the radar frame's z axis points down, given `T_radar_lidar` and a lidar frame with z up.
pub fn radar_z_down(t_radar_lidar: &DMat4) -> bool {
    // The radar z axis expressed in the lidar frame is the third row of C_radar_lidar.
    crate::se3::rotation(t_radar_lidar).row(2).z < 0.0
}

/// Patches of many azimuths, `[n][row][col]` flat, ready for the model's `[B,1,size,size]` input.
#[derive(Clone, Debug, PartialEq)]
pub struct PatchStack {
    pub size: usize,
    pub ranges: Vec<f32>,
}

impl PatchStack {
    pub fn len(&self) -> usize {
        self.ranges.len() / (self.size * self.size).max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.ranges.is_empty()
    }

    /// Patch `i`, row-major.
    pub fn patch(&self, i: usize) -> &[f32] {
        let n = self.size * self.size;
        &self.ranges[i * n..(i + 1) * n]
    }

    /// Range at (row, col) of patch `i`.
    pub fn at(&self, i: usize, row: usize, col: usize) -> f32 {
        self.patch(i)[row * self.size + col]
    }
}

/// How patches are computed. Both give the same ranges (up to rays grazing cracks between triangles).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PatchMethod {
    /// One frustum-culled BVH descent per patch, each triangle tested against the pixels it can cover. Default.
    #[default]
    Raster,
    /// Every pixel's ray traced on its own (the plain approach, and the reference).
    RayByRay,
}

/// Renders range patches from one submap's tracer.
pub struct PatchRenderer<'a> {
    tracer: &'a Tracer,
    config: PatchConfig,
    local: Vec<Vec3A>,
    raster: raster::Raster,
    method: PatchMethod,
}

impl<'a> PatchRenderer<'a> {
    pub fn new(tracer: &'a Tracer, config: PatchConfig) -> PatchRenderer<'a> {
        PatchRenderer {
            tracer,
            local: config.local_directions(),
            raster: raster::Raster::new(&config),
            config,
            method: PatchMethod::default(),
        }
    }

    /// The same renderer computing patches by `method`.
    pub fn with_method(self, method: PatchMethod) -> PatchRenderer<'a> {
        PatchRenderer { method, ..self }
    }

    pub fn config(&self) -> &PatchConfig {
        &self.config
    }

    /// Renders the patch of the beam at `azimuth_rad` for the radar pose `t_rm` (map → radar) into `out`.
    pub fn render_into(&self, t_rm: &DMat4, azimuth_rad: f64, out: &mut [f32]) {
        match self.method {
            PatchMethod::Raster => {
                let (origin, beam) = beam_frame(t_rm, azimuth_rad);
                self.raster.render(self.tracer, origin, beam, out);
            }
            PatchMethod::RayByRay => self.render_into_by_rays(t_rm, azimuth_rad, out),
        }
    }

    /// The same patch by tracing each pixel's ray on its own: the reference for [`Self::render_into`].
    pub fn render_into_by_rays(&self, t_rm: &DMat4, azimuth_rad: f64, out: &mut [f32]) {
        let (origin, m) = beam_frame(t_rm, azimuth_rad);
        let (tmin, tmax) = (self.config.min_range_m, self.config.max_range_m);
        for (px, d) in out.iter_mut().zip(&self.local) {
            *px = self.tracer.closest_hit(origin, m * *d, tmin, tmax).map_or(0.0, |h| h.t);
        }
    }

    /// One patch.
    pub fn render(&self, t_rm: &DMat4, azimuth_rad: f64) -> Vec<f32> {
        let mut out = vec![0.0; self.config.pixels()];
        self.render_into(t_rm, azimuth_rad, &mut out);
        out
    }

    /// One patch, traced ray by ray.
    pub fn render_by_rays(&self, t_rm: &DMat4, azimuth_rad: f64) -> Vec<f32> {
        let mut out = vec![0.0; self.config.pixels()];
        self.render_into_by_rays(t_rm, azimuth_rad, &mut out);
        out
    }

    /// The patches of a whole scan: azimuth `i` at pose `t_rm[i]`, in parallel over azimuths.
    pub fn render_scan(&self, t_rm: &[DMat4], azimuths_rad: &[f64]) -> PatchStack {
        assert_eq!(t_rm.len(), azimuths_rad.len(), "one pose per azimuth");
        let n = self.config.pixels();
        let mut ranges = vec![0.0f32; n * azimuths_rad.len()];
        ranges
            .par_chunks_mut(n)
            .zip(t_rm.par_iter().zip(azimuths_rad.par_iter()))
            .for_each(|(out, (t, &a))| self.render_into(t, a, out));
        PatchStack { size: self.config.size, ranges }
    }
}

/// The sensor position in the map frame and the rotation from the beam frame of `azimuth_rad` to the map frame.
fn beam_frame(t_rm: &DMat4, azimuth_rad: f64) -> (Vec3A, Mat3A) {
    let t_mr = crate::se3::inverse(t_rm);
    let origin: Vec3A = t_mr.col(3).truncate().as_vec3().into();
    let rz = DMat3::from_rotation_z(azimuth_rad);
    (origin, Mat3A::from((crate::se3::rotation(&t_mr) * rz).as_mat3()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_angles() {
        let c = PatchConfig::default();
        assert!(c.validate().is_ok());
        assert!((c.column_angle(0).to_degrees() + 3.0).abs() < 1e-12);
        assert!((c.column_angle(60).to_degrees() - 3.0).abs() < 1e-12);
        assert!(c.column_angle(30).abs() < 1e-15);
        assert!((c.row_angle(0).to_degrees() - 3.0).abs() < 1e-12);
        assert!(PatchConfig { size: 60, ..c }.validate().is_err());
        assert!(PatchConfig { min_range_m: 130.0, ..c }.validate().is_err());
        // Lowered: rows +2° … −10° at 0.2°; the beam's plane still inside.
        let low = PatchConfig { resolution_deg: 0.2, elevation_deg: -4.0, ..c };
        assert!(low.validate().is_ok());
        assert!((low.row_angle(0).to_degrees() - 2.0).abs() < 1e-12);
        assert!(low.row_angle(10).abs() < 1e-12 && (low.row_angle(60).to_degrees() + 10.0).abs() < 1e-12);
        assert!((low.column_angle(0).to_degrees() + 6.0).abs() < 1e-12);
        assert!(PatchConfig { elevation_deg: -6.5, ..low }.validate().unwrap_err().contains("elevation"));
        assert!(PatchConfig { elevation_deg: f64::NAN, ..low }.validate().is_err());
    }

    #[test]
    fn boreas_radar_frame_is_z_down() {
        let t = crate::dataset::calib::parse_matrix4(
            "9.992278543886063957e-01 3.928988437170594095e-02 0 0\n3.928988437170594095e-02 -9.992278543886063957e-01 0 0\n0 0 -1 0.21\n0 0 0 1\n",
        )
        .unwrap();
        assert!(radar_z_down(&t));
        assert!(!radar_z_down(&DMat4::IDENTITY));
    }
}
