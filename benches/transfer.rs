//! Release benchmark: time per stage and peak memory of the ICT rig onto each development
//! target, end to end including glTF read and write (streamed into a sink, as the CLI
//! streams it into its file), then the same at growing target sizes.
//!
//! `cargo bench --bench transfer` prints two tables, the second followed by the growth of
//! its total time from row to row beside n log n's. Peak memory is the kernel's
//! high-water mark (VmHWM) of a child process that runs one transfer, so each row is
//! measured alone. Times are the median of `RIGTRANSFER_BENCH_RUNS` (default 5) in-process
//! runs (one run for targets over 100k vertices).
//!
//! The scale table subdivides `dev_decimated` (4,534 vertices) by edge midpoints 0..=4
//! times (`RIGTRANSFER_BENCH_SCALE_LEVELS`, default 4; 0 skips the table): about 18k,
//! 72k, 290k and 1.16M vertices, the last being the film-resolution case. Midpoint
//! subdivision keeps the surface, so the landmarks stay valid; each level's target is
//! written as a GLB in memory and read back, so "read" includes parsing it.

#![expect(clippy::unwrap_used, reason = "a benchmark fails loudly")]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use rigtransfer::geometry::math::Point3;
use rigtransfer::gltf_io::{self, Limits};
use rigtransfer::rig::Rig;
use rigtransfer::rig::landmarks::Landmarks;
use rigtransfer::transfer::{self, Hooks, Input, Options, SourceWork};

const TARGETS: [&str; 4] = ["permuted", "decimated", "units", "sparse"];

/// Rows of the development table: each target, then permuted with the source kept.
const KEPT_ROWS: [&str; 1] = ["permuted_kept"];

fn data_dir() -> PathBuf {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/ict");
    if shared.exists() {
        shared
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/ict")
    }
}

/// The target bytes of a benchmark row: `dev_NAME`, or `scale_K` (dev_decimated
/// subdivided K times).
fn target_bytes(dir: &Path, name: &str) -> Vec<u8> {
    let name = row(name).0;
    if let Some(level) = name.strip_prefix("scale_") {
        let level: usize = level.parse().unwrap();
        let bytes = std::fs::read(dir.join("target_dev_decimated.glb")).unwrap();
        let (surface, _) = gltf_io::read_target(&bytes, None, &Limits::default()).unwrap();
        let (mut positions, mut triangles) = (surface.positions, surface.triangles);
        for _ in 0..level {
            (positions, triangles) = subdivide(&positions, &triangles);
        }
        return target_glb(&positions, &triangles);
    }
    std::fs::read(dir.join(format!("target_dev_{name}.glb"))).unwrap()
}

fn landmarks_file(dir: &Path, name: &str) -> PathBuf {
    let base = if name.starts_with("scale_") { "decimated" } else { name };
    dir.join(format!("target_dev_{base}_landmarks.json"))
}

/// One midpoint subdivision: every triangle into four, new vertices at edge midpoints.
fn subdivide(positions: &[Point3], triangles: &[[u32; 3]]) -> (Vec<Point3>, Vec<[u32; 3]>) {
    let mut out = positions.to_vec();
    let mut midpoints = std::collections::HashMap::with_capacity(triangles.len() * 3 / 2);
    let mut mid = |a: u32, b: u32, out: &mut Vec<Point3>| -> u32 {
        let key = (a.min(b), a.max(b));
        *midpoints.entry(key).or_insert_with(|| {
            let p = nalgebra::center(&out[a as usize], &out[b as usize]);
            out.push(p);
            u32::try_from(out.len() - 1).unwrap()
        })
    };
    let mut tris = Vec::with_capacity(triangles.len() * 4);
    for &[a, b, c] in triangles {
        let (ab, bc, ca) = (mid(a, b, &mut out), mid(b, c, &mut out), mid(c, a, &mut out));
        tris.extend_from_slice(&[[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    (out, tris)
}

/// A GLB with one mesh node `Face`: POSITION and u32 indices.
fn target_glb(positions: &[Point3], triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::with_capacity(positions.len() * 12 + triangles.len() * 12);
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
            bin.extend_from_slice(&p[k].to_le_bytes());
        }
    }
    let pos_len = bin.len();
    for t in triangles {
        for v in t {
            bin.extend_from_slice(&v.to_le_bytes());
        }
    }
    let json = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "Face", "mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": positions.len(), "type": "VEC3",
             "min": lo, "max": hi},
            {"bufferView": 1, "componentType": 5125, "count": triangles.len() * 3, "type": "SCALAR"}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos_len},
            {"buffer": 0, "byteOffset": pos_len, "byteLength": bin.len() - pos_len}
        ],
        "buffers": [{"byteLength": bin.len()}]
    });
    let mut json = serde_json::to_vec(&json).unwrap();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut glb = Vec::with_capacity(total);
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&u32::try_from(total).unwrap().to_le_bytes());
    glb.extend_from_slice(&u32::try_from(json.len()).unwrap().to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(&json);
    glb.extend_from_slice(&u32::try_from(bin.len()).unwrap().to_le_bytes());
    glb.extend_from_slice(b"BIN\0");
    glb.extend_from_slice(&bin);
    glb
}

