//! `read_rig(write_glb(rig))` gives back the same rig, within 1e-6.

use std::path::{Path, PathBuf};

use rigtransfer::geometry::math::{Point3, Vector3};
use rigtransfer::gltf_io::{
    Limits, read_rig, read_rig_for, read_target, read_target_for, write_glb,
};
use rigtransfer::rig::{NamedPoint, NodeId, Rig, VertexAttribute};
use serde_json::json;

use crate::external;
use crate::fixtures::skinned_quad;
use crate::ict::source;
use crate::read_ok;

const TOLERANCE: f32 = 1e-6;

fn close_points(what: &str, a: &[Point3], b: &[Point3]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (p, q)) in a.iter().zip(b).enumerate() {
        assert!((p - q).abs().max() <= TOLERANCE, "{what}[{i}]: {p:?} vs {q:?}");
    }
}

fn close_vectors(what: &str, a: &[Vector3], b: &[Vector3]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (p, q)) in a.iter().zip(b).enumerate() {
        assert!((p - q).abs().max() <= TOLERANCE, "{what}[{i}]: {p:?} vs {q:?}");
    }
}

fn close_floats(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= TOLERANCE, "{what}[{i}]: {x} vs {y}");
    }
}

/// Asserts that two rigs agree: nodes, world matrices, skin, shapes, influences, clips.
pub fn assert_same_rig(a: &Rig, b: &Rig) {
    let names = |r: &Rig| r.nodes.iter().map(|n| (n.name.clone(), n.parent)).collect::<Vec<_>>();
    assert_eq!(names(a), names(b), "node names and parents");
    for (i, (wa, wb)) in a.world_matrices().iter().zip(b.world_matrices()).enumerate() {
        assert!((wa - wb).abs().max() <= f64::from(TOLERANCE), "world matrix of node {i}");
    }
    let (sa, sb) = (&a.skin, &b.skin);
    assert_eq!(
        (sa.node, &sa.joints, &sa.skin_name),
        (sb.node, &sb.joints, &sb.skin_name),
        "skin node and joints"
    );
    close_points("skin positions", &sa.surface.positions, &sb.surface.positions);
    close_vectors(
        "skin normals",
        sa.surface.normals.as_deref().unwrap_or(&[]),
        sb.surface.normals.as_deref().unwrap_or(&[]),
    );
    assert_eq!(sa.surface.triangles, sb.surface.triangles, "triangles");
    assert_eq!(
        sa.surface.passthrough.len(),
        sb.surface.passthrough.len(),
        "passthrough attributes"
    );
    // The reader lists attributes by name; the model does not fix an order.
    let sorted = |v: &[VertexAttribute]| {
        let mut v = v.to_vec();
        v.sort_by(|a, b| a.name.cmp(&b.name));
        v
    };
    for (x, y) in sorted(&sa.surface.passthrough).iter().zip(&sorted(&sb.surface.passthrough)) {
        assert_eq!((&x.name, x.kind, x.components), (&y.name, y.kind, y.components));
        close_floats(&x.name, &x.values, &y.values);
    }
    assert_eq!(sa.weights.influences_per_vertex, sb.weights.influences_per_vertex);
    close_floats("skin weights", &sa.weights.weights, &sb.weights.weights);
    for (i, (w, (ja, jb))) in
        sa.weights.weights.iter().zip(sa.weights.joints.iter().zip(&sb.weights.joints)).enumerate()
    {
        assert!(*w == 0.0 || ja == jb, "joint of weight slot {i}");
    }
    assert_eq!(sa.attributes.len(), sb.attributes.len(), "custom attributes");
    for (x, y) in sorted(&sa.attributes).iter().zip(&sorted(&sb.attributes)) {
        assert_eq!((&x.name, x.kind, x.components), (&y.name, y.kind, y.components));
        close_floats(&x.name, &x.values, &y.values);
    }
    assert_eq!(sa.shapes.len(), sb.shapes.len(), "shape count");
    for (x, y) in sa.shapes.iter().zip(&sb.shapes) {
        assert_eq!(x.name, y.name);
        close_vectors(&x.name, &x.position_deltas, &y.position_deltas);
        assert_eq!(x.normal_deltas.is_some(), y.normal_deltas.is_some());
        close_vectors(
            &x.name,
            x.normal_deltas.as_deref().unwrap_or(&[]),
            y.normal_deltas.as_deref().unwrap_or(&[]),
        );
    }
    close_floats("default shape weights", &sa.default_shape_weights, &sb.default_shape_weights);
    assert_eq!(a.influences.len(), b.influences.len(), "influence count");
    for (x, y) in a.influences.iter().zip(&b.influences) {
        assert_eq!(
            (x.node, &x.mesh_name, x.primitives.len()),
            (y.node, &y.mesh_name, y.primitives.len())
        );
        for (p, q) in x.primitives.iter().zip(&y.primitives) {
            assert_eq!((p.mode, &p.indices), (q.mode, &q.indices), "{}", x.mesh_name);
            close_points(&x.mesh_name, &p.positions, &q.positions);
            close_vectors(
                &x.mesh_name,
                p.normals.as_deref().unwrap_or(&[]),
                q.normals.as_deref().unwrap_or(&[]),
            );
        }
    }
    assert_eq!(a.clips.len(), b.clips.len(), "clip count");
    for (x, y) in a.clips.iter().zip(&b.clips) {
        assert_eq!((&x.name, x.channels.len()), (&y.name, y.channels.len()));
        for (c, d) in x.channels.iter().zip(&y.channels) {
            assert_eq!(
                (c.node, c.property, c.interpolation),
                (d.node, d.property, d.interpolation)
            );
            close_floats("key times", &c.times, &d.times);
            close_floats("key values", &c.values, &d.values);
        }
    }
    assert_eq!(a.landmarks, b.landmarks, "landmarks");
}

