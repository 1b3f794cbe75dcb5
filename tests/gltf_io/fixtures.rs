//! A tiny skinned rig, generated in code, that the bad-input tests mutate.
//!
//! The rig: a 1 × 2 quad `Skin` (4 vertices, 2 triangles) skinned to joints `Root` and
//! `Tip` (Tip sits at y = 1 under Root), one morph target `smile`, a custom label
//! attribute `_REGION`, an influence object `Tooth` (one triangle) under `Tip`, and a
//! clip `Wave` that rotates `Tip` and animates the `smile` weight.
//!
//! Every buffer view is recorded by name, so a test can poke a value into the BIN data
//! (`set_f32`, `set_u8`) or edit the JSON (`json`) and then write the file as a GLB
//! (`glb`) or as a `.gltf` with a base64 `data:` buffer (`gltf_text`).

use base64::Engine as _;
use serde_json::{Value, json};

/// The fixture: glTF JSON, its binary buffer and where each view starts.
#[derive(Debug, Clone)]
pub struct Fixture {
    pub json: Value,
    pub bin: Vec<u8>,
    views: Vec<(&'static str, usize)>,
}

pub const POSITIONS: [[f32; 3]; 4] =
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.0], [0.0, 2.0, 0.0]];
pub const WEIGHTS: [[f32; 4]; 4] =
    [[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.25, 0.75, 0.0, 0.0], [0.25, 0.75, 0.0, 0.0]];
pub const SMILE: [[f32; 3]; 4] =
    [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.2]];
pub const TOOTH: [[f32; 3]; 3] = [[0.2, 1.5, 0.1], [0.4, 1.5, 0.1], [0.3, 1.7, 0.1]];

#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<(&'static str, usize)>,
    view_json: Vec<Value>,
}

impl Builder {
    fn view(&mut self, name: &'static str, bytes: Vec<u8>, target: Option<u32>) -> usize {
        let offset = self.bin.len();
        self.views.push((name, offset));
        let mut view = json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()});
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.view_json.push(view);
        self.bin.extend(bytes);
        self.bin.resize(self.bin.len().next_multiple_of(4), 0);
        self.views.len() - 1
    }
}

