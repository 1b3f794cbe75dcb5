//! A skinned rig packed as gltfpack packs one (`KHR_mesh_quantization`, dequantization in
//! the inverse bind matrices), shared by the reader's and the CLI's tests.

#![allow(
    clippy::unwrap_used,
    reason = "a fixture built from the ICT source, whose layout the tests depend on"
)]

/// The GLB's JSON and BIN chunks (the ICT files have both, JSON first).
fn glb_chunks(glb: &[u8]) -> (serde_json::Value, Vec<u8>) {
    let word = |at: usize| u32::from_le_bytes(glb[at..at + 4].try_into().unwrap()) as usize;
    let json_len = word(12);
    let json = serde_json::from_slice(&glb[20..20 + json_len]).expect("JSON chunk");
    let bin_at = 20 + json_len;
    (json, glb[bin_at + 8..bin_at + 8 + word(bin_at)].to_vec())
}

/// Where accessor `idx`'s tightly packed floats start in the BIN chunk.
fn float_offset(json: &serde_json::Value, idx: usize) -> usize {
    let accessor = &json["accessors"][idx];
    let view = &json["bufferViews"][accessor["bufferView"].as_u64().unwrap() as usize];
    assert_eq!(accessor["componentType"], 5126, "accessor {idx} holds floats");
    assert!(view.get("byteStride").is_none(), "accessor {idx} is tightly packed");
    (view["byteOffset"].as_u64().unwrap_or(0) + accessor["byteOffset"].as_u64().unwrap_or(0))
        as usize
}

/// Accessor `idx`'s float positions quantized as gltfpack quantizes a skinned mesh's:
/// normalized SHORTs (8-byte stride) in the cube of side 2·`half` about `centre`, the
/// centre of their bounding box, appended as a new view and accessor. Answers that
/// accessor, `centre` and `half`.
fn quantize_positions(
    json: &mut serde_json::Value,
    bin: &mut Vec<u8>,
    idx: usize,
) -> (usize, [f32; 3], f32) {
    let get = |at: usize| f32::from_le_bytes(bin[at..at + 4].try_into().unwrap());
    let n = json["accessors"][idx]["count"].as_u64().unwrap() as usize;
    let at = float_offset(json, idx);
    let positions: Vec<[f32; 3]> =
        (0..n).map(|v| std::array::from_fn(|c| get(at + 12 * v + 4 * c))).collect();
    let lo: [f32; 3] =
        std::array::from_fn(|c| positions.iter().map(|p| p[c]).fold(f32::MAX, f32::min));
    let hi: [f32; 3] =
        std::array::from_fn(|c| positions.iter().map(|p| p[c]).fold(f32::MIN, f32::max));
    let centre: [f32; 3] = std::array::from_fn(|c| (lo[c] + hi[c]) / 2.0);
    let half = (0..3).map(|c| (hi[c] - lo[c]) / 2.0).fold(0.0f32, f32::max);
    let (mut quantized, mut q_lo, mut q_hi) = (Vec::new(), [i16::MAX; 3], [i16::MIN; 3]);
    for p in &positions {
        for c in 0..3 {
            let q = ((p[c] - centre[c]) / half * 32767.0).round() as i16;
            (q_lo[c], q_hi[c]) = (q_lo[c].min(q), q_hi[c].max(q));
            quantized.extend(q.to_le_bytes());
        }
        quantized.extend([0u8; 2]);
    }
    let view = push_view(json, bin, &quantized, Some(8));
    json["bufferViews"][view]["target"] = 34962.into();
    let accessor = push_accessor(
        json,
        serde_json::json!({
            "bufferView": view, "componentType": 5122, "normalized": true, "count": n,
            "type": "VEC3", "min": q_lo, "max": q_hi
        }),
    );
    (accessor, centre, half)
}

