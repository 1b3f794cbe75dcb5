//! Load benchmark of the job service (prints figures; does not gate CI):
//!
//! 1. status polling latency (p50/p99) at 200 requests/s while two transfers run on the
//!    CPU pool (goal: p99 under 25 ms on a 2-core machine);
//! 2. upload throughput of a 200 MB asset, streamed (memory stays flat);
//! 3. result download throughput with 1 MiB `Range` requests.
//!
//! Run with `cargo bench --bench service`. Everything stays on 127.0.0.1 and every loop
//! is bounded.

#![expect(clippy::unwrap_used, reason = "a benchmark fails loudly")]

use std::time::{Duration, Instant};

use futures::StreamExt as _;
use rigtransfer::config::WorkerMode;

const TOKEN: &str = "token-a";

fn example(name: &str) -> Vec<u8> {
    std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/ict").join(name))
        .unwrap()
}

fn form() -> reqwest::multipart::Form {
    let part = |n: &str| reqwest::multipart::Part::bytes(example(n)).file_name(n.to_owned());
    reqwest::multipart::Form::new()
        .part("source", part("source_rig.glb"))
        .part("source_landmarks", part("source_landmarks.json"))
        .part("target", part("target.glb"))
        .part("target_landmarks", part("target_landmarks.json"))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let idx = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

async fn wait_done(http: &reqwest::Client, base: &str, id: &str) -> serde_json::Value {
    let resp =
        http.get(format!("{base}/v1/jobs/{id}/events")).bearer_auth(TOKEN).send().await.unwrap();
    let mut body = resp.bytes_stream();
    let mut last = String::new();
    while let Some(chunk) = body.next().await {
        last.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
    }
    let data = last.lines().rev().find_map(|l| l.strip_prefix("data: ")).unwrap();
    serde_json::from_str(data).unwrap()
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    rt.block_on(run());
}

async fn run() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = rigtransfer::Config::for_tests(dir.path());
    config.worker_mode = WorkerMode::Background;
    config.queue.worker_concurrency = 2;
    config.upload.max_part_bytes = 512 << 20;
    config.upload.max_request_bytes = 1 << 30;
    let app = rigtransfer::App::build(config).await.unwrap();
    let base = format!("http://{}", app.local_addr());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until_stopped(async move {
        let _ = stop_rx.await;
    }));
    let http = reqwest::Client::new();

    // 1. Polling latency while two transfers run.
    let mut ids = Vec::new();
    for _ in 0..2 {
        let job: serde_json::Value = http
            .post(format!("{base}/v1/jobs"))
            .bearer_auth(TOKEN)
            .multipart(form())
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        ids.push(job["id"].as_str().unwrap().to_owned());
    }
    let mut latencies_ms = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_millis(5)); // 200 requests/s
    let mut busy_polls = 0;
    let started = Instant::now();
    for i in 0..2000 {
        tick.tick().await;
        let id = &ids[i % 2];
        let t0 = Instant::now();
        let job: serde_json::Value = http
            .get(format!("{base}/v1/jobs/{id}"))
            .bearer_auth(TOKEN)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        latencies_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        if job["state"] == "running" {
            busy_polls += 1;
        }
        let all_done = i % 20 == 0 && {
            let mut done = true;
            for id in &ids {
                let j: serde_json::Value = http
                    .get(format!("{base}/v1/jobs/{id}"))
                    .bearer_auth(TOKEN)
                    .send()
                    .await
                    .unwrap()
                    .json()
                    .await
                    .unwrap();
                done &= j["state"] == "succeeded";
            }
            done
        };
        if all_done && latencies_ms.len() >= 200 {
            break;
        }
    }
    latencies_ms.sort_by(f64::total_cmp);
    println!(
        "status polling at 200 req/s during two transfers: {} requests ({busy_polls} while running) \
         over {:.1} s; p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        latencies_ms.len(),
        started.elapsed().as_secs_f64(),
        percentile(&latencies_ms, 0.5),
        percentile(&latencies_ms, 0.99),
        latencies_ms.last().copied().unwrap_or(0.0),
    );

    // 2. Upload throughput of a 200 MB body, streamed from a generator.
    let n_chunks = 200;
    let chunk: bytes::Bytes = (0..1_000_000u32).map(|i| (i % 251) as u8).collect::<Vec<_>>().into();
    let body = futures::stream::iter((0..n_chunks).map(move |i| {
        let mut c = chunk.to_vec();
        c[..4].copy_from_slice(&u32::to_le_bytes(i));
        Ok::<_, std::io::Error>(bytes::Bytes::from(c))
    }));
    let t0 = Instant::now();
    let resp = http
        .post(format!("{base}/v1/assets"))
        .bearer_auth(TOKEN)
        .body(reqwest::Body::wrap_stream(body))
        .send()
        .await
        .unwrap();
    assert!(resp.status().is_success(), "{}", resp.status());
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "upload of 200 MB (streamed to disk, hashed, stored): {secs:.2} s, {:.0} MB/s",
        200.0 / secs
    );

    // 3. Download throughput with 1 MiB ranges.
    for id in &ids {
        assert_eq!(wait_done(&http, &base, id).await["state"], "succeeded");
    }
    let url = format!("{base}/v1/jobs/{}/result", ids[0]);
    let size: u64 = http
        .get(&url)
        .bearer_auth(TOKEN)
        .header("range", "bytes=0-0")
        .send()
        .await
        .unwrap()
        .headers()["content-range"]
        .to_str()
        .unwrap()
        .rsplit('/')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let t0 = Instant::now();
    let mut total = 0u64;
    for _ in 0..10 {
        let mut start = 0u64;
        while start < size {
            let end = (start + (1 << 20)).min(size) - 1;
            let resp = http
                .get(&url)
                .bearer_auth(TOKEN)
                .header("range", format!("bytes={start}-{end}"))
                .send()
                .await
                .unwrap();
            total += resp.bytes().await.unwrap().len() as u64;
            start = end + 1;
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "download of the result 10 times in 1 MiB ranges: {:.1} MB in {secs:.2} s, {:.0} MB/s",
        total as f64 / 1e6,
        total as f64 / 1e6 / secs
    );
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
}
