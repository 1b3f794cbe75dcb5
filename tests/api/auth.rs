//! Bearer tokens and tenant isolation.

use crate::helpers::{TOKEN_A, TOKEN_B, assert_problem, spawn_app};

#[tokio::test]
async fn requests_without_a_valid_token_are_refused() {
    let app = spawn_app().await;
    let none = app.http.get(app.url("/v1/jobs")).send().await.unwrap();
    assert_eq!(none.headers()["www-authenticate"], "Bearer");
    assert_problem(none, 401, "unauthorized").await;
    assert_problem(app.get("/v1/jobs", "wrong-token").await, 401, "unauthorized").await;
    let basic = app.http.get(app.url("/v1/jobs")).basic_auth("a", Some("b")).send().await.unwrap();
    assert_problem(basic, 401, "unauthorized").await;
    let post = app.http.post(app.url("/v1/jobs")).send().await.unwrap();
    assert_problem(post, 401, "unauthorized").await;
}

#[tokio::test]
async fn another_tenants_job_answers_404_everywhere() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    app.run_pending_jobs().await;
    for path in ["", "/result", "/report", "/events"] {
        let resp = app.get(&format!("/v1/jobs/{id}{path}"), TOKEN_B).await;
        assert_problem(resp, 404, "not_found").await;
    }
    assert_problem(app.delete(&format!("/v1/jobs/{id}"), TOKEN_B).await, 404, "not_found").await;
    let list: serde_json::Value = app.get("/v1/jobs", TOKEN_B).await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().unwrap().len(), 0);
    // The owner still sees it, untouched.
    assert_eq!(app.get(&format!("/v1/jobs/{id}"), TOKEN_A).await.status(), 200);
}
