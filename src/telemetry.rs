//! Logs and metrics: the tracing subscriber, and the in-process counters and histograms
//! that `GET /metrics` renders as Prometheus text.
//!
//! Gauges that live in the database (jobs by state, queue depth) are read at scrape time
//! by the handler, so every API node reports the same figures; what is counted here is
//! this process's own work (uploads, finished jobs, stage and job durations).

use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::config::LogFormat;

/// Installs the global tracing subscriber. `RUST_LOG` overrides the default filter
/// (`info`, with sqlx's per-statement logs at `warn`). Calling it twice is harmless.
pub fn init(format: LogFormat) {
    init_with_default(format, "info,sqlx=warn");
}

/// Installs the global tracing subscriber with `default_filter` unless `RUST_LOG` is set.
pub fn init_with_default(format: LogFormat, default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder.json().flatten_event(true).try_init(),
    };
}

/// Upper bounds (seconds) of the duration histograms' buckets.
const BUCKETS_S: [f64; 12] = [0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0];

/// A Prometheus histogram with fixed buckets.
#[derive(Debug, Default, Clone)]
struct Histogram {
    counts: [u64; BUCKETS_S.len()],
    count: u64,
    sum: f64,
}

impl Histogram {
    fn observe(&mut self, seconds: f64) {
        for (bound, c) in BUCKETS_S.iter().zip(&mut self.counts) {
            if seconds <= *bound {
                *c += 1;
            }
        }
        self.count += 1;
        self.sum += seconds;
    }

    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (bound, c) in BUCKETS_S.iter().zip(&self.counts) {
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{bound}\"}} {c}");
        }
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}", self.count);
        let braces = if labels.is_empty() { String::new() } else { format!("{{{labels}}}") };
        let _ = writeln!(out, "{name}_sum{braces} {}", self.sum);
        let _ = writeln!(out, "{name}_count{braces} {}", self.count);
    }
}

/// This process's counters.
#[derive(Debug, Default)]
pub struct Metrics {
    upload_bytes: AtomicU64,
    jobs_submitted: AtomicU64,
    /// Finished attempts by outcome (`succeeded`, `failed`, `canceled`, `retried`).
    outcomes: Mutex<Vec<(String, u64)>>,
    stage_seconds: Mutex<Vec<(String, Histogram)>>,
    job_seconds: Mutex<Histogram>,
    source_cache_hits: AtomicU64,
    source_cache_misses: AtomicU64,
}

