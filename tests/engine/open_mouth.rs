//! A target sculpted with its mouth open (stage `open_mouth`): dev_permuted with its own
//! `jawOpen` shape (the truth's, that identity's expression) at 0.4 in its neutral, the
//! truth's lower teeth turned with the jaw about its hinge.

use rigtransfer::geometry::math::{Point3, Vector3};
use rigtransfer::gltf_io::{self, Limits};
use rigtransfer::rig::landmarks::Landmarks;
use rigtransfer::rig::{Rig, SurfaceMesh};
use rigtransfer::transfer::{self, Hooks, Input, Options};

use crate::external;
use crate::helpers::{ict, read_rig};

/// The opening built into the target, and the hinge's turn at full `jawOpen` in the ICT
/// rig (its data README: the lower teeth turn 25.33° about +X).
const OPENING: f32 = 0.4;
const JAW_OPEN_DEGREES: f32 = 25.33;

fn node_origin(rig: &Rig, name: &str) -> Point3 {
    let k = rig.nodes.iter().position(|n| n.name == name).unwrap();
    let m = rig.world_matrices()[k];
    Point3::new(m[(0, 3)] as f32, m[(1, 3)] as f32, m[(2, 3)] as f32)
}

fn object_points(rig: &Rig, name: &str) -> Vec<Point3> {
    let object = rig.influences.iter().find(|o| rig.nodes[o.node.0].name == name).unwrap();
    object.primitives.iter().flat_map(|p| p.positions.clone()).collect()
}

/// The open-mouthed target, its landmarks (at their vertices' new places) and the truth's
/// lower teeth turned with the jaw.
fn open_mouthed(truth: &Rig) -> (SurfaceMesh, Landmarks, Vec<Point3>) {
    let bytes = std::fs::read(ict("target_dev_permuted.glb")).unwrap();
    let (mut target, _) = gltf_io::read_target(&bytes, None, &Limits::default()).unwrap();
    let jaw_open = truth.skin.shapes.iter().find(|s| s.name == "jawOpen").unwrap();
    for (p, d) in target.positions.iter_mut().zip(&jaw_open.position_deltas) {
        *p += d * OPENING;
    }
    target.normals = None;
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ict("target_dev_permuted_landmarks.json")).unwrap())
            .unwrap();
    for landmark in json["landmarks"].as_array_mut().unwrap() {
        let p = target.positions[landmark["vertex"].as_u64().unwrap() as usize];
        landmark["position"] = serde_json::json!([p.x, p.y, p.z]);
    }
    let landmarks = Landmarks::from_json(json.to_string().as_bytes()).unwrap();
    let hinge = node_origin(truth, "Jaw");
    let turn = nalgebra::Rotation3::from_axis_angle(
        &Vector3::x_axis(),
        (OPENING * JAW_OPEN_DEGREES).to_radians(),
    );
    let teeth =
        object_points(truth, "TeethLower").iter().map(|p| hinge + turn * (p - hinge)).collect();
    (target, landmarks, teeth)
}

/// Mean millimetres between paired points (dev_permuted is in metres).
fn mean_mm(a: &[Point3], b: &[Point3]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).sum::<f32>() / a.len() as f32 * 1000.0
}

fn srcpos(rig: &Rig) -> Vec<Point3> {
    let a = rig.skin.attributes.iter().find(|a| a.name == "_SRCPOS").unwrap();
    a.values.chunks(3).map(|c| Point3::new(c[0], c[1], c[2])).collect()
}

struct Figures {
    corr_mm: f32,
    hinge_mm: f32,
    lower_teeth_mm: f32,
}

fn figures(source: &Rig, truth: &Rig, options: &Options) -> (Figures, transfer::Output) {
    figures_with(source, truth, options, None)
}

