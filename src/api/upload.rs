//! Streaming uploads to disk: each part (or asset body) is written chunk by chunk to a
//! temporary file under `DATA_DIR/tmp` while its SHA-256 is computed, with per-part and
//! per-request size limits checked as bytes arrive, so memory stays flat whatever the size.
//!
//! Client file names are never used: temporary files get random names, and stored blobs
//! are named by their hash. A temporary file is deleted when its [`Spooled`] is dropped, so
//! an upload cut off half way leaves nothing behind.

use std::path::Path;

use anyhow::Context as _;
use bytes::Bytes;
use futures::{Stream, StreamExt as _};
use sha2::{Digest as _, Sha256};
use tokio::io::AsyncWriteExt as _;

use super::ApiError;
use crate::blobs::{BlobKey, BlobStore};
use crate::telemetry::Metrics;

/// Bytes kept from the start of each upload, for cheap format checks.
const HEAD_BYTES: usize = 512;

/// An upload on disk, hashed.
#[derive(Debug)]
pub struct Spooled {
    pub sha256: String,
    pub size: u64,
    /// The first bytes (up to 512).
    pub head: Vec<u8>,
    path: tempfile::TempPath,
}

impl Spooled {
    /// Where the bytes are.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads the whole file (small parts only: options, landmarks, asset references).
    ///
    /// # Errors
    /// The file cannot be read.
    pub async fn read_all(&self) -> anyhow::Result<Vec<u8>> {
        tokio::fs::read(&*self.path).await.context("reading a spooled upload")
    }

    /// Stores the bytes in the blob store under their content key, unless already there.
    ///
    /// # Errors
    /// The store fails.
    pub async fn store(&self, blobs: &BlobStore) -> anyhow::Result<BlobKey> {
        let key = BlobKey::content(&self.sha256);
        if !blobs.exists(&key).await? {
            blobs.put_file(&key, &self.path).await?;
        }
        Ok(key)
    }
}

/// What a stream of chunks can fail with.
pub enum SpoolError<E> {
    /// The part alone is over `max_part_bytes`.
    PartTooLarge,
    /// The request as a whole is over its budget.
    RequestTooLarge,
    /// The client's stream broke (cut off, malformed framing).
    Stream(E),
    /// The local disk failed.
    Io(anyhow::Error),
}

/// Writes `chunks` to a new temporary file in `tmp_dir`, hashing as it goes.
///
/// `budget` is what is left of the request's allowance; it is reduced by the part's size.
///
/// # Errors
/// [`SpoolError`]; the temporary file is removed in every case.
pub async fn spool<S, E>(
    mut chunks: S,
    tmp_dir: &Path,
    max_part_bytes: u64,
    budget: &mut u64,
    metrics: &Metrics,
) -> Result<Spooled, SpoolError<E>>
where
    S: Stream<Item = Result<Bytes, E>> + Unpin,
{
    let (file, path) = tempfile::Builder::new()
        .prefix("upload-")
        .tempfile_in(tmp_dir)
        .context("creating a temporary upload file")
        .map_err(SpoolError::Io)?
        .into_parts();
    let mut file = tokio::fs::File::from_std(file);
    let mut hasher = Sha256::new();
    let mut size = 0u64;
    let mut head = Vec::new();
    while let Some(chunk) = chunks.next().await {
        let chunk = chunk.map_err(SpoolError::Stream)?;
        let n = chunk.len() as u64;
        metrics.add_upload_bytes(n);
        size += n;
        if size > max_part_bytes {
            return Err(SpoolError::PartTooLarge);
        }
        if n > *budget {
            return Err(SpoolError::RequestTooLarge);
        }
        *budget -= n;
        if head.len() < HEAD_BYTES {
            let take = (HEAD_BYTES - head.len()).min(chunk.len());
            head.extend_from_slice(&chunk[..take]);
        }
        hasher.update(&chunk);
        file.write_all(&chunk)
            .await
            .context("writing a temporary upload file")
            .map_err(SpoolError::Io)?;
    }
    file.flush().await.context("writing a temporary upload file").map_err(SpoolError::Io)?;
    Ok(Spooled { sha256: hex::encode(hasher.finalize()), size, head, path })
}

/// Maps a spooling failure to the API error, naming `what` (a part, or "the asset").
pub fn spool_error<E: std::fmt::Display>(
    err: SpoolError<E>,
    what: &str,
    max_part_bytes: u64,
    max_request_bytes: u64,
) -> ApiError {
    match err {
        SpoolError::PartTooLarge => ApiError::PayloadTooLarge(format!(
            "{what} is larger than the limit of {max_part_bytes} bytes per part"
        )),
        SpoolError::RequestTooLarge => ApiError::PayloadTooLarge(format!(
            "the request is larger than the limit of {max_request_bytes} bytes (at {what})"
        )),
        SpoolError::Stream(e) => {
            ApiError::bad_request("invalid_multipart", format!("reading {what}: {e}"))
        }
        SpoolError::Io(e) => ApiError::Internal(e),
    }
}

/// Removes leftover temporary uploads (from a process that was killed mid-upload) at least
/// `min_age` old.
///
/// # Errors
/// The folder cannot be created or listed.
pub fn clean_tmp_dir(tmp_dir: &Path, min_age: std::time::Duration) -> anyhow::Result<usize> {
    std::fs::create_dir_all(tmp_dir)
        .with_context(|| format!("creating the upload folder {}", tmp_dir.display()))?;
    let mut n = 0;
    for entry in std::fs::read_dir(tmp_dir)
        .with_context(|| format!("listing the upload folder {}", tmp_dir.display()))?
    {
        let entry = entry.with_context(|| format!("listing {}", tmp_dir.display()))?;
        let old_enough = entry
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age >= min_age);
        if entry.file_name().to_string_lossy().starts_with("upload-")
            && old_enough
            && std::fs::remove_file(entry.path()).is_ok()
        {
            n += 1;
        }
    }
    Ok(n)
}
