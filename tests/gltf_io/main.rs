//! Integration tests of `rigtransfer::gltf_io`: the ICT development data (facts from
//! `shared/data/ict/README.md`), round trips through `write_glb` (each written file is
//! also checked by the Khronos glTF validator and, for the ICT rig, by Blender's glTF
//! importer, through `tests/common/external.rs`), and a list of bad inputs that must each
//! fail with a specific error and never panic.

mod bad_inputs;
#[path = "../common/external.rs"]
mod external;
mod fixtures;
#[path = "../common/gltfpack.rs"]
mod gltfpack;
mod ict;
mod round_trip;
mod writer;

use rigtransfer::gltf_io::{GltfError, Limits, read_rig};
use rigtransfer::rig::Rig;

/// Path of a file in the shared ICT data folder.
#[macro_export]
macro_rules! ict_path {
    ($file:literal) => {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/ict/", $file)
    };
}

/// Reads a file of the shared ICT data folder.
pub fn ict_bytes(path: &str) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("reading {path}: {e}"))
}

/// Reads a rig with default limits, failing the test with the error message.
pub fn read_ok(bytes: &[u8]) -> (Rig, Vec<String>) {
    read_rig(bytes, None, &Limits::default()).unwrap_or_else(|e| panic!("read_rig failed: {e}"))
}

/// Reads a rig that must fail, returning the error.
pub fn read_err(bytes: &[u8]) -> GltfError {
    match read_rig(bytes, None, &Limits::default()) {
        Ok(_) => panic!("read_rig accepted a bad input"),
        Err(e) => e,
    }
}
