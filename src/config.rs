//! Service configuration: flags and `RIGTRANSFER_*` environment variables, read once at
//! startup into a validated [`Config`] that is passed explicitly from then on.
//!
//! Loading is a two-step parse. The sources (command-line flags, then the environment) are
//! read into [`RawConfig`], where every field is optional and a flag wins over its
//! variable; [`Config::from_raw`] then validates each value, names the offending key when
//! one is wrong and fills in the defaults. A bad value therefore fails at startup, not
//! mid-job. Nothing reads the environment after that.
//!
//! Secrets (API tokens, a database URL that may carry a password) are held as
//! [`SecretString`] and never printed: [`Config::summary`] redacts them.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context as _, bail};
use secrecy::{ExposeSecret as _, SecretString};

/// Flags shared by `rigtransfer serve` and `rigtransfer worker`. Each flag has a
/// `RIGTRANSFER_*` environment variable of the same name (upper case, `-` → `_`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServiceArgs {
    /// Folder for the SQLite database, the local blob store, temporary uploads and the
    /// generated API token [env: RIGTRANSFER_DATA_DIR; default ./rigtransfer-data].
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// `sqlite://PATH` or `postgres://USER@HOST/DB` [env: RIGTRANSFER_DATABASE_URL;
    /// default sqlite://DATA_DIR/rigtransfer.db].
    #[arg(long)]
    pub database_url: Option<String>,
    /// Blob storage: a local folder (path or file://PATH) or `s3://BUCKET/PREFIX`
    /// [env: RIGTRANSFER_STORAGE; default DATA_DIR/blobs].
    #[arg(long)]
    pub storage: Option<String>,
    /// Transfers run at once by this process's worker [env: RIGTRANSFER_WORKER_CONCURRENCY;
    /// default 1].
    #[arg(long)]
    pub worker_concurrency: Option<usize>,
    /// Threads of the CPU pool that runs the engine [env: RIGTRANSFER_CPU_THREADS; default
    /// the number of cores].
    #[arg(long)]
    pub cpu_threads: Option<usize>,
    /// Log format, `text` or `json` [env: RIGTRANSFER_LOG_FORMAT; default text].
    #[arg(long)]
    pub log_format: Option<String>,
}

/// Flags of `rigtransfer serve`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on [env: RIGTRANSFER_LISTEN; default 127.0.0.1:8080].
    #[arg(long)]
    pub listen: Option<String>,
    /// Run the API only; jobs are left to `rigtransfer worker` processes
    /// [env: RIGTRANSFER_NO_WORKER=1].
    #[arg(long)]
    pub no_worker: bool,
    /// File of `tenant:token` lines [env: RIGTRANSFER_API_TOKENS_FILE]. The variable
    /// RIGTRANSFER_API_TOKENS="tenant:token,..." takes precedence over both.
    #[arg(long)]
    pub api_tokens_file: Option<PathBuf>,
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// Every setting as read from the sources, before validation; all fields optional.
#[derive(Debug, Clone, Default)]
pub struct RawConfig {
    pub listen: Option<String>,
    pub data_dir: Option<PathBuf>,
    pub database_url: Option<String>,
    pub storage: Option<String>,
    pub no_worker: Option<bool>,
    pub api_tokens: Option<String>,
    pub api_tokens_file: Option<PathBuf>,
    pub max_part_bytes: Option<String>,
    pub max_request_bytes: Option<String>,
    pub max_queued_jobs: Option<String>,
    pub max_attempts: Option<String>,
    pub lease_secs: Option<String>,
    pub retry_backoff_secs: Option<String>,
    pub poll_interval_ms: Option<String>,
    pub worker_concurrency: Option<String>,
    pub cpu_threads: Option<String>,
    pub log_format: Option<String>,
    pub source_cache_entries: Option<String>,
    pub source_cache_bytes: Option<String>,
}

