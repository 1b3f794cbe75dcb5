//! `rigtransfer demo`: the job service end to end, in one command and with no set-up.
//!
//! It starts the service in-process on a random local port (SQLite and blobs in a temporary
//! folder, or `--data-dir`), uploads the bundled example's source rig as an asset,
//! submits a job that names the asset and carries the other three files, follows the
//! job's server-sent events to show progress, downloads the result and the report into
//! `./demo-out/` (or `--out`), prints the report's summary, and stops the service.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, bail};
use futures::StreamExt as _;

use crate::config::{Config, RawConfig, Role};

/// Arguments of `rigtransfer demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Where to write result.glb and report.json.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Keep the service's database and blobs here instead of in a temporary folder.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Folder holding source_rig.glb, source_landmarks.json, target.glb and
    /// target_landmarks.json [default: the bundled examples/ict].
    #[arg(long)]
    pub example: Option<PathBuf>,
}

fn example_dir(args: &DemoArgs) -> anyhow::Result<PathBuf> {
    if let Some(dir) = &args.example {
        return Ok(dir.clone());
    }
    let candidates =
        [PathBuf::from("examples/ict"), Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/ict")];
    candidates
        .into_iter()
        .find(|d| d.join("source_rig.glb").is_file())
        .context("the bundled example examples/ict was not found; pass --example DIR")
}

/// Runs the demo.
///
/// # Errors
/// The service cannot start, a request fails, or the job does not succeed.
pub async fn run(args: &DemoArgs) -> anyhow::Result<()> {
    crate::telemetry::init_with_default(crate::config::LogFormat::Text, "warn");
    let started = Instant::now();
    let example = example_dir(args)?;
    let temp = tempfile::tempdir().context("creating a temporary data folder")?;
    let data_dir = args.data_dir.clone().unwrap_or_else(|| temp.path().to_path_buf());
    let token = format!("demo-{}", uuid::Uuid::new_v4().simple());
    let raw = RawConfig {
        listen: Some("127.0.0.1:0".into()),
        data_dir: Some(data_dir.clone()),
        api_tokens: Some(format!("demo:{token}")),
        poll_interval_ms: Some("100".into()),
        ..RawConfig::default()
    };
    let config = Config::from_raw(raw, Role::All)?;
    let app = crate::App::build(config).await?;
    let base = format!("http://{}", app.local_addr());
    println!("service listening on {base} (data in {})", data_dir.display());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until_stopped(async move {
        let _ = stop_rx.await;
    }));

    let outcome = drive(&base, &token, &example, &args.out).await;
    let _ = stop_tx.send(());
    server.await.context("waiting for the service to stop")??;
    outcome?;
    println!("done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

async fn drive(base: &str, token: &str, example: &Path, out: &Path) -> anyhow::Result<()> {
    let http = reqwest::Client::new();
    let auth = format!("Bearer {token}");
    let read = |name: &str| {
        let path = example.join(name);
        std::fs::read(&path).with_context(|| format!("reading {}", path.display()))
    };

    // 1. Upload the source rig once, as an asset.
    let source = read("source_rig.glb")?;
    println!("uploading the source rig ({:.1} MB) as an asset", source.len() as f64 / 1e6);
    let resp = http
        .post(format!("{base}/v1/assets"))
        .header("authorization", &auth)
        .header("content-type", "model/gltf-binary")
        .body(source)
        .send()
        .await
        .context("uploading the source rig")?;
    let asset: serde_json::Value = ok_json(resp).await?;
    let asset_id = asset["id"].as_str().context("the asset has no id")?.to_owned();
    println!("  asset {asset_id}");

    // 2. Submit the job: the source by asset id, the other parts as files.
    let file_part = |name: &str, mime: &str| -> anyhow::Result<reqwest::multipart::Part> {
        Ok(reqwest::multipart::Part::bytes(read(name)?)
            .file_name(name.to_owned())
            .mime_str(mime)?)
    };
    let form = reqwest::multipart::Form::new()
        .text("source", format!("asset:{asset_id}"))
        .part("source_landmarks", file_part("source_landmarks.json", "application/json")?)
        .part("target", file_part("target.glb", "model/gltf-binary")?)
        .part("target_landmarks", file_part("target_landmarks.json", "application/json")?);
    let resp = http
        .post(format!("{base}/v1/jobs"))
        .header("authorization", &auth)
        .header("idempotency-key", format!("demo-{}", uuid::Uuid::new_v4().simple()))
        .multipart(form)
        .send()
        .await
        .context("submitting the job")?;
    let job: serde_json::Value = ok_json(resp).await?;
    let id = job["id"].as_str().context("the job has no id")?.to_owned();
    println!("job {id} accepted; following {base}/v1/jobs/{id}/events");

    // 3. Follow the events until the job ends.
    let last = follow(&http, &auth, &format!("{base}/v1/jobs/{id}/events")).await?;
    match last["state"].as_str() {
        Some("succeeded") => {}
        other => {
            let detail = last["error"]["detail"].as_str().unwrap_or("no detail");
            bail!("job {id} ended {}: {detail}", other.unwrap_or("unknown"));
        }
    }

    // 4. Download the outputs.
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut report = serde_json::Value::Null;
    for (what, file) in [("result", "result.glb"), ("report", "report.json")] {
        let resp = http
            .get(format!("{base}/v1/jobs/{id}/{what}"))
            .header("authorization", &auth)
            .send()
            .await
            .with_context(|| format!("downloading the {what}"))?;
        if !resp.status().is_success() {
            bail!("downloading the {what}: HTTP {}", resp.status());
        }
        let bytes = resp.bytes().await.with_context(|| format!("downloading the {what}"))?;
        let path = out.join(file);
        std::fs::write(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} ({} bytes)", path.display(), bytes.len());
        if what == "report" {
            report = serde_json::from_slice(&bytes).context("parsing the report")?;
        }
    }
    print_summary(&report);
    Ok(())
}

async fn ok_json(resp: reqwest::Response) -> anyhow::Result<serde_json::Value> {
    let status = resp.status();
    let body: serde_json::Value = resp.json().await.context("reading the response")?;
    if !status.is_success() {
        bail!("HTTP {status}: {}", body["detail"].as_str().unwrap_or("no detail"));
    }
    Ok(body)
}

/// Reads the event stream, printing each new stage; answers the last job seen.
async fn follow(
    http: &reqwest::Client,
    auth: &str,
    url: &str,
) -> anyhow::Result<serde_json::Value> {
    let resp = http
        .get(url)
        .header("authorization", auth)
        .send()
        .await
        .context("opening the event stream")?;
    if !resp.status().is_success() {
        bail!("opening the event stream: HTTP {}", resp.status());
    }
    let mut body = resp.bytes_stream();
    let mut buf = String::new();
    let mut last = serde_json::Value::Null;
    let mut last_stage = String::new();
    while let Some(chunk) = body.next().await {
        buf.push_str(&String::from_utf8_lossy(&chunk.context("reading the event stream")?));
        while let Some(end) = buf.find("\n\n") {
            let event: String = buf.drain(..end + 2).collect();
            for line in event.lines() {
                let Some(data) = line.strip_prefix("data:") else { continue };
                let Ok(job) = serde_json::from_str::<serde_json::Value>(data.trim()) else {
                    continue;
                };
                let state = job["state"].as_str().unwrap_or("?").to_owned();
                let stage = job["progress"]["stage"].as_str().unwrap_or("-").to_owned();
                let pct = job["progress"]["fraction"].as_f64().unwrap_or(0.0) * 100.0;
                let label = format!("{state}/{stage}");
                if label != last_stage {
                    println!("  [{pct:>3.0}%] {state:<9} {stage}");
                    last_stage = label;
                }
                last = job;
            }
        }
    }
    Ok(last)
}

fn print_summary(report: &serde_json::Value) {
    let n = |v: &serde_json::Value| v.as_array().map_or(0, Vec::len);
    println!("report summary:");
    let stick = &report["stick"]["projection_distance"];
    println!(
        "  stick distance: mean {:.4}, max {:.4} (target units)",
        stick["mean"].as_f64().unwrap_or(f64::NAN),
        stick["max"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "  {} shapes, {} influence objects, {} clips",
        n(&report["shapes"]),
        n(&report["influence_objects"]),
        report["n_clips"].as_u64().unwrap_or(0)
    );
    if let Some(timings) = report["timings"].as_array() {
        let total: f64 = timings.iter().filter_map(|t| t["ms"].as_f64()).sum();
        println!("  engine time {total:.0} ms over {} stages", timings.len());
    }
    let warnings = report["warnings"].as_array().cloned().unwrap_or_default();
    println!("  {} warning(s)", warnings.len());
    for w in warnings.iter().take(5) {
        println!("    - {}", w.as_str().unwrap_or_default());
    }
}
