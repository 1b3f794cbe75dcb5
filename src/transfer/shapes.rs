//! Stage 6: shapes (§6.1, Eq. 5).
//!
//! For each shape, the source displacement Δx of every skin vertex is mapped by the
//! linear part A of the landmark TPS, Δx' = A Δx (Eq. 5, `shape_mapping: linear`), or by
//! a similarity, Δx' = s R Δx with R the turn of the target (by default that of the skin
//! the head bone carries, see [`crate::transfer::turn`]) and s the unit scale below (the
//! default, `similarity`), so a target in centimetres gets displacements a hundred times larger
//! than a source in metres and a turned target gets them turned. The default drops A's
//! axis stretch, which measures how the identity differs from the source's, not how far
//! its expressions move. The mapped field is carried to each target vertex by the
//! barycentric blend at its correspondence point, then smoothed on the target mesh (§6.1
//! step 6) with the umbrella operator Δ_i ← Δ_i + λ (mean of the neighbours' Δ − Δ_i),
//! `shape_smoothing_iterations` times.
//!
//! The filter is defined at the source's resolution: one umbrella step diffuses over about
//! one edge length h, so on a target whose edges are longer than the source's (scaled to
//! target units) the same λ would blur a larger patch of face. The step applied is
//! therefore λ · min(1, (s h_source / h_target)²), s = ∛|det A| the TPS scale, which
//! keeps the smoothing radius the same in face terms whatever the target's density.
//! Normal deltas, when the source has them, are blended and turned by R only (with every
//! mapping).
//!
//! The scale s of the similarity (and of the local maps, which are rescaled by s over
//! ∛|det A|) is by default the ratio of the units the two landmark files declare, not the
//! landmarks' ∛|det A| (`shape_scale`): how far an expression moves the skin does not
//! grow with the size of the face (ICT's model, fitted to scans, adds the same expression
//! deltas to every identity), and ∛|det A| mixes the identity's size into the unit ratio.
//! A declared ratio more than 2× from ∛|det A| is not trusted (a mislabelled file would
//! scale every expression 100×): the landmark scale is used and the report warns.

use rayon::prelude::*;

use crate::geometry::math::{Vector3, to_f64};
use crate::geometry::mesh::TriMesh;
use crate::geometry::smooth::polar_rotation;
use crate::geometry::smooth::smooth_vector_field;
use crate::rig::Shape;
use crate::transfer::correspondence::Correspondence;
use crate::transfer::layers::DenseWarp;
use crate::transfer::options::{ShapeMapping, ShapeScale};
use crate::transfer::report::ShapeReport;
use crate::transfer::sparse::SparseWarp;
use crate::transfer::{Options, Report};

/// The two warps a shape delta may be mapped by: the landmark TPS (Eq. 5) and the dense
/// warp (its local Jacobian).
#[derive(Clone, Copy)]
pub struct Warps<'a> {
    pub sparse: &'a SparseWarp,
    pub dense: &'a DenseWarp,
    /// The turn of the deltas (see [`crate::transfer::turn`]).
    pub turn: &'a nalgebra::Matrix3<f64>,
    /// The one map of every delta ([`DeltaMap::of`]).
    pub delta: &'a DeltaMap,
}

/// How a displacement of the source maps into the target as a whole: `s R` (the
/// similarity mappings) or A (`linear`, Eq. 5). Shapes use it (the local mappings rescale
/// their maps to its `scale`), and so do the animation's translation keys, so a joint
/// that slides with an expression slides as far, and the same way, as the expression's
/// deltas move the skin.
#[derive(Debug, Clone, Copy)]
pub struct DeltaMap {
    pub matrix: nalgebra::Matrix3<f64>,
    /// The uniform scale in `matrix` (∛|det A| for `linear`).
    pub scale: f64,
}

impl DeltaMap {
    /// The map for `options.shape_mapping`, with the scale recorded in the report's
    /// `scale.shapes` (and a warning when declared units were not trusted).
    pub fn of(
        warp: &SparseWarp,
        turn: &nalgebra::Matrix3<f64>,
        options: &Options,
        report: &mut Report,
    ) -> Self {
        let scale = delta_scale(warp, options, report);
        let matrix = match options.shape_mapping {
            ShapeMapping::Linear => warp.linear,
            _ => turn * scale,
        };
        Self { matrix, scale }
    }
}

