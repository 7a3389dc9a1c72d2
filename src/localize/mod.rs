//! Localization: the optimizer (IMFIL); the cost, prior and tracker land with issue #7.

pub mod imfil;

pub use imfil::{ImfilOptions, ImfilResult, minimize};
