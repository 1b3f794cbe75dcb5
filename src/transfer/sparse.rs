//! Stage 1: landmarks and the landmark thin-plate spline (§5.1–5.2, Eq. 1–3).
//!
//! Landmarks are resolved on their meshes and paired by name; names on one side only are
//! reported and ignored. The TPS maps source landmarks onto target landmarks with the 3D
//! biharmonic kernel U(r) = |r| (see [`crate::geometry::tps`] for why not the |r|² the
//! paper prints), and warps every skin vertex: R'_S = TPS(R_S).
//!
//! The linear part A of the TPS's affine term is kept: Eq. 5 maps shape displacements
//! with it. How the target is turned (joint frames, similarity-mapped shape deltas,
//! inner offsets) is the rotation of the landmarks' least-squares similarity, which
//! few landmarks pin down better than A's polar rotation.

use crate::geometry::math::{Matrix3d, Point3, Point3d, to_f64};
use crate::geometry::mesh::TriMesh;
use crate::geometry::procrustes::fit_similarity;
use crate::geometry::smooth::polar_rotation;
use crate::geometry::tps::{Tps, coincident_pairs};
use crate::rig::NamedPoint;
use crate::rig::landmarks::{LandmarkPairs, pair_by_name};
use crate::transfer::options::ShapeScale;
use crate::transfer::report::Summary;
use crate::transfer::{Input, Options, Report, Side, TransferError};

/// Fewest landmarks that pin down a 3D affine map.
pub const MIN_SHARED_LANDMARKS: usize = 4;

/// The landmark warp and what later stages derive from it.
#[derive(Debug, Clone)]
pub struct SparseWarp {
    pub tps: Tps,
    /// Linear part A of the affine term (Eq. 5).
    pub linear: Matrix3d,
    /// How the target is turned: the landmarks' least-squares rigid rotation.
    pub rotation: Matrix3d,
    /// Target units per source unit: cube root of |det A|.
    pub scale: f64,
    /// Target units per source unit by the units both landmark files declare, if they do.
    pub declared_scale: Option<f64>,
    /// TPS(r) for every skin vertex, in target scene space.
    pub warped: Vec<Point3>,
}

/// Resolves both landmark sets and pairs them by name; also returns the resolved target
/// landmarks, which the output rig carries.
///
/// # Errors
/// Bad landmark indices, or fewer than [`MIN_SHARED_LANDMARKS`] shared names.
pub fn pair_landmarks(
    input: &Input<'_>,
    report: &mut Report,
) -> Result<(LandmarkPairs, Vec<NamedPoint>), TransferError> {
    let skin = &input.source.skin.surface;
    let source = input
        .source_landmarks
        .resolve(&skin.positions, &skin.triangles, "source skin")
        .map_err(|source| TransferError::Landmarks { side: Side::Source, source })?;
    let target = input
        .target_landmarks
        .resolve(&input.target.positions, &input.target.triangles, "target")
        .map_err(|source| TransferError::Landmarks { side: Side::Target, source })?;
    let pairs = pair_by_name(&source, &target);
    if pairs.names.len() < MIN_SHARED_LANDMARKS {
        return Err(TransferError::TooFewSharedLandmarks {
            shared: pairs.names.len(),
            needed: MIN_SHARED_LANDMARKS,
            source_only: pairs.source_only,
            target_only: pairs.target_only,
        });
    }
    if !pairs.source_only.is_empty() {
        report.warnings.push(format!(
            "{} source landmarks have no target counterpart and were ignored",
            pairs.source_only.len()
        ));
    }
    if !pairs.target_only.is_empty() {
        report.warnings.push(format!(
            "{} target landmarks have no source counterpart and were ignored: {:?}",
            pairs.target_only.len(),
            pairs.target_only
        ));
    }
    report.landmarks.used = pairs.names.clone();
    report.landmarks.ignored_source_only = pairs.source_only.clone();
    report.landmarks.ignored_target_only = pairs.target_only.clone();
    Ok((pairs, target))
}

