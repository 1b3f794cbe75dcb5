//! `POST /v1/jobs`, `GET /v1/jobs`, `GET /v1/jobs/{id}`, `DELETE /v1/jobs/{id}`.
//!
//! A submission is `multipart/form-data` with parts `source`, `source_landmarks`, `target`,
//! `target_landmarks` and optionally `options` (JSON). Each part carries the file's bytes,
//! or names an uploaded asset with the whole content `asset:sha256:<hex>`. Parts stream to
//! disk; the cheap checks (part names, options, landmark JSON, glTF/GLB headers) answer 422
//! at once, and the full read happens in the worker, where bad input fails the job with the
//! engine's message.
//!
//! `Idempotency-Key`: the request's identity is the SHA-256 over each part's name and
//! content hash, so a retry with other multipart boundaries (or with an asset reference
//! instead of the same bytes) is recognised; the same key with different contents is
//! refused with 422.

use axum::Json;
use axum::extract::multipart::MultipartRejection;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Multipart, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use base64::Engine as _;
use futures::future::BoxFuture;
use serde::Deserialize;
use sha2::{Digest as _, Sha256};

use super::assets::parse_asset_id;
use super::auth::Tenant;
use super::upload::{Spooled, spool, spool_error};
use super::views::{JobPage, JobView};
use super::{ApiError, AppState};
use crate::jobs::{JobId, JobState, now_ms};
use crate::rig::landmarks::Landmarks;
use crate::store::{Inserted, JobRow, NewJob};
use crate::transfer::Options;

/// The file parts, in the order the engine takes them.
pub const FILE_PARTS: [&str; 4] = ["source", "source_landmarks", "target", "target_landmarks"];

/// Largest `options` or landmarks part parsed at submission, in bytes.
const MAX_JSON_PART: u64 = 64 << 20;

/// Seconds a client should wait before polling a new job.
const POLL_AFTER_SECS: u64 = 2;

/// One received part.
enum Part {
    /// The bytes, spooled to disk.
    File(Spooled),
    /// A reference to the tenant's asset.
    Asset { sha256: String, size: i64 },
}

impl Part {
    fn sha256(&self) -> &str {
        match self {
            Part::File(s) => &s.sha256,
            Part::Asset { sha256, .. } => sha256,
        }
    }
}

