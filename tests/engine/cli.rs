//! The CLI on bad input: a non-zero exit, one readable line, and no partial output.

use std::path::Path;

use crate::helpers::{glb_json, ict, largest_gap, read_rig, rigtransfer};

struct Case<'a> {
    source: &'a Path,
    source_lm: &'a Path,
    target: &'a Path,
    target_lm: &'a Path,
    options: Option<&'a Path>,
}

fn run_case(c: &Case<'_>, out_dir: &Path) -> (i32, String, bool) {
    let output = out_dir.join("out.glb");
    let report = out_dir.join("out.json");
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "transfer".as_ref(),
        "--source".as_ref(),
        c.source.as_os_str(),
        "--source-landmarks".as_ref(),
        c.source_lm.as_os_str(),
        "--target".as_ref(),
        c.target.as_os_str(),
        "--target-landmarks".as_ref(),
        c.target_lm.as_os_str(),
        "--output".as_ref(),
        output.as_os_str(),
        "--report".as_ref(),
        report.as_os_str(),
        "--quiet".as_ref(),
    ];
    if let Some(o) = c.options {
        args.push("--options".as_ref());
        args.push(o.as_os_str());
    }
    let out = rigtransfer(&args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    (out.status.code().unwrap_or(-1), stderr, output.exists() || report.exists())
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// The landmark file at `from` as bare positions (its `vertex` indices dropped), each moved
/// by `shift` along every axis, written to `to`.
fn moved_landmarks(from: &Path, shift: f64, to: &Path) -> std::path::PathBuf {
    let mut lm: serde_json::Value = serde_json::from_slice(&std::fs::read(from).unwrap()).unwrap();
    for entry in lm["landmarks"].as_array_mut().unwrap() {
        entry.as_object_mut().unwrap().remove("vertex");
        for x in entry["position"].as_array_mut().unwrap() {
            *x = serde_json::json!(x.as_f64().unwrap() + shift);
        }
    }
    std::fs::write(to, serde_json::to_vec(&lm).unwrap()).unwrap();
    to.to_path_buf()
}

#[test]
fn issue_2_bad_inputs_fail_with_one_line_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let source = ict("source_rig.glb");
    let source_lm = ict("source_landmarks.json");
    let target = ict("target_dev_decimated.glb");
    let target_lm = ict("target_dev_decimated_landmarks.json");
    let not_gltf = write(d, "hello.glb", b"hello world, I am not a mesh");
    let truncated = {
        let bytes = std::fs::read(&target).unwrap();
        write(d, "truncated.glb", &bytes[..bytes.len() / 2])
    };
    let three = write(
        d,
        "three.json",
        br#"{"landmarks":[{"name":"eye_r_0","position":[0,0,0]},{"name":"eye_l_0","position":[1,0,0]},{"name":"jaw_08","position":[0,1,0]}]}"#,
    );
    let coplanar = write(
        d,
        "coplanar.json",
        br#"{"landmarks":[{"name":"eye_r_0","position":[0,0,0.1]},{"name":"eye_l_0","position":[0.1,0,0.1]},{"name":"jaw_08","position":[0,0.1,0.1]},{"name":"nose_bridge_3","position":[0.1,0.1,0.1]},{"name":"lip_outer_00","position":[0.05,0.02,0.1]}]}"#,
    );
    let duplicate =
        write(d, "dup.json", br#"{"landmarks":[{"name":"a","vertex":1},{"name":"a","vertex":2}]}"#);
    let out_of_range =
        write(d, "oor.json", br#"{"landmarks":[{"name":"jaw_00","vertex":99999999}]}"#);
    // The development landmarks moved 100 m away: well-formed, but not on the target.
    let elsewhere = moved_landmarks(&target_lm, 100.0, &d.join("elsewhere.json"));
    // The source's landmarks by position alone, 5 m from its skin.
    let source_elsewhere = moved_landmarks(&source_lm, 5.0, &d.join("source_elsewhere.json"));
    let huge = write(
        d,
        "huge.json",
        br#"{"landmarks":[{"name":"eye_r_0","position":[1e30,0,0]},{"name":"eye_l_0","position":[1,0,0]}]}"#,
    );
    let bad_options = write(d, "options.json", br#"{"dense_centres": 5}"#);
    let unknown_option = write(d, "options2.json", br#"{"dense_centers": 500}"#);
    let missing = d.join("does-not-exist.glb");
    let cases: Vec<(Case<'_>, &str)> = vec![
        (
            Case {
                source: &missing,
                source_lm: &source_lm,
                target: &target,
                target_lm: &target_lm,
                options: None,
            },
            "does-not-exist.glb",
        ),
        (
            Case {
                source: &not_gltf,
                source_lm: &source_lm,
                target: &target,
                target_lm: &target_lm,
                options: None,
            },
            "not a glTF",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &truncated,
                target_lm: &target_lm,
                options: None,
            },
            "truncated.glb",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &target,
                target_lm: &three,
                options: None,
            },
            "only 3 landmark names",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &target,
                target_lm: &coplanar,
                options: None,
            },
            "coplanar",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &target,
                target_lm: &elsewhere,
                options: None,
            },
            "target landmarks lie off the target mesh",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_elsewhere,
                target: &target,
                target_lm: &target_lm,
                options: None,
            },
            "source landmarks lie off the source mesh",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &target,
                target_lm: &huge,
                options: None,
            },
            "landmark \"eye_r_0\" has a position coordinate beyond ±100000000",
        ),
        (
            Case {
                source: &source,
                source_lm: &duplicate,
                target: &target,
                target_lm: &target_lm,
                options: None,
            },
            "appears twice",
        ),
        (
            Case {
                source: &source,
                source_lm: &out_of_range,
                target: &target,
                target_lm: &target_lm,
                options: None,
            },
            "vertex 99999999",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &target,
                target_lm: &target_lm,
                options: Some(&bad_options),
            },
            "dense_centres",
        ),
        (
            Case {
                source: &source,
                source_lm: &source_lm,
                target: &target,
                target_lm: &target_lm,
                options: Some(&unknown_option),
            },
            "unknown field",
        ),
        (
            Case {
                source: &target,
                source_lm: &source_lm,
                target: &target,
                target_lm: &target_lm,
                options: None,
            },
            "no skinned mesh",
        ),
    ];
    for (case, expect) in &cases {
        let (code, stderr, wrote) = run_case(case, d);
        assert_eq!(code, 2, "expected exit 2 for {expect:?}, got {code}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "one line expected: {stderr}");
        assert!(stderr.starts_with("rigtransfer: error: "), "{stderr}");
        assert!(stderr.contains(expect), "{stderr:?} should mention {expect:?}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!wrote, "no output may be written on failure ({expect})");
    }
}

#[test]
fn issue_2_failure_leaves_an_existing_output_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("out.glb"), b"previous result").unwrap();
    let not_gltf = write(d, "x.glb", b"garbage");
    let case = Case {
        source: &not_gltf,
        source_lm: &ict("source_landmarks.json"),
        target: &ict("target_dev_decimated.glb"),
        target_lm: &ict("target_dev_decimated_landmarks.json"),
        options: None,
    };
    let (code, _, _) = run_case(&case, d);
    assert_eq!(code, 2);
    assert_eq!(std::fs::read(d.join("out.glb")).unwrap(), b"previous result");
}

