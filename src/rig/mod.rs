//! The rig model: a scene of named nodes, one skinned surface (the *skin*), influence
//! objects, skin weights, shapes (morph targets) and animation clips.
//!
//! Conventions:
//! - Every position, normal and shape delta is stored in **scene (world) space**, the rest
//!   pose as the node chain places it. The glTF reader bakes node transforms into vertex
//!   data and the writer expresses it back in each node's frame, so transfer stages never
//!   juggle frames.
//! - Node transforms are local TRS in `f64`; `Rig::world_matrices` composes them.
//!
//! Invariants (checked by [`Rig::validate`], which the reader calls before handing a rig
//! out and the writer calls before writing one):
//! - node parents form a forest (no cycles) and every `NodeId` is in range;
//! - the skin's joints are distinct, in range, and `inverse_bind` has one matrix per joint;
//! - every per-vertex array of the skin has one entry per skin vertex;
//! - skin weights reference joints in range and every value is finite.

pub mod landmarks;

use crate::geometry::math::{Matrix4d, Point3, Quaternion, Vector3, Vector3d};

/// Index of a node in [`Rig::nodes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(pub usize);

/// A local transform: `T * R * S`, as glTF defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trs {
    pub translation: Vector3d,
    pub rotation: Quaternion,
    pub scale: Vector3d,
}

impl Trs {
    /// The identity transform.
    #[must_use]
    pub fn identity() -> Self {
        Self {
            translation: Vector3d::zeros(),
            rotation: Quaternion::identity(),
            scale: Vector3d::repeat(1.0),
        }
    }

    /// The homogeneous matrix `T * R * S`.
    #[must_use]
    pub fn to_matrix(&self) -> Matrix4d {
        let mut m = self.rotation.to_homogeneous();
        for c in 0..3 {
            for r in 0..3 {
                m[(r, c)] *= self.scale[c];
            }
        }
        m[(0, 3)] = self.translation.x;
        m[(1, 3)] = self.translation.y;
        m[(2, 3)] = self.translation.z;
        m
    }
}

/// One node of the scene graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub name: String,
    pub parent: Option<NodeId>,
    pub local: Trs,
}

/// Per-vertex skin weights with a fixed number of influence slots per vertex.
///
/// Slot `s` of vertex `v` is `joints[v * k + s]`, `weights[v * k + s]` with
/// `k = influences_per_vertex` (4 for `JOINTS_0` only, 8 with `JOINTS_1`). Joint values index
/// [`Skin::joints`]. Unused slots carry weight 0 (and joint 0).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SkinWeights {
    pub influences_per_vertex: usize,
    pub joints: Vec<u16>,
    pub weights: Vec<f32>,
}

impl SkinWeights {
    /// Number of vertices described.
    #[must_use]
    pub fn n_vertices(&self) -> usize {
        self.weights.len().checked_div(self.influences_per_vertex).unwrap_or(0)
    }

    /// The `(joint, weight)` slots of one vertex.
    pub fn vertex(&self, vertex_idx: usize) -> impl Iterator<Item = (u16, f32)> + '_ {
        let k = self.influences_per_vertex;
        let range = vertex_idx * k..(vertex_idx + 1) * k;
        self.joints[range.clone()].iter().copied().zip(self.weights[range].iter().copied())
    }
}

/// How an attribute may be interpolated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttributeKind {
    /// A continuous field (a colour, a position, a mask): barycentric blending is meaningful.
    Continuous,
    /// A label (a region id): values must never be blended into fractions; transfer takes
    /// the value of the nearest corner.
    Label,
}

/// A per-vertex attribute, stored as `f32` with `components` values per vertex.
#[derive(Debug, Clone, PartialEq)]
pub struct VertexAttribute {
    /// The glTF attribute name (`_REGION`, `TEXCOORD_0`, ...).
    pub name: String,
    pub kind: AttributeKind,
    /// 1 to 4 (SCALAR to VEC4).
    pub components: usize,
    pub values: Vec<f32>,
}

