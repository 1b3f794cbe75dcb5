//! The job database: jobs, their inputs and uploaded assets, on SQLite (the embedded
//! default) or PostgreSQL (`postgres://`, for several API and worker nodes).
//!
//! Both backends run the same SQL text: sqlx's SQLite driver accepts PostgreSQL's `$N`
//! placeholders, nullable parameters are written `CAST($N AS TYPE)`, and every integer is
//! a 64-bit `BIGINT`/`INTEGER`, so one [`JobRow`] decodes from either. The `with_pool!`
//! macro instantiates each method's body once per backend, so each is checked and compiled
//! against its own driver (runtime `query_as`, no compile-time database). The one place the
//! backends differ is the claim ([`sqlite`] and [`postgres`] hold it).
//!
//! Invariants:
//! - every write by a worker names its lease (`job id`, `attempt`, `owner`) and changes
//!   nothing when the lease has moved on, so a stale worker cannot overwrite a newer
//!   attempt;
//! - times are passed in (`now`, milliseconds since the epoch), so the queue's behaviour
//!   over time is testable without waiting on a clock.

pub mod postgres;
pub mod sqlite;

use std::str::FromStr as _;
use std::time::Duration;

use anyhow::Context as _;
use secrecy::{ExposeSecret as _, SecretString};
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::postgres::PgPoolOptions;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{PgPool, SqlSafeStr as _, SqlitePool};

/// A job as stored.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobRow {
    pub id: String,
    pub tenant: String,
    pub state: String,
    pub created_at: i64,
    pub updated_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub run_after: i64,
    pub attempts: i64,
    pub max_attempts: i64,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    pub cancel_requested: i64,
    pub stage: Option<String>,
    pub progress: f64,
    pub error_code: Option<String>,
    pub error_detail: Option<String>,
    pub options_json: Option<String>,
    pub idempotency_key: Option<String>,
    pub request_hash: String,
    pub result_key: Option<String>,
    pub result_size: Option<i64>,
    pub result_sha256: Option<String>,
    pub report_key: Option<String>,
    pub report_size: Option<i64>,
    pub report_sha256: Option<String>,
}

/// One input file of a job, by content hash.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct InputRow {
    pub job_id: String,
    pub role: String,
    pub sha256: String,
    pub size: i64,
}

/// An uploaded asset, owned by one tenant.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct AssetRow {
    pub tenant: String,
    pub sha256: String,
    pub size: i64,
    pub created_at: i64,
}

/// A job to insert.
#[derive(Debug, Clone)]
pub struct NewJob {
    pub id: String,
    pub tenant: String,
    /// `(role, sha256, size)` of each input file.
    pub inputs: Vec<(String, String, i64)>,
    pub options_json: Option<String>,
    pub idempotency_key: Option<String>,
    pub request_hash: String,
    pub max_attempts: i64,
}

/// What [`Store::insert_job`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Inserted {
    /// A new job.
    Created(JobRow),
    /// The tenant already has a job with this idempotency key (compare `request_hash`).
    Existing(JobRow),
}

/// Which attempt of which job a worker holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    pub job_id: String,
    pub attempt: i64,
    pub owner: String,
}

impl Lease {
    /// The lease that a freshly claimed row carries.
    #[must_use]
    pub fn of(row: &JobRow) -> Self {
        Self {
            job_id: row.id.clone(),
            attempt: row.attempts,
            owner: row.lease_owner.clone().unwrap_or_default(),
        }
    }
}

/// The outputs of a successful attempt.
#[derive(Debug, Clone)]
pub struct Outputs {
    pub result_key: String,
    pub result_size: i64,
    pub result_sha256: String,
    pub report_key: String,
    pub report_size: i64,
    pub report_sha256: String,
}

/// What [`Store::reap_expired`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Reaped {
    pub requeued: u64,
    pub failed: u64,
    pub canceled: u64,
}

