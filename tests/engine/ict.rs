//! The ICT development targets: accuracy against the truth files (a regression guard),
//! and the real clients (Khronos validator, Blender 3.4) on the outputs.

use std::path::{Path, PathBuf};

use crate::external;
use crate::helpers::{ict, transfer_ict, transfer_onto};

/// The options of the straight method: the paper as printed (one stick of the landmark
/// warp, every layer through the dense TPS).
pub(crate) const STRAIGHT: &str = r#"{"refine_iterations": 0, "stick_trusted_only": false,
    "drop_landmark_outliers": false,
    "surface_layers": false, "rigid_layers": false, "relax_iterations": 0,
    "facing_correspondence": false, "mend_tears": false, "shape_mapping": "linear", "shape_smoothing_iterations": 2,
    "shape_smoothing_adaptive": false, "correspondence_smoothing_steps": 0,
    "denoise_target": false, "infer_units": false}"#;

/// The figures the default pipeline reaches (README's accuracy table), with about 3 %
/// headroom for floating-point and thread-count noise. The straight method's figures from
/// issue 2 are in the README beside them.
#[derive(Clone, Copy)]
pub(crate) struct Guard {
    pub name: &'static str,
    pub corr_mm: f64,
    pub shape_rel: f64,
    pub inner_mm: f64,
    pub eye_joint_mm: f64,
}

/// Defaults: the `refine` stage (iterated warp and projection with border matching), the
/// `relax` stage, the facing test of the correspondence, similarity shape mapping turned
/// by the skin the head carries, and surface and rigid layers, on.
const GUARDS: [Guard; 4] = [
    Guard { name: "permuted", corr_mm: 0.92, shape_rel: 0.038, inner_mm: 1.59, eye_joint_mm: 0.93 },
    Guard {
        name: "decimated",
        corr_mm: 1.60,
        shape_rel: 0.055,
        inner_mm: 2.38,
        eye_joint_mm: 1.07,
    },
    // Eye joints measured 0.426 (0.510 without `mirror_pivots`).
    Guard { name: "units", corr_mm: 1.19, shape_rel: 0.048, inner_mm: 1.19, eye_joint_mm: 0.45 },
    // Measured 5.655 / 0.1365 / 3.075 / 1.136 (without `mend_tears` 5.658 / 0.1415, without
    // `mirror_pivots` eye joints 1.195).
    Guard { name: "sparse", corr_mm: 5.85, shape_rel: 0.141, inner_mm: 3.18, eye_joint_mm: 1.19 },
];

/// [`STRAIGHT`]: the paper's method as printed, which must keep reaching issue 2's
/// figures for the straight implementation.
const STRAIGHT_GUARDS: [Guard; 4] = [
    Guard { name: "permuted", corr_mm: 2.43, shape_rel: 0.091, inner_mm: 2.25, eye_joint_mm: 1.20 },
    Guard {
        name: "decimated",
        corr_mm: 3.40,
        shape_rel: 0.094,
        inner_mm: 2.78,
        eye_joint_mm: 1.43,
    },
    Guard { name: "units", corr_mm: 2.02, shape_rel: 0.141, inner_mm: 1.55, eye_joint_mm: 0.35 },
    Guard { name: "sparse", corr_mm: 9.25, shape_rel: 0.334, inner_mm: 4.96, eye_joint_mm: 1.32 },
];

fn figure(eval: &serde_json::Value, key: &str) -> f64 {
    eval["summary"][key].as_f64().unwrap_or_else(|| panic!("eval summary has no {key}: {eval}"))
}

/// A development target's files: the target, its landmarks and its truth.
fn dev_target(name: &str) -> [PathBuf; 3] {
    ["", "_landmarks.json", "_truth.glb"].map(|suffix| {
        let ext = if suffix.is_empty() { ".glb" } else { "" };
        ict(&format!("target_dev_{name}{suffix}{ext}"))
    })
}

/// Runs every target with `options` and checks the guards; returns the reports.
fn check_guards(guards: &[Guard], options: Option<&Path>) -> Vec<serde_json::Value> {
    check_guards_on(guards, options, dev_target)
}

