//! Progress reporting and cancellation for long work, shared by the CLI (indicatif) and the viewer.

use std::sync::atomic::{AtomicBool, Ordering};

/// Receives progress from long-running core functions.
pub trait Progress: Sync {
    /// `done` of `total` steps finished; `stage` says what is being done.
    fn update(&self, stage: &str, done: u64, total: u64);
    /// Whether the caller asked to stop; long work checks it between steps.
    fn cancelled(&self) -> bool {
        false
    }
}

/// Progress that goes nowhere.
pub struct Silent;

impl Progress for Silent {
    fn update(&self, _: &str, _: u64, _: u64) {}
}

/// A cancellation flag that can be shared with a [`Progress`] implementation.
#[derive(Default)]
pub struct CancelFlag(AtomicBool);

impl CancelFlag {
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
    /// Clears the flag for the next job.
    pub fn reset(&self) {
        self.0.store(false, Ordering::Relaxed);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// The work was cancelled through [`Progress::cancelled`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;
