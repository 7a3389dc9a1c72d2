//! Localization, top to bottom: the configuration and its presets ([`config`]), the objective of one scan
//! ([`cost`]), the optimizer ([`imfil`]) and the solves built on it (`solve`), an inverse covariance from the
//! sampled curvature ([`covariance`]), the RLT&R-style baseline ([`rltr`]) and the sequence tracker that ties them
//! to the odometry and the submaps ([`tracker`]), with what it records of each frame ([`record`]); [`warp`]
//! resamples one prediction for the planar components of the pose, [`terrain`] gives the prior the teach map's
//! ground.

pub mod config;
pub mod cost;
pub mod covariance;
pub mod imfil;
pub mod inspect;
pub mod record;
pub mod rltr;
pub mod run;
pub mod slices;
mod solve;
pub mod terrain;
pub mod tracker;
pub mod warp;

pub use config::Preset;
pub use cost::{EvalTimes, Evaluation, MeasuredScan, Prior, ScanCost};
pub use imfil::{ImfilOptions, ImfilResult, minimize};
pub use tracker::{
    CoarseStage, FrameRecord, FrameStatus, InitialPose, LocalizeConfig, LocalizeError, MapContext, Method, MotionCheck,
    PlanarWarpStage, TrackState, Tracker, TrackerState, localize_sequence,
};
