//! `write_glb`: the rig model into a self-contained glTF 2.0 GLB.
//!
//! Guarantees (the output passes the Khronos glTF validator with no errors):
//! - the rig is validated first ([`Rig::validate`]);
//! - every node keeps its name, its local TRS rounded to `f32` (identity parts omitted)
//!   and its children; the one scene lists the root nodes;
//! - world matrices are composed from the rounded TRS, and all vertex data is expressed
//!   in its node's frame from them, so a reader's node chain reproduces the rig's scene
//!   positions to `f32` rounding;
//! - inverse bind matrices are recomputed as `IBM_j = inverse(jointWorld_j) ·
//!   skinNodeWorld`, so the skinned bind pose equals the node-chain pose; the rig's
//!   stored `inverse_bind` (what the input file said) is not written;
//! - the skin node carries the rig's landmarks as `extras.landmarks` (`[{"name",
//!   "position"}]`, scene space) and the caller's `extras` go to `asset.extras`;
//! - a node with a singular world matrix that carries data, a joint with a singular world
//!   matrix, or anything [`write_mesh`](super::write_mesh) or
//!   [`write_animation`](super::write_animation) refuses, is an error before any bytes
//!   are returned or written.
//!
//! [`prepare_glb`] does all of that and holds everything but the skin's morph data, the
//! bulk of a dense output (1.5 GB of a 1.55 GB film-resolution file);
//! [`PreparedGlb::write_to`] then streams the file, encoding the morph data window by
//! window as it goes, so a caller that writes to a file never holds the GLB whole.
//! [`write_glb`] is the same into memory.

use std::io::Write;

use serde_json::{Map, Value, json};

use super::GltfError;
use super::frame::Frame;
use super::glb::glb_prefix;
use super::write_animation::animations;
use super::write_bin::{BinWriter, Storage, TailPlan};
use super::write_mesh::{influence_mesh, skin_mesh, write_morphs};
use crate::geometry::math::{Matrix4d, Quaternion, Vector3d};
use crate::rig::{Node, NodeId, Rig, Trs, world_matrices};

/// A GLB ready to be written: its header, JSON and the buffer's held bytes, with the
/// skin's morph data still to be encoded (see the module docs).
#[derive(Debug)]
pub struct PreparedGlb<'a> {
    rig: &'a Rig,
    skin_frame: Frame,
    prefix: Vec<u8>,
    head: Vec<u8>,
    tail: usize,
    plan: TailPlan,
    total: u64,
}

impl PreparedGlb<'_> {
    /// The file's length in bytes.
    #[must_use]
    pub fn len(&self) -> u64 {
        self.total
    }

    /// Always false: a GLB has at least its header.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes the whole file to `out`: the held bytes, then the morph data encoded a
    /// window at a time, then the buffer's padding.
    ///
    /// # Errors
    /// The sink's; nothing about the rig fails here ([`prepare_glb`] checked it all).
    pub fn write_to<W: Write + Send + ?Sized>(&self, out: &mut W) -> std::io::Result<()> {
        out.write_all(&self.prefix)?;
        out.write_all(&self.head)?;
        let streamed = write_morphs(&self.rig.skin, &self.skin_frame, &self.plan, out)?;
        if streamed != self.tail {
            return Err(std::io::Error::other(format!(
                "the morph data came to {streamed} bytes where {} were described",
                self.tail
            )));
        }
        let bin_len = self.head.len() + self.tail;
        out.write_all(&[0; 3][..bin_len.next_multiple_of(4) - bin_len])
    }
}

/// How [`prepare_glb_with`] encodes what glTF allows more than one way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    /// Write a morph target as a sparse accessor over zeros where that is smaller (the
    /// default). `false` writes every morph target dense, for a reader that does not
    /// implement sparse accessors (glTF 2.0 requires them; some importers still lack
    /// them).
    pub sparse_morphs: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self { sparse_morphs: true }
    }
}

