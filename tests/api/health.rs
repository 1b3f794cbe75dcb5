//! `/healthz`, `/readyz`, `/metrics`, and problem+json for unknown routes.

use crate::helpers::{TOKEN_A, assert_problem, spawn_app};

#[tokio::test]
async fn health_and_readiness_answer_without_a_token() {
    let app = spawn_app().await;
    let h = app.http.get(app.url("/healthz")).send().await.unwrap();
    assert_eq!(h.status(), 200);
    let r = app.http.get(app.url("/readyz")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["database"], "sqlite");
}

#[tokio::test]
async fn metrics_count_jobs_by_state_stages_and_uploads() {
    let app = spawn_app().await;
    app.submit_example().await;
    let before = app.http.get(app.url("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(before.contains("rigtransfer_jobs{state=\"queued\"} 1"), "{before}");
    assert!(before.contains("rigtransfer_queue_depth 1"), "{before}");
    app.run_pending_jobs().await;
    let resp = app.http.get(app.url("/metrics")).send().await.unwrap();
    assert!(resp.headers()["content-type"].to_str().unwrap().starts_with("text/plain"));
    let text = resp.text().await.unwrap();
    assert!(text.contains("rigtransfer_jobs{state=\"succeeded\"} 1"), "{text}");
    assert!(text.contains("rigtransfer_queue_depth 0"), "{text}");
    assert!(text.contains("rigtransfer_stage_duration_seconds_count{stage=\"tps\"} 1"), "{text}");
    assert!(text.contains("rigtransfer_job_duration_seconds_count 1"), "{text}");
    assert!(!text.contains("rigtransfer_upload_bytes_total 0\n"), "{text}");
}

#[tokio::test]
async fn unknown_routes_and_methods_answer_problem_json() {
    let app = spawn_app().await;
    assert_problem(app.get("/v2/nothing", TOKEN_A).await, 404, "not_found").await;
    let put = app.http.put(app.url("/v1/jobs")).bearer_auth(TOKEN_A).send().await.unwrap();
    assert_problem(put, 405, "method_not_allowed").await;
}
