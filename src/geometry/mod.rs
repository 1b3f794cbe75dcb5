//! The pure geometry core: meshes, nearest-point queries, thin-plate splines and the
//! small numerical helpers the transfer stages are built from.
//!
//! Invariant: nothing here does I/O, uses async, serde, or any service crate; every
//! function is deterministic for a given input and thread count does not change results.

pub mod math;