/// `source` (the ICT `source_rig.glb`) as gltfpack packs a skinned mesh: the skin's positions quantized to
/// normalized SHORTs (8-byte stride) in a cube of side 2·`half` about `centre`, its morph
/// deltas in those units, and the dequantization `T(centre)·S(half)` folded into every
/// inverse bind matrix, since glTF ignores a skinned mesh node's transform. The lower
/// teeth are skinned to the jaw and packed the same way (see
/// [`skin_the_lower_teeth_to_the_jaw_packed`]), so a skinned influence object is placed
/// by its binds too. Answers the file and the skin's quantization step.
pub fn source_packed_as_gltfpack_packs_a_skin(source: &[u8]) -> (Vec<u8>, f32) {
    let (mut json, mut bin) = glb_chunks(source);
    let get = |bin: &[u8], at: usize| f32::from_le_bytes(bin[at..at + 4].try_into().unwrap());
    let face = json["nodes"].as_array().unwrap().iter().position(|n| n["name"] == "Face").unwrap();
    let mesh = json["nodes"][face]["mesh"].as_u64().unwrap() as usize;
    let skin = json["nodes"][face]["skin"].as_u64().unwrap() as usize;
    let primitive = json["meshes"][mesh]["primitives"][0].clone();
    let positions_idx = primitive["attributes"]["POSITION"].as_u64().unwrap() as usize;
    let n = json["accessors"][positions_idx]["count"].as_u64().unwrap() as usize;
    let (quantized, centre, half) = quantize_positions(&mut json, &mut bin, positions_idx);
    json["meshes"][mesh]["primitives"][0]["attributes"]["POSITION"] = quantized.into();
    // Morph position deltas in the quantized units (normals keep theirs: the scale is uniform).
    for target in primitive["targets"].as_array().unwrap() {
        let idx = target["POSITION"].as_u64().unwrap() as usize;
        let at = float_offset(&json, idx);
        for k in 0..3 * n {
            let v = get(&bin, at + 4 * k) / half;
            bin[at + 4 * k..at + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        for bound in ["min", "max"] {
            if let Some(values) =
                json["accessors"][idx].get_mut(bound).and_then(|b| b.as_array_mut())
            {
                for v in values {
                    *v = (v.as_f64().unwrap() / f64::from(half)).into();
                }
            }
        }
    }
    // IBM_j · T(centre) · S(half), column-major.
    let ibm_idx = json["skins"][skin]["inverseBindMatrices"].as_u64().unwrap() as usize;
    let at = float_offset(&json, ibm_idx);
    let dequantize = nalgebra::Matrix4::new_translation(&nalgebra::Vector3::from(centre))
        * nalgebra::Matrix4::new_scaling(half);
    for j in 0..json["skins"][skin]["joints"].as_array().unwrap().len() {
        let base = at + 64 * j;
        let ibm = nalgebra::Matrix4::from_iterator((0..16).map(|k| get(&bin, base + 4 * k)));
        for (k, v) in (ibm * dequantize).iter().enumerate() {
            bin[base + 4 * k..base + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    skin_the_lower_teeth_to_the_jaw_packed(&mut json, &mut bin);
    json["buffers"][0]["byteLength"] = bin.len().into();
    json["extensionsUsed"] = serde_json::json!(["KHR_mesh_quantization"]);
    json["extensionsRequired"] = serde_json::json!(["KHR_mesh_quantization"]);
    let glb = glb_from_parts(&serde_json::to_vec(&json).unwrap(), &bin);
    (glb, half / 32767.0)
}

/// A GLB of a JSON and a BIN chunk, each padded as the spec requires.
pub fn glb_from_parts(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let pad = |bytes: &[u8], fill: u8| {
        let mut out = bytes.to_vec();
        out.resize(out.len().next_multiple_of(4), fill);
        out
    };
    let (json, bin) = (pad(json, b' '), pad(bin, 0));
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend(u32::try_from(28 + json.len() + bin.len()).unwrap().to_le_bytes());
    out.extend(u32::try_from(json.len()).unwrap().to_le_bytes());
    out.extend(b"JSON");
    out.extend(&json);
    out.extend(u32::try_from(bin.len()).unwrap().to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    out
}

/// Each node's world matrix (f64), from its `matrix` or TRS and its parents'.
fn node_worlds(json: &serde_json::Value) -> Vec<nalgebra::Matrix4<f64>> {
    let nodes = json["nodes"].as_array().unwrap();
    let mut parent = vec![None; nodes.len()];
    for (i, node) in nodes.iter().enumerate() {
        for child in node["children"].as_array().into_iter().flatten() {
            parent[child.as_u64().unwrap() as usize] = Some(i);
        }
    }
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    };
    let local = |node: &serde_json::Value| {
        if let Some(m) = node.get("matrix") {
            return nalgebra::Matrix4::from_column_slice(&floats(m));
        }
        let t = node.get("translation").map_or(vec![0.0; 3], floats);
        let r = node.get("rotation").map_or(vec![0.0, 0.0, 0.0, 1.0], floats);
        let s = node.get("scale").map_or(vec![1.0; 3], floats);
        let rotation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r[3], r[0], r[1], r[2],
        ));
        nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(t[0], t[1], t[2]))
            * rotation.to_homogeneous()
            * nalgebra::Matrix4::new_nonuniform_scaling(&nalgebra::Vector3::new(s[0], s[1], s[2]))
    };
    (0..nodes.len())
        .map(|mut i| {
            let mut world = local(&nodes[i]);
            while let Some(p) = parent[i] {
                world = local(&nodes[p]) * world;
                i = p;
            }
            world
        })
        .collect()
}

/// Appends `bytes` to the BIN chunk as a new buffer view (4-byte aligned); its index.
fn push_view(
    json: &mut serde_json::Value,
    bin: &mut Vec<u8>,
    bytes: &[u8],
    stride: Option<usize>,
) -> usize {
    bin.resize(bin.len().next_multiple_of(4), 0);
    let mut view =
        serde_json::json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len() });
    if let Some(stride) = stride {
        view["byteStride"] = stride.into();
    }
    bin.extend(bytes);
    let views = json["bufferViews"].as_array_mut().unwrap();
    views.push(view);
    views.len() - 1
}

