//! The command-line front end: `rigtransfer transfer ...`, and the job service's
//! `rigtransfer serve`, `rigtransfer worker` and `rigtransfer demo`.
//!
//! This is the imperative shell around the pure pipeline: it reads files (after checking
//! their size against the limits), calls [`gltf_io`] and [`transfer::run`], and writes the
//! results atomically: each output goes to a temporary file beside its destination and is
//! renamed into place only when complete, so a failure never leaves a partial file.
//! Errors print as one line naming the file and the problem; the exit status is 2 for bad
//! input and 1 for anything else.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use clap::{Parser, Subcommand};

use crate::gltf_io::{self, Limits};
use crate::rig::landmarks::Landmarks;
use crate::transfer::{self, Hooks, Input, Options, Stage};

/// Command-line arguments.
#[derive(Debug, Parser)]
#[command(
    name = "rigtransfer",
    version,
    about = "Transfers a facial rig onto differently-meshed faces"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Transfer a rig from a source glTF onto a target mesh (glTF or OBJ).
    Transfer(TransferArgs),
    /// Run the job service: the HTTP API and (unless --no-worker) a worker.
    Serve(crate::config::ServeArgs),
    /// Run a worker only, sharing the database and storage of `serve --no-worker` nodes.
    Worker(WorkerArgs),
    /// Start the service in-process, run the bundled example through it and download the
    /// result.
    Demo(crate::demo::DemoArgs),
}

/// Arguments of `rigtransfer worker`.
#[derive(Debug, clap::Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub service: crate::config::ServiceArgs,
}

