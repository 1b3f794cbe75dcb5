//! The ICT development data: every fact the data README states about the files.

use std::collections::BTreeSet;
use std::sync::OnceLock;

use rigtransfer::geometry::math::Point3;
use rigtransfer::gltf_io::{Limits, read_target};
use rigtransfer::rig::{AttributeKind, NodeId, Property, Rig};

use crate::{ict_bytes, ict_path, read_ok};

/// The source rig, read once for all tests of this file.
pub fn source() -> &'static (Rig, Vec<String>) {
    static SOURCE: OnceLock<(Rig, Vec<String>)> = OnceLock::new();
    SOURCE.get_or_init(|| read_ok(&ict_bytes(ict_path!("source_rig.glb"))))
}

fn parent_name(rig: &Rig, node: NodeId) -> Option<&str> {
    rig.nodes[node.0].parent.map(|p| rig.nodes[p.0].name.as_str())
}

#[test]
fn source_reads_without_warnings() {
    let (_, warnings) = source();
    assert!(warnings.is_empty(), "{warnings:#?}");
}

#[test]
fn source_skin_has_the_readme_topology() {
    let (rig, _) = source();
    let skin = &rig.skin;
    assert_eq!(rig.nodes[skin.node.0].name, "Face");
    assert_eq!(skin.n_vertices(), 11_248);
    assert_eq!(skin.surface.triangles.len(), 22_288);
    assert_eq!(skin.surface.normals.as_ref().map(Vec::len), Some(11_248));
    assert!(skin.surface.passthrough.is_empty(), "no UVs in the source");
    assert_eq!(skin.weights.influences_per_vertex, 4);
}

#[test]
fn source_has_53_named_shapes_with_normals() {
    let (rig, _) = source();
    let shapes = &rig.skin.shapes;
    assert_eq!(shapes.len(), 53);
    let names: BTreeSet<&str> = shapes.iter().map(|s| s.name.as_str()).collect();
    for name in ["jawOpen", "browDown_L", "noseSneer_R", "eyeBlink_L", "mouthSmile_R"] {
        assert!(names.contains(name), "missing shape {name}");
    }
    assert_eq!(names.len(), 53, "shape names are distinct");
    assert!(shapes.iter().all(|s| s.normal_deltas.is_some()));
    assert_eq!(rig.skin.default_shape_weights.len(), 53);
    let jaw = shapes.iter().find(|s| s.name == "jawOpen").expect("jawOpen");
    let max_delta = jaw.position_deltas.iter().map(|d| d.norm()).fold(0.0, f32::max);
    assert!(
        max_delta > 0.005 && max_delta < 0.1,
        "jawOpen moves the chin by centimetres, got {max_delta} m"
    );
}

#[test]
fn source_has_the_readme_joints_and_hierarchy() {
    let (rig, _) = source();
    let joint_names: Vec<&str> =
        rig.skin.joints.iter().map(|j| rig.nodes[j.0].name.as_str()).collect();
    let expected: BTreeSet<&str> = [
        "Neck",
        "Head",
        "Jaw",
        "Eye_L",
        "Eye_R",
        "LipUpper",
        "LipCorner_L",
        "LipCorner_R",
        "Brow_L",
        "Brow_R",
        "LipLower",
    ]
    .into();
    assert_eq!(joint_names.len(), 11);
    assert_eq!(joint_names.iter().copied().collect::<BTreeSet<_>>(), expected);
    let joint = |name: &str| rig.node_named(name).expect("joint exists");
    assert_eq!(
        parent_name(rig, joint("Neck")),
        Some("FaceRig"),
        "Neck is the root joint, under the armature"
    );
    assert_eq!(parent_name(rig, joint("Head")), Some("Neck"));
    for child in
        ["Jaw", "Eye_L", "Eye_R", "LipUpper", "LipCorner_L", "LipCorner_R", "Brow_L", "Brow_R"]
    {
        assert_eq!(parent_name(rig, joint(child)), Some("Head"), "{child}");
    }
    assert_eq!(parent_name(rig, joint("LipLower")), Some("Jaw"));
    assert_eq!(parent_name(rig, rig.skin.node), Some("FaceRig"));
}

#[test]
fn source_eye_joints_sit_at_the_sclera_centres() {
    let (rig, _) = source();
    let world = rig.world_matrices();
    for (name, x_mm) in [("Eye_L", 31.16), ("Eye_R", -31.16)] {
        let m = world[rig.node_named(name).expect("eye").0];
        let mm = [m[(0, 3)] * 1000.0, m[(1, 3)] * 1000.0, m[(2, 3)] * 1000.0];
        let expected = [x_mm, 36.02, 79.82];
        for c in 0..3 {
            assert!((mm[c] - expected[c]).abs() < 0.01, "{name}: {mm:?} vs {expected:?} mm");
        }
    }
}