/// How the target is turned: the rotation of the least-squares similarity of the landmark
/// pairs (Umeyama), or the polar rotation of A when that fit fails. Not A's own polar
/// rotation: the TPS's affine term is the one the bending energy leaves, not the best
/// rigid fit, and with few landmarks its rotation strays (4.4° on a 10-landmark caricature
/// against 1.3° for the rigid fit, 2.2° against 2.0° with 68; the ICT truths' own turn is
/// known), which turns every transferred shape delta with it.
fn pose_rotation(p: &[Point3d], q: &[Point3d], linear: &Matrix3d) -> Matrix3d {
    fit_similarity(p, q)
        .map(|s| s.rotation)
        .unwrap_or_else(|| polar_rotation(linear).unwrap_or_else(Matrix3d::identity))
}

/// A warning naming the target landmarks that coincide ([`coincident_pairs`]) while their
/// source landmarks do not (the fit refuses those): the warp closes the gap between
/// those source points, which is right for a closed mouth and wrong for a misplaced click.
fn coincident_target_warning(pairs: &LandmarkPairs, q: &[Point3d]) -> Option<String> {
    let together: Vec<String> = coincident_pairs(q)
        .into_iter()
        .map(|(i, j)| format!("{} and {}", pairs.names[i], pairs.names[j]))
        .collect();
    (!together.is_empty()).then(|| {
        format!(
            "target landmarks {} coincide: the warp closes the gap between their source \
             landmarks (right for a closed mouth; otherwise check the clicks)",
            together.join(", ")
        )
    })
}

impl SparseWarp {
    /// The declared unit ratio when both landmark files declare units and it is within 2×
    /// of the landmarks' scale ∛|det A|; a ratio further off is taken for a wrong
    /// declaration (a file in mm labelled m would scale everything 1000×).
    #[must_use]
    pub fn trusted_units(&self) -> Option<f64> {
        let declared = self.declared_scale?;
        let ratio = declared / self.scale;
        (ratio.is_finite() && (0.5..=2.0).contains(&ratio)).then_some(declared)
    }

    /// The scale of lengths that do not grow with the face (shape deltas, tissue depths)
    /// by `rule`, and where it came from (`units` or `landmarks`).
    #[must_use]
    pub fn tissue_scale(&self, rule: ShapeScale) -> (f64, &'static str) {
        match (rule, self.trusted_units()) {
            (ShapeScale::Units, Some(units)) => (units, "units"),
            _ => (self.scale, "landmarks"),
        }
    }
}

/// Target units per source unit by the units the two landmark files declare; `None`
/// unless both declare one.
#[must_use]
pub fn declared_scale(input: &Input<'_>) -> Option<f64> {
    let source = input.source_landmarks.units?;
    let target = input.target_landmarks.units?;
    Some(source.metres() / target.metres())
}

/// Fits the landmark TPS and warps the skin; `declared_scale` is [`declared_scale`]'s.
///
/// # Errors
/// Degenerate landmark sets (coincident source landmarks, either side coplanar) from the
/// TPS fit.
pub fn fit(
    pairs: &LandmarkPairs,
    declared_scale: Option<f64>,
    source_mesh: &TriMesh,
    options: &Options,
    report: &mut Report,
) -> Result<SparseWarp, TransferError> {
    let p: Vec<Point3d> = pairs.source.iter().map(to_f64).collect();
    let q: Vec<Point3d> = pairs.target.iter().map(to_f64).collect();
    let tps = Tps::fit(&p, &q, options.tps_regularisation).map_err(TransferError::LandmarkTps)?;
    report.warnings.extend(coincident_target_warning(pairs, &q));
    report.landmarks.tps_residual = Summary::of(&tps.residuals());
    let linear = tps.linear();
    let det = linear.determinant();
    if det < 0.0 {
        report.warnings.push(
            "the landmark map mirrors the face (negative determinant): are left and right landmarks swapped?"
                .into(),
        );
    }
    let rotation = pose_rotation(&p, &q, &linear);
    let scale = det.abs().cbrt();
    report.scale.target_per_source = scale;
    report.scale.declared_target_per_source = declared_scale;
    let warped = tps.apply_all(source_mesh.positions());
    Ok(SparseWarp { tps, linear, rotation, scale, declared_scale, warped })
}
