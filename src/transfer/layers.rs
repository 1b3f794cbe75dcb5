//! Stage 4: layer structures warped by the dense correspondence (§5.4, Fig. 7).
//!
//! The landmark TPS knows the target only at a few points, so inner structures warped by
//! it drift away from the skin. Instead a second TPS is fitted on dense pairs
//! (r_i → STK(TPS(r_i))) at `dense_centres` farthest-point samples of the skin, and warps
//! every influence object vertex and every node origin. Normals follow the warp's
//! Jacobian J as J⁻ᵀn. Its residual over all skin vertices is reported.
//!
//! The Fig. 15 figure is computed here: each influence vertex's distance to the source
//! skin before, and to the target skin after.

use rayon::prelude::*;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::math::{Point3, Point3d, Vector3, to_f64};
use crate::geometry::mesh::TriMesh;
use crate::geometry::sampling::farthest_point_sample;
use crate::geometry::smooth::smooth_vector_field;
use crate::geometry::tps::Tps;
use crate::rig::landmarks::LandmarkPairs;
use crate::rig::{InfluenceObject, Primitive};
use crate::transfer::refine::fit_dropping_coincident;
use crate::transfer::report::{InfluenceReport, Summary};
use crate::transfer::{Options, Report, TransferError};

/// The dense warp: source scene space to target scene space.
#[derive(Debug, Clone)]
pub struct DenseWarp {
    pub tps: Tps,
}

impl DenseWarp {
    /// Warps one point.
    #[must_use]
    pub fn apply(&self, p: Point3d) -> Point3d {
        self.tps.apply(p)
    }
}

/// Fits the dense TPS on farthest-point-sampled pairs of source and stuck positions.
///
/// # Errors
/// [`TransferError::DenseTps`] when the samples are degenerate even after dropping
/// centres whose stuck positions coincide.
pub fn fit_dense_warp(
    source_mesh: &TriMesh,
    stuck: &[Point3],
    landmarks: &LandmarkPairs,
    options: &Options,
    report: &mut Report,
) -> Result<DenseWarp, TransferError> {
    let samples = farthest_point_sample(source_mesh.positions(), options.dense_centres);
    let targets = smoothed_targets(source_mesh, stuck, options.dense_pair_smoothing);
    let mut p: Vec<Point3d> =
        samples.iter().map(|&i| to_f64(&source_mesh.positions()[i])).collect();
    let mut q: Vec<Point3d> = samples.iter().map(|&i| to_f64(&targets[i])).collect();
    if options.dense_landmarks {
        p.extend(landmarks.source.iter().map(to_f64));
        q.extend(landmarks.target.iter().map(to_f64));
    }
    // Two samples may stick to the same target point: one of them is dropped.
    let tps = fit_dropping_coincident(&p, &q, options.dense_regularisation)
        .map_err(TransferError::DenseTps)?;
    report_residual(&tps, source_mesh, stuck, options, report);
    Ok(DenseWarp { tps })
}

/// Fits the dense warp on the pairs of the `refine` stage's last refit (trusted samples,
/// border and landmark pairs) with `dense_regularisation`: the refit already averages the
/// stick's sideways jitter out, so the layers need no second sampling of the stuck skin.
///
/// # Errors
/// [`TransferError::DenseTps`] when the pairs are degenerate.
pub fn fit_refined_warp(
    source_mesh: &TriMesh,
    stuck: &[Point3],
    (p, q): (Vec<Point3d>, Vec<Point3d>),
    options: &Options,
    report: &mut Report,
) -> Result<DenseWarp, TransferError> {
    let tps = fit_dropping_coincident(&p, &q, options.dense_regularisation)
        .map_err(TransferError::DenseTps)?;
    report_residual(&tps, source_mesh, stuck, options, report);
    Ok(DenseWarp { tps })
}

