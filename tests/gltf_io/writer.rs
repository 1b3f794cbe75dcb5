//! `write_glb` on rigs built in code: everything the model can hold round-trips, and what
//! glTF cannot hold is refused with a specific error.

use rigtransfer::geometry::math::{Matrix4d, Point3, Vector3, Vector3d};
use rigtransfer::gltf_io::{GltfError, WriteOptions, prepare_glb, prepare_glb_with, write_glb};
use rigtransfer::rig::{
    AttributeKind, Channel, Interpolation, Primitive, PrimitiveMode, Property, Rig, RigError,
    SkinWeights, VertexAttribute,
};
use serde_json::json;

use crate::fixtures::skinned_quad;
use crate::read_ok;
use crate::round_trip::{assert_same_rig, keep};

fn fixture_rig() -> Rig {
    read_ok(&skinned_quad().glb()).0
}

fn attribute(name: &str, components: usize, values: Vec<f32>) -> VertexAttribute {
    VertexAttribute { name: name.into(), kind: AttributeKind::Continuous, components, values }
}

/// The fixture with every optional feature: UVs, colours, tangents, 8 influences, a
/// mirrored skin node, cubic-spline and step channels, point and line primitives.
fn rich_rig() -> Rig {
    let mut rig = fixture_rig();
    let skin_node = rig.skin.node.0;
    rig.nodes[skin_node].local.scale = Vector3d::new(-1.0, 1.0, 1.0);
    rig.nodes[skin_node].local.translation = Vector3d::new(0.5, 0.0, 0.0);
    let surface = &mut rig.skin.surface;
    surface.passthrough = vec![
        attribute("TEXCOORD_0", 2, vec![0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0]),
        attribute("COLOR_0", 4, [0.2, 0.4, 0.6, 1.0].repeat(4)),
        attribute("TANGENT", 4, [1.0, 0.0, 0.0, 1.0].repeat(4)),
    ];
    rig.skin.weights = SkinWeights {
        influences_per_vertex: 8,
        joints: [0, 0, 0, 0, 1, 0, 0, 0].repeat(4),
        weights: [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0].repeat(4),
    };
    let tip = rig.node_named("Tip").expect("Tip");
    rig.clips[0].channels.push(Channel {
        node: tip,
        property: Property::Translation,
        interpolation: Interpolation::CubicSpline,
        times: vec![0.0, 0.5],
        values: [
            [0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, 1.2, 0.0],
            [0.0, 0.0, 0.0],
        ]
        .concat(),
    });
    rig.clips[0].channels.push(Channel {
        node: tip,
        property: Property::Scale,
        interpolation: Interpolation::Step,
        times: vec![0.0, 0.25, 1.0],
        values: [1.0, 1.0, 1.0, 1.1, 1.1, 1.1, 1.0, 1.0, 1.0].to_vec(),
    });
    let points = vec![Point3::new(0.3, 1.6, 0.2), Point3::new(0.3, 1.6, 0.3)];
    rig.influences[0].primitives.push(Primitive {
        mode: PrimitiveMode::Points,
        positions: points.clone(),
        normals: None,
        indices: None,
    });
    rig.influences[0].primitives.push(Primitive {
        mode: PrimitiveMode::Lines,
        positions: points,
        normals: Some(vec![Vector3::y(); 2]),
        indices: Some(vec![0, 1]),
    });
    rig
}

#[test]
fn rich_rig_round_trips() {
    let rig = rich_rig();
    let glb = write_glb(&rig, &json!({"case": "rich"})).expect("writable");
    keep("rich_roundtrip.glb", &glb);
    let (back, warnings) = read_ok(&glb);
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_same_rig(&rig, &back);
    let tangent =
        back.skin.surface.passthrough.iter().find(|a| a.name == "TANGENT").expect("tangent");
    assert_eq!(&tangent.values[..4], &[1.0, 0.0, 0.0, 1.0], "w survives the mirrored node frame");
}

/// The JSON chunk of a GLB.
fn glb_json(glb: &[u8]) -> serde_json::Value {
    let length = u32::from_le_bytes(glb[12..16].try_into().expect("a GLB header")) as usize;
    serde_json::from_slice(&glb[20..20 + length]).expect("JSON chunk")
}

