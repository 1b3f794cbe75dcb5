//! The real binary: `kill -9` in the middle of a job and restart; SIGTERM hands running jobs
//! back. Each wait is bounded by events from the server, not by a clock.

use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use futures::StreamExt as _;

use crate::helpers::{Parts, TOKEN_A};

pub(crate) struct Server {
    pub child: Child,
    pub base: String,
}

/// Starts `rigtransfer serve` on a random port over `dir`; answers once it listens.
fn serve(dir: &Path, extra: &[&str]) -> Server {
    let mut args = vec!["serve", "--listen", "127.0.0.1:0", "--data-dir", dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    start(&args, "listening on http://", &[])
}

/// Starts the binary with `args` (and `env` over the test defaults); answers once a log line contains `ready` (and the URL
/// that line names, if any).
pub(crate) fn start(args: &[&str], ready: &str, env: &[(&str, &str)]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigtransfer"))
        .args(args)
        .env("RIGTRANSFER_API_TOKENS", format!("tenant-a:{TOKEN_A}-long"))
        .env("RIGTRANSFER_POLL_INTERVAL_MS", "100")
        .env("RIGTRANSFER_LEASE_SECS", "3")
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .envs(env.iter().copied())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start rigtransfer");
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let base = loop {
        let line = lines.next().expect("rigtransfer exited before it was ready").unwrap();
        if line.contains(ready) {
            let Some(at) = line.find("http://") else { break String::new() };
            let rest = &line[at..];
            let end = rest.find(|c: char| c.is_whitespace() || c == '\u{1b}').unwrap_or(rest.len());
            break rest[..end].to_owned();
        }
    };
    // Keep draining the logs so the process never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    Server { child, base }
}

pub(crate) fn token() -> String {
    format!("{TOKEN_A}-long")
}

pub(crate) async fn submit(http: &reqwest::Client, base: &str) -> String {
    let resp = http
        .post(format!("{base}/v1/jobs"))
        .bearer_auth(token())
        .multipart(Parts::example().form())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    resp.json::<serde_json::Value>().await.unwrap()["id"].as_str().unwrap().to_owned()
}

/// Follows the job's events until `stop(job)` holds or the stream ends; answers the last
/// job seen.
pub(crate) async fn follow(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    stop: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let resp =
        http.get(format!("{base}/v1/jobs/{id}/events")).bearer_auth(token()).send().await.unwrap();
    assert_eq!(resp.status(), 200);
    let mut body = resp.bytes_stream();
    let mut text = String::new();
    let mut last = serde_json::Value::Null;
    let mut n = 0;
    while let Some(chunk) = body.next().await {
        text.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
        while let Some(end) = text.find("\n\n") {
            let event: String = text.drain(..end + 2).collect();
            if let Some(data) = event.lines().find_map(|l| l.strip_prefix("data: ")) {
                last = serde_json::from_str(data).unwrap();
                n += 1;
                assert!(n < 500, "too many events");
                if stop(&last) {
                    return last;
                }
            }
        }
    }
    last
}

#[tokio::test]
async fn a_job_survives_kill_9_mid_run_and_completes_after_restart() {
    let dir = tempfile::tempdir().unwrap();
    let http = reqwest::Client::new();

    // An acknowledged job survives a crash before any worker saw it.
    let mut api_only = serve(dir.path(), &["--no-worker"]);
    let queued = submit(&http, &api_only.base).await;
    api_only.child.kill().unwrap();
    api_only.child.wait().unwrap();

    // A job killed while running is retried by the next process.
    let mut first = serve(dir.path(), &[]);
    let running = follow(&http, &first.base, &queued, |j| j["state"] != "queued").await;
    first.child.kill().unwrap();
    first.child.wait().unwrap();
    assert_eq!(running["state"], "running", "the job was running when the process died");

    let mut second = serve(dir.path(), &[]);
    let done = follow(&http, &second.base, &queued, |_| false).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 2, "the killed attempt counts: {done}");
    let glb = http
        .get(format!("{}/v1/jobs/{queued}/result", second.base))
        .bearer_auth(token())
        .send()
        .await
        .unwrap();
    assert_eq!(glb.status(), 200);
    second.child.kill().unwrap();
    second.child.wait().unwrap();
}

#[cfg(unix)]
#[tokio::test]
async fn sigterm_hands_the_running_job_back_and_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let http = reqwest::Client::new();
    let mut server = serve(dir.path(), &[]);
    let id = submit(&http, &server.base).await;
    follow(&http, &server.base, &id, |j| j["state"] == "running").await;
    let pid = server.child.id().to_string();
    let status = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(status.success());
    let exit = server.child.wait().unwrap();
    assert!(exit.success(), "serve exits 0 on SIGTERM: {exit:?}");

    let mut api_only = serve(dir.path(), &["--no-worker"]);
    let job: serde_json::Value = http
        .get(format!("{}/v1/jobs/{id}", api_only.base))
        .bearer_auth(token())
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(job["state"], "queued", "handed back: {job}");
    assert_eq!(job["attempts"], 0, "a hand-back does not use up an attempt: {job}");
    api_only.child.kill().unwrap();
    api_only.child.wait().unwrap();
}