fn report_residual(
    tps: &Tps,
    source_mesh: &TriMesh,
    stuck: &[Point3],
    options: &Options,
    report: &mut Report,
) {
    let fitted = tps.apply_all(source_mesh.positions());
    let residual: Vec<f64> =
        fitted.iter().zip(stuck).map(|(a, b)| f64::from((a - b).norm())).collect();
    report.layers.n_centres = tps.n_centres();
    report.layers.regularisation = options.dense_regularisation;
    report.layers.residual = Summary::of(&residual);
}

/// The stuck positions with their displacement field r|_F − r smoothed over the source
/// mesh (`iterations` umbrella steps, λ = 0.5): the stick's tangential jitter averages out
/// before the pairs drive the dense TPS.
fn smoothed_targets(source_mesh: &TriMesh, stuck: &[Point3], iterations: usize) -> Vec<Point3> {
    if iterations == 0 {
        return stuck.to_vec();
    }
    let mut field: Vec<Vector3> =
        stuck.iter().zip(source_mesh.positions()).map(|(s, r)| s - r).collect();
    smooth_vector_field(&source_mesh.vertex_adjacency(), &mut field, iterations, 0.5);
    source_mesh.positions().iter().zip(&field).map(|(r, d)| r + d).collect()
}

/// Warps every influence object and reports its distance to the skin on both sides.
#[must_use]
pub fn warp_influences(
    influences: &[InfluenceObject],
    dense: &DenseWarp,
    source_mesh: &TriMesh,
    target_bvh: &MeshBvh,
    target_mesh: &TriMesh,
    scale: f64,
    report: &mut Report,
) -> Vec<InfluenceObject> {
    let source_bvh = MeshBvh::build(source_mesh);
    influences
        .iter()
        .map(|object| {
            let primitives: Vec<Primitive> =
                object.primitives.iter().map(|p| warp_primitive(p, dense)).collect();
            let before: Vec<Point3> =
                object.primitives.iter().flat_map(|p| p.positions.iter().copied()).collect();
            let after: Vec<Point3> =
                primitives.iter().flat_map(|p| p.positions.iter().copied()).collect();
            let source_d: Vec<f32> = source_bvh
                .closest_points(source_mesh, &before)
                .iter()
                .map(|h| h.distance)
                .collect();
            let target_d: Vec<f32> =
                target_bvh.closest_points(target_mesh, &after).iter().map(|h| h.distance).collect();
            report.influence_objects.push(influence_report(
                &object.mesh_name,
                source_d,
                target_d,
                scale,
            ));
            InfluenceObject { node: object.node, mesh_name: object.mesh_name.clone(), primitives }
        })
        .collect()
}

fn warp_primitive(p: &Primitive, dense: &DenseWarp) -> Primitive {
    let positions = dense.tps.apply_all(&p.positions);
    let normals = p.normals.as_ref().map(|normals| {
        p.positions
            .par_iter()
            .zip(normals.par_iter())
            .map(|(x, n)| {
                let j = dense.tps.jacobian(to_f64(x));
                let m = j.try_inverse().map(|inv| inv.transpose());
                let mapped = m.map_or(n.cast::<f64>(), |m| m * n.cast::<f64>());
                let len = mapped.norm();
                if len > 0.0 { (mapped / len).cast::<f32>() } else { *n }
            })
            .collect::<Vec<Vector3>>()
    });
    Primitive { mode: p.mode, positions, normals, indices: p.indices.clone() }
}

fn influence_report(name: &str, source: Vec<f32>, target: Vec<f32>, scale: f64) -> InfluenceReport {
    let scale = if scale > 0.0 { scale } else { 1.0 };
    let n = source.len().max(1) as f64;
    let depth_change_mean = source
        .iter()
        .zip(&target)
        .map(|(&s, &t)| (f64::from(t) / scale - f64::from(s)).abs())
        .sum::<f64>()
        / n;
    InfluenceReport {
        name: name.to_owned(),
        n_vertices: source.len(),
        source_summary: Summary::of_f32(&source),
        target_summary: Summary::of_f32(&target),
        source_distance_to_skin: source,
        target_distance_to_skin: target,
        depth_change_mean,
    }
}
