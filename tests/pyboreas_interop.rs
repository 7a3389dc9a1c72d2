//! drlisa's Boreas files judged by the real devkit, pyboreas 2.0.0.

use crate::common::{T0_US, radar_scan, real_boreas, run_python};
use drlisa::dataset::{LocalizationResults, PoseTable, RadarPng, ResultRow};
use drlisa::se3::{self, Mat6};
use serde_json::Value;

fn matrices(v: &Value) -> Vec<[[f64; 4]; 4]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let rows: Vec<Vec<f64>> = serde_json::from_value(m.clone()).unwrap();
            std::array::from_fn(|r| std::array::from_fn(|c| rows[r][c]))
        })
        .collect()
}

fn max_diff(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> f64 {
    (0..4).flat_map(|r| (0..4).map(move |c| (a[r][c] - b[r][c]).abs())).fold(0.0, f64::max)
}

#[test]
fn radar_png_written_by_drlisa_decodes_identically_in_pyboreas() {
    use drlisa::dataset::radar_png::{RESOLUTION_UPGRADE_S, resolution_for_stamp};
    let dir = tempfile::tempdir().unwrap();
    // A data root of many drives holds both range resolutions (Boreas changed it on 2021-09-21) and both chirp
    // parities (the first row's chirp swaps between scans): every scan says its own, by its stamp and its rows.
    let upgrade_us = RESOLUTION_UPGRADE_S * 1_000_000;
    for (stamp, bins, salt, swapped) in [
        (T0_US, 3360usize, 1u64, false),
        (T0_US + 250_000, 6848, 2, true),
        (upgrade_us - 86_400_000_000, 3360, 3, false),
        (upgrade_us, 3360, 4, true),
        (upgrade_us + 1, 3360, 5, false),
    ] {
        let mut scan = radar_scan(stamp, bins, salt);
        if swapped {
            scan.chirp.iter_mut().for_each(|c| *c = 255 - *c);
        }
        let path = dir.path().join(format!("{stamp}.png"));
        scan.write(&path).unwrap();
        let raw = dir.path().join("power.u8");
        let out = run_python(
            r#"
import sys, json, numpy as np
from pyboreas.utils.radar import load_radar
ts, az, chirp, fft, res = load_radar(sys.argv[1])
np.round(fft * 255.0).astype(np.uint8).tofile(sys.argv[2])
print(json.dumps({"ts": ts.ravel().tolist(), "az": az.ravel().astype(float).tolist(),
                  "chirp": chirp.ravel().astype(bool).tolist(), "res": res, "shape": list(fft.shape)}))
"#,
            &[path.to_str().unwrap(), raw.to_str().unwrap()],
        );
        let v: Value = serde_json::from_str(&out).unwrap();
        let ts: Vec<i64> = serde_json::from_value(v["ts"].clone()).unwrap();
        let az: Vec<f64> = serde_json::from_value(v["az"].clone()).unwrap();
        let chirp: Vec<bool> = serde_json::from_value(v["chirp"].clone()).unwrap();
        assert_eq!(ts, scan.timestamps_us);
        assert_eq!(chirp, (0..400).map(|i| scan.is_up_chirp(i)).collect::<Vec<_>>());
        for (i, a) in az.iter().enumerate() {
            assert!((a - scan.azimuth_rad(i)).abs() < 1e-6, "azimuth {i}: {a} vs {}", scan.azimuth_rad(i));
        }
        assert_eq!(v["res"].as_f64().unwrap(), resolution_for_stamp(stamp), "resolution of the scan at {stamp} µs");
        assert_eq!(v["shape"], serde_json::json!([400, bins]));
        // pyboreas zeroes the first round(2.5 m / res) bins; everything else must be the very same bytes.
        let zeroed = (2.5f64 / resolution_for_stamp(stamp)).round() as usize;
        let py = std::fs::read(&raw).unwrap();
        for i in 0..400 {
            let ours = scan.power_row(i);
            let theirs = &py[i * bins..(i + 1) * bins];
            assert!(theirs[..zeroed].iter().all(|&b| b == 0));
            assert_eq!(&theirs[zeroed..], &ours[zeroed..], "row {i}");
        }
        // And drlisa reads its own file back unchanged.
        assert_eq!(RadarPng::read(&path).unwrap(), scan);
    }
}

const READ_GT: &str = r#"
import sys, json
from pyboreas.utils.odometry import read_traj_file_gt2
poses, times = read_traj_file_gt2(sys.argv[1], dim=3)
step = int(sys.argv[2])
print(json.dumps({"n": len(poses), "poses": [p.tolist() for p in poses[::step]], "times": [int(t) for t in times[::step]]}))
"#;

fn check_pose_table_against_pyboreas(path: &std::path::Path, step: usize) -> usize {
    let ours = PoseTable::read(path).unwrap();
    let v: Value = serde_json::from_str(&run_python(READ_GT, &[path.to_str().unwrap(), &step.to_string()])).unwrap();
    assert_eq!(v["n"].as_u64().unwrap() as usize, ours.rows.len());
    let theirs = matrices(&v["poses"]);
    let mut worst: f64 = 0.0;
    for (k, m) in theirs.iter().enumerate() {
        let d = max_diff(&se3::to_rows4(&ours.rows[k * step].pose()), m);
        worst = worst.max(d);
    }
    assert!(worst < 1e-9, "{}: worst pose difference {worst}", path.display());
    theirs.len()
}

#[test]
fn real_boreas_pose_csvs_give_the_same_matrices_as_pyboreas() {
    // Lidar rows are stamped in µs, radar rows in ns: both must read.
    let lidar = real_boreas().join("applanix/lidar_poses.csv");
    let radar = real_boreas().join("applanix/radar_poses.csv");
    assert!(check_pose_table_against_pyboreas(&lidar, 7) > 1000);
    assert!(check_pose_table_against_pyboreas(&radar, 3) > 1000);
    let radar_table = PoseTable::read(&radar).unwrap();
    assert_eq!(radar_table.rows[0].time_us, 1628184886551599);
}

#[test]
fn pose_csv_written_by_drlisa_reads_the_same_in_pyboreas() {
    let dir = tempfile::tempdir().unwrap();
    let mut table = PoseTable::read(&real_boreas().join("applanix/radar_poses.csv")).unwrap();
    table.rows.truncate(200);
    let path = dir.path().join("radar_poses.csv");
    table.write(&path).unwrap();
    assert_eq!(PoseTable::read(&path).unwrap(), table);
    check_pose_table_against_pyboreas(&path, 1);
}

#[test]
fn result_file_written_by_drlisa_reads_back_in_pyboreas() {
    let dir = tempfile::tempdir().unwrap();
    for with_cov in [false, true] {
        let rows: Vec<ResultRow> = (0..25)
            .map(|k| {
                let xi = [0.3 * k as f64, -1.0, 0.2, 0.01 * k as f64, -0.02, 3.0 - 0.1 * k as f64];
                let mut cov = Mat6::identity() * (10.0 + k as f64);
                cov.0[0][1] = 0.5;
                cov.0[1][0] = 0.5;
                ResultRow {
                    radar_us: T0_US + k * 250_000,
                    ref_lidar_us: T0_US - 1_000_000 + k * 100_000,
                    t_s1_s2: se3::se3_exp(&xi),
                    inv_cov: with_cov.then_some(cov),
                }
            })
            .collect();
        let res = LocalizationResults { rows };
        let path = dir.path().join("boreas-2024-12-04-12-00.txt");
        res.write(&path).unwrap();
        let out = run_python(
            r#"
import sys, json
from pyboreas.utils.odometry import read_traj_file2
poses, t, ref, cov, has_cov = read_traj_file2(sys.argv[1])
print(json.dumps({"poses": [p.tolist() for p in poses], "t": t, "ref": ref, "has_cov": bool(has_cov),
                  "cov": [c.tolist() for c in cov]}))
"#,
            &[path.to_str().unwrap()],
        );
        let v: Value = serde_json::from_str(&out).unwrap();
        let theirs = matrices(&v["poses"]);
        assert_eq!(theirs.len(), res.rows.len());
        assert_eq!(v["has_cov"].as_bool().unwrap(), with_cov);
        for (k, row) in res.rows.iter().enumerate() {
            assert_eq!(v["t"][k].as_i64().unwrap(), row.radar_us);
            assert_eq!(v["ref"][k].as_i64().unwrap(), row.ref_lidar_us);
            assert!(max_diff(&se3::to_rows4(&row.t_s1_s2), &theirs[k]) < 1e-12);
            if let Some(c) = &row.inv_cov {
                let theirs: Vec<Vec<f64>> = serde_json::from_value(v["cov"][k].clone()).unwrap();
                for (theirs_row, ours_row) in theirs.iter().zip(&c.0) {
                    assert_eq!(theirs_row, &ours_row.to_vec());
                }
            }
        }
        assert_eq!(LocalizationResults::read(&path).unwrap(), res);
    }
}
