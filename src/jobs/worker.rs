//! The worker: claims jobs, runs them on the CPU pool, stores the outputs and settles the
//! job. This is the imperative shell around the pure engine:
//!
//! 1. claim a job (a lease, renewed by heartbeats every third of its length),
//! 2. fetch the input blobs (the source only when it is not among the parsed sources
//!    kept, [`crate::jobs::source_cache`]),
//! 3. `run_cpu(pipeline::transfer)`: read, `transfer::run`, write the GLB and report,
//! 4. store the outputs under attempt-scoped keys,
//! 5. mark the job succeeded, guarded by the lease, in one transaction.
//!
//! Failures are classified ([`Failure`]): bad input fails the job at once with the
//! engine's message; I/O problems requeue it with exponential back-off until its attempts
//! run out; a panic fails that job alone. A cancel (the flag, checked by the engine between
//! stages) ends it as canceled; a shutdown hands it back to the queue without using up the
//! attempt.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use bytes::Bytes;
use sha2::{Digest as _, Sha256};
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tracing::Instrument as _;

use crate::blobs::{BlobKey, BlobStore, ChunkWriter};
use crate::config::QueueConfig;
use crate::cpu::{CpuError, run_cpu};
use crate::jobs::pipeline::{self, Inputs, Source};
use crate::jobs::source_cache::{self, SourceCache};
use crate::jobs::{Bus, Failure, now_ms};
use crate::store::{JobRow, Lease, Outputs, Store};
use crate::telemetry::Metrics;

/// Result chunks (8 MiB each) waiting for the store at most while a transfer streams its
/// GLB: enough to keep an upload busy, few enough that a slow store slows the writer.
const UPLOAD_DEPTH: usize = 4;

/// A worker: cheap to clone, all clones share one identity and pool.
#[derive(Debug, Clone)]
pub struct Worker {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    store: Store,
    blobs: BlobStore,
    pool: Arc<rayon::ThreadPool>,
    queue: QueueConfig,
    owner: String,
    bus: Arc<Bus>,
    metrics: Arc<Metrics>,
    sources: SourceCache,
}

/// A job claimed by this worker, not yet run.
#[derive(Debug)]
pub struct Claimed {
    worker: Worker,
    row: JobRow,
}

impl Claimed {
    /// The claimed job's id.
    #[must_use]
    pub fn job_id(&self) -> &str {
        &self.row.id
    }

    /// Runs the attempt to its end and settles the job.
    pub async fn run(self) {
        self.worker.process(self.row, CancellationToken::new()).await;
    }
}

/// Drives a worker by hand: what tests use instead of the background loop.
#[derive(Debug, Clone)]
pub struct WorkerHandle {
    worker: Option<Worker>,
}

impl WorkerHandle {
    pub(crate) fn new(worker: Option<Worker>) -> Self {
        Self { worker }
    }

    /// Runs queued jobs, one at a time, until none is runnable; answers how many ran.
    ///
    /// # Panics
    /// When this process has no worker, or the database fails (tests only).
    pub async fn drain(&self) -> usize {
        let worker = self.worker.as_ref().expect("this app runs no worker");
        let mut n = 0;
        while let Some(claimed) = worker.claim().await.expect("claiming a job") {
            claimed.run().await;
            n += 1;
        }
        n
    }

    /// Claims the next job without running it (tests of a running job).
    ///
    /// # Panics
    /// When this process has no worker, or the database fails (tests only).
    pub async fn claim(&self) -> Option<Claimed> {
        let worker = self.worker.as_ref().expect("this app runs no worker");
        worker.claim().await.expect("claiming a job")
    }
}

