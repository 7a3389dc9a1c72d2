//! `drlisa localize --data`: every repeat of a data root, run one after the other, two at a time and as two
//! shards of a job array, writes the same files; a run killed at random moments and restarted writes what an
//! uninterrupted one writes; bad sequences are named while the others finish.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn drlisa() -> Command {
    Command::new(env!("CARGO_BIN_EXE_drlisa"))
}

const TEACH: &str = "sim-suburbs-s57-teach";
/// Frames localized per repeat: the first is initialized, the others aligned.
const FRAMES: &str = "0..3";

struct Data {
    _dir: tempfile::TempDir,
    root: PathBuf,
    map: PathBuf,
    repeats: Vec<String>,
    /// `localize --data` one sequence after the other: what every other way of running it must write.
    reference: PathBuf,
}

/// `drlisa localize --map MAP --out OUT` on `input`: `("--data", ROOT)` or `("--seq", SEQ)`.
fn localize_cmd(data: &Data, input: (&str, &Path), out: &Path) -> Command {
    let mut c = drlisa();
    c.arg("localize").arg(input.0).arg(input.1).arg("--map").arg(&data.map).arg("--out").arg(out);
    c
}

/// `localize --data` over the reference root, `FRAMES` of each repeat.
fn localize(data: &Data, out: &Path, extra: &[&str]) -> std::process::Output {
    localize_cmd(data, ("--data", &data.root), out)
        .args(["--ref", TEACH, "--frames", FRAMES])
        .args(extra)
        .output()
        .unwrap()
}

fn ok(out: &std::process::Output) -> String {
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    text
}

/// A teach with its map and three repeats, and the reference run over them.
fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        use drlisa::map::{MapConfig, PoseSource, build_map};
        use drlisa::progress::Silent;
        use drlisa::sim::{Route, SimConfig, simulate};
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("root");
        let mut sim = SimConfig { route: Route::Suburbs, seed: 57, frames: 4, repeats: 3, ..SimConfig::default() };
        sim.lidar.columns = 512;
        sim.lidar.rate_hz = 5.0;
        sim.radar.bins = 2900;
        let out = simulate(&sim, &root, &Silent).unwrap();
        // The simulator's world folder is not a sequence: the run must pass it over.
        assert!(out.world_dir.starts_with(&root));
        let map = dir.path().join("map");
        build_map(&drlisa::Sequence::open(&out.teach).unwrap(), PoseSource::Gt, &MapConfig::default(), &map, &Silent)
            .unwrap();
        let repeats =
            out.repeats.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect::<Vec<_>>();
        let mut data = Data { root, map, repeats, reference: dir.path().join("reference"), _dir: dir };
        let text = ok(&localize(&data, &data.reference.clone(), &[]));
        for r in &data.repeats {
            assert!(text.contains(&format!("{r:<40} done")), "{text}");
        }
        data.repeats.sort();
        data
    })
}

/// The per-frame CSV without its timing columns (preprocess_s … frame_s).
fn csv_without_timings(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let timing: Vec<usize> = (0..header.len()).filter(|&i| header[i].ends_with("_s")).collect();
    assert_eq!(timing.len(), 6, "{header:?}");
    text.lines()
        .map(|l| {
            l.split(',').enumerate().filter(|(i, _)| !timing.contains(i)).map(|(_, f)| f).collect::<Vec<_>>().join(",")
        })
        .collect()
}

/// Each repeat's pyboreas file, byte for byte, and its per-frame CSV but for timings, as the reference wrote.
fn assert_same_results(data: &Data, out: &Path, repeats: &[String]) {
    for r in repeats {
        let txt = |d: &Path| std::fs::read(d.join(format!("{r}.txt"))).unwrap_or_else(|e| panic!("{r}: {e}"));
        assert!(txt(out) == txt(&data.reference), "{r}.txt differs from the uninterrupted run's");
        let csv = |d: &Path| csv_without_timings(&d.join(format!("{r}.frames.csv")));
        assert_eq!(csv(out), csv(&data.reference), "{r}.frames.csv");
    }
}

