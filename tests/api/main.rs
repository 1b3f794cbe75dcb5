//! Integration tests of the job service: the real server on 127.0.0.1:0, driven with
//! reqwest, with the bundled ICT example (`examples/ict`). The worker is driven by hand
//! (`run_pending_jobs`), so no test waits on a clock for a job.

#![expect(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod assets;
mod auth;
mod downloads;
mod events;
mod health;
mod helpers;
mod jobs;
mod openapi;
mod process;
mod s3;
mod store;
mod tidy;
