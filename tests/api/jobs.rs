//! `POST /v1/jobs`, `GET /v1/jobs`, `GET /v1/jobs/{id}`, `DELETE /v1/jobs/{id}`.

use crate::helpers::{
    Parts, TOKEN_A, TestApp, assert_problem, example, file, spawn_app, spawn_app_with,
};

#[tokio::test]
async fn a_submitted_job_runs_to_success_with_progress_and_links() {
    let app = spawn_app().await;
    let resp = app.submit(TOKEN_A, Parts::example().form()).await;
    assert_eq!(resp.status(), 202);
    let location = resp.headers()["location"].to_str().unwrap().to_owned();
    assert!(resp.headers().contains_key("retry-after"));
    let job: serde_json::Value = resp.json().await.unwrap();
    let id = job["id"].as_str().unwrap();
    assert_eq!(location, format!("/v1/jobs/{id}"));
    assert_eq!(job["state"], "queued");
    assert_eq!(job["attempts"], 0);
    assert!(id.starts_with("job_") && id.len() == 36, "{id}");

    assert_eq!(app.run_pending_jobs().await, 1);
    let job = app.job(id).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 1);
    assert_eq!(job["progress"]["fraction"], 1.0);
    assert_eq!(job["progress"]["stage"], "done");
    assert!(job["error"].is_null());
    assert!(job["finished_at"].as_str().is_some());
    assert_eq!(job["links"]["result"], format!("/v1/jobs/{id}/result"));
    assert_eq!(job["result"]["href"], format!("/v1/jobs/{id}/result"));
    assert!(job["result"]["size"].as_i64().unwrap() > 1000);
    assert_eq!(job["report"]["sha256"].as_str().unwrap().len(), 64);

    let glb = app.get(&format!("/v1/jobs/{id}/result"), TOKEN_A).await;
    assert_eq!(glb.status(), 200);
    let bytes = glb.bytes().await.unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    let report: serde_json::Value =
        app.get(&format!("/v1/jobs/{id}/report"), TOKEN_A).await.json().await.unwrap();
    assert!(report["stick"]["projection_distance"]["mean"].as_f64().unwrap() < 0.01, "{report}");
    assert!(report["timings"].as_array().unwrap().iter().any(|t| t["stage"] == "tps"));
}

#[tokio::test]
async fn jobs_are_listed_newest_first_with_a_state_filter_and_a_cursor() {
    let app = spawn_app().await;
    let mut ids = Vec::new();
    for _ in 0..3 {
        ids.push(app.submit_example().await);
    }
    // Cancel the oldest so the state filter has something to tell apart.
    assert_eq!(app.delete(&format!("/v1/jobs/{}", ids[0]), TOKEN_A).await.status(), 200);

    let page: serde_json::Value = app.get("/v1/jobs?limit=2", TOKEN_A).await.json().await.unwrap();
    let got: Vec<&str> =
        page["jobs"].as_array().unwrap().iter().map(|j| j["id"].as_str().unwrap()).collect();
    assert_eq!(got, [ids[2].as_str(), ids[1].as_str()]);
    let cursor = page["next_cursor"].as_str().unwrap();
    let page2: serde_json::Value =
        app.get(&format!("/v1/jobs?limit=2&cursor={cursor}"), TOKEN_A).await.json().await.unwrap();
    let got2: Vec<&str> =
        page2["jobs"].as_array().unwrap().iter().map(|j| j["id"].as_str().unwrap()).collect();
    assert_eq!(got2, [ids[0].as_str()]);
    assert!(page2["next_cursor"].is_null());

    let canceled: serde_json::Value =
        app.get("/v1/jobs?state=canceled", TOKEN_A).await.json().await.unwrap();
    assert_eq!(canceled["jobs"].as_array().unwrap().len(), 1);
    assert_eq!(canceled["jobs"][0]["id"], ids[0].as_str());

    assert_problem(app.get("/v1/jobs?state=sleeping", TOKEN_A).await, 400, "invalid_request").await;
    assert_problem(app.get("/v1/jobs?cursor=nonsense", TOKEN_A).await, 400, "invalid_request")
        .await;
    assert_problem(app.get("/v1/jobs?limit=0", TOKEN_A).await, 400, "invalid_request").await;
    app.run_pending_jobs().await;
}

