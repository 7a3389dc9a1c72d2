//! drlisa — Dr-LiSA: direct radar-lidar scan alignment for SE(3) localization.
//!
//! The headless core. It never depends on the viewer; the `drlisa` binary and the viewer only call it.
//!
//! - [`se3`]: SO(3)/SE(3) on glam f64 types (Barfoot conventions, pyboreas roll/pitch/yaw).
//! - [`dataset`]: the Boreas layout — radar PNG, lidar `.bin`, pose CSVs, calibration, sequences, result files.
//! - [`eval`]: localization errors and RMSE as pyboreas computes them.
//! - [`mesh`]: triangle meshes (OBJ) and the BVH ray tracer shared by patches and the simulator.
//! - [`localize`]: the cost and SE(3) prior, IMFIL, the sequence tracker, the RLT&R baseline, cost slices.
//! - [`map`]: teach submaps (vertices, reconstruction, map.json, submap selection).
//! - [`model`]: the forward model in tch, its losses, model files and training.
//! - [`odometry`]: SE(2) radar odometry from the scans (after DRO), with or without a gyro.
//! - [`patch`]: 61×61 lidar range patches per radar azimuth.
//! - [`radar`]: polar scans, range/Doppler correction, the per-azimuth filter, CFAR points.
//! - [`sim`]: the simulator of procedural worlds and Boreas-layout sequences.
//! - [`lab`]: research diagnostics behind `drlisa lab` (cost basins, model quality); may use the simulator.
//! - [`bench`]: the measurements behind `drlisa bench`.
//! - [`runtime`]: the compute device libtorch sees.
//! - `viewer` (feature `viewer`, default on): the egui/eframe debugging viewer. It sits on top of the core and
//!   no core module imports it.

pub mod bench;
pub mod dataset;
pub mod eval;
pub mod figures;
pub mod lab;
pub mod localize;
pub mod map;
pub mod mesh;
pub mod model;
pub mod odometry;
pub mod patch;
pub mod progress;
pub mod radar;
pub mod rng;
pub mod runtime;
pub mod se3;
pub mod sim;
#[cfg(feature = "viewer")]
pub mod viewer;

pub use dataset::{DatasetError, Sequence};
