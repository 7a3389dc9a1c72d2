//! drlisa — Dr-LiSA: direct radar-lidar scan alignment for SE(3) localization.
//!
//! The headless core. It never depends on the viewer; the `drlisa` binary and the viewer only call it.
//!
//! - [`se3`]: SO(3)/SE(3) on glam f64 types (Barfoot conventions, pyboreas roll/pitch/yaw).
//! - [`dataset`]: the Boreas layout — radar PNG, lidar `.bin`, pose CSVs, calibration, sequences, result files.
//! - [`runtime`]: the compute device libtorch sees.

pub mod dataset;
pub mod runtime;
pub mod se3;

pub use dataset::{DatasetError, Sequence};
