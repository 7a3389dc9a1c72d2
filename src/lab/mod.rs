//! Research diagnostics behind `drlisa lab`: what a forward model's cost says about each DoF. Not part of the
//! localizer: the core never imports this module, and this module may use the simulator (its oracles).
//!
//! - [`basin`]: 1-D sweeps of J_radar around ground truth per DoF, for models and for the simulator as the
//!   forward model; reports, JSON and their summary over drives.
//! - [`quality`]: a model's waveforms at ground truth scored against the measurement and two baselines.

pub mod basin;
pub mod quality;
