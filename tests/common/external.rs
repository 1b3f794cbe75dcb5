//! Runs the external checkers (the Khronos glTF validator, Blender's glTF importer and the
//! ICT evaluator) on files that the integration tests write.
//!
//! Include it from an integration test binary:
//!
//! ```ignore
//! #[path = "../common/external.rs"]
//! mod external;
//! ```
//!
//! # How the tools are found
//!
//! | tool | variable | it names | fallback outside CI |
//! |---|---|---|---|
//! | glTF validator | `RIGTRANSFER_GLTF_VALIDATOR` | `tests/tools/validate_gltf.mjs` | `node` on `PATH` and `tests/tools/node_modules/gltf-validator` |
//! | Blender | `RIGTRANSFER_BLENDER` | the `blender` binary | `blender` on `PATH` |
//! | ICT evaluator | `RIGTRANSFER_PYTHON` | a python with numpy and pygltflib | `python3` on `PATH`, if it imports both |
//!
//! `.ci/run` installs every tool and exports all three variables (`source .ci/env.sh`
//! does the same by hand). The evaluator script is always `../shared/eval/ict_eval.py`
//! beside the checkout.
//!
//! The policy when a variable is missing:
//! - When `CI` is set (to anything but empty, `0` or `false`), the helper panics: CI must
//!   have every tool, and a test that silently skips there would prove nothing.
//! - Otherwise the helper looks for the tool as in the table. If it is absent, the helper
//!   returns a skip: an `Err` whose text starts with [`SKIP_PREFIX`] (see [`is_skip`]).
//!   Callers print it and treat the check as skipped, as [`require`] does.
//!   [`ict_eval`] returns `{"skipped": "<reason>"}` instead (see [`eval_skipped`]).
//! - A variable that is set but names a missing file is a broken setup: the helper
//!   panics, in CI or not.
//!
//! # Results
//!
//! `Ok(())` means the tool ran and the file passed. An `Err` that is not a skip means the
//! tool ran and rejected the file; its text holds the tool's report. A tool that cannot
//! be started at all, or prints something unreadable, panics, because that is a fault of
//! the test setup and not of the file under test.

// Each test binary that includes this file uses only some of these helpers, so the rest
// would warn as dead code. `#[expect]` does not fit: it fails in the binaries that use
// every helper.
#![allow(dead_code, reason = "each test binary uses only some of these helpers")]

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The start of every `Err` that means "the tool is not installed, the check was skipped".
pub const SKIP_PREFIX: &str = "skipped: ";

/// The start of the one JSON line that `blender_import_check.py` prints.
const BLENDER_REPORT_PREFIX: &str = "{\"check\": \"blender_import_check\"";

/// Returns true when `err` came from a tool that is not installed (outside CI only).
pub fn is_skip(err: &str) -> bool {
    err.starts_with(SKIP_PREFIX)
}

/// Passes on `Ok`, prints a skip to stderr and returns, and panics on any other `Err`.
///
/// # Panics
/// When `result` is an `Err` that is not a skip; the message starts with `what`.
pub fn require(result: Result<(), String>, what: &str) {
    match result {
        Ok(()) => {}
        Err(err) if is_skip(&err) => eprintln!("{what}: {err}"),
        Err(err) => panic!("{what}: {err}"),
    }
}

/// Returns the reason when an [`ict_eval`] report says the evaluation was skipped.
pub fn eval_skipped(report: &serde_json::Value) -> Option<&str> {
    report.get("skipped").and_then(serde_json::Value::as_str)
}

/// Validates a glTF/GLB file with the Khronos glTF validator (`tests/tools/validate_gltf.mjs`).
///
/// Warnings, infos and hints pass; only validator errors fail.
///
/// # Errors
/// The validator's JSON summary when it reports errors or cannot read the file, or a
/// skip (see the module docs) when the validator is not installed outside CI.
///
/// # Panics
/// In CI when `RIGTRANSFER_GLTF_VALIDATOR` is not set, when the variable names a missing
/// file, or when `node` cannot be started.
pub fn validate_gltf(path: &Path) -> Result<(), String> {
    let script = resolve_tool("RIGTRANSFER_GLTF_VALIDATOR", "the glTF validator", || {
        let script = tests_tools_dir().join("validate_gltf.mjs");
        let package = tests_tools_dir().join("node_modules").join("gltf-validator");
        if !script.is_file() {
            return Err(format!("{} does not exist", script.display()));
        }
        if !package.is_dir() {
            return Err(format!(
                "{} does not exist (run npm ci in tests/tools)",
                package.display()
            ));
        }
        find_on_path("node").map(|_| script).ok_or_else(|| "node is not on PATH".to_string())
    })?;
    let node = find_on_path("node")
        .unwrap_or_else(|| panic!("{} is configured, but node is not on PATH", script.display()));
    let output = run(Command::new(&node).arg(&script).arg(path), "node validate_gltf.mjs");
    if output.status.success() {
        return Ok(());
    }
    Err(format!(
        "glTF validator rejected {} ({}):\n{}{}",
        path.display(),
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    ))
}

