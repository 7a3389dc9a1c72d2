//! The integration tests, built as one binary: each file beside this one is a module, `common` their shared
//! helpers. One binary compiles and links drlisa's generic code once instead of once a file, which took most of
//! CI's build time. Run one file's tests with `cargo test --release --test integration viewer::`.

mod common;

mod bad_input;
mod cli;
mod eval;
mod imfil;
mod localize;
mod localize_data;
mod model;
mod odometry;
mod patches;
mod pyboreas_interop;
mod radar_processing;
mod simulator;
mod submaps;
mod viewer;