fn floats<const N: usize>(values: &[[f32; N]]) -> Vec<u8> {
    values.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

fn bounds(values: &[[f32; 3]]) -> (Vec<f64>, Vec<f64>) {
    let min = (0..3)
        .map(|c| values.iter().map(|v| f64::from(v[c])).fold(f64::INFINITY, f64::min))
        .collect();
    let max = (0..3)
        .map(|c| values.iter().map(|v| f64::from(v[c])).fold(f64::NEG_INFINITY, f64::max))
        .collect();
    (min, max)
}

/// The valid fixture.
pub fn skinned_quad() -> Fixture {
    let mut b = Builder::default();
    let v_pos = b.view("positions", floats(&POSITIONS), Some(34962));
    let v_nrm = b.view("normals", floats(&[[0.0f32, 0.0, 1.0]; 4]), Some(34962));
    let v_jnt = b.view("joints", vec![0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0], Some(34962));
    let v_wgt = b.view("weights", floats(&WEIGHTS), Some(34962));
    let v_reg = b.view("region", floats(&[[0.0f32], [0.0], [1.0], [1.0]]), Some(34962));
    let v_idx = b.view(
        "indices",
        [0u16, 1, 2, 0, 2, 3].iter().flat_map(|i| i.to_le_bytes()).collect(),
        Some(34963),
    );
    let v_smile = b.view("smile", floats(&SMILE), Some(34962));
    let tip_ibm: [[f32; 16]; 2] = [
        [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 1.0],
    ];
    let v_ibm = b.view("ibm", floats(&tip_ibm), None);
    let v_tooth = b.view("tooth", floats(&TOOTH), Some(34962));
    let v_times = b.view("times", floats(&[[0.0f32], [1.0]]), None);
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let v_rot = b.view("rotations", floats(&[[0.0f32, 0.0, 0.0, 1.0], [0.0, 0.0, s, s]]), None);
    let v_mw = b.view("morph_weights", floats(&[[0.0f32], [1.0]]), None);

    let (pos_min, pos_max) = bounds(&POSITIONS);
    let (smile_min, smile_max) = bounds(&SMILE);
    let (tooth_min, tooth_max) = bounds(&TOOTH);
    let json = json!({
        "asset": {"version": "2.0", "generator": "rigtransfer test fixture"},
        "scene": 0,
        "scenes": [{"nodes": [0, 2]}],
        "nodes": [
            {"name": "Root", "children": [1]},
            {"name": "Tip", "translation": [0.0, 1.0, 0.0], "children": [3]},
            {"name": "Skin", "mesh": 0, "skin": 0},
            {"name": "Tooth", "mesh": 1, "translation": [0.0, 0.0, 0.0]},
        ],
        "meshes": [
            {
                "name": "SkinMesh",
                "primitives": [{
                    "attributes": {"POSITION": 0, "NORMAL": 1, "JOINTS_0": 2, "WEIGHTS_0": 3, "_REGION": 4},
                    "indices": 5,
                    "mode": 4,
                    "targets": [{"POSITION": 6}],
                }],
                "weights": [0.0],
                "extras": {"targetNames": ["smile"]},
            },
            {
                "name": "ToothMesh",
                "primitives": [{"attributes": {"POSITION": 8}, "mode": 4}],
            },
        ],
        "skins": [{"name": "Rig", "joints": [0, 1], "inverseBindMatrices": 7}],
        "animations": [{
            "name": "Wave",
            "samplers": [
                {"input": 9, "output": 10, "interpolation": "LINEAR"},
                {"input": 9, "output": 11, "interpolation": "LINEAR"},
            ],
            "channels": [
                {"sampler": 0, "target": {"node": 1, "path": "rotation"}},
                {"sampler": 1, "target": {"node": 2, "path": "weights"}},
            ],
        }],
        "accessors": [
            {"bufferView": v_pos, "componentType": 5126, "count": 4, "type": "VEC3", "min": pos_min, "max": pos_max},
            {"bufferView": v_nrm, "componentType": 5126, "count": 4, "type": "VEC3"},
            {"bufferView": v_jnt, "componentType": 5121, "count": 4, "type": "VEC4"},
            {"bufferView": v_wgt, "componentType": 5126, "count": 4, "type": "VEC4"},
            {"bufferView": v_reg, "componentType": 5126, "count": 4, "type": "SCALAR"},
            {"bufferView": v_idx, "componentType": 5123, "count": 6, "type": "SCALAR"},
            {"bufferView": v_smile, "componentType": 5126, "count": 4, "type": "VEC3", "min": smile_min, "max": smile_max},
            {"bufferView": v_ibm, "componentType": 5126, "count": 2, "type": "MAT4"},
            {"bufferView": v_tooth, "componentType": 5126, "count": 3, "type": "VEC3", "min": tooth_min, "max": tooth_max},
            {"bufferView": v_times, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [1.0]},
            {"bufferView": v_rot, "componentType": 5126, "count": 2, "type": "VEC4"},
            {"bufferView": v_mw, "componentType": 5126, "count": 2, "type": "SCALAR"},
        ],
        "bufferViews": b.view_json,
        "buffers": [{"byteLength": b.bin.len()}],
    });
    Fixture { json, bin: b.bin, views: b.views }
}

impl Fixture {
    /// Byte offset of a named view in the BIN data.
    pub fn offset(&self, view: &str) -> usize {
        self.views.iter().find(|(n, _)| *n == view).map(|(_, o)| *o).expect("known view name")
    }

    /// Overwrites float `index` (counting components) of a view.
    pub fn set_f32(&mut self, view: &str, index: usize, value: f32) {
        let at = self.offset(view) + 4 * index;
        self.bin[at..at + 4].copy_from_slice(&value.to_le_bytes());
    }

    /// Overwrites byte `index` of a view.
    pub fn set_u8(&mut self, view: &str, index: usize, value: u8) {
        let at = self.offset(view) + index;
        self.bin[at] = value;
    }

    /// Overwrites u16 `index` of a view.
    pub fn set_u16(&mut self, view: &str, index: usize, value: u16) {
        let at = self.offset(view) + 2 * index;
        self.bin[at..at + 2].copy_from_slice(&value.to_le_bytes());
    }

    /// The fixture as a GLB (JSON chunk, BIN chunk).
    pub fn glb(&self) -> Vec<u8> {
        let json = serde_json::to_vec(&self.json).expect("serialisable");
        glb_from_parts(&json, Some(&self.bin))
    }

    /// The fixture as `.gltf` JSON text with the buffer as a base64 `data:` URI.
    pub fn gltf_text(&self) -> Vec<u8> {
        let mut json = self.json.clone();
        let payload = base64::engine::general_purpose::STANDARD.encode(&self.bin);
        json["buffers"][0]["uri"] =
            json!(format!("data:application/octet-stream;base64,{payload}"));
        serde_json::to_vec_pretty(&json).expect("serialisable")
    }

    /// The fixture as `.gltf` JSON whose buffer points at `uri` (no data).
    pub fn gltf_with_uri(&self, uri: &str) -> Vec<u8> {
        let mut json = self.json.clone();
        json["buffers"][0]["uri"] = json!(uri);
        serde_json::to_vec(&json).expect("serialisable")
    }
}

/// A GLB from raw JSON bytes and an optional BIN chunk, padded as the spec requires.
pub fn glb_from_parts(json: &[u8], bin: Option<&[u8]>) -> Vec<u8> {
    let mut json = json.to_vec();
    json.resize(json.len().next_multiple_of(4), b' ');
    let mut body = Vec::new();
    body.extend((json.len() as u32).to_le_bytes());
    body.extend(0x4E4F_534Au32.to_le_bytes());
    body.extend(&json);
    if let Some(bin) = bin {
        let mut bin = bin.to_vec();
        bin.resize(bin.len().next_multiple_of(4), 0);
        body.extend((bin.len() as u32).to_le_bytes());
        body.extend(0x004E_4942u32.to_le_bytes());
        body.extend(&bin);
    }
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend(((12 + body.len()) as u32).to_le_bytes());
    out.extend(body);
    out
}

/// A static single-mesh target (the quad without skin, morphs or custom attributes).
pub fn static_target() -> Fixture {
    let mut f = skinned_quad();
    f.json["nodes"] = json!([{"name": "Face", "mesh": 0}]);
    f.json["scenes"] = json!([{"nodes": [0]}]);
    f.json["meshes"] = json!([{"name": "Face", "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 5}]}]);
    f.json.as_object_mut().expect("object").remove("skins");
    f.json.as_object_mut().expect("object").remove("animations");
    f
}