/// [`check_guards`] on the targets `files` names (target, landmarks, truth).
pub(crate) fn check_guards_on(
    guards: &[Guard],
    options: Option<&Path>,
    files: impl Fn(&str) -> [PathBuf; 3],
) -> Vec<serde_json::Value> {
    let dir = tempfile::tempdir().unwrap();
    let mut reports = Vec::new();
    for g in guards {
        let [target, landmarks, truth] = files(g.name);
        let run = transfer_onto(&target, &landmarks, g.name, dir.path(), options);
        assert!(run.status.success(), "transfer onto {} failed: {}", g.name, run.stderr);
        let eval = external::ict_eval(&run.output, &truth);
        if let Some(reason) = external::eval_skipped(&eval) {
            eprintln!("{reason}");
            return reports;
        }
        assert_eq!(eval["summary"]["complete"], true, "{}: missing {}", g.name, eval["missing"]);
        assert_eq!(eval["summary"]["vertex_order_ok"], true, "{}", g.name);
        let got = [
            ("corr_mean_mm", g.corr_mm),
            ("shape_rel_mean", g.shape_rel),
            ("inner_mean_mm", g.inner_mm),
            ("eye_joint_mean_mm", g.eye_joint_mm),
        ];
        for (key, limit) in got {
            let v = figure(&eval, key);
            eprintln!("{:>10} {key:>18} = {v:.4} (guard {limit})", g.name);
            assert!(v <= limit, "{}: {key} = {v} exceeds the guard {limit}", g.name);
        }
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
        assert_eq!(report["shapes"].as_array().unwrap().len(), 53);
        assert_eq!(report["influence_objects"].as_array().unwrap().len(), 9);
        if options.is_none() {
            match external::validate_gltf(&run.output) {
                Ok(()) => {}
                Err(e) if e.starts_with("skipped: ") => eprintln!("{e}"),
                Err(e) => panic!("{}: validator: {e}", g.name),
            }
        }
        reports.push(report);
    }
    reports
}

#[test]
fn issue_2_ict_targets_meet_the_accuracy_guard_and_pass_the_validator() {
    let reports = check_guards(&GUARDS, None);
    for (report, guard) in reports.iter().zip(&GUARDS) {
        // Clean landmark files lose none to the outlier screen, which measured them all.
        let landmarks = &report["landmarks"];
        assert_eq!(landmarks["outliers"], serde_json::json!([]), "{landmarks}");
        assert_eq!(
            landmarks["leave_one_out"]["count"],
            landmarks["used"].as_array().unwrap().len()
        );
        assert_eq!(landmarks["warp_folds"], 0, "{landmarks}");
        // Every used target landmark lies on the target (decimated files: the nearest
        // surface point to the identity's landmark), so none is warned about.
        let off = &landmarks["off_target"];
        assert_eq!(off["count"], landmarks["used"].as_array().unwrap().len(), "{off}");
        assert!(off["max"].as_f64().unwrap() < 1e-3, "{off}");
        // The refine stage ran and says what it did.
        let iterations = report["refine"]["iterations"].as_array().unwrap();
        assert_eq!(iterations.len(), 10, "{}", report["refine"]);
        assert!(iterations.iter().all(|it| it["border_pairs"].as_u64().unwrap() > 0));
        // The mouth loop is the source's (ICT's lip rim: 74 vertices), found by the lip
        // landmarks every file names (dev_sparse: the two corners only), and loosened.
        assert_eq!(report["refine"]["mouth_border_vertices"], 74, "{}", report["refine"]);
        assert!(iterations.iter().all(|it| {
            let mouth = it["mouth_border_pairs"].as_u64().unwrap();
            mouth > 20 && mouth < it["border_pairs"].as_u64().unwrap()
        }));
        assert!(report["refine"]["folds_straight"].is_u64());
        // The relax stage ran and evened the stuck skin out: fewer folds than the stick left.
        // Ten landmarks (dev_sparse) leave the warp uncertain: three times the rounds.
        let relax = &report["relax"];
        let rounds = if guard.name == "sparse" { 120 } else { 40 };
        assert_eq!(relax["iterations"], rounds, "{relax}");
        // The rest shape undid part of the ring distortion the stick left.
        let distortion = |key: &str| relax[key].as_f64().unwrap();
        assert!(distortion("distortion_after") < distortion("distortion_before"), "{relax}");
        // Every landmark's skin vertex was held (the ICT landmarks lie on distinct vertices).
        let landmarks = report["landmarks"]["used"].as_array().unwrap().len();
        assert_eq!(relax["pinned"].as_u64().unwrap() as usize, landmarks, "{relax}");
        // The smoothing falloff covers the pins' neighbourhoods, not the whole skin (11,248
        // vertices; 68 landmarks cover about half of it).
        assert_eq!(relax["pin_falloff"], 8, "{relax}");
        let near_pins = relax["near_pins"].as_u64().unwrap() as usize;
        assert!(near_pins > 10 * landmarks && near_pins < 11_248 * 2 / 3, "{relax}");
        assert!(relax["shift"]["mean"].as_f64().unwrap() > 0.0, "{relax}");
        assert!(
            relax["folds_after"].as_u64().unwrap() < relax["folds_before"].as_u64().unwrap(),
            "{relax}"
        );
        // The facing test moved some target vertices off the other lip or eyelid.
        assert!(
            report["correspondence"]["refaced"].as_u64().unwrap() > 0,
            "{}",
            report["correspondence"]
        );
        // The lookup surface is the stuck skin, smoothed by tenths of a millimetre.
        let offset = &report["correspondence"]["lookup_offset"];
        let mm = report["scale"]["target_per_source"].as_f64().unwrap() * 1e-3;
        assert!(offset["mean"].as_f64().unwrap() > 0.01 * mm, "{offset}");
        assert!(offset["mean"].as_f64().unwrap() < 0.2 * mm, "{offset}");
        assert!(offset["max"].as_f64().unwrap() < 5.0 * mm, "{offset}");
        // Muscle sheets are surface layers; teeth, tongue and eyeballs are rigid ones.
        for object in report["influence_objects"].as_array().unwrap() {
            let name = object["name"].as_str().unwrap();
            let expected = if name.starts_with("Muscle_") { "surface" } else { "rigid" };
            assert_eq!(object["mapping"], expected, "{name}");
        }
    }
    // The shape filter measured every target: clean meshes, so with 68 landmarks no
    // smoothing; dev_sparse's 10 landmarks leave the correspondence loose, so some.
    for (guard, report) in GUARDS.iter().zip(&reports) {
        let smoothing = &report["shape_smoothing"];
        assert_eq!(smoothing["adaptive"], true, "{smoothing}");
        assert!(smoothing["target_noise"].as_f64().unwrap() < 0.04, "{}: {smoothing}", guard.name);
        let spread = smoothing["landmark_spread"].as_f64().unwrap();
        let steps = smoothing["steps"].as_u64().unwrap();
        if guard.name == "sparse" {
            assert!(spread > 2.0 && steps > 0, "{smoothing}");
        } else {
            assert!(spread > 0.0 && spread < 0.5 && steps == 0, "{}: {smoothing}", guard.name);
        }
    }
}