/// Writes the rig as a GLB; `extras` (unless `null`) becomes `asset.extras`.
///
/// # Errors
/// [`GltfError::InvalidRig`] when the rig breaks the model's invariants;
/// [`GltfError::Singular`] when data must be expressed in a node frame that has no
/// inverse; [`GltfError::Unwritable`] for data glTF cannot hold (non-finite values,
/// mismatched lengths, more than 8 influences, an unknown passthrough attribute, two
/// meshes on one node); [`GltfError::OutputTooLarge`] beyond 4 GiB.
///
/// # Example
/// ```
/// # use rigtransfer::gltf_io::{read_rig, write_glb, Limits};
/// # use rigtransfer::geometry::math::{Matrix4d, Point3, Vector3d};
/// # use rigtransfer::rig::*;
/// let surface = SurfaceMesh {
///     name: "Face".into(),
///     positions: vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)],
///     normals: None,
///     triangles: vec![[0, 1, 2]],
///     passthrough: vec![],
/// };
/// let skin = Skin {
///     node: NodeId(1),
///     surface,
///     joints: vec![NodeId(0)],
///     skin_name: "Rig".into(),
///     weights: SkinWeights { influences_per_vertex: 4, joints: vec![0; 12], weights: [1.0, 0.0, 0.0, 0.0].repeat(3) },
///     attributes: vec![],
///     shapes: vec![],
///     default_shape_weights: vec![],
/// };
/// let mut face_node = Node { name: "Face".into(), parent: None, local: Trs::identity() };
/// face_node.local.translation = Vector3d::new(0.0, 2.0, 0.0); // the scene positions stay put
/// let nodes = vec![Node { name: "Root".into(), parent: None, local: Trs::identity() }, face_node];
/// let rig = Rig { nodes, skin, inverse_bind: vec![Matrix4d::identity()], influences: vec![], clips: vec![], landmarks: vec![] };
///
/// let glb = write_glb(&rig, &serde_json::json!({"tool": "doctest"}))?;
/// assert_eq!(&glb[..4], b"glTF");
/// let (back, _) = read_rig(&glb, None, &Limits::default())?;
/// assert_eq!(back.skin.surface.positions, rig.skin.surface.positions);
/// assert!(back.skin.surface.normals.is_some()); // computed, so viewers can shade it
/// # Ok::<(), rigtransfer::gltf_io::GltfError>(())
/// ```
pub fn write_glb(rig: &Rig, extras: &Value) -> Result<Vec<u8>, GltfError> {
    let prepared = prepare_glb(rig, extras)?;
    let mut glb = Vec::with_capacity(usize::try_from(prepared.len()).unwrap_or(0));
    prepared
        .write_to(&mut glb)
        .map_err(|e| GltfError::Unwritable { what: "the GLB".into(), problem: e.to_string() })?;
    Ok(glb)
}

/// Checks and lays out the rig as a GLB without encoding the skin's morph data, for
/// [`PreparedGlb::write_to`] to stream (see the module docs); `extras` as for
/// [`write_glb`].
///
/// # Errors
/// As [`write_glb`]: every error of the rig is found here, before a byte is written.
pub fn prepare_glb<'a>(rig: &'a Rig, extras: &Value) -> Result<PreparedGlb<'a>, GltfError> {
    prepare_glb_with(rig, extras, &WriteOptions::default())
}

