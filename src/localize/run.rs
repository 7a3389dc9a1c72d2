//! One sequence's localization run in an output folder, resumable after any frame.
//!
//! A run writes, for sequence S:
//! - `S.records.jsonl`: a first line with the run's key (what produced it), then one line per finished frame
//!   with its full [`FrameRecord`] and the [`TrackerState`] after it. Each line is written whole and synced
//!   before the frame counts as done; it is what a resumed run continues from and what the viewer loads.
//! - `S.frames.csv`: the per-frame CSV, one row per line above.
//! - `S.txt` (the pyboreas localization file) and then `S.summary.json`, each written atomically when the last
//!   frame is done. A summary whose key matches marks the run finished.
//!
//! A run holds `S.lock` (an advisory lock the system drops when the process ends, however it ends), so that two
//! processes never write one sequence's files at once. The empty file stays after the run: removing it would let
//! a process that opened it just before, and one that creates it anew, each lock a file of that name.
//!
//! A run restarted with the same key continues after the last complete line (a torn last line is cut off) and
//! writes what an uninterrupted run writes: the tracker is deterministic and the records restore bit for bit.
//! A folder holding a run of another key is refused, never mixed, but for one difference: a longer frame range
//! from the same first frame continues the run (its frames are the shorter run's: the tracker never looks ahead).

use super::record::{FrameRecord, Summary, frames_csv, frames_csv_row, result_rows};
use super::tracker::{LocalizeError, TrackerState};
use crate::dataset::{DatasetError, write_atomic};
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// The files of sequence `sequence`'s run in `dir`.
#[derive(Clone, Debug)]
pub struct RunFiles {
    pub records: PathBuf,
    pub frames_csv: PathBuf,
    pub txt: PathBuf,
    pub summary: PathBuf,
    pub lock: PathBuf,
}

impl RunFiles {
    pub fn new(dir: &Path, sequence: &str) -> RunFiles {
        RunFiles {
            records: dir.join(format!("{sequence}.records.jsonl")),
            frames_csv: dir.join(format!("{sequence}.frames.csv")),
            txt: dir.join(format!("{sequence}.txt")),
            summary: dir.join(format!("{sequence}.summary.json")),
            lock: dir.join(format!("{sequence}.lock")),
        }
    }

    fn all(&self) -> [&PathBuf; 4] {
        [&self.records, &self.frames_csv, &self.txt, &self.summary]
    }
}

/// The lock of a sequence's run: held while it lives.
pub struct RunLock {
    _file: std::fs::File,
}

/// Takes the lock of the run of `files`; refused while another process holds it.
pub fn lock(files: &RunFiles) -> Result<RunLock, LocalizeError> {
    let p = &files.lock;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(p)
        .map_err(|e| DatasetError::io(p, e))?;
    match file.try_lock() {
        Ok(()) => Ok(RunLock { _file: file }),
        Err(std::fs::TryLockError::WouldBlock) => Err(LocalizeError::Input {
            path: p.clone(),
            problem: "another drlisa process is localizing this sequence into this folder".into(),
        }),
        Err(std::fs::TryLockError::Error(e)) => Err(DatasetError::io(p, e).into()),
    }
}

/// A file a run depends on, by name and content.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileId {
    pub name: String,
    pub bytes: u64,
    /// FNV-1a 64 of the content, hex: stable across builds and machines.
    pub fnv64: String,
}

impl FileId {
    pub fn of(path: &Path) -> Result<FileId, DatasetError> {
        let bytes = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in &bytes {
            h = (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
        Ok(FileId {
            name: path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned()),
            bytes: bytes.len() as u64,
            fnv64: format!("{h:016x}"),
        })
    }
}

/// What a run's results depend on; two runs with equal keys write the same results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunKey {
    pub sequence: String,
    /// The localization configuration, as `--print-config` prints it.
    pub config: serde_json::Value,
    /// The forward model's weights and sidecar, and the out-of-plane model's.
    pub model: Vec<FileId>,
    pub out_of_plane_model: Vec<FileId>,
    /// The odometry file the prior came from.
    pub odometry: FileId,
    /// The frames asked for, half-open.
    pub frames: (usize, usize),
    /// The first frame's pose: "ground truth", or the 12 numbers given.
    pub init: String,
}

/// One line of `S.records.jsonl` after the key.
#[derive(Serialize, Deserialize)]
struct Line {
    record: FrameRecord,
    tracker: TrackerState,
}

