//! `spawn_app` and the requests the tests share.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use reqwest::multipart::{Form, Part};
use rigtransfer::jobs::WorkerHandle;

pub const TOKEN_A: &str = "token-a";
pub const TOKEN_B: &str = "token-b";

/// A running service with a manual worker.
pub struct TestApp {
    pub base: String,
    pub http: reqwest::Client,
    pub worker: WorkerHandle,
    pub dir: PathBuf,
    _tmp: tempfile::TempDir, // holds the SQLite file and blobs; dropped last
}

fn init_test_tracing() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        if std::env::var_os("TEST_LOG").is_some() {
            rigtransfer::telemetry::init(rigtransfer::config::LogFormat::Text);
        }
    });
}

/// Starts the service with [`rigtransfer::Config::for_tests`].
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

/// Starts the service with the test configuration changed by `tweak`.
pub async fn spawn_app_with(tweak: impl FnOnce(&mut rigtransfer::Config)) -> TestApp {
    init_test_tracing();
    let tmp = tempfile::tempdir().expect("create temp dir");
    let mut config = rigtransfer::Config::for_tests(tmp.path());
    tweak(&mut config);
    let app = rigtransfer::App::build(config).await.expect("build app");
    // The listener is already bound, so the spawned server cannot race the first request.
    let base = format!("http://{}", app.local_addr());
    let worker = app.worker_handle();
    tokio::spawn(app.run_until_stopped(std::future::pending::<()>()));
    TestApp { base, http: reqwest::Client::new(), worker, dir: tmp.path().to_path_buf(), _tmp: tmp }
}

/// The bundled example's file `name`.
pub fn example(name: &str) -> Arc<Vec<u8>> {
    type Cache = std::sync::Mutex<Vec<(String, Arc<Vec<u8>>)>>;
    static FILES: OnceLock<Cache> = OnceLock::new();
    let files = FILES.get_or_init(Default::default);
    let mut files = files.lock().unwrap();
    if let Some((_, bytes)) = files.iter().find(|(n, _)| n == name) {
        return Arc::clone(bytes);
    }
    let path = example_dir().join(name);
    let bytes =
        Arc::new(std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())));
    files.push((name.to_owned(), Arc::clone(&bytes)));
    bytes
}

pub fn example_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/ict")
}

/// A file part.
pub fn file(name: &str, bytes: &[u8]) -> Part {
    Part::bytes(bytes.to_vec()).file_name(name.to_owned())
}

/// The parts of one example job, each replaceable.
pub struct Parts {
    pub source: Part,
    pub source_landmarks: Part,
    pub target: Part,
    pub target_landmarks: Part,
    pub options: Option<String>,
}

impl Parts {
    /// The bundled example.
    pub fn example() -> Self {
        Self {
            source: file("source_rig.glb", &example("source_rig.glb")),
            source_landmarks: file("source_landmarks.json", &example("source_landmarks.json")),
            target: file("target.glb", &example("target.glb")),
            target_landmarks: file("target_landmarks.json", &example("target_landmarks.json")),
            options: None,
        }
    }

    pub fn form(self) -> Form {
        let mut form = Form::new()
            .part("source", self.source)
            .part("source_landmarks", self.source_landmarks)
            .part("target", self.target)
            .part("target_landmarks", self.target_landmarks);
        if let Some(o) = self.options {
            form = form.text("options", o);
        }
        form
    }
}

impl Drop for TestApp {
    /// A forgotten job fails the test instead of hiding: none may be left queued or running.
    fn drop(&mut self) {
        if std::thread::panicking() {
            return;
        }
        let url = rigtransfer::config::sqlite_url(&self.dir.join("rigtransfer.db"));
        let counts = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            rt.block_on(async {
                let store = rigtransfer::store::Store::connect(&url.into()).await.unwrap();
                let counts = store.counts_by_state().await.unwrap();
                store.close().await;
                counts
            })
        })
        .join()
        .unwrap();
        for (state, n) in counts {
            assert!(
                !(n > 0 && (state == "queued" || state == "running")),
                "the test left {n} job(s) {state}; run them with run_pending_jobs()"
            );
        }
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn get(&self, path: &str, token: &str) -> reqwest::Response {
        self.http
            .get(self.url(path))
            .bearer_auth(token)
            .send()
            .await
            .expect("request reaches server")
    }

    pub async fn delete(&self, path: &str, token: &str) -> reqwest::Response {
        self.http
            .delete(self.url(path))
            .bearer_auth(token)
            .send()
            .await
            .expect("request reaches server")
    }

    pub async fn submit(&self, token: &str, form: Form) -> reqwest::Response {
        self.submit_with_key(token, form, None).await
    }

    pub async fn submit_with_key(
        &self,
        token: &str,
        form: Form,
        key: Option<&str>,
    ) -> reqwest::Response {
        let mut req = self.http.post(self.url("/v1/jobs")).bearer_auth(token).multipart(form);
        if let Some(k) = key {
            req = req.header("idempotency-key", k);
        }
        req.send().await.expect("request reaches server")
    }

    /// Submits the example job as tenant A; answers its id.
    pub async fn submit_example(&self) -> String {
        let resp = self.submit(TOKEN_A, Parts::example().form()).await;
        assert_eq!(resp.status(), 202, "{}", resp.text().await.unwrap());
        let job: serde_json::Value = resp.json().await.unwrap();
        job["id"].as_str().unwrap().to_owned()
    }

    pub async fn job(&self, id: &str) -> serde_json::Value {
        let resp = self.get(&format!("/v1/jobs/{id}"), TOKEN_A).await;
        assert_eq!(resp.status(), 200);
        resp.json().await.unwrap()
    }

    pub async fn upload_asset(&self, token: &str, bytes: &[u8]) -> reqwest::Response {
        self.http
            .post(self.url("/v1/assets"))
            .bearer_auth(token)
            .body(bytes.to_vec())
            .send()
            .await
            .expect("request reaches server")
    }

    /// Runs queued jobs until none are left; tests never sleep.
    pub async fn run_pending_jobs(&self) -> usize {
        self.worker.drain().await
    }
}

/// Asserts a problem+json body with `status` and `code`; answers it.
pub async fn assert_problem(resp: reqwest::Response, status: u16, code: &str) -> serde_json::Value {
    assert_eq!(resp.status(), status, "status of {}", resp.url());
    let ct = resp.headers().get("content-type").map(|v| v.to_str().unwrap().to_owned());
    assert_eq!(ct.as_deref(), Some("application/problem+json"));
    let body: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(body["code"], code, "{body}");
    assert_eq!(body["status"], status, "{body}");
    assert_eq!(body["type"], format!("urn:rigtransfer:problem:{code}"), "{body}");
    assert!(body["title"].as_str().is_some_and(|t| !t.is_empty()), "{body}");
    assert!(body["detail"].as_str().is_some_and(|t| !t.is_empty()), "{body}");
    body
}