#[derive(Debug, Clone)]
enum Backend {
    Sqlite(SqlitePool),
    Postgres(PgPool),
}

/// The job database.
#[derive(Debug, Clone)]
pub struct Store {
    backend: Backend,
}

/// Runs `$body` with `$pool` bound to the backend's pool, compiled once per backend.
macro_rules! with_pool {
    ($self:expr, $pool:ident => $body:expr) => {
        match &$self.backend {
            Backend::Sqlite($pool) => $body,
            Backend::Postgres($pool) => $body,
        }
    };
}

/// Takes the lock on a content's row (creating the row when missing): an upsert, because
/// it locks on both backends (on SQLite, any write takes the database's write lock).
const LOCK_CONTENT: &str = "INSERT INTO contents (sha256) VALUES ($1) \
     ON CONFLICT (sha256) DO UPDATE SET sha256 = excluded.sha256";

/// Makes sure content `sha256` (the argument) is in the blob store, writing it again when
/// it is missing. [`Store::insert_job`] and [`Store::insert_asset`] call it while holding the
/// content's row lock, after any delete that held the lock first has removed the blob, and
/// before any later delete can look: so a reference is only ever recorded to a blob that
/// exists. Content the caller cannot rewrite (an asset reference) needs no action: an
/// asset's own row keeps it from being deleted.
pub type EnsureContent<'a> =
    dyn Fn(String) -> futures::future::BoxFuture<'a, anyhow::Result<()>> + Send + Sync + 'a;

fn is_unique_violation(e: &anyhow::Error) -> bool {
    e.downcast_ref::<sqlx::Error>()
        .and_then(sqlx::Error::as_database_error)
        .is_some_and(sqlx::error::DatabaseError::is_unique_violation)
}

const JOB_BY_TENANT: &str = "SELECT * FROM jobs WHERE tenant = $1 AND id = $2";

impl Store {
    /// Connects to `url` (`sqlite:` or `postgres://`), creating an SQLite file when missing.
    ///
    /// # Errors
    /// The URL is malformed or the database cannot be reached.
    pub async fn connect(url: &SecretString) -> anyhow::Result<Self> {
        let url = url.expose_secret();
        let backend = if url.starts_with("postgres") {
            let pool = PgPoolOptions::new()
                .max_connections(16)
                .acquire_timeout(Duration::from_secs(10))
                .connect(url)
                .await
                .context("connecting to PostgreSQL")?;
            Backend::Postgres(pool)
        } else {
            let opts = SqliteConnectOptions::from_str(url)
                .context("parsing the SQLite database URL")?
                .create_if_missing(true)
                .journal_mode(SqliteJournalMode::Wal)
                .synchronous(SqliteSynchronous::Full)
                .busy_timeout(Duration::from_secs(10))
                .foreign_keys(true);
            let pool = SqlitePoolOptions::new()
                .max_connections(8)
                .connect_with(opts)
                .await
                .context("opening the SQLite database")?;
            Backend::Sqlite(pool)
        };
        Ok(Self { backend })
    }

    /// The PostgreSQL pool, when this store is on PostgreSQL (for the signal relay).
    #[must_use]
    pub fn postgres_pool(&self) -> Option<PgPool> {
        match &self.backend {
            Backend::Postgres(pool) => Some(pool.clone()),
            Backend::Sqlite(_) => None,
        }
    }

