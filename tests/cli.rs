//! The `drlisa` binary: `info` on a real Boreas-layout folder, errors and help texts, libtorch found by rpath.

use crate::common::{real_boreas, write_sequence};
use std::process::Command;

fn drlisa() -> Command {
    Command::new(env!("CARGO_BIN_EXE_drlisa"))
}

#[test]
fn info_summarizes_a_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let seq = write_sequence(dir.path(), "boreas-2024-12-04-12-00", 8, 1200);
    let out = drlisa().args(["info", "--json", "--seq"]).arg(&seq).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["name"], "boreas-2024-12-04-12-00");
    let radar = v["sensors"].as_array().unwrap().iter().find(|s| s["sensor"] == "radar").unwrap();
    assert_eq!(radar["frames"], 8);
    assert_eq!(radar["frames_without_pose"], 0);
    let lidar = v["sensors"].as_array().unwrap().iter().find(|s| s["sensor"] == "lidar").unwrap();
    assert_eq!(lidar["frames"], 20);
    assert_eq!(v["radar"]["bins"], 1200);
    assert_eq!(v["radar"]["azimuths"], 400);
    assert_eq!(v["radar"]["resolution_m"], 0.04381);
    assert_eq!(v["radar"]["alternating_chirps"], true);
    // The lidar trajectory spans 1.9 s of x = 10 t, y = 0.25 t², z = 0.1 t from t = −0.02 s.
    let d = v["distance_m"].as_f64().unwrap();
    let (t0, t1) = (-0.02f64, 1.88f64);
    let expect: f64 = (0..10_000)
        .map(|i| {
            let t = t0 + (t1 - t0) * (i as f64 + 0.5) / 10_000.0;
            (100.0 + t * t * 0.25 + 0.01f64).sqrt() * (t1 - t0) / 10_000.0
        })
        .sum();
    assert!((d - expect).abs() < 0.01, "distance {d} vs {expect}");

    let table = drlisa().args(["info", "--seq"]).arg(&seq).output().unwrap();
    let text = String::from_utf8(table.stdout).unwrap();
    assert!(text.contains("400 azimuths × 1200 bins at 0.04381 m/bin"), "{text}");
}