fn figures_with(
    source: &Rig,
    truth: &Rig,
    options: &Options,
    source_work: Option<&transfer::SourceWork>,
) -> (Figures, transfer::Output) {
    let (target, target_landmarks, teeth) = open_mouthed(truth);
    let source_landmarks =
        Landmarks::from_json(&std::fs::read(ict("source_landmarks.json")).unwrap()).unwrap();
    let input = Input {
        source,
        source_landmarks: &source_landmarks,
        target: &target,
        target_landmarks: &target_landmarks,
        source_work,
    };
    let out = transfer::run(input, options, Hooks::default()).unwrap();
    let figures = Figures {
        corr_mm: mean_mm(&srcpos(&out.rig), &srcpos(truth)),
        hinge_mm: (node_origin(&out.rig, "Jaw") - node_origin(truth, "Jaw")).norm() * 1000.0,
        lower_teeth_mm: mean_mm(&object_points(&out.rig, "TeethLower"), &teeth),
    };
    (figures, out)
}

#[test]
fn issue_4_an_open_mouthed_target_is_matched_by_the_source_posed_open() {
    let source = read_rig(&ict("source_rig.glb"));
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let (posed, out) = figures(&source, &truth, &Options::default());
    let stage = &out.report.open_mouth;
    assert!(stage.ran && stage.posed, "{stage:?}");
    assert!((stage.opening - f64::from(OPENING)).abs() < 0.05, "opening read {}", stage.opening);
    assert_eq!(stage.joint.as_deref(), Some("Jaw"));
    assert!(stage.moved_objects.iter().any(|o| o == "TeethLower"), "{:?}", stage.moved_objects);
    let off = Options { match_open_mouth: false, ..Options::default() };
    let (closed, _) = figures(&source, &truth, &off);
    // Measured (off -> on): corr 1.29 -> 0.85 mm, hinge 8.26 -> 3.04, lower teeth 6.46 -> 3.70.
    assert!(posed.corr_mm < 0.95 && closed.corr_mm > 1.1, "{} / {}", posed.corr_mm, closed.corr_mm);
    assert!(
        posed.hinge_mm < 3.5 && closed.hinge_mm > 6.0,
        "{} / {}",
        posed.hinge_mm,
        closed.hinge_mm
    );
    assert!(
        posed.lower_teeth_mm < 0.75 * closed.lower_teeth_mm,
        "{} / {}",
        posed.lower_teeth_mm,
        closed.lower_teeth_mm
    );
    // The output's jaw is bound open, as the target is: its frame is turned by the pose.
    let jaw = |rig: &Rig| rig.nodes.iter().find(|n| n.name == "Jaw").unwrap().local.rotation;
    let turned = jaw(&out.rig).angle_to(&jaw(&source)).to_degrees();
    assert!((turned - stage.degrees).abs() < 1.5, "{turned} vs {}", stage.degrees);
}

#[test]
fn issue_4_a_closed_mouth_reads_closed_and_leaves_the_source_at_rest() {
    let source = read_rig(&ict("source_rig.glb"));
    let landmarks = |name: &str| Landmarks::from_json(&std::fs::read(ict(name)).unwrap()).unwrap();
    // A worker's kept work of the rig, first offered to an open-mouthed job: the posed rig
    // must leave it to the rest rig's jobs, the second of which reuses it.
    let kept = transfer::SourceWork::default();
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let (_, posed) = figures_with(&source, &truth, &Options::default(), Some(&kept));
    assert!(posed.report.open_mouth.posed && !posed.report.layers.placement_reused);
    for (round, target_name) in ["dev_permuted", "dev_decimated", "dev_units"].iter().enumerate() {
        let bytes = std::fs::read(ict(&format!("target_{target_name}.glb"))).unwrap();
        let (target, _) = gltf_io::read_target(&bytes, None, &Limits::default()).unwrap();
        let input = Input {
            source: &source,
            source_landmarks: &landmarks("source_landmarks.json"),
            target: &target,
            target_landmarks: &landmarks(&format!("target_{target_name}_landmarks.json")),
            source_work: Some(&kept),
        };
        let out = transfer::run(input, &Options::default(), Hooks::default()).unwrap();
        assert_eq!(out.report.layers.placement_reused, round > 0, "{target_name}");
        let stage = &out.report.open_mouth;
        assert!(stage.ran && !stage.posed && stage.pairs > 20, "{target_name}: {stage:?}");
        assert!(stage.opening.abs() < 0.05, "{target_name}: opening {}", stage.opening);
    }
}

