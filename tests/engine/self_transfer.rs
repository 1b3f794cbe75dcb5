//! Properties of the pipeline on the ICT source itself: transferring a rig onto its own
//! skin reproduces it, and onto a scaled, turned copy reproduces it scaled and turned.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rigtransfer::geometry::math::Point3;
use rigtransfer::geometry::mesh::{Border, TriMesh};
use rigtransfer::gltf_io::{self, Limits};
use rigtransfer::rig::landmarks::{Landmarks, LengthUnit};
use rigtransfer::rig::{Channel, Clip, Interpolation, Property, Rig, SurfaceMesh};
use rigtransfer::transfer::options::{ShapeMapping, ShapeScale, ShapeTurn};
use rigtransfer::transfer::{self, Hooks, Input, Options, SourceWork};

use crate::helpers::{glb_json, ict};

fn source() -> (Rig, Landmarks) {
    let bytes = std::fs::read(ict("source_rig.glb")).unwrap();
    let (rig, _) = gltf_io::read_rig(&bytes, None, &Limits::default()).unwrap();
    let lm = Landmarks::from_json(&std::fs::read(ict("source_landmarks.json")).unwrap()).unwrap();
    (rig, lm)
}

/// The largest distance between matching entries of two delta fields.
fn largest_difference(a: &[Vector3<f32>], b: &[Vector3<f32>]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).norm()).fold(0.0, f32::max)
}

fn options() -> Options {
    Options { shape_smoothing_iterations: 0, ..Options::default() }
}

fn run(rig: &Rig, lm: &Landmarks, target: &SurfaceMesh, target_lm: &Landmarks) -> transfer::Output {
    run_with(rig, lm, target, target_lm, &options())
}

fn run_with(
    rig: &Rig,
    lm: &Landmarks,
    target: &SurfaceMesh,
    target_lm: &Landmarks,
    options: &Options,
) -> transfer::Output {
    run_keeping(rig, lm, (target, target_lm), options, None)
}

fn run_keeping(
    rig: &Rig,
    lm: &Landmarks,
    (target, target_lm): (&SurfaceMesh, &Landmarks),
    options: &Options,
    source_work: Option<&SourceWork>,
) -> transfer::Output {
    let input = Input {
        source: rig,
        source_landmarks: lm,
        target,
        target_landmarks: target_lm,
        source_work,
    };
    transfer::run(input, options, Hooks::default()).unwrap()
}

#[test]
fn a_second_transfer_of_a_rig_reuses_what_the_first_found_and_gives_the_same_rig() {
    let (rig, lm) = source();
    let (target, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let work = SourceWork::default();
    let once = |rig: &Rig| run_keeping(rig, &lm, (&target, &target_lm), &options(), Some(&work));
    let first = once(&rig);
    assert!(!first.report.layers.placement_reused);
    assert!(work.is_filled());
    let second = once(&rig);
    assert!(second.report.layers.placement_reused);
    assert_eq!(second.rig.influences, first.rig.influences);
    assert_eq!(second.report.influence_objects, first.report.influence_objects);
    assert_eq!(second.rig.skin.surface.positions, first.rig.skin.surface.positions);
    // Handed another rig (one influence object fewer, or the skin moved a little), the
    // kept work is not used.
    let mut fewer = rig.clone();
    fewer.influences.pop();
    let other = once(&fewer);
    assert!(!other.report.layers.placement_reused);
    assert_eq!(other.rig.influences[..], first.rig.influences[..rig.influences.len() - 1]);
    let mut moved = rig.clone();
    moved.skin.surface.positions[0].x += 1e-4;
    assert!(!once(&moved).report.layers.placement_reused);
}

/// Mean distance from each target vertex's `_SRCPOS` (where on the source it was
/// matched) to `truth[v]`, the source point it came from.
fn mean_srcpos_error(out: &transfer::Output, truth: &[Point3]) -> f32 {
    let srcpos = out.rig.skin.attributes.iter().find(|a| a.name == "_SRCPOS").unwrap();
    let total: f32 = truth
        .iter()
        .enumerate()
        .map(|(v, p)| {
            (Vector3::from_column_slice(&srcpos.values[v * 3..v * 3 + 3]) - p.coords).norm()
        })
        .sum();
    total / truth.len() as f32
}

#[test]
fn a_noisy_scan_is_matched_through_its_filtered_surface_and_keeps_its_own_vertices() {
    let (rig, lm) = source();
    // The source skin with 0.4 mm of noise on every vertex (sums of uniforms, fixed
    // seed): a scan of the source's own face.
    let mut state = 0x9e37_79b9_7f4a_7c15_u64;
    let mut uniform = move || {
        state =
            state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut gauss = move || (0..12).map(|_| uniform()).sum::<f32>() - 6.0;
    let mut target = rig.skin.surface.clone();
    for p in &mut target.positions {
        *p += Vector3::new(gauss(), gauss(), gauss()) * 0.0004;
    }
    target.normals = None;
    let on = run(&rig, &lm, &target, &lm);
    let off = run_with(&rig, &lm, &target, &lm, &Options { denoise_target: false, ..options() });
    let denoise = &on.report.denoise;
    assert!(denoise.noise > 0.04 && denoise.iterations >= 1, "{denoise:?}");
    assert!(denoise.along_border > 0 && denoise.moved.mean > 0.0, "{denoise:?}");
    assert_eq!(off.report.denoise.iterations, 0);
    // The output is the scan as given; only the matching used the filtered surface.
    assert_eq!(on.rig.skin.surface.positions, target.positions);
    let truth = &rig.skin.surface.positions;
    let (with, without) = (mean_srcpos_error(&on, truth), mean_srcpos_error(&off, truth));
    assert!(with < 0.9 * without, "correspondence {without} m unfiltered, {with} m filtered");
}

#[test]
fn transfer_onto_itself_reproduces_the_rig() {
    let (rig, lm) = source();
    let out = run(&rig, &lm, &rig.skin.surface, &lm);
    let srcpos = out.rig.skin.attributes.iter().find(|a| a.name == "_SRCPOS").unwrap();
    let worst = rig
        .skin
        .surface
        .positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            (Vector3::from_column_slice(&srcpos.values[v * 3..v * 3 + 3]) - p.coords).norm()
        })
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "_SRCPOS off by {worst}");
    for (a, b) in rig.skin.shapes.iter().zip(&out.rig.skin.shapes) {
        assert_eq!(a.name, b.name);
        let err = largest_difference(&a.position_deltas, &b.position_deltas);
        assert!(err < 1e-5, "shape {} off by {err}", a.name);
    }
    let (w_in, w_out) = (&rig.skin.weights, &out.rig.skin.weights);
    for v in 0..rig.skin.n_vertices() {
        let dense = |w: &rigtransfer::rig::SkinWeights| {
            let mut d = [0.0f32; 16];
            for (j, x) in w.vertex(v) {
                d[usize::from(j)] += x;
            }
            d
        };
        let (a, b) = (dense(w_in), dense(w_out));
        let tv: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f32>() / 2.0;
        assert!(tv < 1e-3, "vertex {v}: weights {a:?} became {b:?}");
    }
    let world_in = rig.world_matrices();
    let world_out = out.rig.world_matrices();
    for name in ["Jaw", "Eye_L", "Eye_R", "Head"] {
        let (i, o) = (rig.node_named(name).unwrap().0, out.rig.node_named(name).unwrap().0);
        let d = (world_in[i].column(3) - world_out[o].column(3)).norm();
        assert!(d < 1e-4, "{name} moved by {d}");
    }
}

