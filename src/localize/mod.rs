//! Localization, top to bottom: the objective of one scan ([`cost`]), the optimizer ([`imfil`]), an inverse
//! covariance from the sampled curvature ([`covariance`]), the RLT&R-style baseline ([`rltr`]) and the sequence
//! tracker that ties them to the odometry and the submaps ([`tracker`]); [`warp`] resamples one prediction for the
//! planar components of the pose.

pub mod basin;
pub mod cost;
pub mod covariance;
pub mod imfil;
pub mod inspect;
pub mod rltr;
pub mod slices;
pub mod terrain;
pub mod tracker;
pub mod warp;

pub use cost::{EvalTimes, Evaluation, MeasuredScan, Prior, ScanCost};
pub use imfil::{ImfilOptions, ImfilResult, minimize};
pub use tracker::{
    CoarseStage, FrameRecord, FrameStatus, InitialPose, LocalizeConfig, LocalizeError, MapContext, Method,
    PlanarWarpStage, TrackState, Tracker, localize_sequence,
};