/// `POST /v1/jobs`.
pub async fn create(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    headers: HeaderMap,
    multipart: Result<Multipart, MultipartRejection>,
) -> Result<Response, ApiError> {
    let idempotency_key = idempotency_key(&headers)?;
    let mut multipart = multipart.map_err(|e| {
        ApiError::UnsupportedMediaType(format!(
            "send the job as multipart/form-data with parts source, source_landmarks, target, \
             target_landmarks and optionally options ({})",
            e.body_text()
        ))
    })?;
    let limits = state.upload;
    let mut budget = limits.max_request_bytes;
    let mut parts: Vec<(String, Part)> = Vec::new();
    let mut options_text: Option<String> = None;
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => {
                return Err(ApiError::bad_request(
                    "invalid_multipart",
                    format!("reading the multipart body: {e}"),
                ));
            }
        };
        let Some(name) = field.name().map(str::to_owned) else {
            return Err(ApiError::invalid("unknown_part", "a part has no name"));
        };
        let known = FILE_PARTS.contains(&name.as_str()) || name == "options";
        if !known {
            return Err(ApiError::invalid(
                "unknown_part",
                format!(
                    "part {name:?} is not one of source, source_landmarks, target, target_landmarks, options"
                ),
            ));
        }
        if parts.iter().any(|(n, _)| *n == name) || (name == "options" && options_text.is_some()) {
            return Err(ApiError::invalid("duplicate_part", format!("part {name} is given twice")));
        }
        let what = format!("part {name}");
        let spooled = spool(
            field_stream(field),
            &state.tmp_dir,
            limits.max_part_bytes,
            &mut budget,
            &state.metrics,
        )
        .await
        .map_err(|e| spool_error(e, &what, limits.max_part_bytes, limits.max_request_bytes))?;
        if name == "options" {
            options_text = Some(read_options(&spooled).await?);
            continue;
        }
        let part = resolve_part(&state, &tenant, &name, spooled).await?;
        parts.push((name, part));
    }
    for name in FILE_PARTS {
        if !parts.iter().any(|(n, _)| n == name) {
            return Err(ApiError::invalid("missing_part", format!("part {name} is missing")));
        }
    }
    check_parts(&parts).await?;

    let request_hash = request_hash(&parts, options_text.as_deref());
    if let Some(key) = &idempotency_key
        && let Some(existing) = existing_for_key(&state, &tenant, key, &request_hash).await?
    {
        return Ok(accepted(&existing, true));
    }
    let queued = state.store.count_queued().await?;
    if u64::try_from(queued).unwrap_or(0) >= state.queue.max_queued_jobs {
        return Err(ApiError::Unavailable {
            code: "queue_full",
            detail: format!("{queued} jobs are queued, the most this service holds; retry later"),
            retry_after_secs: 30,
        });
    }
    let mut inputs = Vec::with_capacity(parts.len());
    for (name, part) in &parts {
        let size = match part {
            Part::File(s) => {
                s.store(&state.blobs).await?;
                i64::try_from(s.size).unwrap_or(i64::MAX)
            }
            Part::Asset { size, .. } => *size,
        };
        inputs.push((name.clone(), part.sha256().to_owned(), size));
    }
    let job = NewJob {
        id: JobId::random().to_string(),
        tenant: tenant.clone(),
        inputs,
        options_json: options_text,
        idempotency_key,
        request_hash: request_hash.clone(),
        max_attempts: i64::from(state.queue.max_attempts),
    };
    let ensure = |sha256: String| -> BoxFuture<'_, anyhow::Result<()>> {
        let file = parts.iter().find_map(|(_, part)| match part {
            Part::File(s) if s.sha256 == sha256 => Some(s),
            _ => None,
        });
        let blobs = &state.blobs;
        Box::pin(async move {
            if let Some(file) = file {
                file.store(blobs).await?;
            }
            Ok(())
        })
    };
    let row = match state.store.insert_job(&job, now_ms(), &ensure).await? {
        Inserted::Created(row) => row,
        Inserted::Existing(row) => {
            if row.request_hash != request_hash {
                return Err(key_reused());
            }
            return Ok(accepted(&row, true));
        }
    };
    state.metrics.job_submitted();
    state.bus.wake();
    tracing::info!(job.id = %row.id, tenant = %tenant, "job submitted");
    Ok(accepted(&row, false))
}

fn field_stream(
    field: axum::extract::multipart::Field<'_>,
) -> impl futures::Stream<Item = Result<bytes::Bytes, axum::extract::multipart::MultipartError>>
+ Unpin
+ '_ {
    Box::pin(futures::stream::unfold(field, |mut field| async move {
        match field.chunk().await {
            Ok(Some(chunk)) => Some((Ok(chunk), field)),
            Ok(None) => None,
            Err(e) => Some((Err(e), field)),
        }
    }))
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(value) = headers.get("idempotency-key") else { return Ok(None) };
    let key = value.to_str().ok().map(str::trim).filter(|k| {
        !k.is_empty() && k.len() <= 255 && k.bytes().all(|b| b.is_ascii_graphic() || b == b' ')
    });
    key.map(|k| Some(k.to_owned())).ok_or_else(|| {
        ApiError::bad_request(
            "invalid_request",
            "header Idempotency-Key must be 1 to 255 printable ASCII characters",
        )
    })
}

fn key_reused() -> ApiError {
    ApiError::invalid(
        "idempotency_key_reused",
        "header Idempotency-Key was already used for a job with different parts; use a new key",
    )
}

async fn existing_for_key(
    state: &AppState,
    tenant: &str,
    key: &str,
    request_hash: &str,
) -> Result<Option<JobRow>, ApiError> {
    let found = state.store.job_by_idempotency_key(tenant, key).await?;
    match found {
        Some(row) if row.request_hash == request_hash => Ok(Some(row)),
        Some(_) => Err(key_reused()),
        None => Ok(None),
    }
}

/// 202 with the job, `Location` and `Retry-After`.
fn accepted(row: &JobRow, replayed: bool) -> Response {
    let view = JobView::of(row);
    let mut resp = (StatusCode::ACCEPTED, Json(&view)).into_response();
    let h = resp.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&view.links.this) {
        h.insert(header::LOCATION, v);
    }
    h.insert(header::RETRY_AFTER, HeaderValue::from(POLL_AFTER_SECS));
    if replayed {
        h.insert("idempotent-replayed", HeaderValue::from_static("true"));
    }
    resp
}

