//! The store contract: one suite of queue semantics, run against SQLite and PostgreSQL.
//!
//! PostgreSQL comes from `TEST_POSTGRES_URL` (a server URL; each test creates and drops a
//! fresh database on it), default `postgres://postgres@127.0.0.1:5432/postgres`. When that
//! variable is unset and no server answers, the PostgreSQL half is reported as skipped on
//! stderr; CI sets the variable, so there it must run.

use std::time::Duration;

use std::collections::HashSet;
use std::sync::{Arc, Mutex};

use futures::future::BoxFuture;
use rigtransfer::store::{Inserted, Lease, NewJob, Outputs, Store};
use sqlx::Executor as _;

const LEASE: Duration = Duration::from_secs(10);

struct Backend {
    store: Store,
    cleanup: Option<(sqlx::PgPool, String)>,
    _dir: Option<tempfile::TempDir>,
}

impl Backend {
    async fn drop_db(self) {
        self.store.close().await;
        if let Some((admin, name)) = self.cleanup {
            let sql = format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)");
            let _ = admin.execute(sqlx::AssertSqlSafe(sql)).await;
        }
    }
}

async fn sqlite() -> Backend {
    let dir = tempfile::tempdir().unwrap();
    let url = rigtransfer::config::sqlite_url(&dir.path().join("t.db"));
    let store = Store::connect(&url.into()).await.unwrap();
    store.migrate().await.unwrap();
    Backend { store, cleanup: None, _dir: Some(dir) }
}

/// A fresh PostgreSQL database, or `None` when no server is configured or answering.
pub(crate) async fn postgres_url() -> Option<(sqlx::PgPool, String, String)> {
    let given = std::env::var("TEST_POSTGRES_URL").ok();
    let server =
        given.clone().unwrap_or_else(|| "postgres://postgres@127.0.0.1:5432/postgres".into());
    let admin = match sqlx::PgPool::connect(&server).await {
        Ok(p) => p,
        Err(e) if given.is_none() => {
            eprintln!(
                "skipped: PostgreSQL half of the store contract (no server at {server}: {e})"
            );
            return None;
        }
        Err(e) => panic!("TEST_POSTGRES_URL={server} does not answer: {e}"),
    };
    let name = format!("rigtransfer_test_{}", uuid::Uuid::new_v4().simple());
    admin.execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}"))).await.unwrap();
    let (prefix, _) = server.rsplit_once('/').unwrap();
    Some((admin, name.clone(), format!("{prefix}/{name}")))
}

async fn postgres() -> Option<Backend> {
    let (admin, name, url) = postgres_url().await?;
    let store = Store::connect(&url.into()).await.unwrap();
    store.migrate().await.unwrap();
    // Migrating twice is a no-op.
    store.migrate().await.unwrap();
    Some(Backend { store, cleanup: Some((admin, name)), _dir: None })
}

/// Runs `case` against every backend available.
macro_rules! contract {
    ($name:ident, $case:ident) => {
        #[tokio::test]
        async fn $name() {
            let b = sqlite().await;
            $case(&b.store).await;
            b.drop_db().await;
            if let Some(b) = postgres().await {
                assert_eq!(b.store.kind(), "postgres");
                $case(&b.store).await;
                b.drop_db().await;
            }
        }
    };
}

fn new_job(id: &str, key: Option<&str>, max_attempts: i64) -> NewJob {
    NewJob {
        id: id.to_owned(),
        tenant: "t".into(),
        inputs: vec![
            ("source".into(), "aa".repeat(32), 10),
            ("target".into(), "bb".repeat(32), 20),
        ],
        options_json: None,
        idempotency_key: key.map(str::to_owned),
        request_hash: "h".into(),
        max_attempts,
    }
}

/// An [`EnsureContent`] for tests whose blobs do not matter.
fn nothing_to_store(_: String) -> BoxFuture<'static, anyhow::Result<()>> {
    Box::pin(async { Ok(()) })
}

async fn insert(store: &Store, id: &str, max_attempts: i64, now: i64) {
    let r =
        store.insert_job(&new_job(id, None, max_attempts), now, &nothing_to_store).await.unwrap();
    assert!(matches!(r, Inserted::Created(_)));
}

fn outputs(tag: &str) -> Outputs {
    Outputs {
        result_key: format!("results/{tag}/result.glb"),
        result_size: 1,
        result_sha256: "r".into(),
        report_key: format!("results/{tag}/report.json"),
        report_size: 1,
        report_sha256: "p".into(),
    }
}

