//! `openapi.yaml` checked against the running server with schemathesis (PyPI): every
//! response to generated requests (valid and invalid) must be documented, with its status,
//! content type, headers and body schema, and none may be a 5xx. `RIGTRANSFER_SCHEMATHESIS`
//! names the program (CI sets it; default `schemathesis` on PATH). Without it the test
//! reports itself skipped, unless `RIGTRANSFER_REQUIRE_SERVICE_TOOLS` is set, as in CI.

use std::process::Command;

use crate::helpers::{TOKEN_A, spawn_app};

#[tokio::test]
async fn openapi_yaml_matches_the_running_server() {
    let app = spawn_app().await;
    // One finished job, so that listing pages have content.
    app.submit_example().await;
    app.run_pending_jobs().await;
    let program =
        std::env::var("RIGTRANSFER_SCHEMATHESIS").unwrap_or_else(|_| "schemathesis".into());
    let spec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi.yaml");
    let base = app.base.clone();
    // Schemathesis keeps a cache in its working folder: use the app's temporary one.
    let cwd = app.dir.clone();
    let run = tokio::task::spawn_blocking(move || {
        Command::new(&program)
            .args(["run", spec.to_str().unwrap(), "--url", &base])
            .args(["--header", &format!("Authorization: Bearer {TOKEN_A}")])
            .args(["--max-examples", "25", "--generation-deterministic", "--request-timeout", "30"])
            .args([
                "--checks",
                "not_a_server_error,status_code_conformance,content_type_conformance,\
                 response_headers_conformance,response_schema_conformance",
            ])
            .env("NO_COLOR", "1")
            .current_dir(&cwd)
            .output()
            .map_err(|e| (program, e))
    })
    .await
    .unwrap();
    let out = match run {
        Ok(out) => out,
        Err((program, e)) => {
            assert!(
                std::env::var_os("RIGTRANSFER_REQUIRE_SERVICE_TOOLS").is_none(),
                "RIGTRANSFER_REQUIRE_SERVICE_TOOLS is set but {program} cannot run: {e}"
            );
            eprintln!("skipped: schemathesis check of openapi.yaml ({program}: {e})");
            return;
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "schemathesis found differences:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Drain anything the fuzzer managed to queue.
    app.run_pending_jobs().await;
}
