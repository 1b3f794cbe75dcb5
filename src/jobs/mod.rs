//! Jobs: ids, the state machine, failure classification, the in-process signal bus, and the
//! worker (the imperative shell around the engine).
//!
//! State machine (`queued → running → succeeded | failed | canceled`, with `running →
//! queued` on a transient failure or a hand-back at shutdown, and `queued → canceled` on a
//! cancel). Every transition out of `running` is guarded by the lease (see
//! [`crate::store`]).

pub mod pipeline;
pub mod relay;
pub mod source_cache;
pub mod worker;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{SystemTime, UNIX_EPOCH};

pub use worker::{Claimed, Worker, WorkerHandle};

/// A job's id: `job_` and 32 hex digits of a random v4 UUID (122 random bits), so ids
/// cannot be guessed.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct JobId(String);

impl JobId {
    /// A fresh random id.
    #[must_use]
    pub fn random() -> Self {
        Self(format!("job_{}", uuid::Uuid::new_v4().simple()))
    }

    /// Parses an id from a URL; `None` when it cannot be one of ours.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        let hex = s.strip_prefix("job_")?;
        (hex.len() == 32 && hex.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase()))
            .then(|| Self(s.to_owned()))
    }

    /// The id as text.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for JobId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A job's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Canceled,
}

impl JobState {
    /// Every state, in lifecycle order.
    pub const ALL: [JobState; 5] = [
        JobState::Queued,
        JobState::Running,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Canceled,
    ];

    /// The state's stable name (API and database).
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Canceled => "canceled",
        }
    }

    /// Parses a state name.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|st| st.as_str() == s)
    }

    /// Whether the job will not change any more.
    #[must_use]
    pub fn is_terminal(self) -> bool {
        matches!(self, JobState::Succeeded | JobState::Failed | JobState::Canceled)
    }
}

/// Why an attempt did not produce a result.
#[derive(Debug, thiserror::Error)]
pub enum Failure {
    /// Bad input or a bug: recorded with its code, never retried.
    #[error("{code}: {detail}")]
    Permanent { code: &'static str, detail: String },
    /// An I/O problem: retried with back-off up to the job's attempts.
    #[error("transient: {0:#}")]
    Transient(anyhow::Error),
    /// The engine stopped on the cancellation flag (a cancel, or a shutdown).
    #[error("canceled")]
    Canceled,
}

/// Milliseconds since the Unix epoch.
#[must_use]
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

/// One signal of the [`Bus`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Signal {
    /// A job was submitted: an idle worker should look for work.
    Wake,
    /// The job changed (state, stage, progress): event streams should look.
    Changed(String),
    /// The job's cancellation was asked: its running attempt should stop.
    Cancel(String),
}

/// Signals between the API and the worker: cancellation flags of the jobs running here, a
/// wake-up for idle workers when a job is submitted, and a broadcast of "job changed" for
/// the event streams. Within one process they are immediate; with a relay attached
/// ([`Bus::relay_to`], PostgreSQL's `LISTEN`/`NOTIFY`, see [`relay`]) they also reach the
/// other nodes. Without one, other processes learn the same through the database
/// (heartbeats read the cancel flag; idle workers and streams poll).
#[derive(Debug)]
pub struct Bus {
    cancels: Mutex<HashMap<String, Arc<AtomicBool>>>,
    wake: tokio::sync::Notify,
    changes: tokio::sync::broadcast::Sender<String>,
    relay: OnceLock<tokio::sync::mpsc::UnboundedSender<Signal>>,
}

impl Default for Bus {
    fn default() -> Self {
        Self {
            cancels: Mutex::new(HashMap::new()),
            wake: tokio::sync::Notify::new(),
            changes: tokio::sync::broadcast::channel(1024).0,
            relay: OnceLock::new(),
        }
    }
}

impl Bus {
    /// Sends every signal raised here from now on to `relay` as well (once; later calls
    /// are ignored).
    pub fn relay_to(&self, relay: tokio::sync::mpsc::UnboundedSender<Signal>) {
        let _ = self.relay.set(relay);
    }

    /// Registers a running job's cancellation flag.
    pub fn register(&self, job_id: &str) -> Arc<AtomicBool> {
        let flag = Arc::new(AtomicBool::new(false));
        self.lock().insert(job_id.to_owned(), Arc::clone(&flag));
        flag
    }

    /// Forgets a job's flag when its attempt ends.
    pub fn unregister(&self, job_id: &str) {
        self.lock().remove(job_id);
    }

    /// Raises the flag of a job, wherever it runs.
    pub fn cancel(&self, job_id: &str) {
        self.raise(Signal::Cancel(job_id.to_owned()));
    }

    /// Wakes an idle worker (a job was submitted).
    pub fn wake(&self) {
        self.raise(Signal::Wake);
    }

    /// Waits for [`Bus::wake`].
    pub async fn woken(&self) {
        self.wake.notified().await;
    }

    /// Tells the event streams that `job_id` changed.
    pub fn changed(&self, job_id: &str) {
        self.raise(Signal::Changed(job_id.to_owned()));
    }

    /// Subscribes to job changes.
    #[must_use]
    pub fn subscribe(&self) -> tokio::sync::broadcast::Receiver<String> {
        self.changes.subscribe()
    }

    /// Acts on `signal` in this process only (a signal that came from another node).
    pub fn apply(&self, signal: &Signal) {
        match signal {
            Signal::Wake => self.wake.notify_one(),
            Signal::Changed(id) => {
                let _ = self.changes.send(id.clone());
            }
            Signal::Cancel(id) => {
                if let Some(flag) = self.lock().get(id) {
                    flag.store(true, Ordering::Relaxed);
                }
            }
        }
    }

    fn raise(&self, signal: Signal) {
        self.apply(&signal);
        if let Some(relay) = self.relay.get() {
            let _ = relay.send(signal);
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<AtomicBool>>> {
        self.cancels.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_random_and_parse_back() {
        let a = JobId::random();
        let b = JobId::random();
        assert_ne!(a, b);
        assert_eq!(JobId::parse(a.as_str()), Some(a));
        for bad in ["", "job_", "job_xyz", "JOB_0123456789abcdef0123456789abcdef", "../etc"] {
            assert_eq!(JobId::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn states_round_trip() {
        for s in JobState::ALL {
            assert_eq!(JobState::parse(s.as_str()), Some(s));
        }
        assert!(JobState::Canceled.is_terminal());
        assert!(!JobState::Running.is_terminal());
    }
}