/// `shape_normals: false` drops the morph NORMAL deltas and nothing else: the same
/// position deltas, and a GLB smaller by exactly their bytes (12 per vertex per shape).
#[test]
fn without_shape_normals_the_output_carries_positions_only() {
    let (rig, lm) = source();
    let with = run(&rig, &lm, &rig.skin.surface, &lm);
    let without =
        run_with(&rig, &lm, &rig.skin.surface, &lm, &Options { shape_normals: false, ..options() });
    assert!(with.rig.skin.shapes.iter().all(|s| s.normal_deltas.is_some()));
    for (a, b) in with.rig.skin.shapes.iter().zip(&without.rig.skin.shapes) {
        assert!(b.normal_deltas.is_none(), "shape {} kept its normals", b.name);
        assert!(a.position_deltas == b.position_deltas, "shape {} moved", a.name);
    }
    let size =
        |out: &transfer::Output| {
            let glb = gltf_io::write_glb(&out.rig, &serde_json::Value::Null).unwrap();
            let (back, _) = gltf_io::read_rig(&glb, None, &Limits::default()).unwrap();
            assert!(back.skin.shapes.iter().all(
                |s| s.normal_deltas.is_none() == out.rig.skin.shapes[0].normal_deltas.is_none()
            ));
            glb.len()
        };
    let with_glb = gltf_io::write_glb(&with.rig, &serde_json::Value::Null).unwrap();
    let normals_bytes = morph_bytes(&with_glb, "NORMAL");
    assert!(normals_bytes > 0);
    let (big, small) = (size(&with), size(&without));
    // The JSON loses the NORMAL entries and accessors too: a few kilobytes more.
    assert!(
        big - small >= normals_bytes && big - small < normals_bytes + 64 * 1024,
        "{big} → {small}, normals {normals_bytes}"
    );
}

/// The buffer bytes of the skin's morph target `attribute` arrays (dense or sparse).
fn morph_bytes(glb: &[u8], attribute: &str) -> usize {
    let json = glb_json(glb);
    let view_bytes = |v: &serde_json::Value| {
        v.as_u64().map_or(0, |v| json["bufferViews"][v as usize]["byteLength"].as_u64().unwrap())
    };
    let targets = json["meshes"][0]["primitives"][0]["targets"].as_array().unwrap();
    let bytes = targets.iter().map(|t| {
        let a = &json["accessors"][t[attribute].as_u64().unwrap() as usize];
        let sparse = &a["sparse"];
        view_bytes(&a["bufferView"])
            + view_bytes(&sparse["indices"]["bufferView"])
            + view_bytes(&sparse["values"]["bufferView"])
    });
    bytes.sum::<u64>() as usize
}

#[test]
fn the_shape_floor_zeroes_only_deltas_no_one_can_see_and_the_download_shrinks() {
    let (rig, lm) = source();
    let floor = Options::default().shape_delta_floor;
    let kept = run_with(
        &rig,
        &lm,
        &rig.skin.surface,
        &lm,
        &Options { shape_delta_floor: 0.0, ..options() },
    );
    let floored = run(&rig, &lm, &rig.skin.surface, &lm);
    assert_eq!(kept.report.shape_floor.floored_deltas, 0);
    let report = &floored.report.shape_floor;
    assert_eq!(report.floor, floor);
    assert_eq!(report.deltas, 2 * rig.skin.n_vertices() * rig.skin.shapes.len());
    assert!(report.floored_deltas > report.deltas / 20, "{report:?}");
    let mut zeros = 0;
    for (a, b) in kept.rig.skin.shapes.iter().zip(&floored.rig.skin.shapes) {
        let pairs = [
            (&a.position_deltas, &b.position_deltas),
            (a.normal_deltas.as_ref().unwrap(), b.normal_deltas.as_ref().unwrap()),
        ];
        for (all, some) in pairs {
            let largest = all.iter().map(|d| d.norm()).fold(0.0, f32::max);
            let cut = floor * f64::from(largest);
            for (x, y) in all.iter().zip(some.iter()) {
                zeros += usize::from(y.norm() == 0.0);
                // Each delta is kept exactly or, when below the floor, zeroed (a delta
                // within rounding of the floor may go either way).
                let length = f64::from(x.norm());
                if (length - cut).abs() <= 1e-3 * cut {
                    continue;
                }
                let kept = if length < cut { y.norm() == 0.0 } else { x == y };
                assert!(kept, "{}: {x} → {y}", a.name);
            }
        }
        let moved = b.position_deltas.iter().filter(|d| d.norm() > 0.0).count();
        let shape = floored.report.shapes.iter().find(|s| s.name == b.name).unwrap();
        assert_eq!(shape.moved_vertices, moved, "{}", b.name);
    }
    assert_eq!(report.zero_deltas, zeros);
    // The writer leaves the zeros out; a reader gets the floored deltas back exactly.
    let glb =
        |out: &transfer::Output| gltf_io::write_glb(&out.rig, &serde_json::Value::Null).unwrap();
    let (small, big) = (glb(&floored), glb(&kept));
    let (morphs_small, morphs_big) =
        (morph_bytes(&small, "POSITION"), morph_bytes(&big, "POSITION"));
    // The source's own crumbs (18 % of its deltas are below the floor but not zero):
    // 5.29 → 3.85 MB, 54 % of the dense 7.16 MB.
    let dense = 12 * rig.skin.n_vertices() * rig.skin.shapes.len();
    assert!(morphs_small * 5 < morphs_big * 4, "{morphs_big} → {morphs_small} bytes");
    assert!(morphs_small * 5 < dense * 3, "{morphs_small} of {dense} bytes");
    let (back, _) = gltf_io::read_rig(&small, None, &Limits::default()).unwrap();
    for (a, b) in floored.rig.skin.shapes.iter().zip(&back.skin.shapes) {
        assert!(largest_difference(&a.position_deltas, &b.position_deltas) < 1e-7, "{}", a.name);
    }
}

