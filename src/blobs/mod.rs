//! Blob storage over `object_store`: a local folder by default, an S3-compatible bucket for
//! scale-out, memory in tests.
//!
//! Inputs are content-addressed ([`BlobKey::content`], SHA-256 of the bytes), so the same
//! file uploaded twice, or one source rig used by many jobs, is stored once. Outputs live
//! under attempt-scoped keys ([`BlobKey::result`]): a stale worker whose lease was taken
//! over writes beside, never over, the newer attempt's result, and the database records
//! which attempt's keys are the job's.

use std::path::Path;
use std::sync::Arc;

use anyhow::Context as _;
use bytes::Bytes;
use futures::stream::BoxStream;
use futures::{StreamExt as _, TryStreamExt as _};
use object_store::path::Path as ObjectPath;
use object_store::{GetOptions, GetRange, ObjectStore, ObjectStoreExt as _, PutPayload};
use sha2::{Digest as _, Sha256};
use tokio::io::AsyncReadExt as _;

use crate::config::Storage;

/// A blob's key in the store.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct BlobKey(String);

impl BlobKey {
    /// The key of content with SHA-256 `sha256_hex`: `sha256/ab/abcdef…`.
    #[must_use]
    pub fn content(sha256_hex: &str) -> Self {
        let fan = sha256_hex.get(..2).unwrap_or("00");
        Self(format!("sha256/{fan}/{sha256_hex}"))
    }

    /// The key of output `name` of one attempt of a job: `results/JOB/ATTEMPT/NAME`.
    #[must_use]
    pub fn result(job_id: &str, attempt: i64, name: &str) -> Self {
        Self(format!("results/{job_id}/{attempt}/{name}"))
    }

    /// The key of every output of a job: `results/JOB/`.
    #[must_use]
    pub fn results_prefix(job_id: &str) -> Self {
        Self(format!("results/{job_id}"))
    }

    /// Wraps a key read back from the database.
    #[must_use]
    pub fn from_stored(key: String) -> Self {
        Self(key)
    }

    /// The key as text.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }

    fn path(&self) -> ObjectPath {
        ObjectPath::from(self.0.as_str())
    }
}

impl std::fmt::Display for BlobKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A byte range of a blob, end exclusive.
pub type ByteRange = std::ops::Range<u64>;

/// The blob store shared by the API and the workers.
#[derive(Debug, Clone)]
pub struct BlobStore {
    inner: Arc<dyn ObjectStore>,
    description: String,
}

/// Chunk size of streamed uploads into the store.
const CHUNK_BYTES: usize = 8 << 20;

/// What a [`ChunkWriter`] sends to [`BlobStore::put_chunks`].
#[derive(Debug)]
pub enum BlobChunk {
    /// The next bytes of the blob.
    Data(Bytes),
    /// The blob is complete: store it.
    End,
}

/// The synchronous end of a streamed upload, for code on the CPU pool: bytes written to
/// it go to [`BlobStore::put_chunks`] in chunks of 8 MiB (at most `depth` chunks waiting,
/// so a slow store slows the writer rather than filling memory), hashed as they pass.
/// [`ChunkWriter::finish`] completes the blob; dropping the writer without it abandons
/// the upload. It blocks, so it must not be used on an async runtime's thread.
#[derive(Debug)]
pub struct ChunkWriter {
    tx: tokio::sync::mpsc::Sender<BlobChunk>,
    buf: Vec<u8>,
    hasher: Sha256,
    size: u64,
}

impl ChunkWriter {
    /// A writer and the receiver to hand to [`BlobStore::put_chunks`].
    #[must_use]
    pub fn channel(depth: usize) -> (Self, tokio::sync::mpsc::Receiver<BlobChunk>) {
        let (tx, rx) = tokio::sync::mpsc::channel(depth.max(1));
        (Self { tx, buf: Vec::with_capacity(CHUNK_BYTES), hasher: Sha256::new(), size: 0 }, rx)
    }

    /// Sends what is left and the end mark; answers the blob's SHA-256 (hex) and size.
    ///
    /// # Errors
    /// The upload stopped (the store refused it; its error is the upload task's).
    pub fn finish(mut self) -> std::io::Result<(String, u64)> {
        self.send_buffered()?;
        self.send(BlobChunk::End)?;
        let sha256 = hex::encode(std::mem::take(&mut self.hasher).finalize());
        Ok((sha256, self.size))
    }

