//! The ICT development targets: accuracy against the truth files (a regression guard),
//! and the real clients (Khronos validator, Blender 3.4) on the outputs.

use crate::external;
use crate::helpers::{ict, transfer_ict};

/// The figures this implementation reaches (README's accuracy table), with about 3 %
/// headroom for floating-point and thread-count noise. The straight method's figures from
/// issue 2 are in the README beside them.
struct Guard {
    name: &'static str,
    corr_mm: f64,
    shape_rel: f64,
    inner_mm: f64,
    eye_joint_mm: f64,
}

const GUARDS: [Guard; 4] = [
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

#[test]
fn issue_2_ict_targets_meet_the_accuracy_guard_and_pass_the_validator() {
    let dir = tempfile::tempdir().unwrap();
    for g in &GUARDS {
        let run = transfer_ict(g.name, dir.path(), None);
        assert!(run.status.success(), "transfer onto {} failed: {}", g.name, run.stderr);
        let eval =
            external::ict_eval(&run.output, &ict(&format!("target_dev_{}_truth.glb", g.name)));
        if let Some(reason) = external::eval_skipped(&eval) {
            eprintln!("{reason}");
            return;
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
        match external::validate_gltf(&run.output) {
            Ok(()) => {}
            Err(e) if e.starts_with("skipped: ") => eprintln!("{e}"),
            Err(e) => panic!("{}: validator: {e}", g.name),
        }
    }
}

#[test]
fn issue_2_blender_imports_armature_shape_keys_and_action() {
    let dir = tempfile::tempdir().unwrap();
    let run = transfer_ict("decimated", dir.path(), None);
    assert!(run.status.success(), "{}", run.stderr);
    let shape_names: Vec<String> = {
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&run.report).unwrap()).unwrap();
        r["shapes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["name"].as_str().unwrap().to_owned())
            .collect()
    };
    let expect = serde_json::json!({
        "armature_bones": ["Neck", "Head", "Jaw", "Eye_L", "Eye_R", "LipUpper", "LipLower",
                           "LipCorner_L", "LipCorner_R", "Brow_L", "Brow_R"],
        "shape_keys": shape_names,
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