/// Writes a GLB under `target/tmp/gltf_io/` and checks it with the Khronos glTF validator
/// (skipped outside CI when the validator is not installed; see `tests/common/external.rs`).
pub fn keep(name: &str, glb: &[u8]) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gltf_io");
    std::fs::create_dir_all(&dir).expect("create output folder");
    let path = dir.join(name);
    std::fs::write(&path, glb).expect("write output");
    external::require(external::validate_gltf(&path), &format!("glTF validator on {name}"));
    path
}

/// What Blender's importer must find in a written rig: its joints as bones, its shapes as
/// shape keys, its clips as actions and its mesh nodes as objects.
fn blender_expectations(rig: &Rig) -> serde_json::Value {
    let node = |id: NodeId| rig.nodes[id.0].name.clone();
    let mut meshes: Vec<String> = rig.influences.iter().map(|i| node(i.node)).collect();
    meshes.push(node(rig.skin.node));
    json!({
        "armature_bones": rig.skin.joints.iter().map(|&j| node(j)).collect::<Vec<_>>(),
        "shape_keys": rig.skin.shapes.iter().map(|s| s.name.clone()).collect::<Vec<_>>(),
        "actions": rig.clips.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
        "meshes": meshes,
        // What the values must come to, so that Blender's decoding of the (mostly sparse)
        // morph data is checked as well as the names.
        "shape_key_extents": rig.skin.shapes.iter().map(|s| {
            let largest = s.position_deltas.iter().map(|d| f64::from(d.norm())).fold(0.0, f64::max);
            (s.name.clone(), json!(largest))
        }).collect::<serde_json::Map<_, _>>(),
    })
}

#[test]
fn source_rig_round_trips() {
    let (rig, _) = source();
    let glb = write_glb(rig, &json!({"test": "source_rig_round_trips"})).expect("writable");
    let path = keep("source_rig_roundtrip.glb", &glb);
    external::require(
        external::blender_import_check(&path, &blender_expectations(rig)),
        "blender import",
    );
    let (back, warnings) = read_ok(&glb);
    assert!(warnings.is_empty(), "{warnings:#?}");
    assert_same_rig(rig, &back);
}

#[test]
fn writing_twice_gives_the_same_bytes() {
    let (rig, _) = source();
    let first = write_glb(rig, &json!(null)).expect("writable");
    let (back, _) = read_ok(&first);
    let second = write_glb(&back, &json!(null)).expect("writable");
    assert!(first == second, "write(read(write(rig))) differs from write(rig)");
}

