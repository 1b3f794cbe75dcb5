//! `GET /v1/jobs/{id}/result` and `/report`: ETag, Content-Length, Range, conditionals.

use crate::helpers::{TOKEN_A, TestApp, assert_problem, spawn_app};

async fn finished_job(app: &TestApp) -> String {
    let id = app.submit_example().await;
    app.run_pending_jobs().await;
    id
}

fn get(app: &TestApp, id: &str, what: &str) -> reqwest::RequestBuilder {
    app.http.get(app.url(&format!("/v1/jobs/{id}/{what}"))).bearer_auth(TOKEN_A)
}

#[tokio::test]
async fn a_result_comes_with_etag_length_and_immutable_caching() {
    let app = spawn_app().await;
    let id = finished_job(&app).await;
    let job = app.job(&id).await;
    let resp = get(&app, &id, "result").send().await.unwrap();
    assert_eq!(resp.status(), 200);
    let h = resp.headers().clone();
    let etag = h["etag"].to_str().unwrap().to_owned();
    assert_eq!(etag, format!("\"{}\"", job["result"]["sha256"].as_str().unwrap()));
    assert_eq!(h["content-type"], "model/gltf-binary");
    assert_eq!(h["accept-ranges"], "bytes");
    assert!(h["cache-control"].to_str().unwrap().contains("immutable"));
    let len: usize = h["content-length"].to_str().unwrap().parse().unwrap();
    let body = resp.bytes().await.unwrap();
    assert_eq!(body.len(), len);
    assert_eq!(i64::try_from(len).unwrap(), job["result"]["size"].as_i64().unwrap());
    // The GLB was hashed and stored as it was streamed out of the engine: the recorded
    // hash is the stored bytes', and they are a whole rig, shapes and all.
    use sha2::Digest as _;
    assert_eq!(hex::encode(sha2::Sha256::digest(&body)), job["result"]["sha256"].as_str().unwrap());
    let limits = rigtransfer::gltf_io::Limits::default();
    let (rig, _) = rigtransfer::gltf_io::read_rig(&body, None, &limits).expect("a readable GLB");
    assert_eq!(rig.skin.shapes.len(), 53);

    let not_modified =
        get(&app, &id, "result").header("if-none-match", &etag).send().await.unwrap();
    assert_eq!(not_modified.status(), 304);
    assert_eq!(not_modified.headers()["etag"].to_str().unwrap(), etag);
    let changed =
        get(&app, &id, "result").header("if-none-match", "\"other\"").send().await.unwrap();
    assert_eq!(changed.status(), 200);
    let failed = get(&app, &id, "result").header("if-match", "\"other\"").send().await.unwrap();
    assert_problem(failed, 412, "precondition_failed").await;

    let report = get(&app, &id, "report").send().await.unwrap();
    assert_eq!(report.status(), 200);
    assert_eq!(report.headers()["content-type"], "application/json");
    let report: serde_json::Value = report.json().await.unwrap();
    assert_eq!(report["version"], 1);
}

#[tokio::test]
async fn range_requests_resume_a_download() {
    let app = spawn_app().await;
    let id = finished_job(&app).await;
    let full = get(&app, &id, "result").send().await.unwrap();
    let etag = full.headers()["etag"].to_str().unwrap().to_owned();
    let full = full.bytes().await.unwrap();
    let n = full.len();

    let part = get(&app, &id, "result").header("range", "bytes=100-199").send().await.unwrap();
    assert_eq!(part.status(), 206);
    assert_eq!(part.headers()["content-range"], format!("bytes 100-199/{n}").as_str());
    assert_eq!(part.headers()["content-length"], "100");
    assert_eq!(part.bytes().await.unwrap(), full.slice(100..200));

    // Resume from byte 1000 to the end, only if the file is still the same.
    let rest = get(&app, &id, "result")
        .header("range", "bytes=1000-")
        .header("if-range", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(rest.status(), 206);
    assert_eq!(rest.bytes().await.unwrap(), full.slice(1000..));

    let tail = get(&app, &id, "result").header("range", "bytes=-16").send().await.unwrap();
    assert_eq!(tail.status(), 206);
    assert_eq!(tail.bytes().await.unwrap(), full.slice(n - 16..));

    let stale = get(&app, &id, "result")
        .header("range", "bytes=0-9")
        .header("if-range", "\"stale\"")
        .send()
        .await
        .unwrap();
    assert_eq!(stale.status(), 200, "a stale If-Range gets the whole file");
    assert_eq!(stale.bytes().await.unwrap().len(), n);

    let outside =
        get(&app, &id, "result").header("range", format!("bytes={n}-")).send().await.unwrap();
    assert_eq!(outside.headers()["content-range"], format!("bytes */{n}").as_str());
    assert_problem(outside, 416, "range_not_satisfiable").await;
}

#[tokio::test]
async fn outputs_of_an_unfinished_job_answer_409() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    assert_problem(get(&app, &id, "result").send().await.unwrap(), 409, "job_not_finished").await;
    assert_problem(get(&app, &id, "report").send().await.unwrap(), 409, "job_not_finished").await;
    app.run_pending_jobs().await;
}
