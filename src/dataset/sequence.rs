//! A Boreas sequence folder: its frames by timestamp, ground-truth poses and calibration.

use super::{
    Calibration, DatasetError, FormatError, LidarScan, PoseTable, RadarPng, file_stamp_micros,
    radar_png::resolution_for_stamp,
};
use glam::DMat4;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A sensor of the Boreas platform.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Sensor {
    Lidar,
    Radar,
    Camera,
}

impl Sensor {
    pub const ALL: [Sensor; 3] = [Sensor::Lidar, Sensor::Radar, Sensor::Camera];

    pub fn name(self) -> &'static str {
        match self {
            Sensor::Lidar => "lidar",
            Sensor::Radar => "radar",
            Sensor::Camera => "camera",
        }
    }

    /// Extension of its data files.
    pub fn extension(self) -> &'static str {
        match self {
            Sensor::Lidar => "bin",
            Sensor::Radar | Sensor::Camera => "png",
        }
    }
}

/// A data file of one sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub timestamp_us: i64,
    pub path: PathBuf,
}

/// An opened sequence. Frame lists are sorted by time; pose tables are present when their CSV exists.
#[derive(Clone, Debug)]
pub struct Sequence {
    pub root: PathBuf,
    pub name: String,
    pub lidar: Vec<Frame>,
    pub radar: Vec<Frame>,
    pub camera: Vec<Frame>,
    pub lidar_poses: Option<PoseTable>,
    pub radar_poses: Option<PoseTable>,
    pub camera_poses: Option<PoseTable>,
    pub calib: Calibration,
}

impl Sequence {
    /// Opens `root`: lists `lidar/`, `radar/`, `camera/`, reads `applanix/*_poses.csv` and `calib/`.
    pub fn open(root: &Path) -> Result<Sequence, DatasetError> {
        if !root.is_dir() {
            return Err(DatasetError::Missing { path: root.to_path_buf(), what: "sequence folder" });
        }
        let name = root
            .canonicalize()
            .ok()
            .as_deref()
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| root.display().to_string());
        let poses = |s: Sensor| -> Result<Option<PoseTable>, DatasetError> {
            let p = root.join("applanix").join(format!("{}_poses.csv", s.name()));
            if p.exists() { PoseTable::read(&p).map(Some) } else { Ok(None) }
        };
        Ok(Sequence {
            root: root.to_path_buf(),
            name,
            lidar: list_frames(root, Sensor::Lidar)?,
            radar: list_frames(root, Sensor::Radar)?,
            camera: list_frames(root, Sensor::Camera)?,
            lidar_poses: poses(Sensor::Lidar)?,
            radar_poses: poses(Sensor::Radar)?,
            camera_poses: poses(Sensor::Camera)?,
            calib: Calibration::read(&root.join("calib"))?,
        })
    }

    pub fn frames(&self, sensor: Sensor) -> &[Frame] {
        match sensor {
            Sensor::Lidar => &self.lidar,
            Sensor::Radar => &self.radar,
            Sensor::Camera => &self.camera,
        }
    }

    pub fn poses(&self, sensor: Sensor) -> Option<&PoseTable> {
        match sensor {
            Sensor::Lidar => self.lidar_poses.as_ref(),
            Sensor::Radar => self.radar_poses.as_ref(),
            Sensor::Camera => self.camera_poses.as_ref(),
        }
    }

    /// Ground-truth `T_enu_sensor` of the frame stamped `timestamp_us` (the pose row with that exact stamp).
    pub fn gt_pose(&self, sensor: Sensor, timestamp_us: i64) -> Option<DMat4> {
        self.poses(sensor)?.find(timestamp_us).map(|r| r.pose())
    }

    /// Reads radar frame `k`.
    pub fn radar_scan(&self, k: usize) -> Result<RadarPng, DatasetError> {
        let f = self.radar.get(k).ok_or_else(|| self.no_frame(Sensor::Radar, k))?;
        RadarPng::read(&f.path)
    }

    /// Reads lidar frame `k`.
    pub fn lidar_scan(&self, k: usize) -> Result<LidarScan, DatasetError> {
        let f = self.lidar.get(k).ok_or_else(|| self.no_frame(Sensor::Lidar, k))?;
        LidarScan::read(&f.path)
    }

    fn no_frame(&self, sensor: Sensor, k: usize) -> DatasetError {
        FormatError::invalid(format!("no {} frame {k} (the sequence has {})", sensor.name(), self.frames(sensor).len()))
            .at(&self.root.join(sensor.name()))
    }

    /// A summary for `drlisa info`. Reads the first radar scan for its width and resolution.
    pub fn summary(&self) -> Result<SequenceSummary, DatasetError> {
        let sensors = Sensor::ALL
            .iter()
            .map(|&s| {
                let frames = self.frames(s);
                let table = self.poses(s);
                SensorSummary {
                    sensor: s,
                    frames: frames.len(),
                    pose_rows: table.map(|t| t.rows.len()),
                    frames_without_pose: table
                        .map(|t| frames.iter().filter(|f| t.find(f.timestamp_us).is_none()).count()),
                    first_us: frames.first().map(|f| f.timestamp_us).or(table.and_then(|t| t.span_us()).map(|s| s.0)),
                    last_us: frames.last().map(|f| f.timestamp_us).or(table.and_then(|t| t.span_us()).map(|s| s.1)),
                }
            })
            .collect::<Vec<_>>();
        let first = sensors.iter().filter_map(|s| s.first_us).min();
        let last = sensors.iter().filter_map(|s| s.last_us).max();
        let distance_m = self.lidar_poses.as_ref().or(self.radar_poses.as_ref()).map(PoseTable::distance_m);
        let radar = match self.radar.first() {
            Some(f) => {
                let scan = RadarPng::read(&f.path)?;
                let alternating = (1..scan.azimuths()).all(|i| scan.chirp[i] != scan.chirp[i - 1]);
                Some(RadarSummary {
                    azimuths: scan.azimuths(),
                    bins: scan.bins,
                    resolution_m: resolution_for_stamp(f.timestamp_us),
                    max_range_m: scan.bins as f64 * resolution_for_stamp(f.timestamp_us),
                    alternating_chirps: alternating,
                })
            }
            None => None,
        };
        Ok(SequenceSummary {
            name: self.name.clone(),
            root: self.root.display().to_string(),
            sensors,
            duration_s: match (first, last) {
                (Some(a), Some(b)) => Some((b - a) as f64 * 1e-6),
                _ => None,
            },
            first_us: first,
            last_us: last,
            distance_m,
            radar,
            radar_offset_m: self.calib.misc.radar_offset,
            doppler_beta: self.calib.misc.radar_doppler_beta,
            misc_calibrations_file: self.calib.has_misc,
        })
    }
}