    /// `sqlite` or `postgres`.
    #[must_use]
    pub fn kind(&self) -> &'static str {
        match self.backend {
            Backend::Sqlite(_) => "sqlite",
            Backend::Postgres(_) => "postgres",
        }
    }

    /// Applies the migrations of `migrations/<backend>/` that have not run yet.
    ///
    /// # Errors
    /// A migration fails, or the database has migrations this build does not know.
    pub async fn migrate(&self) -> anyhow::Result<()> {
        let steps: [(i64, &str, &'static str); 2] = match self.backend {
            Backend::Sqlite(_) => [
                (1, "jobs", include_str!("../../migrations/sqlite/0001_jobs.sql")),
                (2, "contents", include_str!("../../migrations/sqlite/0002_contents.sql")),
            ],
            Backend::Postgres(_) => [
                (1, "jobs", include_str!("../../migrations/postgres/0001_jobs.sql")),
                (2, "contents", include_str!("../../migrations/postgres/0002_contents.sql")),
            ],
        };
        let migrator = Migrator::with_migrations(
            steps
                .into_iter()
                .map(|(version, name, sql)| {
                    Migration::new(
                        version,
                        name.into(),
                        MigrationType::Simple,
                        sql.into_sql_str(),
                        false,
                    )
                })
                .collect(),
        );
        with_pool!(self, pool => migrator.run(pool).await).context("running the migrations")?;
        Ok(())
    }

    /// Checks that the database answers (for `/readyz`).
    ///
    /// # Errors
    /// The database cannot be reached.
    pub async fn ping(&self) -> anyhow::Result<()> {
        with_pool!(self, pool => sqlx::query("SELECT 1").execute(pool).await.map(|_| ()))
            .context("pinging the database")
    }

    /// Closes the pool (at shutdown).
    pub async fn close(&self) {
        with_pool!(self, pool => pool.close().await);
    }

    /// Records that `tenant` uploaded content `sha256`; answers the asset and whether it is
    /// new for this tenant. `ensure` runs while the content's row is locked (see
    /// [`EnsureContent`]).
    ///
    /// # Errors
    /// The database fails, or `ensure` does.
    pub async fn insert_asset(
        &self,
        tenant: &str,
        sha256: &str,
        size: i64,
        now: i64,
        ensure: &EnsureContent<'_>,
    ) -> anyhow::Result<(AssetRow, bool)> {
        let inserted = with_pool!(self, pool => async {
            let mut tx = pool.begin().await?;
            sqlx::query(LOCK_CONTENT).bind(sha256).execute(&mut *tx).await?;
            ensure(sha256.to_owned()).await?;
            let n = sqlx::query(
                "INSERT INTO assets (tenant, sha256, size, created_at) VALUES ($1, $2, $3, $4) \
                 ON CONFLICT (tenant, sha256) DO NOTHING",
            )
            .bind(tenant)
            .bind(sha256)
            .bind(size)
            .bind(now)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            tx.commit().await?;
            Ok::<_, anyhow::Error>(n)
        }
        .await)
        .with_context(|| format!("recording asset {sha256}"))?;
        let row = self
            .get_asset(tenant, sha256)
            .await?
            .with_context(|| format!("asset {sha256} vanished after insert"))?;
        Ok((row, inserted == 1))
    }

    /// The tenant's asset with content `sha256`.
    ///
    /// # Errors
    /// The database fails.
    pub async fn get_asset(&self, tenant: &str, sha256: &str) -> anyhow::Result<Option<AssetRow>> {
        with_pool!(self, pool => sqlx::query_as::<_, AssetRow>(
            "SELECT * FROM assets WHERE tenant = $1 AND sha256 = $2",
        )
        .bind(tenant)
        .bind(sha256)
        .fetch_optional(pool)
        .await)
        .with_context(|| format!("loading asset {sha256}"))
    }

    /// Inserts a job and its inputs in one transaction, or answers the tenant's existing job
    /// with the same idempotency key. Each input's content row is locked (in hash order, so
    /// two submissions cannot deadlock) and `ensure` runs for it before the job refers to
    /// it (see [`EnsureContent`]).
    ///
    /// # Errors
    /// The database fails, or `ensure` does.
    pub async fn insert_job(
        &self,
        job: &NewJob,
        now: i64,
        ensure: &EnsureContent<'_>,
    ) -> anyhow::Result<Inserted> {
        if let Some(key) = &job.idempotency_key
            && let Some(existing) = self.job_by_idempotency_key(&job.tenant, key).await?
        {
            return Ok(Inserted::Existing(existing));
        }
        let mut contents: Vec<&str> = job.inputs.iter().map(|(_, sha, _)| sha.as_str()).collect();
        contents.sort_unstable();
        contents.dedup();
        let result = with_pool!(self, pool => async {
            let mut tx = pool.begin().await?;
            for sha256 in &contents {
                sqlx::query(LOCK_CONTENT).bind(sha256).execute(&mut *tx).await?;
                ensure((*sha256).to_owned()).await?;
            }
            let row = sqlx::query_as::<_, JobRow>(
                "INSERT INTO jobs (id, tenant, state, created_at, updated_at, run_after, \
                 max_attempts, options_json, idempotency_key, request_hash) \
                 VALUES ($1, $2, 'queued', $3, $3, $3, $4, $5, $6, $7) RETURNING *",
            )
            .bind(&job.id)
            .bind(&job.tenant)
            .bind(now)
            .bind(job.max_attempts)
            .bind(&job.options_json)
            .bind(&job.idempotency_key)
            .bind(&job.request_hash)
            .fetch_one(&mut *tx)
            .await?;
            for (role, sha256, size) in &job.inputs {
                sqlx::query(
                    "INSERT INTO job_inputs (job_id, role, sha256, size) VALUES ($1, $2, $3, $4)",
                )
                .bind(&job.id)
                .bind(role)
                .bind(sha256)
                .bind(size)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
            Ok::<_, anyhow::Error>(row)
        }
        .await);
        match result {
            Ok(row) => Ok(Inserted::Created(row)),
            Err(e) if is_unique_violation(&e) => {
                // A concurrent request with the same idempotency key won the race.
                let key = job.idempotency_key.as_deref().unwrap_or_default();
                let existing = self
                    .job_by_idempotency_key(&job.tenant, key)
                    .await?
                    .with_context(|| format!("job {} collided with a job that vanished", job.id))?;
                Ok(Inserted::Existing(existing))
            }
            Err(e) => Err(e).with_context(|| format!("inserting job {}", job.id)),
        }
    }

    /// The tenant's job with idempotency key `key`.
    ///
    /// # Errors
    /// The database fails.
    pub async fn job_by_idempotency_key(
        &self,
        tenant: &str,
        key: &str,
    ) -> anyhow::Result<Option<JobRow>> {
        with_pool!(self, pool => sqlx::query_as::<_, JobRow>(
            "SELECT * FROM jobs WHERE tenant = $1 AND idempotency_key = $2",
        )
        .bind(tenant)
        .bind(key)
        .fetch_optional(pool)
        .await)
        .context("looking up an idempotency key")
    }

    /// The tenant's job `id`.
    ///
    /// # Errors
    /// The database fails.
    pub async fn get_job(&self, tenant: &str, id: &str) -> anyhow::Result<Option<JobRow>> {
        with_pool!(self, pool => sqlx::query_as::<_, JobRow>(JOB_BY_TENANT)
            .bind(tenant)
            .bind(id)
            .fetch_optional(pool)
            .await)
        .with_context(|| format!("loading job {id}"))
    }

    /// Job `id`, whoever owns it (workers).
    ///
    /// # Errors
    /// The database fails.
    pub async fn get_job_any(&self, id: &str) -> anyhow::Result<Option<JobRow>> {
        with_pool!(self, pool => sqlx::query_as::<_, JobRow>("SELECT * FROM jobs WHERE id = $1")
            .bind(id)
            .fetch_optional(pool)
            .await)
        .with_context(|| format!("loading job {id}"))
    }

    /// The inputs of job `id`.
    ///
    /// # Errors
    /// The database fails.
    pub async fn job_inputs(&self, id: &str) -> anyhow::Result<Vec<InputRow>> {
        with_pool!(self, pool => sqlx::query_as::<_, InputRow>(
            "SELECT * FROM job_inputs WHERE job_id = $1 ORDER BY role",
        )
        .bind(id)
        .fetch_all(pool)
        .await)
        .with_context(|| format!("loading the inputs of job {id}"))
    }

    /// The tenant's jobs, newest first, optionally in one state, strictly after the cursor
    /// `(created_at, id)` of the previous page's last job.
    ///
    /// # Errors
    /// The database fails.
    pub async fn list_jobs(
        &self,
        tenant: &str,
        state: Option<&str>,
        after: Option<(i64, &str)>,
        limit: i64,
    ) -> anyhow::Result<Vec<JobRow>> {
        let (after_created, after_id) = after.map_or((None, None), |(c, i)| (Some(c), Some(i)));
        with_pool!(self, pool => sqlx::query_as::<_, JobRow>(
            "SELECT * FROM jobs WHERE tenant = $1 \
             AND (CAST($2 AS TEXT) IS NULL OR state = $2) \
             AND (CAST($3 AS BIGINT) IS NULL OR created_at < $3 \
                  OR (created_at = $3 AND id < CAST($4 AS TEXT))) \
             ORDER BY created_at DESC, id DESC LIMIT $5",
        )
        .bind(tenant)
        .bind(state)
        .bind(after_created)
        .bind(after_id)
        .bind(limit)
        .fetch_all(pool)
        .await)
        .context("listing jobs")
    }

    /// Number of jobs in each state, over all tenants.
    ///
    /// # Errors
    /// The database fails.
    pub async fn counts_by_state(&self) -> anyhow::Result<Vec<(String, i64)>> {
        with_pool!(self, pool => sqlx::query_as::<_, (String, i64)>(
            "SELECT state, COUNT(*) FROM jobs GROUP BY state",
        )
        .fetch_all(pool)
        .await)
        .context("counting jobs by state")
    }

    /// Number of queued jobs, over all tenants.
    ///
    /// # Errors
    /// The database fails.
    pub async fn count_queued(&self) -> anyhow::Result<i64> {
        with_pool!(self, pool => sqlx::query_as::<_, (i64,)>(
            "SELECT COUNT(*) FROM jobs WHERE state = 'queued'",
        )
        .fetch_one(pool)
        .await
        .map(|(n,)| n))
        .context("counting queued jobs")
    }

    /// Cancels the tenant's job: a queued one at once, a running one by setting its flag
    /// (the worker stops at the next stage). Answers the job afterwards, or `None` when it
    /// is not queued or running.
    ///
    /// # Errors
    /// The database fails.
    pub async fn request_cancel(
        &self,
        tenant: &str,
        id: &str,
        now: i64,
    ) -> anyhow::Result<Option<JobRow>> {
        with_pool!(self, pool => sqlx::query_as::<_, JobRow>(
            "UPDATE jobs SET \
               cancel_requested = 1, \
               finished_at = CASE WHEN state = 'queued' THEN $3 ELSE finished_at END, \
               state = CASE WHEN state = 'queued' THEN 'canceled' ELSE state END, \
               updated_at = $3 \
             WHERE tenant = $1 AND id = $2 AND state IN ('queued', 'running') RETURNING *",
        )
        .bind(tenant)
        .bind(id)
        .bind(now)
        .fetch_optional(pool)
        .await)
        .with_context(|| format!("canceling job {id}"))
    }

    /// Deletes the tenant's finished job and its input records in one transaction; answers
    /// the deleted row and inputs, or `None` when there is no such finished job.
    ///
    /// # Errors
    /// The database fails.
    pub async fn delete_finished_job(
        &self,
        tenant: &str,
        id: &str,
    ) -> anyhow::Result<Option<(JobRow, Vec<InputRow>)>> {
        with_pool!(self, pool => async {
            let mut tx = pool.begin().await?;
            let row = sqlx::query_as::<_, JobRow>(
                "DELETE FROM jobs WHERE tenant = $1 AND id = $2 \
                 AND state IN ('succeeded', 'failed', 'canceled') RETURNING *",
            )
            .bind(tenant)
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
            let Some(row) = row else { return Ok(None) };
            let inputs = sqlx::query_as::<_, InputRow>(
                "DELETE FROM job_inputs WHERE job_id = $1 RETURNING *",
            )
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok::<_, sqlx::Error>(Some((row, inputs)))
        }
        .await)
        .with_context(|| format!("deleting job {id}"))
    }

    /// Removes content `sha256` with `delete_blob` when no job or asset refers to it any
    /// more; answers whether it did. The content's row stays locked from the reference
    /// check until the blob is gone, so a concurrent submission of the same bytes waits and
    /// then finds (and rewrites) the missing blob instead of referring to it.
    ///
    /// # Errors
    /// The database fails, or `delete_blob` does (then nothing is removed from the database).
    pub async fn release_content<F, Fut>(
        &self,
        sha256: &str,
        delete_blob: F,
    ) -> anyhow::Result<bool>
    where
        F: FnOnce() -> Fut,
        Fut: Future<Output = anyhow::Result<()>>,
    {
        with_pool!(self, pool => async {
            let mut tx = pool.begin().await?;
            sqlx::query(LOCK_CONTENT).bind(sha256).execute(&mut *tx).await?;
            let (refs,) = sqlx::query_as::<_, (i64,)>(
                "SELECT (SELECT COUNT(*) FROM job_inputs WHERE sha256 = $1) \
                      + (SELECT COUNT(*) FROM assets WHERE sha256 = $1)",
            )
            .bind(sha256)
            .fetch_one(&mut *tx)
            .await?;
            if refs > 0 {
                tx.commit().await?;
                return Ok(false);
            }
            delete_blob().await?;
            sqlx::query("DELETE FROM contents WHERE sha256 = $1")
                .bind(sha256)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok::<_, anyhow::Error>(true)
        }
        .await)
        .with_context(|| format!("releasing content {sha256}"))
    }

    /// Settles running jobs whose lease expired before `now` (their worker died): canceled
    /// if cancellation was asked, failed when no attempts are left, requeued otherwise.
    ///
    /// # Errors
    /// The database fails.
    pub async fn reap_expired(&self, now: i64) -> anyhow::Result<Reaped> {
        let canceled_sql = "UPDATE jobs SET state = 'canceled', finished_at = $1, updated_at = $1, \
             lease_owner = NULL, lease_expires_at = NULL \
             WHERE state = 'running' AND lease_expires_at < $1 AND cancel_requested = 1";
        let failed_sql = "UPDATE jobs SET state = 'failed', finished_at = $1, updated_at = $1, \
             lease_owner = NULL, lease_expires_at = NULL, error_code = 'worker_lost', \
             error_detail = 'the worker running the last attempt stopped responding, and no attempts are left' \
             WHERE state = 'running' AND lease_expires_at < $1 AND attempts >= max_attempts";
        let requeued_sql = "UPDATE jobs SET state = 'queued', run_after = $1, updated_at = $1, \
             lease_owner = NULL, lease_expires_at = NULL, stage = NULL, progress = 0 \
             WHERE state = 'running' AND lease_expires_at < $1";
        let run = |sql: &'static str| async move {
            with_pool!(self, pool => sqlx::query(sql)
                .bind(now)
                .execute(pool)
                .await
                .map(|r| r.rows_affected()))
            .context("settling expired leases")
        };
        let canceled = run(canceled_sql).await?;
        let failed = run(failed_sql).await?;
        let requeued = run(requeued_sql).await?;
        Ok(Reaped { requeued, failed, canceled })
    }

    /// Ends every lease now: at the start of the embedded single-process service (SQLite,
    /// API and worker in one process), any job still `running` belonged to a process that
    /// died, so it is settled at once instead of after its lease. Answers how many.
    ///
    /// # Errors
    /// The database fails.
    pub async fn expire_all_leases(&self, now: i64) -> anyhow::Result<u64> {
        with_pool!(self, pool => sqlx::query(
            "UPDATE jobs SET lease_expires_at = $1 - 1 WHERE state = 'running'",
        )
        .bind(now)
        .execute(pool)
        .await
        .map(|r| r.rows_affected()))
        .context("expiring the leases of a previous run")
    }

    /// Claims the oldest runnable queued job for `owner` until `now + lease`, after settling
    /// expired leases. At most one worker gets a given attempt.
    ///
    /// # Errors
    /// The database fails.
    pub async fn claim(
        &self,
        owner: &str,
        now: i64,
        lease: Duration,
    ) -> anyhow::Result<Option<JobRow>> {
        self.reap_expired(now).await?;
        let expires = now + i64::try_from(lease.as_millis()).unwrap_or(i64::MAX / 2);
        let sql = match self.backend {
            Backend::Sqlite(_) => sqlite::CLAIM,
            Backend::Postgres(_) => postgres::CLAIM,
        };
        with_pool!(self, pool => sqlx::query_as::<_, JobRow>(sql)
            .bind(owner)
            .bind(expires)
            .bind(now)
            .fetch_optional(pool)
            .await)
        .context("claiming a job")
    }

    /// Extends the lease to `now + lease`. Answers whether cancellation was asked, or
    /// `None` when the lease is no longer this worker's.
    ///
    /// # Errors
    /// The database fails.
    pub async fn heartbeat(
        &self,
        l: &Lease,
        now: i64,
        lease: Duration,
    ) -> anyhow::Result<Option<bool>> {
        let expires = now + i64::try_from(lease.as_millis()).unwrap_or(i64::MAX / 2);
        with_pool!(self, pool => sqlx::query_as::<_, (i64,)>(
            "UPDATE jobs SET lease_expires_at = $1 \
             WHERE id = $2 AND attempts = $3 AND lease_owner = $4 AND state = 'running' \
             RETURNING cancel_requested",
        )
        .bind(expires)
        .bind(&l.job_id)
        .bind(l.attempt)
        .bind(&l.owner)
        .fetch_optional(pool)
        .await
        .map(|r| r.map(|(c,)| c != 0)))
        .with_context(|| format!("renewing the lease on job {}", l.job_id))
    }

    /// Records progress; answers false when the lease is no longer this worker's.
    ///
    /// # Errors
    /// The database fails.
    pub async fn set_progress(
        &self,
        l: &Lease,
        stage: &str,
        fraction: f64,
        now: i64,
    ) -> anyhow::Result<bool> {
        let n = with_pool!(self, pool => sqlx::query(
            "UPDATE jobs SET stage = $4, progress = $5, updated_at = $6 \
             WHERE id = $1 AND attempts = $2 AND lease_owner = $3 AND state = 'running'",
        )
        .bind(&l.job_id)
        .bind(l.attempt)
        .bind(&l.owner)
        .bind(stage)
        .bind(fraction)
        .bind(now)
        .execute(pool)
        .await
        .map(|r| r.rows_affected()))
        .with_context(|| format!("recording the progress of job {}", l.job_id))?;
        Ok(n == 1)
    }

    /// Marks the attempt succeeded with its outputs, in one transaction; answers false (and
    /// changes nothing) when the lease is no longer this worker's.
    ///
    /// # Errors
    /// The database fails.
    pub async fn complete(&self, l: &Lease, out: &Outputs, now: i64) -> anyhow::Result<bool> {
        let n = with_pool!(self, pool => async {
            let mut tx = pool.begin().await?;
            let n = sqlx::query(
                "UPDATE jobs SET state = 'succeeded', finished_at = $4, updated_at = $4, \
                 stage = 'done', progress = 1, lease_owner = NULL, lease_expires_at = NULL, \
                 error_code = NULL, error_detail = NULL, \
                 result_key = $5, result_size = $6, result_sha256 = $7, \
                 report_key = $8, report_size = $9, report_sha256 = $10 \
                 WHERE id = $1 AND attempts = $2 AND lease_owner = $3 AND state = 'running'",
            )
            .bind(&l.job_id)
            .bind(l.attempt)
            .bind(&l.owner)
            .bind(now)
            .bind(&out.result_key)
            .bind(out.result_size)
            .bind(&out.result_sha256)
            .bind(&out.report_key)
            .bind(out.report_size)
            .bind(&out.report_sha256)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            tx.commit().await?;
            Ok::<_, sqlx::Error>(n)
        }
        .await)
        .with_context(|| format!("completing job {}", l.job_id))?;
        Ok(n == 1)
    }

    /// Ends the attempt with an error: requeued at `retry_at` when given, failed otherwise.
    /// Answers false when the lease is no longer this worker's.
    ///
    /// # Errors
    /// The database fails.
    pub async fn fail(
        &self,
        l: &Lease,
        code: &str,
        detail: &str,
        retry_at: Option<i64>,
        now: i64,
    ) -> anyhow::Result<bool> {
        let n = with_pool!(self, pool => sqlx::query(
            "UPDATE jobs SET \
               state = CASE WHEN CAST($6 AS BIGINT) IS NULL THEN 'failed' ELSE 'queued' END, \
               finished_at = CASE WHEN CAST($6 AS BIGINT) IS NULL THEN $7 ELSE NULL END, \
               run_after = COALESCE(CAST($6 AS BIGINT), run_after), \
               updated_at = $7, error_code = $4, error_detail = $5, \
               lease_owner = NULL, lease_expires_at = NULL \
             WHERE id = $1 AND attempts = $2 AND lease_owner = $3 AND state = 'running'",
        )
        .bind(&l.job_id)
        .bind(l.attempt)
        .bind(&l.owner)
        .bind(code)
        .bind(detail)
        .bind(retry_at)
        .bind(now)
        .execute(pool)
        .await
        .map(|r| r.rows_affected()))
        .with_context(|| format!("failing job {}", l.job_id))?;
        Ok(n == 1)
    }

    /// Marks the attempt canceled (the engine stopped on the flag).
    ///
    /// # Errors
    /// The database fails.
    pub async fn mark_canceled(&self, l: &Lease, now: i64) -> anyhow::Result<bool> {
        self.lease_update(
            l,
            "UPDATE jobs SET state = 'canceled', finished_at = $4, updated_at = $4, \
             lease_owner = NULL, lease_expires_at = NULL \
             WHERE id = $1 AND attempts = $2 AND lease_owner = $3 AND state = 'running'",
            now,
        )
        .await
    }

    /// Hands a running job back to the queue without using up its attempt (graceful
    /// shutdown).
    ///
    /// # Errors
    /// The database fails.
    pub async fn release(&self, l: &Lease, now: i64) -> anyhow::Result<bool> {
        self.lease_update(
            l,
            "UPDATE jobs SET state = 'queued', attempts = attempts - 1, run_after = $4, \
             updated_at = $4, stage = NULL, progress = 0, \
             lease_owner = NULL, lease_expires_at = NULL \
             WHERE id = $1 AND attempts = $2 AND lease_owner = $3 AND state = 'running'",
            now,
        )
        .await
    }

    /// Runs one lease-guarded update whose parameters are `$1..$3` = the lease, `$4` = now.
    async fn lease_update(&self, l: &Lease, sql: &'static str, now: i64) -> anyhow::Result<bool> {
        let n = with_pool!(self, pool => sqlx::query(sql)
            .bind(&l.job_id)
            .bind(l.attempt)
            .bind(&l.owner)
            .bind(now)
            .execute(pool)
            .await
            .map(|r| r.rows_affected()))
        .with_context(|| format!("updating job {}", l.job_id))?;
        Ok(n == 1)
    }
}
