//! `drlisa localize --data ROOT --ref TEACH`: every repeat of a data root, one output set per sequence in
//! `--out`, optionally several at once (`--jobs`) and split over the tasks of a job array (`--shard`).
//!
//! Each sequence is the single-sequence run of [`super::localize`], so it resumes, skips a finished run and
//! refuses another configuration's files the same way. With `--jobs N > 1` each sequence runs in its own
//! `drlisa localize --seq` process with `max(1, cores / N)` threads for rayon and for libtorch, its output in
//! `OUT/<sequence>.log`; the parent draws one bar per running sequence from its records file.

use super::localize::{LocalizeArgs, Models, Outcome, localize_one};
use anyhow::{Context, Result, bail};
use clap::Args;
use drlisa::localize::LocalizeConfig;
use drlisa::localize::run::RunFiles;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Args, Debug, Default)]
pub struct DataArgs {
    /// Localize every sequence of this data root but the teach (instead of --seq), each into --out.
    #[arg(id = "data", long = "data", value_name = "ROOT")]
    pub root: Option<PathBuf>,
    /// With --data: the teach sequence's folder name under ROOT (as in `eval --ref`); it is not localized.
    #[arg(long = "ref", value_name = "TEACH", requires = "data")]
    pub reference: Option<String>,
    /// With --data: only these sequences (folder names under ROOT, comma-separated).
    #[arg(long, value_name = "A,B,…", requires = "data")]
    pub seqs: Option<String>,
    /// With --data: localize N sequences at once, each in its own process with 1/N of the cores.
    #[arg(long, value_name = "N", default_value_t = 1, requires = "data")]
    pub jobs: usize,
    /// With --data: only every N-th sequence from the K-th (K = 0…N−1, sequences in name order), so that the N
    /// tasks of a job array cover the root once.
    #[arg(long, value_name = "K/N", requires = "data")]
    pub shard: Option<String>,
}

/// The message a sequence's process prints when its run was finished before; the parent reads it in the log.
pub(super) const SKIPPED: &str = "finished earlier with these settings";

/// The sequences of `root` to localize, in name order: all but the teach, or those of `--seqs`.
pub fn sequences(root: &Path, teach: &str, only: Option<&str>) -> Result<Vec<String>> {
    let all: Vec<String> = drlisa::dataset::sequence_folders(root)
        .with_context(|| format!("reading data root {}", root.display()))?
        .iter()
        .filter_map(|p| Some(p.file_name()?.to_string_lossy().into_owned()))
        .collect();
    if !all.iter().any(|n| n == teach) {
        bail!("{}: no teach sequence {teach} (--ref); its sequences are: {}", root.display(), listing(&all));
    }
    let repeats: Vec<String> = all.iter().filter(|n| *n != teach).cloned().collect();
    let Some(only) = only else {
        if repeats.is_empty() {
            bail!("{}: no sequence besides the teach {teach}", root.display());
        }
        return Ok(repeats);
    };
    let mut chosen = Vec::new();
    for name in only.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        if name == teach {
            bail!("--seqs names the teach sequence {teach}, which is not localized against itself");
        }
        if !repeats.iter().any(|n| n == name) {
            bail!("--seqs: {} has no sequence {name}; its sequences are: {}", root.display(), listing(&all));
        }
        if !chosen.iter().any(|n| n == name) {
            chosen.push(name.to_string());
        }
    }
    if chosen.is_empty() {
        bail!("--seqs names no sequence");
    }
    chosen.sort();
    Ok(chosen)
}

fn listing(names: &[String]) -> String {
    if names.is_empty() { "none".into() } else { names.join(", ") }
}

/// `K/N`: every N-th of `names` from the K-th.
pub fn shard(names: Vec<String>, spec: &str) -> Result<Vec<String>> {
    let parsed = spec
        .split_once('/')
        .and_then(|(k, n)| Some((k.trim().parse::<usize>().ok()?, n.trim().parse::<usize>().ok()?)));
    let Some((k, n)) = parsed.filter(|&(k, n)| n > 0 && k < n) else {
        bail!("--shard {spec}: expected K/N with 0 ≤ K < N, e.g. 0/4");
    };
    Ok(names.into_iter().enumerate().filter(|(i, _)| i % n == k).map(|(_, s)| s).collect())
}

/// What became of a sequence, for the summary.
enum SequenceResult {
    Done,
    Skipped,
    Failed(String),
}