#[tokio::test]
async fn a_retry_with_the_same_key_and_parts_returns_the_same_job() {
    let app = spawn_app().await;
    let first = app.submit_with_key(TOKEN_A, Parts::example().form(), Some("key-1")).await;
    assert_eq!(first.status(), 202);
    let first: serde_json::Value = first.json().await.unwrap();
    // A new form has a new multipart boundary: the contents decide.
    let again = app.submit_with_key(TOKEN_A, Parts::example().form(), Some("key-1")).await;
    assert_eq!(again.status(), 202);
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    let again: serde_json::Value = again.json().await.unwrap();
    assert_eq!(first["id"], again["id"]);
    let list: serde_json::Value = app.get("/v1/jobs", TOKEN_A).await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().unwrap().len(), 1);
    assert_eq!(app.run_pending_jobs().await, 1);
}

#[tokio::test]
async fn the_same_key_with_different_parts_is_refused() {
    let app = spawn_app().await;
    let first = app.submit_with_key(TOKEN_A, Parts::example().form(), Some("key-2")).await;
    assert_eq!(first.status(), 202);
    let mut parts = Parts::example();
    parts.options = Some(r#"{"max_influences": 5}"#.into());
    let resp = app.submit_with_key(TOKEN_A, parts.form(), Some("key-2")).await;
    let body = assert_problem(resp, 422, "idempotency_key_reused").await;
    assert!(body["detail"].as_str().unwrap().contains("Idempotency-Key"));
    app.run_pending_jobs().await;
}

#[tokio::test]
async fn bad_parts_are_refused_at_submission_naming_the_part() {
    let app = spawn_app().await;
    let mut missing = reqwest::multipart::Form::new();
    missing = missing.part("source", file("s.glb", &example("source_rig.glb")));
    let body = assert_problem(app.submit(TOKEN_A, missing).await, 422, "missing_part").await;
    assert!(body["detail"].as_str().unwrap().contains("source_landmarks"), "{body}");

    let mut parts = Parts::example();
    parts.source_landmarks = file("lm.json", b"{\"landmarks\": 3}");
    let body =
        assert_problem(app.submit(TOKEN_A, parts.form()).await, 422, "invalid_landmarks").await;
    assert!(body["detail"].as_str().unwrap().contains("source_landmarks"), "{body}");

    let mut parts = Parts::example();
    parts.target_landmarks =
        file("lm.json", br#"{"units": "furlong", "landmarks": [{"name": "a", "vertex": 1}]}"#);
    let body =
        assert_problem(app.submit(TOKEN_A, parts.form()).await, 422, "invalid_landmarks").await;
    let detail = body["detail"].as_str().unwrap();
    assert!(detail.contains("target_landmarks") && detail.contains("furlong"), "{body}");

    let mut parts = Parts::example();
    parts.options = Some(r#"{"max_influences": 99}"#.into());
    let body =
        assert_problem(app.submit(TOKEN_A, parts.form()).await, 422, "invalid_options").await;
    assert!(body["detail"].as_str().unwrap().contains("max_influences"), "{body}");

    let mut parts = Parts::example();
    parts.options = Some(r#"{"max_influence": 4}"#.into());
    assert_problem(app.submit(TOKEN_A, parts.form()).await, 422, "invalid_options").await;

    let mut parts = Parts::example();
    parts.source = file("s.png", b"\x89PNG\r\n\x1a\n not a rig");
    let body = assert_problem(app.submit(TOKEN_A, parts.form()).await, 422, "invalid_source").await;
    assert!(body["detail"].as_str().unwrap().contains("part source"), "{body}");

    let mut parts = Parts::example();
    let glb = example("source_rig.glb");
    parts.source = file("cut.glb", &glb[..glb.len() / 2]);
    let body = assert_problem(app.submit(TOKEN_A, parts.form()).await, 422, "invalid_source").await;
    assert!(body["detail"].as_str().unwrap().contains("truncated"), "{body}");

    let extra = Parts::example().form().text("colour", "blue");
    assert_problem(app.submit(TOKEN_A, extra).await, 422, "unknown_part").await;

    let dup = Parts::example().form().part("target", file("t.glb", &example("target.glb")));
    assert_problem(app.submit(TOKEN_A, dup).await, 422, "duplicate_part").await;

    let not_multipart = app
        .http
        .post(app.url("/v1/jobs"))
        .bearer_auth(TOKEN_A)
        .json(&serde_json::json!({"source": "x"}))
        .send()
        .await
        .unwrap();
    assert_problem(not_multipart, 415, "unsupported_media_type").await;

    // Nothing was queued by any of these.
    assert_eq!(app.run_pending_jobs().await, 0);
}

/// Submits `parts`, which the API accepts (202), runs the job and returns its id and its
/// state, which must be `failed`.
/// Submits `parts`, runs the queue and answers the job's id and its view, which must be
/// in `state`.
async fn job_run_to(app: &TestApp, parts: Parts, state: &str) -> (String, serde_json::Value) {
    let resp = app.submit(TOKEN_A, parts.form()).await;
    assert_eq!(resp.status(), 202);
    let id = resp.json::<serde_json::Value>().await.unwrap()["id"].as_str().unwrap().to_owned();
    app.run_pending_jobs().await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], state, "{job}");
    (id, job)
}

async fn failed_job(app: &TestApp, parts: Parts) -> (String, serde_json::Value) {
    job_run_to(app, parts, "failed").await
}

#[tokio::test]
async fn input_the_engine_rejects_fails_the_job_with_the_engines_message() {
    let app = spawn_app().await;
    let mut parts = Parts::example();
    // Landmark names that the source does not share: well-formed, so accepted, but the
    // engine cannot pair them.
    let lm = String::from_utf8(example("target_landmarks.json").to_vec()).unwrap();
    let renamed = lm.replace("\"name\": \"", "\"name\": \"other_");
    parts.target_landmarks = file("target_landmarks.json", renamed.as_bytes());
    let (id, job) = failed_job(&app, parts).await;
    assert_eq!(job["attempts"], 1, "bad input is not retried");
    let error = &job["error"];
    assert_eq!(error["code"], "transfer_failed", "{job}");
    assert_eq!(error["status"], 422);
    assert!(error["detail"].as_str().unwrap().contains("landmark"), "{job}");
    assert!(job["result"].is_null());
    assert_problem(
        app.get(&format!("/v1/jobs/{id}/result"), TOKEN_A).await,
        409,
        "job_not_finished",
    )
    .await;
}

#[tokio::test]
async fn target_landmarks_in_another_unit_than_the_mesh_fail_the_job_naming_them() {
    let app = spawn_app().await;
    let mut parts = Parts::example();
    // The example's landmarks written in centimetres for a mesh in metres: a well-formed
    // file, and a TPS fits it, but its face is a hundred times too large and elsewhere.
    let mut lm: serde_json::Value =
        serde_json::from_slice(&example("target_landmarks.json")).unwrap();
    for entry in lm["landmarks"].as_array_mut().unwrap() {
        for x in entry["position"].as_array_mut().unwrap() {
            *x = serde_json::json!(x.as_f64().unwrap() * 100.0);
        }
    }
    parts.target_landmarks = file("target_landmarks.json", &serde_json::to_vec(&lm).unwrap());
    let (_, job) = failed_job(&app, parts).await;
    let error = &job["error"];
    assert_eq!(error["code"], "transfer_failed", "{job}");
    assert_eq!(error["status"], 422);
    let detail = error["detail"].as_str().unwrap();
    assert!(detail.contains("target landmarks lie off the target mesh"), "{detail}");
    assert!(detail.contains("scene coordinates and units"), "{detail}");
    assert!(job["result"].is_null());
}

/// A target file that holds several meshes (here the rig itself: the face, its teeth,
/// eyeballs and muscle sheets) is read at the mesh its landmark file names; without that
/// name the job fails as `invalid_target`, listing the meshes.
#[tokio::test]
async fn a_target_with_several_meshes_is_read_at_the_mesh_its_landmark_file_names() {
    let app = spawn_app().await;
    let named: serde_json::Value =
        serde_json::from_slice(&example("source_landmarks.json")).unwrap();
    assert_eq!(named["mesh"], "Face");
    let mut parts = Parts::example();
    parts.target = file("whole_character.glb", &example("source_rig.glb"));
    parts.target_landmarks = file("target_landmarks.json", &example("source_landmarks.json"));
    let (id, _) = job_run_to(&app, parts, "succeeded").await;
    let report: serde_json::Value =
        app.get(&format!("/v1/jobs/{id}/report"), TOKEN_A).await.json().await.unwrap();
    assert_eq!(report["correspondence"]["n_target_vertices"], 11_248);
    let chose = |w: &serde_json::Value| {
        w.as_str().is_some_and(|w| w.contains(r#"the landmark file's mesh "Face" was used"#))
    };
    assert!(report["warnings"].as_array().unwrap().iter().any(chose), "{}", report["warnings"]);

    let mut unnamed = named;
    unnamed.as_object_mut().unwrap().remove("mesh");
    let mut parts = Parts::example();
    parts.target = file("whole_character.glb", &example("source_rig.glb"));
    parts.target_landmarks = file("target_landmarks.json", &serde_json::to_vec(&unnamed).unwrap());
    let (_, job) = failed_job(&app, parts).await;
    let error = &job["error"];
    assert_eq!(error["code"], "invalid_target", "{job}");
    let detail = error["detail"].as_str().unwrap();
    assert!(detail.contains("10 mesh nodes"), "{detail}");
    assert!(detail.contains("Face") && detail.contains("TeethUpper"), "{detail}");
}

#[tokio::test]
async fn a_corrupt_glb_that_passes_the_cheap_checks_fails_as_invalid_source() {
    let app = spawn_app().await;
    // A GLB header with the right length around a JSON chunk that is not glTF.
    let json = b"{\"nope\": true}  ";
    let mut glb = Vec::new();
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&u32::try_from(12 + 8 + json.len()).unwrap().to_le_bytes());
    glb.extend_from_slice(&u32::try_from(json.len()).unwrap().to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(json);
    let mut parts = Parts::example();
    parts.source = file("bad.glb", &glb);
    let resp = app.submit(TOKEN_A, parts.form()).await;
    assert_eq!(resp.status(), 202);
    let id = resp.json::<serde_json::Value>().await.unwrap()["id"].as_str().unwrap().to_owned();
    app.run_pending_jobs().await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], "failed");
    assert_eq!(job["error"]["code"], "invalid_source", "{job}");
    assert!(job["error"]["detail"].as_str().unwrap().starts_with("part source: "), "{job}");
}

#[tokio::test]
async fn a_queued_job_is_canceled_at_once_and_never_runs() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    let resp = app.delete(&format!("/v1/jobs/{id}"), TOKEN_A).await;
    assert_eq!(resp.status(), 200);
    let job: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(job["state"], "canceled");
    assert_eq!(app.run_pending_jobs().await, 0);
    assert_eq!(app.job(&id).await["state"], "canceled");
}

#[tokio::test]
async fn a_running_job_stops_at_the_next_stage_when_canceled() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    let claimed = app.worker.claim().await.expect("a job to claim");
    assert_eq!(claimed.job_id(), id);
    assert_eq!(app.job(&id).await["state"], "running");
    let resp = app.delete(&format!("/v1/jobs/{id}"), TOKEN_A).await;
    assert_eq!(resp.status(), 202);
    let job: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(job["state"], "running");
    assert_eq!(job["cancel_requested"], true);
    claimed.run().await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], "canceled", "{job}");
    assert!(job["result"].is_null());
}