#[test]
fn landmark_indices_that_disagree_with_their_positions_are_warned_about_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // dev_permuted's file with its vertex indices shifted one entry along, as indices for
    // another vertex order would be: in range, so accepted, but each names a vertex away
    // from the entry's own position. The vertex is what is used.
    let mut lm: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ict("target_dev_permuted_landmarks.json")).unwrap())
            .unwrap();
    let entries = lm["landmarks"].as_array_mut().unwrap();
    let vertices: Vec<serde_json::Value> = entries.iter().map(|e| e["vertex"].clone()).collect();
    for (k, entry) in entries.iter_mut().enumerate() {
        entry["vertex"] = vertices[(k + 1) % vertices.len()].clone();
    }
    let shifted = write(d, "shifted.json", &serde_json::to_vec(&lm).unwrap());
    let case = Case {
        source: &ict("source_rig.glb"),
        source_lm: &ict("source_landmarks.json"),
        target: &ict("target_dev_permuted.glb"),
        target_lm: &shifted,
        options: None,
    };
    let (code, stderr, wrote) = run_case(&case, d);
    assert_eq!(code, 0, "{stderr}");
    assert!(wrote);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("out.json")).unwrap()).unwrap();
    let warnings: Vec<&str> =
        report["warnings"].as_array().unwrap().iter().filter_map(|w| w.as_str()).collect();
    let gap = warnings
        .iter()
        .find(|w| w.contains("target landmarks name a vertex or triangle"))
        .unwrap_or_else(|| panic!("no index warning in {warnings:?}"));
    // Most of the 68 are a landmark spacing or more apart from their own positions; the
    // warning names the farthest five.
    let count: usize = gap.split(' ').next().unwrap().parse().unwrap();
    assert!(count > 40, "{gap}");
    assert_eq!(gap.matches(", ").count(), 5, "five named, then an ellipsis: {gap}");
    // The source file's indices agree with its positions.
    assert!(!warnings.iter().any(|w| w.contains("source landmarks name a vertex")), "{warnings:?}");
}

