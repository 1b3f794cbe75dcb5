//! The one error type of the glTF/OBJ layer.
//!
//! Every variant says where the problem is (byte offset, chunk, buffer, buffer view,
//! accessor, node, mesh and primitive, vertex, line) so that a user can find it in the
//! file. Messages are lowercase and carry no trailing period.

use crate::rig::RigError;

/// Why a file cannot be read as a rig or target, or a rig cannot be written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GltfError {
    // ---- Container -------------------------------------------------------------------
    #[error("not a glTF file (expected GLB magic or JSON)")]
    NotGltf,
    #[error(
        "not a glTF or OBJ file (expected GLB magic, JSON, or OBJ text with `v` and `f` lines)"
    )]
    NotMesh,
    #[error("unsupported GLB version {version} (only version 2, glTF 2.0, is supported)")]
    GlbVersion { version: u32 },
    #[error(
        "GLB header declares {declared} bytes but the input holds {actual} (truncated or corrupted file)"
    )]
    GlbLength { declared: u64, actual: u64 },
    #[error(
        "GLB chunk {chunk_idx} at byte {offset} needs {needed} bytes but only {available} remain"
    )]
    GlbChunkPastEnd { chunk_idx: usize, offset: u64, needed: u64, available: u64 },
    #[error("GLB chunk {chunk_idx} has length {length}, not a multiple of 4")]
    GlbChunkUnaligned { chunk_idx: usize, length: u64 },
    #[error("GLB chunk 0 must be the JSON chunk (type 0x4e4f534a), found type {chunk_type:#010x}")]
    GlbFirstChunkNotJson { chunk_type: u32 },

    // ---- JSON and document -----------------------------------------------------------
    #[error("invalid glTF JSON at line {line}, column {column}: {message}")]
    Json { line: usize, column: usize, message: String },
    #[error("invalid glTF at {path}: {problem}")]
    Invalid { path: String, problem: String },
    #[error("the file requires glTF extension {name:?}, which is not supported")]
    UnsupportedExtension { name: String },
    #[error(
        "{what} refers to external URI {uri:?}; only GLB-embedded buffers and base64 `data:` URIs are accepted (external files are never opened)"
    )]
    ExternalUri { what: String, uri: String },
    #[error("buffer {buffer_idx} has an invalid data URI: {reason}")]
    DataUri { buffer_idx: usize, reason: String },
    #[error("buffer {buffer_idx} has no data (no URI, and it is not the GLB BIN chunk)")]
    BufferMissing { buffer_idx: usize },
    #[error("buffer {buffer_idx} declares {declared} bytes but its data holds only {actual}")]
    BufferTooShort { buffer_idx: usize, declared: u64, actual: u64 },

    // ---- Accessors -------------------------------------------------------------------
    #[error(
        "buffer view {view_idx} ends at byte {end}, past the end of buffer {buffer_idx} ({buffer_len} bytes)"
    )]
    ViewOutOfBuffer { view_idx: usize, buffer_idx: usize, end: u64, buffer_len: u64 },
    #[error(
        "accessor {accessor_idx} reads up to byte {end} of buffer view {view_idx}, which holds {view_len} bytes"
    )]
    AccessorOutOfView { accessor_idx: usize, view_idx: usize, end: u64, view_len: u64 },
    #[error(
        "buffer view {view_idx} has byteStride {stride}, but accessor {accessor_idx} needs a multiple of 4 of at least {element_size}"
    )]
    Stride { accessor_idx: usize, view_idx: usize, stride: u64, element_size: u64 },
    #[error("accessor {accessor_idx} ({attribute}) is {found}, but {attribute} must be {expected}")]
    AccessorFormat { accessor_idx: usize, attribute: String, found: String, expected: &'static str },
    #[error("accessor {accessor_idx} ({attribute}) has {count} elements, expected {expected}")]
    CountMismatch { accessor_idx: usize, attribute: String, count: u64, expected: u64 },
    #[error("sparse accessor {accessor_idx} replaces {sparse_count} elements but has only {count}")]
    SparseCount { accessor_idx: usize, sparse_count: u64, count: u64 },
    #[error(
        "sparse accessor {accessor_idx}: index entry {entry_idx} is {index}, out of range for {count} elements"
    )]
    SparseIndex { accessor_idx: usize, entry_idx: usize, index: u64, count: u64 },
    #[error(
        "sparse accessor {accessor_idx}: index entry {entry_idx} does not increase (sparse indices must strictly increase)"
    )]
    SparseOrder { accessor_idx: usize, entry_idx: usize },
    #[error(
        "non-finite value (NaN or infinity) in {attribute} (accessor {accessor_idx}) at element {element_idx}"
    )]
    NonFinite { accessor_idx: usize, attribute: String, element_idx: usize },
    #[error("{what} is {value}, above the limit of {limit}")]
    LimitExceeded { what: String, value: u64, limit: u64 },

    // ---- Scene -----------------------------------------------------------------------
    #[error("node {node_idx} ({name:?}) is its own ancestor (cycle in the node hierarchy)")]
    NodeCycle { node_idx: usize, name: String },
    #[error(
        "node {node_idx} ({name:?}) is a child of both node {first_parent} and node {second_parent}"
    )]
    NodeTwoParents { node_idx: usize, name: String, first_parent: usize, second_parent: usize },
    #[error(
        "scene lists node {node_idx} ({name:?}), which is not a root (its parent is node {parent_idx})"
    )]
    SceneNodeNotRoot { node_idx: usize, name: String, parent_idx: usize },
    #[error("node {node_idx} ({name:?}) {problem}")]
    NodeTransform { node_idx: usize, name: String, problem: String },
    #[error("{what} uses node {node_idx}, which is not part of the scene")]
    NodeNotInScene { what: String, node_idx: usize },

    // ---- Meshes ----------------------------------------------------------------------
    #[error("no skinned mesh in the source rig")]
    NoSkinnedMesh,
    #[error("no {kind} named {name:?}; available: {}", .available.join(", "))]
    UnknownMesh { kind: &'static str, name: String, available: Vec<String> },
    #[error("the target file has no mesh node")]
    NoMesh,
    #[error("the target file has {} mesh nodes; name the one to use (option \"target_mesh\", or \"mesh\" in the target landmark file): {}", .available.len(), .available.join(", "))]
    AmbiguousTarget { available: Vec<String> },
    #[error(
        "mesh {mesh:?} primitive {primitive_idx} has mode {mode}; a skin or target needs TRIANGLES, TRIANGLE_STRIP or TRIANGLE_FAN"
    )]
    PrimitiveMode { mesh: String, primitive_idx: usize, mode: String },
    #[error(
        "mesh {mesh:?} primitive {primitive_idx}: index {position} is {index}, but the primitive has {n_vertices} vertices"
    )]
    IndexOutOfRange {
        mesh: String,
        primitive_idx: usize,
        position: usize,
        index: u32,
        n_vertices: usize,
    },
    #[error(
        "mesh {mesh:?} primitive {primitive_idx} has {count} indices, not a multiple of {multiple}"
    )]
    IndexCount { mesh: String, primitive_idx: usize, count: usize, multiple: usize },
    #[error("mesh {mesh:?} has no triangles")]
    NoTriangles { mesh: String },
    #[error(
        "mesh {mesh:?} primitive {primitive_idx} has {count} morph targets, but primitive 0 has {expected}"
    )]
    MorphTargetCount { mesh: String, primitive_idx: usize, count: usize, expected: usize },

    // ---- Skin ------------------------------------------------------------------------
    #[error(
        "skin vertex {vertex_idx} has weight on joint {joint}, but the skin has {n_joints} joints"
    )]
    JointOutOfRange { vertex_idx: usize, joint: u32, n_joints: usize },
    #[error("skin vertex {vertex_idx} has negative weight {weight}")]
    NegativeWeight { vertex_idx: usize, weight: f32 },

    // ---- Animation -------------------------------------------------------------------
    #[error(
        "animation {animation:?} channel {channel_idx} targets node {node_idx}, but there are {n_nodes} nodes"
    )]
    ChannelNode { animation: String, channel_idx: usize, node_idx: usize, n_nodes: usize },
    #[error(
        "animation {animation:?} sampler {sampler_idx}: key {key_idx} at {time} s does not come after {previous} s (key times must strictly increase)"
    )]
    KeyTimes { animation: String, sampler_idx: usize, key_idx: usize, time: f32, previous: f32 },
    #[error(
        "animation {animation:?} sampler {sampler_idx} has {count} output values, expected {expected} ({n_keys} keys × {width})"
    )]
    SamplerOutput {
        animation: String,
        sampler_idx: usize,
        count: usize,
        expected: usize,
        n_keys: usize,
        width: usize,
    },

    // ---- OBJ -------------------------------------------------------------------------
    #[error("OBJ line {line}: {message}")]
    ObjSyntax { line: usize, message: String },
    #[error("OBJ line {line}: face index {index} is out of range for {n_vertices} vertices")]
    ObjFaceIndex { line: usize, index: i64, n_vertices: usize },

    // ---- Writer ----------------------------------------------------------------------
    #[error(
        "node {node_idx} ({name:?}) has a singular world matrix, so data cannot be expressed in its frame"
    )]
    Singular { node_idx: usize, name: String },
    #[error("cannot write {what}: {problem}")]
    Unwritable { what: String, problem: String },
    #[error("the output would be {bytes} bytes, above the GLB limit of 4 GiB")]
    OutputTooLarge { bytes: u64 },

    // ---- Model -----------------------------------------------------------------------
    #[error("invalid rig: {0}")]
    InvalidRig(#[from] RigError),
}