#[test]
fn issue_4_a_rig_without_a_jaw_bone_poses_its_skin_and_turns_no_joint() {
    // Every skin vertex on the head bone alone: the opening cannot be a turn of any joint
    // (turning the head would not open the mouth), so only the skin is posed.
    let mut source = read_rig(&ict("source_rig.glb"));
    let weights = &mut source.skin.weights;
    let k = weights.influences_per_vertex;
    let head = source.skin.joints.iter().position(|j| source.nodes[j.0].name == "Head").unwrap();
    for v in 0..weights.n_vertices() {
        weights.joints[v * k..(v + 1) * k].fill(0);
        weights.weights[v * k..(v + 1) * k].fill(0.0);
        weights.joints[v * k] = u16::try_from(head).unwrap();
        weights.weights[v * k] = 1.0;
    }
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let (posed, out) = figures(&source, &truth, &Options::default());
    let stage = &out.report.open_mouth;
    assert!(stage.posed && stage.joint.is_none(), "{stage:?}");
    assert!(!stage.moved_objects.iter().any(|o| o == "TeethLower"), "{:?}", stage.moved_objects);
    let jaw = |rig: &Rig| rig.nodes.iter().find(|n| n.name == "Jaw").unwrap().local.rotation;
    assert!(jaw(&out.rig).angle_to(&jaw(&source)) < 1e-6);
    // The skin's correspondence gains all the same (1.29 mm unposed with the real weights).
    assert!(posed.corr_mm < 0.95, "{}", posed.corr_mm);
}

/// The output bound open, through the writer, the Khronos validator, Blender 3.4's
/// importer and the reader again: its jaw frame is turned by the pose and its bind pose
/// still reproduces the target mesh (no rest-pose warning on reading it back).
#[test]
fn issue_4_an_output_bound_open_is_valid_glb_that_reads_back_as_bound() {
    let source = read_rig(&ict("source_rig.glb"));
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let (_, out) = figures(&source, &truth, &Options::default());
    let bytes = gltf_io::write_glb(&out.rig, &serde_json::json!({})).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("open_mouth.glb");
    std::fs::write(&path, &bytes).unwrap();
    let (back, warnings) = gltf_io::read_rig(&bytes, None, &Limits::default()).unwrap();
    assert!(warnings.iter().all(|w| !w.contains("rest")), "{warnings:?}");
    let jaw = |rig: &Rig| rig.nodes.iter().find(|n| n.name == "Jaw").unwrap().local.rotation;
    assert!(jaw(&back).angle_to(&jaw(&out.rig)) < 1e-5);
    let gap = mean_mm(&back.skin.surface.positions, &out.rig.skin.surface.positions);
    assert!(gap < 1e-3, "the skin read back moved {gap} mm");
    external::require(external::validate_gltf(&path), "the output bound open");
    let expect = serde_json::json!({
        "armature_bones": ["Neck", "Head", "Jaw", "LipLower"],
        "actions": ["Talk"],
        "meshes": ["TeethLower", "TeethUpper"],
    });
    external::require(external::blender_import_check(&path, &expect), "Blender");
}

#[test]
fn issue_4_a_chosen_shape_name_the_source_lacks_is_named_in_a_warning() {
    let source = read_rig(&ict("source_rig.glb"));
    let truth = read_rig(&ict("target_dev_permuted_truth.glb"));
    let options = Options { open_mouth_shape: "mouthOpenWide".into(), ..Options::default() };
    let (_, out) = figures(&source, &truth, &options);
    assert!(!out.report.open_mouth.ran && !out.report.open_mouth.posed);
    assert!(
        out.report
            .warnings
            .iter()
            .any(|w| w.contains("\"mouthOpenWide\"") && w.contains("open_mouth")),
        "{:?}",
        out.report.warnings
    );
    // Named but for case and separators, the shape is found.
    let options = Options { open_mouth_shape: "Jaw_Open".into(), ..Options::default() };
    let (_, out) = figures(&source, &truth, &options);
    assert_eq!(out.report.open_mouth.shape.as_deref(), Some("jawOpen"));
    assert!(out.report.open_mouth.posed);
}