/// A triangle surface in scene space, with the vertex attributes that travel with it
/// unchanged (the target's own UVs, colours, tangents).
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceMesh {
    /// Name of the mesh node this surface came from (or the OBJ object name).
    pub name: String,
    pub positions: Vec<Point3>,
    pub normals: Option<Vec<Vector3>>,
    pub triangles: Vec<[u32; 3]>,
    /// Standard attributes other than POSITION/NORMAL/JOINTS/WEIGHTS, passed through.
    pub passthrough: Vec<VertexAttribute>,
}

/// A morph target of the skin: per-vertex displacements in scene space.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub name: String,
    pub position_deltas: Vec<Vector3>,
    pub normal_deltas: Option<Vec<Vector3>>,
}

/// The skinned surface with everything that is transferred vertex by vertex.
#[derive(Debug, Clone, PartialEq)]
pub struct Skin {
    /// The node that carries the skinned mesh.
    pub node: NodeId,
    pub surface: SurfaceMesh,
    /// The skin's joints in glTF skin order; `SkinWeights` index into this list.
    pub joints: Vec<NodeId>,
    /// Name of the glTF skin object (kept for round trips).
    pub skin_name: String,
    pub weights: SkinWeights,
    /// Custom attributes (names starting with `_`) to transfer.
    pub attributes: Vec<VertexAttribute>,
    pub shapes: Vec<Shape>,
    /// Default morph weights (`mesh.weights`), one per shape.
    pub default_shape_weights: Vec<f32>,
}

/// How a primitive's indices are read, as glTF `mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PrimitiveMode {
    Points,
    Lines,
    LineLoop,
    LineStrip,
    Triangles,
    TriangleStrip,
    TriangleFan,
}

impl PrimitiveMode {
    /// The triangles of an index sequence read in this mode (none for points and lines).
    ///
    /// TRIANGLES takes whole triples. Strips and fans follow the glTF spec §3.7.2.1: strip
    /// triangle `i` is `(v_i, v_{i+1+i%2}, v_{i+2−i%2})`, fan triangle `i` is
    /// `(v_{i+1}, v_{i+2}, v_0)`; their degenerate triangles (restarts) are dropped.
    ///
    /// ```
    /// use rigtransfer::rig::PrimitiveMode;
    /// assert_eq!(PrimitiveMode::TriangleStrip.triangles(&[0, 1, 2, 3]), vec![[0, 1, 2], [1, 3, 2]]);
    /// assert_eq!(PrimitiveMode::TriangleFan.triangles(&[0, 1, 2, 3]), vec![[1, 2, 0], [2, 3, 0]]);
    /// assert!(PrimitiveMode::Lines.triangles(&[0, 1, 2, 3]).is_empty());
    /// ```
    #[must_use]
    pub fn triangles(self, indices: &[u32]) -> Vec<[u32; 3]> {
        let n = indices.len();
        let non_degenerate = |t: &[u32; 3]| t[0] != t[1] && t[1] != t[2] && t[0] != t[2];
        match self {
            Self::Triangles => indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
            Self::TriangleStrip => (0..n.saturating_sub(2))
                .map(|i| [indices[i], indices[i + 1 + i % 2], indices[i + 2 - i % 2]])
                .filter(non_degenerate)
                .collect(),
            Self::TriangleFan => (0..n.saturating_sub(2))
                .map(|i| [indices[i + 1], indices[i + 2], indices[0]])
                .filter(non_degenerate)
                .collect(),
            Self::Points | Self::Lines | Self::LineLoop | Self::LineStrip => Vec::new(),
        }
    }

    /// True for the modes that draw triangles.
    #[must_use]
    pub fn draws_triangles(self) -> bool {
        matches!(self, Self::Triangles | Self::TriangleStrip | Self::TriangleFan)
    }
}

/// One primitive of an influence object: points, lines or triangles in scene space.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    pub mode: PrimitiveMode,
    pub positions: Vec<Point3>,
    pub normals: Option<Vec<Vector3>>,
    pub indices: Option<Vec<u32>>,
}

