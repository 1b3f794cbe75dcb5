//! Skin weights, inverse bind matrices and the rest-pose consistency check.
//!
//! Guarantees of [`read_weights`]:
//! - `JOINTS_0`/`WEIGHTS_0` give 4 influences per vertex; with `JOINTS_1`/`WEIGHTS_1` on
//!   any primitive, 8 (missing sets are zero). Further sets are dropped with a warning;
//! - a nonzero weight on a joint index beyond the skin's joints, or a negative weight, is
//!   an error naming the (concatenated) vertex;
//! - zero-weight slots carry joint 0, as the model requires;
//! - every weighted vertex is renormalised to sum 1 (weights already summing to 1 within
//!   `f32` rounding are kept as stored); the ones that were off by more than
//!   [`WEIGHT_SUM_TOLERANCE`] are counted in a warning, and so are unweighted vertices.

use gltf::json;
use gltf::json::mesh::Semantic;

use super::GltfError;
use super::accessor::{AccessorReader, expect};
use super::frame::UNIT_TOLERANCE;
use super::mesh::{MeshRef, attribute};
use crate::geometry::math::{Matrix4d, Point3, Vector3d};
use crate::rig::SkinWeights;

/// A vertex whose weights sum further than this from 1 is reported as renormalised.
pub const WEIGHT_SUM_TOLERANCE: f32 = 1e-3;

/// The skinned rest pose may differ from the node chain by this fraction of the mesh's
/// bounding-box diagonal before a warning is given.
pub const REST_POSE_TOLERANCE: f64 = 1e-4;

/// Reads the concatenated skin weights of a mesh.
///
/// # Errors
/// The weight errors in the module docs, or any accessor error.
pub(crate) fn read_weights(
    reader: &AccessorReader<'_>,
    mesh: &MeshRef<'_>,
    ranges: &[(usize, usize)],
    n_joints: usize,
    warnings: &mut Vec<String>,
) -> Result<SkinWeights, GltfError> {
    let primitives = &mesh.mesh.primitives;
    let has_set =
        |set: u32| primitives.iter().any(|p| attribute(p, Semantic::Joints(set)).is_some());
    let n_sets = if has_set(1) { 2 } else { 1 };
    if has_set(2) {
        warnings.push(format!(
            "mesh {:?}: JOINTS_2 and later sets are ignored (at most 8 influences)",
            mesh.label
        ));
    }
    let k = 4 * n_sets;
    let n_vertices: usize = ranges.iter().map(|r| r.1).sum();
    let mut weights = SkinWeights {
        influences_per_vertex: k,
        joints: vec![0; n_vertices * k],
        weights: vec![0.0; n_vertices * k],
    };
    let mut n_missing = 0;
    for (primitive_idx, (primitive, &(first, count))) in primitives.iter().zip(ranges).enumerate() {
        for set in 0..n_sets {
            let (Some(joints_acc), Some(weights_acc)) = (
                attribute(primitive, Semantic::Joints(set as u32)),
                attribute(primitive, Semantic::Weights(set as u32)),
            ) else {
                if set == 0 {
                    n_missing += count;
                }
                continue;
            };
            let label = |what: &str| {
                format!("{what}_{set} of mesh {:?} primitive {primitive_idx}", mesh.label)
            };
            let j = reader.uints_exact(joints_acc, &label("JOINTS"), &expect::JOINTS, count)?;
            let w = reader
                .floats_exact(weights_acc, &label("WEIGHTS"), &expect::WEIGHTS, count)?
                .values;
            fill_set(&mut weights, first, set, &j, &w, n_joints)?;
        }
    }
    if n_missing > 0 {
        warnings.push(format!(
            "mesh {:?}: {n_missing} vertices have no JOINTS_0/WEIGHTS_0",
            mesh.label
        ));
    }
    normalise(&mut weights, &mesh.label, warnings);
    Ok(weights)
}

