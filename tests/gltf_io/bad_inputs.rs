//! Bad inputs: each fails cleanly with a specific error that says where the problem is.

use rigtransfer::gltf_io::{GltfError, Limits, read_rig, read_target};
use serde_json::json;

use crate::fixtures::{glb_from_parts, skinned_quad, static_target};
use crate::{read_err, read_ok};

#[test]
fn the_fixture_itself_is_valid() {
    let (rig, warnings) = read_ok(&skinned_quad().glb());
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(rig.skin.n_vertices(), 4);
    assert_eq!(rig.skin.surface.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(rig.skin.shapes[0].name, "smile");
    assert_eq!(rig.clips[0].channels.len(), 2);
}

#[test]
fn not_gltf() {
    assert_eq!(read_err(b"hello world"), GltfError::NotGltf);
    assert_eq!(read_err(b""), GltfError::NotGltf);
    assert_eq!(read_err(b"hello").to_string(), "not a glTF file (expected GLB magic or JSON)");
}

#[test]
fn truncated_glb() {
    let glb = skinned_quad().glb();
    let cut = &glb[..glb.len() - 10];
    assert_eq!(
        read_err(cut),
        GltfError::GlbLength { declared: glb.len() as u64, actual: cut.len() as u64 }
    );
    assert!(matches!(read_err(&glb[..7]), GltfError::GlbLength { .. }));
}

#[test]
fn chunk_length_past_the_end() {
    let mut glb = skinned_quad().glb();
    glb[12..16].copy_from_slice(&1_000_000u32.to_le_bytes());
    assert!(matches!(
        read_err(&glb),
        GltfError::GlbChunkPastEnd { chunk_idx: 0, offset: 12, needed: 1_000_008, .. }
    ));
}

#[test]
fn invalid_json() {
    let err = read_err(b"{\"asset\": {\"version\": \"2.0\"},\n \"nodes\": [}");
    assert!(matches!(err, GltfError::Json { line: 2, .. }), "{err}");
    let err = read_err(&glb_from_parts(b"{\"asset\": 12}", None));
    assert!(matches!(err, GltfError::Json { .. }), "{err}");
}

#[test]
fn accessor_past_its_buffer_view() {
    let mut f = skinned_quad();
    f.json["accessors"][0]["byteOffset"] = json!(8);
    assert_eq!(
        read_err(&f.glb()),
        GltfError::AccessorOutOfView { accessor_idx: 0, view_idx: 0, end: 56, view_len: 48 }
    );
}

#[test]
fn buffer_view_past_its_buffer() {
    let mut f = skinned_quad();
    f.json["bufferViews"][0]["byteLength"] = json!(100_000);
    assert!(matches!(
        read_err(&f.glb()),
        GltfError::ViewOutOfBuffer { view_idx: 0, buffer_idx: 0, .. }
    ));
}

#[test]
fn absurd_accessor_count() {
    let mut f = skinned_quad();
    f.json["accessors"][1]["count"] = json!(1_000_000_000_000u64);
    let err = read_err(&f.glb());
    assert!(matches!(err, GltfError::LimitExceeded { value: 1_000_000_000_000, .. }), "{err}");
    let mut f = skinned_quad();
    f.json["accessors"][0]["count"] = json!(u64::MAX);
    assert!(matches!(read_err(&f.glb()), GltfError::LimitExceeded { .. }));
}

#[test]
fn wrong_component_type() {
    let mut f = skinned_quad();
    f.json["accessors"][0]["componentType"] = json!(5123);
    let err = read_err(&f.glb());
    assert_eq!(
        err.to_string(),
        "accessor 0 (POSITION of mesh \"Skin\" primitive 0) is VEC3 of UNSIGNED_SHORT, \
         but POSITION of mesh \"Skin\" primitive 0 must be VEC3 of FLOAT (with \
         KHR_mesh_quantization also of BYTE/UNSIGNED_BYTE/SHORT/UNSIGNED_SHORT, normalized or not)"
    );
    let mut f = skinned_quad();
    f.json["accessors"][2]["count"] = json!(1);
    assert!(matches!(
        read_err(&f.glb()),
        GltfError::CountMismatch { accessor_idx: 2, count: 1, expected: 4, .. }
    ));
    let mut f = skinned_quad();
    f.json["accessors"][2]["componentType"] = json!(5126);
    assert!(
        matches!(read_err(&f.glb()), GltfError::AccessorFormat { accessor_idx: 2, .. }),
        "float JOINTS_0"
    );
    let mut f = skinned_quad();
    f.json["accessors"][5]["componentType"] = json!(5122);
    assert!(
        matches!(read_err(&f.glb()), GltfError::AccessorFormat { accessor_idx: 5, .. }),
        "signed indices"
    );
}

#[test]
fn indices_out_of_range() {
    let mut f = skinned_quad();
    f.set_u16("indices", 4, 9);
    assert_eq!(
        read_err(&f.glb()),
        GltfError::IndexOutOfRange {
            mesh: "Skin".into(),
            primitive_idx: 0,
            position: 4,
            index: 9,
            n_vertices: 4
        }
    );
}

#[test]
fn indices_not_a_multiple_of_three() {
    let mut f = skinned_quad();
    f.json["accessors"][5]["count"] = json!(5);
    assert_eq!(
        read_err(&f.glb()),
        GltfError::IndexCount { mesh: "Skin".into(), primitive_idx: 0, count: 5, multiple: 3 }
    );
}

#[test]
fn nan_position() {
    let mut f = skinned_quad();
    f.set_f32("positions", 3 * 2 + 1, f32::NAN);
    let GltfError::NonFinite { accessor_idx, attribute, element_idx } = read_err(&f.glb()) else {
        panic!("expected a non-finite error")
    };
    assert_eq!((accessor_idx, element_idx), (0, 2));
    assert!(attribute.starts_with("POSITION"), "{attribute}");
}

#[test]
fn nan_weight_normal_delta_ibm_and_key() {
    let cases = [
        ("weights", 5, 3, "WEIGHTS_0"),
        ("smile", 4, 6, "morph target"),
        ("ibm", 20, 7, "inverseBind"),
        ("rotations", 6, 10, "output"),
    ];
    for (view, index, accessor, what) in cases {
        let mut f = skinned_quad();
        f.set_f32(view, index, f32::INFINITY);
        let err = read_err(&f.glb());
        let GltfError::NonFinite { accessor_idx, attribute, .. } = &err else {
            panic!("{view}: {err}")
        };
        assert_eq!(*accessor_idx, accessor, "{view}");
        assert!(attribute.contains(what), "{view}: {attribute}");
    }
}

#[test]
fn node_cycle_and_two_parents() {
    let mut f = skinned_quad();
    f.json["nodes"][3]["children"] = json!([1]);
    assert!(matches!(
        read_err(&f.glb()),
        GltfError::NodeCycle { .. } | GltfError::NodeTwoParents { .. }
    ));
    let mut f = skinned_quad();
    f.json["nodes"][3]["children"] = json!([0]);
    let err = read_err(&f.glb());
    assert!(matches!(err, GltfError::NodeCycle { .. }), "{err}");
    assert!(err.to_string().contains("cycle"), "{err}");
    let mut f = skinned_quad();
    f.json["nodes"][2]["children"] = json!([3]);
    assert_eq!(
        read_err(&f.glb()),
        GltfError::NodeTwoParents {
            node_idx: 3,
            name: "Tooth".into(),
            first_parent: 1,
            second_parent: 2
        }
    );
}

#[test]
fn joint_out_of_range() {
    let mut f = skinned_quad();
    // Vertex 2, slot 1 has weight 0.75: point it at joint 7 of 2.
    f.set_u8("joints", 2 * 4 + 1, 7);
    assert_eq!(
        read_err(&f.glb()),
        GltfError::JointOutOfRange { vertex_idx: 2, joint: 7, n_joints: 2 }
    );
    let mut f = skinned_quad();
    f.json["skins"][0]["joints"] = json!([0, 9]);
    assert!(
        matches!(read_err(&f.glb()), GltfError::Invalid { .. }),
        "skin joint node out of range"
    );
}

#[test]
fn no_skinned_mesh() {
    let mut f = skinned_quad();
    f.json["nodes"][2].as_object_mut().expect("node").remove("skin");
    assert_eq!(read_err(&f.glb()), GltfError::NoSkinnedMesh);
    assert_eq!(read_err(&f.glb()).to_string(), "no skinned mesh in the source rig");
}

#[test]
fn target_without_triangles() {
    let mut f = static_target();
    f.json["accessors"][5]["count"] = json!(0);
    let err = read_target(&f.glb(), None, &Limits::default()).expect_err("no triangles");
    assert_eq!(err, GltfError::NoTriangles { mesh: "Face".into() });
    let err = read_target(b"v 0 0 0\nv 1 0 0\n", None, &Limits::default())
        .expect_err("obj without faces");
    assert!(matches!(err, GltfError::NoTriangles { .. }));
    let mut f = static_target();
    f.json["meshes"][0]["primitives"][0]["mode"] = json!(0);
    let err = read_target(&f.glb(), None, &Limits::default()).expect_err("points");
    assert!(matches!(err, GltfError::PrimitiveMode { .. }), "{err}");
}

#[test]
fn static_target_reads() {
    let (surface, warnings) =
        read_target(&static_target().glb(), None, &Limits::default()).expect("valid");
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!((surface.positions.len(), surface.triangles.len()), (4, 2));
    let err =
        read_target(&static_target().glb(), Some("Eyes"), &Limits::default()).expect_err("unknown");
    assert_eq!(err.to_string(), "no mesh named \"Eyes\"; available: Face");
    assert_eq!(read_target(b"\x00\x01binary", None, &Limits::default()), Err(GltfError::NotMesh));
}

#[test]
fn external_uri_buffers_are_refused() {
    for uri in [
        "file:///etc/passwd",
        "rig.bin",
        "../../secret.bin",
        "http://example.com/rig.bin",
        "https://x/y",
    ] {
        let err = read_err(&skinned_quad().gltf_with_uri(uri));
        assert_eq!(
            err,
            GltfError::ExternalUri { what: "buffer 0".into(), uri: uri.into() },
            "{uri}"
        );
        assert!(err.to_string().contains("never opened"), "{err}");
    }
}

#[test]
fn images_are_never_opened() {
    let mut f = skinned_quad();
    f.json["images"] = json!([{"uri": "file:///etc/passwd"}, {"uri": "texture.png"}]);
    let (_, warnings) = read_ok(&f.glb());
    assert!(warnings.is_empty());
}

#[test]
fn sizes_above_limits() {
    let glb = skinned_quad().glb();
    let cases: [(Limits, &str); 7] = [
        (Limits { max_input_bytes: 100, ..Limits::default() }, "input size"),
        (Limits { max_vertices: 3, ..Limits::default() }, "vertex count"),
        (Limits { max_nodes: 3, ..Limits::default() }, "node count"),
        (Limits { max_joints: 1, ..Limits::default() }, "joint count"),
        (Limits { max_shapes: 0, ..Limits::default() }, "morph target count"),
        (Limits { max_animation_keys: 3, ..Limits::default() }, "animation key count"),
        (Limits { max_accessor_count: 3, ..Limits::default() }, "element count"),
    ];
    for (limits, what) in cases {
        let err = read_rig(&glb, None, &limits).err().unwrap_or_else(|| panic!("{what}: accepted"));
        let GltfError::LimitExceeded { what: message, value, limit } = &err else {
            panic!("{what}: {err}")
        };
        assert!(message.contains(what), "{what}: {message}");
        assert!(value > limit);
    }
    let limits = Limits { max_triangles: 1, ..Limits::default() };
    assert!(matches!(
        read_target(&static_target().glb(), None, &limits),
        Err(GltfError::LimitExceeded { .. })
    ));
}

#[test]
fn obj_with_a_bad_face_index() {
    let obj = b"o Face\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n";
    let err = read_target(obj, None, &Limits::default()).expect_err("index 4 of 3");
    assert_eq!(err, GltfError::ObjFaceIndex { line: 6, index: 4, n_vertices: 3 });
    assert_eq!(err.to_string(), "OBJ line 6: face index 4 is out of range for 3 vertices");
}

#[test]
fn channel_on_a_missing_node_and_bad_keys() {
    let mut f = skinned_quad();
    f.json["animations"][0]["channels"][0]["target"]["node"] = json!(42);
    assert!(matches!(read_err(&f.glb()), GltfError::ChannelNode { node_idx: 42, n_nodes: 4, .. }));
    let mut f = skinned_quad();
    f.set_f32("times", 1, 0.0);
    assert!(matches!(read_err(&f.glb()), GltfError::KeyTimes { key_idx: 1, .. }));
    let mut f = skinned_quad();
    f.json["accessors"][11]["count"] = json!(1);
    assert!(matches!(read_err(&f.glb()), GltfError::SamplerOutput { count: 1, expected: 2, .. }));
}

#[test]
fn weights_channel_on_another_node_is_dropped_with_a_warning() {
    let mut f = skinned_quad();
    f.json["animations"][0]["channels"][1]["target"]["node"] = json!(3);
    let (rig, warnings) = read_ok(&f.glb());
    assert_eq!(rig.clips[0].channels.len(), 1);
    assert!(warnings.iter().any(|w| w.contains("dropped")), "{warnings:?}");
}

#[test]
fn unnormalised_weights_are_renormalised_with_a_warning() {
    let mut f = skinned_quad();
    f.set_f32("weights", 0, 2.0);
    let (rig, warnings) = read_ok(&f.glb());
    assert_eq!(rig.skin.weights.weights[0], 1.0);
    assert!(
        warnings.iter().any(|w| w.contains("1 vertices had skin weights not summing to 1")),
        "{warnings:?}"
    );
}

#[test]
fn wrong_inverse_bind_matrices_warn_about_the_rest_pose() {
    let mut f = skinned_quad();
    f.set_f32("ibm", 16 + 13, 0.0); // Tip's IBM loses its −1 translation.
    let (_, warnings) = read_ok(&f.glb());
    assert!(warnings.iter().any(|w| w.contains("skinned rest pose")), "{warnings:?}");
}

#[test]
fn sparse_morph_targets_are_read() {
    let mut f = skinned_quad();
    // Replace the dense `smile` accessor by a sparse one: vertices 2 and 3 only.
    let smile = f.offset("smile");
    f.bin.extend([2u8, 3, 0, 0]);
    let indices_at = f.bin.len() - 4;
    f.json["bufferViews"]
        .as_array_mut()
        .expect("views")
        .push(json!({"buffer": 0, "byteOffset": indices_at, "byteLength": 2}));
    f.json["buffers"][0]["byteLength"] = json!(f.bin.len());
    let n_views = f.json["bufferViews"].as_array().expect("views").len();
    f.json["bufferViews"]
        .as_array_mut()
        .expect("views")
        .push(json!({"buffer": 0, "byteOffset": smile + 24, "byteLength": 24}));
    f.json["accessors"][6] = json!({
        "componentType": 5126, "count": 4, "type": "VEC3", "min": [0.0, 0.0, 0.0], "max": [0.0, 0.0, 0.2],
        "sparse": {"count": 2, "indices": {"bufferView": n_views - 1, "componentType": 5121}, "values": {"bufferView": n_views}},
    });
    let (rig, warnings) = read_ok(&f.glb());
    assert!(warnings.is_empty(), "{warnings:?}");
    let z: Vec<f32> = rig.skin.shapes[0].position_deltas.iter().map(|d| d.z).collect();
    assert_eq!(z, vec![0.0, 0.0, 0.1, 0.2]);
}

#[test]
fn matrix_nodes_and_strips_are_accepted() {
    let mut f = skinned_quad();
    f.json["nodes"][1] =
        json!({"name": "Tip", "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,1,0,1], "children": [3]});
    f.set_u16("indices", 0, 1);
    f.set_u16("indices", 1, 2);
    f.set_u16("indices", 2, 0);
    f.set_u16("indices", 3, 3);
    f.json["accessors"][5]["count"] = json!(4);
    f.json["meshes"][0]["primitives"][0]["mode"] = json!(5);
    let (rig, warnings) = read_ok(&f.glb());
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(rig.skin.surface.triangles, vec![[1, 2, 0], [2, 3, 0]]);
}

#[test]
fn mutated_files_never_panic() {
    // A seeded walk over byte flips and truncations of the fixture, both as GLB and as
    // JSON text: every outcome must be an `Ok` or an `Err`, never a panic.
    let glb = skinned_quad().glb();
    let text = skinned_quad().gltf_text();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for round in 0..3000 {
        let base = if round % 2 == 0 { &glb } else { &text };
        let mut bytes = base.clone();
        let n_flips = 1 + (next() % 4) as usize;
        for _ in 0..n_flips {
            let at = (next() % bytes.len() as u64) as usize;
            bytes[at] = (next() & 0xFF) as u8;
        }
        if round % 7 == 0 {
            bytes.truncate((next() % bytes.len() as u64) as usize);
        }
        let _ = read_rig(&bytes, None, &Limits::default());
        let _ = read_target(&bytes, None, &Limits::default());
    }
}
