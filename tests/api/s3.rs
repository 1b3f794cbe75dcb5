//! The S3 path: `serve --storage s3://bucket/prefix` against a local S3-compatible server
//! (moto's `moto_server`, from PyPI). `RIGTRANSFER_MOTO_SERVER` names the program (CI
//! sets it; default `moto_server` on PATH). Without it the test reports itself skipped
//! on stderr, unless `RIGTRANSFER_REQUIRE_SERVICE_TOOLS` is set, as in CI.

use std::io::{BufRead as _, BufReader};
use std::process::{Child, Command, Stdio};

use crate::process::{follow, start, submit, token};

struct Moto(Child);

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts moto on a free port; answers it and its URL once it listens.
fn moto() -> Option<(Moto, String)> {
    let program = std::env::var("RIGTRANSFER_MOTO_SERVER").unwrap_or_else(|_| "moto_server".into());
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = match Command::new(&program)
        .args(["-H", "127.0.0.1", "-p", &port.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => {
            assert!(
                std::env::var_os("RIGTRANSFER_REQUIRE_SERVICE_TOOLS").is_none(),
                "RIGTRANSFER_REQUIRE_SERVICE_TOOLS is set but {program} cannot start: {e}"
            );
            eprintln!("skipped: S3 storage test ({program} not available: {e})");
            return None;
        }
    };
    // Werkzeug announces "Running on http://…" once it listens.
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    loop {
        let line = lines.next().expect("moto_server exited before listening").unwrap();
        if line.contains("Running on") {
            break;
        }
    }
    std::thread::spawn(move || for _ in lines {});
    Some((Moto(child), format!("http://127.0.0.1:{port}")))
}

async fn list_keys(http: &reqwest::Client, url: &str, prefix: &str) -> Vec<String> {
    let xml = http
        .get(format!("{url}/rigs?list-type=2&prefix={prefix}"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    xml.split("<Key>").skip(1).filter_map(|s| s.split("</Key>").next()).map(str::to_owned).collect()
}

#[tokio::test]
async fn jobs_run_with_blobs_in_an_s3_compatible_store() {
    let Some((_moto, url)) = moto() else { return };
    let http = reqwest::Client::new();
    assert!(http.put(format!("{url}/rigs")).send().await.unwrap().status().is_success());
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap();
    let env = [
        ("AWS_ACCESS_KEY_ID", "test"),
        ("AWS_SECRET_ACCESS_KEY", "test"),
        ("AWS_REGION", "us-east-1"),
        ("AWS_ENDPOINT_URL", url.as_str()),
        ("AWS_ALLOW_HTTP", "true"),
    ];
    let mut server = start(
        &[
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--data-dir",
            data,
            "--storage",
            "s3://rigs/studio/a",
        ],
        "listening on http://",
        &env,
    );
    let base = server.base.clone();
    let id = submit(&http, &base).await;
    let done = follow(&http, &base, &id, |_| false).await;
    assert_eq!(done["state"], "succeeded", "{done}");

    let keys = list_keys(&http, &url, "studio/a/").await;
    assert!(keys.iter().any(|k| k.starts_with("studio/a/sha256/")), "{keys:?}");
    assert!(keys.contains(&format!("studio/a/results/{id}/1/result.glb")), "{keys:?}");
    assert!(!std::path::Path::new(data).join("blobs").exists(), "nothing stored locally");

    let range = http
        .get(format!("{base}/v1/jobs/{id}/result"))
        .bearer_auth(token())
        .header("range", "bytes=0-3")
        .send()
        .await
        .unwrap();
    assert_eq!(range.status(), 206);
    assert_eq!(range.bytes().await.unwrap().as_ref(), b"glTF");
    let ready = http.get(format!("{base}/readyz")).send().await.unwrap();
    assert_eq!(ready.status(), 200);

    let deleted =
        http.delete(format!("{base}/v1/jobs/{id}")).bearer_auth(token()).send().await.unwrap();
    assert_eq!(deleted.status(), 204);
    assert!(list_keys(&http, &url, "studio/a/").await.is_empty(), "outputs and inputs deleted");
    server.child.kill().unwrap();
    server.child.wait().unwrap();
}