#[test]
fn info_on_real_boreas_ground_truth() {
    let out = drlisa().args(["info", "--json", "--seq"]).arg(real_boreas()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let radar = v["sensors"].as_array().unwrap().iter().find(|s| s["sensor"] == "radar").unwrap();
    assert_eq!(radar["pose_rows"], 4477);
    let lidar = v["sensors"].as_array().unwrap().iter().find(|s| s["sensor"] == "lidar").unwrap();
    assert_eq!(lidar["pose_rows"], 10790);
    let minutes = v["duration_s"].as_f64().unwrap() / 60.0;
    assert!((18.0..19.5).contains(&minutes), "{minutes} min");
    assert!(v["distance_m"].as_f64().unwrap() > 1000.0);
}

#[test]
fn bad_input_exits_nonzero_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let seq = write_sequence(dir.path(), "seq", 2, 32);
    let png = std::fs::read_dir(seq.join("radar")).unwrap().next().unwrap().unwrap().path();
    std::fs::write(&png, b"\x89PNG\r\n\x1a\n garbage").unwrap();
    let out = drlisa().args(["info", "--seq"]).arg(&seq).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains(&png.display().to_string()) && err.contains("PNG"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    // The oracle needs a drive the simulator wrote: a recorded one is refused, naming what is missing.
    let out =
        drlisa().args(["lab", "basin", "--oracle", "--map", "none", "--seq"]).arg(real_boreas()).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--oracle needs a simulated sequence") && err.contains("sim.json"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    // The unbiased oracle needs two draws to see their noise.
    let out = drlisa()
        .args(["lab", "basin", "--oracle", "1", "--oracle-unbiased", "--map", "none", "--seq"])
        .arg(real_boreas())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--oracle-unbiased") && !err.contains("panicked"), "{err}");

    // A quality report needs the map: a missing one is named.
    let none = dir.path().join("no-map");
    let out = drlisa().args(["lab", "quality", "--seq"]).arg(real_boreas()).arg("--map").arg(&none).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains(&none.display().to_string()) && !err.contains("panicked"), "{err}");

    // A summary of basin reports names the file that is not one.
    let report = dir.path().join("basin-drive.json");
    std::fs::write(&report, "[{\"model\": \"m\"}]").unwrap();
    let out = drlisa().args(["lab", "basin-summary"]).arg(&report).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains(&report.display().to_string()) && err.contains("basin --json"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    // The oracle alone needs the oracle.
    let out =
        drlisa().args(["lab", "basin", "--oracle-only", "--map", "none", "--seq"]).arg(real_boreas()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8(out.stderr).unwrap().contains("--oracle"));

    // A suspension amplitude out of range is refused before anything is written.
    let root = dir.path().join("sim");
    let out = drlisa()
        .args(["simulate", "--route", "farm", "--seed", "1", "--suspension-deg", "NaN", "--out"])
        .arg(&root)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--suspension-deg NaN") && !err.contains("panicked"), "{err}");
    assert!(!root.exists());

    // Beam widths come as one AZ,EL pair; a third value is refused before any data is read.
    let out = drlisa()
        .args([
            "train",
            "--seq",
            "s",
            "--map",
            "m",
            "--out",
            "x.safetensors",
            "--skip",
            "pattern",
            "--beam-deg",
            "1.8,3,4",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--beam-deg needs two positive widths") && !err.contains("panicked"), "{err}");
    // A sidelobe level is below the axis.
    let out = drlisa()
        .args(["train", "--seq", "s", "--map", "m", "--out", "x.safetensors", "--beam-sidelobe-db", "3"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("sidelobe level 3 dB is not below the axis") && !err.contains("panicked"), "{err}");

    // The MSE term goes beside a co-visibility loss, with a weight of 0 or more.
    for (flags, says) in [
        (["--mse-weight", "1", "--loss", "mse"], "--loss mse is one already"),
        (["--mse-weight", "NaN", "--loss", "covis"], "--mse-weight NaN: needs a weight of 0 or more"),
    ] {
        let out = drlisa()
            .args(["train", "--seq", "s", "--map", "m", "--out", "x.safetensors"])
            .args(flags)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(err.contains(says) && !err.contains("panicked"), "{err}");
    }

    // The bench loads its model before any benchmark runs: a missing one fails at once, naming the file.
    let weights = dir.path().join("none.safetensors");
    let out = drlisa().args(["bench", "--model"]).arg(&weights).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains(&weights.display().to_string()) && err.contains("missing") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn every_command_has_help_with_defaults() {
    for (cmd, must) in [
        ("view", vec!["--data", "--screenshot", "--frame"]),
        (
            "simulate",
            vec![
                "--route",
                "suburbs",
                "farm",
                "--seed",
                "--frames",
                "default: 40",
                "--trajectory",
                "--heave-m",
                "--beam-quadrature",
                "default: jittered",
            ],
        ),
        ("map", vec!["--seq", "--out", "--poses", "default: gt"]),
        (
            "train",
            vec![
                "--preset",
                "default: fast",
                "--epochs",
                "default: 50",
                "--loss",
                "--no-skip",
                "--no-filter",
                "pattern",
                "--patch-deg",
                "--patch-elevation",
                "--mse-weight",
            ],
        ),
        (
            "localize",
            vec![
                "--map",
                "--model",
                "--frames",
                "--preset",
                "default: best",
                "--config",
                "--print-config",
                "--method",
                "rltr",
                "--planar-warp",
                "--out-of-plane-model",
            ],
        ),
        ("eval", vec!["--pred", "--gt", "--ref"]),
        ("bench", vec!["--json", "--worlds", "default: 1", "--model"]),
        ("info", vec!["--seq"]),
        (
            "lab basin",
            vec![
                "--seq",
                "--map",
                "--model",
                "--steps",
                "default: 21",
                "--oracle",
                "--oracle-only",
                "--oracle-unbiased",
                "--oracle-no-filter",
                "--out-of-plane-model",
                "--correlation",
                "--bands",
            ],
        ),
        ("lab quality", vec!["--seq", "--map", "--model", "--azimuth-stride", "default: 4", "--json"]),
        ("export", vec!["--figure", "polar", "waveform", "--out"]),
    ] {
        let out = drlisa().args(cmd.split(' ')).arg("--help").output().unwrap();
        assert!(out.status.success());
        let text = String::from_utf8(out.stdout).unwrap();
        for m in must {
            assert!(text.contains(m), "`drlisa {cmd} --help` lacks {m:?}:\n{text}");
        }
    }
}

#[test]
fn binary_finds_libtorch_without_ld_library_path() {
    let out = drlisa().arg("--version").env_remove("LD_LIBRARY_PATH").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("libtorch 2.13.0") && text.contains("device"), "{text}");
}

/// The main help lists the commands a user runs; the research diagnostics wait under `lab`.
#[test]
fn the_main_help_lists_the_user_commands_and_lab_holds_the_diagnostics() {
    let out = drlisa().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let commands: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    println!("{commands:?}");
    assert!(commands.len() <= 13, "{commands:?}");
    for c in
        ["view", "demo", "simulate", "map", "train", "odometry", "localize", "eval", "export", "bench", "info", "lab"]
    {
        assert!(commands.contains(&c), "{c} missing from {commands:?}");
    }
    for c in ["basin", "basin-summary", "quality"] {
        assert!(!commands.contains(&c), "{c} in the main help: {commands:?}");
    }
    let out = drlisa().args(["lab", "--help"]).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    for c in ["basin", "basin-summary", "quality"] {
        assert!(text.contains(c), "`drlisa lab --help` lacks {c}:\n{text}");
    }
}

/// `--print-config` prints the effective configuration: the best preset by default, the paper's with
/// `--preset paper`, the paper's plus the flags equal to the best, a file laid over a preset with flags over it;
/// what it prints is a file `--config` reads back to the same configuration, and a typo in one is an error.
#[test]
fn presets_config_files_and_flags_compose_into_the_printed_configuration() {
    use drlisa::localize::LocalizeConfig;
    let print = |args: &[&str]| -> LocalizeConfig {
        let out = drlisa().args(["localize", "--print-config"]).args(args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    assert_eq!(print(&[]), LocalizeConfig::best());
    assert_eq!(print(&["--preset", "best"]), LocalizeConfig::default());
    assert_eq!(print(&["--preset", "paper"]), LocalizeConfig::paper());
    let flags = [
        "--planar-warp",
        "8:0",
        "--terrain-prior",
        "--propagate-prior",
        "--sigma-deg",
        "1,1,0.2",
        "--motion-check",
        "--yaw-acceleration",
    ];
    assert_eq!(print(&[&["--preset", "paper"], &flags[..]].concat()), LocalizeConfig::best());
    assert_eq!(print(&["--motion-check", "0.3"]).motion_check.unwrap().threshold_m, 0.3);
    // Stages switched off on the best preset give the paper's solve back, σ aside.
    let off = print(&[
        "--planar-warp",
        "off",
        "--terrain-prior",
        "off",
        "--propagate-prior",
        "false",
        "--motion-check",
        "off",
        "--yaw-acceleration",
        "false",
    ]);
    assert_eq!(LocalizeConfig { prior: LocalizeConfig::paper().prior, ..off }, LocalizeConfig::paper());
    // A coarse stage replaces the preset's planar warp.
    let coarse = print(&["--coarse", "16"]);
    assert!(coarse.planar_warp.is_none() && coarse.coarse.is_some());

    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("cfg.json");
    std::fs::write(&file, r#"{ "prior": { "lambda": 1.5 }, "azimuth_stride": 4 }"#).unwrap();
    let f = file.to_str().unwrap();
    let cfg = print(&["--preset", "paper", "--config", f, "--azimuth-stride", "2"]);
    let want = LocalizeConfig { azimuth_stride: 2, ..LocalizeConfig::paper() };
    assert_eq!(cfg, LocalizeConfig { prior: drlisa::localize::Prior { lambda: 1.5, ..want.prior }, ..want });
    // The printed configuration round-trips through --config, whatever the preset under it.
    let printed =
        drlisa().args(["localize", "--print-config", "--preset", "paper", "--budget", "30"]).output().unwrap();
    std::fs::write(&file, &printed.stdout).unwrap();
    let back = print(&["--config", f]);
    let paper = LocalizeConfig::paper();
    assert_eq!(back, LocalizeConfig { imfil: drlisa::localize::ImfilOptions { budget: 30, ..paper.imfil }, ..paper });

    // A setting the configuration does not have is an error naming the file and the field, never ignored.
    std::fs::write(&file, r#"{ "prior": { "lamda": 1.0 } }"#).unwrap();
    let out = drlisa().args(["localize", "--print-config", "--config", f]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains(f) && err.contains("prior.lamda") && !err.contains("panicked"), "{err}");
    // Without --print-config the run needs its map, sequence and output.
    let out = drlisa().args(["localize", "--out", f]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}