#[derive(Serialize, Deserialize)]
struct Header {
    key: RunKey,
}

/// Where a run stands when it is opened.
pub enum Start {
    /// A summary with this key exists: the run is done.
    Finished,
    /// Continue after these frames (none for a fresh run).
    From(Resume),
}

/// The frames a run finished before, and the tracker's state after the last.
pub struct Resume {
    pub records: Vec<FrameRecord>,
    pub tracker: Option<Box<TrackerState>>,
    /// Bytes of the records file up to the end of its last complete line; 0 for a fresh run.
    complete_bytes: u64,
}

fn refused(path: &Path, what: &str) -> LocalizeError {
    LocalizeError::Input {
        path: path.to_path_buf(),
        problem: format!(
            "holds {what} of another configuration, model, odometry or frame range (a longer range from the same \
             first frame would continue it); pass --force to replace it, or choose another --out"
        ),
    }
}

/// Opens the run of `key` in the folder of `files`: finished, to resume, or fresh. With `force` any earlier
/// files of the sequence are removed first.
pub fn open(files: &RunFiles, key: &RunKey, force: bool) -> Result<Start, LocalizeError> {
    if force {
        for p in files.all() {
            if p.exists() {
                std::fs::remove_file(p).map_err(|e| DatasetError::io(p, e))?;
            }
        }
    }
    if files.summary.exists() {
        let text = std::fs::read_to_string(&files.summary).map_err(|e| DatasetError::io(&files.summary, e))?;
        let run = serde_json::from_str::<serde_json::Value>(&text).ok().and_then(|v| v.get("run").cloned());
        let earlier = run.and_then(|r| serde_json::from_value::<RunKey>(r).ok());
        let same = earlier.as_ref().is_some_and(|k| k == key);
        if same && files.txt.exists() {
            return Ok(Start::Finished);
        }
        if earlier.as_ref().is_some_and(|k| extends(key, k)) && files.records.exists() {
            // Finished with fewer frames: it goes on from its records, and writes these two again at the end.
            for p in [&files.summary, &files.txt] {
                if p.exists() {
                    std::fs::remove_file(p).map_err(|e| DatasetError::io(p, e))?;
                }
            }
        } else if !same {
            return Err(refused(&files.summary, "a finished run"));
        }
    }
    if !files.records.exists() {
        return Ok(Start::From(Resume { records: Vec::new(), tracker: None, complete_bytes: 0 }));
    }
    let (header, mut resume) = read(&files.records)?;
    if header.key == *key {
        return Ok(Start::From(resume));
    }
    if !extends(key, &header.key) {
        return Err(refused(&files.records, "a partial run"));
    }
    // The same run asked for more frames: its key line is replaced, its complete lines kept.
    let text = std::fs::read(&files.records).map_err(|e| DatasetError::io(&files.records, e))?;
    let first = text.iter().position(|&b| b == b'\n').map_or(0, |i| i + 1);
    let mut new = header_line(&files.records, key)?.into_bytes();
    new.extend_from_slice(&text[first..resume.complete_bytes as usize]);
    write_atomic(&files.records, &new)?;
    resume.complete_bytes = new.len() as u64;
    Ok(Start::From(resume))
}

/// Whether `key` asks for more frames of the run `earlier` keyed, from the same first frame, all else equal.
fn extends(key: &RunKey, earlier: &RunKey) -> bool {
    let (a, b) = (earlier.frames, key.frames);
    a.0 == b.0 && a.1 < b.1 && RunKey { frames: b, ..earlier.clone() } == *key
}

/// The first line of a records file: the run's key.
fn header_line(path: &Path, key: &RunKey) -> Result<String, LocalizeError> {
    let mut text = serde_json::to_string(&Header { key: key.clone() }).map_err(|e| json_error(path, e))?;
    text.push('\n');
    Ok(text)
}

/// The frames of a records file (its key aside), up to a torn last line: what the viewer shows of a run.
pub fn read_records(path: &Path) -> Result<Vec<FrameRecord>, LocalizeError> {
    Ok(read(path)?.1.records)
}

