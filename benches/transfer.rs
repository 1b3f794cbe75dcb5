//! Release benchmark: time per stage and peak memory of the ICT rig onto each development
//! target, end to end including glTF read and write.
//!
//! `cargo bench --bench transfer` prints one table. Peak memory is the kernel's high-water
//! mark (VmHWM) of a child process that runs one transfer, so each row is measured alone.
//! Times are the median of `RIGTRANSFER_BENCH_RUNS` (default 5) in-process runs.

#![expect(clippy::unwrap_used, reason = "a benchmark fails loudly")]

use std::path::{Path, PathBuf};
use std::time::Instant;

use rigtransfer::gltf_io::{self, Limits};
use rigtransfer::rig::landmarks::Landmarks;
use rigtransfer::transfer::{self, Hooks, Input, Options};

const TARGETS: [&str; 4] = ["permuted", "decimated", "units", "sparse"];

fn data_dir() -> PathBuf {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/ict");
    if shared.exists() {
        shared
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/ict")
    }
}

/// One end-to-end run; returns (stage, ms) pairs.
fn run_once(dir: &Path, name: &str) -> Vec<(String, f64)> {
    let t0 = Instant::now();
    let limits = Limits::default();
    let source_bytes = std::fs::read(dir.join("source_rig.glb")).unwrap();
    let (source, _) = gltf_io::read_rig(&source_bytes, None, &limits).unwrap();
    let source_lm =
        Landmarks::from_json(&std::fs::read(dir.join("source_landmarks.json")).unwrap()).unwrap();
    let target_bytes = std::fs::read(dir.join(format!("target_dev_{name}.glb"))).unwrap();
    let (target, _) = gltf_io::read_target(&target_bytes, None, &limits).unwrap();
    let target_lm = Landmarks::from_json(
        &std::fs::read(dir.join(format!("target_dev_{name}_landmarks.json"))).unwrap(),
    )
    .unwrap();
    let read_ms = t0.elapsed().as_secs_f64() * 1e3;
    let input = Input {
        source: &source,
        source_landmarks: &source_lm,
        target: &target,
        target_landmarks: &target_lm,
    };
    let out = transfer::run(input, &Options::default(), Hooks::default()).unwrap();
    let t1 = Instant::now();
    let glb = gltf_io::write_glb(&out.rig, &serde_json::Value::Null).unwrap();
    std::hint::black_box(glb);
    let write_ms = t1.elapsed().as_secs_f64() * 1e3;
    let mut stages = vec![("read".to_owned(), read_ms)];
    stages.extend(out.report.timings.iter().map(|t| (t.stage.clone(), t.ms)));
    stages.push(("write".into(), write_ms));
    stages.push(("total".into(), t0.elapsed().as_secs_f64() * 1e3));
    stages
}

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let dir = data_dir();
    if let Ok(name) = std::env::var("RIGTRANSFER_BENCH_CHILD") {
        run_once(&dir, &name);
        println!("{}", peak_rss_mib());
        return;
    }
    let runs: usize =
        std::env::var("RIGTRANSFER_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
    let targets: Vec<&str> = TARGETS
        .iter()
        .copied()
        .filter(|t| dir.join(format!("target_dev_{t}.glb")).exists())
        .collect();
    let mut header_done = false;
    for name in targets {
        let mut samples: Vec<Vec<(String, f64)>> =
            (0..runs).map(|_| run_once(&dir, name)).collect();
        let stages: Vec<String> = samples[0].iter().map(|s| s.0.clone()).collect();
        if !header_done {
            print!("| target | peak MiB |");
            for s in &stages {
                print!(" {s} ms |");
            }
            println!();
            println!("|---|---|{}", "---|".repeat(stages.len()));
            header_done = true;
        }
        let child = std::process::Command::new(std::env::current_exe().unwrap())
            .env("RIGTRANSFER_BENCH_CHILD", name)
            .output()
            .unwrap();
        let peak = String::from_utf8_lossy(&child.stdout).trim().to_owned();
        print!("| {name} | {peak:.6} |");
        for (i, _) in stages.iter().enumerate() {
            let mut v: Vec<f64> = samples.iter_mut().map(|s| s[i].1).collect();
            v.sort_by(f64::total_cmp);
            print!(" {:.1} |", v[v.len() / 2]);
        }
        println!();
    }
}
