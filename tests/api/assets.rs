//! `POST /v1/assets`, `GET /v1/assets/{id}`, and jobs that name assets.

use crate::helpers::{Parts, TOKEN_A, TOKEN_B, assert_problem, example, spawn_app};

#[tokio::test]
async fn the_same_bytes_uploaded_twice_are_stored_once() {
    let app = spawn_app().await;
    let bytes = example("source_rig.glb");
    let first = app.upload_asset(TOKEN_A, &bytes).await;
    assert_eq!(first.status(), 201);
    let location = first.headers()["location"].to_str().unwrap().to_owned();
    let first: serde_json::Value = first.json().await.unwrap();
    let id = first["id"].as_str().unwrap();
    assert!(id.starts_with("sha256:") && id.len() == 71, "{id}");
    assert_eq!(location, format!("/v1/assets/{id}"));
    assert_eq!(first["size"], bytes.len());

    let again = app.upload_asset(TOKEN_A, &bytes).await;
    assert_eq!(again.status(), 200);
    let again: serde_json::Value = again.json().await.unwrap();
    assert_eq!(again["id"], first["id"]);
    // Another tenant uploading the same bytes gets its own record but no second copy.
    assert_eq!(app.upload_asset(TOKEN_B, &bytes).await.status(), 201);
    let hex = &id["sha256:".len()..];
    let fan = app.dir.join("blobs/sha256").join(&hex[..2]);
    assert_eq!(std::fs::read_dir(&fan).unwrap().count(), 1);

    let shown: serde_json::Value = app.get(&location, TOKEN_A).await.json().await.unwrap();
    assert_eq!(shown["sha256"], hex);
    assert_problem(app.get("/v1/assets/sha256:abc", TOKEN_A).await, 404, "not_found").await;
}

#[tokio::test]
async fn a_job_can_name_uploaded_assets_instead_of_carrying_bytes() {
    let app = spawn_app().await;
    let asset: serde_json::Value =
        app.upload_asset(TOKEN_A, &example("source_rig.glb")).await.json().await.unwrap();
    let asset_ref = format!("asset:{}", asset["id"].as_str().unwrap());
    let mut parts = Parts::example();
    parts.source = reqwest::multipart::Part::text(asset_ref.clone());
    let resp = app.submit_with_key(TOKEN_A, parts.form(), Some("by-asset")).await;
    assert_eq!(resp.status(), 202);
    let job: serde_json::Value = resp.json().await.unwrap();
    // The same contents sent as bytes are the same request.
    let replay = app.submit_with_key(TOKEN_A, Parts::example().form(), Some("by-asset")).await;
    assert_eq!(replay.status(), 202);
    assert_eq!(replay.json::<serde_json::Value>().await.unwrap()["id"], job["id"]);
    app.run_pending_jobs().await;
    let id = job["id"].as_str().unwrap();
    assert_eq!(app.job(id).await["state"], "succeeded");

    // Tenant B cannot use tenant A's asset id.
    let mut parts = Parts::example();
    parts.source = reqwest::multipart::Part::text(asset_ref);
    let body = assert_problem(app.submit(TOKEN_B, parts.form()).await, 422, "unknown_asset").await;
    assert!(body["detail"].as_str().unwrap().contains("part source"), "{body}");
}

#[tokio::test]
async fn an_empty_asset_is_refused() {
    let app = spawn_app().await;
    assert_problem(app.upload_asset(TOKEN_A, b"").await, 422, "invalid_request").await;
}