#[test]
fn a_hundred_times_larger_turned_target_gets_shapes_a_hundred_times_larger_and_turned() {
    let (rig, lm) = source();
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 15f32.to_radians());
    let t = Vector3::new(4.0, -2.5, 7.5);
    let map = |p: &Point3| Point3::from(r * (p.coords * 100.0) + t);
    let mut target = rig.skin.surface.clone();
    target.positions = target.positions.iter().map(map).collect();
    target.normals = None;
    let target_lm = Landmarks { units: LengthUnit::parse("cm"), ..lm.clone() };
    let out = run(&rig, &lm, &target, &target_lm);
    assert_eq!(out.report.scale.shapes_from, "units");
    let linear: Matrix3<f32> = r.matrix() * 100.0;
    for (a, b) in rig.skin.shapes.iter().zip(&out.rig.skin.shapes) {
        let scale = a.position_deltas.iter().map(|x| x.norm()).fold(0.0, f32::max).max(1e-9);
        let err = a
            .position_deltas
            .iter()
            .zip(&b.position_deltas)
            .map(|(x, y)| (linear * x - y).norm())
            .fold(0.0, f32::max);
        assert!(
            err < 1e-3 * 100.0 * scale,
            "shape {}: error {err} vs size {}",
            a.name,
            100.0 * scale
        );
    }
    for (a, b) in rig.influences.iter().zip(&out.rig.influences) {
        let err = a.primitives[0]
            .positions
            .iter()
            .zip(&b.primitives[0].positions)
            .map(|(x, y)| (map(x) - y).norm())
            .fold(0.0f32, f32::max);
        assert!(err < 0.01, "{}: inner structure off by {err} cm", a.mesh_name);
    }
}

/// The source grown by `grow` (a larger face), given in centimetres and turned 15°.
fn grown_in_centimetres(rig: &Rig, grow: f32) -> SurfaceMesh {
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 15f32.to_radians());
    let mut target = rig.skin.surface.clone();
    target.positions =
        target.positions.iter().map(|p| Point3::from(r * (p.coords * 100.0 * grow))).collect();
    target.normals = None;
    target
}

/// [`grown_in_centimetres`] by 1.1, with landmarks that declare centimetres.
fn larger_in_declared_centimetres(rig: &Rig, lm: &Landmarks) -> (SurfaceMesh, Landmarks) {
    let target_lm = Landmarks { units: LengthUnit::parse("cm"), ..lm.clone() };
    (grown_in_centimetres(rig, 1.1), target_lm)
}

/// Largest |s R Δ − Δ'| over all shapes and vertices, relative to the largest s |Δ|.
fn worst_shape_error(rig: &Rig, out: &transfer::Output, s: f32) -> f32 {
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 15f32.to_radians());
    let linear: Matrix3<f32> = r.matrix() * s;
    let mut worst = 0.0f32;
    for (a, b) in rig.skin.shapes.iter().zip(&out.rig.skin.shapes) {
        let size = a.position_deltas.iter().map(|x| x.norm()).fold(0.0, f32::max).max(1e-9) * s;
        for (x, y) in a.position_deltas.iter().zip(&b.position_deltas) {
            worst = worst.max((linear * x - y).norm() / size);
        }
    }
    worst
}

/// Asserts every shape is the source's turned 15° and scaled by `s` (`by` names where `s`
/// came from), to 0.1 % of its size.
fn assert_shapes_sized(rig: &Rig, out: &transfer::Output, s: f32, by: &str) {
    let err = worst_shape_error(rig, out, s);
    assert!(err < 1e-3, "shapes off the {by} {s}x by {err} of their size");
}