async fn read_options(spooled: &Spooled) -> Result<String, ApiError> {
    if spooled.size > MAX_JSON_PART {
        return Err(ApiError::PayloadTooLarge(format!(
            "part options is larger than {MAX_JSON_PART} bytes"
        )));
    }
    let bytes = spooled.read_all().await?;
    let text = String::from_utf8(bytes)
        .map_err(|_| ApiError::invalid("invalid_options", "part options is not UTF-8 JSON"))?;
    Options::from_json(text.as_bytes())
        .map_err(|e| ApiError::invalid("invalid_options", format!("part options: {e}")))?;
    Ok(text)
}

/// A part whose whole content is `asset:sha256:<hex>` names an asset; anything else is
/// the file itself.
async fn resolve_part(
    state: &AppState,
    tenant: &str,
    name: &str,
    spooled: Spooled,
) -> Result<Part, ApiError> {
    const PREFIX: &[u8] = b"asset:";
    if spooled.size > 200 || !spooled.head.starts_with(PREFIX) {
        return Ok(Part::File(spooled));
    }
    let text = String::from_utf8_lossy(&spooled.head).trim().to_owned();
    let id = text.trim_start_matches("asset:");
    let unknown = || {
        ApiError::invalid(
            "unknown_asset",
            format!("part {name} names asset {id:?}, which this tenant has not uploaded"),
        )
    };
    let hex = parse_asset_id(id).ok_or_else(unknown)?;
    let row = state.store.get_asset(tenant, hex).await?.ok_or_else(unknown)?;
    Ok(Part::Asset { sha256: row.sha256, size: row.size })
}

/// The cheap checks on file parts sent as bytes: landmark JSON parses, the source is a
/// glTF (GLB magic or JSON) whose GLB header length matches, the target is glTF or text.
async fn check_parts(parts: &[(String, Part)]) -> Result<(), ApiError> {
    for (name, part) in parts {
        let Part::File(s) = part else { continue };
        if s.size == 0 {
            return Err(invalid_for(name, format!("part {name} is empty")));
        }
        match name.as_str() {
            "source_landmarks" | "target_landmarks" => {
                if s.size > MAX_JSON_PART {
                    return Err(ApiError::PayloadTooLarge(format!(
                        "part {name} is larger than {MAX_JSON_PART} bytes"
                    )));
                }
                let bytes = s.read_all().await?;
                Landmarks::from_json(&bytes).map_err(|e| {
                    ApiError::invalid("invalid_landmarks", format!("part {name}: {e}"))
                })?;
            }
            "source" | "target" => check_mesh_header(name, s)?,
            _ => {}
        }
    }
    Ok(())
}

fn invalid_for(name: &str, detail: String) -> ApiError {
    let code = match name {
        "source" => "invalid_source",
        "target" => "invalid_target",
        _ => "invalid_landmarks",
    };
    ApiError::invalid(code, detail)
}

fn check_mesh_header(name: &str, s: &Spooled) -> Result<(), ApiError> {
    let head = &s.head;
    if head.starts_with(b"glTF") {
        if head.len() < 12 {
            return Err(invalid_for(name, format!("part {name} is a truncated GLB header")));
        }
        let declared = u64::from(u32::from_le_bytes([head[8], head[9], head[10], head[11]]));
        if declared != s.size {
            return Err(invalid_for(
                name,
                format!(
                    "part {name}: the GLB header declares {declared} bytes but the part holds {} \
                     (truncated or corrupted upload)",
                    s.size
                ),
            ));
        }
        return Ok(());
    }
    let first = head.iter().copied().find(|b| !b.is_ascii_whitespace());
    if first == Some(b'{') {
        return Ok(());
    }
    let looks_text = !head.contains(&0) && std::str::from_utf8(head).is_ok();
    if name == "target" && looks_text {
        return Ok(()); // maybe OBJ; the worker's reader decides
    }
    let expected = if name == "target" { "GLB, glTF JSON or OBJ" } else { "GLB or glTF JSON" };
    Err(invalid_for(name, format!("part {name} is not a {expected} file")))
}

fn request_hash(parts: &[(String, Part)], options: Option<&str>) -> String {
    let mut lines: Vec<String> =
        parts.iter().map(|(name, part)| format!("{name}={}", part.sha256())).collect();
    if let Some(o) = options {
        lines.push(format!("options={}", hex::encode(Sha256::digest(o.as_bytes()))));
    }
    lines.sort();
    hex::encode(Sha256::digest(lines.join("\n").as_bytes()))
}