#[test]
fn source_weights_match_the_readme_table() {
    let (rig, _) = source();
    let w = &rig.skin.weights;
    let mut over_half = vec![0usize; rig.skin.joints.len()];
    for v in 0..rig.skin.n_vertices() {
        for (joint, weight) in w.vertex(v) {
            if weight > 0.5 {
                over_half[usize::from(joint)] += 1;
            }
        }
        let sum: f32 = w.vertex(v).map(|(_, x)| x).sum();
        assert!((sum - 1.0).abs() < 1e-5, "vertex {v} sums to {sum}");
    }
    let count = |name: &str| {
        let node = rig.node_named(name).expect("joint");
        over_half[rig.skin.joints.iter().position(|&j| j == node).expect("is a joint")]
    };
    for (name, n) in [
        ("Head", 8735),
        ("Neck", 1029),
        ("Jaw", 823),
        ("LipCorner_L", 123),
        ("LipCorner_R", 123),
        ("LipUpper", 78),
        ("Brow_L", 46),
        ("Brow_R", 46),
        ("LipLower", 45),
        ("Eye_L", 0),
        ("Eye_R", 0),
    ] {
        assert_eq!(count(name), n, "vertices with weight > 0.5 on {name}");
    }
}

#[test]
fn source_custom_attributes_are_classified() {
    let (rig, _) = source();
    let attr = |name: &str| {
        rig.skin.attributes.iter().find(|a| a.name == name).expect("attribute present")
    };
    let region = attr("_REGION");
    assert_eq!((region.kind, region.components), (AttributeKind::Label, 1));
    let label_at = |v: usize| region.values[v];
    assert!((0..=6705).all(|v| label_at(v) == 0.0));
    assert!((6706..=9408).all(|v| label_at(v) == 1.0));
    assert!((9409..11_248).all(|v| label_at(v) == 2.0));
    let srcpos = attr("_SRCPOS");
    assert_eq!((srcpos.kind, srcpos.components), (AttributeKind::Continuous, 3));
}

#[test]
fn source_srcpos_equals_the_scene_positions() {
    let (rig, _) = source();
    let srcpos = rig.skin.attributes.iter().find(|a| a.name == "_SRCPOS").expect("_SRCPOS");
    for (v, p) in rig.skin.surface.positions.iter().enumerate() {
        let s = &srcpos.values[3 * v..3 * v + 3];
        let d = (p - Point3::new(s[0], s[1], s[2])).norm();
        assert!(d <= 1e-6, "vertex {v}: |_SRCPOS - position| = {d}");
    }
}

#[test]
fn source_has_the_nine_influence_objects() {
    let (rig, _) = source();
    let names: BTreeSet<&str> =
        rig.influences.iter().map(|i| rig.nodes[i.node.0].name.as_str()).collect();
    let expected: BTreeSet<&str> = [
        "TeethUpper",
        "TeethLower",
        "GumsTongue",
        "Eyeball_L",
        "Eyeball_R",
        "Muscle_Zygomaticus_L",
        "Muscle_Zygomaticus_R",
        "Muscle_Frontalis",
        "Muscle_OrbicularisOris",
    ]
    .into();
    assert_eq!(names, expected);
    let parent_of = |name: &str| parent_name(rig, rig.node_named(name).expect("node"));
    assert_eq!(parent_of("TeethLower"), Some("Jaw"));
    assert_eq!(parent_of("Eyeball_L"), Some("Eye_L"));
    assert_eq!(parent_of("Muscle_Frontalis"), Some("Head"));
    assert!(
        rig.influences
            .iter()
            .all(|i| i.n_vertices() > 0 && i.primitives.iter().all(|p| p.normals.is_some()))
    );
}

#[test]
fn source_muscles_sit_four_mm_inside_the_skin() {
    // The README: each muscle is a patch of skin triangles offset 4 mm inward. Baking the
    // node chain must put them there in scene space.
    let (rig, _) = source();
    let skin = &rig.skin.surface.positions;
    let muscle = rig
        .influences
        .iter()
        .find(|i| rig.nodes[i.node.0].name == "Muscle_Frontalis")
        .expect("muscle");
    for p in muscle.primitives[0].positions.iter().step_by(37) {
        let nearest = skin.iter().map(|s| (s - p).norm()).fold(f32::INFINITY, f32::min);
        assert!((nearest - 0.004).abs() < 1e-4, "muscle vertex {p:?} is {nearest} m from the skin");
    }
}

#[test]
fn source_talk_clip_lasts_two_seconds() {
    let (rig, _) = source();
    assert_eq!(rig.clips.len(), 1);
    let talk = &rig.clips[0];
    assert_eq!(talk.name, "Talk");
    let end = talk.channels.iter().flat_map(|c| c.times.last().copied()).fold(0.0, f32::max);
    assert!((end - 2.0).abs() <= 1.0 / 24.0, "Talk ends at {end} s");
    let weights: Vec<_> =
        talk.channels.iter().filter(|c| c.property == Property::Weights).collect();
    assert_eq!(weights.len(), 1, "one morph-weight channel, on the skin");
    assert_eq!(weights[0].node, rig.skin.node);
    assert_eq!(weights[0].values.len(), weights[0].times.len() * 53);
    let jaw = rig.node_named("Jaw").expect("Jaw");
    assert!(talk.channels.iter().any(|c| c.node == jaw && c.property == Property::Rotation));
}