/// The localization files of `dir`, by name (the logs, the locks and the odometry folder aside).
fn result_files(dir: &Path) -> BTreeMap<String, u64> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.path().is_file())
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.metadata().unwrap().len()))
        .filter(|(n, _)| [".txt", ".frames.csv", ".summary.json", ".records.jsonl"].iter().any(|x| n.ends_with(x)))
        .collect()
}

#[test]
fn two_jobs_and_two_shards_write_what_one_run_writes() {
    let data = data();
    let dir = tempfile::tempdir().unwrap();
    let parallel = dir.path().join("jobs2");
    let text = ok(&localize(data, &parallel, &["--jobs", "2"]));
    assert!(text.contains("2 sequences at a time"), "{text}");
    assert_same_results(data, &parallel, &data.repeats);

    // A job array of two tasks: together they cover every repeat once.
    let sharded = dir.path().join("shards");
    let first = ok(&localize(data, &sharded, &["--shard", "0/2"]));
    let after_first = result_files(&sharded);
    let second = ok(&localize(data, &sharded, &["--shard", "1/2"]));
    assert!(first.contains(&data.repeats[0]) && first.contains(&data.repeats[2]) && !first.contains(&data.repeats[1]));
    assert!(second.contains(&data.repeats[1]) && !second.contains(&format!("{:<40} done", data.repeats[0])));
    let names = |m: &BTreeMap<String, u64>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(names(&result_files(&sharded)), names(&result_files(&data.reference)));
    assert!(after_first.len() < result_files(&sharded).len());
    assert_same_results(data, &sharded, &data.repeats);

    // Run again: every sequence is finished and skipped, nothing rewritten.
    let again = ok(&localize(data, &sharded, &[]));
    assert_eq!(again.matches("finished before: skipped").count(), 3, "{again}");
    assert_same_results(data, &sharded, &data.repeats);
}

/// A run asked for more frames from the same first frame continues where it finished; a shorter range is refused.
#[test]
fn a_longer_frame_range_continues_a_finished_or_partial_run() {
    let data = data();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let r = &data.repeats[0];
    let run = |frames: &str| {
        localize_cmd(data, ("--data", &data.root), &out)
            .args(["--ref", TEACH, "--seqs", r, "--frames", frames])
            .output()
            .unwrap()
    };
    ok(&run("0..2"));
    let longer = ok(&run(FRAMES));
    assert!(longer.contains("resuming after frame 1 (2 frames done)"), "{longer}");
    assert_same_results(data, &out, std::slice::from_ref(r));
    let shorter = run("0..2");
    let text = format!("{}{}", String::from_utf8_lossy(&shorter.stdout), String::from_utf8_lossy(&shorter.stderr));
    assert!(!shorter.status.success() && text.contains("frame range"), "{text}");
    assert_same_results(data, &out, std::slice::from_ref(r));

    // A partial run (stopped after its last frame, before its pyboreas file and summary): the longer range
    // rewrites its key line and continues it.
    for done in ["txt", "summary.json"] {
        std::fs::remove_file(out.join(format!("{r}.{done}"))).unwrap();
    }
    let records = out.join(format!("{r}.records.jsonl"));
    let text = std::fs::read_to_string(&records).unwrap();
    let cut: Vec<&str> = text.split_inclusive('\n').take(3).collect();
    std::fs::write(&records, cut.concat().replace("\"frames\":[0,3]", "\"frames\":[0,2]")).unwrap();
    assert!(std::fs::read_to_string(&records).unwrap().contains("\"frames\":[0,2]"), "the key records the range");
    let longer = ok(&run(FRAMES));
    assert!(longer.contains("resuming after frame 1 (2 frames done)"), "{longer}");
    assert_same_results(data, &out, std::slice::from_ref(r));
}