    fn send_buffered(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let full = std::mem::replace(&mut self.buf, Vec::with_capacity(CHUNK_BYTES));
        self.send(BlobChunk::Data(Bytes::from(full)))
    }

    fn send(&self, chunk: BlobChunk) -> std::io::Result<()> {
        self.tx
            .blocking_send(chunk)
            .map_err(|_| std::io::Error::other("the upload to blob storage stopped"))
    }
}

impl std::io::Write for ChunkWriter {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        let n = bytes.len().min(CHUNK_BYTES - self.buf.len());
        self.buf.extend_from_slice(&bytes[..n]);
        self.hasher.update(&bytes[..n]);
        self.size += n as u64;
        if self.buf.len() == CHUNK_BYTES {
            self.send_buffered()?;
        }
        Ok(n)
    }

    /// Sends nothing: chunks go whole, and [`ChunkWriter::finish`] sends the last one.
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl BlobStore {
    /// Opens the configured store, creating a local folder when needed.
    ///
    /// # Errors
    /// The folder cannot be created, or S3 storage was asked of a build without it.
    pub fn open(storage: &Storage) -> anyhow::Result<Self> {
        match storage {
            Storage::Local(dir) => Self::local(dir),
            Storage::Memory => Ok(Self::memory()),
            Storage::S3 { bucket, prefix } => Self::s3(bucket, prefix),
        }
    }

    /// A store in a local folder.
    ///
    /// # Errors
    /// The folder cannot be created.
    pub fn local(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the blob folder {}", dir.display()))?;
        let fs = object_store::local::LocalFileSystem::new_with_prefix(dir)
            .with_context(|| format!("opening the blob folder {}", dir.display()))?
            .with_automatic_cleanup(true);
        Ok(Self { inner: Arc::new(fs), description: format!("local folder {}", dir.display()) })
    }

    /// A store in memory (tests).
    #[must_use]
    pub fn memory() -> Self {
        Self {
            inner: Arc::new(object_store::memory::InMemory::new()),
            description: "memory".into(),
        }
    }

    /// A store in an S3-compatible bucket, under `prefix`. Credentials, region and
    /// endpoint come from the standard variables, read once here at startup:
    /// `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_ENDPOINT_URL` (for
    /// MinIO, moto, …) and `AWS_ALLOW_HTTP=true` for a plain-HTTP endpoint.
    fn s3(bucket: &str, prefix: &str) -> anyhow::Result<Self> {
        let s3 = object_store::aws::AmazonS3Builder::from_env()
            .with_bucket_name(bucket)
            .build()
            .with_context(|| format!("configuring storage s3://{bucket}/{prefix}"))?;
        let description = format!("s3://{bucket}/{prefix}");
        let inner: Arc<dyn ObjectStore> = if prefix.is_empty() {
            Arc::new(s3)
        } else {
            Arc::new(object_store::prefix::PrefixStore::new(s3, prefix))
        };
        Ok(Self { inner, description })
    }

    /// What the store is, for logs.
    #[must_use]
    pub fn description(&self) -> &str {
        &self.description
    }

    /// Whether a blob exists.
    ///
    /// # Errors
    /// The store cannot be reached.
    pub async fn exists(&self, key: &BlobKey) -> anyhow::Result<bool> {
        match self.inner.head(&key.path()).await {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(e).with_context(|| format!("looking up blob {key}")),
        }
    }

    /// Stores small bytes under `key`.
    ///
    /// # Errors
    /// The store refuses the write.
    pub async fn put_bytes(&self, key: &BlobKey, bytes: Bytes) -> anyhow::Result<()> {
        self.inner
            .put(&key.path(), PutPayload::from_bytes(bytes))
            .await
            .with_context(|| format!("storing blob {key}"))?;
        Ok(())
    }

    /// Streams a local file into the store under `key` in chunks, with flat memory.
    ///
    /// # Errors
    /// The file cannot be read or the store refuses the write.
    pub async fn put_file(&self, key: &BlobKey, file: &Path) -> anyhow::Result<()> {
        let mut f = tokio::fs::File::open(file)
            .await
            .with_context(|| format!("opening upload {} for blob {key}", file.display()))?;
        let len = f.metadata().await.with_context(|| format!("reading {}", file.display()))?.len();
        if len <= CHUNK_BYTES as u64 {
            let mut buf = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
            f.read_to_end(&mut buf).await.with_context(|| format!("reading {}", file.display()))?;
            return self.put_bytes(key, Bytes::from(buf)).await;
        }
        let mut writer = self.start_multipart(key).await?;
        let mut buf = vec![0u8; CHUNK_BYTES];
        loop {
            let n =
                f.read(&mut buf).await.with_context(|| format!("reading {}", file.display()))?;
            if n == 0 {
                break;
            }
            writer.wait_for_capacity(2).await.with_context(|| format!("uploading blob {key}"))?;
            writer.write(&buf[..n]);
        }
        writer.finish().await.with_context(|| format!("finishing the upload of blob {key}"))?;
        Ok(())
    }

    /// A multipart upload to `key` in parts of `CHUNK_BYTES`.
    async fn start_multipart(&self, key: &BlobKey) -> anyhow::Result<object_store::WriteMultipart> {
        let upload = self
            .inner
            .put_multipart(&key.path())
            .await
            .with_context(|| format!("starting the upload of blob {key}"))?;
        Ok(object_store::WriteMultipart::new_with_chunk_size(upload, CHUNK_BYTES))
    }

    /// Stores under `key` what a [`ChunkWriter`] sends, as it arrives: one request when
    /// it all fits one chunk, else a multipart upload of 8 MiB parts, so a result of any
    /// size passes through with a few chunks in memory. Answers true when the writer
    /// finished; false when it was dropped first (its job failed), in which case the
    /// upload is aborted and nothing is stored.
    ///
    /// # Errors
    /// The store refuses the write.
    pub async fn put_chunks(
        &self,
        key: &BlobKey,
        mut chunks: tokio::sync::mpsc::Receiver<BlobChunk>,
    ) -> anyhow::Result<bool> {
        let first = match chunks.recv().await {
            None => return Ok(false),
            Some(BlobChunk::End) => return self.put_bytes(key, Bytes::new()).await.map(|()| true),
            Some(BlobChunk::Data(bytes)) => bytes,
        };
        let second = match chunks.recv().await {
            None => return Ok(false),
            Some(BlobChunk::End) => return self.put_bytes(key, first).await.map(|()| true),
            Some(BlobChunk::Data(bytes)) => bytes,
        };
        let mut writer = self.start_multipart(key).await?;
        writer.put(first);
        writer.put(second);
        loop {
            writer.wait_for_capacity(2).await.with_context(|| format!("uploading blob {key}"))?;
            match chunks.recv().await {
                Some(BlobChunk::Data(bytes)) => writer.put(bytes),
                Some(BlobChunk::End) => {
                    writer
                        .finish()
                        .await
                        .with_context(|| format!("finishing the upload of blob {key}"))?;
                    return Ok(true);
                }
                None => {
                    writer
                        .abort()
                        .await
                        .with_context(|| format!("aborting the upload of blob {key}"))?;
                    return Ok(false);
                }
            }
        }
    }

    /// Reads a whole blob.
    ///
    /// # Errors
    /// The blob is missing or the store cannot be read.
    pub async fn get_bytes(&self, key: &BlobKey) -> anyhow::Result<Bytes> {
        let got =
            self.inner.get(&key.path()).await.with_context(|| format!("loading blob {key}"))?;
        got.bytes().await.with_context(|| format!("reading blob {key}"))
    }

    /// Streams a blob, or a range of it.
    ///
    /// # Errors
    /// The blob is missing or the store cannot be read.
    pub async fn get_stream(
        &self,
        key: &BlobKey,
        range: Option<ByteRange>,
    ) -> anyhow::Result<BoxStream<'static, std::io::Result<Bytes>>> {
        let opts = GetOptions { range: range.map(GetRange::Bounded), ..GetOptions::default() };
        let got = self
            .inner
            .get_opts(&key.path(), opts)
            .await
            .with_context(|| format!("loading blob {key}"))?;
        Ok(got.into_stream().map_err(std::io::Error::other).boxed())
    }

    /// Deletes a blob; a missing one is not an error.
    ///
    /// # Errors
    /// The store refuses the delete.
    pub async fn delete(&self, key: &BlobKey) -> anyhow::Result<()> {
        match self.inner.delete(&key.path()).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(e).with_context(|| format!("deleting blob {key}")),
        }
    }

    /// Deletes every blob under `prefix`.
    ///
    /// # Errors
    /// The store cannot be listed or refuses a delete.
    pub async fn delete_prefix(&self, prefix: &BlobKey) -> anyhow::Result<()> {
        let path = prefix.path();
        let metas: Vec<_> = self
            .inner
            .list(Some(&path))
            .try_collect()
            .await
            .with_context(|| format!("listing blobs under {prefix}"))?;
        for meta in metas {
            self.delete(&BlobKey(meta.location.to_string())).await?;
        }
        Ok(())
    }

    /// Checks that the store answers (for `/readyz`).
    ///
    /// # Errors
    /// The store cannot be reached.
    pub async fn ping(&self) -> anyhow::Result<()> {
        self.exists(&BlobKey("health/probe".into())).await.map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn files_stream_in_and_ranges_come_out() {
        let dir = tempfile::tempdir().expect("temp dir");
        let store = BlobStore::local(&dir.path().join("blobs")).expect("store");
        let file = dir.path().join("upload");
        let data: Vec<u8> = (0..(CHUNK_BYTES * 2 + 17)).map(|i| (i % 251) as u8).collect();
        std::fs::write(&file, &data).expect("write");
        let key = BlobKey::content("abcdef");
        assert!(!store.exists(&key).await.expect("head"));
        store.put_file(&key, &file).await.expect("put");
        assert!(store.exists(&key).await.expect("head"));
        assert_eq!(store.get_bytes(&key).await.expect("get").as_ref(), data.as_slice());
        let part: Vec<Bytes> = store
            .get_stream(&key, Some(5..10))
            .await
            .expect("range")
            .try_collect()
            .await
            .expect("read");
        assert_eq!(part.concat(), data[5..10].to_vec());
        store.delete(&key).await.expect("delete");
        store.delete(&key).await.expect("deleting twice is fine");
        assert!(!store.exists(&key).await.expect("head"));
    }

    /// Writes `data` through a [`ChunkWriter`] on a plain thread, finishing it or not.
    async fn stream(store: &BlobStore, key: &BlobKey, data: Vec<u8>, finish: bool) -> bool {
        use std::io::Write as _;
        let (mut writer, chunks) = ChunkWriter::channel(2);
        let expected = hex::encode(Sha256::digest(&data));
        let sending = std::thread::spawn(move || {
            writer.write_all(&data).expect("the upload takes it");
            if finish {
                let (sha256, size) = writer.finish().expect("finished");
                assert_eq!((sha256, size), (expected, data.len() as u64));
            }
        });
        let stored = store.put_chunks(key, chunks).await.expect("the store takes it");
        sending.join().expect("sender");
        stored
    }

    #[tokio::test]
    async fn streamed_blobs_are_stored_whole_or_not_at_all() {
        let dir = tempfile::tempdir().expect("temp dir");
        let store = BlobStore::local(&dir.path().join("blobs")).expect("store");
        let big: Vec<u8> = (0..(CHUNK_BYTES * 3 + 5)).map(|i| (i % 253) as u8).collect();
        for (name, data) in
            [("big", big.clone()), ("small", big[..1000].to_vec()), ("empty", vec![])]
        {
            let key = BlobKey::result("job", 1, name);
            assert!(stream(&store, &key, data.clone(), true).await, "{name}");
            assert_eq!(
                store.get_bytes(&key).await.expect("get").as_ref(),
                data.as_slice(),
                "{name}"
            );
        }
        // A writer dropped part way (its job failed) leaves nothing, in either path.
        for (name, data) in [("dropped_big", big.clone()), ("dropped_small", big[..1000].to_vec())]
        {
            let key = BlobKey::result("job", 1, name);
            assert!(!stream(&store, &key, data, false).await, "{name}");
            assert!(!store.exists(&key).await.expect("head"), "{name}");
        }
        let leftovers = walk_files(&dir.path().join("blobs/results/job/1"));
        assert_eq!(leftovers.len(), 3, "only the finished blobs: {leftovers:?}");
    }

    fn walk_files(dir: &Path) -> Vec<std::path::PathBuf> {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(dir).expect("listing") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                out.extend(walk_files(&path));
            } else {
                out.push(path);
            }
        }
        out
    }
}