/// The environment variables [`RawConfig::from_env`] reads, for documentation and tests.
pub const ENV_VARS: [&str; 19] = [
    "RIGTRANSFER_LISTEN",
    "RIGTRANSFER_DATA_DIR",
    "RIGTRANSFER_DATABASE_URL",
    "RIGTRANSFER_STORAGE",
    "RIGTRANSFER_NO_WORKER",
    "RIGTRANSFER_API_TOKENS",
    "RIGTRANSFER_API_TOKENS_FILE",
    "RIGTRANSFER_MAX_PART_BYTES",
    "RIGTRANSFER_MAX_REQUEST_BYTES",
    "RIGTRANSFER_MAX_QUEUED_JOBS",
    "RIGTRANSFER_MAX_ATTEMPTS",
    "RIGTRANSFER_LEASE_SECS",
    "RIGTRANSFER_RETRY_BACKOFF_SECS",
    "RIGTRANSFER_POLL_INTERVAL_MS",
    "RIGTRANSFER_WORKER_CONCURRENCY",
    "RIGTRANSFER_CPU_THREADS",
    "RIGTRANSFER_LOG_FORMAT",
    "RIGTRANSFER_SOURCE_CACHE_ENTRIES",
    "RIGTRANSFER_SOURCE_CACHE_BYTES",
];

impl RawConfig {
    /// Reads the `RIGTRANSFER_*` variables from `vars` (normally `std::env::vars()`).
    #[must_use]
    pub fn from_env(vars: impl IntoIterator<Item = (String, String)>) -> Self {
        let mut env: HashMap<String, String> =
            vars.into_iter().filter(|(k, _)| k.starts_with("RIGTRANSFER_")).collect();
        let mut take = |name: &str| env.remove(name).filter(|v| !v.is_empty());
        Self {
            listen: take("RIGTRANSFER_LISTEN"),
            data_dir: take("RIGTRANSFER_DATA_DIR").map(PathBuf::from),
            database_url: take("RIGTRANSFER_DATABASE_URL"),
            storage: take("RIGTRANSFER_STORAGE"),
            no_worker: take("RIGTRANSFER_NO_WORKER").map(|v| truthy(&v)),
            api_tokens: take("RIGTRANSFER_API_TOKENS"),
            api_tokens_file: take("RIGTRANSFER_API_TOKENS_FILE").map(PathBuf::from),
            max_part_bytes: take("RIGTRANSFER_MAX_PART_BYTES"),
            max_request_bytes: take("RIGTRANSFER_MAX_REQUEST_BYTES"),
            max_queued_jobs: take("RIGTRANSFER_MAX_QUEUED_JOBS"),
            max_attempts: take("RIGTRANSFER_MAX_ATTEMPTS"),
            lease_secs: take("RIGTRANSFER_LEASE_SECS"),
            retry_backoff_secs: take("RIGTRANSFER_RETRY_BACKOFF_SECS"),
            poll_interval_ms: take("RIGTRANSFER_POLL_INTERVAL_MS"),
            worker_concurrency: take("RIGTRANSFER_WORKER_CONCURRENCY"),
            cpu_threads: take("RIGTRANSFER_CPU_THREADS"),
            log_format: take("RIGTRANSFER_LOG_FORMAT"),
            source_cache_entries: take("RIGTRANSFER_SOURCE_CACHE_ENTRIES"),
            source_cache_bytes: take("RIGTRANSFER_SOURCE_CACHE_BYTES"),
        }
    }

    /// Overlays the flags of `serve` (a flag wins over its variable).
    #[must_use]
    pub fn with_serve_args(mut self, args: &ServeArgs) -> Self {
        if args.listen.is_some() {
            self.listen.clone_from(&args.listen);
        }
        if args.no_worker {
            self.no_worker = Some(true);
        }
        if args.api_tokens_file.is_some() {
            self.api_tokens_file.clone_from(&args.api_tokens_file);
        }
        self.with_service_args(&args.service)
    }