/// Kill -9 at five moments: before the first frame is written and after one or two, each time a pseudo-random
/// 0–800 ms later (inside a frame, or in the middle of writing one); each restart continues the last. Then a
/// torn last line, as a kill in the middle of a write leaves it. The end is the uninterrupted run's.
#[test]
fn killed_runs_resume_to_the_uninterrupted_results() {
    let data = data();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("killed");
    let repeat = &data.repeats[1];
    let start = || {
        localize_cmd(data, ("--seq", &data.root.join(repeat)), &out)
            .args(["--frames", FRAMES])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let records = out.join(format!("{repeat}.records.jsonl"));
    // Complete lines: the run's key, then one per finished frame.
    let lines = || std::fs::read(&records).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count());
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut seen = Vec::new();
    for frames_done in [0, 0, 1, 1, 2] {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let extra_ms = (state >> 33) % 800;
        let mut child = start();
        let t = std::time::Instant::now();
        while lines() < 1 + frames_done && child.try_wait().unwrap().is_none() {
            assert!(t.elapsed().as_secs() < 300, "no progress");
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        std::thread::sleep(std::time::Duration::from_millis(extra_ms));
        let killed = child.try_wait().unwrap().is_none();
        if killed {
            child.kill().unwrap();
        }
        child.wait().unwrap();
        seen.push((lines(), killed));
    }
    assert!(seen.iter().filter(|(_, killed)| *killed).count() >= 4, "the runs were killed, not finished: {seen:?}");
    assert!(seen.windows(2).all(|w| w[0].0 <= w[1].0), "finished frames never go back: {seen:?}");
    assert!(seen.iter().any(|&(n, k)| k && n >= 2), "a run was killed after a finished frame: {seen:?}");
    // A line cut in the middle: it does not count, and the frame is localized again.
    if records.exists() {
        let mut f = std::fs::OpenOptions::new().append(true).open(&records).unwrap();
        std::io::Write::write_all(&mut f, b"{\"record\":{\"frame\":2,\"radar_us\":17").unwrap();
    }
    let mut child = start();
    assert!(child.wait().unwrap().success());
    assert_same_results(data, &out, std::slice::from_ref(repeat));
}

#[test]
fn bad_sequences_are_named_and_the_others_finish() {
    let data = data();
    let dir = tempfile::tempdir().unwrap();
    // A root without the teach named: refused before anything runs.
    let out = dir.path().join("out");
    let missing = localize_cmd(data, ("--data", &data.root), &out).args(["--ref", "no-such-teach"]).output().unwrap();
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success() && err.contains("no teach sequence no-such-teach"), "{err}");
    assert!(!out.exists(), "nothing written");

    // A root with a repeat whose radar is missing, and an output folder holding another configuration's
    // partial run of one repeat.
    let root = dir.path().join("root");
    std::fs::create_dir_all(root.join("broken-repeat/applanix")).unwrap();
    for e in std::fs::read_dir(&data.root).unwrap() {
        let e = e.unwrap();
        std::os::unix::fs::symlink(e.path(), root.join(e.file_name())).unwrap();
    }
    let other = &data.repeats[0];
    let partial = localize_cmd(data, ("--seq", &data.root.join(other)), &out)
        .args(["--frames", "0..2", "--budget", "20"])
        .output()
        .unwrap();
    assert!(partial.status.success(), "{}", String::from_utf8_lossy(&partial.stderr));
    let before = std::fs::read(out.join(format!("{other}.txt"))).unwrap();
    let run = localize_cmd(data, ("--data", &root), &out).args(["--ref", TEACH, "--frames", FRAMES]).output().unwrap();
    let text = format!("{}\n{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(!run.status.success(), "exits non-zero: {text}");
    let line = |name: &str| text.lines().find(|l| l.starts_with(name) && l.contains("FAILED")).map(str::to_string);
    let broken = line("broken-repeat").unwrap_or_else(|| panic!("{text}"));
    assert!(broken.contains("broken-repeat") && broken.contains("radar"), "{broken}");
    let refused = line(other).unwrap_or_else(|| panic!("{text}"));
    assert!(refused.contains("another configuration") && refused.contains("--force"), "{refused}");
    assert_eq!(std::fs::read(out.join(format!("{other}.txt"))).unwrap(), before, "the other run's files are kept");
    assert!(text.contains("2 of 4 sequences failed"), "{text}");
    assert_same_results(data, &out, &data.repeats[1..]);
}