async fn claims_are_exclusive(store: &Store) {
    insert(store, "job_a", 3, 1000).await;
    insert(store, "job_b", 3, 1001).await;
    let (a, b, c) = tokio::join!(
        store.claim("w1", 2000, LEASE),
        store.claim("w2", 2000, LEASE),
        store.claim("w3", 2000, LEASE)
    );
    let mut got: Vec<String> =
        [a, b, c].into_iter().filter_map(|r| r.unwrap()).map(|r| r.id).collect();
    got.sort();
    assert_eq!(got, ["job_a", "job_b"], "each job goes to exactly one worker");
    assert!(store.claim("w4", 2000, LEASE).await.unwrap().is_none());
}
contract!(store_contract_claims_are_exclusive, claims_are_exclusive);

async fn expired_leases_are_requeued_then_failed(store: &Store) {
    insert(store, "job_x", 2, 0).await;
    let first = store.claim("w1", 0, LEASE).await.unwrap().unwrap();
    let l1 = Lease::of(&first);
    assert_eq!(l1.attempt, 1);
    assert!(store.claim("w2", 5_000, LEASE).await.unwrap().is_none(), "lease still held");
    assert_eq!(store.heartbeat(&l1, 9_000, LEASE).await.unwrap(), Some(false));
    // w1 renewed until 19 s; at 20 s it has died.
    let second = store.claim("w2", 20_000, LEASE).await.unwrap().expect("requeued after expiry");
    let l2 = Lease::of(&second);
    assert_eq!((second.id.as_str(), l2.attempt), ("job_x", 2));
    // The stale worker can neither renew nor overwrite the newer attempt.
    assert_eq!(store.heartbeat(&l1, 20_001, LEASE).await.unwrap(), None);
    assert!(!store.complete(&l1, &outputs("stale"), 20_002).await.unwrap());
    assert!(!store.set_progress(&l1, "tps", 0.5, 20_003).await.unwrap());
    assert!(!store.fail(&l1, "io_error", "x", None, 20_004).await.unwrap());
    let row = store.get_job_any("job_x").await.unwrap().unwrap();
    assert_eq!((row.state.as_str(), row.attempts), ("running", 2));
    // w2 dies too; with no attempts left the job fails.
    assert!(store.claim("w3", 40_000, LEASE).await.unwrap().is_none());
    let row = store.get_job_any("job_x").await.unwrap().unwrap();
    assert_eq!(row.state, "failed");
    assert_eq!(row.error_code.as_deref(), Some("worker_lost"));
}
contract!(
    store_contract_expired_leases_are_requeued_then_failed,
    expired_leases_are_requeued_then_failed
);

async fn completion_is_guarded_by_the_attempt(store: &Store) {
    insert(store, "job_c", 3, 0).await;
    let row = store.claim("w1", 0, LEASE).await.unwrap().unwrap();
    let lease = Lease::of(&row);
    assert!(store.set_progress(&lease, "tps", 0.25, 1).await.unwrap());
    assert!(store.complete(&lease, &outputs("1"), 2).await.unwrap());
    let done = store.get_job_any("job_c").await.unwrap().unwrap();
    assert_eq!(done.state, "succeeded");
    assert_eq!(done.result_key.as_deref(), Some("results/1/result.glb"));
    assert_eq!(done.progress, 1.0);
    assert!(!store.complete(&lease, &outputs("2"), 3).await.unwrap(), "completes once");
}
contract!(
    store_contract_completion_is_guarded_by_the_attempt,
    completion_is_guarded_by_the_attempt
);

async fn transient_failures_back_off(store: &Store) {
    insert(store, "job_t", 3, 0).await;
    let row = store.claim("w1", 0, LEASE).await.unwrap().unwrap();
    assert!(store.fail(&Lease::of(&row), "io_error", "disk", Some(5_000), 100).await.unwrap());
    let queued = store.get_job_any("job_t").await.unwrap().unwrap();
    assert_eq!(queued.state, "queued");
    assert_eq!(queued.error_code.as_deref(), Some("io_error"));
    assert!(store.claim("w1", 4_999, LEASE).await.unwrap().is_none(), "backing off");
    let again = store.claim("w1", 5_000, LEASE).await.unwrap().unwrap();
    assert_eq!(again.attempts, 2);
    assert!(store.fail(&Lease::of(&again), "invalid_source", "bad", None, 5_001).await.unwrap());
    let failed = store.get_job_any("job_t").await.unwrap().unwrap();
    assert_eq!(failed.state, "failed");
    assert!(failed.finished_at.is_some());
}
contract!(store_contract_transient_failures_back_off, transient_failures_back_off);