    /// Overlays the flags shared by `serve` and `worker`.
    #[must_use]
    pub fn with_service_args(mut self, args: &ServiceArgs) -> Self {
        if args.data_dir.is_some() {
            self.data_dir.clone_from(&args.data_dir);
        }
        if args.database_url.is_some() {
            self.database_url.clone_from(&args.database_url);
        }
        if args.storage.is_some() {
            self.storage.clone_from(&args.storage);
        }
        if let Some(n) = args.worker_concurrency {
            self.worker_concurrency = Some(n.to_string());
        }
        if let Some(n) = args.cpu_threads {
            self.cpu_threads = Some(n.to_string());
        }
        if args.log_format.is_some() {
            self.log_format.clone_from(&args.log_format);
        }
        self
    }
}

fn truthy(v: &str) -> bool {
    matches!(v.to_ascii_lowercase().as_str(), "1" | "true" | "yes" | "on")
}

/// Which parts of the service this process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// API and worker in one process (`rigtransfer serve`).
    All,
    /// The HTTP API only (`rigtransfer serve --no-worker`).
    Api,
    /// A worker only (`rigtransfer worker`): no listener.
    Worker,
}

/// How this process's worker is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorkerMode {
    /// A background loop claims jobs as they arrive.
    Background,
    /// No loop: tests drive the queue with [`crate::jobs::WorkerHandle::drain`].
    Manual,
    /// No worker in this process.
    Off,
}

/// Where blobs live.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Storage {
    /// A local folder (the default, `DATA_DIR/blobs`).
    Local(PathBuf),
    /// An S3-compatible bucket, with an optional key prefix. Credentials, region and
    /// endpoint come from the standard `AWS_*` variables.
    S3 { bucket: String, prefix: String },
    /// In memory (tests only).
    Memory,
}

/// Where API tokens come from.
#[derive(Debug, Clone)]
pub enum Tokens {
    /// Given in configuration: `(tenant, token)` pairs.
    Given(Vec<(String, SecretString)>),
    /// None given: `serve` reuses or creates `DATA_DIR/api-token` for tenant `default`.
    Generated,
}

/// Output format of the logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    Text,
    Json,
}

/// Queue and worker settings.
#[derive(Debug, Clone)]
pub struct QueueConfig {
    /// Submissions are refused with 503 when this many jobs are queued.
    pub max_queued_jobs: u64,
    /// Attempts before a job that keeps failing transiently (or losing its worker) fails.
    pub max_attempts: u32,
    /// How long a claim lasts without a heartbeat; heartbeats come every third of it.
    pub lease: Duration,
    /// First retry delay; each later retry doubles it.
    pub retry_backoff: Duration,
    /// How often an idle worker (and an event stream) looks at the database.
    pub poll_interval: Duration,
    /// Jobs this process runs at once.
    pub worker_concurrency: usize,
    /// Threads of the CPU pool.
    pub cpu_threads: usize,
    /// Parsed source rigs the worker keeps between jobs (0: none; see
    /// [`crate::jobs::source_cache`]).
    pub source_cache_entries: usize,
    /// Total blob bytes of the kept sources at most.
    pub source_cache_bytes: u64,
}

/// Upload limits.
#[derive(Debug, Clone, Copy)]
pub struct UploadLimits {
    /// Largest single part (or asset upload), in bytes.
    pub max_part_bytes: u64,
    /// Largest whole submission (all parts), in bytes.
    pub max_request_bytes: u64,
}

/// The validated configuration. There is deliberately no `Default`: every caller picks.
#[derive(Debug, Clone)]
pub struct Config {
    pub role: Role,
    pub worker_mode: WorkerMode,
    pub listen: SocketAddr,
    pub data_dir: PathBuf,
    pub database_url: SecretString,
    pub storage: Storage,
    pub tokens: Tokens,
    pub upload: UploadLimits,
    pub queue: QueueConfig,
    pub log_format: LogFormat,
}

const GIB: u64 = 1 << 30;