#[test]
fn shapes_that_move_few_vertices_are_written_sparse_and_read_back_the_same() {
    let mut rig = rich_rig();
    let n = rig.skin.surface.positions.len();
    let position_accessor = |glb: &[u8]| {
        let document = glb_json(glb);
        let target = &document["meshes"][0]["primitives"][0]["targets"][0];
        document["accessors"][target["POSITION"].as_u64().expect("accessor") as usize].clone()
    };
    // A shape that moves nothing stores one zero (a sparse accessor stores at least
    // one), one that moves one vertex of four only that vertex, after its index.
    let mut one_corner = vec![Vector3::zeros(); n];
    one_corner[2] = Vector3::new(0.0, 0.0, 0.25);
    for (deltas, name) in [(vec![Vector3::zeros(); n], "nothing"), (one_corner, "one_corner")] {
        rig.skin.shapes[0].position_deltas = deltas;
        rig.skin.shapes[0].normal_deltas = None;
        let glb = write_glb(&rig, &json!(null)).expect("writable");
        keep(&format!("sparse_{name}.glb"), &glb);
        let (back, warnings) = read_ok(&glb);
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_same_rig(&rig, &back);
        let accessor = position_accessor(&glb);
        assert!(accessor.get("bufferView").is_none(), "{name}: {accessor}");
        let stored = accessor.get("sparse").map(|s| s["count"].clone());
        let max_z = accessor["max"][2].as_f64().expect("bounds");
        assert_eq!(stored, Some(json!(1)), "{name}: {accessor}");
        // The bounds are those of the whole array, zeros included.
        let expected_max = if name == "nothing" { 0.0 } else { 0.25 };
        assert_eq!((max_z, accessor["min"][2].as_f64()), (expected_max, Some(0.0)), "{name}");
        // Dense on request, for importers without sparse accessors: the same values.
        let dense = WriteOptions { sparse_morphs: false };
        let mut glb = Vec::new();
        prepare_glb_with(&rig, &json!(null), &dense)
            .expect("writable")
            .write_to(&mut glb)
            .expect("in memory");
        keep(&format!("dense_{name}.glb"), &glb);
        let accessor = position_accessor(&glb);
        assert!(accessor.get("sparse").is_none() && accessor.get("bufferView").is_some());
        assert_same_rig(&rig, &read_ok(&glb).0);
    }
}

#[test]
fn missing_normals_are_computed_facing_the_triangles() {
    let mut rig = fixture_rig();
    rig.skin.surface.normals = None;
    let (back, _) = read_ok(&write_glb(&rig, &json!(null)).expect("writable"));
    let normals = back.skin.surface.normals.expect("computed normals");
    assert!(normals.iter().all(|n| (n - Vector3::z()).norm() < 1e-6), "{normals:?}");
}

#[test]
fn asset_extras_and_landmarks_are_written() {
    let mut rig = fixture_rig();
    rig.landmarks = vec![rigtransfer::rig::NamedPoint {
        name: "tip".into(),
        position: Point3::new(1.0, 2.0, 0.0),
    }];
    let glb = write_glb(&rig, &json!({"job": "42"})).expect("writable");
    let json_len = u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize;
    let doc: serde_json::Value =
        serde_json::from_slice(&glb[20..20 + json_len]).expect("json chunk");
    assert_eq!(doc["asset"]["extras"], json!({"job": "42"}));
    let skin_node = &doc["nodes"][rig.skin.node.0];
    assert_eq!(
        skin_node["extras"]["landmarks"],
        json!([{"name": "tip", "position": [1.0, 2.0, 0.0]}])
    );
    assert_eq!(read_ok(&glb).0.landmarks, rig.landmarks);
}

#[test]
fn inverse_bind_matrices_are_recomputed_from_the_node_chain() {
    let mut rig = fixture_rig();
    rig.inverse_bind = vec![Matrix4d::identity(); 2]; // what a broken input file said
    let (back, warnings) = read_ok(&write_glb(&rig, &json!(null)).expect("writable"));
    assert!(warnings.is_empty(), "the written bind pose agrees with the node chain: {warnings:?}");
    let tip_ibm = back.inverse_bind[1];
    assert!((tip_ibm[(1, 3)] + 1.0).abs() < 1e-12, "{tip_ibm}");
}

#[test]
fn invalid_rigs_are_refused() {
    let mut rig = fixture_rig();
    rig.skin.joints.push(rig.skin.joints[0]);
    rig.inverse_bind.push(Matrix4d::identity());
    assert!(matches!(
        write_glb(&rig, &json!(null)),
        Err(GltfError::InvalidRig(RigError::DuplicateJoint { .. }))
    ));
}

/// A change that makes a valid rig unwritable.
type Breakage = fn(&mut Rig);

