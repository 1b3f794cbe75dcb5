//! Shared paths and runners for the engine tests.

use std::path::{Path, PathBuf};
use std::process::Output;

/// `../shared/data/ict/<name>`.
pub fn ict(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/ict").join(name)
}

/// Runs the CLI binary with arguments.
pub fn rigtransfer(args: &[&std::ffi::OsStr]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_rigtransfer"))
        .args(args)
        .output()
        .expect("run rigtransfer")
}

/// The arguments of a `transfer` run onto one ICT development target, writing into `dir`.
pub struct Run {
    pub output: PathBuf,
    pub report: PathBuf,
    pub status: std::process::ExitStatus,
    pub stderr: String,
}

/// Transfers the ICT source rig onto `target_dev_<name>.glb`.
pub fn transfer_ict(name: &str, dir: &Path, options: Option<&Path>) -> Run {
    let target = ict(&format!("target_dev_{name}.glb"));
    let target_lm = ict(&format!("target_dev_{name}_landmarks.json"));
    transfer_onto(&target, &target_lm, name, dir, options)
}

/// Transfers the ICT source rig onto `target` (with `target_lm`), writing `<name>.glb`
/// and `<name>.json` into `dir`.
pub fn transfer_onto(
    target: &Path,
    target_lm: &Path,
    name: &str,
    dir: &Path,
    options: Option<&Path>,
) -> Run {
    transfer_from(&ict("source_rig.glb"), target, target_lm, name, dir, options)
}

/// [`transfer_onto`] from another source file than the ICT rig (with the ICT source
/// landmarks).
pub fn transfer_from(
    source: &Path,
    target: &Path,
    target_lm: &Path,
    name: &str,
    dir: &Path,
    options: Option<&Path>,
) -> Run {
    let output = dir.join(format!("{name}.glb"));
    let report = dir.join(format!("{name}.json"));
    let source_lm = ict("source_landmarks.json");
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "transfer".as_ref(),
        "--source".as_ref(),
        source.as_os_str(),
        "--source-landmarks".as_ref(),
        source_lm.as_os_str(),
        "--target".as_ref(),
        target.as_os_str(),
        "--target-landmarks".as_ref(),
        target_lm.as_os_str(),
        "--output".as_ref(),
        output.as_os_str(),
        "--report".as_ref(),
        report.as_os_str(),
    ];
    if let Some(o) = options {
        args.push("--options".as_ref());
        args.push(o.as_os_str());
    }
    let out = rigtransfer(&args);
    Run {
        output,
        report,
        status: out.status,
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// The JSON chunk of a GLB.
pub fn glb_json(glb: &[u8]) -> serde_json::Value {
    let length = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    serde_json::from_slice(&glb[20..20 + length]).unwrap()
}

/// The rig in a GLB file (an output or a source), read with the default limits.
pub fn read_rig(path: &Path) -> rigtransfer::rig::Rig {
    let bytes = std::fs::read(path).unwrap();
    rigtransfer::gltf_io::read_rig(&bytes, None, &rigtransfer::gltf_io::Limits::default())
        .unwrap()
        .0
}

/// The largest distance between two point (or vector) lists of one length.
pub fn largest_gap<T>(a: &[T], b: &[T]) -> f32
where
    for<'x> &'x T: std::ops::Sub<&'x T, Output = rigtransfer::geometry::math::Vector3>,
{
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).fold(0.0, f32::max)
}