/// A row's target and whether it keeps the source: `NAME_kept` runs onto `NAME` with the
/// source rig parsed once and its [`SourceWork`] kept from run to run, as a service
/// worker does for a studio's repeated rig (its read column is the target's alone).
fn row(name: &str) -> (&str, bool) {
    name.strip_suffix("_kept").map_or((name, false), |base| (base, true))
}

/// The source rig and its work, kept for the `_kept` rows.
static KEPT: OnceLock<(Rig, SourceWork)> = OnceLock::new();

fn read_source(dir: &Path) -> Rig {
    let source_bytes = std::fs::read(dir.join("source_rig.glb")).unwrap();
    gltf_io::read_rig(&source_bytes, None, &Limits::default()).unwrap().0
}

/// One end-to-end run from the target's bytes; returns (stage, ms) pairs.
/// One end-to-end run: each stage's time, and the GLB's length in bytes.
fn run_once(dir: &Path, name: &str, target_bytes: &[u8]) -> (Vec<(String, f64)>, u64) {
    let (base, keep) = row(name);
    let t0 = Instant::now();
    let limits = Limits::default();
    let read;
    let (source, source_work) = if keep {
        let (rig, work) = KEPT.get_or_init(|| (read_source(dir), SourceWork::default()));
        (rig, Some(work))
    } else {
        read = read_source(dir);
        (&read, None)
    };
    let source_lm =
        Landmarks::from_json(&std::fs::read(dir.join("source_landmarks.json")).unwrap()).unwrap();
    let (target, _) = gltf_io::read_target(target_bytes, None, &limits).unwrap();
    let target_lm =
        Landmarks::from_json(&std::fs::read(landmarks_file(dir, base)).unwrap()).unwrap();
    let read_ms = t0.elapsed().as_secs_f64() * 1e3;
    let input = Input {
        source,
        source_landmarks: &source_lm,
        target: &target,
        target_landmarks: &target_lm,
        source_work,
    };
    let out = transfer::run(input, &Options::default(), Hooks::default()).unwrap();
    let t1 = Instant::now();
    // As the CLI and the service write it: streamed, the morph data encoded window by
    // window (here into a sink, so the host's disk does not enter the figure).
    let glb = gltf_io::prepare_glb(&out.rig, &serde_json::Value::Null).unwrap();
    glb.write_to(&mut std::io::sink()).unwrap();
    let glb_bytes = std::hint::black_box(glb.len());
    let write_ms = t1.elapsed().as_secs_f64() * 1e3;
    let mut stages = vec![("read".to_owned(), read_ms)];
    stages.extend(out.report.timings.iter().map(|t| (t.stage.clone(), t.ms)));
    stages.push(("write".into(), write_ms));
    stages.push(("total".into(), t0.elapsed().as_secs_f64() * 1e3));
    (stages, glb_bytes)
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
        let bytes = target_bytes(&dir, &name);
        // Resets the high-water mark, so making the subdivided target does not count.
        let _ = std::fs::write("/proc/self/clear_refs", "5");
        let (_, glb_bytes) = run_once(&dir, &name, &bytes);
        println!("{} {glb_bytes}", peak_rss_mib());
        return;
    }
    let runs: usize =
        std::env::var("RIGTRANSFER_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
    let targets: Vec<String> = TARGETS
        .iter()
        .filter(|t| dir.join(format!("target_dev_{t}.glb")).exists())
        .map(|t| (*t).to_owned())
        .chain(KEPT_ROWS.iter().map(|t| (*t).to_owned()))
        .filter(|t| dir.join(format!("target_dev_{}.glb", row(t).0)).exists())
        .collect();
    println!("Development targets (median of {runs} runs)\n");
    let _ = table(&dir, &targets, runs);
    let levels: usize = std::env::var("RIGTRANSFER_BENCH_SCALE_LEVELS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4);
    if levels > 0 && dir.join("target_dev_decimated.glb").exists() {
        println!("\nScale: dev_decimated subdivided 0..={levels} times\n");
        let rows: Vec<String> = (0..=levels).map(|k| format!("scale_{k}")).collect();
        print_growth(&table(&dir, &rows, runs));
    }
}

/// Prints one table: a row per target, a column per stage (median ms), peak memory.
/// Answers each row's vertex count and median total time (ms).
fn table(dir: &Path, rows: &[String], runs: usize) -> Vec<(usize, f64)> {
    let mut header_done = false;
    let mut totals = Vec::with_capacity(rows.len());
    for name in rows {
        let bytes = target_bytes(dir, name);
        let n_vertices =
            gltf_io::read_target(&bytes, None, &Limits::default()).unwrap().0.positions.len();
        let runs = if n_vertices > 100_000 { 1 } else { runs };
        if row(name).1 {
            // The first run fills what the kept rows reuse.
            run_once(dir, name, &bytes);
        }
        let mut samples: Vec<Vec<(String, f64)>> =
            (0..runs).map(|_| run_once(dir, name, &bytes).0).collect();
        drop(bytes);
        let stages: Vec<String> = samples[0].iter().map(|s| s.0.clone()).collect();
        if !header_done {
            print!("| target | vertices | peak MiB | output MB |");
            for s in &stages {
                print!(" {s} ms |");
            }
            println!();
            println!("|---|---|---|---|{}", "---|".repeat(stages.len()));
            header_done = true;
        }
        let child = std::process::Command::new(std::env::current_exe().unwrap())
            .env("RIGTRANSFER_BENCH_CHILD", name)
            .output()
            .unwrap();
        // The child prints its peak memory (MiB) and the GLB's length (bytes).
        let answer = String::from_utf8_lossy(&child.stdout).trim().to_owned();
        let (peak, glb_bytes) = answer.split_once(' ').unwrap_or((&answer, "nan"));
        let output_mb = glb_bytes.parse::<f64>().map_or(f64::NAN, |b| b / 1e6);
        print!("| {name} | {n_vertices} | {peak:.6} | {output_mb:.1} |");
        for (i, stage) in stages.iter().enumerate() {
            let mut v: Vec<f64> = samples.iter_mut().map(|s| s[i].1).collect();
            v.sort_by(f64::total_cmp);
            let median = v[v.len() / 2];
            print!(" {median:.1} |");
            if stage == "total" {
                totals.push((n_vertices, median));
            }
        }
        println!();
    }
    totals
}

/// Prints how the total time grows from each row to the next beside n log n's growth,
/// the yardstick for the scale table.
fn print_growth(totals: &[(usize, f64)]) {
    println!("\n| from → to vertices | ×vertices | ×total time | ×n log n |\n|---|---|---|---|");
    let n_log_n = |n: usize| n as f64 * (n as f64).ln();
    for pair in totals.windows(2) {
        let ((n0, t0), (n1, t1)) = (pair[0], pair[1]);
        println!(
            "| {n0} → {n1} | {:.2} | {:.2} | {:.2} |",
            n1 as f64 / n0 as f64,
            t1 / t0,
            n_log_n(n1) / n_log_n(n0)
        );
    }
}
