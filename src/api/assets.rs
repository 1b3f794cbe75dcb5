//! `POST /v1/assets` (upload one file, the raw request body) and `GET /v1/assets/{id}`.
//!
//! Assets are content-addressed: the id is `sha256:<hex>` of the bytes, the same bytes
//! uploaded twice are stored once, and a job part whose whole content is `asset:<id>` uses
//! the asset instead of carrying the bytes again ("create once, use many times").

use axum::Json;
use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::future::BoxFuture;

use super::auth::Tenant;
use super::upload::{spool, spool_error};
use super::views::AssetView;
use super::{ApiError, AppState};
use crate::jobs::now_ms;

/// Parses `sha256:<64 hex>` into the hex digest.
#[must_use]
pub fn parse_asset_id(id: &str) -> Option<&str> {
    let hex = id.strip_prefix("sha256:")?;
    (hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)))
        .then_some(hex)
}

/// `POST /v1/assets`: stores the body; 201 when new for this tenant, 200 when it already
/// had it.
pub async fn create(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    body: Body,
) -> Result<Response, ApiError> {
    let limits = state.upload;
    let mut budget = limits.max_part_bytes;
    let spooled = spool(
        body.into_data_stream(),
        &state.tmp_dir,
        limits.max_part_bytes,
        &mut budget,
        &state.metrics,
    )
    .await
    .map_err(|e| spool_error(e, "the asset", limits.max_part_bytes, limits.max_part_bytes))?;
    if spooled.size == 0 {
        return Err(ApiError::invalid("invalid_request", "the asset body is empty"));
    }
    spooled.store(&state.blobs).await?;
    let size = i64::try_from(spooled.size).unwrap_or(i64::MAX);
    let ensure = |_: String| -> BoxFuture<'_, anyhow::Result<()>> {
        Box::pin(async { spooled.store(&state.blobs).await.map(|_| ()) })
    };
    let (row, created) =
        state.store.insert_asset(&tenant, &spooled.sha256, size, now_ms(), &ensure).await?;
    let view = AssetView::of(&row);
    let status = if created { StatusCode::CREATED } else { StatusCode::OK };
    let mut resp = (status, Json(&view)).into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("/v1/assets/{}", view.id)) {
        resp.headers_mut().insert(header::LOCATION, v);
    }
    tracing::info!(asset.sha256 = %row.sha256, asset.size_bytes = row.size, tenant = %tenant, created, "asset stored");
    Ok(resp)
}

/// `GET /v1/assets/{id}`.
pub async fn show(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    Path(id): Path<String>,
) -> Result<Json<AssetView>, ApiError> {
    let not_found = || ApiError::NotFound(format!("there is no asset {id}"));
    let hex = parse_asset_id(&id).ok_or_else(not_found)?;
    let row = state.store.get_asset(&tenant, hex).await?.ok_or_else(not_found)?;
    Ok(Json(AssetView::of(&row)))
}