/// Whether `dir` is a sequence folder: it has one of the folders a Boreas sequence has. A repeat with no radar
/// is still a sequence (whose localization then fails, by name), while a data root's other folders (the
/// simulator's world, a map, results) are not.
pub fn is_sequence_folder(dir: &Path) -> bool {
    ["radar", "lidar", "applanix", "calib"].iter().any(|d| dir.join(d).is_dir())
}

/// The sequence folders of a data root, in name order.
pub fn sequence_folders(root: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut dirs = Vec::new();
    for entry in std::fs::read_dir(root).map_err(|e| DatasetError::io(root, e))? {
        let path = entry.map_err(|e| DatasetError::io(root, e))?.path();
        if is_sequence_folder(&path) {
            dirs.push(path);
        }
    }
    dirs.sort();
    Ok(dirs)
}

/// Lists `root/<sensor>/<µs>.<ext>`, sorted by time. A data file whose name is not a timestamp is an error.
fn list_frames(root: &Path, sensor: Sensor) -> Result<Vec<Frame>, DatasetError> {
    let dir = root.join(sensor.name());
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut frames = Vec::new();
    for entry in std::fs::read_dir(&dir).map_err(|e| DatasetError::io(&dir, e))? {
        let path = entry.map_err(|e| DatasetError::io(&dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some(sensor.extension()) {
            continue;
        }
        let timestamp_us = file_stamp_micros(&path)
            .ok_or_else(|| FormatError::invalid("data file name is not a timestamp").at(&path))?;
        frames.push(Frame { timestamp_us, path });
    }
    frames.sort_by_key(|f| f.timestamp_us);
    Ok(frames)
}

#[derive(Clone, Debug, Serialize)]
pub struct SensorSummary {
    pub sensor: Sensor,
    pub frames: usize,
    pub pose_rows: Option<usize>,
    pub frames_without_pose: Option<usize>,
    pub first_us: Option<i64>,
    pub last_us: Option<i64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct RadarSummary {
    pub azimuths: usize,
    pub bins: usize,
    pub resolution_m: f64,
    pub max_range_m: f64,
    pub alternating_chirps: bool,
}

/// What `drlisa info` prints.
#[derive(Clone, Debug, Serialize)]
pub struct SequenceSummary {
    pub name: String,
    pub root: String,
    pub sensors: Vec<SensorSummary>,
    pub first_us: Option<i64>,
    pub last_us: Option<i64>,
    pub duration_s: Option<f64>,
    /// Path length of the lidar (else radar) ground-truth poses.
    pub distance_m: Option<f64>,
    pub radar: Option<RadarSummary>,
    pub radar_offset_m: f64,
    pub doppler_beta: f64,
    pub misc_calibrations_file: bool,
}

impl std::fmt::Display for SequenceSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "sequence   {}  ({})", self.name, self.root)?;
        match (self.first_us, self.last_us, self.duration_s) {
            (Some(a), Some(b), Some(d)) => writeln!(f, "time       {a} … {b} µs  ({d:.1} s)")?,
            _ => writeln!(f, "time       (no frames or poses)")?,
        }
        match self.distance_m {
            Some(d) => writeln!(f, "distance   {d:.1} m (ground-truth path length)")?,
            None => writeln!(f, "distance   (no pose table)")?,
        }
        writeln!(f, "sensor     frames  pose rows  frames without pose")?;
        for s in &self.sensors {
            let opt = |v: Option<usize>| v.map_or("-".to_string(), |v| v.to_string());
            writeln!(
                f,
                "{:<9} {:>7} {:>10} {:>20}",
                s.sensor.name(),
                s.frames,
                opt(s.pose_rows),
                opt(s.frames_without_pose)
            )?;
        }
        match &self.radar {
            Some(r) => writeln!(
                f,
                "radar      {} azimuths × {} bins at {} m/bin (max range {:.1} m), chirps {}",
                r.azimuths,
                r.bins,
                r.resolution_m,
                r.max_range_m,
                if r.alternating_chirps { "alternating up/down" } else { "not alternating" }
            )?,
            None => writeln!(f, "radar      (no scans)")?,
        }
        write!(
            f,
            "calib      radar range offset {} m, Doppler β {}{}",
            self.radar_offset_m,
            self.doppler_beta,
            if self.misc_calibrations_file { "" } else { " (defaults: no misc_calibrations.yaml)" }
        )
    }
}