/// Transfers every shape of the skin onto the target.
#[must_use]
pub fn transfer_shapes(
    shapes: &[Shape],
    corr: &Correspondence,
    Warps { sparse: warp, dense, turn, delta }: Warps<'_>,
    source_mesh: &TriMesh,
    target_mesh: &TriMesh,
    options: &Options,
    report: &mut Report,
) -> Vec<Shape> {
    let adjacency =
        (options.shape_smoothing_iterations > 0).then(|| target_mesh.vertex_adjacency());
    let lambda = resolution_aware_lambda(
        options.shape_smoothing_lambda,
        warp.scale,
        source_mesh,
        target_mesh,
    );
    let scale = delta.scale;
    let linear = delta.matrix.cast::<f32>();
    let rotation = turn.cast::<f32>();
    // A flat landmark map (scale 0) leaves the local maps as they are rather than NaN.
    let rescale = if warp.scale > 0.0 { scale / warp.scale } else { 1.0 };
    let local = local_maps(options.shape_mapping, warp, dense, source_mesh, rescale);
    // One task per shape: 53 shapes of an 11k skin are each too small to split well, and
    // the loops inside still split a film-resolution shape.
    let (shapes, reports): (Vec<Shape>, Vec<ShapeReport>) = shapes
        .par_iter()
        .map(|shape| {
            let mut deltas = match &local {
                Some(maps) => {
                    let mapped: Vec<Vector3> =
                        shape.position_deltas.par_iter().zip(maps).map(|(d, m)| m * d).collect();
                    carry(&mapped, corr, &nalgebra::Matrix3::identity())
                }
                None => carry(&shape.position_deltas, corr, &linear),
            };
            if let Some(adj) = &adjacency {
                smooth_vector_field(adj, &mut deltas, options.shape_smoothing_iterations, lambda);
            }
            let normal_deltas = shape.normal_deltas.as_ref().map(|nd| carry(nd, corr, &rotation));
            let shape_report = ShapeReport {
                name: shape.name.clone(),
                source_max_displacement: max_norm(&shape.position_deltas),
                target_max_displacement: max_norm(&deltas),
            };
            (
                Shape { name: shape.name.clone(), position_deltas: deltas, normal_deltas },
                shape_report,
            )
        })
        .unzip();
    report.shapes.extend(reports);
    shapes
}

/// The uniform scale of mapped deltas (module docs), recorded in the report's `scale`.
fn delta_scale(warp: &SparseWarp, options: &Options, report: &mut Report) -> f64 {
    let (scale, from) = match options.shape_mapping {
        ShapeMapping::Linear => (warp.scale, "linear"),
        _ => warp.tissue_scale(options.shape_scale),
    };
    // Units asked for and declared, landmarks used: the declaration was not trusted.
    if from == "landmarks"
        && options.shape_scale == ShapeScale::Units
        && let Some(declared) = warp.declared_scale
    {
        report.warnings.push(format!(
            "the landmark files' units say {declared} target units per source unit but the \
             landmarks say {:.4}: shapes were scaled by the landmarks (are the units right?)",
            warp.scale
        ));
    }
    report.scale.shapes = scale;
    report.scale.shapes_from = from.to_owned();
    scale
}

/// Per source vertex, the map a shape delta there goes through (times `rescale`), or
/// `None` for one global map.
fn local_maps(
    mapping: ShapeMapping,
    warp: &SparseWarp,
    dense: &DenseWarp,
    source_mesh: &TriMesh,
    rescale: f64,
) -> Option<Vec<nalgebra::Matrix3<f32>>> {
    // A = R_A S_A (polar): the local rotation replaces A's own turn R_A, not the target's
    // turn R from the rigid fit.
    let own_turn = polar_rotation(&warp.linear).unwrap_or_else(nalgebra::Matrix3::identity);
    let stretch = own_turn.transpose() * warp.linear;
    match mapping {
        ShapeMapping::Linear | ShapeMapping::Similarity => None,
        ShapeMapping::Jacobian | ShapeMapping::LocalRotation => Some(
            source_mesh
                .positions()
                .par_iter()
                .map(|p| {
                    let j = dense.tps.jacobian(to_f64(p));
                    let m = if mapping == ShapeMapping::Jacobian {
                        j
                    } else {
                        polar_rotation(&j).map_or(warp.linear, |r| r * stretch)
                    };
                    (m * rescale).cast::<f32>()
                })
                .collect(),
        ),
    }
}

/// Blends a per-source-vertex field at each target vertex's correspondence and maps it.
fn carry(field: &[Vector3], corr: &Correspondence, map: &nalgebra::Matrix3<f32>) -> Vec<Vector3> {
    (0..corr.hits.len())
        .into_par_iter()
        .map(|v| {
            let (tri, bary) = corr.corners(v);
            let blended = field[tri[0] as usize] * bary[0]
                + field[tri[1] as usize] * bary[1]
                + field[tri[2] as usize] * bary[2];
            map * blended
        })
        .collect()
}

/// λ · min(1, (s h_source / h_target)²): the same smoothing radius on denser or coarser targets.
fn resolution_aware_lambda(
    lambda: f32,
    scale: f64,
    source_mesh: &TriMesh,
    target_mesh: &TriMesh,
) -> f32 {
    let h_source = f64::from(source_mesh.mean_edge_length()) * scale;
    let h_target = f64::from(target_mesh.mean_edge_length());
    if h_target <= 0.0 || !h_source.is_finite() {
        return lambda;
    }
    lambda * ((h_source / h_target).powi(2).min(1.0) as f32)
}

fn max_norm(v: &[Vector3]) -> f64 {
    v.iter().map(|d| f64::from(d.norm())).fold(0.0, f64::max)
}
