//! `GET /v1/jobs/{id}/events`: server-sent events of state and progress.

use futures::StreamExt as _;

use crate::helpers::{TOKEN_A, spawn_app};

/// Reads the stream to its end (it ends after a final state), collecting the jobs sent;
/// bounded by the number of events, not by a clock.
async fn collect_events(base: String, http: reqwest::Client, id: String) -> Vec<serde_json::Value> {
    let resp =
        http.get(format!("{base}/v1/jobs/{id}/events")).bearer_auth(TOKEN_A).send().await.unwrap();
    assert_eq!(resp.status(), 200);
    assert!(resp.headers()["content-type"].to_str().unwrap().starts_with("text/event-stream"));
    let mut body = resp.bytes_stream();
    let mut text = String::new();
    let mut jobs = Vec::new();
    while let Some(chunk) = body.next().await {
        text.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
        while let Some(end) = text.find("\n\n") {
            let event: String = text.drain(..end + 2).collect();
            if event.lines().any(|l| l == "event: job") {
                let data = event.lines().find_map(|l| l.strip_prefix("data: ")).unwrap();
                jobs.push(serde_json::from_str(data).unwrap());
            }
        }
        assert!(jobs.len() < 200, "the stream did not end");
    }
    jobs
}

#[tokio::test]
async fn the_event_stream_follows_a_job_through_its_stages_to_the_end() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    let reader = tokio::spawn(collect_events(app.base.clone(), app.http.clone(), id.clone()));
    app.run_pending_jobs().await;
    let jobs = reader.await.unwrap();
    assert_eq!(jobs.first().unwrap()["id"], id.as_str());
    assert_eq!(jobs.last().unwrap()["state"], "succeeded");
    let fractions: Vec<f64> =
        jobs.iter().map(|j| j["progress"]["fraction"].as_f64().unwrap()).collect();
    assert!(fractions.windows(2).all(|w| w[0] <= w[1]), "{fractions:?}");

    // A stream opened after the end sends the final state and closes.
    let after = collect_events(app.base.clone(), app.http.clone(), id.clone()).await;
    assert_eq!(after.len(), 1);
    assert_eq!(after[0]["state"], "succeeded");
}