/// Query of `GET /v1/jobs`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    pub state: Option<String>,
    pub limit: Option<i64>,
    pub cursor: Option<String>,
}

/// `GET /v1/jobs`: the caller's jobs, newest first.
pub async fn list(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    query: Result<Query<ListQuery>, QueryRejection>,
) -> Result<Json<JobPage>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request("invalid_request", e.body_text()))?;
    if let Some(s) = &q.state
        && JobState::parse(s).is_none()
    {
        return Err(ApiError::bad_request(
            "invalid_request",
            format!("query state={s:?} is not queued, running, succeeded, failed or canceled"),
        ));
    }
    let limit = q.limit.unwrap_or(20);
    if !(1..=100).contains(&limit) {
        return Err(ApiError::bad_request("invalid_request", "query limit must be 1 to 100"));
    }
    let after = q.cursor.as_deref().map(decode_cursor).transpose()?;
    let rows = state
        .store
        .list_jobs(
            &tenant,
            q.state.as_deref(),
            after.as_ref().map(|(c, i)| (*c, i.as_str())),
            limit + 1,
        )
        .await?;
    let more = rows.len() as i64 > limit;
    let rows = &rows[..rows.len().min(usize::try_from(limit).unwrap_or(0))];
    let next_cursor = more.then(|| rows.last().map(encode_cursor)).flatten();
    Ok(Json(JobPage { jobs: rows.iter().map(JobView::of).collect(), next_cursor }))
}

fn encode_cursor(row: &JobRow) -> String {
    base64::engine::general_purpose::URL_SAFE_NO_PAD
        .encode(format!("{}.{}", row.created_at, row.id))
}

fn decode_cursor(cursor: &str) -> Result<(i64, String), ApiError> {
    let bad =
        || ApiError::bad_request("invalid_request", "query cursor is not a cursor this API gave");
    let bytes =
        base64::engine::general_purpose::URL_SAFE_NO_PAD.decode(cursor).map_err(|_| bad())?;
    let text = String::from_utf8(bytes).map_err(|_| bad())?;
    let (created, id) = text.split_once('.').ok_or_else(bad)?;
    let created: i64 = created.parse().map_err(|_| bad())?;
    let id = JobId::parse(id).ok_or_else(bad)?;
    Ok((created, id.to_string()))
}

/// Loads the tenant's job, or 404.
pub async fn load(state: &AppState, tenant: &str, id: &str) -> Result<JobRow, ApiError> {
    let not_found = || ApiError::NotFound(format!("there is no job {id}"));
    let id = JobId::parse(id).ok_or_else(not_found)?;
    state.store.get_job(tenant, id.as_str()).await?.ok_or_else(not_found)
}

/// `GET /v1/jobs/{id}`.
pub async fn show(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let row = load(&state, &tenant, &id).await?;
    Ok(Json(JobView::of(&row)))
}

/// `DELETE /v1/jobs/{id}`: cancels a queued job (200) or a running one (202, it stops at
/// the next stage), or deletes a finished one and its outputs (204).
pub async fn delete(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let row = load(&state, &tenant, &id).await?;
    let now = now_ms();
    if !JobState::parse(&row.state).is_some_and(JobState::is_terminal)
        && let Some(after) = state.store.request_cancel(&tenant, &row.id, now).await?
    {
        {
            state.bus.cancel(&after.id);
            state.bus.changed(&after.id);
            let status =
                if after.state == "canceled" { StatusCode::OK } else { StatusCode::ACCEPTED };
            tracing::info!(job.id = %after.id, job.state = %after.state, "cancel requested");
            return Ok((status, Json(JobView::of(&after))).into_response());
        }
        // It finished meanwhile: fall through to deleting it.
    }
    let Some((deleted, inputs)) = state.store.delete_finished_job(&tenant, &row.id).await? else {
        return Err(ApiError::Conflict {
            code: "job_busy",
            detail: format!("job {} changed state while being deleted; retry", row.id),
        });
    };
    state.blobs.delete_prefix(&crate::blobs::BlobKey::results_prefix(&deleted.id)).await?;
    for input in inputs {
        let key = crate::blobs::BlobKey::content(&input.sha256);
        state.store.release_content(&input.sha256, || state.blobs.delete(&key)).await?;
    }
    state.bus.changed(&deleted.id);
    tracing::info!(job.id = %deleted.id, "job deleted");
    Ok(StatusCode::NO_CONTENT.into_response())
}