#[test]
fn dev_targets_have_the_readme_vertex_counts() {
    let targets: [(&str, &str, usize); 4] = [
        ("dev_permuted", ict_path!("target_dev_permuted.glb"), 11_248),
        ("dev_decimated", ict_path!("target_dev_decimated.glb"), 4_534),
        ("dev_units", ict_path!("target_dev_units.glb"), 11_248),
        ("dev_sparse", ict_path!("target_dev_sparse.glb"), 6_778),
    ];
    for (name, path, n_vertices) in targets {
        let (surface, warnings) = read_target(&ict_bytes(path), None, &Limits::default())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(warnings.is_empty(), "{name}: {warnings:?}");
        assert_eq!(surface.name, "Face", "{name}");
        assert_eq!(surface.positions.len(), n_vertices, "{name}");
        assert!(!surface.triangles.is_empty(), "{name}");
        assert_eq!(surface.normals.as_ref().map(Vec::len), Some(n_vertices), "{name}");
    }
}

#[test]
fn dev_units_target_is_in_centimetres() {
    let (surface, _) = read_target(
        &ict_bytes(ict_path!("target_dev_units.glb")),
        Some("Face"),
        &Limits::default(),
    )
    .expect("readable");
    let height = surface.positions.iter().map(|p| p.y).fold(f32::NEG_INFINITY, f32::max)
        - surface.positions.iter().map(|p| p.y).fold(f32::INFINITY, f32::min);
    assert!(height > 20.0 && height < 50.0, "a head in centimetres, got {height}");
}

#[test]
fn truth_files_are_readable_as_rigs() {
    // The truth files are transfer outputs: a skin with the 11 joints and 53 shapes.
    let (rig, _) = read_ok(&ict_bytes(ict_path!("target_dev_decimated_truth.glb")));
    assert_eq!(rig.skin.n_vertices(), 4_534);
    assert_eq!(rig.skin.shapes.len(), 53);
    assert_eq!(rig.skin.joints.len(), 11);
}

#[test]
fn a_skin_packed_with_its_dequantization_in_the_inverse_binds_is_read_at_its_true_size() {
    let (original, _) = source();
    let (packed, step) = crate::gltfpack::source_packed_as_gltfpack_packs_a_skin(&ict_bytes(
        ict_path!("source_rig.glb"),
    ));
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("packed_source.glb");
    std::fs::write(&path, &packed).expect("writable temp dir");
    crate::external::require(crate::external::validate_gltf(&path), "the packed source");
    let (rig, warnings) = read_ok(&packed);
    assert!(warnings.iter().all(|w| !w.contains("differs from the node chain")), "{warnings:?}");
    for mesh in ["\"Face\"", "\"TeethLower\""] {
        assert!(
            warnings.iter().any(|w| w.contains(mesh) && w.contains("inverse bind matrices")),
            "{mesh}: {warnings:?}"
        );
    }
    let pairs = rig.skin.surface.positions.iter().zip(&original.skin.surface.positions);
    let worst = pairs.map(|(p, q)| (p - q).norm()).fold(0.0, f32::max);
    assert!(worst <= step, "vertices {worst} m from the float source's (step {step})");
    // The skinned lower teeth, an influence object, where their node chain put them in the
    // float source: within one step of their own quantization (a 5 cm object: under 1 µm).
    let teeth = |rig: &Rig| {
        let object =
            rig.influences.iter().find(|o| o.mesh_name == "TeethLower").expect("TeethLower");
        object.primitives[0].positions.clone()
    };
    let (packed_teeth, float_teeth) = (teeth(&rig), teeth(original));
    assert_eq!(packed_teeth.len(), float_teeth.len());
    let worst =
        packed_teeth.iter().zip(&float_teeth).map(|(p, q)| (p - q).norm()).fold(0.0, f32::max);
    assert!(worst < 1e-6, "lower teeth {worst} m from the float source's");
    for (a, b) in rig.skin.shapes.iter().zip(&original.skin.shapes) {
        let off = a.position_deltas.iter().zip(&b.position_deltas).map(|(p, q)| (p - q).norm());
        let off = off.fold(0.0, f32::max);
        assert!(off <= 1e-7, "shape {}: deltas off by {off} m", a.name);
    }
    let normals = rig.skin.surface.normals.as_ref().zip(original.skin.surface.normals.as_ref());
    let (n, m) = normals.expect("both have normals");
    assert!(n.iter().zip(m).all(|(a, b)| (a - b).norm() < 1e-5));
    // Written back, the bind pose agrees with the node chain again.
    let glb = rigtransfer::gltf_io::write_glb(&rig, &serde_json::json!({})).expect("writable");
    let (again, warnings) = read_ok(&glb);
    assert!(warnings.is_empty(), "{warnings:?}");
    let pairs = again.skin.surface.positions.iter().zip(&rig.skin.surface.positions);
    assert!(pairs.map(|(p, q)| (p - q).norm()).fold(0.0, f32::max) < 1e-6);
}
