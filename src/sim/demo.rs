//! The built-in demo data: one fixed world with a teach and a repeat drive, generated on first use into the user
//! cache and reused afterwards.

use super::{Route, SimConfig, SimError, SimOutput, simulate};
use crate::progress::Progress;
use std::path::PathBuf;

/// The demo world's seed (the shipped model is trained on other seeds).
pub const DEMO_SEED: u64 = 2026;

/// The demo's settings: ≈150 radar frames per drive; the teach lidar at 2 Hz with 512 firings per turn keeps
/// the whole demo under 500 MB while still giving a scan every few metres for the map.
pub fn config() -> SimConfig {
    let mut cfg = SimConfig { route: Route::Suburbs, seed: DEMO_SEED, frames: 150, repeats: 1, ..SimConfig::default() };
    cfg.radar.bins = 2900;
    cfg.lidar.columns = 512;
    cfg.lidar.rate_hz = 2.0;
    cfg
}

/// Where the demo lives; the folder name changes whenever its settings or the generator version do.
pub fn demo_dir() -> PathBuf {
    let cfg = serde_json::to_string(&config()).expect("plain data");
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let version = format!("{} {}", env!("CARGO_PKG_VERSION"), super::GENERATOR_VERSION);
    for b in cfg.bytes().chain(version.bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    crate::runtime::cache_dir().join(format!("demo-{:012x}", h & 0xffff_ffff_ffff))
}

/// The demo's sequences, generating them first when the cache does not have them complete.
pub fn ensure(progress: &dyn Progress) -> Result<SimOutput, SimError> {
    let cfg = config();
    let dir = demo_dir();
    let paths = |root: &std::path::Path| SimOutput {
        world_dir: root.join(format!("{}-world", cfg.prefix())),
        teach: root.join(format!("{}-teach", cfg.prefix())),
        repeats: (1..=cfg.repeats).map(|k| root.join(format!("{}-repeat{k}", cfg.prefix()))).collect(),
        recorded_distance_m: None,
    };
    if dir.join("COMPLETE").exists() {
        return Ok(paths(&dir));
    }
    // Generate beside the final folder and rename, so a cancelled or failed run never leaves a half demo.
    let tmp = dir.with_extension(format!("partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    simulate(&cfg, &tmp, progress)?;
    let io = |path: &std::path::Path, source| SimError::Io { path: path.to_path_buf(), source };
    std::fs::write(tmp.join("COMPLETE"), serde_json::to_string_pretty(&cfg).expect("plain data"))
        .map_err(|e| io(&tmp, e))?;
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| io(&dir, e))?;
    }
    std::fs::rename(&tmp, &dir).map_err(|e| io(&dir, e))?;
    Ok(paths(&dir))
}