/// Copies one JOINTS_n/WEIGHTS_n pair into slots `4n..4n+4` of vertices from `first`.
fn fill_set(
    out: &mut SkinWeights,
    first: usize,
    set: usize,
    joints: &[u32],
    weights: &[f32],
    n_joints: usize,
) -> Result<(), GltfError> {
    let k = out.influences_per_vertex;
    for (i, (&joint, &weight)) in joints.iter().zip(weights).enumerate() {
        let vertex_idx = first + i / 4;
        if weight < 0.0 {
            return Err(GltfError::NegativeWeight { vertex_idx, weight });
        }
        if weight > 0.0 && joint as usize >= n_joints {
            return Err(GltfError::JointOutOfRange { vertex_idx, joint, n_joints });
        }
        let slot = vertex_idx * k + set * 4 + i % 4;
        // JOINTS are UNSIGNED_BYTE or UNSIGNED_SHORT, so a weighted joint fits in u16.
        out.joints[slot] = if weight > 0.0 { joint as u16 } else { 0 };
        out.weights[slot] = weight;
    }
    Ok(())
}

fn normalise(weights: &mut SkinWeights, mesh_label: &str, warnings: &mut Vec<String>) {
    let k = weights.influences_per_vertex;
    let (mut n_renormalised, mut n_unweighted) = (0usize, 0usize);
    for w in weights.weights.chunks_exact_mut(k) {
        let sum: f64 = w.iter().map(|&x| f64::from(x)).sum();
        if sum == 0.0 {
            n_unweighted += 1;
            continue;
        }
        if (sum - 1.0).abs() > f64::from(WEIGHT_SUM_TOLERANCE) {
            n_renormalised += 1;
        }
        // Weights that sum to 1 within f32 rounding are kept exactly as stored.
        if (sum - 1.0).abs() > UNIT_TOLERANCE {
            w.iter_mut().for_each(|x| *x = (f64::from(*x) / sum) as f32);
        }
    }
    if n_renormalised > 0 {
        warnings.push(format!(
            "mesh {mesh_label:?}: {n_renormalised} vertices had skin weights not summing to 1; renormalised"
        ));
    }
    if n_unweighted > 0 {
        warnings.push(format!("mesh {mesh_label:?}: {n_unweighted} vertices have no skin weight"));
    }
}

/// One inverse bind matrix per joint (identity when the skin has none).
///
/// # Errors
/// Too few matrices, or any accessor error.
pub(crate) fn read_inverse_binds(
    reader: &AccessorReader<'_>,
    skin: &json::Skin,
    skin_idx: usize,
) -> Result<Vec<Matrix4d>, GltfError> {
    let n_joints = skin.joints.len();
    let Some(accessor) = skin.inverse_bind_matrices.map(|a| a.value()) else {
        return Ok(vec![Matrix4d::identity(); n_joints]);
    };
    let label = format!("inverseBindMatrices of skin {skin_idx}");
    let count = reader.count(accessor)?;
    if count < n_joints as u64 {
        return Err(GltfError::CountMismatch {
            accessor_idx: accessor,
            attribute: label,
            count,
            expected: n_joints as u64,
        });
    }
    let floats = reader.floats(accessor, &label, &expect::INVERSE_BIND)?;
    Ok(floats
        .values
        .chunks_exact(16)
        .take(n_joints)
        .map(|m| Matrix4d::from_iterator(m.iter().map(|&v| f64::from(v))))
        .collect())
}