/// A target file that holds the whole character (a truth file: face, teeth, eyeballs and
/// muscle sheets, ten mesh nodes) is read at the mesh its landmark file names (`"mesh":
/// "Face"`, as every ICT landmark file says); without that name it is refused in one line
/// that lists the meshes and says how to choose.
#[test]
fn a_target_file_with_several_meshes_is_read_at_the_mesh_its_landmarks_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let truth = ict("target_dev_permuted_truth.glb");
    let named = ict("target_dev_permuted_landmarks.json");
    let mut lm: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&named).unwrap()).unwrap();
    assert_eq!(lm["mesh"], "Face");
    let (source, source_lm) = (ict("source_rig.glb"), ict("source_landmarks.json"));
    let case = |target_lm| Case {
        source: &source,
        source_lm: &source_lm,
        target: &truth,
        target_lm,
        options: None,
    };
    let (code, stderr, wrote) = run_case(&case(&named), d);
    assert_eq!(code, 0, "{stderr}");
    assert!(wrote);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("out.json")).unwrap()).unwrap();
    assert_eq!(report["correspondence"]["n_target_vertices"], 11_248);
    let warnings = report["warnings"].as_array().unwrap();
    let chose = |w: &serde_json::Value| {
        w.as_str().is_some_and(|w| w.contains(r#"the landmark file's mesh "Face" was used"#))
    };
    assert!(warnings.iter().any(chose), "{warnings:?}");

    lm.as_object_mut().unwrap().remove("mesh");
    let unnamed = write(d, "unnamed.json", &serde_json::to_vec(&lm).unwrap());
    let out = tempfile::tempdir().unwrap();
    let (code, stderr, wrote) = run_case(&case(&unnamed), out.path());
    assert_ne!(code, 0);
    assert!(!wrote, "no output for a refused target");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("10 mesh nodes") && stderr.contains("Face, TeethUpper"), "{stderr}");
    assert!(stderr.contains("target_mesh"), "{stderr}");
}

#[test]
fn morph_targets_are_sparse_unless_the_options_ask_for_dense_ones() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let dense_options = write(d, "dense.json", br#"{"sparse_morph_targets": false}"#);
    let sparse = crate::helpers::transfer_ict("decimated", &d.join("sparse"), None);
    let dense = crate::helpers::transfer_ict("decimated", &d.join("dense"), Some(&dense_options));
    assert!(sparse.status.success() && dense.status.success(), "{}{}", sparse.stderr, dense.stderr);
    let (sparse, dense) =
        (std::fs::read(&sparse.output).unwrap(), std::fs::read(&dense.output).unwrap());
    let count_sparse = |glb: &[u8]| {
        let json = glb_json(glb);
        json["accessors"].as_array().unwrap().iter().filter(|a| a.get("sparse").is_some()).count()
    };
    assert!(count_sparse(&sparse) > 53, "most of the 106 morph arrays are sparse");
    assert_eq!(count_sparse(&dense), 0);
    assert!(dense.len() > sparse.len() * 3 / 2, "{} → {} bytes", dense.len(), sparse.len());
    let limits = rigtransfer::gltf_io::Limits::default();
    let read = |glb: &[u8]| rigtransfer::gltf_io::read_rig(glb, None, &limits).unwrap().0;
    let (a, b) = (read(&sparse), read(&dense));
    for (x, y) in a.skin.shapes.iter().zip(&b.skin.shapes) {
        assert!(x.position_deltas == y.position_deltas, "shape {} differs", x.name);
        assert!(x.normal_deltas == y.normal_deltas, "shape {} normals differ", x.name);
    }
}