/// Imports a glTF/GLB file with Blender's glTF importer and checks what came through.
///
/// `expect` is the object that `tests/tools/blender_import_check.py` reads, with the
/// optional keys `armature_bones`, `shape_keys`, `actions` and `meshes` (lists of names) and
/// `shape_key_extents` (each key's largest offset, see the script).
///
/// # Errors
/// What is missing (the script's JSON report and its list on stderr), or why Blender could
/// not import the file, or a skip (see the module docs) when Blender is not installed
/// outside CI.
///
/// # Panics
/// In CI when `RIGTRANSFER_BLENDER` is not set, when the variable names a missing file,
/// when Blender cannot be started, or when `expect` is not what the script accepts.
pub fn blender_import_check(path: &Path, expect: &serde_json::Value) -> Result<(), String> {
    let blender = blender()?;
    let script = tests_tools_dir().join("blender_import_check.py");
    let expect_file = TempFile::new("expect", "json");
    std::fs::write(&expect_file.0, expect.to_string())
        .unwrap_or_else(|err| panic!("writing {}: {err}", expect_file.0.display()));

    // Blender's embedded Python takes its standard library from the first python3.x on
    // PATH, so Blender's own folder (Debian's python beside it) goes first.
    let mut command = Command::new(&blender);
    command
        .args(["-b", "--factory-startup", "--python-exit-code", "2", "--python"])
        .arg(&script)
        .arg("--")
        .arg(path)
        .arg(&expect_file.0)
        .env("PATH", path_with_first(blender.parent()));
    let output = run(&mut command, "blender");

    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let report = stdout.lines().find(|line| line.starts_with(BLENDER_REPORT_PREFIX));
    let parsed: Option<serde_json::Value> = report.and_then(|line| serde_json::from_str(line).ok());
    if let Some(error) = parsed.as_ref().and_then(|r| r["error"].as_str())
        && error.starts_with("arguments:")
    {
        panic!("blender_import_check.py refused its arguments: {error}");
    }
    match (output.status.code(), report) {
        (Some(0), Some(_)) => Ok(()),
        (Some(1), Some(line)) => Err(format!(
            "Blender's import of {} lacks expected items:\n{}\n{line}",
            path.display(),
            tail(&stderr, 40)
        )),
        (Some(2), Some(line)) => Err(format!(
            "Blender could not import {}:\n{}\n{line}",
            path.display(),
            tail(&stderr, 30)
        )),
        _ => Err(format!(
            "Blender ended with {} and no usable report on {}:\n{}\n{}",
            output.status,
            path.display(),
            tail(&stdout, 30),
            tail(&stderr, 30)
        )),
    }
}

/// Scores `output` against an ICT `*_truth.glb` with `../shared/eval/ict_eval.py --json`.
///
/// Returns the evaluator's JSON report (`missing`, `corr_mm`, `shape_rel`, `summary`, …;
/// see `../shared/data/ict/README.md`), or `{"skipped": "<reason>"}` outside CI when the
/// evaluator or a suitable python is not there (see [`eval_skipped`]).
///
/// # Panics
/// In CI when `RIGTRANSFER_PYTHON` is not set or `../shared/eval/ict_eval.py` is missing,
/// when the variable names a missing file, when python cannot be started, or when the
/// evaluator cannot read `output` or `truth` or prints no JSON.
pub fn ict_eval(output: &Path, truth: &Path) -> serde_json::Value {
    let script = shared_dir().join("eval").join("ict_eval.py");
    if !script.is_file() {
        let why = format!("{} does not exist", script.display());
        if in_ci() {
            panic!("CI is set, but {why}: CI must have ../shared beside the checkout");
        }
        return serde_json::json!({ "skipped": format!("{SKIP_PREFIX}ICT evaluator: {why}") });
    }
    let python = match resolve_tool(
        "RIGTRANSFER_PYTHON",
        "a python with numpy and pygltflib",
        locate_python,
    ) {
        Ok(python) => python,
        Err(skip) => return serde_json::json!({ "skipped": skip }),
    };
    let result = run(
        Command::new(&python)
            .arg(&script)
            .arg("--output")
            .arg(output)
            .arg("--truth")
            .arg(truth)
            .arg("--json"),
        "ict_eval.py",
    );
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        result.status.success(),
        "ict_eval.py could not evaluate {} against {} ({}):\n{stderr}",
        output.display(),
        truth.display(),
        result.status
    );
    serde_json::from_slice(&result.stdout).unwrap_or_else(|err| {
        panic!(
            "ict_eval.py printed no JSON ({err}):\n{}\n{stderr}",
            String::from_utf8_lossy(&result.stdout)
        )
    })
}

/// The `python3` on `PATH`, if it can import what the evaluator needs.
/// Writes the derived test targets of `tests/tools/make_unseen_targets.py` (cropped,
/// noisy, oblique, dense, caricature12, remeshed: each `target_unseen_NAME.glb`, its landmarks and
/// its truth) into `out_dir`, from `../shared/data/ict`.
///
/// # Errors
/// A skip (see the module docs) when `../shared` or the python is missing outside CI.
///
/// # Panics
/// In CI when either is missing, and whenever the script fails.
pub fn make_unseen_targets(out_dir: &Path) -> Result<(), String> {
    run_target_builder("make_unseen_targets.py", out_dir, &[], None)
}