fn read(path: &Path) -> Result<(Header, Resume), LocalizeError> {
    let text = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
    let mut lines = text.split_inclusive(|&b| b == b'\n');
    let header =
        lines.next().filter(|l| l.ends_with(b"\n")).and_then(|l| serde_json::from_slice::<Header>(l).ok()).ok_or_else(
            || LocalizeError::Input {
                path: path.to_path_buf(),
                problem: "its first line is not a run key: not a drlisa records file, or torn; pass --force".into(),
            },
        )?;
    let mut records: Vec<FrameRecord> = Vec::new();
    let mut tracker = None;
    let mut complete_bytes = text.split_inclusive(|&b| b == b'\n').next().map_or(0, |l| l.len() as u64);
    for line in lines {
        // A line without its newline, or one that does not parse, was being written when the run stopped:
        // it and anything after it do not count.
        let Some(l) = line.strip_suffix(b"\n") else { break };
        let Ok(l) = serde_json::from_slice::<Line>(l) else { break };
        if records.last().is_some_and(|r| r.frame >= l.record.frame) {
            return Err(LocalizeError::Input {
                path: path.to_path_buf(),
                problem: format!("frame {} comes after frame {}", l.record.frame, records[records.len() - 1].frame),
            });
        }
        records.push(l.record);
        tracker = Some(Box::new(l.tracker));
        complete_bytes += line.len() as u64;
    }
    Ok((header, Resume { records, tracker, complete_bytes }))
}

/// Appends frames to a run and finishes it.
pub struct RunWriter {
    files: RunFiles,
    key: RunKey,
    records_file: std::fs::File,
    csv_file: std::fs::File,
}

impl RunWriter {
    /// Starts writing after the frames [`open`] found: a fresh records file gets its key line (atomically); an
    /// earlier one is cut after its last complete line. The CSV is regenerated from those frames.
    pub fn start(files: &RunFiles, key: RunKey, resume: &Resume) -> Result<RunWriter, LocalizeError> {
        let io = |p: &Path, e| LocalizeError::from(DatasetError::io(p, e));
        if resume.complete_bytes == 0 {
            write_atomic(&files.records, header_line(&files.records, &key)?.as_bytes())?;
        } else {
            let f = std::fs::OpenOptions::new().write(true).open(&files.records).map_err(|e| io(&files.records, e))?;
            f.set_len(resume.complete_bytes).and_then(|()| f.sync_data()).map_err(|e| io(&files.records, e))?;
        }
        write_atomic(&files.frames_csv, frames_csv(&resume.records).as_bytes())?;
        let append = |p: &Path| std::fs::OpenOptions::new().append(true).open(p).map_err(|e| io(p, e));
        Ok(RunWriter {
            files: files.clone(),
            key,
            records_file: append(&files.records)?,
            csv_file: append(&files.frames_csv)?,
        })
    }

    /// Records a finished frame: its line, synced, then its CSV row.
    pub fn push(&mut self, record: &FrameRecord, tracker: &TrackerState) -> Result<(), LocalizeError> {
        let line = Line { record: record.clone(), tracker: tracker.clone() };
        let mut text = serde_json::to_string(&line).map_err(|e| json_error(&self.files.records, e))?;
        text.push('\n');
        let (records, csv) = (&self.files.records, &self.files.frames_csv);
        let io = |p: &Path, e| LocalizeError::from(DatasetError::io(p, e));
        self.records_file.write_all(text.as_bytes()).map_err(|e| io(records, e))?;
        self.records_file.sync_data().map_err(|e| io(records, e))?;
        self.csv_file.write_all(frames_csv_row(record).as_bytes()).map_err(|e| io(csv, e))?;
        self.csv_file.flush().map_err(|e| io(csv, e))
    }

    /// Writes the pyboreas file and then the summary, which carries the key and marks the run finished.
    pub fn finish(
        self,
        records: &[FrameRecord],
        with_covariance: bool,
        summary: &Summary,
    ) -> Result<(), LocalizeError> {
        let txt = result_rows(records, with_covariance).to_text();
        write_atomic(&self.files.txt, txt.as_bytes())?;
        let mut value = serde_json::to_value(summary).map_err(|e| json_error(&self.files.summary, e))?;
        value["run"] = serde_json::to_value(&self.key).map_err(|e| json_error(&self.files.summary, e))?;
        let text = serde_json::to_string_pretty(&value).map_err(|e| json_error(&self.files.summary, e))?;
        write_atomic(&self.files.summary, text.as_bytes())?;
        Ok(())
    }
}

fn json_error(path: &Path, e: serde_json::Error) -> LocalizeError {
    LocalizeError::Input { path: path.to_path_buf(), problem: format!("JSON: {e}") }
}