#[tokio::test]
async fn deleting_a_finished_job_removes_it_and_its_outputs() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    app.run_pending_jobs().await;
    let results = app.dir.join("blobs/results").join(&id);
    assert!(results.is_dir());
    let resp = app.delete(&format!("/v1/jobs/{id}"), TOKEN_A).await;
    assert_eq!(resp.status(), 204);
    assert_problem(app.get(&format!("/v1/jobs/{id}"), TOKEN_A).await, 404, "not_found").await;
    assert!(!results.join("1/result.glb").exists());
    // The inputs were used by this job alone, so they are gone too.
    let n_blobs = walk(&app.dir.join("blobs/sha256"));
    assert_eq!(n_blobs, 0);
}

fn walk(dir: &std::path::Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries.map(|e| e.unwrap().path()).map(|p| if p.is_dir() { walk(&p) } else { 1 }).sum()
}

#[tokio::test]
async fn parts_over_the_size_limit_are_refused_with_413_and_leave_nothing() {
    let app = spawn_app_with(|c| c.upload.max_part_bytes = 1 << 20).await;
    let resp = app.submit(TOKEN_A, Parts::example().form()).await;
    let body = assert_problem(resp, 413, "payload_too_large").await;
    assert!(body["detail"].as_str().unwrap().contains("part source"), "{body}");
    assert_eq!(walk(&app.dir.join("tmp")), 0, "temporary uploads are removed");
    assert_eq!(walk(&app.dir.join("blobs/sha256")), 0);
    assert_eq!(app.run_pending_jobs().await, 0);
}