/// Where a skinned mesh's inverse bind matrices place it, when that is not where its
/// node chain does: `Some(B)` if every joint gives the same bind map `B = jointWorld_j ·
/// IBM_j` (within [`REST_POSE_TOLERANCE`] of the placed mesh's size) and `B` moves the
/// mesh by more than that from `skin_world · v_local`.
///
/// glTF ignores a skinned mesh node's own transform: such a mesh is drawn where its joints
/// and inverse bind matrices put it, so where every joint agrees, the skinned rest pose is
/// the one affine map `B` of the mesh's local positions, and that is where every viewer
/// shows it. gltfpack relies on this: it quantizes a skinned mesh and folds the
/// dequantization into the inverse bind matrices (KhronosGroup/glTF#1670). Where the
/// joints disagree (a rig saved in another pose than its bind pose) no single map places
/// the mesh; the node chain is used and [`rest_pose_deviation`] measures the difference.
///
/// `positions_world` is the mesh as read through the node chain (`skin_world`). Both maps
/// are affine, so their largest difference over the mesh's box is at a corner: the
/// comparison uses the eight corners of that box mapped back into the node's frame.
pub(crate) fn bind_placement(
    positions_world: &[Point3],
    skin_world: &Matrix4d,
    joint_worlds: &[Matrix4d],
    inverse_binds: &[Matrix4d],
) -> Option<Matrix4d> {
    let to_local = skin_world.try_inverse()?;
    let first = positions_world.first()?;
    let (lo, hi) =
        positions_world.iter().fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let corners: Vec<nalgebra::Vector4<f64>> = (0..8)
        .map(|k| {
            let pick = |bit: usize, a: f32, b: f32| f64::from(if k & bit == 0 { a } else { b });
            let world = nalgebra::Vector4::new(
                pick(1, lo.x, hi.x),
                pick(2, lo.y, hi.y),
                pick(4, lo.z, hi.z),
                1.0,
            );
            to_local * world
        })
        .collect();
    let binds: Vec<Matrix4d> =
        joint_worlds.iter().zip(inverse_binds).map(|(j, ibm)| j * ibm).collect();
    let bind = *binds.first()?;
    if bind.try_inverse().is_none() || !bind.iter().all(|v| v.is_finite()) {
        return None;
    }
    let placed: Vec<Vector3d> = corners.iter().map(|c| (bind * c).xyz()).collect();
    let size =
        placed.iter().flat_map(|a| placed.iter().map(move |b| (a - b).norm())).fold(0.0, f64::max);
    let tolerance = REST_POSE_TOLERANCE * size;
    // A mesh of one point (or none finite) has no size to compare within.
    if tolerance.is_nan() || tolerance <= 0.0 {
        return None;
    }
    let off_by = |m: &Matrix4d| {
        corners.iter().zip(&placed).map(|(c, p)| ((m * c).xyz() - p).norm()).fold(0.0, f64::max)
    };
    let agree = binds.iter().all(|b| off_by(b) <= tolerance);
    (agree && off_by(skin_world) > tolerance).then_some(bind)
}

