//! The JSON bodies the API answers: serde types built from store rows at the edge.

use std::time::{Duration, UNIX_EPOCH};

use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

use super::Problem;
use crate::store::{AssetRow, JobRow};

/// RFC 3339 UTC time with milliseconds, from epoch milliseconds.
#[must_use]
pub fn rfc3339(ms: i64) -> String {
    let t = UNIX_EPOCH + Duration::from_millis(u64::try_from(ms).unwrap_or(0));
    humantime::format_rfc3339_millis(t).to_string()
}

/// An uploaded asset.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AssetView {
    /// `sha256:<hex>`; name it in a job part as `asset:<id>`.
    pub id: String,
    pub sha256: String,
    pub size: i64,
    pub created_at: String,
}

impl AssetView {
    /// The view of a row.
    #[must_use]
    pub fn of(row: &AssetRow) -> Self {
        Self {
            id: format!("sha256:{}", row.sha256),
            sha256: row.sha256.clone(),
            size: row.size,
            created_at: rfc3339(row.created_at),
        }
    }
}

/// Where a job is.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ProgressView {
    /// The stage running (`claimed`, `reading`, `landmarks`, `tps`, `refine`, `stk`,
    /// `correspondence`, `layers`, `attributes`, `shapes`, `skeleton`, `animation`,
    /// `writing`, `storing`, `done`), or null before the job starts.
    pub stage: Option<String>,
    /// Fraction of the job done, 0 to 1.
    pub fraction: f64,
}

/// An output file of a job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct OutputView {
    pub href: String,
    pub size: i64,
    pub sha256: String,
}

/// Links of a job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LinksView {
    #[serde(rename = "self")]
    pub this: String,
    pub events: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub result: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
}

/// A job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JobView {
    pub id: String,
    pub state: String,
    pub progress: ProgressView,
    pub attempts: i64,
    pub max_attempts: i64,
    pub cancel_requested: bool,
    pub created_at: String,
    pub updated_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    /// Why the job failed (or, while it is queued for a retry, why the last attempt did).
    pub error: Option<Problem>,
    pub result: Option<OutputView>,
    pub report: Option<OutputView>,
    pub links: LinksView,
}

impl JobView {
    /// The view of a row.
    #[must_use]
    pub fn of(row: &JobRow) -> Self {
        let base = format!("/v1/jobs/{}", row.id);
        let done = row.state == "succeeded";
        let output =
            |key: &Option<String>, size: Option<i64>, sha: &Option<String>, name: &str| match (
                done, key, size, sha,
            ) {
                (true, Some(_), Some(size), Some(sha)) => {
                    Some(OutputView { href: format!("{base}/{name}"), size, sha256: sha.clone() })
                }
                _ => None,
            };
        let error = row.error_code.as_ref().map(|code| {
            let status = match code.as_str() {
                "internal" | "io_error" | "worker_lost" => StatusCode::INTERNAL_SERVER_ERROR,
                _ => StatusCode::UNPROCESSABLE_ENTITY,
            };
            Problem::new(status, code, row.error_detail.clone().unwrap_or_default())
        });
        Self {
            id: row.id.clone(),
            state: row.state.clone(),
            progress: ProgressView { stage: row.stage.clone(), fraction: row.progress },
            attempts: row.attempts,
            max_attempts: row.max_attempts,
            cancel_requested: row.cancel_requested != 0,
            created_at: rfc3339(row.created_at),
            updated_at: rfc3339(row.updated_at),
            started_at: row.started_at.map(rfc3339),
            finished_at: row.finished_at.map(rfc3339),
            error,
            result: output(&row.result_key, row.result_size, &row.result_sha256, "result"),
            report: output(&row.report_key, row.report_size, &row.report_sha256, "report"),
            links: LinksView {
                this: base.clone(),
                events: format!("{base}/events"),
                result: done.then(|| format!("{base}/result")),
                report: done.then(|| format!("{base}/report")),
            },
        }
    }
}

/// A page of jobs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobPage {
    pub jobs: Vec<JobView>,
    /// Pass as `cursor` to get the next page; null on the last page.
    pub next_cursor: Option<String>,
}
