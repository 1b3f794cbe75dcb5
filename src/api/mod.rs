//! The HTTP API: [`router`] over the shared [`AppState`], one handler file per resource.
//!
//! - `assets.rs`: `POST /v1/assets`, `GET /v1/assets/{id}`;
//! - `jobs.rs`: `POST /v1/jobs`, `GET /v1/jobs`, `GET`/`DELETE /v1/jobs/{id}`;
//! - `downloads.rs`: `GET /v1/jobs/{id}/result` and `/report` (ETag, Range, conditionals);
//! - `events.rs`: `GET /v1/jobs/{id}/events` (server-sent events);
//! - `health.rs`: `/healthz`, `/readyz`, `/metrics`.
//!
//! Every error is an [`ApiError`] rendered as `application/problem+json`, including
//! unknown routes, wrong methods and malformed bodies. Everything under `/v1` requires a
//! bearer token ([`auth::Tenant`]); a tenant sees only its own jobs and assets.

pub mod assets;
pub mod auth;
pub mod downloads;
pub mod error;
pub mod events;
pub mod health;
pub mod jobs;
pub mod upload;
pub mod views;

use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::routing::get;
use tokio_util::sync::CancellationToken;

pub use error::{ApiError, Problem};

use crate::blobs::BlobStore;
use crate::config::{QueueConfig, UploadLimits};
use crate::jobs::Bus;
use crate::store::Store;
use crate::telemetry::Metrics;

/// What every handler shares.
#[derive(Debug)]
pub struct Shared {
    pub store: Store,
    pub blobs: BlobStore,
    pub auth: auth::Auth,
    pub upload: UploadLimits,
    pub queue: QueueConfig,
    /// Where uploads are spooled before they are hashed and stored.
    pub tmp_dir: PathBuf,
    pub bus: Arc<Bus>,
    pub metrics: Arc<Metrics>,
    /// Cancelled at shutdown, so that open event streams end and the server can stop.
    pub shutdown: CancellationToken,
}

/// The handlers' state.
pub type AppState = Arc<Shared>;

/// Every route, for the tidy test that checks `openapi.yaml` documents each one.
pub const ROUTES: [(&str, &str); 12] = [
    ("post", "/v1/assets"),
    ("get", "/v1/assets/{id}"),
    ("post", "/v1/jobs"),
    ("get", "/v1/jobs"),
    ("get", "/v1/jobs/{id}"),
    ("delete", "/v1/jobs/{id}"),
    ("get", "/v1/jobs/{id}/result"),
    ("get", "/v1/jobs/{id}/report"),
    ("get", "/v1/jobs/{id}/events"),
    ("get", "/healthz"),
    ("get", "/readyz"),
    ("get", "/metrics"),
];

/// The API's router.
pub fn router(state: AppState) -> Router {
    let uploads = Router::new()
        .route("/v1/assets", axum::routing::post(assets::create))
        .route("/v1/jobs", axum::routing::post(jobs::create).get(jobs::list))
        // Uploads are limited per part and per request by the handlers, which stream to
        // disk; axum's default 2 MB body limit would refuse production rigs.
        .layer(DefaultBodyLimit::disable());
    Router::new()
        .merge(uploads)
        .route("/v1/assets/{id}", get(assets::show))
        .route("/v1/jobs/{id}", get(jobs::show).delete(jobs::delete))
        .route("/v1/jobs/{id}/result", get(downloads::result))
        .route("/v1/jobs/{id}/report", get(downloads::report))
        .route("/v1/jobs/{id}/events", get(events::stream))
        .route("/healthz", get(health::healthz))
        .route("/readyz", get(health::readyz))
        .route("/metrics", get(health::metrics))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .with_state(state)
}

async fn not_found(uri: axum::http::Uri) -> ApiError {
    ApiError::NotFound(format!("no route {}", uri.path()))
}

async fn method_not_allowed() -> ApiError {
    ApiError::MethodNotAllowed
}