/// A mesh node other than the skin: teeth, eyes, muscle sheets, lattices, NURBS hulls.
#[derive(Debug, Clone, PartialEq)]
pub struct InfluenceObject {
    pub node: NodeId,
    /// Name of the glTF mesh (the node's name is on the node).
    pub mesh_name: String,
    pub primitives: Vec<Primitive>,
}

impl InfluenceObject {
    /// Total number of vertices over all primitives.
    #[must_use]
    pub fn n_vertices(&self) -> usize {
        self.primitives.iter().map(|p| p.positions.len()).sum()
    }

    /// Every vertex of its triangle primitives and their triangles, indexed into that
    /// list (points and lines left out); empty when it draws no triangles.
    #[must_use]
    pub fn triangle_soup(&self) -> (Vec<Point3>, Vec<[u32; 3]>) {
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for primitive in self.primitives.iter().filter(|p| p.mode.draws_triangles()) {
            let offset = positions.len() as u32;
            let n = primitive.positions.len();
            let sequence: Vec<u32> =
                primitive.indices.clone().unwrap_or_else(|| (0..n as u32).collect());
            let in_range = |t: &[u32; 3]| t.iter().all(|&v| (v as usize) < n);
            triangles.extend(
                primitive
                    .mode
                    .triangles(&sequence)
                    .into_iter()
                    .filter(in_range)
                    .map(|t| t.map(|v| v + offset)),
            );
            positions.extend_from_slice(&primitive.positions);
        }
        (positions, triangles)
    }
}

/// The animated property of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Property {
    Translation,
    Rotation,
    Scale,
    /// Morph weights; only channels on the skin node are kept.
    Weights,
}

/// How a sampler interpolates between keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    Linear,
    Step,
    /// Each key holds in-tangent, value, out-tangent (3 × the value width).
    CubicSpline,
}

/// One animated property of one node.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub node: NodeId,
    pub property: Property,
    pub interpolation: Interpolation,
    /// Key times in seconds, strictly increasing.
    pub times: Vec<f32>,
    /// Flat key values: per key, `width` floats (×3 for cubic spline), where width is 3
    /// (translation, scale), 4 (rotation quaternion xyzw) or the number of shapes.
    pub values: Vec<f32>,
}

/// A named animation clip.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    pub name: String,
    pub channels: Vec<Channel>,
}

/// A named point kept with the rig (landmarks are written to the output as extras).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedPoint {
    pub name: String,
    pub position: Point3,
}

/// A complete rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub nodes: Vec<Node>,
    pub skin: Skin,
    /// Inverse bind matrices, one per skin joint. The writer recomputes them from the node
    /// chain, so that the bind pose reproduces the stored positions exactly; this field
    /// keeps what the input file said.
    pub inverse_bind: Vec<Matrix4d>,
    pub influences: Vec<InfluenceObject>,
    pub clips: Vec<Clip>,
    pub landmarks: Vec<NamedPoint>,
}

/// Why a rig breaks the model's invariants.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error("node {node_idx} has parent {parent_idx}, but there are {n_nodes} nodes")]
    ParentOutOfRange { node_idx: usize, parent_idx: usize, n_nodes: usize },
    #[error("node {node_idx} ({name:?}) is its own ancestor (cycle in the node hierarchy)")]
    Cycle { node_idx: usize, name: String },
    #[error("skin joint {joint_slot} is node {node_idx}, but there are {n_nodes} nodes")]
    JointNodeOutOfRange { joint_slot: usize, node_idx: usize, n_nodes: usize },
    #[error("node {node_idx} appears twice among the skin joints")]
    DuplicateJoint { node_idx: usize },
    #[error("skin has {n_joints} joints but {n_matrices} inverse bind matrices")]
    InverseBindCount { n_joints: usize, n_matrices: usize },
    #[error("skin {what} has {actual} entries, expected {expected} (one per skin vertex)")]
    Length { what: String, actual: usize, expected: usize },
    #[error("skin vertex {vertex_idx} uses joint {joint}, but the skin has {n_joints} joints")]
    WeightJointOutOfRange { vertex_idx: usize, joint: u16, n_joints: usize },
    #[error("{what} of vertex {vertex_idx} is not finite")]
    NonFinite { what: String, vertex_idx: usize },
    #[error("{what} references node {node_idx}, but there are {n_nodes} nodes")]
    NodeOutOfRange { what: String, node_idx: usize, n_nodes: usize },
}

