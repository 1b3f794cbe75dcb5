//! `GET /healthz` (the process answers), `GET /readyz` (database and storage reachable)
//! and `GET /metrics` (Prometheus text). None of them needs a token.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::{ApiError, AppState};

/// `GET /healthz`.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(json!({ "status": "ok" }))
}

/// `GET /readyz`: 200 when the database and the blob store answer, 503 otherwise.
pub async fn readyz(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    let unavailable = |what: &str, e: &anyhow::Error| {
        tracing::warn!(error = %format!("{e:#}"), "{what} is not reachable");
        ApiError::Unavailable {
            code: "not_ready",
            detail: format!("the {what} is not reachable"),
            retry_after_secs: 5,
        }
    };
    state.store.ping().await.map_err(|e| unavailable("database", &e))?;
    state.blobs.ping().await.map_err(|e| unavailable("blob store", &e))?;
    Ok(Json(json!({ "status": "ready", "database": state.store.kind(), "storage": "ok" })))
}

/// `GET /metrics`.
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let counts = state.store.counts_by_state().await?;
    let text = state.metrics.render(&counts);
    let mut resp = text.into_response();
    resp.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
    );
    Ok(resp)
}
