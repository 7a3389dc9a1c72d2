//! PLY meshes: any bytes give a mesh or an error, never a panic or a hang; a mesh that validates survives a
//! write/read round trip unchanged.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok((vertices, triangles)) = drlisa::mesh::ply::parse(data) else { return };
    let Ok((mesh, _)) = drlisa::mesh::TriangleMesh::validated(vertices, triangles, "fuzz") else { return };
    let (v, t) = drlisa::mesh::ply::parse(&mesh.to_ply()).expect("written PLY parses");
    assert_eq!((v, t), (mesh.vertices.clone(), mesh.triangles.clone()));
});
