//! Fuzz entry point of the mesh loaders (ARCHITECTURE.md, "Fuzzing"), shared by the property
//! tests (`sim/tests/fuzz_meshes.rs`) and the cargo-fuzz target `mesh` (`fuzz/`).

use std::path::Path;

use crate::colon::{parse_mesh, repair};

/// The formats, in selector order.
pub const MESH_FORMATS: [&str; 3] = ["vtk", "obj", "stl"];

/// `data[1..]` as a mesh file of the format `data[0]` picks (modulo [`MESH_FORMATS`]), parsed,
/// checked and repaired as a published surface is; true when the surface was accepted. Must
/// never panic, nor allocate beyond a multiple of the input's size.
pub fn mesh(data: &[u8]) -> bool {
    let Some((&sel, bytes)) = data.split_first() else {
        return false;
    };
    let ext = MESH_FORMATS[sel as usize % MESH_FORMATS.len()];
    let path = Path::new("<fuzz>");
    match parse_mesh(path, ext, bytes) {
        Ok(m) => repair(&m, 1, path).is_ok(),
        Err(_) => false,
    }
}
