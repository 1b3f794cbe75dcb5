//! The sized rayon pool that runs the engine, and [`run_cpu`], the bridge from async code.
//!
//! The engine is CPU-bound and parallel inside (rayon). Running it on tokio's worker threads
//! would stall every request; `spawn_blocking`'s pool is unbounded and a panic inside
//! `rayon::spawn` aborts the process. So the worker hands each transfer to one dedicated
//! pool whose size is configured, keeps the caller's tracing span, and turns a panic into
//! an error for that job alone.

use std::any::Any;
use std::sync::Arc;

/// Why CPU work produced no value.
#[derive(Debug, thiserror::Error)]
pub enum CpuError {
    /// The closure panicked; the message is the panic payload when it is a string.
    #[error("the transfer panicked: {0}")]
    Panicked(String),
    /// The pool dropped the task without running it (it is shutting down).
    #[error("the CPU pool dropped the task")]
    Dropped,
}

impl CpuError {
    fn from_panic(payload: Box<dyn Any + Send>) -> Self {
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "non-string panic payload".to_owned());
        Self::Panicked(msg)
    }
}

/// Builds the CPU pool with `n_threads` threads named `rigtransfer-cpu-N`.
///
/// # Errors
/// When the operating system refuses to start the threads.
pub fn build_pool(n_threads: usize) -> anyhow::Result<Arc<rayon::ThreadPool>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(n_threads)
        .thread_name(|i| format!("rigtransfer-cpu-{i}"))
        .build()
        .map_err(|e| anyhow::anyhow!("starting the CPU pool of {n_threads} threads: {e}"))?;
    Ok(Arc::new(pool))
}

/// Runs `f` on `pool` and awaits its value without blocking the async runtime.
///
/// Work that `f` parallelises with rayon (`par_iter`) stays on `pool`, since rayon uses the
/// pool of the thread it runs on.
///
/// # Errors
/// [`CpuError::Panicked`] when `f` panics, [`CpuError::Dropped`] when the pool never ran it.
pub async fn run_cpu<T: Send + 'static>(
    pool: &rayon::ThreadPool,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, CpuError> {
    let span = tracing::Span::current();
    let (tx, rx) = tokio::sync::oneshot::channel();
    pool.spawn(move || {
        let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| span.in_scope(f)));
        // The receiver may be gone if the job was abandoned; the value is then dropped.
        let _ = tx.send(out);
    });
    rx.await.map_err(|_| CpuError::Dropped)?.map_err(CpuError::from_panic)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn values_come_back_and_panics_become_errors() {
        let pool = build_pool(2).expect("pool");
        let v = run_cpu(&pool, || (1..=10).sum::<i32>()).await.expect("value");
        assert_eq!(v, 55);
        let err = run_cpu(&pool, || -> i32 { panic!("boom {}", 7) }).await.expect_err("panic");
        assert!(matches!(&err, CpuError::Panicked(m) if m == "boom 7"), "{err}");
        // The pool survives the panic.
        assert_eq!(run_cpu(&pool, || 2).await.expect("value"), 2);
    }
}