impl Config {
    /// Loads the configuration of `rigtransfer serve` from its flags and the environment.
    ///
    /// # Errors
    /// A value that does not parse or is out of range, naming its key.
    pub fn for_serve(args: &ServeArgs) -> anyhow::Result<Self> {
        let raw = RawConfig::from_env(std::env::vars()).with_serve_args(args);
        let role = if raw.no_worker == Some(true) { Role::Api } else { Role::All };
        Self::from_raw(raw, role)
    }

    /// Loads the configuration of `rigtransfer worker` from its flags and the environment.
    ///
    /// # Errors
    /// A value that does not parse or is out of range, naming its key.
    pub fn for_worker(args: &ServiceArgs) -> anyhow::Result<Self> {
        let raw = RawConfig::from_env(std::env::vars()).with_service_args(args);
        Self::from_raw(raw, Role::Worker)
    }

    /// Validates `raw` and fills in the defaults.
    ///
    /// # Errors
    /// A value that does not parse or is out of range, naming its key.
    pub fn from_raw(raw: RawConfig, role: Role) -> anyhow::Result<Self> {
        let listen_text = raw.listen.as_deref().unwrap_or("127.0.0.1:8080");
        let listen: SocketAddr = listen_text
            .parse()
            .with_context(|| format!("RIGTRANSFER_LISTEN / --listen: {listen_text:?} is not an address like 127.0.0.1:8080"))?;
        let data_dir = raw.data_dir.unwrap_or_else(|| PathBuf::from("rigtransfer-data"));
        let database_url = match raw.database_url {
            Some(url) => {
                if !(url.starts_with("sqlite:")
                    || url.starts_with("postgres://")
                    || url.starts_with("postgresql://"))
                {
                    bail!(
                        "RIGTRANSFER_DATABASE_URL / --database-url: the scheme must be sqlite: or postgres://"
                    );
                }
                url
            }
            None => sqlite_url(&data_dir.join("rigtransfer.db")),
        };
        let storage = match raw.storage.as_deref() {
            None => Storage::Local(data_dir.join("blobs")),
            Some(s) => parse_storage(s)?,
        };
        let tokens = match (raw.api_tokens, raw.api_tokens_file) {
            (Some(list), _) => Tokens::Given(parse_tokens(&list, "RIGTRANSFER_API_TOKENS")?),
            (None, Some(path)) => {
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("reading the API tokens file {}", path.display()))?;
                let list: Vec<&str> = text
                    .lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .collect();
                Tokens::Given(parse_tokens(&list.join(","), "RIGTRANSFER_API_TOKENS_FILE")?)
            }
            (None, None) => Tokens::Generated,
        };
        let cores = std::thread::available_parallelism().map_or(2, std::num::NonZero::get);
        let upload = UploadLimits {
            max_part_bytes: num(raw.max_part_bytes, "RIGTRANSFER_MAX_PART_BYTES", 2 * GIB, 1..)?,
            max_request_bytes: num(
                raw.max_request_bytes,
                "RIGTRANSFER_MAX_REQUEST_BYTES",
                4 * GIB,
                1..,
            )?,
        };
        let queue = QueueConfig {
            max_queued_jobs: num(raw.max_queued_jobs, "RIGTRANSFER_MAX_QUEUED_JOBS", 1000, 1..)?,
            max_attempts: num(raw.max_attempts, "RIGTRANSFER_MAX_ATTEMPTS", 3, 1..=100)?,
            lease: Duration::from_secs(num(raw.lease_secs, "RIGTRANSFER_LEASE_SECS", 60, 3..)?),
            retry_backoff: Duration::from_secs(num(
                raw.retry_backoff_secs,
                "RIGTRANSFER_RETRY_BACKOFF_SECS",
                5,
                0..,
            )?),
            poll_interval: Duration::from_millis(num(
                raw.poll_interval_ms,
                "RIGTRANSFER_POLL_INTERVAL_MS",
                500,
                10..,
            )?),
            worker_concurrency: num(
                raw.worker_concurrency,
                "RIGTRANSFER_WORKER_CONCURRENCY",
                1,
                1..=64,
            )?,
            cpu_threads: num(raw.cpu_threads, "RIGTRANSFER_CPU_THREADS", cores, 1..=512)?,
            source_cache_entries: num(
                raw.source_cache_entries,
                "RIGTRANSFER_SOURCE_CACHE_ENTRIES",
                crate::jobs::source_cache::MAX_ENTRIES,
                0..=1000,
            )?,
            source_cache_bytes: num(
                raw.source_cache_bytes,
                "RIGTRANSFER_SOURCE_CACHE_BYTES",
                crate::jobs::source_cache::MAX_BYTES,
                0..,
            )?,
        };
        let log_format = match raw.log_format.as_deref() {
            None | Some("text") => LogFormat::Text,
            Some("json") => LogFormat::Json,
            Some(other) => {
                bail!("RIGTRANSFER_LOG_FORMAT / --log-format: {other:?} is not text or json")
            }
        };
        let worker_mode = if role == Role::Api { WorkerMode::Off } else { WorkerMode::Background };
        Ok(Self {
            role,
            worker_mode,
            listen,
            data_dir,
            database_url: SecretString::from(database_url),
            storage,
            tokens,
            upload,
            queue,
            log_format,
        })
    }

    /// The configuration of an integration test: port 0, an SQLite file and the blobs under
    /// `dir`, one token per tenant (`tenant-a:token-a`, `tenant-b:token-b`) and a manual
    /// worker.
    #[must_use]
    pub fn for_tests(dir: &Path) -> Self {
        Self {
            role: Role::All,
            worker_mode: WorkerMode::Manual,
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            data_dir: dir.to_path_buf(),
            database_url: SecretString::from(sqlite_url(&dir.join("rigtransfer.db"))),
            storage: Storage::Local(dir.join("blobs")),
            tokens: Tokens::Given(vec![
                ("tenant-a".into(), SecretString::from("token-a")),
                ("tenant-b".into(), SecretString::from("token-b")),
            ]),
            upload: UploadLimits { max_part_bytes: 64 << 20, max_request_bytes: 128 << 20 },
            queue: QueueConfig {
                max_queued_jobs: 100,
                max_attempts: 3,
                lease: Duration::from_secs(60),
                retry_backoff: Duration::ZERO,
                poll_interval: Duration::from_millis(50),
                worker_concurrency: 1,
                cpu_threads: 2,
                source_cache_entries: crate::jobs::source_cache::MAX_ENTRIES,
                source_cache_bytes: crate::jobs::source_cache::MAX_BYTES,
            },
            log_format: LogFormat::Text,
        }
    }

    /// Whether the database is PostgreSQL (otherwise SQLite).
    #[must_use]
    pub fn is_postgres(&self) -> bool {
        self.database_url.expose_secret().starts_with("postgres")
    }

    /// A one-setting-per-line summary for the startup log, with secrets redacted.
    #[must_use]
    pub fn summary(&self) -> String {
        let url = redact_url(self.database_url.expose_secret());
        let storage = match &self.storage {
            Storage::Local(p) => format!("local folder {}", p.display()),
            Storage::S3 { bucket, prefix } => format!("s3://{bucket}/{prefix}"),
            Storage::Memory => "memory".into(),
        };
        let tokens = match &self.tokens {
            Tokens::Given(list) => {
                let tenants: Vec<&str> = list.iter().map(|(t, _)| t.as_str()).collect();
                format!("{} token(s) for tenant(s) {}", list.len(), tenants.join(", "))
            }
            Tokens::Generated => {
                format!("generated, in {}", self.data_dir.join("api-token").display())
            }
        };
        let q = &self.queue;
        [
            format!("role = {:?}", self.role),
            format!("listen = {}", self.listen),
            format!("data_dir = {}", self.data_dir.display()),
            format!("database_url = {url}"),
            format!("storage = {storage}"),
            format!("api_tokens = {tokens}"),
            format!(
                "max_part_bytes = {}, max_request_bytes = {}",
                self.upload.max_part_bytes, self.upload.max_request_bytes
            ),
            format!(
                "max_queued_jobs = {}, max_attempts = {}, lease_secs = {}, retry_backoff_secs = {}",
                q.max_queued_jobs,
                q.max_attempts,
                q.lease.as_secs(),
                q.retry_backoff.as_secs()
            ),
            format!(
                "worker = {:?}, worker_concurrency = {}, cpu_threads = {}, poll_interval_ms = {}",
                self.worker_mode,
                q.worker_concurrency,
                q.cpu_threads,
                q.poll_interval.as_millis()
            ),
            format!(
                "source_cache_entries = {}, source_cache_bytes = {}",
                q.source_cache_entries, q.source_cache_bytes
            ),
            format!("log_format = {:?}", self.log_format),
        ]
        .join("\n")
    }
}