#[test]
fn fixture_round_trips_through_gltf_text_and_glb() {
    let fixture = skinned_quad();
    let (from_glb, warnings) = read_ok(&fixture.glb());
    assert!(warnings.is_empty(), "{warnings:?}");
    let (from_text, _) = read_ok(&fixture.gltf_text());
    assert_same_rig(&from_glb, &from_text);
    let mut rig = from_glb;
    rig.landmarks = vec![NamedPoint { name: "chin".into(), position: Point3::new(0.5, 0.0, 0.0) }];
    let glb = write_glb(&rig, &json!({"fixture": true})).expect("writable");
    keep("fixture_roundtrip.glb", &glb);
    let (back, warnings) = read_ok(&glb);
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_same_rig(&rig, &back);
}

#[test]
fn moved_nodes_keep_scene_positions() {
    // Move the skin node and a joint: scene positions must not change, and the recomputed
    // inverse bind matrices must make the bind pose agree with the node chain (no warning).
    let (mut rig, _) = read_ok(&skinned_quad().glb());
    let skin_node = rig.skin.node.0;
    rig.nodes[skin_node].local.translation.x = 3.0;
    rig.nodes[skin_node].local.scale.y = 2.0;
    rig.nodes[skin_node].local.rotation =
        rigtransfer::geometry::math::Quaternion::from_euler_angles(0.3, -0.2, 0.1);
    let tip = rig.node_named("Tip").expect("Tip").0;
    rig.nodes[tip].local.rotation =
        rigtransfer::geometry::math::Quaternion::from_euler_angles(0.0, 0.0, 0.4);
    let glb = write_glb(&rig, &json!(null)).expect("writable");
    let (back, warnings) = read_ok(&glb);
    assert!(warnings.is_empty(), "{warnings:?}");
    close_points("scene positions", &rig.skin.surface.positions, &back.skin.surface.positions);
    close_vectors(
        "shape deltas",
        &rig.skin.shapes[0].position_deltas,
        &back.skin.shapes[0].position_deltas,
    );
    close_points(
        "tooth positions",
        &rig.influences[0].primitives[0].positions,
        &back.influences[0].primitives[0].positions,
    );
}

