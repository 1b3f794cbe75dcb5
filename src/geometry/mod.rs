//! The pure geometry core: meshes, nearest-point queries, thin-plate splines and the
//! small numerical helpers the transfer stages are built from.
//!
//! Invariant: nothing here does I/O, uses async, serde, or any service crate; every
//! function is deterministic for a given input and thread count does not change results.

pub mod bvh;
pub mod closest;
pub mod foot;
pub mod interp;
pub mod laplacian;
pub mod math;
pub mod mesh;
pub mod noise;
pub mod procrustes;
pub mod rings;
pub mod sampling;
pub mod smooth;
#[doc(hidden)]
pub mod test_util;
pub mod tps;
pub mod walk;