/// `sqlite://PATH?mode=rwc` for a database file (created when missing).
#[must_use]
pub fn sqlite_url(path: &Path) -> String {
    format!("sqlite://{}?mode=rwc", path.display())
}

/// Replaces the password of a `scheme://user:password@host` URL with `***`.
fn redact_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else { return url.to_owned() };
    let Some((userinfo, host)) = rest.split_once('@') else { return url.to_owned() };
    match userinfo.split_once(':') {
        Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_owned(),
    }
}

fn parse_storage(s: &str) -> anyhow::Result<Storage> {
    if let Some(rest) = s.strip_prefix("s3://") {
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            bail!("RIGTRANSFER_STORAGE / --storage: {s:?} names no bucket (s3://BUCKET/PREFIX)");
        }
        return Ok(Storage::S3 {
            bucket: bucket.to_owned(),
            prefix: prefix.trim_matches('/').to_owned(),
        });
    }
    if s == "memory" {
        return Ok(Storage::Memory);
    }
    let path = s.strip_prefix("file://").unwrap_or(s);
    if path.is_empty() || s.contains("://") && !s.starts_with("file://") {
        bail!("RIGTRANSFER_STORAGE / --storage: {s:?} is not a folder or s3://BUCKET/PREFIX");
    }
    Ok(Storage::Local(PathBuf::from(path)))
}