#[test]
fn declared_units_size_the_shapes_not_the_size_of_the_face() {
    let (rig, lm) = source();
    let (target, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let out = run(&rig, &lm, &target, &target_lm);
    let scale = &out.report.scale;
    assert_eq!(scale.shapes_from, "units");
    assert!((scale.shapes - 100.0).abs() < 1e-9, "shapes scaled by {}", scale.shapes);
    assert!(
        (scale.target_per_source - 110.0).abs() < 0.1,
        "landmarks say {}",
        scale.target_per_source
    );
    assert_shapes_sized(&rig, &out, 100.0, "declared");
}

#[test]
fn a_target_file_without_units_gets_the_unit_its_landmarks_point_to_and_a_warning() {
    let (rig, lm) = source();
    let target = grown_in_centimetres(&rig, 1.1);
    let undeclared = Landmarks { units: None, ..lm.clone() };
    let out = run(&rig, &lm, &target, &undeclared);
    let scale = &out.report.scale;
    assert_eq!((scale.shapes_from.as_str(), scale.shapes), ("inferred_units", 100.0));
    assert_eq!((scale.layer_depths_from.as_str(), scale.layer_depths), ("inferred_units", 100.0));
    assert_eq!(scale.declared_target_per_source, None);
    assert_eq!(scale.inferred_target_per_source, Some(100.0));
    assert!(
        out.report.warnings.iter().any(|w| w.contains("the target in cm") && w.contains("110.")),
        "{:?}",
        out.report.warnings
    );
    assert_shapes_sized(&rig, &out, 100.0, "inferred");

    // Switched off, the landmarks' own scale sizes them, as without the stage.
    let off = Options { infer_units: false, ..options() };
    let out = run_with(&rig, &lm, &target, &undeclared, &off);
    assert_eq!(out.report.scale.shapes_from, "landmarks");
    assert_eq!(out.report.scale.inferred_target_per_source, None);
    assert_shapes_sized(&rig, &out, 110.0, "landmarks'");
}

#[test]
fn a_size_no_unit_explains_keeps_the_landmarks_scale_without_a_guess() {
    let (rig, lm) = source();
    // 1.6 × centimetres: 160 target units per source unit, 1.6× from the nearest ratio
    // of metres to a unit (100).
    let target = grown_in_centimetres(&rig, 1.6);
    let out = run(&rig, &lm, &target, &Landmarks { units: None, ..lm.clone() });
    assert_eq!(out.report.scale.shapes_from, "landmarks");
    assert_eq!(out.report.scale.inferred_target_per_source, None);
    assert!(!out.report.warnings.iter().any(|w| w.contains("declares no units")));
}

#[test]
fn units_that_contradict_the_landmarks_are_not_trusted_and_are_reported() {
    let (rig, lm) = source();
    // Centimetres, declared as metres (like the source): a 110x disagreement.
    let target = grown_in_centimetres(&rig, 1.1);
    let out = run(&rig, &lm, &target, &lm);
    assert_eq!(out.report.scale.shapes_from, "landmarks");
    assert_eq!(out.report.scale.declared_target_per_source, Some(1.0));
    assert!(
        out.report.warnings.iter().any(|w| w.contains("are the units right?")),
        "{:?}",
        out.report.warnings
    );
    assert_shapes_sized(&rig, &out, 110.0, "landmarks'");
}

/// Median over the surface layers (muscle sheets) of each vertex's depth under the target
/// skin over its depth under the source skin.
fn surface_layer_depth_ratio(out: &transfer::Output) -> f32 {
    let mut ratios: Vec<f32> = out
        .report
        .influence_objects
        .iter()
        .filter(|o| o.mapping == rigtransfer::transfer::layers::LayerMapping::Surface)
        .flat_map(|o| o.source_distance_to_skin.iter().zip(&o.target_distance_to_skin))
        .filter(|(s, _)| **s > 1e-4)
        .map(|(s, t)| t / s)
        .collect();
    assert!(ratios.len() > 100, "the ICT muscle sheets are surface layers: {}", ratios.len());
    ratios.sort_by(f32::total_cmp);
    ratios[ratios.len() / 2]
}

#[test]
fn declared_units_set_the_depth_of_muscle_sheets_not_the_size_of_the_face() {
    let (rig, lm) = source();
    // The face 1.1× larger, in centimetres: tissue as thick as on the source, so 100×.
    let (target, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let out = run(&rig, &lm, &target, &target_lm);
    assert_eq!(out.report.scale.layer_depths_from, "units");
    let ratio = surface_layer_depth_ratio(&out);
    assert!((ratio - 100.0).abs() < 1.0, "muscle depth scaled by {ratio}, not 100");
    // By the landmarks' scale instead, the sheets sink with the face: 110×.
    let grown = Options { layer_depth_scale: ShapeScale::Landmarks, ..options() };
    let out = run_with(&rig, &lm, &target, &target_lm, &grown);
    assert_eq!(out.report.scale.layer_depths_from, "landmarks");
    let ratio = surface_layer_depth_ratio(&out);
    assert!((ratio - 110.0).abs() < 1.1, "muscle depth scaled by {ratio}, not 110");
}

/// The source turned 15° about Y, with the skin the head bone does not carry alone (jaw,
/// lips, neck) pushed up to 6 mm towards the subject's left in proportion: an asymmetric
/// jaw, as another identity has. The landmarks' rigid fit turns with the jaw and lip
/// landmarks; the skin the head carries is exactly turned.
fn turned_with_a_shifted_jaw(rig: &Rig, lm: &Landmarks, head: u16) -> (SurfaceMesh, Landmarks) {
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 15f32.to_radians());
    let mut target = rig.skin.surface.clone();
    for (v, p) in target.positions.iter_mut().enumerate() {
        let carried: f32 =
            rig.skin.weights.vertex(v).filter(|(j, _)| *j == head).map(|(_, w)| w).sum();
        let shift = Vector3::new(0.006 * (1.0 - carried), 0.0, 0.0);
        *p = Point3::from(r * (p.coords + shift));
    }
    target.normals = None;
    let mut target_lm = lm.clone();
    for e in &mut target_lm.entries {
        e.position = e.vertex.map(|v| target.positions[v as usize]);
    }
    (target, target_lm)
}

#[test]
fn expressions_turn_with_the_skin_the_head_carries_not_with_the_jaw_landmarks() {
    let (rig, lm) = source();
    let head = rig.skin.joints.iter().position(|&j| j == rig.node_named("Head").unwrap());
    let head = u16::try_from(head.unwrap()).unwrap();
    let (target, target_lm) = turned_with_a_shifted_jaw(&rig, &lm, head);
    let r: Matrix3<f32> =
        Rotation3::from_axis_angle(&Vector3::y_axis(), 15f32.to_radians()).into_inner();
    // On the skin the head carries alone the true delta is R Δ.
    let rigid: Vec<usize> = (0..rig.skin.n_vertices())
        .filter(|&v| rig.skin.weights.vertex(v).any(|(j, w)| j == head && w > 0.999))
        .collect();
    // The rotation that best takes the source deltas there to the transferred ones (the
    // correspondence's small slides average out), and its angle from R in degrees.
    let turn_error = |out: &transfer::Output| {
        let mut m = Matrix3::<f64>::zeros();
        for (a, b) in rig.skin.shapes.iter().zip(&out.rig.skin.shapes) {
            for &v in &rigid {
                m += b.position_deltas[v].cast::<f64>()
                    * a.position_deltas[v].cast::<f64>().transpose();
            }
        }
        let svd = m.svd(true, true);
        let fitted = svd.u.unwrap() * svd.v_t.unwrap();
        let cos = (((fitted * r.cast::<f64>().transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        cos.acos().to_degrees()
    };
    let out = run(&rig, &lm, &target, &target_lm);
    let turn = &out.report.scale.shapes_turn;
    assert_eq!((turn.from.as_str(), turn.joint.as_deref()), ("rigid_skin", Some("Head")));
    assert!(turn.pairs > 5000, "{turn:?}");
    let off = turn.degrees_from_landmarks.unwrap();
    assert!(off > 0.8, "the jaw should turn the landmarks' fit: {off}°");
    let by_landmarks = run_with(
        &rig,
        &lm,
        &target,
        &target_lm,
        &Options { shape_turn: ShapeTurn::Landmarks, ..options() },
    );
    assert_eq!(by_landmarks.report.scale.shapes_turn.from, "landmarks");
    let (rigid_skin, landmarks) = (turn_error(&out), turn_error(&by_landmarks));
    // Measured 0.12° and 1.19° (the skin weighted 0.9–1 to the head moves a little).
    assert!(rigid_skin < 0.2, "deltas turned {rigid_skin}° off R");
    assert!(landmarks > 5.0 * rigid_skin, "deltas turned {landmarks}° off R by the landmarks");
}

/// The source with one more clip, `Slide`: `LipCorner_L` at rest at 0 s and moved by
/// `slide` (in its parent's frame, metres) at 1 s, as a facial rig's lip joints are
/// animated.
fn with_a_sliding_lip_corner(rig: &Rig, slide: Vector3<f32>) -> Rig {
    let node = rig.node_named("LipCorner_L").unwrap();
    let rest = rig.nodes[node.0].local.translation.cast::<f32>();
    let moved = rest + slide;
    let mut rig = rig.clone();
    rig.clips.push(Clip {
        name: "Slide".to_owned(),
        channels: vec![Channel {
            node,
            property: Property::Translation,
            interpolation: Interpolation::Linear,
            times: vec![0.0, 1.0],
            values: vec![rest.x, rest.y, rest.z, moved.x, moved.y, moved.z],
        }],
    });
    rig
}

/// How far and which way (world axes) `LipCorner_L` moves between the two keys of the
/// `Slide` clip of `rig`.
fn world_slide(rig: &Rig) -> Vector3<f64> {
    let node = rig.node_named("LipCorner_L").unwrap();
    let clip = rig.clips.iter().find(|c| c.name == "Slide").expect("the Slide clip is kept");
    let channel = clip.channels.iter().find(|c| c.node == node).unwrap();
    let v: Vec<f64> = channel.values.iter().map(|&x| f64::from(x)).collect();
    let local = Vector3::new(v[3] - v[0], v[4] - v[1], v[5] - v[2]);
    let parent = rig.nodes[node.0].parent.unwrap();
    rig.world_matrices()[parent.0].fixed_view::<3, 3>(0, 0) * local
}

#[test]
fn a_sliding_joint_slides_as_far_as_the_expressions_move_the_skin_not_with_the_faces_growth() {
    let (rig, lm) = source();
    let rig = with_a_sliding_lip_corner(&rig, Vector3::new(0.003, 0.001, 0.002));
    let (target, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 15f64.to_radians());
    let expected = r * (world_slide(&rig) * 100.0);
    let out = run(&rig, &lm, &target, &target_lm);
    let slide = world_slide(&out.rig);
    // 3.7 mm on the source: 0.37 cm on the face 1.1× larger in centimetres, as its shapes
    // (the TPS's A would make it 0.41 cm); turned with the head to within the turn's error.
    let angle = slide.angle(&expected).to_degrees();
    assert!((slide.norm() / expected.norm() - 1.0).abs() < 1e-3, "{slide} vs {expected}");
    assert!(angle < 0.5, "slide {slide} is {angle}° off {expected}");
    // The paper's mapping, A, grows it with the face.
    let linear = Options { shape_mapping: ShapeMapping::Linear, ..options() };
    let paper = world_slide(&run_with(&rig, &lm, &target, &target_lm, &linear).rig);
    let growth = paper.norm() / expected.norm();
    assert!((growth - 1.1).abs() < 0.01, "A should grow the slide 1.1×: {growth}");
}

/// `surface` split along UV seams as an exporter writes a textured asset: each vertex
/// where the four islands (left/right of the midline, above/below a ring at
/// `ring_height`, 5 cm up the head) meet is one copy per island, copies appended. Answers
/// the split surface and each of its vertices' original.
fn split_along_seams(surface: &SurfaceMesh, ring_height: f32) -> (SurfaceMesh, Vec<usize>) {
    let p = &surface.positions;
    let island = |t: &[u32; 3]| {
        let c = (p[t[0] as usize].coords + p[t[1] as usize].coords + p[t[2] as usize].coords) / 3.0;
        usize::from(c.x > 0.0) * 2 + usize::from(c.y > ring_height)
    };
    let mut first = vec![usize::MAX; p.len()];
    let mut copies = std::collections::HashMap::new();
    let mut original: Vec<usize> = (0..p.len()).collect();
    let mut split = surface.clone();
    for t in &mut split.triangles {
        let i = island(t);
        for v in t.iter_mut() {
            let o = *v as usize;
            if first[o] == usize::MAX {
                first[o] = i;
            }
            if first[o] != i {
                *v = *copies.entry((o, i)).or_insert_with(|| {
                    original.push(o);
                    u32::try_from(original.len() - 1).unwrap()
                });
            }
        }
    }
    split.positions = original.iter().map(|&o| p[o]).collect();
    split.normals = None;
    (split, original)
}

#[test]
fn a_target_split_along_uv_seams_gets_the_same_rig_and_its_shapes_do_not_open_the_seams() {
    let (rig, lm) = source();
    let (whole, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let (split, original) = split_along_seams(&whole, 0.05 * 100.0 * 1.1);
    let n_copies = split.positions.len() - whole.positions.len();
    assert!(n_copies > 300, "{n_copies} copies");
    // The default shape smoothing runs over the target's neighbours, across the seams.
    let defaults = Options::default();
    let out_whole = run_with(&rig, &lm, &whole, &target_lm, &defaults);
    let out_split = run_with(&rig, &lm, &split, &target_lm, &defaults);
    assert_eq!(out_split.report.refine.target_border, out_whole.report.refine.target_border);
    for (a, b) in out_whole.rig.skin.shapes.iter().zip(&out_split.rig.skin.shapes) {
        let size = a.position_deltas.iter().map(|d| d.norm()).fold(0.0f32, f32::max);
        let off = b
            .position_deltas
            .iter()
            .zip(&original)
            .map(|(d, &o)| (d - a.position_deltas[o]).norm())
            .fold(0.0f32, f32::max);
        // A crack: two copies of one point moved apart by the expression.
        let crack = (whole.positions.len()..split.positions.len())
            .map(|v| (b.position_deltas[v] - b.position_deltas[original[v]]).norm())
            .fold(0.0f32, f32::max);
        assert!(crack <= 1e-6 * size, "{}: the seam opens by {crack} (size {size})", a.name);
        assert!(off <= 0.02 * size, "{}: {off} off the whole mesh's (size {size})", a.name);
    }
    let weights = |out: &transfer::Output, v: usize| -> Vec<(u16, f32)> {
        out.rig.skin.weights.vertex(v).collect()
    };
    let dense = |w: Vec<(u16, f32)>| {
        let mut d = [0.0f32; 16];
        for (j, x) in w {
            d[usize::from(j)] += x;
        }
        d
    };
    for (v, &o) in original.iter().enumerate() {
        assert_eq!(weights(&out_split, v), weights(&out_split, o), "vertex {v}");
        let (a, b) = (dense(weights(&out_whole, o)), dense(weights(&out_split, v)));
        let tv: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f32>() / 2.0;
        assert!(tv < 0.02, "vertex {v}: weights {a:?} became {b:?}");
    }
}

/// The source rig with its skin split along the seams of [`split_along_seams`]: every
/// per-vertex array (normals, weights, custom attributes, shape deltas) follows its
/// vertex's copies; the landmarks' vertices keep their indices.
fn rig_split_along_seams(rig: &Rig) -> (Rig, Vec<usize>) {
    let (surface, original) = split_along_seams(&rig.skin.surface, 0.05);
    let pick = |values: &[f32], width: usize| -> Vec<f32> {
        original.iter().flat_map(|&o| values[o * width..(o + 1) * width].iter().copied()).collect()
    };
    let mut split = rig.clone();
    let skin = &mut split.skin;
    skin.surface = surface;
    skin.surface.normals =
        rig.skin.surface.normals.as_ref().map(|n| original.iter().map(|&o| n[o]).collect());
    for a in &mut skin.surface.passthrough {
        a.values = pick(&a.values, a.components);
    }
    let k = skin.weights.influences_per_vertex;
    skin.weights.weights = pick(&rig.skin.weights.weights, k);
    skin.weights.joints = original
        .iter()
        .flat_map(|&o| rig.skin.weights.joints[o * k..(o + 1) * k].iter().copied())
        .collect();
    for a in &mut skin.attributes {
        a.values = pick(&a.values, a.components);
    }
    for shape in &mut skin.shapes {
        shape.position_deltas = original.iter().map(|&o| shape.position_deltas[o]).collect();
        shape.normal_deltas =
            shape.normal_deltas.as_ref().map(|d| original.iter().map(|&o| d[o]).collect());
    }
    (split, original)
}

#[test]
fn a_source_rig_split_along_uv_seams_gives_the_rig_the_whole_one_gives() {
    let (rig, lm) = source();
    let (split, original) = rig_split_along_seams(&rig);
    assert!(split.skin.n_vertices() > rig.skin.n_vertices() + 300);
    assert!(original.iter().enumerate().all(|(v, &o)| v == o || v >= rig.skin.n_vertices()));
    let (target, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let defaults = Options::default();
    let whole = run_with(&rig, &lm, &target, &target_lm, &defaults);
    let from_split = run_with(&split, &lm, &target, &target_lm, &defaults);
    // The seams are no border: the same border pairs (the neck, eye and mouth openings).
    let border_pairs = |out: &transfer::Output| out.report.refine.iterations[0].border_pairs;
    assert_eq!(border_pairs(&from_split), border_pairs(&whole));
    // Which source point each target vertex was matched to (_SRCPOS, metres).
    let srcpos = |out: &transfer::Output| {
        out.rig.skin.attributes.iter().find(|a| a.name == "_SRCPOS").unwrap().values.clone()
    };
    let (a, b) = (srcpos(&whole), srcpos(&from_split));
    let worst = a
        .chunks_exact(3)
        .zip(b.chunks_exact(3))
        .map(|(x, y)| Vector3::from_column_slice(x).metric_distance(&Vector3::from_column_slice(y)))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "a target vertex's source point moved by {worst} m");
    for (x, y) in whole.rig.skin.shapes.iter().zip(&from_split.rig.skin.shapes) {
        let size = x.position_deltas.iter().map(|d| d.norm()).fold(0.0f32, f32::max);
        let off = largest_difference(&x.position_deltas, &y.position_deltas);
        assert!(off <= 0.01 * size, "{}: {off} off (size {size})", x.name);
    }
}

/// `surface` as a triangle soup, as a flat-shaded export writes it: every triangle with
/// its own three vertices. Answers the soup, each soup vertex's original and each
/// original's first copy.
fn triangle_soup(surface: &SurfaceMesh) -> (SurfaceMesh, Vec<usize>, Vec<u32>) {
    let original: Vec<usize> = surface.triangles.iter().flatten().map(|&v| v as usize).collect();
    let mut first = vec![u32::MAX; surface.positions.len()];
    for (v, &o) in original.iter().enumerate().rev() {
        first[o] = u32::try_from(v).unwrap();
    }
    let mut soup = surface.clone();
    soup.positions = original.iter().map(|&o| surface.positions[o]).collect();
    soup.triangles = (0..u32::try_from(surface.triangles.len()).unwrap())
        .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
        .collect();
    soup.normals = None;
    (soup, original, first)
}

/// dev_permuted written as a triangle soup is matched as the indexed mesh is. Copies
/// joined by their own normals (before 2026-12-24) left 51 of its points split where
/// faces around them differ by more than 90°, borders the border pairs then found
/// (211 → 207 from the second refit) and eye joints 0.17 mm further off the truth
/// (`ict_eval`: 1.064 against the indexed mesh's 0.899 mm; welded, 0.900).
#[test]
fn a_target_written_as_a_triangle_soup_gets_the_rig_its_indexed_mesh_gets() {
    let (rig, lm) = source();
    let (whole, target_lm) = dev_permuted();
    let (soup, original, first) = triangle_soup(&whole);
    let mut soup_lm = target_lm.clone();
    for entry in &mut soup_lm.entries {
        entry.vertex = entry.vertex.map(|v| first[v as usize]);
    }
    let defaults = Options::default();
    let out_whole = run_with(&rig, &lm, &whole, &target_lm, &defaults);
    let out_soup = run_with(&rig, &lm, &soup, &soup_lm, &defaults);
    // Welded into its surface: no border where the exporter split the triangles apart.
    let borders = |out: &transfer::Output| -> Vec<(usize, usize)> {
        let it = &out.report.refine.iterations;
        it.iter().map(|i| (i.border_pairs, i.rejected_border)).collect()
    };
    assert_eq!(borders(&out_soup), borders(&out_whole));
    let srcpos = |out: &transfer::Output| {
        out.rig.skin.attributes.iter().find(|a| a.name == "_SRCPOS").unwrap().values.clone()
    };
    let (a, b) = (srcpos(&out_whole), srcpos(&out_soup));
    let mean = original
        .iter()
        .enumerate()
        .map(|(v, &o)| {
            Vector3::from_column_slice(&a[3 * o..3 * o + 3])
                .metric_distance(&Vector3::from_column_slice(&b[3 * v..3 * v + 3]))
        })
        .sum::<f32>()
        / original.len() as f32;
    assert!(mean < 1e-5, "the target points' source points moved by {mean} m on average");
    let (world_whole, world_soup) = (out_whole.rig.world_matrices(), out_soup.rig.world_matrices());
    // Split, the eye joints moved by 0.11 and 0.40 mm; welded, by 3 µm (the jaw joint by
    // 48 µm).
    for (name, within) in [("Eye_L", 2e-5), ("Eye_R", 2e-5), ("Jaw", 1e-4)] {
        let node = |out: &transfer::Output| out.rig.node_named(name).unwrap().0;
        let (i, j) = (node(&out_whole), node(&out_soup));
        let d = (world_whole[i].column(3) - world_soup[j].column(3)).norm();
        assert!(d < within, "{name} moved by {d} m");
    }
}

#[test]
fn faces_a_cleanup_tool_left_turned_over_are_matched_as_their_neighbours_are() {
    let (rig, lm) = source();
    let (target, target_lm) = larger_in_declared_centimetres(&rig, &lm);
    let mut scrambled = target.clone();
    for t in scrambled.triangles.iter_mut().skip(1).step_by(4) {
        *t = [t[0], t[2], t[1]];
    }
    let defaults = Options::default();
    let clean = run_with(&rig, &lm, &target, &target_lm, &defaults);
    let out = run_with(&rig, &lm, &scrambled, &target_lm, &defaults);
    assert_eq!(out.report.orientation.rewound, scrambled.triangles.len() / 4);
    assert!(!out.report.orientation.flipped);
    assert!(out.report.warnings.iter().any(|w| w.contains("wound against their neighbours")));
    // Matched as the clean mesh is, and written with the triangles it was given.
    assert_eq!(out.rig.skin.surface.triangles, scrambled.triangles);
    for (a, b) in clean.rig.skin.shapes.iter().zip(&out.rig.skin.shapes) {
        let off = largest_difference(&a.position_deltas, &b.position_deltas);
        assert!(off == 0.0, "{}: {off} off the clean mesh's", a.name);
    }
    let off_without = run_with(
        &rig,
        &lm,
        &scrambled,
        &target_lm,
        &Options { orient_target: false, ..Options::default() },
    );
    let worst = clean
        .rig
        .skin
        .shapes
        .iter()
        .zip(&off_without.rig.skin.shapes)
        .map(|(a, b)| largest_difference(&a.position_deltas, &b.position_deltas))
        .fold(0.0f32, f32::max);
    assert!(worst > 0.01, "without the repair the shapes should differ: {worst}");
}

/// `surface` with the border loops whose vertices are `loops` (ascending) each continued
/// `rings` rings further, ring k at the loop's vertices moved by k `step`, joined to the
/// ring before with the surface's winding (a neck modelled longer, eye sockets).
fn loops_continued(
    surface: &SurfaceMesh,
    loops: &[u32],
    rings: usize,
    step: Vector3<f32>,
) -> SurfaceMesh {
    let mesh = TriMesh::new(surface.positions.clone(), surface.triangles.clone()).unwrap();
    let edges: Vec<(u32, u32)> = Border::of(&mesh)
        .edges()
        .into_iter()
        .map(|(t, k)| {
            let tri = surface.triangles[t as usize];
            (tri[k as usize], tri[(k as usize + 1) % 3])
        })
        .filter(|(a, b)| loops.binary_search(a).is_ok() && loops.binary_search(b).is_ok())
        .collect();
    let mut longer = surface.clone();
    longer.normals = None;
    longer.passthrough.clear();
    let mut before: Vec<u32> = (0..u32::try_from(surface.positions.len()).unwrap()).collect();
    for ring in 1..=rings {
        let mut here = before.clone();
        for &v in loops {
            here[v as usize] = u32::try_from(longer.positions.len()).unwrap();
            longer.positions.push(surface.positions[v as usize] + step * ring as f32);
        }
        // Each border edge a → b runs with its triangle's winding; the strip beyond takes
        // it b → a.
        for &(a, b) in &edges {
            let (near_a, near_b) = (before[a as usize], before[b as usize]);
            let (far_a, far_b) = (here[a as usize], here[b as usize]);
            longer.triangles.push([near_b, near_a, far_a]);
            longer.triangles.push([near_b, far_a, far_b]);
        }
        before = here;
    }
    longer
}

/// dev_permuted's target mesh and landmarks.
fn dev_permuted() -> (SurfaceMesh, Landmarks) {
    let bytes = std::fs::read(ict("target_dev_permuted.glb")).unwrap();
    let (whole, _) = gltf_io::read_target(&bytes, None, &Limits::default()).unwrap();
    let target_lm =
        Landmarks::from_json(&std::fs::read(ict("target_dev_permuted_landmarks.json")).unwrap())
            .unwrap();
    (whole, target_lm)
}

/// The border loops of `surface`, shortest first.
fn border_loops(surface: &SurfaceMesh) -> Vec<Vec<u32>> {
    let mesh = TriMesh::new(surface.positions.clone(), surface.triangles.clone()).unwrap();
    let mut loops = Border::of(&mesh).loops(&mesh);
    loops.sort_by(|a, b| a.length.total_cmp(&b.length));
    loops.into_iter().map(|l| l.vertices).collect()
}

/// A target with more neck than the source (a bust, a neck modelled longer) is the
/// reverse of a cropped scan: its extra vertices have no counterpart on the skin, lie past
/// the skin's border and are counted and named; dev_permuted itself has none.
#[test]
fn target_vertices_past_the_source_skins_border_are_counted_beyond_the_source() {
    let (rig, lm) = source();
    let (whole, target_lm) = dev_permuted();
    let defaults = Options::default();
    let out_whole = run_with(&rig, &lm, &whole, &target_lm, &defaults);
    assert_eq!(out_whole.report.correspondence.beyond_source.count, 0);
    assert!(!out_whole.report.warnings.iter().any(|w| w.contains("beyond the source")));

    // The neck cut is the longest loop.
    let cut = border_loops(&whole).pop().unwrap();
    let (rings, spacing) = (3, 0.02);
    let longer = loops_continued(&whole, &cut, rings, Vector3::new(0.0, -spacing, 0.0));
    let extra = rings * cut.len();
    assert_eq!(longer.positions.len(), whole.positions.len() + extra);
    let out = run_with(&rig, &lm, &longer, &target_lm, &defaults);
    let beyond = &out.report.correspondence.beyond_source;
    // Every added vertex (20–60 mm below the cut, past the 3 % threshold of about 15 mm),
    // and at most a few of the cut's own, which the skin's cut, unpaired now, may not reach.
    assert!(beyond.threshold > 0.01 && beyond.threshold < 0.02, "{}", beyond.threshold);
    assert!(beyond.count >= extra && beyond.count <= extra + cut.len() / 4, "{beyond:?}");
    assert_eq!(beyond.faded, beyond.count);
    let deepest = rings as f64 * f64::from(spacing);
    assert!((beyond.distance.max - deepest).abs() < 0.01, "{beyond:?}");
    let warning = out.report.warnings.iter().find(|w| w.contains("beyond the source's surface"));
    assert!(warning.is_some_and(|w| w.starts_with(&format!("{} of the target's", beyond.count))));
    // They carry the rig of the cut above them: the neck's weights, no expression.
    let n = whole.positions.len();
    for shape in &out.rig.skin.shapes {
        let moved = shape.position_deltas[n..].iter().map(|d| d.norm()).fold(0.0f32, f32::max);
        assert!(moved < 0.002, "{}: the added neck moves by {moved} m", shape.name);
    }
}

/// dev_permuted's eye openings continued 4 cm into the head as sockets (a head modelled
/// with them, matched to the source's openings, which end in a lining behind the lids):
/// the sockets' rims blink with the lids, their depths, where matched past the lining's
/// border, hardly move (stage `beyond_source`), and nothing else changes. Measured: the
/// deepest ring's largest blink 0.61 mm without the fade, 0.11 with it (the vertices there
/// matched inside the lining keep its small deltas); the ring 24 mm in 4.9 → 1.9 mm.
#[test]
fn eye_sockets_beyond_the_source_blink_at_their_rim_and_hardly_move_deep_inside() {
    let (rig, lm) = source();
    let (whole, target_lm) = dev_permuted();
    let loops = border_loops(&whole);
    // The eye openings are the two shortest loops.
    let mut eyes: Vec<u32> = loops[..2].concat();
    eyes.sort_unstable();
    let (rings, step) = (5, Vector3::new(0.0, 0.0, -0.008));
    let sockets = loops_continued(&whole, &eyes, rings, step);
    let faded = run_with(&rig, &lm, &sockets, &target_lm, &Options::default());
    let off = Options { beyond_source_fade: false, ..Options::default() };
    let unfaded = run_with(&rig, &lm, &sockets, &target_lm, &off);
    let beyond = &faded.report.correspondence.beyond_source;
    assert!(beyond.count > eyes.len(), "{beyond:?}");
    assert!((beyond.distance.max - 0.04).abs() < 0.005, "the deepest ring: {beyond:?}");
    assert_eq!(beyond.faded, beyond.count);
    assert_eq!(unfaded.report.correspondence.beyond_source.faded, 0);
    let shape = |out: &transfer::Output, name: &str| {
        out.rig.skin.shapes.iter().find(|s| s.name == name).unwrap().position_deltas.clone()
    };
    let n = whole.positions.len();
    let ring = |k: usize| n + (k - 1) * eyes.len()..n + k * eyes.len();
    let largest =
        |d: &[Vector3<f32>], k: usize| d[ring(k)].iter().map(|v| v.norm()).fold(0.0, f32::max);
    for name in ["eyeBlink_L", "eyeBlink_R"] {
        let (with, without) = (shape(&faded, name), shape(&unfaded, name));
        // Unfaded, the deepest ring still blinks by half a millimetre; faded, by a fifth of that.
        assert!(largest(&without, rings) > 0.0004, "{name}: {}", largest(&without, rings));
        assert!(largest(&with, rings) < 0.25 * largest(&without, rings), "{name}");
        assert!(largest(&with, 3) < 0.5 * largest(&without, 3), "{name}");
        // The first ring, 8 mm in, is within the threshold and blinks with the lids.
        assert_eq!(largest(&with, 1), largest(&without, 1), "{name}");
        assert!(largest(&with, 1) > 0.004, "{name}: {}", largest(&with, 1));
        // The face itself is the same to the bit.
        assert_eq!(with[..n], without[..n], "{name}");
    }
}