#[test]
fn unwritable_data_is_named() {
    let cases: [(&str, Breakage); 8] = [
        ("POSITION", |r: &mut Rig| r.skin.surface.positions[1].y = f32::NAN),
        ("passthrough attribute \"UV\"", |r: &mut Rig| {
            r.skin.surface.passthrough.push(attribute("UV", 2, vec![0.0; 8]))
        }),
        ("custom attribute \"_REGION\"", |r: &mut Rig| {
            r.skin.attributes[0].components = 5;
            r.skin.attributes[0].values = vec![0.0; 20];
        }),
        ("skin weights", |r: &mut Rig| {
            r.skin.weights = SkinWeights {
                influences_per_vertex: 9,
                joints: vec![0; 36],
                weights: vec![0.1; 36],
            }
        }),
        ("shape \"smile\"", |r: &mut Rig| r.skin.shapes[0].position_deltas[0].x = f32::INFINITY),
        ("channel 0 of clip \"Wave\"", |r: &mut Rig| r.clips[0].channels[0].times = vec![1.0, 0.5]),
        ("channel 1 of clip \"Wave\"", |r: &mut Rig| {
            r.clips[0].channels[1].node = r.node_named("Tip").expect("Tip")
        }),
        ("influence object \"ToothMesh\"", |r: &mut Rig| {
            let skin_node = r.skin.node;
            r.influences[0].node = skin_node;
        }),
    ];
    for (what, break_it) in cases {
        let mut rig = fixture_rig();
        break_it(&mut rig);
        let err = write_glb(&rig, &json!(null)).err().unwrap_or_else(|| panic!("{what}: written"));
        assert!(err.to_string().contains(what), "{what}: {err}");
    }
}

#[test]
fn singular_frames_are_refused() {
    let mut rig = fixture_rig();
    let skin_node = rig.skin.node.0;
    rig.nodes[skin_node].local.scale = Vector3d::new(1.0, 0.0, 1.0);
    assert_eq!(
        write_glb(&rig, &json!(null)),
        Err(GltfError::Singular { node_idx: skin_node, name: "Skin".into() })
    );
}

#[test]
fn mirrored_frames_keep_scene_winding() {
    // The rich rig's skin node mirrors: the file must hold reversed triangles, and reading
    // it back must give scene triangles whose geometric normal agrees with the normals.
    let rig = rich_rig();
    let glb = write_glb(&rig, &json!(null)).expect("writable");
    let json_len = u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize;
    let doc: serde_json::Value =
        serde_json::from_slice(&glb[20..20 + json_len]).expect("json chunk");
    let tooth_mode = &doc["meshes"][1]["primitives"][0]["mode"];
    assert_eq!(tooth_mode, &json!(4), "the tooth is not mirrored and keeps its mode");
    let (back, _) = read_ok(&glb);
    let p = &back.skin.surface.positions;
    let normals = back.skin.surface.normals.as_ref().expect("normals");
    for t in &back.skin.surface.triangles {
        let [a, b, c] = t.map(|i| p[i as usize]);
        let face = (b - a).cross(&(c - a));
        assert!(
            face.dot(&normals[t[0] as usize]) > 0.0,
            "triangle {t:?} faces away from its normals"
        );
    }
}

#[test]
fn mirrored_influence_strips_become_triangle_lists() {
    let mut rig = fixture_rig();
    let tooth = rig.influences[0].node.0;
    rig.nodes[tooth].local.scale = Vector3d::new(1.0, 1.0, -1.0);
    rig.influences[0].primitives[0].mode = PrimitiveMode::TriangleStrip;
    rig.influences[0].primitives[0].indices = Some(vec![0, 1, 2]);
    let (back, _) = read_ok(&write_glb(&rig, &json!(null)).expect("writable"));
    let p = &back.influences[0].primitives[0];
    assert_eq!((p.mode, p.indices.as_deref()), (PrimitiveMode::Triangles, Some(&[0, 1, 2][..])));
    assert_eq!(p.positions, rig.influences[0].primitives[0].positions);
}

/// A sink that takes `room` bytes, then fails.
struct FullDisk {
    room: usize,
    taken: Vec<u8>,
}

impl std::io::Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.taken.len() + buf.len() > self.room {
            return Err(std::io::Error::new(std::io::ErrorKind::StorageFull, "disk full"));
        }
        self.taken.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The ICT rig (53 shapes with normal deltas: the streamed part) written by streaming is
/// the file `write_glb` makes, of the announced length, and reads back with its shapes;
/// a sink that fails part way through the morph data makes `write_to` fail.
#[test]
fn streamed_glb_is_the_in_memory_one_and_sink_errors_surface() {
    let (rig, _) = crate::ict::source();
    let prepared = prepare_glb(rig, &json!({"case": "streamed"})).expect("writable");
    let mut streamed = Vec::new();
    prepared.write_to(&mut streamed).expect("in memory");
    assert_eq!(streamed.len() as u64, prepared.len());
    let glb = write_glb(rig, &json!({"case": "streamed"})).expect("writable");
    assert!(streamed == glb, "streamed and in-memory GLBs differ");
    let (back, _) = read_ok(&streamed);
    assert_eq!(back.skin.shapes.len(), rig.skin.shapes.len());
    for (a, b) in back.skin.shapes.iter().zip(&rig.skin.shapes) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.position_deltas, b.position_deltas, "shape {}", a.name);
    }
    let mut disk = FullDisk { room: streamed.len() - 1_000_000, taken: Vec::new() };
    let err = prepared.write_to(&mut disk).expect_err("the sink fills up");
    assert_eq!(err.kind(), std::io::ErrorKind::StorageFull);
    assert!(disk.taken == streamed[..disk.taken.len()], "what was written is the file's start");
}
