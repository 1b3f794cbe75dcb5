//! Inner structures modelled in the target mesh itself (stage `target_parts`): dev_permuted
//! with the truth's eyeballs or teeth and tongue appended to its one mesh, as a head
//! exported with its eyes is.

use rigtransfer::geometry::math::Point3;
use rigtransfer::gltf_io::{self, Limits};
use rigtransfer::rig::landmarks::Landmarks;
use rigtransfer::rig::{Rig, SurfaceMesh};
use rigtransfer::transfer::{self, Hooks, Input, Options};

use crate::external;
use crate::helpers::{ict, read_rig, transfer_onto};

fn landmarks(name: &str) -> Landmarks {
    Landmarks::from_json(&std::fs::read(ict(name)).unwrap()).unwrap()
}

/// dev_permuted with the truth's objects `names` appended to its mesh; and where each
/// appended object's vertices start.
fn permuted_with(truth: &Rig, names: &[&str]) -> (SurfaceMesh, Vec<(String, usize, usize)>) {
    let bytes = std::fs::read(ict("target_dev_permuted.glb")).unwrap();
    let (mut target, _) = gltf_io::read_target(&bytes, None, &Limits::default()).unwrap();
    let mut ranges = Vec::new();
    for &name in names {
        let object = truth.influences.iter().find(|o| truth.nodes[o.node.0].name == name).unwrap();
        let (positions, triangles) = object.triangle_soup();
        let offset = target.positions.len() as u32;
        ranges.push((name.to_owned(), target.positions.len(), positions.len()));
        target.positions.extend(positions);
        target.triangles.extend(triangles.iter().map(|t| t.map(|v| v + offset)));
    }
    target.normals = None;
    target.passthrough.clear();
    (target, ranges)
}

fn run(source: &Rig, target: &SurfaceMesh, options: &Options) -> transfer::Output {
    let input = Input {
        source,
        source_landmarks: &landmarks("source_landmarks.json"),
        target,
        target_landmarks: &landmarks("target_dev_permuted_landmarks.json"),
        source_work: None,
    };
    transfer::run(input, options, Hooks::default()).unwrap()
}

fn joint_position(rig: &Rig, name: &str) -> Point3 {
    let k = rig.nodes.iter().position(|n| n.name == name).unwrap();
    let m = rig.world_matrices()[k];
    Point3::new(m[(0, 3)] as f32, m[(1, 3)] as f32, m[(2, 3)] as f32)
}

fn object_centroid(rig: &Rig, name: &str) -> Point3 {
    let object = rig.influences.iter().find(|o| rig.nodes[o.node.0].name == name).unwrap();
    let points: Vec<Point3> = object.primitives.iter().flat_map(|p| p.positions.clone()).collect();
    let sum = points.iter().fold(nalgebra::Vector3::zeros(), |s, p| s + p.coords);
    Point3::from(sum / points.len() as f32)
}

/// Millimetres between two points of dev_permuted (metres, the source's scale).
fn mm(a: Point3, b: Point3) -> f32 {
    (a - b).norm() * 1000.0
}

#[test]
fn issue_4_eyeballs_modelled_in_the_target_turn_with_their_eye_joints_and_place_them() {
    let source = read_rig(&ict("source_rig.glb"));
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let (target, ranges) = permuted_with(&truth, &["Eyeball_L", "Eyeball_R"]);
    let out = run(&source, &target, &Options::default());
    let parts = &out.report.target_parts;
    assert!(parts.ran);
    let bound: Vec<(&str, &str, usize)> =
        parts.bound.iter().map(|b| (b.object.as_str(), b.joint.as_str(), b.vertices)).collect();
    assert_eq!(
        bound,
        vec![("Eyeball_L", "Eye_L", ranges[0].2), ("Eyeball_R", "Eye_R", ranges[1].2)]
    );
    assert_eq!(parts.loose_vertices, ranges[0].2 + ranges[1].2);
    // The eyeballs are no extra skin beyond the source's.
    assert_eq!(out.report.correspondence.beyond_source.count, 0, "{:?}", out.report.warnings);

    let skin = &out.rig.skin;
    for (name, start, count) in &ranges {
        let joint_name = name.replace("Eyeball", "Eye");
        let joint = skin.joints.iter().position(|j| out.rig.nodes[j.0].name == joint_name).unwrap();
        for v in *start..start + count {
            let slots: Vec<(u16, f32)> = skin.weights.vertex(v).filter(|s| s.1 > 0.0).collect();
            assert_eq!(slots, vec![(joint as u16, 1.0)], "vertex {v} of {name}");
        }
        // The report counts the weights as written (the skin gives the eye joints none).
        let dominant = out.report.weights.dominant_vertices.iter().find(|c| c.joint == joint_name);
        assert_eq!(dominant.map(|c| (c.source, c.target)), Some((0, *count)));
        for shape in &skin.shapes {
            let largest = shape.position_deltas[*start..start + count]
                .iter()
                .map(|d| d.norm())
                .fold(0.0, f32::max);
            assert_eq!(largest, 0.0, "{} moves {name}", shape.name);
        }
    }

    // The eyeball and its joint are fitted onto the target's own eyeball: the truth's
    // joint is at its eyeball's centre.
    let fitted = |rig: &Rig, eye: &str, ball: &str| {
        (
            mm(joint_position(rig, eye), joint_position(&truth, eye)),
            mm(object_centroid(rig, ball), object_centroid(&truth, ball)),
        )
    };
    let unfitted =
        run(&source, &target, &Options { fit_target_parts: false, ..Options::default() });
    for (eye, ball) in [("Eye_L", "Eyeball_L"), ("Eye_R", "Eyeball_R")] {
        let (joint, centre) = fitted(&out.rig, eye, ball);
        let (joint_before, centre_before) = fitted(&unfitted.rig, eye, ball);
        assert!(joint < 0.3 && centre < 0.3, "{eye}: joint {joint} mm, eyeball {centre} mm off");
        assert!(joint_before > 0.5, "{eye} was {joint_before} mm off unfitted");
        assert!(centre_before > 0.4, "{ball} was {centre_before} mm off unfitted");
        let fit = parts.bound.iter().find(|b| b.object == ball).unwrap().fit.clone().unwrap();
        assert!(fit.rms_after < 0.5 * fit.rms_before, "{fit:?}");
    }

    // Off, the eyeballs are located on the lids: the blink dents them.
    let off = run(&source, &target, &Options { bind_target_parts: false, ..Options::default() });
    assert!(!off.report.target_parts.ran);
    let blink = off.rig.skin.shapes.iter().find(|s| s.name == "eyeBlink_L").unwrap();
    let (_, start, count) = &ranges[0];
    let dent =
        blink.position_deltas[*start..start + count].iter().map(|d| d.norm()).fold(0.0, f32::max);
    assert!(dent > 0.005, "eyeBlink_L moved the unbound eyeball by only {dent}");
}

