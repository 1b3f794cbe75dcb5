//! Targets of kinds the method was not tuned on, derived from the development truth files
//! by `tests/tools/make_unseen_targets.py` (see its table): a cropped front scan, a noisy
//! scan, millimetres in an oblique pose, a dense (45k) subdivision, a doubled caricature
//! with 12 landmarks, a voxel remesh (vertex clustering, non-manifold in places), a
//! face-only mask in turned centimetres, a mesh split along UV seams as a textured
//! asset's exporter writes it and a scan with seven holes inside its surface (the crown,
//! under the chin, behind the ears, the nostrils, a cheek). Each has an exact truth file,
//! so the same
//! evaluator scores it. Two of Blender's voxel remeshes (`tests/tools/make_voxel_targets.py`,
//! closed shells) have their own test.

use std::path::{Path, PathBuf};

use crate::external;
use crate::ict::{Guard, check_guards_on};

/// The default pipeline's figures (README's table), with about 3 % headroom.
const GUARDS: [Guard; 9] = [
    Guard { name: "cropped", corr_mm: 1.20, shape_rel: 0.055, inner_mm: 2.40, eye_joint_mm: 1.19 },
    // Measured 0.985 / 0.0504 / 1.601 / 0.928 (without `mend_tears` 0.0533; without
    // `denoise_target` too 1.088 / 0.0575 / 1.659 / 0.987); straight 2.50 / 0.103 / 2.23 / 1.22.
    Guard { name: "noisy", corr_mm: 1.02, shape_rel: 0.052, inner_mm: 1.65, eye_joint_mm: 0.96 },
    Guard { name: "oblique", corr_mm: 1.60, shape_rel: 0.055, inner_mm: 2.38, eye_joint_mm: 1.07 },
    Guard { name: "dense", corr_mm: 0.92, shape_rel: 0.038, inner_mm: 1.59, eye_joint_mm: 0.94 },
    // Measured 1.198 / 0.0409 / 1.743 / 1.237 (1.811 with `surface_layer_anchor: nearest`,
    // 1.872 also with `rigid_layer_scale: warp`; with `skin_laplacian: uniform` 1.208 /
    // 0.0412 / 1.868 / 1.237; 5 faces rewound; without the pin falloff
    // in relax 1.207 / 0.0409 / 1.864 / 1.237; with the mouth's border
    // pairs as tight as the rest 1.217 / 0.0447 / 1.920 / 1.259 before the rest shape in
    // relax; with the border not held in relax 1.208 / 0.0407 / 1.820 / 1.237, also
    // before it; with `relax_rest_shape: 0` 1.209 / 0.0408 / 1.868 / 1.237).
    Guard { name: "remeshed", corr_mm: 1.25, shape_rel: 0.042, inner_mm: 1.80, eye_joint_mm: 1.28 },
    // Measured 0.887 / 0.0371 / 1.539 / 0.899 (dev_permuted, not split: 0.887 / 0.0367);
    // straight 2.336 / 0.0897 / 2.179 / 1.163.
    Guard { name: "seams", corr_mm: 0.92, shape_rel: 0.039, inner_mm: 1.59, eye_joint_mm: 0.93 },
    // Measured 0.617 / 0.0401 / 1.003 / 0.646; straight 1.242 / 0.137 / 3.47 / 1.67.
    Guard { name: "facemask", corr_mm: 0.64, shape_rel: 0.042, inner_mm: 1.04, eye_joint_mm: 0.67 },
    // Measured 0.839 / 0.0368 / 1.508 / 0.890 (dev_permuted whole: 0.887 / 0.0367 / 1.539 /
    // 0.899); straight 2.419 / 0.0888 / 2.166 / 1.183.
    Guard { name: "holed", corr_mm: 0.87, shape_rel: 0.038, inner_mm: 1.55, eye_joint_mm: 0.92 },
    // Measured 1.918 / 0.0845 / 2.908 / 1.932 (without `mend_tears` 0.0856).
    Guard {
        name: "caricature12",
        corr_mm: 1.98,
        shape_rel: 0.087,
        inner_mm: 3.00,
        eye_joint_mm: 1.99,
    },
];

/// The target, landmarks and truth the builder scripts write for `name` into `dir`.
fn unseen_files(dir: &Path, name: &str) -> [PathBuf; 3] {
    ["glb", "landmarks.json", "truth.glb"].map(|suffix| {
        let sep = if suffix == "glb" { "." } else { "_" };
        dir.join(format!("target_unseen_{name}{sep}{suffix}"))
    })
}