#[test]
fn issue_2_straight_method_still_meets_the_issue_figures() {
    let dir = tempfile::tempdir().unwrap();
    let options = dir.path().join("straight.json");
    std::fs::write(&options, STRAIGHT).unwrap();
    let reports = check_guards(&STRAIGHT_GUARDS, Some(&options));
    for report in &reports {
        assert_eq!(report["refine"]["iterations"].as_array().unwrap().len(), 0);
        for object in report["influence_objects"].as_array().unwrap() {
            assert_eq!(object["mapping"], "warp", "{}", object["name"]);
        }
    }
}

#[test]
fn issue_2_blender_imports_armature_shape_keys_and_action() {
    let dir = tempfile::tempdir().unwrap();
    let run = transfer_ict("decimated", dir.path(), None);
    assert!(run.status.success(), "{}", run.stderr);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
    let shapes = report["shapes"].as_array().unwrap();
    let shape_names: Vec<String> =
        shapes.iter().map(|s| s["name"].as_str().unwrap().to_owned()).collect();
    // Blender must decode the (sparse) morph data, not only name the keys: each key's
    // largest offset is the shape's largest displacement (target units, world space).
    let extents: serde_json::Map<String, serde_json::Value> = shapes
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_owned(), s["target_max_displacement"].clone()))
        .collect();
    let expect = serde_json::json!({
        "armature_bones": ["Neck", "Head", "Jaw", "Eye_L", "Eye_R", "LipUpper", "LipLower",
                           "LipCorner_L", "LipCorner_R", "Brow_L", "Brow_R"],
        "shape_keys": shape_names,
        "shape_key_extents": extents,
        "actions": ["Talk"],
        "meshes": ["Face", "TeethUpper", "TeethLower", "GumsTongue", "Eyeball_L", "Eyeball_R",
                   "Muscle_Zygomaticus_L", "Muscle_Zygomaticus_R", "Muscle_Frontalis", "Muscle_OrbicularisOris"],
    });
    match external::blender_import_check(&run.output, &expect) {
        Ok(()) => {}
        Err(e) if e.starts_with("skipped: ") => eprintln!("{e}"),
        Err(e) => panic!("blender: {e}"),
    }
}

