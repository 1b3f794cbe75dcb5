//! glTF 2.0 (GLB, or `.gltf` with embedded `data:` buffers) and Wavefront OBJ bytes in,
//! the rig model out, and the GLB writer. Every glTF quirk lives here; nothing here opens
//! a file or the network (the streaming writer writes to a sink its caller opened).
//!
//! Public API:
//! - [`read_rig`]: a source rig (skinned mesh, skeleton, shapes, influence objects, clips;
//!   [`read_rig_for`]: the skinned mesh a landmark file names, of several);
//! - [`read_target`]: a target surface from glTF/GLB or OBJ ([`read_target_for`]: the mesh
//!   a landmark file names, of several);
//! - [`write_glb`]: a rig as a GLB that passes the Khronos glTF validator; [`prepare_glb`]
//!   and [`PreparedGlb::write_to`]: the same file streamed into a sink, never held whole
//!   ([`prepare_glb_with`]: with [`WriteOptions`], e.g. dense morph targets);
//! - [`Limits`] on untrusted input, and the one error type [`GltfError`].
//!
//! Conventions: right-handed, Y-up, metres as in glTF; counter-clockwise front faces.
//! The model stores all vertex data in **scene space**: the reader applies each mesh
//! node's world matrix (positions by the full matrix, normals by the inverse transpose,
//! renormalised, deltas by the linear part) and the writer maps back into each node's
//! frame. A skinned mesh is drawn where its joints and inverse bind matrices put it (glTF
//! ignores its node's transform): where every joint agrees on one such placement, that
//! map is the one applied, with a warning when it is not the node chain's (gltfpack keeps
//! a skin's dequantization there); where they disagree, the node chain is used and the
//! difference is reported as a warning.
//!
//! Invariants:
//! - input is untrusted: every index, length and count is checked before use and before
//!   allocation ([`Limits`]); no input makes the reader panic;
//! - only GLB-embedded buffers and base64 `data:` URIs are read; other URIs are refused;
//! - what is read passed [`crate::rig::Rig::validate`], and so must what is written.

mod accessor;
mod animation;
mod document;
mod error;
mod frame;
mod glb;
mod limits;
mod mesh;
mod obj;
mod read;
mod scene;
mod shapes;
mod skin;
mod target;
mod write;
mod write_animation;
mod write_bin;
mod write_mesh;

pub use error::GltfError;
pub use limits::Limits;
pub use mesh::MAX_LABEL_VALUES;
pub use read::{read_rig, read_rig_for};
pub use skin::{REST_POSE_TOLERANCE, WEIGHT_SUM_TOLERANCE};
pub use target::{read_target, read_target_for};
pub use write::{PreparedGlb, WriteOptions, prepare_glb, prepare_glb_with, write_glb};