impl Rig {
    /// Checks the invariants listed in the module docs.
    ///
    /// # Errors
    /// The first [`RigError`] found.
    pub fn validate(&self) -> Result<(), RigError> {
        let n_nodes = self.nodes.len();
        for (node_idx, node) in self.nodes.iter().enumerate() {
            if let Some(NodeId(parent_idx)) = node.parent
                && parent_idx >= n_nodes
            {
                return Err(RigError::ParentOutOfRange { node_idx, parent_idx, n_nodes });
            }
        }
        // A walk up from any node longer than the node count must revisit a node.
        for (node_idx, node) in self.nodes.iter().enumerate() {
            let mut cursor = node.parent;
            let mut steps = 0;
            while let Some(NodeId(p)) = cursor {
                steps += 1;
                if p == node_idx || steps > n_nodes {
                    return Err(RigError::Cycle { node_idx, name: node.name.clone() });
                }
                cursor = self.nodes[p].parent;
            }
        }
        let check_node = |what: &str, NodeId(node_idx): NodeId| {
            if node_idx >= n_nodes {
                Err(RigError::NodeOutOfRange { what: what.to_owned(), node_idx, n_nodes })
            } else {
                Ok(())
            }
        };
        check_node("the skin", self.skin.node)?;
        for inf in &self.influences {
            check_node(&format!("influence object {:?}", inf.mesh_name), inf.node)?;
        }
        for clip in &self.clips {
            for ch in &clip.channels {
                check_node(&format!("a channel of clip {:?}", clip.name), ch.node)?;
            }
        }
        let mut seen = vec![false; n_nodes];
        for (joint_slot, &NodeId(node_idx)) in self.skin.joints.iter().enumerate() {
            if node_idx >= n_nodes {
                return Err(RigError::JointNodeOutOfRange { joint_slot, node_idx, n_nodes });
            }
            if std::mem::replace(&mut seen[node_idx], true) {
                return Err(RigError::DuplicateJoint { node_idx });
            }
        }
        if self.inverse_bind.len() != self.skin.joints.len() {
            return Err(RigError::InverseBindCount {
                n_joints: self.skin.joints.len(),
                n_matrices: self.inverse_bind.len(),
            });
        }
        self.skin.validate()
    }

    /// World (scene) matrix of every node, composing local TRS up the parent chain.
    ///
    /// # Panics
    /// Only if the hierarchy has a cycle, which [`Rig::validate`] rules out.
    #[must_use]
    pub fn world_matrices(&self) -> Vec<Matrix4d> {
        world_matrices(&self.nodes)
    }

    /// Per node, how many of `children` have it as their parent ([`children_per_node`]).
    #[must_use]
    pub fn children_per_node(&self, children: impl IntoIterator<Item = NodeId>) -> Vec<usize> {
        children_per_node(&self.nodes, children)
    }

    /// The index of the first node with this name.
    #[must_use]
    pub fn node_named(&self, name: &str) -> Option<NodeId> {
        self.nodes.iter().position(|n| n.name == name).map(NodeId)
    }
}

