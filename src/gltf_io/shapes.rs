//! Morph targets of the skin mesh, as shapes with scene-space deltas.
//!
//! Guarantees of [`read_shapes`]:
//! - every primitive has the same number of morph targets (the glTF spec requires it),
//!   at most [`Limits::max_shapes`];
//! - names come from `mesh.extras.targetNames`, else the first primitive's
//!   `extras.targetNames`, else `shape_<i>`;
//! - a target without POSITION deltas on a primitive has zero deltas there; NORMAL deltas
//!   are kept only when every primitive has them (otherwise dropped with a warning);
//! - position deltas go through the node's linear part and normal deltas through its
//!   inverse transpose (see [`Frame`]);
//! - the default weights are `node.weights`, else `mesh.weights`, else zeros; a list of
//!   the wrong length is replaced by zeros with a warning.

use gltf::json;
use rayon::prelude::*;

use super::GltfError;
use super::accessor::{AccessorReader, expect};
use super::limits;
use super::mesh::MeshRef;
use crate::geometry::math::Vector3;
use crate::rig::Shape;

/// The skin's shapes and their default weights.
pub(crate) struct ShapesRead {
    pub shapes: Vec<Shape>,
    pub default_weights: Vec<f32>,
}

/// Reads the morph targets of the skin mesh.
///
/// # Errors
/// Mismatched target counts, the shape limit, or any accessor error.
pub(crate) fn read_shapes(
    reader: &AccessorReader<'_>,
    mesh: &MeshRef<'_>,
    ranges: &[(usize, usize)],
    node_weights: Option<&[f32]>,
    warnings: &mut Vec<String>,
) -> Result<ShapesRead, GltfError> {
    let n_targets = target_count(mesh)?;
    limits::check(
        format!("morph target count of mesh {:?}", mesh.label),
        n_targets as u64,
        reader.limits().max_shapes,
    )?;
    let names = target_names(mesh, n_targets, warnings);
    // In parallel: a rig's morph data is most of its bytes (14 MB of the ICT rig's 16).
    let read: Vec<(Result<Shape, GltfError>, Vec<String>)> = names
        .into_par_iter()
        .enumerate()
        .map(|(target_idx, name)| {
            let mut shape_warnings = Vec::new();
            (
                read_shape(reader, mesh, ranges, target_idx, name, &mut shape_warnings),
                shape_warnings,
            )
        })
        .collect();
    let mut shapes = Vec::with_capacity(read.len());
    for (shape, shape_warnings) in read {
        warnings.extend(shape_warnings);
        shapes.push(shape?);
    }
    let default_weights = default_weights(mesh, node_weights, n_targets, warnings);
    Ok(ShapesRead { shapes, default_weights })
}

fn target_count(mesh: &MeshRef<'_>) -> Result<usize, GltfError> {
    let count = |p: &json::mesh::Primitive| p.targets.as_ref().map_or(0, Vec::len);
    let expected = mesh.mesh.primitives.first().map_or(0, count);
    for (primitive_idx, primitive) in mesh.mesh.primitives.iter().enumerate() {
        if count(primitive) != expected {
            return Err(GltfError::MorphTargetCount {
                mesh: mesh.label.clone(),
                primitive_idx,
                count: count(primitive),
                expected,
            });
        }
    }
    Ok(expected)
}

fn target_names(mesh: &MeshRef<'_>, n_targets: usize, warnings: &mut Vec<String>) -> Vec<String> {
    let from_extras = |extras: &json::Extras| -> Option<Vec<String>> {
        let value: serde_json::Value = serde_json::from_str(extras.as_ref()?.get()).ok()?;
        let names = value.get("targetNames")?.as_array()?;
        names.iter().map(|n| n.as_str().map(str::to_owned)).collect()
    };
    let listed = from_extras(&mesh.mesh.extras)
        .or_else(|| mesh.mesh.primitives.first().and_then(|p| from_extras(&p.extras)))
        .unwrap_or_default();
    if !listed.is_empty() && listed.len() != n_targets {
        warnings.push(format!(
            "mesh {:?}: targetNames has {} names for {n_targets} morph targets; unnamed ones are called shape_<i>",
            mesh.label,
            listed.len()
        ));
    }
    (0..n_targets).map(|i| listed.get(i).cloned().unwrap_or_else(|| format!("shape_{i}"))).collect()
}

fn read_shape(
    reader: &AccessorReader<'_>,
    mesh: &MeshRef<'_>,
    ranges: &[(usize, usize)],
    target_idx: usize,
    name: String,
    warnings: &mut Vec<String>,
) -> Result<Shape, GltfError> {
    // `target_count` checked that every primitive has this target.
    let targets: Vec<&json::mesh::MorphTarget> = mesh
        .mesh
        .primitives
        .iter()
        .filter_map(|p| p.targets.as_ref().and_then(|t| t.get(target_idx)))
        .collect();
    let n_with_normals = targets.iter().filter(|t| t.normals.is_some()).count();
    let keep_normals = n_with_normals == targets.len() && n_with_normals > 0;
    if n_with_normals > 0 && !keep_normals {
        warnings.push(format!(
            "mesh {:?}: morph target {name:?} has NORMAL deltas on some primitives only; dropped",
            mesh.label
        ));
    }
    let n_vertices: usize = ranges.iter().map(|r| r.1).sum();
    let mut position_deltas = Vec::with_capacity(n_vertices);
    let mut normal_deltas = Vec::with_capacity(if keep_normals { n_vertices } else { 0 });
    for (primitive_idx, (target, &(_, count))) in targets.iter().zip(ranges).enumerate() {
        let label = |what: &str| {
            format!(
                "morph target {name:?} {what} of mesh {:?} primitive {primitive_idx}",
                mesh.label
            )
        };
        match target.positions {
            Some(accessor) => {
                let d = reader.floats_exact(
                    accessor.value(),
                    &label("POSITION"),
                    &expect::MORPH_DELTA,
                    count,
                )?;
                position_deltas.extend(
                    d.values.chunks_exact(3).map(|v| mesh.frame.vector([v[0], v[1], v[2]])),
                );
            }
            None => position_deltas.extend(std::iter::repeat_n(Vector3::zeros(), count)),
        }
        if let (true, Some(accessor)) = (keep_normals, target.normals) {
            let d = reader.floats_exact(
                accessor.value(),
                &label("NORMAL"),
                &expect::MORPH_DELTA,
                count,
            )?;
            normal_deltas.extend(
                d.values.chunks_exact(3).map(|v| mesh.frame.normal_delta([v[0], v[1], v[2]])),
            );
        }
    }
    Ok(Shape { name, position_deltas, normal_deltas: keep_normals.then_some(normal_deltas) })
}

fn default_weights(
    mesh: &MeshRef<'_>,
    node_weights: Option<&[f32]>,
    n_targets: usize,
    warnings: &mut Vec<String>,
) -> Vec<f32> {
    let Some(listed) = node_weights.or(mesh.mesh.weights.as_deref()) else {
        return vec![0.0; n_targets];
    };
    if listed.len() == n_targets && listed.iter().all(|w| w.is_finite()) {
        listed.to_vec()
    } else {
        warnings.push(format!(
            "mesh {:?}: {} default morph weights for {n_targets} targets (or a non-finite one); using zeros",
            mesh.label,
            listed.len()
        ));
        vec![0.0; n_targets]
    }
}