#[tokio::test]
async fn a_full_queue_answers_503_with_retry_after() {
    let app = spawn_app_with(|c| c.queue.max_queued_jobs = 1).await;
    app.submit_example().await;
    let resp = app.submit(TOKEN_A, Parts::example().form()).await;
    assert!(resp.headers().contains_key("retry-after"));
    assert_problem(resp, 503, "queue_full").await;
    app.run_pending_jobs().await;
}

#[tokio::test]
async fn an_io_failure_is_retried_up_to_max_attempts_then_fails_the_job() {
    let app = spawn_app().await;
    let id = app.submit_example().await;
    // Lose the stored inputs: every attempt now fails on I/O, which is retried (the test
    // configuration has no back-off) until the attempts run out.
    std::fs::remove_dir_all(app.dir.join("blobs/sha256")).unwrap();
    assert_eq!(app.run_pending_jobs().await, 3);
    let job = app.job(&id).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert_eq!(job["attempts"], 3);
    assert_eq!(job["error"]["code"], "io_error");
    assert!(job["error"]["detail"].as_str().unwrap().contains("loading input"), "{job}");
}

#[tokio::test]
async fn an_upload_cut_off_half_way_leaves_nothing_behind_and_no_job() {
    use tokio::io::AsyncWriteExt as _;
    let app = spawn_app().await;
    let source = example("source_rig.glb");
    let landmarks = example("source_landmarks.json");
    let boundary = "cutoffboundary";
    let mut head = Vec::new();
    head.extend_from_slice(
        format!(
            "--{boundary}\r\nContent-Disposition: form-data; name=\"source_landmarks\"; filename=\"s.json\"\r\n\r\n"
        )
        .as_bytes(),
    );
    head.extend_from_slice(&landmarks);
    head.extend_from_slice(
        format!(
            "\r\n--{boundary}\r\nContent-Disposition: form-data; name=\"source\"; filename=\"s.glb\"\r\n\r\n"
        )
        .as_bytes(),
    );
    // Announce the whole body, send a part of it, then hang up as a crashing client would.
    let announced = head.len() + source.len() + 1000;
    let addr = app.base.trim_start_matches("http://").to_owned();
    let mut stream = tokio::net::TcpStream::connect(&addr).await.unwrap();
    let request = format!(
        "POST /v1/jobs HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {TOKEN_A}\r\n\
         Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {announced}\r\n\r\n"
    );
    stream.write_all(request.as_bytes()).await.unwrap();
    stream.write_all(&head).await.unwrap();
    stream.write_all(&source[..source.len() / 2]).await.unwrap();
    stream.flush().await.unwrap();
    drop(stream);
    // The server notices the hang-up on its own schedule; wait for that event, bounded.
    let mut left = usize::MAX;
    for _ in 0..500 {
        left = walk(&app.dir.join("tmp"));
        if left == 0 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert_eq!(left, 0, "the partial upload's temporary files are removed");
    let list: serde_json::Value = app.get("/v1/jobs", TOKEN_A).await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().map(Vec::len), Some(0), "no job is created: {list}");
    assert_eq!(walk(&app.dir.join("blobs/sha256")), 0, "no blob is kept");
    assert_eq!(app.run_pending_jobs().await, 0);
}

