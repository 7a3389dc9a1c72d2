//! Every kind of bad input gets a typed error that names the file and the problem — never a panic.

#[path = "common/parser_checks.rs"]
mod parser_checks;

use crate::common::{T0_US, radar_scan, write_sequence};
use drlisa::dataset::{DatasetError, LidarScan, PoseTable, RadarPng, Sequence};
use std::path::Path;

/// Asserts that `err` names `path` and contains every one of `words`.
fn names(err: &DatasetError, path: &Path, words: &[&str]) {
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "error does not name {}: {msg}", path.display());
    for w in words {
        assert!(msg.contains(w), "error lacks {w:?}: {msg}");
    }
}

fn png_path(dir: &Path) -> std::path::PathBuf {
    dir.join(format!("{T0_US}.png"))
}

#[test]
fn truncated_png() {
    let dir = tempfile::tempdir().unwrap();
    let good = radar_scan(T0_US, 500, 1).encode().unwrap();
    let path = png_path(dir.path());
    for cut in [good.len() / 2, 40, 8, 3] {
        std::fs::write(&path, &good[..cut]).unwrap();
        let err = RadarPng::read(&path).unwrap_err();
        names(&err, &path, &["PNG"]);
    }
}

#[test]
fn corrupt_png() {
    let dir = tempfile::tempdir().unwrap();
    let path = png_path(dir.path());
    let mut bytes = radar_scan(T0_US, 500, 2).encode().unwrap();
    let n = bytes.len();
    for b in &mut bytes[n / 2..n / 2 + 64] {
        *b ^= 0x5A;
    }
    std::fs::write(&path, &bytes).unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["PNG"]);
    std::fs::write(&path, b"this is not an image at all").unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["not a readable PNG"]);
    // A colour PNG is not a Boreas scan.
    let rgb = image::RgbImage::new(20, 400);
    rgb.save(&path).unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["8-bit grayscale", "Rgb8"]);
}

#[test]
fn wrong_row_count() {
    let dir = tempfile::tempdir().unwrap();
    let path = png_path(dir.path());
    image::GrayImage::new(100, 399).save(&path).unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["399 azimuth rows", "expected 400"]);
    image::GrayImage::new(11, 400).save(&path).unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["no power bins"]);
}

#[test]
fn non_monotonic_timestamps() {
    let dir = tempfile::tempdir().unwrap();
    let path = png_path(dir.path());
    // Write a valid scan, then swap two rows' timestamp bytes in the raw image.
    let scan = radar_scan(T0_US, 64, 3);
    let width = 64 + 11;
    let mut img = image::GrayImage::new(width as u32, 400);
    for i in 0..400 {
        let mut row = scan.timestamps_us[i].to_le_bytes().to_vec();
        row.extend_from_slice(&scan.encoders[i].to_le_bytes());
        row.push(scan.chirp[i]);
        row.extend_from_slice(scan.power_row(i));
        for (x, b) in row.iter().enumerate() {
            img.put_pixel(x as u32, i as u32, image::Luma([*b]));
        }
    }
    let t100 = scan.timestamps_us[100].to_le_bytes();
    let t50 = scan.timestamps_us[50].to_le_bytes();
    for x in 0..8 {
        img.put_pixel(x, 50, image::Luma([t100[x as usize]]));
        img.put_pixel(x, 100, image::Luma([t50[x as usize]]));
    }
    img.save(&path).unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["non-monotonic timestamps", "row 51"]);
}

#[test]
fn truncated_lidar_bin() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(format!("{T0_US}.bin"));
    std::fs::write(&path, vec![0u8; 24 * 10 + 7]).unwrap();
    names(&LidarScan::read(&path).unwrap_err(), &path, &["truncated", "7 left over"]);
    let bad_name = dir.path().join("scan.bin");
    std::fs::write(&bad_name, vec![0u8; 24]).unwrap();
    names(&LidarScan::read(&bad_name).unwrap_err(), &bad_name, &["not a timestamp"]);
}