async fn cancellation_is_cooperative(store: &Store) {
    insert(store, "job_q", 3, 0).await;
    insert(store, "job_r", 3, 1).await;
    let running = store.claim("w1", 10, LEASE).await.unwrap().unwrap();
    assert_eq!(running.id, "job_q");
    let q = store.request_cancel("t", "job_r", 20).await.unwrap().unwrap();
    assert_eq!(q.state, "canceled", "a queued job is canceled at once");
    let r = store.request_cancel("t", "job_q", 20).await.unwrap().unwrap();
    assert_eq!((r.state.as_str(), r.cancel_requested), ("running", 1));
    let lease = Lease::of(&running);
    assert_eq!(store.heartbeat(&lease, 30, LEASE).await.unwrap(), Some(true));
    assert!(store.mark_canceled(&lease, 40).await.unwrap());
    assert_eq!(store.get_job_any("job_q").await.unwrap().unwrap().state, "canceled");
    assert!(store.request_cancel("t", "job_q", 50).await.unwrap().is_none());
    assert!(store.request_cancel("other-tenant", "job_r", 50).await.unwrap().is_none());
}
contract!(store_contract_cancellation_is_cooperative, cancellation_is_cooperative);

async fn a_hand_back_keeps_the_attempt(store: &Store) {
    insert(store, "job_h", 1, 0).await;
    let row = store.claim("w1", 0, LEASE).await.unwrap().unwrap();
    assert!(store.release(&Lease::of(&row), 5).await.unwrap());
    let back = store.get_job_any("job_h").await.unwrap().unwrap();
    assert_eq!((back.state.as_str(), back.attempts), ("queued", 0));
    let again = store.claim("w2", 6, LEASE).await.unwrap().unwrap();
    assert_eq!(again.attempts, 1, "max_attempts 1 still allows the real attempt");
}
contract!(store_contract_a_hand_back_keeps_the_attempt, a_hand_back_keeps_the_attempt);

async fn idempotency_keys_are_unique_per_tenant(store: &Store) {
    let first =
        store.insert_job(&new_job("job_1", Some("k"), 3), 0, &nothing_to_store).await.unwrap();
    assert!(matches!(first, Inserted::Created(_)));
    let second =
        store.insert_job(&new_job("job_2", Some("k"), 3), 1, &nothing_to_store).await.unwrap();
    let Inserted::Existing(row) = second else { panic!("expected the existing job") };
    assert_eq!(row.id, "job_1");
    let mut other = new_job("job_3", Some("k"), 3);
    other.tenant = "u".into();
    assert!(matches!(
        store.insert_job(&other, 2, &nothing_to_store).await.unwrap(),
        Inserted::Created(_)
    ));
    let inputs = store.job_inputs("job_1").await.unwrap();
    assert_eq!(inputs.len(), 2);
    assert!(store.get_job("u", "job_1").await.unwrap().is_none(), "tenants are isolated");
}
contract!(
    store_contract_idempotency_keys_are_unique_per_tenant,
    idempotency_keys_are_unique_per_tenant
);

async fn listing_pages_newest_first(store: &Store) {
    for (i, id) in ["job_p1", "job_p2", "job_p3"].iter().enumerate() {
        insert(store, id, 3, i64::try_from(i).unwrap() * 10).await;
    }
    let page = store.list_jobs("t", None, None, 2).await.unwrap();
    let ids: Vec<&str> = page.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, ["job_p3", "job_p2"]);
    let last = page.last().unwrap();
    let rest = store.list_jobs("t", None, Some((last.created_at, &last.id)), 2).await.unwrap();
    assert_eq!(rest.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(), ["job_p1"]);
    store.request_cancel("t", "job_p2", 100).await.unwrap();
    let canceled = store.list_jobs("t", Some("canceled"), None, 10).await.unwrap();
    assert_eq!(canceled.len(), 1);
    let counts = store.counts_by_state().await.unwrap();
    assert!(counts.contains(&("queued".to_owned(), 2)), "{counts:?}");
    assert_eq!(store.count_queued().await.unwrap(), 2);
}
contract!(store_contract_listing_pages_newest_first, listing_pages_newest_first);