#[tokio::test]
async fn jobs_on_the_same_source_reuse_its_parsed_rig_and_placement_and_give_the_same_result() {
    let app = spawn_app().await;
    let mut runs = Vec::new();
    // The third job reads the source with another option that changes reading
    // (`skin_mesh`, naming the mesh the default picks anyway): a different cache key. So
    // does the fourth's source landmark file, which names no mesh (the example's says
    // "Face", which would choose the skin of several).
    let mut unnamed: serde_json::Value =
        serde_json::from_slice(&example("source_landmarks.json")).unwrap();
    assert_eq!(unnamed.as_object_mut().unwrap().remove("mesh"), Some(serde_json::json!("Face")));
    let unnamed = serde_json::to_vec(&unnamed).unwrap();
    let jobs =
        [(None, false), (None, false), (Some(r#"{"skin_mesh": "Face"}"#), false), (None, true)];
    for (options, without_mesh) in jobs {
        let mut parts = Parts::example();
        parts.options = options.map(str::to_owned);
        if without_mesh {
            parts.source_landmarks = file("source_landmarks.json", &unnamed);
        }
        let resp = app.submit(TOKEN_A, parts.form()).await;
        assert_eq!(resp.status(), 202);
        let job: serde_json::Value = resp.json().await.unwrap();
        let id = job["id"].as_str().unwrap().to_owned();
        // One at a time, so the first has been kept when the second starts.
        assert_eq!(app.run_pending_jobs().await, 1);
        assert_eq!(app.job(&id).await["state"], "succeeded");
        let report: serde_json::Value =
            app.get(&format!("/v1/jobs/{id}/report"), TOKEN_A).await.json().await.unwrap();
        let glb = app.get(&format!("/v1/jobs/{id}/result"), TOKEN_A).await.bytes().await.unwrap();
        runs.push((report, glb));
    }
    let cached: Vec<bool> =
        runs.iter().map(|(r, _)| r["source_from_cache"].as_bool().unwrap()).collect();
    assert_eq!(cached, [false, true, false, false]);
    let placed_before: Vec<bool> =
        runs.iter().map(|(r, _)| r["layers"]["placement_reused"].as_bool().unwrap()).collect();
    assert_eq!(
        placed_before,
        [false, true, false, false],
        "the second job skips placing the layers"
    );
    assert_eq!(runs[0].1, runs[3].1, "one skinned mesh is the skin whatever the landmarks say");
    assert_eq!(runs[0].1, runs[1].1, "the reused rig gives the same GLB, byte for byte");
    assert_eq!(
        runs[0].0["influence_objects"], runs[1].0["influence_objects"],
        "and the same Fig. 15 distances"
    );
    assert_eq!(runs[0].0["warnings"], runs[1].0["warnings"], "and the same source warnings");
    let metrics = app.http.get(app.url("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(
        metrics.contains("rigtransfer_source_cache_lookups_total{result=\"hit\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("rigtransfer_source_cache_lookups_total{result=\"miss\"} 3"),
        "{metrics}"
    );
}