#[test]
fn malformed_csv_row_and_nan_pose() {
    let dir = tempfile::tempdir().unwrap();
    let seq = write_sequence(dir.path(), "seq", 3, 32);
    let path = seq.join("applanix/radar_poses.csv");
    let good = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = good.lines().map(String::from).collect();

    lines[2] = lines[2].replacen(',', ",,", 1);
    std::fs::write(&path, lines.join("\n")).unwrap();
    names(&PoseTable::read(&path).unwrap_err(), &path, &["line 3", "14 columns"]);

    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[1].split(',').map(String::from).collect();
    f[8] = "NaN".into();
    lines[1] = f.join(",");
    std::fs::write(&path, lines.join("\n")).unwrap();
    names(&PoseTable::read(&path).unwrap_err(), &path, &["line 2", "pitch is NaN"]);

    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[1].split(',').map(String::from).collect();
    f[0] = "12.5e3".into();
    lines[1] = f.join(",");
    std::fs::write(&path, lines.join("\n")).unwrap();
    names(&PoseTable::read(&path).unwrap_err(), &path, &["line 2", "not a timestamp"]);

    // The same failures surface through Sequence::open, naming the CSV.
    names(&Sequence::open(&seq).unwrap_err(), &path, &["line 2"]);
}

#[test]
fn missing_calibration_file() {
    let dir = tempfile::tempdir().unwrap();
    let seq = write_sequence(dir.path(), "seq", 2, 32);
    let calib = seq.join("calib/T_radar_lidar.txt");
    std::fs::remove_file(&calib).unwrap();
    names(&Sequence::open(&seq).unwrap_err(), &calib, &["missing", "calibration matrix"]);
    std::fs::write(&calib, "1 0 0\n0 1 0\n").unwrap();
    names(&Sequence::open(&seq).unwrap_err(), &calib, &["expected 4"]);
    let yaml = seq.join("calib/misc_calibrations.yaml");
    std::fs::write(&calib, "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    std::fs::write(&yaml, "radar_doppler_beta: fast\n").unwrap();
    names(&Sequence::open(&seq).unwrap_err(), &yaml, &["radar_doppler_beta", "not a number"]);
}

#[test]
fn missing_sequence_and_bad_frame_names() {
    let dir = tempfile::tempdir().unwrap();
    let nowhere = dir.path().join("no-such-seq");
    names(&Sequence::open(&nowhere).unwrap_err(), &nowhere, &["missing", "sequence folder"]);
    let seq = write_sequence(dir.path(), "seq", 2, 32);
    let odd = seq.join("radar/latest.png");
    std::fs::write(&odd, b"").unwrap();
    names(&Sequence::open(&seq).unwrap_err(), &odd, &["not a timestamp"]);
}

#[test]
fn png_header_claiming_a_huge_row_is_refused_before_allocating() {
    // Found by the fuzzer: a header with an absurd width made the decoder ask for 6.7 GB.
    let dir = tempfile::tempdir().unwrap();
    let path = png_path(dir.path());
    let mut bytes = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut bytes),
        &vec![0u8; 400],
        1,
        400,
        image::ExtendedColorType::L8,
    )
    .unwrap();
    // Patch the IHDR width (bytes 16..20) and its CRC, so only the claimed size is absurd.
    bytes[16..20].copy_from_slice(&16_777_216u32.to_be_bytes());
    let crc = crc32(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(&path, &bytes).unwrap();
    names(&RadarPng::read(&path).unwrap_err(), &path, &["range bins per row"]);
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// The fuzz targets' checks (`make fuzz`) on thousands of mutants of the seed files: flipped bits, bytes set to
/// values parsers branch on, cuts, repeats and splices. A deterministic, cheap stand-in for coverage-guided
/// fuzzing that runs in every `make test`; a panic here names the target and the mutant's index. Each target
/// must also accept some mutants of its own seed, so that its round-trip checks run.
#[test]
fn mutated_seed_files_never_panic_a_parser() {
    let seeds = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds");
    let mut files: Vec<_> = std::fs::read_dir(&seeds).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert!(files.len() >= 6, "fuzz/seeds lost its files: {files:?}");
    let seed_bytes: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).unwrap()).collect();
    type Check = fn(&[u8]) -> bool;
    let targets: [(&str, Check); 4] = [
        ("radar_png", parser_checks::radar_png),
        ("pose_csv", parser_checks::pose_csv),
        ("text_files", parser_checks::text_files),
        ("mesh_ply", parser_checks::mesh_ply),
    ];
    const SPECIAL: &[u8] = b"\x00\xff\x7f\x80 \n\r,.-+0123456789eEnaNinf\t:";
    let mut rng = drlisa::sim::rng::Rng::new(6);
    let mut pick = |n: usize| (rng.next_u64() % n.max(1) as u64) as usize;
    let mut accepted = [0usize; 4];
    for (i, seed) in seed_bytes.iter().enumerate() {
        for k in 0..1500 {
            let mut m = seed.clone();
            for _ in 0..1 + pick(4) {
                let at = pick(m.len());
                match pick(6) {
                    0 if !m.is_empty() => m[at] ^= 1 << pick(8),
                    1 if !m.is_empty() => m[at] = SPECIAL[pick(SPECIAL.len())],
                    2 => m.truncate(at),
                    3 => {
                        let end = (at + 1 + pick(64)).min(m.len());
                        let piece = m[at..end].to_vec();
                        m.splice(at..at, piece.iter().cycle().take(piece.len() * (1 + pick(8))).copied());
                    }
                    4 => {
                        let other = &seed_bytes[pick(seed_bytes.len())];
                        let from = pick(other.len());
                        let end = (from + pick(128)).min(other.len());
                        m.splice(at..at, other[from..end].iter().copied());
                    }
                    _ => m.insert(at, SPECIAL[pick(SPECIAL.len())]),
                }
            }
            for (t, (name, check)) in targets.iter().enumerate() {
                let caught = std::panic::catch_unwind(|| check(&m));
                assert!(caught.is_ok(), "{name} panicked on mutant {k} of {}", files[i].display());
                accepted[t] += usize::from(caught.unwrap_or(false));
            }
        }
    }
    // A flipped bit in a PNG mostly fails its CRC or zlib stream: mutate the decoded pixels too (the rows'
    // timestamp, encoder and chirp bytes, the image's width and height) and encode them as a valid PNG.
    let png = files.iter().position(|f| f.extension().is_some_and(|e| e == "png")).expect("a PNG seed");
    let image = image::load_from_memory(&seed_bytes[png]).unwrap().to_luma8();
    let (width, height) = (image.width() as usize, image.height() as usize);
    let mut png_accepted = 0;
    for k in 0..1500 {
        let mut pixels = image.as_raw().clone();
        for _ in 0..1 + pick(3) {
            let at = pick(height) * width + pick(11);
            pixels[at] = match pick(3) {
                0 => pixels[at] ^ (1 << pick(8)),
                1 => SPECIAL[pick(SPECIAL.len())],
                _ => pick(256) as u8,
            };
        }
        let (w, h) = match pick(8) {
            0 => (1 + pick(width), height),
            1 => (width, height - 1 - pick(3)),
            _ => (width, height),
        };
        let cropped: Vec<u8> = pixels.chunks_exact(width).take(h).flat_map(|row| row[..w].iter().copied()).collect();
        let mut bytes = Vec::new();
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(&mut bytes),
            &cropped,
            w as u32,
            h as u32,
            image::ExtendedColorType::L8,
        )
        .unwrap();
        let caught = std::panic::catch_unwind(|| parser_checks::radar_png(&bytes));
        assert!(caught.is_ok(), "radar_png panicked on pixel mutant {k}");
        png_accepted += usize::from(caught.unwrap_or(false));
    }
    accepted[0] += png_accepted;
    println!("mutants accepted per target (of {}): {accepted:?}", 1500 * files.len());
    for ((name, _), n) in targets.iter().zip(accepted) {
        assert!(n >= 20, "{name} accepted only {n} mutants: its round trip is barely exercised");
    }
}