/// Each shape of `b` within `fraction` of `a`'s: the RMS of their difference over the RMS
/// of `a`'s deltas, as ict_eval measures shape error.
fn assert_same_shapes_within(a: &rigtransfer::rig::Rig, b: &rigtransfer::rig::Rig, fraction: f32) {
    for (x, y) in a.skin.shapes.iter().zip(&b.skin.shapes) {
        let sum = |d: &mut dyn Iterator<Item = f32>| d.map(|v| v * v).sum::<f32>().sqrt();
        let size = sum(&mut x.position_deltas.iter().map(|d| d.norm()));
        let off =
            sum(&mut x.position_deltas.iter().zip(&y.position_deltas).map(|(p, q)| (p - q).norm()));
        assert!(off <= fraction * size, "shape {}: {off} of {size}", x.name);
    }
}

/// `target_dev_permuted.glb` as gltfpack writes a mesh: positions quantized to normalized
/// SHORTs (8-byte stride) in the box the node's translation and scale dequantize,
/// `KHR_mesh_quantization` required. Answers the file and the quantization step.
fn quantized_permuted(dir: &Path) -> (std::path::PathBuf, f32) {
    let bytes = std::fs::read(ict("target_dev_permuted.glb")).unwrap();
    let limits = rigtransfer::gltf_io::Limits::default();
    let (surface, _) = rigtransfer::gltf_io::read_target(&bytes, None, &limits).unwrap();
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in &surface.positions {
        for c in 0..3 {
            (lo[c], hi[c]) = (lo[c].min(p[c]), hi[c].max(p[c]));
        }
    }
    let centre: [f32; 3] = std::array::from_fn(|c| (lo[c] + hi[c]) / 2.0);
    let half: [f32; 3] = std::array::from_fn(|c| (hi[c] - lo[c]) / 2.0);
    let mut bin = Vec::new();
    for p in &surface.positions {
        for c in 0..3 {
            let q = ((p[c] - centre[c]) / half[c] * 32767.0).round() as i16;
            bin.extend(q.to_le_bytes());
        }
        bin.extend([0u8; 2]);
    }
    let positions_len = bin.len();
    for t in &surface.triangles {
        bin.extend(t.iter().flat_map(|v| v.to_le_bytes()));
    }
    let n = surface.positions.len();
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": "rigtransfer test (gltfpack-style quantization)"},
        "extensionsUsed": ["KHR_mesh_quantization"],
        "extensionsRequired": ["KHR_mesh_quantization"],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "Face", "mesh": 0, "translation": centre, "scale": half}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5122, "normalized": true, "count": n, "type": "VEC3",
             "min": [-32767, -32767, -32767], "max": [32767, 32767, 32767]},
            {"bufferView": 1, "componentType": 5125, "count": surface.triangles.len() * 3, "type": "SCALAR"},
        ],
        "bufferViews": [
            {"buffer": 0, "byteLength": positions_len, "byteStride": 8, "target": 34962},
            {"buffer": 0, "byteOffset": positions_len, "byteLength": bin.len() - positions_len, "target": 34963},
        ],
        "buffers": [{"byteLength": bin.len()}],
    });
    let glb = crate::gltfpack::glb_from_parts(&serde_json::to_vec(&json).unwrap(), &bin);
    let step = half.iter().fold(0.0f32, |a, &h| a.max(h)) / 32767.0;
    (write(dir, "quantized.glb", &glb), step)
}