fn push_accessor(json: &mut serde_json::Value, accessor: serde_json::Value) -> usize {
    let accessors = json["accessors"].as_array_mut().unwrap();
    accessors.push(accessor);
    accessors.len() - 1
}

/// The ICT rig's `TeethLower` (an influence object, a child of the jaw, not skinned) as a
/// rig that skins it to the jaw would have it packed by gltfpack: a skin of one joint,
/// `Jaw`, with every vertex's weight on it and the inverse bind matrix
/// `W_jaw⁻¹ · W_teeth · T(centre) · S(half)`, its positions quantized to normalized SHORTs
/// in the cube of side 2·`half` about `centre`. Skinned, the teeth sit where their node
/// chain put them before; read through the node chain, at their quantized size about
/// their node's origin.
fn skin_the_lower_teeth_to_the_jaw_packed(json: &mut serde_json::Value, bin: &mut Vec<u8>) {
    let named = |json: &serde_json::Value, name: &str| {
        json["nodes"].as_array().unwrap().iter().position(|n| n["name"] == name).unwrap()
    };
    let (teeth, jaw) = (named(json, "TeethLower"), named(json, "Jaw"));
    let worlds = node_worlds(json);
    let mesh = json["nodes"][teeth]["mesh"].as_u64().unwrap() as usize;
    assert_eq!(json["meshes"][mesh]["primitives"].as_array().unwrap().len(), 1);
    let positions_idx =
        json["meshes"][mesh]["primitives"][0]["attributes"]["POSITION"].as_u64().unwrap() as usize;
    let n = json["accessors"][positions_idx]["count"].as_u64().unwrap() as usize;
    let (quantized, centre, half) = quantize_positions(json, bin, positions_idx);
    let view = push_view(json, bin, &vec![0u8; 4 * n], None);
    let joints = push_accessor(
        json,
        serde_json::json!({ "bufferView": view, "componentType": 5121, "count": n, "type": "VEC4" }),
    );
    let one: Vec<u8> = [1.0f32, 0.0, 0.0, 0.0].iter().flat_map(|w| w.to_le_bytes()).collect();
    let view = push_view(json, bin, &one.repeat(n), None);
    let weights = push_accessor(
        json,
        serde_json::json!({ "bufferView": view, "componentType": 5126, "count": n, "type": "VEC4" }),
    );
    let dequantize =
        nalgebra::Matrix4::<f64>::new_translation(&nalgebra::Vector3::from(centre).cast())
            * nalgebra::Matrix4::new_scaling(f64::from(half));
    let ibm: nalgebra::Matrix4<f64> =
        worlds[jaw].try_inverse().unwrap() * worlds[teeth] * dequantize;
    let ibm: Vec<u8> = ibm.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect();
    let view = push_view(json, bin, &ibm, None);
    let ibm = push_accessor(
        json,
        serde_json::json!({ "bufferView": view, "componentType": 5126, "count": 1, "type": "MAT4" }),
    );
    let attributes = &mut json["meshes"][mesh]["primitives"][0]["attributes"];
    attributes["POSITION"] = quantized.into();
    attributes["JOINTS_0"] = joints.into();
    attributes["WEIGHTS_0"] = weights.into();
    let skins = json["skins"].as_array_mut().unwrap();
    skins.push(serde_json::json!({ "joints": [jaw], "inverseBindMatrices": ibm, "name": "TeethLowerSkin" }));
    json["nodes"][teeth]["skin"] = (skins.len() - 1).into();
}