fn parse_tokens(list: &str, key: &str) -> anyhow::Result<Vec<(String, SecretString)>> {
    let mut out = Vec::new();
    for (idx, item) in list.split(',').map(str::trim).filter(|s| !s.is_empty()).enumerate() {
        let Some((tenant, token)) = item.split_once(':') else {
            bail!("{key}: entry {} is not tenant:token", idx + 1);
        };
        let tenant = tenant.trim();
        let valid_tenant = !tenant.is_empty()
            && tenant.len() <= 64
            && tenant.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !valid_tenant {
            bail!("{key}: entry {}: tenant names use letters, digits, - and _ only", idx + 1);
        }
        if token.trim().len() < 8 {
            bail!(
                "{key}: entry {} (tenant {tenant}): tokens must have 8 characters or more",
                idx + 1
            );
        }
        out.push((tenant.to_owned(), SecretString::from(token.trim().to_owned())));
    }
    if out.is_empty() {
        bail!("{key}: no tenant:token entries");
    }
    Ok(out)
}

fn num<T>(
    value: Option<String>,
    key: &str,
    default: T,
    range: impl std::ops::RangeBounds<T> + std::fmt::Debug,
) -> anyhow::Result<T>
where
    T: std::str::FromStr + PartialOrd + std::fmt::Display,
{
    let Some(text) = value else { return Ok(default) };
    let v: T = text
        .trim()
        .replace('_', "")
        .parse()
        .map_err(|_| anyhow::anyhow!("{key}: {text:?} is not a whole number"))?;
    if !range.contains(&v) {
        bail!("{key}: {v} is out of range {range:?}");
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(pairs: &[(&str, &str)]) -> RawConfig {
        RawConfig::from_env(pairs.iter().map(|(k, v)| ((*k).to_owned(), (*v).to_owned())))
    }

    #[test]
    fn defaults_put_everything_under_the_data_dir() {
        let cfg = Config::from_raw(raw(&[("RIGTRANSFER_DATA_DIR", "/srv/rt")]), Role::All)
            .expect("defaults are valid");
        assert_eq!(cfg.listen.to_string(), "127.0.0.1:8080");
        assert_eq!(cfg.storage, Storage::Local(PathBuf::from("/srv/rt/blobs")));
        assert_eq!(cfg.database_url.expose_secret(), "sqlite:///srv/rt/rigtransfer.db?mode=rwc");
        assert!(matches!(cfg.tokens, Tokens::Generated));
        assert_eq!(cfg.worker_mode, WorkerMode::Background);
        assert_eq!(cfg.queue.source_cache_entries, 4);
        assert_eq!(cfg.queue.source_cache_bytes, 512 << 20);
        let off = raw(&[("RIGTRANSFER_SOURCE_CACHE_ENTRIES", "0")]);
        let cfg = Config::from_raw(off, Role::All).expect("0 turns the cache off");
        assert_eq!(cfg.queue.source_cache_entries, 0);
    }

    #[test]
    fn flags_win_over_the_environment() {
        let args = ServeArgs {
            listen: Some("0.0.0.0:9000".into()),
            no_worker: true,
            ..ServeArgs::default()
        };
        let raw = raw(&[("RIGTRANSFER_LISTEN", "127.0.0.1:1")]).with_serve_args(&args);
        let cfg = Config::from_raw(raw, Role::Api).expect("valid");
        assert_eq!(cfg.listen.to_string(), "0.0.0.0:9000");
        assert_eq!(cfg.worker_mode, WorkerMode::Off);
    }

    #[test]
    fn bad_values_name_their_key() {
        for (key, value) in [
            ("RIGTRANSFER_LISTEN", "nowhere"),
            ("RIGTRANSFER_MAX_ATTEMPTS", "0"),
            ("RIGTRANSFER_MAX_PART_BYTES", "lots"),
            ("RIGTRANSFER_API_TOKENS", "no-colon"),
            ("RIGTRANSFER_API_TOKENS", "a:short"),
            ("RIGTRANSFER_DATABASE_URL", "mysql://x"),
            ("RIGTRANSFER_STORAGE", "gs://bucket"),
            ("RIGTRANSFER_LOG_FORMAT", "xml"),
            ("RIGTRANSFER_SOURCE_CACHE_ENTRIES", "5000"),
            ("RIGTRANSFER_SOURCE_CACHE_BYTES", "-1"),
        ] {
            let err = Config::from_raw(raw(&[(key, value)]), Role::All)
                .expect_err("invalid value is refused");
            assert!(format!("{err:#}").contains(key), "{key}: {err:#}");
        }
    }

    #[test]
    fn the_summary_hides_secrets() {
        let cfg = Config::from_raw(
            raw(&[
                ("RIGTRANSFER_API_TOKENS", "studio:supersecret-token"),
                ("RIGTRANSFER_DATABASE_URL", "postgres://app:hunter22@db/rt"),
                ("RIGTRANSFER_STORAGE", "s3://bucket/some/prefix/"),
            ]),
            Role::All,
        )
        .expect("valid");
        let text = cfg.summary();
        assert!(!text.contains("supersecret"), "{text}");
        assert!(!text.contains("hunter22"), "{text}");
        assert!(text.contains("postgres://app:***@db/rt"), "{text}");
        assert!(text.contains("s3://bucket/some/prefix"), "{text}");
        assert!(text.contains("studio"), "{text}");
        assert!(cfg.is_postgres());
    }
}