impl Worker {
    /// A worker over the shared store, blobs and CPU pool.
    #[must_use]
    pub fn new(
        store: Store,
        blobs: BlobStore,
        pool: Arc<rayon::ThreadPool>,
        queue: QueueConfig,
        bus: Arc<Bus>,
        metrics: Arc<Metrics>,
    ) -> Self {
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "host".into());
        let owner = format!(
            "{host}-{}-{}",
            std::process::id(),
            &uuid::Uuid::new_v4().simple().to_string()[..8]
        );
        let sources = SourceCache::new(queue.source_cache_entries, queue.source_cache_bytes);
        Self { inner: Arc::new(Inner { store, blobs, pool, queue, owner, bus, metrics, sources }) }
    }

    /// This worker's lease owner name.
    #[must_use]
    pub fn owner(&self) -> &str {
        &self.inner.owner
    }

    /// Claims the next runnable job, if any.
    ///
    /// # Errors
    /// The database fails.
    pub async fn claim(&self) -> anyhow::Result<Option<Claimed>> {
        let row =
            self.inner.store.claim(&self.inner.owner, now_ms(), self.inner.queue.lease).await?;
        if let Some(row) = &row {
            self.inner.bus.changed(&row.id);
        }
        Ok(row.map(|row| Claimed { worker: self.clone(), row }))
    }

    /// The background loop: claims jobs while fewer than `worker_concurrency` run, until
    /// `shutdown`; then raises the flag of every running job and waits for each to be
    /// handed back.
    pub async fn run(self, shutdown: CancellationToken) {
        let slots = Arc::new(Semaphore::new(self.inner.queue.worker_concurrency));
        let mut running = tokio::task::JoinSet::new();
        tracing::info!(worker.owner = %self.inner.owner, "worker started");
        loop {
            let permit = tokio::select! {
                p = Arc::clone(&slots).acquire_owned() => match p { Ok(p) => p, Err(_) => break },
                () = shutdown.cancelled() => break,
            };
            while running.try_join_next().is_some() {}
            match self.claim().await {
                Ok(Some(claimed)) => {
                    let stop = shutdown.clone();
                    let worker = self.clone();
                    running.spawn(async move {
                        worker.process(claimed.row, stop).await;
                        drop(permit);
                    });
                }
                Ok(None) => {
                    drop(permit);
                    tokio::select! {
                        () = self.inner.bus.woken() => {}
                        () = tokio::time::sleep(self.inner.queue.poll_interval) => {}
                        () = shutdown.cancelled() => break,
                    }
                }
                Err(e) => {
                    drop(permit);
                    tracing::error!(error = %format!("{e:#}"), "worker could not claim a job");
                    tokio::select! {
                        () = tokio::time::sleep(self.inner.queue.poll_interval * 4) => {}
                        () = shutdown.cancelled() => break,
                    }
                }
            }
        }
        let n = running.len();
        if n > 0 {
            tracing::info!(jobs.n_running = n, "worker stopping; handing running jobs back");
        }
        while running.join_next().await.is_some() {}
        tracing::info!("worker stopped");
    }

    /// Runs one claimed attempt and settles the job.
    async fn process(&self, row: JobRow, stop: CancellationToken) {
        let span = tracing::info_span!("job", job.id = %row.id, job.attempt = row.attempts);
        async move {
            let started = Instant::now();
            let lease = Lease::of(&row);
            let bus = &self.inner.bus;
            let flag = bus.register(&row.id);
            // A cancel may have been asked between the claim and now (possibly on
            // another node): the first heartbeat reads the flag.
            match self.inner.store.heartbeat(&lease, now_ms(), self.inner.queue.lease).await {
                Ok(Some(asked)) => {
                    if asked || row.cancel_requested != 0 {
                        flag.store(true, Ordering::Relaxed);
                    }
                }
                Ok(None) => {
                    tracing::warn!("lease lost before the attempt started");
                    bus.unregister(&row.id);
                    return;
                }
                Err(e) => tracing::warn!(error = %format!("{e:#}"), "first heartbeat failed"),
            }
            tracing::info!(job.tenant = %row.tenant, "attempt started");
            let heartbeat = tokio::spawn(heartbeat(
                self.inner.store.clone(),
                lease.clone(),
                self.inner.queue.lease,
                Arc::clone(&flag),
                stop.clone(),
            ));
            let outcome = if flag.load(Ordering::Relaxed) {
                Err(Failure::Canceled)
            } else {
                self.attempt(&row, &lease, &flag).await
            };
            heartbeat.abort();
            bus.unregister(&row.id);
            let seconds = started.elapsed().as_secs_f64();
            if let Err(e) = self.settle(&row, &lease, outcome, seconds).await {
                // The lease will expire and another attempt will settle the job.
                tracing::error!(error = %format!("{e:#}"), "could not settle the attempt");
            }
            bus.changed(&row.id);
        }
        .instrument(span)
        .await;
    }

    async fn attempt(
        &self,
        row: &JobRow,
        lease: &Lease,
        flag: &Arc<AtomicBool>,
    ) -> Result<(Outputs, String), Failure> {
        let store = &self.inner.store;
        let inputs = store.job_inputs(&row.id).await.map_err(Failure::Transient)?;
        // Bad options fail the job in the pipeline, with its message; here they only mean
        // the source cannot be looked up.
        let options = pipeline::parse_options(row.options_json.as_deref()).ok();
        let mut source_key = None;
        let mut cached = None;
        let mut parts: [Option<Bytes>; 4] = Default::default();
        let role_index = |role: &str| match role {
            "source" => Some(0),
            "source_landmarks" => Some(1),
            "target" => Some(2),
            "target_landmarks" => Some(3),
            _ => None,
        };
        let mut inputs: Vec<(usize, _)> =
            inputs.iter().filter_map(|i| Some((role_index(&i.role)?, i))).collect();
        // The source last: its landmark file's "mesh" is part of its cache key.
        inputs.sort_by_key(|(idx, _)| *idx == 0);
        for (idx, input) in inputs {
            if let (0, Some(options)) = (idx, &options) {
                let landmarks_mesh = parts[1].as_deref().and_then(landmarks_mesh);
                let key = source_cache::key(&input.sha256, options, landmarks_mesh.as_deref());
                cached = self.inner.sources.get(&key);
                self.inner.metrics.source_lookup(cached.is_some());
                source_key = Some(key);
                if cached.is_some() {
                    continue;
                }
            }
            let key = BlobKey::content(&input.sha256);
            let bytes = self
                .inner
                .blobs
                .get_bytes(&key)
                .await
                .with_context(|| format!("loading input {} of job {}", input.role, row.id))
                .map_err(Failure::Transient)?;
            parts[idx] = Some(bytes);
        }
        let [source_bytes, Some(source_landmarks), Some(target), Some(target_landmarks)] = parts
        else {
            return Err(incomplete());
        };
        // The size of a source read here, for the cache's budget; none when it came from it.
        let (source, source_bytes) = match (cached, source_bytes) {
            (Some(parsed), _) => (Source::Parsed(parsed), None),
            (None, Some(bytes)) => {
                let n = bytes.len() as u64;
                (Source::Bytes(bytes), Some(n))
            }
            (None, None) => return Err(incomplete()),
        };
        let inputs = Inputs {
            source,
            source_landmarks,
            target,
            target_landmarks,
            options: row.options_json.clone(),
        };

        // Progress from the CPU pool goes through a channel to a task that records it.
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(String, f64)>();
        let recorder = {
            let store = store.clone();
            let lease = lease.clone();
            let bus = Arc::clone(&self.inner.bus);
            let metrics = Arc::clone(&self.inner.metrics);
            tokio::spawn(async move {
                let mut current: Option<(String, Instant)> = None;
                while let Some((stage, fraction)) = rx.recv().await {
                    if let Some((prev, t0)) = current.take() {
                        metrics.stage_finished(&prev, t0.elapsed().as_secs_f64());
                    }
                    tracing::debug!(job.stage = %stage, job.progress = fraction, "stage started");
                    match store.set_progress(&lease, &stage, fraction, now_ms()).await {
                        Ok(_) => bus.changed(&lease.job_id),
                        Err(e) => {
                            tracing::warn!(error = %format!("{e:#}"), "could not record progress")
                        }
                    }
                    current = Some((stage, Instant::now()));
                }
                if let Some((prev, t0)) = current {
                    metrics.stage_finished(&prev, t0.elapsed().as_secs_f64());
                }
            })
        };
        let cancel = Arc::clone(flag);
        let result_key = BlobKey::result(&row.id, row.attempts, "result.glb");
        let report_key = BlobKey::result(&row.id, row.attempts, "report.json");
        // The GLB goes to the store as the CPU pool encodes it (a few 8 MiB chunks in
        // flight), not through memory whole; the upload runs beside the transfer in this
        // task, so abandoning the attempt drops both.
        let (mut glb_out, chunks) = ChunkWriter::channel(UPLOAD_DEPTH);
        let blobs = &self.inner.blobs;
        let (produced, uploaded) = tokio::join!(
            run_cpu(&self.inner.pool, move || {
                let progress = move |stage: &str, fraction: f64| {
                    let _ = tx.send((stage.to_owned(), fraction));
                };
                let produced = pipeline::transfer(&inputs, &progress, &cancel, &mut glb_out)?;
                let (sha256, size) = glb_out.finish().map_err(pipeline::streaming_failed)?;
                Ok::<_, Failure>((produced, sha256, size))
            }),
            blobs.put_chunks(&result_key, chunks),
        );
        let _ = recorder.await;
        // A failed upload is the cause of whatever the writer saw: it goes first.
        let uploaded = uploaded.map_err(Failure::Transient)?;
        let (produced, result_sha256, result_size) = match produced {
            Ok(p) => p?,
            Err(CpuError::Panicked(msg)) => {
                return Err(Failure::Permanent {
                    code: "internal",
                    detail: format!("the transfer stopped on an internal error: {msg}"),
                });
            }
            Err(e @ CpuError::Dropped) => return Err(Failure::Transient(e.into())),
        };
        if !uploaded {
            return Err(Failure::Transient(anyhow::anyhow!("the result's upload ended early")));
        }
        if let (Some(key), Some(bytes)) = (source_key, source_bytes) {
            self.inner.sources.insert(key, Arc::clone(&produced.source), bytes);
        }

        let _ = store.set_progress(lease, "storing", 0.97, now_ms()).await;
        let report_sha256 = hex::encode(Sha256::digest(&produced.report_json));
        let outputs = Outputs {
            result_key: result_key.as_str().to_owned(),
            result_size: i64::try_from(result_size).unwrap_or(i64::MAX),
            result_sha256,
            report_key: report_key.as_str().to_owned(),
            report_size: i64::try_from(produced.report_json.len()).unwrap_or(i64::MAX),
            report_sha256,
        };
        blobs
            .put_bytes(&report_key, Bytes::from(produced.report_json))
            .await
            .map_err(Failure::Transient)?;
        Ok((outputs, produced.summary))
    }

    async fn settle(
        &self,
        row: &JobRow,
        lease: &Lease,
        outcome: Result<(Outputs, String), Failure>,
        seconds: f64,
    ) -> anyhow::Result<()> {
        let store = &self.inner.store;
        let metrics = &self.inner.metrics;
        let now = now_ms();
        match outcome {
            Ok((outputs, summary)) => {
                if store.complete(lease, &outputs, now).await? {
                    metrics.job_finished("succeeded", seconds);
                    tracing::info!(job.duration_ms = seconds * 1e3, %summary, "job succeeded");
                } else {
                    // A newer attempt owns the job: drop this attempt's outputs.
                    tracing::warn!(
                        "lease lost before completion; discarding this attempt's outputs"
                    );
                    self.inner.blobs.delete(&BlobKey::from_stored(outputs.result_key)).await?;
                    self.inner.blobs.delete(&BlobKey::from_stored(outputs.report_key)).await?;
                }
            }
            Err(Failure::Canceled) => {
                let asked =
                    store.get_job_any(&row.id).await?.is_some_and(|r| r.cancel_requested != 0);
                if asked {
                    if store.mark_canceled(lease, now).await? {
                        metrics.job_finished("canceled", seconds);
                        tracing::info!("job canceled");
                    }
                } else if store.release(lease, now).await? {
                    metrics.job_finished("handed_back", seconds);
                    tracing::info!("job handed back to the queue");
                }
            }
            Err(Failure::Permanent { code, detail }) => {
                if store.fail(lease, code, &detail, None, now).await? {
                    metrics.job_finished("failed", seconds);
                    tracing::info!(job.error_code = code, job.error = %detail, "job failed");
                }
            }
            Err(Failure::Transient(e)) => {
                let detail = format!("{e:#}");
                let retry_at = (row.attempts < row.max_attempts).then(|| {
                    let base = self.inner.queue.retry_backoff;
                    let factor = 1u32 << u32::try_from(row.attempts - 1).unwrap_or(0).min(16);
                    now + i64::try_from((base * factor).as_millis()).unwrap_or(i64::MAX / 4)
                });
                if store.fail(lease, "io_error", &detail, retry_at, now).await? {
                    let outcome = if retry_at.is_some() { "retried" } else { "failed" };
                    metrics.job_finished(outcome, seconds);
                    tracing::warn!(error = %detail, job.retry_at_ms = ?retry_at, "attempt failed on I/O");
                }
            }
        }
        Ok(())
    }
}

