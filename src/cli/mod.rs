//! The `drlisa` commands, one file each; `main.rs` parses the command line and calls them. Shared here: the
//! progress bar behind the core's [`drlisa::progress::Progress`] and the parsers of list and range flags.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod export;
pub mod info;
pub mod lab;
pub mod localize;
pub mod localize_data;
pub mod map;
pub mod odometry;
pub mod simulate;
pub mod train;
pub mod view;

use anyhow::{Context, Result, bail};

/// An indicatif bar behind the core's progress trait. Where stderr is not a terminal (a log file, CI), indicatif
/// draws nothing, so the bar writes plain lines instead: the first stage, a stage that ends, a new stage (its
/// numbers aside) 5 s or more after the last line, and every 30 s, so that a long run's log shows where it is.
pub struct Bar {
    bar: indicatif::ProgressBar,
    /// With stderr not a terminal: when the last line was written and the stage it named, numbers stripped.
    log: Option<std::sync::Mutex<(std::time::Instant, String)>>,
}

impl Bar {
    pub fn new() -> Bar {
        let bar = indicatif::ProgressBar::new(1);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg:28} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
                .expect("valid template")
                .progress_chars("=> "),
        );
        let log = (!std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .then(|| std::sync::Mutex::new((std::time::Instant::now(), String::new())));
        Bar { bar, log }
    }

    /// A bar that writes no plain lines (for a command that logs its own steps).
    pub fn without_log() -> Bar {
        Bar { log: None, ..Bar::new() }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl drlisa::progress::Progress for Bar {
    fn update(&self, stage: &str, done: u64, total: u64) {
        self.bar.set_length(total);
        self.bar.set_position(done);
        self.bar.set_message(stage.to_string());
        if let Some(log) = &self.log {
            let Ok(mut last) = log.lock() else { return };
            let key: String = stage.chars().filter(|c| !c.is_ascii_digit() && *c != '.').collect();
            let since = last.0.elapsed().as_secs();
            // Stages that alternate every step (patches, targets, patches, …) would write a line each.
            let new_stage = key != last.1 && (since >= 5 || last.1.is_empty());
            if new_stage || done == total || since >= 30 {
                let elapsed = self.bar.elapsed().as_secs();
                eprintln!("{stage} ({done}/{total}, {}:{:02})", elapsed / 60, elapsed % 60);
                *last = (std::time::Instant::now(), key);
            }
        }
    }
}

pub fn parse_list<const N: usize>(text: &str, what: &str) -> Result<[f64; N]> {
    let v: Vec<f64> = text
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>().with_context(|| format!("{what}: {t:?} is not a number")))
        .collect::<Result<_>>()?;
    if v.len() != N || v.iter().any(|x| !x.is_finite()) {
        bail!("{what}: expected {N} finite numbers, got {text:?}");
    }
    Ok(std::array::from_fn(|i| v[i]))
}

pub fn parse_frames(text: &str) -> Result<std::ops::Range<usize>> {
    let (a, b) = text.split_once("..").with_context(|| format!("--frames {text:?}: expected A..B"))?;
    let a: usize = if a.is_empty() { 0 } else { a.parse().with_context(|| format!("--frames: bad start {a:?}"))? };
    let b: usize =
        if b.is_empty() { usize::MAX } else { b.parse().with_context(|| format!("--frames: bad end {b:?}"))? };
    if b <= a {
        bail!("--frames {text:?} is empty");
    }
    Ok(a..b)
}
