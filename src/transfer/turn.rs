//! Stage 6a (beyond the paper): `shape_turn`, the rotation that shape deltas get.
//!
//! The `similarity` mapping turns every source delta by one rotation R from source to
//! target scene, Δx' = s R Δx. The landmarks' least-squares rigid fit gives one, but the
//! landmarks of another identity pin the pose down only to 1–2.5°: the jaw line and the
//! lips, half the Multi-PIE set, sit differently on every face, and each expression delta
//! turns with the error. A rig says where the face is rigid: the skin its dominant joint
//! carries alone (for a face rig the head bone, in whose frame the expressions were
//! sculpted). Here R is the rotation of the Kabsch/Umeyama fit
//!
//! ```text
//! R = argmin_R min_{s,t} Σ_i |x_i − (s R p_i + t)|²
//!     over target vertices x_i whose weight of that joint, interpolated at the
//!     correspondence point p_i on the source, is at least RIGID_WEIGHT (0.9)
//! ```
//!
//! of the dense correspondence on that skin (thousands of pairs on the forehead, nose,
//! cheeks and scalp). The dominant joint is the one with the largest total skin weight.
//! With too few such pairs (a source without weights, a target that covers none of that
//! skin) the landmark rotation stands. The report gives which was used, the joint, the
//! pairs and the angle between the two.

use crate::geometry::interp::interpolate;
use crate::geometry::math::{Matrix3d, Point3, Point3d, Vector3, to_f64};
use crate::geometry::mesh::TriMesh;
use crate::geometry::procrustes::{angle_between, fit_similarity};
use crate::rig::Rig;
use crate::transfer::correspondence::Correspondence;
use crate::transfer::options::{MIN_RIGID_SKIN_PAIRS, ShapeTurn};
use crate::transfer::sparse::SparseWarp;
use crate::transfer::{Options, Report};

/// The weight of the dominant joint at and above which a vertex moves rigidly with it.
const RIGID_WEIGHT: f32 = 0.9;

/// The rotation shape deltas are turned by (module docs), recorded in the report.
#[must_use]
pub fn shape_turn(
    source: &Rig,
    source_mesh: &TriMesh,
    target_mesh: &TriMesh,
    corr: &Correspondence,
    warp: &SparseWarp,
    options: &Options,
    report: &mut Report,
) -> Matrix3d {
    let fitted = match options.shape_turn {
        ShapeTurn::Landmarks => None,
        ShapeTurn::RigidSkin => rigid_skin_turn(source, source_mesh, target_mesh, corr),
    };
    let turn = &mut report.scale.shapes_turn;
    match fitted {
        Some(RigidSkinTurn { rotation, joint, pairs }) => {
            turn.from = "rigid_skin".into();
            turn.joint = Some(joint);
            turn.pairs = pairs;
            turn.degrees_from_landmarks = Some(angle_between(&rotation, &warp.rotation));
            rotation
        }
        None => {
            turn.from = "landmarks".into();
            warp.rotation
        }
    }
}

struct RigidSkinTurn {
    rotation: Matrix3d,
    joint: String,
    pairs: usize,
}

fn rigid_skin_turn(
    source: &Rig,
    source_mesh: &TriMesh,
    target_mesh: &TriMesh,
    corr: &Correspondence,
) -> Option<RigidSkinTurn> {
    let (joint, rigid) = dominant_joint_weights(source)?;
    let rest = source_mesh.positions();
    let mut from: Vec<Point3d> = Vec::new();
    let mut to: Vec<Point3d> = Vec::new();
    // Each surface point once: a seam's or a soup's copies of a point would weigh it
    // by how many triangles an exporter split it for.
    for (v, x) in target_mesh.positions().iter().enumerate() {
        if target_mesh.representative(v) != v {
            continue;
        }
        let (tri, bary) = corr.corners(v);
        let mut weight = [0.0];
        interpolate(&rigid, 1, tri, bary, &mut weight);
        if weight[0] >= RIGID_WEIGHT {
            let p: Vector3 = tri.iter().zip(bary).map(|(&c, b)| rest[c as usize].coords * b).sum();
            from.push(to_f64(&Point3::from(p)));
            to.push(to_f64(x));
        }
    }
    if from.len() < MIN_RIGID_SKIN_PAIRS {
        return None;
    }
    let similarity = fit_similarity(&from, &to)?;
    let name = source.nodes.get(source.skin.joints[joint].0).map(|n| n.name.clone());
    Some(RigidSkinTurn {
        rotation: similarity.rotation,
        joint: name.unwrap_or_else(|| format!("joint {joint}")),
        pairs: from.len(),
    })
}

/// The index (into the skin's joints) of the joint with the largest total skin weight,
/// and its weight at every skin vertex; `None` for a skin without weights.
fn dominant_joint_weights(source: &Rig) -> Option<(usize, Vec<f32>)> {
    let weights = &source.skin.weights;
    let k = weights.influences_per_vertex;
    let n_joints = source.skin.joints.len();
    if k == 0 || n_joints == 0 {
        return None;
    }
    let mut total = vec![0.0f64; n_joints];
    for (&j, &w) in weights.joints.iter().zip(&weights.weights) {
        if let Some(t) = total.get_mut(usize::from(j)) {
            *t += f64::from(w);
        }
    }
    let joint = (0..n_joints).max_by(|&a, &b| total[a].total_cmp(&total[b]))?;
    if total[joint] <= 0.0 {
        return None;
    }
    let per_vertex = (0..weights.n_vertices())
        .map(|v| weights.vertex(v).filter(|&(j, _)| usize::from(j) == joint).map(|(_, w)| w).sum())
        .collect();
    Some((joint, per_vertex))
}