/// Largest distance between the skinned rest pose `Σ w_j · jointWorld_j · IBM_j · v_local`
/// and the node-chain pose, over weighted vertices (`None` if the skin node is singular).
pub(crate) fn rest_pose_deviation(
    positions_world: &[Point3],
    weights: &SkinWeights,
    skin_world: &Matrix4d,
    joint_worlds: &[Matrix4d],
    inverse_binds: &[Matrix4d],
) -> Option<f64> {
    let to_local = skin_world.try_inverse()?;
    // World → skinned world, per joint.
    let per_joint: Vec<Matrix4d> =
        joint_worlds.iter().zip(inverse_binds).map(|(j, ibm)| j * ibm * to_local).collect();
    let mut max_deviation: f64 = 0.0;
    for (vertex_idx, p) in positions_world.iter().enumerate() {
        let p = p.cast::<f64>().to_homogeneous();
        let mut skinned = nalgebra::Vector4::zeros();
        let mut total = 0.0;
        for (joint, weight) in weights.vertex(vertex_idx) {
            if weight > 0.0 {
                skinned += per_joint[usize::from(joint)] * p * f64::from(weight);
                total += f64::from(weight);
            }
        }
        if total > 0.0 {
            max_deviation = max_deviation.max((skinned.xyz() / total - p.xyz()).norm());
        }
    }
    Some(max_deviation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::math::Vector3d;

    #[test]
    fn normalise_counts_off_vertices() {
        let mut w = SkinWeights {
            influences_per_vertex: 4,
            joints: vec![0; 12],
            weights: vec![
                0.5, 0.5, 0.0, 0.0, //
                0.25, 0.25, 0.0, 0.0, //
                0.0, 0.0, 0.0, 0.0,
            ],
        };
        let mut warnings = Vec::new();
        normalise(&mut w, "m", &mut warnings);
        assert_eq!(&w.weights[4..6], &[0.5, 0.5]);
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        assert!(warnings[0].contains("1 vertices"));
    }

    #[test]
    fn out_of_range_joint_with_weight_is_an_error() {
        let mut w =
            SkinWeights { influences_per_vertex: 4, joints: vec![0; 8], weights: vec![0.0; 8] };
        let err = fill_set(
            &mut w,
            0,
            0,
            &[0, 9, 0, 0, 5, 0, 0, 0],
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            2,
        );
        assert_eq!(err, Err(GltfError::JointOutOfRange { vertex_idx: 1, joint: 5, n_joints: 2 }));
        // A zero-weight slot may name any joint; it is stored as joint 0.
        assert_eq!(w.joints[1], 0);
    }

    #[test]
    fn consistent_bind_pose_has_no_deviation() {
        let skin_world = Matrix4d::new_translation(&Vector3d::new(0.0, 1.0, 0.0));
        let joint_world = Matrix4d::new_rotation(Vector3d::new(0.0, 0.0, 0.5));
        let ibm = joint_world.try_inverse().expect("rotation") * skin_world;
        let w = SkinWeights {
            influences_per_vertex: 4,
            joints: vec![0; 4],
            weights: vec![1.0, 0.0, 0.0, 0.0],
        };
        let d = rest_pose_deviation(
            &[Point3::new(1.0, 2.0, 3.0)],
            &w,
            &skin_world,
            &[joint_world],
            &[ibm],
        );
        assert!(d.expect("invertible") < 1e-12);
        let d = rest_pose_deviation(
            &[Point3::new(1.0, 2.0, 3.0)],
            &w,
            &skin_world,
            &[joint_world],
            &[Matrix4d::identity()],
        );
        assert!(d.expect("invertible") > 0.1);
    }

    #[test]
    fn the_binds_place_a_skin_only_where_every_joint_agrees_and_the_node_does_not() {
        let skin_world = Matrix4d::new_translation(&Vector3d::new(0.0, 1.0, 0.0));
        let joints = [
            Matrix4d::new_rotation(Vector3d::new(0.0, 0.0, 0.5)),
            Matrix4d::new_translation(&Vector3d::new(0.2, 0.0, 0.0)),
        ];
        let binds_for = |placement: &Matrix4d| -> Vec<Matrix4d> {
            joints.iter().map(|j| j.try_inverse().expect("rigid") * placement).collect()
        };
        let local = [Point3::new(-1.0, -1.0, -1.0), Point3::new(1.0, 1.0, 1.0)];
        let world: Vec<Point3> = local
            .iter()
            .map(|p| {
                let q = skin_world.transform_point(&p.cast::<f64>());
                Point3::new(q.x as f32, q.y as f32, q.z as f32)
            })
            .collect();
        // The usual file: the binds agree with the node chain.
        assert_eq!(bind_placement(&world, &skin_world, &joints, &binds_for(&skin_world)), None);
        // gltfpack's: the node says nothing, the binds hold T · S.
        let dequantize =
            Matrix4d::new_translation(&Vector3d::new(0.0, 1.5, 0.1)) * Matrix4d::new_scaling(0.25);
        let placed = bind_placement(&world, &skin_world, &joints, &binds_for(&dequantize));
        assert_eq!(placed, Some(joints[0] * binds_for(&dequantize)[0]));
        // A posed rig: the joints disagree, so the node chain stands.
        let mut posed = binds_for(&dequantize);
        posed[1] = Matrix4d::identity();
        assert_eq!(bind_placement(&world, &skin_world, &joints, &posed), None);
        // A singular placement is no placement.
        let flat = binds_for(&Matrix4d::new_nonuniform_scaling(&Vector3d::new(1.0, 1.0, 0.0)));
        assert_eq!(bind_placement(&world, &skin_world, &joints, &flat), None);
    }
}
