//! Size limits for untrusted input.
//!
//! Guarantee: every count in a file is compared with these limits *before* memory is
//! allocated for it, so a small malicious file cannot make the reader allocate gigabytes.
//! A count above a limit fails with [`GltfError::LimitExceeded`], naming what was counted.

use serde::{Deserialize, Serialize};

use super::GltfError;

/// Limits on what a read accepts. [`Limits::default`] suits production use: a dense
/// film-quality face (a few hundred thousand vertices, hundreds of shapes) is far inside
/// every limit.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Largest input, in bytes (GLB, `.gltf` or OBJ). Default 2 GiB.
    pub max_input_bytes: u64,
    /// Most vertices in one mesh (all its primitives together). Default 5,000,000.
    pub max_vertices: u64,
    /// Most triangles in one mesh. Default 10,000,000.
    pub max_triangles: u64,
    /// Most elements in one accessor. Bounds sparse accessors, which can declare many
    /// elements without storing them. Default 40,000,000 (the indices of 13 M triangles).
    pub max_accessor_count: u64,
    /// Most nodes in the file. Default 100,000.
    pub max_nodes: u64,
    /// Most morph targets on one mesh. Default 2,000.
    pub max_shapes: u64,
    /// Most joints in one skin. Default 1,024.
    pub max_joints: u64,
    /// Most animation keys over all channels of all clips. Default 10,000,000.
    pub max_animation_keys: u64,
    /// Most bytes decoded from accessors over the whole read. Dense morph targets are
    /// stored per shape, so this bounds shapes × vertices even when each accessor is
    /// small (sparse) or shared. Default 8 GiB.
    pub max_decoded_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_input_bytes: 2 << 30,
            max_vertices: 5_000_000,
            max_triangles: 10_000_000,
            max_accessor_count: 40_000_000,
            max_nodes: 100_000,
            max_shapes: 2_000,
            max_joints: 1_024,
            max_animation_keys: 10_000_000,
            max_decoded_bytes: 8 << 30,
        }
    }
}

/// Fails with [`GltfError::LimitExceeded`] when `value > limit`.
pub(crate) fn check(what: impl Into<String>, value: u64, limit: u64) -> Result<(), GltfError> {
    if value > limit {
        Err(GltfError::LimitExceeded { what: what.into(), value, limit })
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_json_keeps_defaults_for_missing_fields() {
        let limits: Limits = serde_json::from_str(r#"{"max_nodes": 10}"#).expect("parses");
        assert_eq!(limits.max_nodes, 10);
        assert_eq!(limits.max_vertices, Limits::default().max_vertices);
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let err =
            serde_json::from_str::<Limits>(r#"{"max_nodez": 10}"#).expect_err("typo rejected");
        assert!(err.to_string().contains("max_nodez"), "{err}");
    }

    #[test]
    fn check_names_what_was_counted() {
        let err = check("vertices of mesh \"Face\"", 11, 10).expect_err("above limit");
        assert_eq!(err.to_string(), "vertices of mesh \"Face\" is 11, above the limit of 10");
        assert!(check("x", 10, 10).is_ok());
    }
}
