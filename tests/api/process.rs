//! The real binary: `kill -9` in the middle of a job and restart; SIGTERM hands running jobs
//! back. Each wait is bounded by events from the server, not by a clock.

use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use futures::StreamExt as _;

use crate::helpers::{Parts, TOKEN_A};

struct Server {
    child: Child,
    base: String,
}

/// Starts `rigtransfer serve` on a random port over `dir`; answers once it listens.
fn serve(dir: &Path, extra: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigtransfer"))
        .args(["serve", "--listen", "127.0.0.1:0", "--data-dir"])
        .arg(dir)
        .args(extra)
        .env("RIGTRANSFER_API_TOKENS", format!("tenant-a:{TOKEN_A}-long"))
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start rigtransfer serve");
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let base = loop {
        let line = lines.next().expect("serve exited before listening").unwrap();
        if let Some(at) = line.find("listening on http://") {
            let rest = &line[at + "listening on ".len()..];
            let end = rest.find(|c: char| c.is_whitespace() || c == '\u{1b}').unwrap_or(rest.len());
            break rest[..end].to_owned();
        }
    };
    // Keep draining the logs so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    Server { child, base }
}

fn token() -> String {
    format!("{TOKEN_A}-long")
}

async fn submit(http: &reqwest::Client, base: &str) -> String {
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
async fn follow(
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