#[test]
fn issue_4_teeth_modelled_in_the_target_open_with_the_jaw_and_move_its_hinge() {
    let source = read_rig(&ict("source_rig.glb"));
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let (target, ranges) = permuted_with(&truth, &["TeethUpper", "TeethLower", "GumsTongue"]);
    let out = run(&source, &target, &Options::default());
    let bound: Vec<(&str, &str, usize)> = out
        .report
        .target_parts
        .bound
        .iter()
        .map(|b| (b.object.as_str(), b.joint.as_str(), b.vertices))
        .collect();
    // Each tooth is a piece of its own; every piece finds its row.
    for (name, _, count) in &ranges {
        let joint = if name == "TeethLower" { "Jaw" } else { "Head" };
        assert!(bound.contains(&(name.as_str(), joint, *count)), "{name}: {bound:?}");
    }
    let jaw = out.rig.skin.joints.iter().position(|j| out.rig.nodes[j.0].name == "Jaw").unwrap();
    let (_, start, count) = &ranges[1];
    assert!(
        (*start..start + count)
            .all(|v| out.rig.skin.weights.vertex(v).next() == Some((jaw as u16, 1.0)))
    );

    // The lower teeth fitted onto the target's, the hinge follows them.
    let unfitted =
        run(&source, &target, &Options { fit_target_parts: false, ..Options::default() });
    let hinge = mm(joint_position(&out.rig, "Jaw"), joint_position(&truth, "Jaw"));
    let hinge_before = mm(joint_position(&unfitted.rig, "Jaw"), joint_position(&truth, "Jaw"));
    assert!(hinge < 1.0 && hinge_before > 2.0, "jaw hinge {hinge_before} -> {hinge} mm");
    for name in ["TeethUpper", "TeethLower", "GumsTongue"] {
        let centre = mm(object_centroid(&out.rig, name), object_centroid(&truth, name));
        assert!(centre < 0.5, "{name} {centre} mm off");
    }
}

#[test]
fn issue_4_a_target_of_one_piece_has_no_loose_parts() {
    let source = read_rig(&ict("source_rig.glb"));
    let bytes = std::fs::read(ict("target_dev_permuted.glb")).unwrap();
    let (target, _) = gltf_io::read_target(&bytes, None, &Limits::default()).unwrap();
    let out = run(&source, &target, &Options::default());
    assert!(out.report.target_parts.ran);
    assert_eq!(out.report.target_parts.loose_parts, 0);
    assert!(out.report.target_parts.bound.is_empty());
}

/// The target as a Wavefront OBJ (positions and triangles).
fn write_obj(target: &SurfaceMesh, path: &std::path::Path) {
    use std::fmt::Write as _;
    let mut text = String::new();
    for p in &target.positions {
        writeln!(text, "v {:.9} {:.9} {:.9}", p.x, p.y, p.z).unwrap();
    }
    for t in &target.triangles {
        writeln!(text, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).unwrap();
    }
    std::fs::write(path, text).unwrap();
}

/// Through the CLI from an OBJ, and into Blender 3.4: the bound eyeballs and lower teeth
/// weigh 1 on their joints alone and turn rigidly with them in Blender's own skinning;
/// the Khronos validator accepts the file.
#[test]
fn issue_4_blender_turns_the_parts_bound_to_a_joint_with_it() {
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let names = ["Eyeball_L", "Eyeball_R", "TeethUpper", "TeethLower", "GumsTongue"];
    let (target, ranges) = permuted_with(&truth, &names);
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("all_in.obj");
    write_obj(&target, &obj);
    let run =
        transfer_onto(&obj, &ict("target_dev_permuted_landmarks.json"), "all_in", dir.path(), None);
    assert!(run.status.success(), "{}", run.stderr);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
    let bound = report["target_parts"]["bound"].as_array().unwrap();
    assert_eq!(bound.len(), names.len(), "{bound:?}");
    external::require(external::validate_gltf(&run.output), "the output with bound parts");
    let count = |name: &str| ranges.iter().find(|r| r.0 == name).unwrap().2;
    let expect = serde_json::json!({
        "bone_turns": {"Eye_L": count("Eyeball_L"), "Eye_R": count("Eyeball_R"), "Jaw": count("TeethLower")},
    });
    external::require(external::blender_import_check(&run.output, &expect), "Blender");
}