/// Arguments of `rigtransfer transfer`.
#[derive(Debug, clap::Args)]
pub struct TransferArgs {
    /// The rigged source (.glb, or .gltf with embedded data: buffers).
    #[arg(long)]
    pub source: PathBuf,
    /// Landmarks of the source skin (JSON).
    #[arg(long)]
    pub source_landmarks: PathBuf,
    /// The face to rig (.glb, .gltf or .obj).
    #[arg(long)]
    pub target: PathBuf,
    /// Landmarks of the target (JSON).
    #[arg(long)]
    pub target_landmarks: PathBuf,
    /// Where to write the rigged target (.glb).
    #[arg(long)]
    pub output: PathBuf,
    /// Where to write the JSON report.
    #[arg(long)]
    pub report: PathBuf,
    /// Transfer options (JSON); every field is optional.
    #[arg(long)]
    pub options: Option<PathBuf>,
    /// Print no progress.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Marks an error as the user's input being wrong (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// Runs the CLI and returns the process exit status.
#[must_use]
pub fn main_with_args(cli: Cli) -> i32 {
    let result = match cli.command {
        Command::Transfer(args) => run_transfer(&args),
        Command::Serve(args) => crate::config::Config::for_serve(&args).and_then(run_service),
        Command::Worker(args) => {
            crate::config::Config::for_worker(&args.service).and_then(run_service)
        }
        Command::Demo(args) => async_runtime().and_then(|rt| rt.block_on(crate::demo::run(&args))),
    };
    match result {
        Ok(()) => 0,
        Err(err) => {
            let line = format!("{err:#}").replace('\n', " ");
            eprintln!("rigtransfer: error: {line}");
            if err.chain().any(|e| e.is::<BadInput>()) { 2 } else { 1 }
        }
    }
}

fn async_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// `rigtransfer serve` and `rigtransfer worker`: logs the configuration, builds the app
/// and runs it until SIGINT or SIGTERM.
fn run_service(config: crate::config::Config) -> anyhow::Result<()> {
    crate::telemetry::init(config.log_format);
    let rt = async_runtime()?;
    rt.block_on(async move {
        for line in config.summary().lines() {
            tracing::info!("config: {line}");
        }
        let app = crate::App::build(config.clone()).await?;
        if let Some(path) = app.token_file() {
            tracing::info!(
                "no RIGTRANSFER_API_TOKENS given: tenant \"default\" uses the token in {}",
                path.display()
            );
        }
        if config.role != crate::config::Role::Worker {
            tracing::info!("listening on http://{}", app.local_addr());
        }
        app.run_until_stopped(shutdown_signal()).await
    })
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
    tracing::info!("shutdown signal received; stopping");
}

fn bad(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(BadInput(e.to_string()))
}

/// `rigtransfer transfer`: read, transfer, write.
///
/// # Errors
/// Unreadable or invalid inputs ([`BadInput`]), or a failure to write the outputs.
pub fn run_transfer(args: &TransferArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let progress = |msg: &str| {
        if !args.quiet {
            eprintln!("[{:>7.3}s] {msg}", started.elapsed().as_secs_f64());
        }
    };
    let options = match &args.options {
        Some(path) => {
            let bytes = read_file(path, 16 << 20)?;
            Options::from_json(&bytes)
                .map_err(bad)
                .with_context(|| format!("reading options {}", path.display()))?
        }
        None => Options::default(),
    };
    let limits = &options.limits;
    let max_bytes = limits.max_input_bytes;

    progress("reading source rig");
    let t_read = Instant::now();
    // Landmarks first: their file's "mesh" may choose the skin (or the target) of several.
    let source_landmarks = read_landmarks(&args.source_landmarks, limits)?;
    let (source, source_warnings) = gltf_io::read_rig_for(
        &read_file(&args.source, max_bytes)?,
        options.skin_mesh.as_deref(),
        source_landmarks.mesh.as_deref(),
        limits,
    )
    .map_err(bad)
    .with_context(|| format!("reading source rig {}", args.source.display()))?;
    progress("reading target");
    let target_landmarks = read_landmarks(&args.target_landmarks, limits)?;
    let (target, target_warnings) = gltf_io::read_target_for(
        &read_file(&args.target, max_bytes)?,
        options.target_mesh.as_deref(),
        target_landmarks.mesh.as_deref(),
        limits,
    )
    .map_err(bad)
    .with_context(|| format!("reading target {}", args.target.display()))?;
    let read_ms = t_read.elapsed().as_secs_f64() * 1e3;

    let on_stage = |stage: Stage, fraction: f32| {
        progress(&format!("{:>3.0}% {}", fraction * 100.0, stage.name()));
    };
    let input = Input {
        source: &source,
        source_landmarks: &source_landmarks,
        target: &target,
        target_landmarks: &target_landmarks,
        source_work: None,
    };
    let hooks = Hooks { progress: Some(&on_stage), cancel: None };
    let out = transfer::run(input, &options, hooks).map_err(|e| match e {
        transfer::TransferError::Output(_) => anyhow::Error::new(e),
        other => bad(other),
    })?;

    progress("writing output");
    let t_write = Instant::now();
    let extras = serde_json::json!({ "rigtransfer": { "version": env!("CARGO_PKG_VERSION") } });
    // Streamed to its file: a film-resolution GLB (1.5 GB of morph data) is never held.
    let glb = gltf_io::prepare_glb_with(&out.rig, &extras, &options.write_options())
        .context("encoding the output glTF")?;
    write_atomically(&args.output, |f| {
        let mut sink = std::io::BufWriter::with_capacity(1 << 20, f);
        glb.write_to(&mut sink)?;
        sink.flush()
    })?;
    let mut report = out.report;
    report.add_io(source_warnings, target_warnings, read_ms, t_write.elapsed().as_secs_f64() * 1e3);
    let report_json = serde_json::to_vec_pretty(&report).context("encoding the report")?;
    write_atomically(&args.report, |f| f.write_all(&report_json))?;
    for w in &report.warnings {
        progress(&format!("warning: {w}"));
    }
    progress(&format!(
        "done: {} target vertices, {} shapes, {} joints, {} influence objects; stick distance mean {:.4} max {:.4}",
        out.rig.skin.n_vertices(),
        out.rig.skin.shapes.len(),
        out.rig.skin.joints.len(),
        out.rig.influences.len(),
        report.stick.projection_distance.mean,
        report.stick.projection_distance.max
    ));
    Ok(())
}

fn read_landmarks(path: &Path, limits: &Limits) -> anyhow::Result<Landmarks> {
    let bytes = read_file(path, limits.max_input_bytes.min(256 << 20))?;
    Landmarks::from_json(&bytes)
        .map_err(bad)
        .with_context(|| format!("reading landmarks {}", path.display()))
}

/// Reads a whole file after checking its size against `limit`.
fn read_file(path: &Path, limit: u64) -> anyhow::Result<Vec<u8>> {
    let meta = std::fs::metadata(path)
        .map_err(bad)
        .with_context(|| format!("opening {}", path.display()))?;
    if meta.len() > limit {
        return Err(bad(format!(
            "{} is {} bytes, above the limit of {limit} bytes",
            path.display(),
            meta.len()
        )));
    }
    std::fs::read(path).map_err(bad).with_context(|| format!("reading {}", path.display()))
}

/// Writes a temporary file beside `path` with `fill`, syncs it, then renames it into
/// place.
fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> anyhow::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        std::fs::create_dir_all(dir)?;
        let mut f = std::fs::File::create(&tmp)?;
        fill(&mut f)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(|| format!("writing {}", path.display()))
}