/// Per node of `nodes`, how many of `children` have it as their parent: how many rigid
/// layers a joint carries, which `layers` (an eyeball's pivot) and `skeleton` (a joint
/// following its one rigid layer) both ask. Children out of range and roots count
/// nowhere.
///
/// ```
/// use rigtransfer::rig::{Node, NodeId, Trs, children_per_node};
/// let node = |parent: Option<usize>| Node {
///     name: String::new(),
///     parent: parent.map(NodeId),
///     local: Trs::identity(),
/// };
/// // A head (0) carrying a jaw (1) and an eye (2); the jaw carries the lower teeth (3).
/// let nodes = [node(None), node(Some(0)), node(Some(0)), node(Some(1))];
/// assert_eq!(children_per_node(&nodes, [NodeId(1), NodeId(2), NodeId(3)]), [2, 1, 0, 0]);
/// assert_eq!(children_per_node(&nodes, [NodeId(0), NodeId(9)]), [0, 0, 0, 0]);
/// ```
#[must_use]
pub fn children_per_node(nodes: &[Node], children: impl IntoIterator<Item = NodeId>) -> Vec<usize> {
    let mut counts = vec![0usize; nodes.len()];
    for NodeId(child) in children {
        if let Some(NodeId(p)) = nodes.get(child).and_then(|n| n.parent)
            && let Some(count) = counts.get_mut(p)
        {
            *count += 1;
        }
    }
    counts
}

/// World matrices of a node list whose parents form a forest.
///
/// # Panics
/// If the parents form a cycle (a broken invariant of [`Rig`]).
#[must_use]
pub fn world_matrices(nodes: &[Node]) -> Vec<Matrix4d> {
    let mut world: Vec<Option<Matrix4d>> = vec![None; nodes.len()];
    for start in 0..nodes.len() {
        // Walk up to the first node with a known world matrix, then fill back down.
        let mut chain = Vec::new();
        let mut cursor = Some(start);
        while let Some(i) = cursor {
            if world[i].is_some() {
                break;
            }
            chain.push(i);
            assert!(chain.len() <= nodes.len(), "cycle in node hierarchy");
            cursor = nodes[i].parent.map(|p| p.0);
        }
        for &i in chain.iter().rev() {
            let local = nodes[i].local.to_matrix();
            let w = match nodes[i].parent {
                Some(NodeId(p)) => world[p].unwrap_or_else(Matrix4d::identity) * local,
                None => local,
            };
            world[i] = Some(w);
        }
    }
    world.into_iter().map(|m| m.unwrap_or_else(Matrix4d::identity)).collect()
}

impl Skin {
    /// Number of skin vertices.
    #[must_use]
    pub fn n_vertices(&self) -> usize {
        self.surface.positions.len()
    }

    fn validate(&self) -> Result<(), RigError> {
        let n = self.n_vertices();
        let len_check = |what: String, actual: usize| {
            if actual == n { Ok(()) } else { Err(RigError::Length { what, actual, expected: n }) }
        };
        if let Some(normals) = &self.surface.normals {
            len_check("NORMAL".into(), normals.len())?;
        }
        if self.weights.influences_per_vertex > 0 || !self.weights.weights.is_empty() {
            len_check("WEIGHTS".into(), self.weights.n_vertices())?;
            len_check(
                "JOINTS".into(),
                self.weights.joints.len() / self.weights.influences_per_vertex.max(1),
            )?;
            let k = self.weights.influences_per_vertex;
            for (i, (&j, &w)) in self.weights.joints.iter().zip(&self.weights.weights).enumerate() {
                if !w.is_finite() {
                    return Err(RigError::NonFinite {
                        what: "skin weight".into(),
                        vertex_idx: i / k,
                    });
                }
                if w != 0.0 && usize::from(j) >= self.joints.len() {
                    return Err(RigError::WeightJointOutOfRange {
                        vertex_idx: i / k,
                        joint: j,
                        n_joints: self.joints.len(),
                    });
                }
            }
        }
        for a in &self.attributes {
            len_check(a.name.clone(), a.values.len() / a.components.max(1))?;
        }
        for s in &self.shapes {
            len_check(format!("shape {:?}", s.name), s.position_deltas.len())?;
            if let Some(nd) = &s.normal_deltas {
                len_check(format!("normal deltas of shape {:?}", s.name), nd.len())?;
            }
        }
        Ok(())
    }
}