/// [`prepare_glb`] with [`WriteOptions`] other than the defaults.
///
/// # Errors
/// As [`write_glb`].
pub fn prepare_glb_with<'a>(
    rig: &'a Rig,
    extras: &Value,
    options: &WriteOptions,
) -> Result<PreparedGlb<'a>, GltfError> {
    rig.validate()?;
    let (nodes, rotations) = rounded_nodes(&rig.nodes)?;
    let world = world_matrices(&nodes);
    // The skin's own vertex data dominates what is held: allocate for it at once, so the
    // buffer never doubles through reallocations.
    let mut bin = BinWriter::with_capacity(estimated_held_bytes(rig));
    let mut node_json: Vec<Map<String, Value>> =
        nodes.iter().zip(&rotations).map(|(n, r)| node_object(n, r)).collect();
    add_children(&nodes, &mut node_json);

    let skin_node = rig.skin.node;
    let skin_frame = frame_into(&nodes, &world, skin_node)?;
    let storage = if options.sparse_morphs { Storage::SparseWhenSmaller } else { Storage::Dense };
    let mut meshes = vec![skin_mesh(&rig.skin, &skin_frame, storage, &mut bin)?];
    let skin = skin_object(rig, &nodes, &world, &mut bin)?;
    let node = &mut node_json[skin_node.0];
    node.insert("mesh".into(), json!(0));
    node.insert("skin".into(), json!(0));
    if let Some(landmarks) = landmarks_extras(rig)? {
        node.insert("extras".into(), landmarks);
    }
    for inf in &rig.influences {
        let node = &mut node_json[inf.node.0];
        if node.contains_key("mesh") {
            return Err(GltfError::Unwritable {
                what: format!("influence object {:?}", inf.mesh_name),
                problem: format!(
                    "node {:?} already carries a mesh (glTF allows one per node)",
                    nodes[inf.node.0].name
                ),
            });
        }
        node.insert("mesh".into(), json!(meshes.len()));
        meshes.push(influence_mesh(inf, &frame_into(&nodes, &world, inf.node)?, &mut bin)?);
    }
    let animations = animations(rig, &mut bin)?;
    let bin = bin.finish();
    let bin_len = bin.len();
    let document = document(
        extras,
        &nodes,
        node_json,
        meshes,
        skin,
        animations,
        bin.views,
        bin.accessors,
        bin_len,
    );
    let json = serde_json::to_vec(&document).map_err(|e| GltfError::Unwritable {
        what: "the glTF JSON".into(),
        problem: e.to_string(),
    })?;
    let (prefix, total) = glb_prefix(&json, bin_len)?;
    Ok(PreparedGlb {
        rig,
        skin_frame,
        prefix,
        head: bin.head,
        tail: bin.tail,
        plan: bin.plan,
        total,
    })
}

/// An upper bound, in the common case, of the buffer bytes held (all but the morph
/// data): 256 bytes per skin vertex for its own attributes (POSITION, NORMAL, up to 8
/// influences, custom attributes), its indices, and 16 MiB for the influence objects and
/// the animation. Erring high costs nothing (pages never written are never touched, see
/// `BinWriter::with_capacity`); erring low makes the buffer grow once more.
fn estimated_held_bytes(rig: &Rig) -> usize {
    let n = rig.skin.surface.positions.len();
    let indices = rig.skin.surface.triangles.len().saturating_mul(12);
    n.saturating_mul(256).saturating_add(indices).saturating_add(16 << 20)
}

/// Nodes with TRS rounded to what glTF stores (`f32`), checked finite, and each node's
/// stored rotation `[x, y, z, w]`. The rotation of a returned node is that stored
/// quaternion normalised, exactly as a reader computes it.
fn rounded_nodes(nodes: &[Node]) -> Result<(Vec<Node>, Vec<[f32; 4]>), GltfError> {
    let mut rounded = Vec::with_capacity(nodes.len());
    let mut rotations = Vec::with_capacity(nodes.len());
    for n in nodes {
        let t = n.local.translation.map(|v| f64::from(v as f32));
        let s = n.local.scale.map(|v| f64::from(v as f32));
        let c = n.local.rotation.coords;
        let stored = [c.x as f32, c.y as f32, c.z as f32, c.w as f32];
        let q = nalgebra::Quaternion::new(
            f64::from(stored[3]),
            f64::from(stored[0]),
            f64::from(stored[1]),
            f64::from(stored[2]),
        );
        let finite =
            t.iter().chain(s.iter()).chain(stored.map(f64::from).iter()).all(|v| v.is_finite());
        let (true, Some(rotation)) = (finite, Quaternion::try_new(q, 1e-12)) else {
            return Err(GltfError::Unwritable {
                what: format!("node {:?}", n.name),
                problem: "its transform is not finite".into(),
            });
        };
        rounded.push(Node {
            name: n.name.clone(),
            parent: n.parent,
            local: Trs { translation: t, rotation, scale: s },
        });
        rotations.push(stored);
    }
    Ok((rounded, rotations))
}

