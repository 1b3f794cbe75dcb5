//! Stage 7: the skeleton and the node frames (§5.6, §6.3 step 4).
//!
//! Every node keeps its name and parent. Its world frame moves with the warp: the origin
//! goes where the dense warp puts it (so joints land inside the target where the source
//! had them, Fig. 7b), and its axes turn by the target's turn R, the one the shape deltas
//! get ([`crate::transfer::turn`]: by default the rotation of the skin the head bone
//! carries), so an eye or jaw rotation turns about the same axes as the expressions
//! around it. Because all frames turn by the same R, a child's local rotation and scale are
//! unchanged; only local translations change. This is what lets rotation curves carry
//! over untouched (§6.2). The skinned mesh node becomes a root with the identity
//! transform, and the inverse bind matrices are IBM_j = (world_j)⁻¹, so the bind pose
//! reproduces the target mesh exactly.
//!
//! Rigid layers (see [`crate::transfer::layers`]) move by one similarity each, and their
//! own node's origin follows it, so the node stays where it was relative to its mesh. A
//! joint carrying one rigid layer pinned at it (an eye joint at its eyeball's centre)
//! goes where the dense warp puts it, and so does the layer's pivot.
//!
//! A joint that carries exactly one rigid layer and lies outside it (the jaw hinge,
//! 75 mm behind the lower teeth; option `rigid_layer_joints`) follows that layer's
//! similarity instead: the hinge is part of the bone the teeth are set in, and it must
//! stay where it was relative to them, or the jaw opens them along another arc. The dense
//! warp, extrapolated deep under the cheek, put it 2.2–12 mm from the truth's hinge (the
//! source hinge carried by the lower teeth's similarity) on the development targets.
//! With the teeth turned by the head (`rigid_layer_turn`) following them gives (mm,
//! warp → followed) 4.61 → 2.83 on dev_permuted, 11.95 → 8.02 on dev_decimated, 2.22 →
//! 1.95 on dev_units and 8.30 → 7.45 on dev_sparse, better on 47 of the 48 development,
//! unseen, voxel and stress targets (mean 6.59 → 4.46; voxel_sparse_shell2 7.61 → 8.52
//! the loss). With the teeth turned by the warp's fit the lever arm carries that fit's
//! 1–3.5° of rotation error to the hinge, and following is worse (6.55 on dev_permuted).

use crate::geometry::math::{Matrix3d, Matrix4d, Point3d, Quaternion, Vector3d};
use crate::geometry::procrustes::Similarity;
use crate::rig::{Node, NodeId, Rig, Trs};
use crate::transfer::layers::DenseWarp;

/// The moved node frames.
#[derive(Debug, Clone)]
pub struct Frames {
    pub nodes: Vec<Node>,
    /// New world matrix per node.
    pub world: Vec<Matrix4d>,
    /// Source world matrix per node.
    pub source_world: Vec<Matrix4d>,
    /// The joints that follow the one rigid layer they carry (`rigid_layer_joints`).
    pub following: Vec<NodeId>,
}

/// Moves every node frame with the dense warp, its axes by `turn`; `rigid` holds the
/// similarity of each rigid layer by its node, and with `joints_follow` a joint carrying
/// exactly one of them follows it (module docs).
#[must_use]
pub fn move_nodes(
    source: &Rig,
    dense: &DenseWarp,
    turn: &Matrix3d,
    rigid: &[(NodeId, Similarity)],
    joints_follow: bool,
) -> Frames {
    let source_world = source.world_matrices();
    let skin_node = source.skin.node.0;
    let (followed, following) = rigid_origins(source, rigid, joints_follow);
    let world: Vec<Matrix4d> = source_world
        .iter()
        .enumerate()
        .map(|(i, m)| {
            if i == skin_node {
                Matrix4d::identity()
            } else {
                let origin = Point3d::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
                let moved = followed[i].map_or_else(|| dense.apply(origin), |s| s.apply(&origin));
                moved_frame(m, moved, turn)
            }
        })
        .collect();
    let nodes = source
        .nodes
        .iter()
        .enumerate()
        .map(|(i, node)| {
            let parent = if i == skin_node { None } else { node.parent };
            let local = match parent {
                Some(NodeId(p)) => {
                    world[p].try_inverse().unwrap_or_else(Matrix4d::identity) * world[i]
                }
                None => world[i],
            };
            Node { name: node.name.clone(), parent, local: decompose(&local, &node.local) }
        })
        .collect();
    Frames { nodes, world, source_world, following }
}

/// Per node, the similarity its origin follows: a rigid layer's own node, and with
/// `joints_follow` the joint carrying exactly one rigid layer (when it is not a rigid
/// layer's node itself); and those joints.
fn rigid_origins(
    source: &Rig,
    rigid: &[(NodeId, Similarity)],
    joints_follow: bool,
) -> (Vec<Option<Similarity>>, Vec<NodeId>) {
    let n = source.nodes.len();
    let mut followed: Vec<Option<Similarity>> = vec![None; n];
    for (node, sim) in rigid {
        if let Some(slot) = followed.get_mut(node.0) {
            *slot = Some(*sim);
        }
    }
    if !joints_follow {
        return (followed, Vec::new());
    }
    let carried = source.children_per_node(rigid.iter().map(|(node, _)| *node));
    let mut following = Vec::new();
    for (node, sim) in rigid {
        // A layer pinned at its joint (an eyeball) sends the joint where the dense warp
        // does, so following it changes nothing there. A joint that is a rigid layer's own
        // node keeps that layer's similarity.
        if let Some(NodeId(p)) = source.nodes.get(node.0).and_then(|node| node.parent)
            && carried.get(p) == Some(&1)
            && followed[p].is_none()
        {
            followed[p] = Some(*sim);
            following.push(NodeId(p));
        }
    }
    following.sort_unstable_by_key(|node| node.0);
    (followed, following)
}

fn moved_frame(m: &Matrix4d, moved: Point3d, rotation: &Matrix3d) -> Matrix4d {
    let linear = rotation * m.fixed_view::<3, 3>(0, 0);
    let mut out = Matrix4d::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&linear);
    out[(0, 3)] = moved.x;
    out[(1, 3)] = moved.y;
    out[(2, 3)] = moved.z;
    out
}

/// Splits a matrix into TRS. Scale signs follow `hint` so a mirrored source node stays
/// mirrored the same way.
fn decompose(m: &Matrix4d, hint: &Trs) -> Trs {
    let translation = Vector3d::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let linear: Matrix3d = m.fixed_view::<3, 3>(0, 0).into_owned();
    let mut scale = Vector3d::from_fn(|c, _| linear.column(c).norm());
    for c in 0..3 {
        if hint.scale[c] < 0.0 {
            scale[c] = -scale[c];
        }
    }
    if scale.iter().any(|s| s.abs() < 1e-12) {
        return Trs { translation, rotation: hint.rotation, scale };
    }
    let rot = Matrix3d::from_fn(|r, c| linear[(r, c)] / scale[c]);
    let rotation = Quaternion::from_matrix(&rot);
    Trs { translation, rotation, scale }
}

/// IBM_j = (world_j)⁻¹: the skinned mesh node sits at the root with the identity.
#[must_use]
pub fn inverse_bind_matrices(world: &[Matrix4d], joints: &[NodeId]) -> Vec<Matrix4d> {
    joints.iter().map(|j| world[j.0].try_inverse().unwrap_or_else(Matrix4d::identity)).collect()
}
