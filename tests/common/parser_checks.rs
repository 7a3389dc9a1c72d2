//! What every parser must do with arbitrary bytes: return a value or an error, never panic or hang; and what
//! parses must survive a write/read round trip. Each returns whether the bytes parsed. One function per `fuzz/fuzz_targets/*` target, which call them
//! (coverage-guided, `make fuzz`), and `tests/bad_input.rs` runs them on mutated seeds in every `make test`.

/// Radar PNG decoding; whatever decodes encodes and decodes back to itself.
pub fn radar_png(data: &[u8]) -> bool {
    let Ok(scan) = drlisa::dataset::RadarPng::decode(data) else { return false };
    let again = drlisa::dataset::RadarPng::decode(&scan.encode().expect("valid scan encodes")).expect("round trip");
    assert_eq!(again, scan);
    true
}

/// Applanix pose CSV tables, as given and as rows under a valid header (most inputs fail the header check).
pub fn pose_csv(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else { return false };
    let mut parsed = false;
    for candidate in [text.to_string(), format!("{}\n{text}", drlisa::dataset::poses::HEADER)] {
        if let Ok(table) = drlisa::dataset::PoseTable::parse(&candidate) {
            parsed = true;
            let back = drlisa::dataset::PoseTable::parse(&table.to_csv()).expect("written table parses");
            assert_eq!(back.rows.len(), table.rows.len());
            for r in &table.rows {
                let _ = r.pose();
                let _ = r.body_velocity();
            }
            if let Some((a, b)) = table.span_us() {
                let _ = table.pose_at(a + (b - a) / 2);
            }
        }
    }
    parsed
}

/// The other formats: lidar .bin, result files, calibration matrices, misc_calibrations.yaml.
pub fn text_files(data: &[u8]) -> bool {
    let lidar = drlisa::dataset::LidarScan::decode(0, data).is_ok();
    let Ok(text) = std::str::from_utf8(data) else { return lidar };
    let results = drlisa::dataset::LocalizationResults::parse(text).is_ok_and(|res| {
        drlisa::dataset::LocalizationResults::parse(&res.to_text()).expect("written results parse");
        true
    });
    let matrix = drlisa::dataset::calib::parse_matrix4(text).is_ok();
    let misc = drlisa::dataset::MiscCalibration::parse(text).is_ok();
    lidar || results || matrix || misc
}

/// PLY meshes; a mesh that validates survives a write/read round trip unchanged.
pub fn mesh_ply(data: &[u8]) -> bool {
    let Ok((vertices, triangles)) = drlisa::mesh::ply::parse(data) else { return false };
    let Ok((mesh, _)) = drlisa::mesh::TriangleMesh::validated(vertices, triangles, "fuzz") else { return false };
    let (v, t) = drlisa::mesh::ply::parse(&mesh.to_ply()).expect("written PLY parses");
    assert_eq!((v, t), (mesh.vertices.clone(), mesh.triangles.clone()));
    true
}