#[test]
fn issue_4_unseen_kinds_of_target_meet_their_guards() {
    let dir = tempfile::tempdir().unwrap();
    if let Err(skip) = external::make_unseen_targets(dir.path()) {
        eprintln!("{skip}");
        return;
    }
    let files = |name: &str| unseen_files(dir.path(), name);
    let reports = check_guards_on(&GUARDS, None, files);
    for (guard, report) in GUARDS.iter().zip(&reports) {
        let n_matches = |key: &str| -> u64 {
            report["refine"]["iterations"]
                .as_array()
                .unwrap()
                .iter()
                .map(|it| it[key].as_u64().unwrap())
                .sum()
        };
        // A scan's cut is a target border: matches onto it are refused.
        if guard.name == "cropped" || guard.name == "facemask" {
            assert!(n_matches("rejected_border") > 0, "{}", report["refine"]);
        }
        // So are a scan's holes: 117 refused over ten refits, against the 30 that
        // dev_permuted's own openings refuse.
        if guard.name == "holed" {
            assert!(n_matches("rejected_border") > 60, "{}", report["refine"]);
        }
        // A UV seam is not: its copies are one surface point, so the seams refuse no more
        // matches than dev_permuted's own border does (30 over ten refits; 35 when the
        // seams counted as border).
        if guard.name == "seams" {
            assert!(n_matches("rejected_border") <= 32, "{}", report["refine"]);
        }
        assert!(n_matches("trusted") > 0, "{}", guard.name);
        // A crop, a face mask and holes leave part of the source without target surface
        // near it (cropped: 2,034 skin vertices, holed: 110), and the report says so;
        // complete targets leave none. No target here covers more than the source.
        let far = report["stick"]["kept_too_far"].as_u64().unwrap();
        let warned = report["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().contains("found no target surface"));
        if matches!(guard.name, "cropped" | "facemask" | "holed") {
            assert!(far > 50 && warned, "{}: {far} far, warned {warned}", guard.name);
        } else {
            assert!(far == 0 && !warned, "{}: {far} far, warned {warned}", guard.name);
        }
        assert_eq!(report["correspondence"]["beyond_source"]["count"], 0, "{}", guard.name);
        // The shape filter smooths the noisy scan and the 12-landmark caricature, whose
        // correspondence is uncertain, and leaves the clean, well-landmarked kinds sharp.
        let smoothing = &report["shape_smoothing"];
        let steps = smoothing["steps"].as_u64().unwrap();
        match guard.name {
            "noisy" => assert!(
                smoothing["target_noise"].as_f64().unwrap() > 0.06 && steps > 0,
                "{smoothing}"
            ),
            "caricature12" => assert!(
                smoothing["landmark_spread"].as_f64().unwrap() > 1.2 && steps > 0,
                "{smoothing}"
            ),
            _ => assert_eq!(steps, 0, "{}: {smoothing}", guard.name),
        }
        // The noise filter runs on the noisy scan alone (its border along itself).
        let denoise = &report["denoise"];
        let iterations = denoise["iterations"].as_u64().unwrap();
        if guard.name == "noisy" {
            assert!(iterations == 2 && denoise["along_border"].as_u64().unwrap() > 0, "{denoise}");
        } else {
            assert_eq!(iterations, 0, "{}: {denoise}", guard.name);
        }
        // A few noisy vertices land on the other lip and are mended; the remesh's fused lip
        // seam has candidates whose neighbours lie on both lips, and none is moved.
        let tears = &report["correspondence"]["tears"];
        match guard.name {
            "noisy" => assert!(tears["mended"].as_u64().unwrap() > 0, "{tears}"),
            "remeshed" => {
                assert!(tears["candidates"].as_u64().unwrap() > 0 && tears["torn"] == 0, "{tears}")
            }
            _ => {}
        }
        // The same spread lengthens the relax flow on the caricature alone.
        let relax = &report["relax"];
        let rounds = if guard.name == "caricature12" { 120 } else { 40 };
        assert_eq!(relax["iterations"], rounds, "{}: {relax}", guard.name);
        // Noise, crops and a dozen landmarks are no reason to drop any.
        assert_eq!(report["landmarks"]["outliers"], serde_json::json!([]), "{}", guard.name);
        assert_eq!(report["landmarks"]["warp_folds"], 0, "{}", guard.name);
        // On the mesh, even where the scan is noisy or cropped.
        let off = report["landmarks"]["off_target"]["max"].as_f64().unwrap();
        assert!(off < 1e-3, "{}: target landmarks {off} off the surface", guard.name);
    }
}

/// Blender's voxel remesh at a voxel larger than the solidified shell is thick
/// (`make_voxel_targets.py`: dev_permuted's voxel_thin4, and the same of dev_decimated's
/// identity): a closed, rough shell whose inner sheet lies under the face. Stage
/// `compatible_matches` matches the refine samples that lie under the outer sheet to it,
/// and `match_rims` pairs the neck cut with the rim where the outer sheet turns under;
/// the facing test leaves the inner sheet, off the skin, at its nearest points
/// (`facing_max_offset`).
#[test]
fn issue_4_blender_voxel_shells_meet_their_guards() {
    let dir = tempfile::tempdir().unwrap();
    if let Err(skip) = external::make_voxel_targets(dir.path(), &["voxel_thin4", "voxel_dec_thin4"])
    {
        eprintln!("{skip}");
        return;
    }
    let files = |name: &str| unseen_files(dir.path(), name);
    // Measured 2.571 / 0.1281 / 1.940 / 1.128 and 3.142 / 0.1235 / 2.618 / 1.449 (the facing
    // test on every vertex, `facing_max_offset: 1`: 2.584 / 0.1480 / 1.940 / 1.128 and
    // 3.150 / 0.1319 / 2.618 / 1.449; before the rim 2.563 / 0.1472 and 3.162 / 0.1320, with the
    // creases instead of the rim 3.444 / 0.1499 / 1.896 / 1.128 and 3.414 / 0.1319 / 2.640 /
    // 1.467; neither stage 4.115 / 0.1528 / 1.803 / 1.131 and 4.467 / 0.1367 / 2.637 /
    // 1.424; straight 5.19 / 0.155 / 2.41 / 1.43 and 5.57 / 0.136 / 2.72 / 1.24). The
    // script sorts Blender's output, whose order changes from run to run; its positions
    // still differ in the last bit (corr within 0.005).
    let guards = [
        Guard {
            name: "voxel_thin4",
            corr_mm: 2.70,
            shape_rel: 0.132,
            inner_mm: 2.00,
            eye_joint_mm: 1.17,
        },
        Guard {
            name: "voxel_dec_thin4",
            corr_mm: 3.30,
            shape_rel: 0.127,
            inner_mm: 2.70,
            eye_joint_mm: 1.50,
        },
    ];
    for report in check_guards_on(&guards, None, files) {
        let refine = &report["refine"];
        assert_eq!(refine["target_border"], "rim", "{refine}");
        assert_eq!(refine["compatible_matches"], true, "{refine}");
        let iterations = refine["iterations"].as_array().unwrap();
        let sum =
            |key: &str| -> u64 { iterations.iter().map(|it| it[key].as_u64().unwrap()).sum() };
        // Without the stage 46–76 of the 150 samples are refused per refit on voxel_thin4.
        assert!(sum("compatible") > 200, "{refine}");
        assert!(sum("rejected_normal") < 100, "{refine}");
        // The inner sheet faces away from the skin above it (11,871 and 11,199 vertices).
        let off_skin = report["correspondence"]["facing_off_skin"].as_u64().unwrap();
        assert!(off_skin > 5000, "{}", report["correspondence"]);
    }
    // Without compatible matches the refits go without the refused samples (measured
    // 2.874); with the creases instead of the rim the neck cut pairs with creases the
    // rough remesh left all over the neck and head, and the neck slides up (3.444). With
    // the facing test on every vertex the inner sheet is looked up on the linings inside
    // the eye and mouth openings (shape 0.1480).
    let [target, landmarks, truth] = files("voxel_thin4");
    for (options, metric, floor) in [
        (r#"{"compatible_matches": "off"}"#, "corr_mean_mm", 2.75),
        (r#"{"match_rims": false}"#, "corr_mean_mm", 3.3),
        (r#"{"facing_max_offset": 1}"#, "shape_rel_mean", 0.14),
    ] {
        let path = dir.path().join("off.json");
        std::fs::write(&path, options).unwrap();
        let run = crate::helpers::transfer_onto(
            &target,
            &landmarks,
            "thin4_off",
            dir.path(),
            Some(&path),
        );
        assert!(run.status.success(), "{}", run.stderr);
        let eval = external::ict_eval(&run.output, &truth);
        if external::eval_skipped(&eval).is_none() {
            let value = eval["summary"][metric].as_f64().unwrap();
            assert!(
                value > floor,
                "voxel_thin4 with {options}: {metric} {value}, expected above {floor}"
            );
        }
    }
}