#[test]
fn a_target_quantized_as_gltfpack_writes_it_gets_the_rig_its_float_mesh_gets() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (quantized, step) = quantized_permuted(d);
    crate::external::require(crate::external::validate_gltf(&quantized), "the quantized target");
    let landmarks = ict("target_dev_permuted_landmarks.json");
    let plain = crate::helpers::transfer_ict("permuted", &d.join("plain"), None);
    let packed =
        crate::helpers::transfer_onto(&quantized, &landmarks, "packed", &d.join("packed"), None);
    assert!(plain.status.success(), "{}", plain.stderr);
    assert!(packed.status.success(), "{}", packed.stderr);
    let (a, b) = (read_rig(&plain.output), read_rig(&packed.output));
    let worst = largest_gap(&a.skin.surface.positions, &b.skin.surface.positions);
    assert!(worst <= step, "vertices moved {worst} (step {step})");
    // The same rig within what a 5 µm step moves: each shape's difference, as ict_eval
    // measures shape error (RMS over its RMS), well below the 3.7 % transfer error
    // (0.6 % at most, on the lip rolls).
    assert_same_shapes_within(&a, &b, 0.015);
}

#[test]
fn a_source_packed_by_gltfpack_gives_the_rig_its_float_export_gives() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let source = std::fs::read(ict("source_rig.glb")).unwrap();
    let (packed, step) = crate::gltfpack::source_packed_as_gltfpack_packs_a_skin(&source);
    let packed = write(d, "packed_source.glb", &packed);
    let target = ict("target_dev_decimated.glb");
    let landmarks = ict("target_dev_decimated_landmarks.json");
    let plain = crate::helpers::transfer_ict("decimated", &d.join("plain"), None);
    let from_packed = crate::helpers::transfer_from(
        &packed,
        &target,
        &landmarks,
        "from_packed",
        &d.join("packed"),
        None,
    );
    assert!(plain.status.success(), "{}", plain.stderr);
    assert!(from_packed.status.success(), "{}", from_packed.stderr);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&from_packed.report).unwrap()).unwrap();
    let warnings = report["warnings"].to_string();
    assert!(!warnings.contains("differs from the node chain"), "{warnings}");
    let teeth_placed = report["warnings"].as_array().unwrap().iter().any(|w| {
        w.as_str().is_some_and(|w| w.contains("\"TeethLower\" was read where its joints"))
    });
    assert!(teeth_placed, "{warnings}");
    let (a, b) = (read_rig(&plain.output), read_rig(&from_packed.output));
    // Where the source's vertices sit on the face: within a few quantization steps.
    let srcpos = |rig: &rigtransfer::rig::Rig| {
        rig.skin.attributes.iter().find(|x| x.name == "_SRCPOS").unwrap().values.clone()
    };
    let (p, q) = (srcpos(&a), srcpos(&b));
    let off: Vec<f32> = p
        .chunks_exact(3)
        .zip(q.chunks_exact(3))
        .map(|(x, y)| x.iter().zip(y).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt())
        .collect();
    let mean = off.iter().sum::<f32>() / off.len() as f32;
    let worst = off.iter().copied().fold(0.0, f32::max);
    eprintln!("_SRCPOS off by {mean} on average, {worst} at most (step {step})");
    assert!(mean <= 4.0 * step, "_SRCPOS off by {mean} on average (step {step})");
    assert_same_shapes_within(&a, &b, 0.015);
    // The skeleton lands where the float source puts it.
    let world = |rig: &rigtransfer::rig::Rig| rigtransfer::rig::world_matrices(&rig.nodes);
    let (wa, wb) = (world(&a), world(&b));
    for (node, (ma, mb)) in a.nodes.iter().zip(wa.iter().zip(&wb)) {
        let off = (ma.column(3) - mb.column(3)).norm();
        assert!(off <= 1e-4, "node {} moved {off} m", node.name);
    }
    // So do the lower teeth, which the packed source skins to the jaw (placed by their
    // binds on reading): within a tenth of a millimetre, as the joints.
    // (The reader keeps every vertex in scene space.)
    let teeth = |rig: &rigtransfer::rig::Rig| {
        let object = rig.influences.iter().find(|o| o.mesh_name == "TeethLower").unwrap();
        object.primitives[0].positions.clone()
    };
    let (ta, tb) = (teeth(&a), teeth(&b));
    assert_eq!(ta.len(), tb.len());
    let worst = ta.iter().zip(&tb).map(|(p, q)| (p - q).norm()).fold(0.0, f32::max);
    assert!(worst <= 1e-4, "lower teeth {worst} m from the float source's");
}
