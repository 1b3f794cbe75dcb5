//! [`ApiError`]: the one place errors become HTTP responses, as RFC 9457
//! `application/problem+json` bodies with a stable `type` (`urn:rigtransfer:problem:CODE`),
//! a `title`, the `status`, a `detail` written for the client, and the `code`.
//!
//! 4xx details name the part, field or header at fault. A 5xx body stays opaque; the full
//! error chain is logged once, here.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// A problem object (RFC 9457).
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Problem {
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    pub code: String,
}

impl Problem {
    /// A problem with code `code`; the type URI is derived from it.
    #[must_use]
    pub fn new(status: StatusCode, code: &str, detail: impl Into<String>) -> Self {
        Self {
            kind: format!("urn:rigtransfer:problem:{code}"),
            title: title_of(code).to_owned(),
            status: status.as_u16(),
            detail: detail.into(),
            code: code.to_owned(),
        }
    }
}

/// The title of each code: short, the same for every occurrence.
fn title_of(code: &str) -> &'static str {
    match code {
        "unauthorized" => "Missing or invalid credentials",
        "not_found" => "Not found",
        "method_not_allowed" => "Method not allowed",
        "invalid_request" => "Invalid request",
        "invalid_multipart" => "Malformed multipart body",
        "unsupported_media_type" => "Unsupported media type",
        "missing_part" => "A required part is missing",
        "unknown_part" => "Unknown part",
        "duplicate_part" => "Part given twice",
        "unknown_asset" => "Unknown asset",
        "invalid_source" => "Invalid source rig",
        "invalid_target" => "Invalid target mesh",
        "invalid_landmarks" => "Invalid landmarks",
        "invalid_options" => "Invalid options",
        "transfer_failed" => "The transfer failed",
        "io_error" => "Storage or database error",
        "worker_lost" => "The worker stopped responding",
        "idempotency_key_reused" => "Idempotency key reused with different parts",
        "payload_too_large" => "Payload too large",
        "job_not_finished" => "The job has not succeeded",
        "job_busy" => "The job cannot be changed now",
        "precondition_failed" => "Precondition failed",
        "range_not_satisfiable" => "Range not satisfiable",
        "queue_full" => "The queue is full",
        "not_ready" => "The service is not ready",
        "internal" => "Internal error",
        _ => "Error",
    }
}

/// Every error a handler can answer.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 401: no bearer token, or one no tenant has.
    #[error("{0}")]
    Unauthorized(String),
    /// 404: no such thing for this tenant (another tenant's ids answer this too).
    #[error("{0}")]
    NotFound(String),
    /// 405.
    #[error("method not allowed")]
    MethodNotAllowed,
    /// 400: malformed request (query, header, multipart framing).
    #[error("{detail}")]
    BadRequest { code: &'static str, detail: String },
    /// 415.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// 422: well-formed but unusable content (bad part, bad rig, reused key).
    #[error("{detail}")]
    Invalid { code: &'static str, detail: String },
    /// 409: the job is not in a state that allows this.
    #[error("{detail}")]
    Conflict { code: &'static str, detail: String },
    /// 413.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// 412.
    #[error("the resource's ETag does not match If-Match")]
    PreconditionFailed,
    /// 416, with the resource's size for `Content-Range: bytes */SIZE`.
    #[error("range not satisfiable")]
    RangeNotSatisfiable { size: u64 },
    /// 503 with `Retry-After`.
    #[error("{detail}")]
    Unavailable { code: &'static str, detail: String, retry_after_secs: u64 },
    /// 500: opaque to the client, logged with its chain.
    #[error("internal error: {0:#}")]
    Internal(#[from] anyhow::Error),
}

impl ApiError {
    /// A 422 naming the code and what is wrong.
    pub fn invalid(code: &'static str, detail: impl Into<String>) -> Self {
        Self::Invalid { code, detail: detail.into() }
    }

    /// A 400 naming the code and what is wrong.
    pub fn bad_request(code: &'static str, detail: impl Into<String>) -> Self {
        Self::BadRequest { code, detail: detail.into() }
    }

    /// The status and problem body.
    #[must_use]
    pub fn problem(&self) -> Problem {
        let (status, code) = match self {
            Self::Unauthorized(_) => (StatusCode::UNAUTHORIZED, "unauthorized"),
            Self::NotFound(_) => (StatusCode::NOT_FOUND, "not_found"),
            Self::MethodNotAllowed => (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed"),
            Self::BadRequest { code, .. } => (StatusCode::BAD_REQUEST, *code),
            Self::UnsupportedMediaType(_) => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type")
            }
            Self::Invalid { code, .. } => (StatusCode::UNPROCESSABLE_ENTITY, *code),
            Self::Conflict { code, .. } => (StatusCode::CONFLICT, *code),
            Self::PayloadTooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"),
            Self::PreconditionFailed => (StatusCode::PRECONDITION_FAILED, "precondition_failed"),
            Self::RangeNotSatisfiable { .. } => {
                (StatusCode::RANGE_NOT_SATISFIABLE, "range_not_satisfiable")
            }
            Self::Unavailable { code, .. } => (StatusCode::SERVICE_UNAVAILABLE, *code),
            Self::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        };
        let detail = match self {
            Self::Internal(_) => "the server failed; the error is logged".to_owned(),
            Self::RangeNotSatisfiable { size } => {
                format!("the Range header asks for bytes outside 0..{size}")
            }
            other => other.to_string(),
        };
        Problem::new(status, code, detail)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let Self::Internal(e) = &self {
            tracing::error!(error = %format!("{e:#}"), "request failed");
        }
        let problem = self.problem();
        let status =
            StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let mut resp = problem_response(status, &problem);
        let headers = resp.headers_mut();
        match &self {
            Self::Unauthorized(_) => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            Self::Unavailable { retry_after_secs, .. } => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(*retry_after_secs));
            }
            Self::RangeNotSatisfiable { size } => {
                if let Ok(v) = HeaderValue::from_str(&format!("bytes */{size}")) {
                    headers.insert(header::CONTENT_RANGE, v);
                }
            }
            _ => {}
        }
        resp
    }
}

/// A problem+json response.
#[must_use]
pub fn problem_response(status: StatusCode, problem: &Problem) -> Response {
    let body = serde_json::to_vec(problem).unwrap_or_default();
    (status, [(header::CONTENT_TYPE, HeaderValue::from_static("application/problem+json"))], body)
        .into_response()
}
