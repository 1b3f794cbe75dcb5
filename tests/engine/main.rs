//! End-to-end tests of the transfer engine and the CLI, without HTTP.
//!
//! The ICT data in `../shared/data/ict` is ground truth; tests that need it are part of
//! the suite (CI has `../shared` beside the clone).

#![expect(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

#[path = "../common/external.rs"]
mod external;
#[path = "../common/gltfpack.rs"]
mod gltfpack;

mod cli;
mod demo;
mod helpers;
mod ict;
mod open_mouth;
mod parts;
mod self_transfer;
mod tidy;
mod unseen;