fn node_object(node: &Node, rotation: &[f32; 4]) -> Map<String, Value> {
    let mut m = Map::new();
    m.insert("name".into(), json!(node.name));
    let Trs { translation: t, scale: s, .. } = node.local;
    if t != Vector3d::zeros() {
        m.insert("translation".into(), json!([t.x, t.y, t.z]));
    }
    if *rotation != [0.0, 0.0, 0.0, 1.0] {
        m.insert("rotation".into(), json!(rotation.map(f64::from)));
    }
    if s != Vector3d::repeat(1.0) {
        m.insert("scale".into(), json!([s.x, s.y, s.z]));
    }
    m
}

fn add_children(nodes: &[Node], node_json: &mut [Map<String, Value>]) {
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    for (i, n) in nodes.iter().enumerate() {
        if let Some(NodeId(p)) = n.parent {
            children[p].push(i);
        }
    }
    for (m, c) in node_json.iter_mut().zip(children) {
        if !c.is_empty() {
            m.insert("children".into(), json!(c));
        }
    }
}

/// The map from scene space into a node's frame.
fn frame_into(nodes: &[Node], world: &[Matrix4d], node: NodeId) -> Result<Frame, GltfError> {
    Ok(Frame::new(&inverse_of(nodes, world, node)?))
}

fn inverse_of(
    nodes: &[Node],
    world: &[Matrix4d],
    NodeId(i): NodeId,
) -> Result<Matrix4d, GltfError> {
    world[i]
        .try_inverse()
        .ok_or_else(|| GltfError::Singular { node_idx: i, name: nodes[i].name.clone() })
}

fn skin_object(
    rig: &Rig,
    nodes: &[Node],
    world: &[Matrix4d],
    bin: &mut BinWriter,
) -> Result<Value, GltfError> {
    let skin_world = world[rig.skin.node.0];
    let mut ibm = Vec::with_capacity(16 * rig.skin.joints.len());
    for &joint in &rig.skin.joints {
        let mut m = inverse_of(nodes, world, joint)? * skin_world;
        // The product is affine; make the last row exact, as the validator checks it.
        m.set_row(3, &nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0));
        ibm.extend(m.iter().map(|&v| v as f32));
    }
    let joints: Vec<usize> = rig.skin.joints.iter().map(|j| j.0).collect();
    let mut skin =
        json!({"joints": joints, "inverseBindMatrices": bin.floats(&ibm, 16, None, false)});
    if !rig.skin.skin_name.is_empty() {
        skin["name"] = json!(rig.skin.skin_name);
    }
    Ok(skin)
}

fn landmarks_extras(rig: &Rig) -> Result<Option<Value>, GltfError> {
    if rig.landmarks.is_empty() {
        return Ok(None);
    }
    let list = rig
        .landmarks
        .iter()
        .map(|l| {
            let p = l.position;
            if p.iter().all(|c| c.is_finite()) {
                let position = [p.x, p.y, p.z].map(f64::from);
                Ok(json!({"name": l.name, "position": position}))
            } else {
                Err(GltfError::Unwritable {
                    what: format!("landmark {:?}", l.name),
                    problem: "position is not finite".into(),
                })
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Some(json!({"landmarks": list})))
}

#[expect(clippy::too_many_arguments, reason = "the top-level glTF arrays, assembled in one place")]
fn document(
    extras: &Value,
    nodes: &[Node],
    node_json: Vec<Map<String, Value>>,
    meshes: Vec<Value>,
    skin: Value,
    animations: Vec<Value>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    bin_len: usize,
) -> Value {
    let roots: Vec<usize> = (0..nodes.len()).filter(|&i| nodes[i].parent.is_none()).collect();
    let mut asset =
        json!({"version": "2.0", "generator": concat!("rigtransfer ", env!("CARGO_PKG_VERSION"))});
    if !extras.is_null() {
        asset["extras"] = extras.clone();
    }
    let mut doc = json!({
        "asset": asset,
        "scene": 0,
        "scenes": [{"nodes": roots}],
        "nodes": node_json,
        "meshes": meshes,
        "skins": [skin],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin_len}],
    });
    if !animations.is_empty() {
        doc["animations"] = json!(animations);
    }
    doc
}
