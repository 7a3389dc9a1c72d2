//! What `drlisa odometry` writes for a sequence, and the reuse of an earlier run by `localize`:
//!
//! - `<seq>.txt`: pyboreas' odometry result, one row per radar frame: the frame's µs stamp, then the top 3×4 of
//!   `T_rk_r0` row-major (radar frame 0 into radar frame k);
//! - `<seq>.csv`: drlisa's odometry format ([`crate::dataset::odometry`]), velocities included;
//! - `<seq>.frames.csv`: per frame what the estimator did (guards, standstill, gyro, problems, time);
//! - `<seq>.json`: the settings and the frames it was computed for, written last: a run with no `.json`, or one
//!   for other settings, is not reused.
//!
//! Each file is written to a temporary name and renamed, so none is ever half-written.

use super::{FrameStatus, Gyro, OdometryConfig, OdometryError, estimate};
use crate::dataset::odometry::Odometry;
use crate::dataset::{DatasetError, Sequence, write_atomic};
use crate::progress::Progress;
use crate::se3;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The settings and inputs a run was computed for (the `.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunKey {
    pub sequence: String,
    pub config: OdometryConfig,
    /// Whether the gyro was used (`--gyro auto` on a sequence with one).
    pub gyro: bool,
    pub frames: usize,
    pub first_us: i64,
    pub last_us: i64,
    /// Sizes and modification times of the radar files and the gyro file, hashed: a sequence written again
    /// under the same name and stamps is not taken for the old one.
    pub fingerprint: String,
}

/// A finished run.
pub struct OdometryRun {
    pub odometry: Odometry,
    pub frames: Vec<FrameStatus>,
    /// The `.csv` it is in.
    pub csv: PathBuf,
    /// It was read back from an earlier run rather than computed.
    pub reused: bool,
}

pub fn key(seq: &Sequence, config: &OdometryConfig, gyro: bool) -> RunKey {
    RunKey {
        sequence: seq.name.clone(),
        config: *config,
        gyro,
        frames: seq.radar.len(),
        first_us: seq.radar.first().map_or(0, |f| f.timestamp_us),
        last_us: seq.radar.last().map_or(0, |f| f.timestamp_us),
        fingerprint: fingerprint(seq),
    }
}

fn fingerprint(seq: &Sequence) -> String {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    let gyro = seq.root.join(super::gyro::RELATIVE_PATH);
    for path in seq.radar.iter().map(|f| f.path.as_path()).chain(std::iter::once(gyro.as_path())) {
        if let Ok(m) = std::fs::metadata(path) {
            m.len().hash(&mut h);
            m.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok()).hash(&mut h);
        }
    }
    format!("{:016x}", h.finish())
}

/// The radar odometry of `seq` with the default settings and its gyro, computed on first use into the cache
/// folder (one folder per sequence path, [`crate::runtime::cache_dir`]) and read back after.
pub fn cached(seq: &Sequence, progress: &dyn Progress) -> Result<Odometry, OdometryError> {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    seq.root.canonicalize().unwrap_or_else(|_| seq.root.clone()).hash(&mut h);
    let dir = crate::runtime::cache_dir().join("odometry").join(format!("{}-{:016x}", seq.name, h.finish()));
    Ok(load_or_compute(seq, &OdometryConfig::default(), true, &dir, progress)?.odometry)
}

/// pyboreas' odometry rows: stamp, then `T_rk_r0`'s top 3×4.
pub fn pyboreas_text(odometry: &Odometry) -> String {
    let mut s = String::with_capacity(odometry.rows.len() * 220);
    for r in &odometry.rows {
        let _ = write!(s, "{}", r.time_us);
        for row in se3::to_rows4(&se3::inverse(&r.pose())).iter().take(3) {
            for v in row {
                let _ = write!(s, " {v:?}");
            }
        }
        s.push('\n');
    }
    s
}

pub fn frames_csv(frames: &[FrameStatus]) -> String {
    let mut s = String::from(
        "frame,time_us,vx,vy,omega,iterations,pixels,on_map,gyro,gyro_bias,standstill,yaw_rate_guard,\
         acceleration_guard,predicted,seconds,problem\n",
    );
    for f in frames {
        let _ = writeln!(
            s,
            "{},{},{:.6},{:.6},{:.8},{},{},{},{},{:.3e},{},{},{},{},{:.4},\"{}\"",
            f.frame,
            f.time_us,
            f.vx,
            f.vy,
            f.omega,
            f.iterations,
            f.pixels,
            f.on_map,
            f.gyro as u8,
            f.gyro_bias,
            f.standstill as u8,
            f.yaw_rate_guard as u8,
            f.acceleration_guard as u8,
            f.predicted as u8,
            f.seconds,
            f.problem.replace('"', "'")
        );
    }
    s
}

/// Writes the four files of a run into `dir`; refuses the sequence's own folder.
pub fn write(
    dir: &Path,
    seq: &Sequence,
    key: &RunKey,
    odometry: &Odometry,
    frames: &[FrameStatus],
) -> Result<PathBuf, OdometryError> {
    if let (Ok(a), Ok(b)) = (dir.canonicalize(), seq.root.canonicalize())
        && a.starts_with(&b)
    {
        return Err(OdometryError::Input {
            path: dir.to_path_buf(),
            problem: "is inside the sequence folder; odometry never writes into a dataset".into(),
        });
    }
    let name = &seq.name;
    let csv = dir.join(format!("{name}.csv"));
    let json = dir.join(format!("{name}.json"));
    // The .json marks a complete run: remove a stale one before anything else changes.
    if json.exists() {
        std::fs::remove_file(&json).map_err(|e| DatasetError::io(&json, e))?;
    }
    write_atomic(&dir.join(format!("{name}.txt")), pyboreas_text(odometry).as_bytes())?;
    write_atomic(&csv, odometry.to_csv().as_bytes())?;
    write_atomic(&dir.join(format!("{name}.frames.csv")), frames_csv(frames).as_bytes())?;
    let text = serde_json::to_string_pretty(key).expect("JSON of plain data");
    write_atomic(&json, text.as_bytes())?;
    Ok(csv)
}

/// An earlier run in `dir` for exactly `key`, if there is one.
pub fn reusable(dir: &Path, key: &RunKey) -> Option<Odometry> {
    let text = std::fs::read_to_string(dir.join(format!("{}.json", key.sequence))).ok()?;
    let old: RunKey = serde_json::from_str(&text).ok()?;
    if &old != key {
        return None;
    }
    let odo = Odometry::read(&dir.join(format!("{}.csv", key.sequence))).ok()?;
    (odo.rows.len() == key.frames).then_some(odo)
}

/// The radar odometry of `seq` in `dir`: reused when an earlier run there had the same settings and frames,
/// computed and written otherwise. `use_gyro` asks for the sequence's gyro when it has one.
pub fn load_or_compute(
    seq: &Sequence,
    config: &OdometryConfig,
    use_gyro: bool,
    dir: &Path,
    progress: &dyn Progress,
) -> Result<OdometryRun, OdometryError> {
    // Whether a gyro is used decides the key; it is read only when the odometry has to be computed.
    let has_gyro = use_gyro && seq.root.join(super::gyro::RELATIVE_PATH).exists();
    let key = key(seq, config, has_gyro);
    if let Some(odometry) = reusable(dir, &key) {
        return Ok(OdometryRun {
            odometry,
            frames: Vec::new(),
            csv: dir.join(format!("{}.csv", seq.name)),
            reused: true,
        });
    }
    let gyro = if has_gyro { Gyro::for_sequence(seq)? } else { None };
    let (odometry, frames) = estimate(seq, config, gyro.as_ref(), progress)?;
    let csv = write(dir, seq, &key, &odometry, &frames)?;
    Ok(OdometryRun { odometry, frames, csv, reused: false })
}