/// Runs `tests/tools/make_voxel_targets.py` for the targets `names` (see its table: Blender's
/// voxel remeshes of the development targets, with truths) into `out_dir`.
///
/// # Errors
/// A skip (see the module docs) when `../shared`, the python or Blender is missing outside
/// CI.
///
/// # Panics
/// In CI when any of them is missing, and whenever the script fails.
pub fn make_voxel_targets(out_dir: &Path, names: &[&str]) -> Result<(), String> {
    let blender = blender()?;
    run_target_builder("make_voxel_targets.py", out_dir, names, Some(&blender))
}

/// Runs the target builder `script` of `tests/tools` on `../shared/data/ict` into `out_dir`
/// for the targets `names` (all when empty), with `blender` exported to it when given.
fn run_target_builder(
    script: &str,
    out_dir: &Path,
    names: &[&str],
    blender: Option<&Path>,
) -> Result<(), String> {
    let ict = shared_dir().join("data").join("ict");
    if !ict.is_dir() {
        let why = format!("{} does not exist", ict.display());
        assert!(!in_ci(), "CI is set, but {why}: CI must have ../shared beside the checkout");
        return Err(format!("{SKIP_PREFIX}{script}: {why}"));
    }
    let python =
        resolve_tool("RIGTRANSFER_PYTHON", "a python with numpy and pygltflib", locate_python)?;
    let mut command = Command::new(&python);
    command.arg(tests_tools_dir().join(script)).arg(&ict).arg(out_dir).args(names);
    if let Some(blender) = blender {
        command.env("RIGTRANSFER_BLENDER", blender);
    }
    let result = run(&mut command, script);
    assert!(
        result.status.success(),
        "{script} failed:\n{}",
        tail(&String::from_utf8_lossy(&result.stderr), 20)
    );
    Ok(())
}

/// Blender, as `RIGTRANSFER_BLENDER` names it or (outside CI) found on `PATH`.
fn blender() -> Result<PathBuf, String> {
    resolve_tool("RIGTRANSFER_BLENDER", "Blender", || {
        find_on_path("blender").ok_or_else(|| "blender is not on PATH".to_string())
    })
}

fn locate_python() -> Result<PathBuf, String> {
    let python = find_on_path("python3").ok_or_else(|| "python3 is not on PATH".to_string())?;
    let probe = Command::new(&python).args(["-c", "import numpy, pygltflib"]).output();
    match probe {
        Ok(out) if out.status.success() => Ok(python),
        _ => Err(format!("{} cannot import numpy and pygltflib", python.display())),
    }
}

/// True when the `CI` variable is set to anything but empty, `0` or `false`.
fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !matches!(v.trim(), "" | "0" | "false"))
}

/// The tool named by `var`, else (outside CI) what `locate` finds, else a skip.
fn resolve_tool(
    var: &str,
    what: &str,
    locate: impl FnOnce() -> Result<PathBuf, String>,
) -> Result<PathBuf, String> {
    if let Some(value) = std::env::var_os(var).filter(|v| !v.is_empty()) {
        let tool = PathBuf::from(value);
        assert!(tool.is_file(), "{var}={} does not name a file", tool.display());
        return Ok(tool);
    }
    if in_ci() {
        panic!(
            "CI is set, but {var} is not: .ci/run must install {what} and export {var} \
             (see tests/tools/README.md)"
        );
    }
    locate().map_err(|why| {
        format!("{SKIP_PREFIX}{what} is not installed ({why}); set {var} or run .ci/install-tools")
    })
}

/// The crate's `tests/tools` folder.
fn tests_tools_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests").join("tools")
}

/// The `shared` folder beside the checkout.
fn shared_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("shared")
}

/// The first file called `name` in a `PATH` folder.
fn find_on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|dir| dir.join(name)).find(|candidate| candidate.is_file())
}

/// `PATH` with `first` in front of it (unchanged when `first` is `None`).
fn path_with_first(first: Option<&Path>) -> OsString {
    let rest = std::env::var_os("PATH").unwrap_or_default();
    let dirs = first.map(Path::to_path_buf).into_iter().chain(std::env::split_paths(&rest));
    std::env::join_paths(dirs).unwrap_or(rest)
}

/// Runs a command to completion and returns its output.
fn run(command: &mut Command, what: &str) -> Output {
    command.output().unwrap_or_else(|err| panic!("cannot start {what} ({command:?}): {err}"))
}

/// The last `n_lines` lines of `text`.
fn tail(text: &str, n_lines: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n_lines)..].join("\n")
}

/// A file under the temp folder, deleted on drop. The name is unique per process and call,
/// so parallel tests do not share one.
struct TempFile(PathBuf);

impl TempFile {
    fn new(stem: &str, extension: &str) -> Self {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let name = format!("rigtransfer-{stem}-{}-{n}.{extension}", std::process::id());
        Self(std::env::temp_dir().join(name))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        // Nothing to do when the file was never written.
        let _ = std::fs::remove_file(&self.0);
    }
}