pub fn run(args: &LocalizeArgs, cfg: &LocalizeConfig) -> Result<()> {
    let d = &args.data;
    let Some(root) = &d.root else { bail!("--data ROOT is required") };
    let Some(out) = &args.out else { bail!("--out is required to localize") };
    let Some(teach) = &d.reference else {
        bail!("--data needs --ref TEACH: the teach sequence's folder name under {}", root.display())
    };
    if args.map.is_none() {
        bail!("--map is required to localize");
    }
    if args.odometry.is_some() {
        bail!(
            "--odometry names one sequence's file; with --data each sequence's radar odometry is computed into \
             (or reused from) {}",
            out.join("odometry").display()
        );
    }
    if d.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let mut names = sequences(root, teach, d.seqs.as_deref())?;
    if let Some(spec) = &d.shard {
        names = shard(names, spec)?;
        if names.is_empty() {
            eprintln!("shard {spec}: no sequence falls to this shard");
            return Ok(());
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    eprintln!("{} sequences of {} into {}: {}", names.len(), root.display(), out.display(), names.join(", "));
    let start = Instant::now();
    let outcomes = if d.jobs == 1 {
        sequentially(args, cfg, root, out, &names)?
    } else {
        let frames = match &args.frames {
            Some(f) => super::parse_frames(f)?,
            None => 0..usize::MAX,
        };
        in_processes(root, out, &names, d.jobs, frames)?
    };
    let mut failed = 0;
    println!("{:<40} result", "sequence");
    for (name, (o, secs)) in names.iter().zip(&outcomes) {
        let what = match o {
            SequenceResult::Done => format!("done in {secs:.0} s"),
            SequenceResult::Skipped => "finished before: skipped".into(),
            SequenceResult::Failed(e) => {
                failed += 1;
                format!("FAILED: {e}")
            }
        };
        println!("{name:<40} {what}");
    }
    println!("{} sequences in {:.0} s; results in {}", names.len(), start.elapsed().as_secs_f64(), out.display());
    if failed > 0 {
        bail!("{failed} of {} sequences failed (above)", names.len());
    }
    Ok(())
}

/// One after the other in this process, the models loaded once.
fn sequentially(
    args: &LocalizeArgs,
    cfg: &LocalizeConfig,
    root: &Path,
    out: &Path,
    names: &[String],
) -> Result<Vec<(SequenceResult, f64)>> {
    let models = Models::load(args, cfg)?;
    let mut outcomes = Vec::new();
    for (i, name) in names.iter().enumerate() {
        eprintln!("== {name} ({}/{})", i + 1, names.len());
        let t = Instant::now();
        let o = match localize_one(args, cfg, &models, &root.join(name), out, false) {
            Ok(Outcome::Done) => SequenceResult::Done,
            Ok(Outcome::Skipped) => SequenceResult::Skipped,
            Err(e) => {
                eprintln!("{name}: {e:#}");
                SequenceResult::Failed(format!("{e:#}"))
            }
        };
        outcomes.push((o, t.elapsed().as_secs_f64()));
    }
    Ok(outcomes)
}

/// This command's arguments for one sequence's process: the data-root options replaced by `--seq`.
fn child_args(seq: &Path) -> Vec<std::ffi::OsString> {
    const DATA_OPTIONS: [&str; 5] = ["--data", "--ref", "--seqs", "--jobs", "--shard"];
    let mut out = Vec::new();
    let mut args = std::env::args_os().skip(1);
    while let Some(a) = args.next() {
        let s = a.to_string_lossy();
        if DATA_OPTIONS.contains(&s.as_ref()) {
            args.next();
            continue;
        }
        if DATA_OPTIONS.iter().any(|o| s.starts_with(&format!("{o}="))) {
            continue;
        }
        out.push(a);
    }
    out.push("--seq".into());
    out.push(seq.as_os_str().to_owned());
    out
}

/// `jobs` sequences at a time, each in its own process (`frames`: the range asked for, for the bars).
fn in_processes(
    root: &Path,
    out: &Path,
    names: &[String],
    jobs: usize,
    frames: std::ops::Range<usize>,
) -> Result<Vec<(SequenceResult, f64)>> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / jobs).max(1);
    eprintln!(
        "{jobs} sequences at a time, {threads} threads each (rayon and libtorch) of {cores} cores; logs in {}",
        out.display()
    );
    let exe = std::env::current_exe().context("finding the drlisa executable")?;
    let bars = indicatif::MultiProgress::new();
    // Where stderr is a log (a job array's task), indicatif draws nothing: each start and end is a line.
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let say = |line: String| {
        if terminal {
            let _ = bars.println(line);
        } else {
            eprintln!("{line}");
        }
    };
    let style = indicatif::ProgressStyle::with_template("{msg:40} [{bar:30}] {pos}/{len} ({elapsed})")
        .expect("valid template")
        .progress_chars("=> ");
    struct Running {
        index: usize,
        child: std::process::Child,
        bar: indicatif::ProgressBar,
        log: PathBuf,
        records: LineCount,
        started: Instant,
    }
    let mut outcomes: Vec<Option<(SequenceResult, f64)>> = names.iter().map(|_| None).collect();
    let mut next = 0;
    let mut running: Vec<Running> = Vec::new();
    loop {
        while running.len() < jobs && next < names.len() {
            let name = &names[next];
            let log = out.join(format!("{name}.log"));
            let file = std::fs::File::create(&log).with_context(|| format!("writing {}", log.display()))?;
            let err = file.try_clone().with_context(|| format!("writing {}", log.display()))?;
            let child = std::process::Command::new(&exe)
                .args(child_args(&root.join(name)))
                .env("RAYON_NUM_THREADS", threads.to_string())
                .env("OMP_NUM_THREADS", threads.to_string())
                .env("MKL_NUM_THREADS", threads.to_string())
                .stdin(std::process::Stdio::null())
                .stdout(file)
                .stderr(err)
                .spawn()
                .with_context(|| format!("starting {} for {name}", exe.display()))?;
            let total = frame_count(&root.join(name)).min(frames.end).saturating_sub(frames.start);
            let bar = bars.add(indicatif::ProgressBar::new(total as u64));
            bar.set_style(style.clone());
            bar.set_message(name.clone());
            running.push(Running {
                index: next,
                child,
                bar,
                log,
                records: LineCount::new(RunFiles::new(out, name).records),
                started: Instant::now(),
            });
            say(format!("{name}: started (log {})", out.join(format!("{name}.log")).display()));
            next += 1;
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
        let mut i = 0;
        while i < running.len() {
            let r = &mut running[i];
            // The records file's first line is the run's key; each line after it a finished frame.
            r.bar.set_position(r.records.update().saturating_sub(1));
            match r.child.try_wait().context("waiting for a sequence's process")? {
                None => i += 1,
                Some(status) => {
                    let r = running.swap_remove(i);
                    let text = std::fs::read_to_string(&r.log).unwrap_or_default();
                    let o = if status.success() && text.contains(SKIPPED) {
                        SequenceResult::Skipped
                    } else if status.success() {
                        SequenceResult::Done
                    } else {
                        SequenceResult::Failed(failure(&text, status, &r.log))
                    };
                    r.bar.finish_and_clear();
                    let secs = r.started.elapsed().as_secs_f64();
                    say(match &o {
                        SequenceResult::Done => format!("{}: done in {secs:.0} s", names[r.index]),
                        SequenceResult::Skipped => format!("{}: finished before, skipped", names[r.index]),
                        SequenceResult::Failed(e) => format!("{}: FAILED: {e}", names[r.index]),
                    });
                    outcomes[r.index] = Some((o, secs));
                }
            }
        }
    }
    Ok(outcomes.into_iter().map(|o| o.expect("every sequence ran")).collect())
}

/// Radar frames of a sequence folder (for its bar).
fn frame_count(seq: &Path) -> usize {
    std::fs::read_dir(seq.join("radar")).map_or(0, |d| d.filter(|e| e.is_ok()).count())
}

/// The complete lines of a growing file, reading only what was appended since the last look.
struct LineCount {
    path: PathBuf,
    read: u64,
    lines: u64,
}

impl LineCount {
    fn new(path: PathBuf) -> LineCount {
        LineCount { path, read: 0, lines: 0 }
    }

    fn update(&mut self) -> u64 {
        use std::io::{Read as _, Seek as _};
        let Ok(mut f) = std::fs::File::open(&self.path) else { return self.lines };
        let len = f.metadata().map_or(0, |m| m.len());
        if len < self.read {
            // Rewritten (a resumed run starts by rewriting it): count again.
            (self.read, self.lines) = (0, 0);
        }
        let mut buf = Vec::new();
        if f.seek(std::io::SeekFrom::Start(self.read)).is_ok() && f.read_to_end(&mut buf).is_ok() {
            self.read += buf.len() as u64;
            self.lines += buf.iter().filter(|&&c| c == b'\n').count() as u64;
        }
        self.lines
    }
}

/// A failed process's error: its `Error:` lines, or how it ended.
fn failure(log: &str, status: std::process::ExitStatus, path: &Path) -> String {
    match log.find("Error: ") {
        Some(i) => log[i + 7..].split_whitespace().collect::<Vec<_>>().join(" "),
        None => format!("the process ended with {status} (log: {})", path.display()),
    }
}