/// Renews the lease every third of its length; raises the flag when cancellation is asked,
/// the lease is lost, or the process shuts down.
async fn heartbeat(
    store: Store,
    lease: Lease,
    length: Duration,
    flag: Arc<AtomicBool>,
    stop: CancellationToken,
) {
    let every = length / 3;
    let mut stopping = false;
    loop {
        tokio::select! {
            () = tokio::time::sleep(every) => {}
            () = stop.cancelled(), if !stopping => {
                // Stop the engine at the next stage, but keep the lease until it has.
                flag.store(true, Ordering::Relaxed);
                stopping = true;
                continue;
            }
        }
        match store.heartbeat(&lease, now_ms(), length).await {
            Ok(Some(false)) => {}
            Ok(Some(true)) => flag.store(true, Ordering::Relaxed),
            Ok(None) => {
                tracing::warn!(job.id = %lease.job_id, "lease lost; stopping the attempt");
                flag.store(true, Ordering::Relaxed);
                return;
            }
            Err(e) => tracing::warn!(error = %format!("{e:#}"), "heartbeat failed"),
        }
    }
}

/// The `"mesh"` a landmark file names, if it parses (if not, the pipeline fails the job
/// with the parser's message; the cache lookup only needs a key).
fn landmarks_mesh(bytes: &[u8]) -> Option<String> {
    crate::rig::landmarks::Landmarks::from_json(bytes).ok()?.mesh
}

fn incomplete() -> Failure {
    Failure::Permanent { code: "internal", detail: "the job's input records are incomplete".into() }
}
