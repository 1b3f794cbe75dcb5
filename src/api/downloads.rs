//! `GET /v1/jobs/{id}/result` (the rigged GLB) and `GET /v1/jobs/{id}/report` (JSON).
//!
//! Outputs never change once a job has succeeded, so each answer carries a strong `ETag`
//! (the SHA-256 of the bytes), `Cache-Control: private, max-age=31536000, immutable`, and
//! `Accept-Ranges: bytes`. Supported: `If-None-Match` (304), `If-Match` (412), one
//! `Range: bytes=…` range (206, or 416 when outside the file) and `If-Range` with the
//! ETag, so render nodes can resume a broken download. A multi-range request is answered
//! with the whole file (200), which RFC 9110 allows.

use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::auth::Tenant;
use super::jobs::load;
use super::{ApiError, AppState};
use crate::blobs::BlobKey;
use crate::store::JobRow;

const CACHE_CONTROL: &str = "private, max-age=31536000, immutable";

/// `GET /v1/jobs/{id}/result`.
pub async fn result(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let row = load(&state, &tenant, &id).await?;
    let out = output(&row, Which::Result)?;
    serve(&state, &headers, out).await
}

/// `GET /v1/jobs/{id}/report`.
pub async fn report(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let row = load(&state, &tenant, &id).await?;
    let out = output(&row, Which::Report)?;
    serve(&state, &headers, out).await
}

#[derive(Clone, Copy)]
enum Which {
    Result,
    Report,
}

struct Output {
    key: BlobKey,
    size: u64,
    etag: String,
    content_type: &'static str,
    file_name: String,
}

fn output(row: &JobRow, which: Which) -> Result<Output, ApiError> {
    let (key, size, sha) = match which {
        Which::Result => (&row.result_key, row.result_size, &row.result_sha256),
        Which::Report => (&row.report_key, row.report_size, &row.report_sha256),
    };
    match (row.state.as_str(), key, size, sha) {
        ("succeeded", Some(key), Some(size), Some(sha)) => Ok(match which {
            Which::Result => Output {
                key: BlobKey::from_stored(key.clone()),
                size: u64::try_from(size).unwrap_or(0),
                etag: format!("\"{sha}\""),
                content_type: "model/gltf-binary",
                file_name: format!("{}.glb", row.id),
            },
            Which::Report => Output {
                key: BlobKey::from_stored(key.clone()),
                size: u64::try_from(size).unwrap_or(0),
                etag: format!("\"{sha}\""),
                content_type: "application/json",
                file_name: format!("{}-report.json", row.id),
            },
        }),
        (state, ..) => Err(ApiError::Conflict {
            code: "job_not_finished",
            detail: format!("job {} is {state}; outputs exist once it has succeeded", row.id),
        }),
    }
}

/// Whether an `If-None-Match` / `If-Match` list matches `etag` (`*` matches anything).
fn etag_matches(list: &str, etag: &str) -> bool {
    list.split(',').map(str::trim).any(|t| t == "*" || t.trim_start_matches("W/") == etag)
}

/// Parses one `bytes=` range against `size`. `Ok(None)`: serve everything (absent,
/// unparsable or multi-range, which a server may ignore); `Err`: unsatisfiable.
fn parse_range(value: &str, size: u64) -> Result<Option<std::ops::Range<u64>>, ApiError> {
    let Some(spec) = value.trim().strip_prefix("bytes=") else { return Ok(None) };
    if spec.contains(',') {
        return Ok(None);
    }
    let Some((start, end)) = spec.trim().split_once('-') else { return Ok(None) };
    let unsatisfiable = ApiError::RangeNotSatisfiable { size };
    let range = match (start.trim(), end.trim()) {
        ("", "") => return Ok(None),
        ("", suffix) => {
            let Ok(n) = suffix.parse::<u64>() else { return Ok(None) };
            if n == 0 || size == 0 {
                return Err(unsatisfiable);
            }
            size.saturating_sub(n)..size
        }
        (start, end) => {
            let Ok(a) = start.parse::<u64>() else { return Ok(None) };
            let b = if end.is_empty() {
                size.saturating_sub(1)
            } else {
                let Ok(b) = end.parse::<u64>() else { return Ok(None) };
                if b < a {
                    return Ok(None);
                }
                b.min(size.saturating_sub(1))
            };
            if a >= size {
                return Err(unsatisfiable);
            }
            a..b + 1
        }
    };
    Ok(Some(range))
}

async fn serve(state: &AppState, headers: &HeaderMap, out: Output) -> Result<Response, ApiError> {
    let header_str = |name: header::HeaderName| headers.get(name).and_then(|v| v.to_str().ok());
    if let Some(list) = header_str(header::IF_MATCH)
        && !etag_matches(list, &out.etag)
    {
        return Err(ApiError::PreconditionFailed);
    }
    let common = |mut resp: Response| {
        let h = resp.headers_mut();
        if let Ok(v) = HeaderValue::from_str(&out.etag) {
            h.insert(header::ETAG, v);
        }
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static(CACHE_CONTROL));
        h.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
        resp
    };
    if let Some(list) = header_str(header::IF_NONE_MATCH)
        && etag_matches(list, &out.etag)
    {
        return Ok(common(StatusCode::NOT_MODIFIED.into_response()));
    }
    let if_range_ok = header_str(header::IF_RANGE).is_none_or(|v| v.trim() == out.etag);
    let range = match header_str(header::RANGE) {
        Some(v) if if_range_ok => parse_range(v, out.size)?,
        _ => None,
    };
    let stream = state.blobs.get_stream(&out.key, range.clone()).await?;
    let (status, length) = match &range {
        Some(r) => (StatusCode::PARTIAL_CONTENT, r.end - r.start),
        None => (StatusCode::OK, out.size),
    };
    let mut resp = common((status, Body::from_stream(stream)).into_response());
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(out.content_type));
    h.insert(header::CONTENT_LENGTH, HeaderValue::from(length));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{}\"", out.file_name)) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(r) = range
        && let Ok(v) =
            HeaderValue::from_str(&format!("bytes {}-{}/{}", r.start, r.end - 1, out.size))
    {
        h.insert(header::CONTENT_RANGE, v);
    }
    Ok(resp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_follow_rfc_9110() {
        let r = |v: &str| parse_range(v, 100).map_err(|e| e.to_string());
        assert_eq!(r("bytes=0-9").ok(), Some(Some(0..10)));
        assert_eq!(r("bytes=90-").ok(), Some(Some(90..100)));
        assert_eq!(r("bytes=-5").ok(), Some(Some(95..100)));
        assert_eq!(r("bytes=95-200").ok(), Some(Some(95..100)));
        assert_eq!(r("bytes=-500").ok(), Some(Some(0..100)));
        assert_eq!(r("bytes=0-1,5-6").ok(), Some(None));
        assert_eq!(r("items=0-1").ok(), Some(None));
        assert_eq!(r("bytes=9-3").ok(), Some(None));
        assert!(r("bytes=100-").is_err());
        assert!(r("bytes=-0").is_err());
    }

    #[test]
    fn etags_match_lists_and_stars() {
        assert!(etag_matches("\"a\", \"b\"", "\"b\""));
        assert!(etag_matches("*", "\"b\""));
        assert!(etag_matches("W/\"b\"", "\"b\""));
        assert!(!etag_matches("\"a\"", "\"b\""));
    }
}