/// A coarse scan of a closed mouth, its landmarks snapped to vertices: the upper and lower
/// inner lip landmarks fall on one point. That is a warp that closes a gap, not a broken
/// landmark set: the transfer runs, says so, and stays as accurate as with the landmarks
/// apart.
#[test]
fn issue_4_coincident_target_landmarks_close_the_gap_instead_of_failing() {
    let dir = tempfile::tempdir().unwrap();
    let mut landmarks: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ict("target_dev_decimated_landmarks.json")).unwrap())
            .unwrap();
    let list = landmarks["landmarks"].as_array_mut().unwrap();
    let upper = list.iter().find(|l| l["name"] == "lip_inner_2").unwrap()["position"].clone();
    let lower = list.iter_mut().find(|l| l["name"] == "lip_inner_6").unwrap();
    lower["position"] = upper;
    let closed = dir.path().join("closed_landmarks.json");
    std::fs::write(&closed, serde_json::to_vec(&landmarks).unwrap()).unwrap();
    let guard = Guard { name: "decimated", ..GUARDS[1] };
    let reports = check_guards_on(&[guard], None, |name| {
        let [target, _, truth] = dev_target(name);
        [target, closed.clone(), truth]
    });
    for report in &reports {
        let warnings = report["warnings"].as_array().unwrap();
        assert!(
            warnings
                .iter()
                .any(|w| { w.as_str().unwrap().contains("lip_inner_2 and lip_inner_6 coincide") }),
            "{warnings:?}"
        );
    }
}