/// Two `worker` processes and one `serve --no-worker` API node on PostgreSQL with shared
/// blob storage: every job runs to completion once, and killing the worker that holds a
/// job lets the other finish it once the lease expires.
#[tokio::test]
async fn two_workers_share_postgresql_and_one_finishes_what_the_other_dropped() {
    let Some((admin, db, url)) = crate::store::postgres_url().await else { return };
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("shared-blobs");
    let storage = storage.to_str().unwrap();
    let node = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let (d0, d1, d2) = (node("api"), node("w1"), node("w2"));
    let mut api = start(
        &[
            "serve",
            "--no-worker",
            "--listen",
            "127.0.0.1:0",
            "--data-dir",
            &d0,
            "--database-url",
            &url,
            "--storage",
            storage,
        ],
        "listening on http://",
        &[],
    );
    let worker_args = |d: &str| -> Vec<String> {
        ["worker", "--data-dir", d, "--database-url", &url, "--storage", storage]
            .iter()
            .map(|s| (*s).to_owned())
            .collect()
    };
    let w1_args = worker_args(&d1);
    let w2_args = worker_args(&d2);
    let mut workers = vec![
        start(&w1_args.iter().map(String::as_str).collect::<Vec<_>>(), "worker started", &[]),
        start(&w2_args.iter().map(String::as_str).collect::<Vec<_>>(), "worker started", &[]),
    ];
    let http = reqwest::Client::new();
    let base = api.base.clone();

    let mut ids = Vec::new();
    for _ in 0..3 {
        ids.push(submit(&http, &base).await);
    }
    for id in &ids {
        let done = follow(&http, &base, id, |_| false).await;
        assert_eq!(done["state"], "succeeded", "{done}");
        assert_eq!(done["attempts"], 1, "each job runs once: {done}");
    }

    // Kill whichever worker holds the next job while it runs.
    let id = submit(&http, &base).await;
    let running = follow(&http, &base, &id, |j| j["state"] == "running").await;
    assert_eq!(running["state"], "running");
    let pool = sqlx::PgPool::connect(&url).await.unwrap();
    let (owner,): (Option<String>,) = sqlx::query_as("SELECT lease_owner FROM jobs WHERE id = $1")
        .bind(&id)
        .fetch_one(&pool)
        .await
        .unwrap();
    pool.close().await;
    let owner = owner.expect("a running job has an owner");
    let pid: u32 = owner.rsplit('-').nth(1).unwrap().parse().unwrap();
    let victim = workers.iter().position(|w| w.child.id() == pid).expect("owner is one of ours");
    let mut dead = workers.remove(victim);
    dead.child.kill().unwrap();
    dead.child.wait().unwrap();
    let done = follow(&http, &base, &id, |_| false).await;
    assert_eq!(done["state"], "succeeded", "the other worker finished it: {done}");
    assert_eq!(done["attempts"], 2, "{done}");

    for mut w in workers {
        w.child.kill().unwrap();
        w.child.wait().unwrap();
    }
    api.child.kill().unwrap();
    api.child.wait().unwrap();
    let sql = format!("DROP DATABASE IF EXISTS {db} WITH (FORCE)");
    let _ = sqlx::Executor::execute(&admin, sqlx::AssertSqlSafe(sql)).await;
}

/// On PostgreSQL the nodes signal each other with `LISTEN`/`NOTIFY`: with database polls
/// ten minutes apart, a worker node still claims a job as soon as the API node accepts
/// it, and the API node's event stream follows the worker's progress to the end.
#[tokio::test]
async fn nodes_on_postgresql_signal_each_other_without_waiting_for_a_poll() {
    let Some((admin, db, url)) = crate::store::postgres_url().await else { return };
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("shared-blobs");
    let storage = storage.to_str().unwrap();
    let node = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let (d0, d1) = (node("api"), node("w1"));
    let slow_polls = [("RIGTRANSFER_POLL_INTERVAL_MS", "600000")];
    let common = ["--database-url", &url, "--storage", storage];
    let mut api_args = vec!["serve", "--no-worker", "--listen", "127.0.0.1:0", "--data-dir", &d0];
    api_args.extend_from_slice(&common);
    let mut worker_args = vec!["worker", "--data-dir", &d1];
    worker_args.extend_from_slice(&common);
    let mut worker = start(&worker_args, "worker started", &slow_polls);
    let mut api = start(&api_args, "listening on http://", &slow_polls);
    let http = reqwest::Client::new();

    let id = submit(&http, &api.base).await;
    let followed = follow(&http, &api.base, &id, |_| false);
    let done = tokio::time::timeout(std::time::Duration::from_secs(300), followed)
        .await
        .expect("the job finished long before the next poll");
    assert_eq!(done["state"], "succeeded", "{done}");

    worker.child.kill().unwrap();
    worker.child.wait().unwrap();
    api.child.kill().unwrap();
    api.child.wait().unwrap();
    let sql = format!("DROP DATABASE IF EXISTS {db} WITH (FORCE)");
    let _ = sqlx::Executor::execute(&admin, sqlx::AssertSqlSafe(sql)).await;
}