async fn only_finished_jobs_are_deleted(store: &Store) {
    insert(store, "job_d", 3, 0).await;
    assert!(store.delete_finished_job("t", "job_d").await.unwrap().is_none());
    store.request_cancel("t", "job_d", 1).await.unwrap();
    let (row, inputs) = store.delete_finished_job("t", "job_d").await.unwrap().unwrap();
    assert_eq!(row.id, "job_d");
    assert_eq!(inputs.len(), 2);
    let deleted = Mutex::new(Vec::new());
    let delete = |sha: &str| {
        deleted.lock().unwrap().push(sha.to_owned());
        async { Ok(()) }
    };
    let aa = "aa".repeat(32);
    store.insert_asset("t", &aa, 10, 2, &nothing_to_store).await.unwrap();
    assert!(!store.release_content(&aa, || delete(&aa)).await.unwrap(), "an asset keeps it");
    insert(store, "job_e", 3, 3).await;
    let bb = "bb".repeat(32);
    assert!(!store.release_content(&bb, || delete(&bb)).await.unwrap(), "job_e refers to it");
    store.request_cancel("t", "job_e", 4).await.unwrap();
    store.delete_finished_job("t", "job_e").await.unwrap().unwrap();
    assert!(store.release_content(&bb, || delete(&bb)).await.unwrap());
    assert_eq!(
        *deleted.lock().unwrap(),
        std::slice::from_ref(&bb),
        "only unreferenced content goes"
    );
    let failing = store.release_content(&bb, || async { anyhow::bail!("store refused") }).await;
    assert!(failing.is_err(), "a failed blob delete is reported");
}
contract!(store_contract_only_finished_jobs_are_deleted, only_finished_jobs_are_deleted);

/// A submission that arrives while a delete of the same content holds the content's lock
/// waits for it, then finds the blob gone and writes it again before referring to it.
async fn a_submission_racing_a_delete_keeps_its_blob(store: &Store) {
    let blobs = Arc::new(Mutex::new(HashSet::from(["aa".repeat(32), "bb".repeat(32)])));
    let rewritten = Arc::new(Mutex::new(Vec::new()));
    let (inside_tx, inside_rx) = tokio::sync::oneshot::channel::<()>();
    let (go_tx, go_rx) = tokio::sync::oneshot::channel::<()>();
    let aa = "aa".repeat(32);
    let deleter = {
        let blobs = Arc::clone(&blobs);
        let aa = aa.clone();
        async move {
            let key = aa.clone();
            store
                .release_content(&aa, move || async move {
                    inside_tx.send(()).unwrap();
                    go_rx.await.unwrap();
                    blobs.lock().unwrap().remove(&key);
                    Ok(())
                })
                .await
        }
    };
    let ensure = {
        let (blobs, rewritten) = (Arc::clone(&blobs), Arc::clone(&rewritten));
        move |sha: String| -> BoxFuture<'static, anyhow::Result<()>> {
            let (blobs, rewritten) = (Arc::clone(&blobs), Arc::clone(&rewritten));
            Box::pin(async move {
                if blobs.lock().unwrap().insert(sha.clone()) {
                    rewritten.lock().unwrap().push(sha);
                }
                Ok(())
            })
        }
    };
    let job = new_job("job_r", None, 3);
    let submitter = async {
        inside_rx.await.unwrap();
        let insert = store.insert_job(&job, 0, &ensure);
        tokio::pin!(insert);
        let early = tokio::time::timeout(Duration::from_millis(300), &mut insert).await;
        assert!(early.is_err(), "the submission waits while the delete holds the lock");
        go_tx.send(()).unwrap();
        insert.await
    };
    let (released, inserted) = tokio::join!(deleter, submitter);
    assert!(released.unwrap(), "nothing referred to the content when the delete looked");
    assert!(matches!(inserted.unwrap(), Inserted::Created(_)));
    assert_eq!(
        *rewritten.lock().unwrap(),
        std::slice::from_ref(&aa),
        "the removed blob was written again"
    );
    assert!(blobs.lock().unwrap().contains(&aa));
    let refs = store.release_content(&aa, || async { anyhow::bail!("must not delete") }).await;
    assert!(!refs.unwrap(), "the new job now keeps the content");
}
contract!(
    store_contract_a_submission_racing_a_delete_keeps_its_blob,
    a_submission_racing_a_delete_keeps_its_blob
);