/// The jaw hinge (`rigid_layer_joints`) moves with the lower teeth it opens, whose
/// rotation is the head's (`rigid_layer_turn`): measured 2.83 / 8.02 mm from the truth's
/// hinge on dev_permuted / dev_decimated, against 4.61 / 11.95 where the dense warp
/// placed it (straight: 4.66 / 11.94). The teeth, tongue and gums turn with the head, the
/// eyeballs, pinned at their joints, keep the warp's rotation.
#[test]
fn issue_4_the_jaw_hinge_moves_with_the_lower_teeth() {
    let dir = tempfile::tempdir().unwrap();
    let off = dir.path().join("off.json");
    std::fs::write(&off, r#"{"rigid_layer_turn": false, "rigid_layer_joints": false}"#).unwrap();
    for (name, guard, warped) in [("permuted", 2.95, 4.5), ("decimated", 8.3, 11.5)] {
        let [target, landmarks, truth] = dev_target(name);
        let run = transfer_onto(&target, &landmarks, name, dir.path(), None);
        assert!(run.status.success(), "{}", run.stderr);
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
        let joints = report["layers"]["rigid_joints"].as_array().unwrap();
        assert!(joints.iter().any(|j| j == "Jaw"), "{joints:?}");
        // Stage `mirror_pivots`: the 68 landmarks hold 16 lateral pairs, and the two
        // eyeballs' pivots, no other object's, moved.
        let mirror = &report["layers"]["mirror"];
        assert_eq!(mirror["landmark_pairs"], 16, "{mirror}");
        let moved: Vec<f64> =
            mirror["moved"].as_array().unwrap().iter().map(|m| m.as_f64().unwrap()).collect();
        assert_eq!(moved.iter().filter(|&&m| m > 0.0).count(), 2, "{mirror}");
        for object in report["influence_objects"].as_array().unwrap() {
            let turned = &object["rigid_turn"]["from"];
            match object["name"].as_str().unwrap() {
                "TeethLower" | "TeethUpper" | "GumsTongue" => assert_eq!(turned, "turn"),
                "Eyeball_L" | "Eyeball_R" => assert_eq!(turned, "warp"),
                _ => assert!(turned.is_null(), "{object}"),
            }
        }
        let before =
            transfer_onto(&target, &landmarks, &format!("{name}_off"), dir.path(), Some(&off));
        assert!(before.status.success(), "{}", before.stderr);
        let eval = external::ict_eval(&run.output, &truth);
        if external::eval_skipped(&eval).is_some() {
            continue;
        }
        let jaw = figure(&eval, "jaw_joint_mm");
        let jaw_before = figure(&external::ict_eval(&before.output, &truth), "jaw_joint_mm");
        assert!(jaw < guard, "{name}: jaw {jaw} mm, guard {guard}");
        assert!(
            jaw_before > warped,
            "{name}: the warp's jaw {jaw_before} mm, expected above {warped}"
        );
    }
}

/// dev_`name`'s landmark file with the labels of each pair in `swapped` exchanged (as a
/// hurried click-through leaves them), written into `dir`.
fn landmarks_with_labels_swapped(name: &str, swapped: &[[&str; 2]], dir: &Path) -> PathBuf {
    let file = ict(&format!("target_dev_{name}_landmarks.json"));
    let mut landmarks: serde_json::Value =
        serde_json::from_slice(&std::fs::read(file).unwrap()).unwrap();
    for entry in landmarks["landmarks"].as_array_mut().unwrap() {
        for [a, b] in swapped {
            if entry["name"] == *a {
                entry["name"] = (*b).into();
            } else if entry["name"] == *b {
                entry["name"] = (*a).into();
            }
        }
    }
    let path = dir.join(format!("{name}_mislabelled_landmarks.json"));
    std::fs::write(&path, serde_json::to_vec(&landmarks).unwrap()).unwrap();
    path
}

/// The names of the landmarks a report says were left out, sorted.
fn dropped_landmarks(report: &serde_json::Value) -> Vec<String> {
    let outliers = report["landmarks"]["outliers"].as_array().unwrap();
    let mut names: Vec<String> =
        outliers.iter().map(|o| o["name"].as_str().unwrap().to_owned()).collect();
    names.sort_unstable();
    names
}

/// Two pairs of labels swapped in dev_permuted's landmark file (the middle brow points,
/// left for right; the lip corners), as a hurried click-through leaves them. Each warps
/// its region inside out; the `landmark_outliers` stage finds all four by their
/// leave-one-out errors, leaves them out, and the rig is as good as with the clean file.
/// With the stage off the same file costs the correspondence and shapes more than half.
#[test]
fn issue_4_swapped_landmark_labels_are_left_out_and_the_rig_stays_as_good() {
    let dir = tempfile::tempdir().unwrap();
    let swapped = [["brow_l_2", "brow_r_2"], ["lip_outer_00", "lip_outer_06"]];
    let mislabelled = landmarks_with_labels_swapped("permuted", &swapped, dir.path());
    let files = |name: &str| {
        let [target, _, truth] = dev_target(name);
        [target, mislabelled.clone(), truth]
    };
    let reports = check_guards_on(&[Guard { name: "permuted", ..GUARDS[0] }], None, files);
    for report in &reports {
        let mut expected: Vec<&str> = swapped.concat();
        expected.sort_unstable();
        assert_eq!(dropped_landmarks(report), expected, "{}", report["landmarks"]);
        assert_eq!(report["landmarks"]["used"].as_array().unwrap().len(), 64);
        // Without them the landmark warp no longer turns the forehead and mouth over.
        assert_eq!(report["landmarks"]["warp_folds"], 0, "{}", report["landmarks"]);
        let warnings = report["warnings"].as_array().unwrap();
        assert!(
            warnings
                .iter()
                .filter_map(|w| w.as_str())
                .any(|w| w.starts_with("landmark \"brow_l_2\" is") && w.contains("left out")),
            "{warnings:?}"
        );
    }

    // The same file with the stage off: far worse than the guard.
    let kept = dir.path().join("kept.json");
    std::fs::write(&kept, r#"{"drop_landmark_outliers": false}"#).unwrap();
    let [target, _, truth] = dev_target("permuted");
    let run = transfer_onto(&target, &mislabelled, "kept", dir.path(), Some(&kept));
    assert!(run.status.success(), "{}", run.stderr);
    let eval = external::ict_eval(&run.output, &truth);
    if let Some(reason) = external::eval_skipped(&eval) {
        eprintln!("{reason}");
        return;
    }
    let (corr, shape) = (figure(&eval, "corr_mean_mm"), figure(&eval, "shape_rel_mean"));
    eprintln!("swapped labels kept: corr {corr:.3} mm, shape {shape:.4}");
    assert!(corr > 2.0 * GUARDS[0].corr_mm && shape > 2.0 * GUARDS[0].shape_rel, "{corr} {shape}");
}

/// dev_sparse's ten landmarks with two labels swapped (`eye_l_0`, the left eye's inner
/// corner, with `eye_r_3`, the right eye's): too few for the leave-one-out screen to see
/// (each prediction is an extrapolation), but the landmark warp folds the skin between
/// the eyes, and exchanging the two unfolds it. Both are left out and the rig meets the
/// clean file's guard; kept, the eye joints are more than twice as far off.
#[test]
fn issue_4_a_swapped_pair_among_ten_landmarks_is_found_by_the_folds_it_makes() {
    let dir = tempfile::tempdir().unwrap();
    let mislabelled =
        landmarks_with_labels_swapped("sparse", &[["eye_l_0", "eye_r_3"]], dir.path());
    let files = |name: &str| {
        let [target, _, truth] = dev_target(name);
        [target, mislabelled.clone(), truth]
    };
    let reports = check_guards_on(&[Guard { name: "sparse", ..GUARDS[3] }], None, files);
    for report in &reports {
        assert_eq!(dropped_landmarks(report), ["eye_l_0", "eye_r_3"], "{}", report["landmarks"]);
        let outliers = report["landmarks"]["outliers"].as_array().unwrap();
        assert!(outliers.iter().all(|o| o["reason"] == "swapped"), "{}", report["landmarks"]);
        assert_eq!(report["landmarks"]["warp_folds"], 0, "{}", report["landmarks"]);
    }

    let kept = dir.path().join("kept.json");
    std::fs::write(&kept, r#"{"drop_landmark_outliers": false}"#).unwrap();
    let [target, _, truth] = dev_target("sparse");
    let run = transfer_onto(&target, &mislabelled, "kept", dir.path(), Some(&kept));
    assert!(run.status.success(), "{}", run.stderr);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
    assert!(report["landmarks"]["warp_folds"].as_u64().unwrap() > 100, "{}", report["landmarks"]);
    let eval = external::ict_eval(&run.output, &truth);
    if let Some(reason) = external::eval_skipped(&eval) {
        eprintln!("{reason}");
        return;
    }
    let eye = figure(&eval, "eye_joint_mean_mm");
    eprintln!("swapped sparse labels kept: eye joints {eye:.3} mm");
    assert!(eye > 2.0 * GUARDS[3].eye_joint_mm, "{eye}");
}

/// `dev_decimated` as a Wavefront OBJ whose faces wind inward (the other convention):
/// the orientation vote finds it, the pipeline matches against the reversed winding and
/// meets the decimated guards; the output keeps the faces as given.
#[test]
fn issue_4_a_target_wound_inside_out_is_matched_the_right_way_round() {
    use rigtransfer::gltf_io::{Limits, read_target};
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(ict("target_dev_decimated.glb")).unwrap();
    let (surface, _) = read_target(&bytes, None, &Limits::default()).unwrap();
    let reversed: Vec<[u32; 3]> = surface.triangles.iter().map(|&[a, b, c]| [a, c, b]).collect();
    let inward = dir.path().join("inward.obj");
    std::fs::write(&inward, face_obj(&surface.positions, &reversed)).unwrap();
    let guard = Guard { name: "decimated", ..GUARDS[1] };
    let reports = check_guards_on(&[guard], None, |name| {
        let [_, landmarks, truth] = dev_target(name);
        [inward.clone(), landmarks, truth]
    });
    for report in &reports {
        assert_eq!(report["orientation"]["flipped"], true, "{}", report["orientation"]);
        let warnings = report["warnings"].as_array().unwrap();
        assert!(warnings.iter().any(|w| w.as_str().unwrap().contains("wind inward")));
    }
    // The plain target is not flipped.
    let run = transfer_ict("decimated", dir.path(), None);
    let plain: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
    assert_eq!(plain["orientation"]["flipped"], false, "{}", plain["orientation"]);
    assert!(
        plain["orientation"]["facing"].as_u64().unwrap()
            > 10 * plain["orientation"]["facing_away"].as_u64().unwrap()
    );
}

/// `dev_permuted` closed: each border loop (neck, mouth, eyes) capped by a fan from one of
/// its vertices, no vertex added, as a watertight scan or a capped bust would come. With no
/// open border the source's neck cut is paired with the target's creases (the seam of the
/// cap), which keeps the back of the head where the open target puts it.
#[test]
fn issue_4_a_closed_target_pairs_the_neck_cut_with_its_creases() {
    use rigtransfer::gltf_io::{Limits, read_target};
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(ict("target_dev_permuted.glb")).unwrap();
    let (surface, _) = read_target(&bytes, None, &Limits::default()).unwrap();
    let mut triangles = surface.triangles.clone();
    triangles.extend(caps(&surface.triangles));
    let closed = dir.path().join("closed.obj");
    std::fs::write(&closed, face_obj(&surface.positions, &triangles)).unwrap();
    let files = |name: &str| {
        let [_, landmarks, truth] = dev_target(name);
        [closed.clone(), landmarks, truth]
    };
    // Measured 0.908 / 0.0455 / 1.631 / 1.247 (the open target: 0.887 / 0.0367 / 1.539 /
    // 0.899; the caps join the lips, so shape smoothing on the target blends across the
    // mouth).
    let guard = Guard {
        name: "permuted",
        corr_mm: 0.94,
        shape_rel: 0.047,
        inner_mm: 1.68,
        eye_joint_mm: 1.28,
    };
    for report in check_guards_on(&[guard], None, files) {
        assert_eq!(report["refine"]["target_border"], "creases", "{}", report["refine"]);
        // Only the neck cut's 54 vertices are paired, each refit.
        let iterations = report["refine"]["iterations"].as_array().unwrap();
        assert!(
            iterations.iter().all(|it| (40..=54).contains(&it["border_pairs"].as_u64().unwrap()))
        );
    }
    // Without the creases the cut is left where the landmark warp puts it (measured 1.235).
    let options = dir.path().join("no-creases.json");
    std::fs::write(&options, r#"{"match_creases": false}"#).unwrap();
    let [target, landmarks, truth] = files("permuted");
    let run = transfer_onto(&target, &landmarks, "permuted", dir.path(), Some(&options));
    assert!(run.status.success(), "{}", run.stderr);
    let eval = external::ict_eval(&run.output, &truth);
    if external::eval_skipped(&eval).is_none() {
        let corr = figure(&eval, "corr_mean_mm");
        assert!(corr > 1.1, "without the creases corr = {corr}, expected above 1.1 mm");
    }
}

/// `dev_decimated` as a voxel remesher's closed shell: its surface, a second sheet 3 mm
/// under it along the vertex normals facing in, and a strip joining their borders. The
/// warped skin lies partly under the outer sheet, where the inner one is nearest and faces
/// away; stage `compatible_matches` matches those samples to the outer sheet instead of
/// leaving them out of the refits.
#[test]
fn issue_4_on_a_closed_shell_refine_matches_the_outer_sheet() {
    let dir = tempfile::tempdir().unwrap();
    let shell = dir.path().join("shell.obj");
    std::fs::write(&shell, thin_shell_obj(&ict("target_dev_decimated.glb"), 0.003)).unwrap();
    let [_, landmarks, truth] = dev_target("decimated");
    // The shell's outer sheet is the target's vertices, in order; ict_eval finds them by
    // position among the inner sheet's.
    let run_shell = |options: &str| {
        let path = dir.path().join("options.json");
        std::fs::write(&path, options).unwrap();
        let run = transfer_onto(&shell, &landmarks, "decimated", dir.path(), Some(&path));
        assert!(run.status.success(), "{}", run.stderr);
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
        let eval = external::ict_eval(&run.output, &truth);
        let figures = external::eval_skipped(&eval).is_none().then(|| {
            assert_eq!(eval["summary"]["complete"], true, "missing {}", eval["missing"]);
            assert_eq!(eval["matched_by_position"], 1.0, "{}", eval["warnings"]);
            ["corr_mean_mm", "shape_rel_mean", "inner_mean_mm", "eye_joint_mean_mm"]
                .map(|key| figure(&eval, key))
        });
        eprintln!("  shell {options}: corr / shape / inner / eye {figures:?}");
        (report["refine"].clone(), figures)
    };
    let (refine, figures) = run_shell("{}");
    assert_eq!(refine["compatible_matches"], true, "{refine}");
    let iterations = refine["iterations"].as_array().unwrap();
    let compatible: u64 = iterations.iter().map(|it| it["compatible"].as_u64().unwrap()).sum();
    assert!(compatible > 0, "no sample was matched to the outer sheet: {refine}");
    let last = iterations.last().unwrap();
    assert!(last["rejected_normal"].as_u64().unwrap() < 10, "{last}");
    // Measured 1.700 / 0.0549 / 2.469 / 1.393 (the open target: 1.545 / 0.0531 / 2.307 /
    // 1.037; without the stage 1.767 / 0.0560 / 2.348 / 1.377; with neither this stage nor
    // `match_rims` 2.422 / 0.0560 / 2.328 / 1.451).
    assert_eq!(refine["target_border"], "rim", "{refine}");
    if let Some(figures) = figures {
        for (got, guard) in figures.iter().zip([1.80, 0.057, 2.55, 1.45]) {
            assert!(*got <= guard, "shell figures {figures:?}, guards 1.80 / 0.057 / 2.55 / 1.45");
        }
    }
    // Without the stage the refits leave a fifth of the samples out (measured 29 of 150 in
    // the last) and the correspondence is worse.
    let (refine, figures) = run_shell(r#"{"compatible_matches": "off"}"#);
    assert_eq!(refine["compatible_matches"], false);
    let last = refine["iterations"].as_array().unwrap().last().unwrap().clone();
    assert!(last["rejected_normal"].as_u64().unwrap() > 20, "{last}");
    if let Some([corr, ..]) = figures {
        assert!(corr > 1.74, "without compatible matches corr = {corr}, expected above 1.74 mm");
    }
    // An open target does not run the stage.
    let open = transfer_ict("decimated", dir.path(), None);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&open.report).unwrap()).unwrap();
    assert_eq!(report["refine"]["compatible_matches"], false);
}

/// An OBJ of the target at `path` made a closed shell `thickness` thick (target units):
/// the surface, a copy moved `thickness` inwards along the area-weighted vertex normals
/// and wound the other way, and a strip of two triangles per border edge joining them.
fn thin_shell_obj(path: &Path, thickness: f32) -> String {
    use rigtransfer::geometry::mesh::TriMesh;
    use rigtransfer::gltf_io::{Limits, read_target};
    let (surface, _) =
        read_target(&std::fs::read(path).unwrap(), None, &Limits::default()).unwrap();
    let mesh = TriMesh::new(surface.positions.clone(), surface.triangles.clone()).unwrap();
    let normals = mesh.vertex_normals();
    let n = surface.positions.len() as u32;
    let mut positions = surface.positions.clone();
    positions.extend(surface.positions.iter().zip(&normals).map(|(p, v)| p - v * thickness));
    let mut triangles = surface.triangles.clone();
    triangles.extend(surface.triangles.iter().map(|t| [t[0] + n, t[2] + n, t[1] + n]));
    for [a, b] in border_edges(&surface.triangles) {
        triangles.push([b, a, a + n]);
        triangles.push([b, a + n, b + n]);
    }
    face_obj(&positions, &triangles)
}

/// An OBJ text of one object `Face` with these vertices and triangles.
fn face_obj(positions: &[rigtransfer::geometry::math::Point3], triangles: &[[u32; 3]]) -> String {
    let mut obj = String::from("o Face\n");
    for p in positions {
        obj.push_str(&format!("v {} {} {}\n", p.x, p.y, p.z));
    }
    for [a, b, c] in triangles {
        obj.push_str(&format!("f {} {} {}\n", a + 1, b + 1, c + 1));
    }
    obj
}

/// The border edges of `triangles` (used by one triangle), as that triangle walks them.
fn border_edges(triangles: &[[u32; 3]]) -> Vec<[u32; 2]> {
    use std::collections::HashMap;
    let mut count: HashMap<(u32, u32), usize> = HashMap::new();
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    triangles
        .iter()
        .flat_map(|t| (0..3).map(move |k| [t[k], t[(k + 1) % 3]]))
        .filter(|&[a, b]| count[&(a.min(b), a.max(b))] == 1)
        .collect()
}

/// Fans (from each loop's first vertex) closing every border loop of `triangles`, wound
/// as the surface is.
fn caps(triangles: &[[u32; 3]]) -> Vec<[u32; 3]> {
    // A border edge a → b of the surface is walked b → a by the cap.
    let next: std::collections::HashMap<u32, u32> =
        border_edges(triangles).into_iter().map(|[a, b]| (b, a)).collect();
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    let mut seen = std::collections::HashSet::new();
    let mut fans = Vec::new();
    for start in starts {
        if seen.contains(&start) {
            continue;
        }
        let mut ring = vec![start];
        seen.insert(start);
        let mut v = next[&start];
        while v != start {
            ring.push(v);
            seen.insert(v);
            v = next[&v];
        }
        fans.extend((1..ring.len() - 1).map(|k| [ring[0], ring[k], ring[k + 1]]));
    }
    fans
}
