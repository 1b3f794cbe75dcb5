//! [`App`]: builds the service from a [`Config`] (database, migrations, blobs, tokens,
//! CPU pool, listener) and runs it until a shutdown signal.
//!
//! The listener is bound in [`App::build`], so [`App::local_addr`] is known (port 0 in
//! tests) before [`App::run_until_stopped`] serves, and no request can race the server.

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use secrecy::{ExposeSecret as _, SecretString};
use tokio_util::sync::CancellationToken;

use crate::api::{self, auth::Auth};
use crate::blobs::BlobStore;
use crate::config::{Config, Role, Tokens, WorkerMode};
use crate::jobs::{Bus, Worker, WorkerHandle};
use crate::store::Store;
use crate::telemetry::Metrics;

/// The built service, not yet serving.
#[derive(Debug)]
pub struct App {
    listener: Option<tokio::net::TcpListener>,
    local_addr: SocketAddr,
    shared: api::AppState,
    worker: Option<Worker>,
    worker_mode: WorkerMode,
    token_file: Option<PathBuf>,
}

impl App {
    /// Opens the database (and migrates it), the blob store and the CPU pool, resolves the
    /// API tokens and binds the listener.
    ///
    /// # Errors
    /// Any of these steps fails; the message names the step.
    pub async fn build(config: Config) -> anyhow::Result<Self> {
        std::fs::create_dir_all(&config.data_dir)
            .with_context(|| format!("creating the data folder {}", config.data_dir.display()))?;
        let tmp_dir = config.data_dir.join("tmp");
        // The embedded single process owns its data folder, so every leftover upload is
        // from a killed run; nodes that may share a folder only remove old leftovers.
        let embedded = config.role == Role::All && !config.is_postgres();
        let min_age = if embedded { Duration::ZERO } else { Duration::from_secs(3600) };
        let removed = api::upload::clean_tmp_dir(&tmp_dir, min_age)?;
        if removed > 0 {
            tracing::info!(uploads.n_removed = removed, "removed unfinished uploads");
        }
        let store = Store::connect(&config.database_url).await?;
        store.migrate().await?;
        if embedded {
            let n = store.expire_all_leases(crate::jobs::now_ms()).await?;
            if n > 0 {
                tracing::info!(jobs.n_orphaned = n, "jobs of a previous run will be retried");
            }
        }
        let blobs = BlobStore::open(&config.storage)?;
        let (tokens, token_file) = match &config.tokens {
            Tokens::Given(list) => (list.clone(), None),
            Tokens::Generated if config.role == Role::Worker => (Vec::new(), None),
            Tokens::Generated => {
                let path = config.data_dir.join("api-token");
                let token = generated_token(&path)?;
                (vec![("default".to_owned(), token)], Some(path))
            }
        };
        let bus = Arc::new(Bus::default());
        let metrics = Arc::new(Metrics::default());
        let worker = if config.worker_mode == WorkerMode::Off {
            None
        } else {
            let pool = crate::cpu::build_pool(config.queue.cpu_threads)?;
            Some(Worker::new(
                store.clone(),
                blobs.clone(),
                pool,
                config.queue.clone(),
                Arc::clone(&bus),
                Arc::clone(&metrics),
            ))
        };
        let (listener, local_addr) = if config.role == Role::Worker {
            (None, config.listen)
        } else {
            let listener = tokio::net::TcpListener::bind(config.listen)
                .await
                .with_context(|| format!("listening on {}", config.listen))?;
            let addr = listener.local_addr().context("reading the listening address")?;
            (Some(listener), addr)
        };
        let shared = Arc::new(api::Shared {
            store,
            blobs,
            auth: Auth::new(&tokens),
            upload: config.upload,
            queue: config.queue.clone(),
            tmp_dir,
            bus,
            metrics,
            shutdown: CancellationToken::new(),
        });
        // Before the listener is announced, so no signal of this node is missed.
        if let Some(pool) = shared.store.postgres_pool() {
            crate::jobs::relay::start(pool, &shared.bus, shared.shutdown.clone()).await;
        }
        Ok(Self {
            listener,
            local_addr,
            shared,
            worker,
            worker_mode: config.worker_mode,
            token_file,
        })
    }

    /// The address the API listens on (the configured one for a worker-only process).
    #[must_use]
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Where the generated API token was written, when none was configured.
    #[must_use]
    pub fn token_file(&self) -> Option<&Path> {
        self.token_file.as_deref()
    }

    /// A handle that drives this process's worker by hand (tests, with a manual worker).
    #[must_use]
    pub fn worker_handle(&self) -> WorkerHandle {
        WorkerHandle::new(self.worker.clone())
    }

    /// The database, for tests that inspect it.
    #[must_use]
    pub fn store(&self) -> &Store {
        &self.shared.store
    }

    /// Serves (and runs the background worker, if configured) until `shutdown` resolves;
    /// then stops taking requests and jobs, hands running jobs back, and closes the
    /// database.
    ///
    /// # Errors
    /// The server fails.
    pub async fn run_until_stopped(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let token = self.shared.shutdown.clone();
        {
            let token = token.clone();
            tokio::spawn(async move {
                shutdown.await;
                token.cancel();
            });
        }
        let worker_task = match (self.worker, self.worker_mode) {
            (Some(worker), WorkerMode::Background) => Some(tokio::spawn(worker.run(token.clone()))),
            _ => None,
        };
        let store = self.shared.store.clone();
        let served = match self.listener {
            Some(listener) => {
                let router = api::router(Arc::clone(&self.shared));
                axum::serve(listener, router)
                    .with_graceful_shutdown(token.clone().cancelled_owned())
                    .await
                    .context("serving HTTP")
            }
            None => {
                token.cancelled().await;
                Ok(())
            }
        };
        if let Some(task) = worker_task {
            let _ = task.await;
        }
        store.close().await;
        served
    }
}

/// Reads the token in `path`, or creates one (32 random bytes, hex) there, readable by the
/// owner only.
fn generated_token(path: &Path) -> anyhow::Result<SecretString> {
    if let Ok(text) = std::fs::read_to_string(path) {
        let token = text.trim().to_owned();
        if token.len() >= 8 {
            return Ok(SecretString::from(token));
        }
    }
    let token = format!("{}{}", uuid::Uuid::new_v4().simple(), uuid::Uuid::new_v4().simple());
    write_private(path, &token)
        .with_context(|| format!("writing the API token to {}", path.display()))?;
    let secret = SecretString::from(token);
    debug_assert!(!secret.expose_secret().is_empty());
    Ok(secret)
}

#[cfg(unix)]
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    f.write_all(text.as_bytes())?;
    f.write_all(b"\n")
}

#[cfg(not(unix))]
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    std::fs::write(path, format!("{text}\n"))
}
