//! rigtransfer: transfers a facial rig from one character to differently-meshed faces,
//! after Orvalho, Zacur and Susin, "Transferring the Rig and Animations from a Character
//! to Different Face Models".
//!
//! Layering (a lower layer never imports a higher one):
//! - [`geometry`]: pure geometry (meshes, BVH nearest point, thin-plate splines).
//! - [`rig`]: the rig model and its invariants.
//! - [`gltf_io`]: glTF 2.0 / OBJ bytes in, GLB bytes out. Never opens files.
//! - [`transfer`]: the pipeline of the paper (§5–6) as separate, replaceable stages.
//! - [`cli`]: the command-line front end (the only place that touches the file system).

pub mod cli;
pub mod geometry;
pub mod gltf_io;
pub mod rig;
pub mod transfer;
