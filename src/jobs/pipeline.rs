//! One transfer from input bytes to output bytes: what the worker runs on the CPU pool.
//!
//! This is synchronous and does no I/O: the worker fetches the blobs before and stores the
//! outputs after. Every problem with the inputs becomes [`Failure::Permanent`] with a code
//! naming the part at fault and the engine's own message, so a client sees why its job
//! failed and a retry is never attempted for bad input.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::gltf_io;
use crate::jobs::Failure;
use crate::rig::Rig;
use crate::rig::landmarks::Landmarks;
use crate::transfer::{self, Hooks, Input, Options, Stage};

/// A source rig as read from its file, with the reader's warnings and what transfers of
/// it computed from it alone (filled by the first, reused by the jobs that find this rig
/// in the worker's [`crate::jobs::source_cache`]).
#[derive(Debug)]
pub struct ParsedSource {
    pub rig: Rig,
    pub warnings: Vec<String>,
    pub work: transfer::SourceWork,
}

/// The source of a job: its file, or the rig a previous job read from the same file
/// with the same reading options (see [`crate::jobs::source_cache`]).
#[derive(Debug, Clone)]
pub enum Source {
    Bytes(bytes::Bytes),
    Parsed(Arc<ParsedSource>),
}

/// The input files of a job.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub source: Source,
    pub source_landmarks: bytes::Bytes,
    pub target: bytes::Bytes,
    pub target_landmarks: bytes::Bytes,
    /// The `options` part, if given (JSON).
    pub options: Option<String>,
}

/// The output files of a job but the GLB, which went to the caller's writer.
#[derive(Debug, Clone)]
pub struct Produced {
    /// The report, pretty JSON.
    pub report_json: Vec<u8>,
    /// The counts that the demo and the logs print.
    pub summary: String,
    /// The source rig the job used, for the worker to keep for the next job.
    pub source: Arc<ParsedSource>,
}

/// Progress of the whole job as the worker reports it: stage name and fraction done.
pub type Progress<'a> = &'a (dyn Fn(&str, f64) + Sync);

/// Fraction of the job done when the engine starts, and when it ends (writing starts).
const ENGINE_START: f64 = 0.05;
const ENGINE_END: f64 = 0.9;

fn permanent(code: &'static str, detail: impl std::fmt::Display) -> Failure {
    Failure::Permanent { code, detail: detail.to_string() }
}

/// The failure of a write of the result's stream: the store's side, so transient.
pub fn streaming_failed(e: std::io::Error) -> Failure {
    Failure::Transient(anyhow::Error::new(e).context("streaming the result"))
}

/// Parses the `options` part (JSON; absent means the defaults).
///
/// # Errors
/// [`Failure::Permanent`] `invalid_options` naming the field.
pub fn parse_options(options: Option<&str>) -> Result<Options, Failure> {
    match options {
        None => Ok(Options::default()),
        Some(text) => Options::from_json(text.as_bytes())
            .map_err(|e| permanent("invalid_options", format!("part options: {e}"))),
    }
}

/// Reads the inputs, runs the engine, writes the GLB to `glb_out` and answers the rest.
///
/// # Errors
/// [`Failure::Permanent`] for bad input (code `invalid_source`, `invalid_target`,
/// `invalid_landmarks`, `invalid_options` or `transfer_failed`) or an engine bug
/// (`internal`); [`Failure::Transient`] when `glb_out` fails; [`Failure::Canceled`] when
/// `cancel` was raised between stages.
pub fn transfer(
    inputs: &Inputs,
    progress: Progress<'_>,
    cancel: &AtomicBool,
    glb_out: &mut (dyn std::io::Write + Send),
) -> Result<Produced, Failure> {
    progress("reading", 0.0);
    let t_read = Instant::now();
    let options = parse_options(inputs.options.as_deref())?;
    let limits = &options.limits;
    // Landmarks first: their file's "mesh" may choose the skin (or the target) of several.
    let source_landmarks = Landmarks::from_json(&inputs.source_landmarks)
        .map_err(|e| permanent("invalid_landmarks", format!("part source_landmarks: {e}")))?;
    let (parsed, source_from_cache) = match &inputs.source {
        Source::Parsed(parsed) => (Arc::clone(parsed), true),
        Source::Bytes(bytes) => {
            let skin_mesh = options.skin_mesh.as_deref();
            let (rig, warnings) =
                gltf_io::read_rig_for(bytes, skin_mesh, source_landmarks.mesh.as_deref(), limits)
                    .map_err(|e| permanent("invalid_source", format!("part source: {e}")))?;
            (Arc::new(ParsedSource { rig, warnings, work: transfer::SourceWork::default() }), false)
        }
    };
    let source = &parsed.rig;
    let target_landmarks = Landmarks::from_json(&inputs.target_landmarks)
        .map_err(|e| permanent("invalid_landmarks", format!("part target_landmarks: {e}")))?;
    let (target, target_warnings) = gltf_io::read_target_for(
        &inputs.target,
        options.target_mesh.as_deref(),
        target_landmarks.mesh.as_deref(),
        limits,
    )
    .map_err(|e| permanent("invalid_target", format!("part target: {e}")))?;
    let read_ms = t_read.elapsed().as_secs_f64() * 1e3;

    let on_stage = |stage: Stage, fraction: f32| {
        let f = (ENGINE_END - ENGINE_START).mul_add(f64::from(fraction), ENGINE_START);
        progress(stage.name(), f);
    };
    let input = Input {
        source,
        source_landmarks: &source_landmarks,
        target: &target,
        target_landmarks: &target_landmarks,
        source_work: Some(&parsed.work),
    };
    let hooks = Hooks { progress: Some(&on_stage), cancel: Some(cancel) };
    let out = transfer::run(input, &options, hooks).map_err(|e| match e {
        transfer::TransferError::Canceled => Failure::Canceled,
        transfer::TransferError::Output(_) => permanent("internal", e),
        other => permanent("transfer_failed", other),
    })?;

    progress("writing", ENGINE_END);
    let t_write = Instant::now();
    let extras = serde_json::json!({ "rigtransfer": { "version": env!("CARGO_PKG_VERSION") } });
    let glb = gltf_io::prepare_glb_with(&out.rig, &extras, &options.write_options())
        .map_err(|e| permanent("internal", e))?;
    // Streamed to the store as it is encoded: a film-resolution result is never held.
    glb.write_to(glb_out).map_err(streaming_failed)?;
    let mut report = out.report;
    report.add_io(
        parsed.warnings.clone(),
        target_warnings,
        read_ms,
        t_write.elapsed().as_secs_f64() * 1e3,
    );
    report.source_from_cache = source_from_cache;
    let report_json = serde_json::to_vec_pretty(&report).map_err(|e| permanent("internal", e))?;
    let summary = format!(
        "{} target vertices, {} shapes, {} joints, {} influence objects, {} clips; \
         stick distance mean {:.4} max {:.4}; {} warning(s)",
        out.rig.skin.n_vertices(),
        out.rig.skin.shapes.len(),
        out.rig.skin.joints.len(),
        out.rig.influences.len(),
        report.n_clips,
        report.stick.projection_distance.mean,
        report.stick.projection_distance.max,
        report.warnings.len(),
    );
    Ok(Produced { report_json, summary, source: parsed })
}