#[test]
fn written_skin_reads_back_as_a_target() {
    let (rig, _) = source();
    let glb = write_glb(rig, &json!(null)).expect("writable");
    let (surface, warnings) =
        read_target(&glb, Some("Face"), &Limits::default()).expect("readable target");
    assert_eq!(surface.positions.len(), 11_248);
    assert!(warnings.iter().any(|w| w.contains("skin is ignored")), "{warnings:?}");
    let err = read_target(&glb, None, &Limits::default()).expect_err("ten mesh nodes, none named");
    assert!(err.to_string().contains("Face") && err.to_string().contains("TeethUpper"), "{err}");
    // The mesh a landmark file names chooses among them, with a warning; the option wins.
    let limits = Limits::default();
    let (chosen, warnings) =
        read_target_for(&glb, None, Some("Face"), &limits).expect("the landmarks' mesh");
    assert_eq!(chosen.positions, surface.positions);
    assert!(warnings.iter().any(|w| w.contains(r#"mesh "Face" was used"#)), "{warnings:?}");
    let (teeth, _) = read_target_for(&glb, Some("TeethUpper"), Some("Face"), &limits)
        .expect("the option's mesh");
    assert_ne!(teeth.positions.len(), 11_248);
    let err = read_target_for(&glb, None, Some("Head"), &limits).expect_err("no such mesh");
    assert!(err.to_string().contains("10 mesh nodes"), "{err}");
}

#[test]
fn a_named_skin_is_chosen() {
    let (_, warnings) =
        read_rig(&skinned_quad().glb(), Some("Skin"), &Limits::default()).expect("by node name");
    assert!(warnings.is_empty());
    assert!(
        read_rig(&skinned_quad().glb(), Some("SkinMesh"), &Limits::default()).is_ok(),
        "by mesh name"
    );
    let err =
        read_rig(&skinned_quad().glb(), Some("Nope"), &Limits::default()).expect_err("unknown");
    assert_eq!(err.to_string(), "no skinned mesh named \"Nope\"; available: Skin");
}

#[test]
fn the_landmark_files_mesh_chooses_the_skin_of_several() {
    // A second skinned node of the same size; the first ("Skin") stays the default.
    let mut f = skinned_quad();
    let body = f.json["nodes"].as_array().expect("nodes").len();
    f.json["nodes"]
        .as_array_mut()
        .expect("nodes")
        .push(json!({"name": "Body", "mesh": 0, "skin": 0, "translation": [5.0, 0.0, 0.0]}));
    f.json["scenes"][0]["nodes"] = json!([0, 2, body]);
    let glb = f.glb();
    let limits = Limits::default();
    let read = |skin_mesh, landmarks_mesh| {
        let (rig, warnings) =
            read_rig_for(&glb, skin_mesh, landmarks_mesh, &limits).expect("readable");
        let chose = |w: &&String| w.contains("skinned meshes");
        let about_skin: Vec<String> = warnings.iter().filter(chose).cloned().collect();
        (rig.nodes[rig.skin.node.0].name.clone(), about_skin)
    };
    assert_eq!(read(None, None), ("Skin".to_owned(), vec![]), "the first of the largest");
    let (skin, warnings) = read(None, Some("Body"));
    assert_eq!(skin, "Body");
    assert_eq!(
        warnings,
        [
            r#"the source file has 2 skinned meshes; the landmark file's mesh "Body" was used as the skin, not the largest ("Skin")"#
        ]
    );
    assert_eq!(read(None, Some("Skin")), ("Skin".to_owned(), vec![]));
    let (skin, warnings) = read(None, Some("Head"));
    assert_eq!(skin, "Skin");
    assert!(
        warnings.len() == 1 && warnings[0].contains(r#"mesh "Head" is none of"#),
        "{warnings:?}"
    );
    assert_eq!(read(Some("Skin"), Some("Body")).0, "Skin", "the option wins");
    // One skinned mesh is the skin whatever the landmarks call it.
    let (rig, warnings) =
        read_rig_for(&skinned_quad().glb(), None, Some("Head"), &limits).expect("one");
    assert_eq!(rig.nodes[rig.skin.node.0].name, "Skin");
    assert!(warnings.is_empty(), "{warnings:?}");
}

#[test]
fn truth_file_survives_a_round_trip_for_the_evaluator() {
    // A truth file read and written again must evaluate as perfect against itself: the
    // writer keeps everything the evaluator reads (_SRCPOS, _REGION, morph names, skin,
    // inner structures, joints, vertex order).
    let truth = crate::ict_path!("target_dev_units_truth.glb");
    let (rig, warnings) = read_ok(&crate::ict_bytes(truth));
    assert!(warnings.is_empty(), "{warnings:?}");
    let path =
        keep("dev_units_truth_roundtrip.glb", &write_glb(&rig, &json!(null)).expect("writable"));
    let report = external::ict_eval(&path, Path::new(truth));
    if let Some(why) = external::eval_skipped(&report) {
        eprintln!("{why}");
        return;
    }
    let summary = &report["summary"];
    assert_eq!(summary["complete"], json!(true), "{report:#}");
    assert_eq!(summary["n_missing"], json!(0), "{report:#}");
    assert_eq!(summary["vertex_order_ok"], json!(true), "{report:#}");
    assert_eq!(summary["region_acc"].as_f64(), Some(1.0), "{report:#}");
    for metric in
        ["corr_mean_mm", "shape_mm_mean", "inner_mean_mm", "eye_joint_mean_mm", "jaw_joint_mm"]
    {
        let value = summary[metric].as_f64().unwrap_or(f64::NAN);
        assert!(value < 1e-3, "{metric} = {value}");
    }
    for metric in ["shape_rel_mean", "weights_tv_mean"] {
        let value = summary[metric].as_f64().unwrap_or(f64::NAN);
        assert!(value < 1e-5, "{metric} = {value}");
    }
}
