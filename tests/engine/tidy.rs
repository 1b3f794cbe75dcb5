//! Tidy checks on the source tree: the pure core stays pure.

use std::path::Path;

/// Words that mean I/O, async or a service crate.
const FORBIDDEN: [&str; 7] =
    ["tokio", "sqlx", "axum", "reqwest", "std::fs", "std::net", "std::process"];

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn the_pure_core_does_no_io_and_uses_no_service_crate() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    for layer in ["geometry", "rig", "gltf_io", "transfer"] {
        rust_files(&src.join(layer), &mut files);
    }
    assert!(files.len() > 10, "expected the core's files, found {}", files.len());
    let mut offences = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for word in FORBIDDEN {
                if code.contains(word) {
                    offences.push(format!("{}:{}: {word}", file.display(), n + 1));
                }
            }
        }
    }
    assert!(offences.is_empty(), "the pure core must not use these:\n{}", offences.join("\n"));
}

#[test]
fn geometry_uses_no_serde_and_glam_only_in_the_bvh() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/geometry");
    let mut files = Vec::new();
    rust_files(&dir, &mut files);
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for line in text.lines().map(|l| l.split("//").next().unwrap_or("")) {
            assert!(!line.contains("serde"), "{} uses serde: {line}", file.display());
            if !file.ends_with("bvh.rs") {
                assert!(
                    !line.contains("glam::"),
                    "{} uses glam outside bvh.rs: {line}",
                    file.display()
                );
            }
        }
    }
}