impl Metrics {
    /// Counts bytes received in uploads.
    pub fn add_upload_bytes(&self, n: u64) {
        self.upload_bytes.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts one accepted submission.
    pub fn job_submitted(&self) {
        self.jobs_submitted.fetch_add(1, Ordering::Relaxed);
    }

    /// Records how an attempt ended and how long it ran.
    pub fn job_finished(&self, outcome: &str, seconds: f64) {
        let mut outcomes = self.outcomes.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        match outcomes.iter_mut().find(|(o, _)| o == outcome) {
            Some((_, n)) => *n += 1,
            None => outcomes.push((outcome.to_owned(), 1)),
        }
        drop(outcomes);
        self.job_seconds.lock().unwrap_or_else(std::sync::PoisonError::into_inner).observe(seconds);
    }

    /// Counts one look-up of a job's source among the parsed sources kept.
    pub fn source_lookup(&self, hit: bool) {
        let counter = if hit { &self.source_cache_hits } else { &self.source_cache_misses };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// Records one stage's duration.
    pub fn stage_finished(&self, stage: &str, seconds: f64) {
        let mut stages =
            self.stage_seconds.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        match stages.iter_mut().find(|(s, _)| s == stage) {
            Some((_, h)) => h.observe(seconds),
            None => {
                let mut h = Histogram::default();
                h.observe(seconds);
                stages.push((stage.to_owned(), h));
            }
        }
    }

    /// Renders the counters, plus the database gauges given, as Prometheus text.
    #[must_use]
    pub fn render(&self, jobs_by_state: &[(String, i64)]) -> String {
        let mut out = String::new();
        out.push_str("# HELP rigtransfer_jobs Jobs in the database by state.\n");
        out.push_str("# TYPE rigtransfer_jobs gauge\n");
        for state in crate::jobs::JobState::ALL {
            let n = jobs_by_state.iter().find(|(s, _)| s == state.as_str()).map_or(0, |(_, n)| *n);
            let _ = writeln!(out, "rigtransfer_jobs{{state=\"{}\"}} {n}", state.as_str());
        }
        let queued = jobs_by_state.iter().find(|(s, _)| s == "queued").map_or(0, |(_, n)| *n);
        out.push_str("# HELP rigtransfer_queue_depth Jobs waiting for a worker.\n");
        out.push_str("# TYPE rigtransfer_queue_depth gauge\n");
        let _ = writeln!(out, "rigtransfer_queue_depth {queued}");
        out.push_str("# HELP rigtransfer_upload_bytes_total Bytes received in uploads.\n");
        out.push_str("# TYPE rigtransfer_upload_bytes_total counter\n");
        let _ = writeln!(
            out,
            "rigtransfer_upload_bytes_total {}",
            self.upload_bytes.load(Ordering::Relaxed)
        );
        out.push_str("# HELP rigtransfer_jobs_submitted_total Jobs accepted by this process.\n");
        out.push_str("# TYPE rigtransfer_jobs_submitted_total counter\n");
        let _ = writeln!(
            out,
            "rigtransfer_jobs_submitted_total {}",
            self.jobs_submitted.load(Ordering::Relaxed)
        );
        out.push_str(
            "# HELP rigtransfer_job_attempts_total Attempts finished by this process, by outcome.\n",
        );
        out.push_str("# TYPE rigtransfer_job_attempts_total counter\n");
        for (outcome, n) in
            self.outcomes.lock().unwrap_or_else(std::sync::PoisonError::into_inner).iter()
        {
            let _ = writeln!(out, "rigtransfer_job_attempts_total{{outcome=\"{outcome}\"}} {n}");
        }
        out.push_str(
            "# HELP rigtransfer_source_cache_lookups_total Look-ups of a job's source among the \
             parsed sources this worker keeps, by result.\n",
        );
        out.push_str("# TYPE rigtransfer_source_cache_lookups_total counter\n");
        for (result, counter) in
            [("hit", &self.source_cache_hits), ("miss", &self.source_cache_misses)]
        {
            let n = counter.load(Ordering::Relaxed);
            let _ =
                writeln!(out, "rigtransfer_source_cache_lookups_total{{result=\"{result}\"}} {n}");
        }
        out.push_str("# HELP rigtransfer_job_duration_seconds Duration of job attempts.\n");
        out.push_str("# TYPE rigtransfer_job_duration_seconds histogram\n");
        self.job_seconds.lock().unwrap_or_else(std::sync::PoisonError::into_inner).render(
            &mut out,
            "rigtransfer_job_duration_seconds",
            "",
        );
        out.push_str("# HELP rigtransfer_stage_duration_seconds Duration of pipeline stages.\n");
        out.push_str("# TYPE rigtransfer_stage_duration_seconds histogram\n");
        for (stage, h) in
            self.stage_seconds.lock().unwrap_or_else(std::sync::PoisonError::into_inner).iter()
        {
            h.render(&mut out, "rigtransfer_stage_duration_seconds", &format!("stage=\"{stage}\""));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_are_cumulative() {
        let m = Metrics::default();
        m.stage_finished("tps", 0.02);
        m.stage_finished("tps", 3.0);
        let text = m.render(&[("queued".into(), 4)]);
        assert!(
            text.contains("rigtransfer_stage_duration_seconds_bucket{stage=\"tps\",le=\"0.05\"} 1")
        );
        assert!(
            text.contains("rigtransfer_stage_duration_seconds_bucket{stage=\"tps\",le=\"5\"} 2")
        );
        assert!(text.contains("rigtransfer_stage_duration_seconds_count{stage=\"tps\"} 2"));
        assert!(text.contains("rigtransfer_queue_depth 4"));
        assert!(text.contains("rigtransfer_jobs{state=\"running\"} 0"));
    }
}
