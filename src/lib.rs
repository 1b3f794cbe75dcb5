//! rigtransfer: transfers a facial rig from one character to differently-meshed faces,
//! after Orvalho, Zacur and Susin, "Transferring the Rig and Animations from a Character
//! to Different Face Models".
//!
//! Layering (a lower layer never imports a higher one):
//! - [`geometry`]: pure geometry (meshes, BVH nearest point, thin-plate splines).
//! - [`rig`]: the rig model and its invariants.
//! - [`gltf_io`]: glTF 2.0 / OBJ bytes in, GLB bytes out. Never opens files.
//! - [`transfer`]: the pipeline of the paper (§5–6) as separate, replaceable stages.
//! - [`cli`]: the command-line front end.
//!
//! The job service, the imperative shell around the engine (`{store, blobs} <- jobs <-
//! api <- app`):
//! - [`config`]: flags and `RIGTRANSFER_*` variables, validated once at startup;
//! - [`store`]: the job database (SQLite by default, PostgreSQL to scale out);
//! - [`blobs`]: content-addressed blob storage over `object_store`;
//! - [`jobs`]: job ids and states, and the worker that runs the engine on [`cpu`]'s pool;
//! - [`api`]: the HTTP API; [`app`]: wires it all and serves; [`telemetry`]: logs, metrics;
//! - [`demo`]: `rigtransfer demo`, the service end to end on the bundled example.

pub mod api;
pub mod app;
pub mod blobs;
pub mod cli;
pub mod config;
pub mod cpu;
pub mod demo;
pub mod geometry;
pub mod gltf_io;
pub mod jobs;
pub mod rig;
pub mod store;
pub mod telemetry;
pub mod transfer;

pub use app::App;
pub use config::Config;
