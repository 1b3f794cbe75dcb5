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

use rayon::prelude::*;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::math::{Matrix3d, Point3, Point3d, bounding_diagonal, to_f32, to_f64};
use crate::geometry::mesh::{TriMesh, face_normal_at};
use crate::geometry::procrustes::fit_similarity;
use crate::geometry::smooth::polar_rotation;
use crate::geometry::tps::{Tps, coincident_pairs, leave_one_out_errors};
use crate::rig::NamedPoint;
use crate::rig::landmarks::{LandmarkPairs, Landmarks, LengthUnit, pair_by_name};
use crate::transfer::options::ShapeScale;
use crate::transfer::report::{LandmarkOutlier, OutlierReason, Summary};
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
    /// Where a file declares none: the unit ratio the landmarks' scale points to
    /// ([`inferred_scale`], option `infer_units`).
    pub inferred_scale: Option<f64>,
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
    warn_of_index_position_gaps(
        Side::Source,
        input.source_landmarks,
        &source,
        &skin.positions,
        report,
    );
    warn_of_index_position_gaps(
        Side::Target,
        input.target_landmarks,
        &target,
        &input.target.positions,
        report,
    );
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

/// Warns about the landmarks of one side whose vertex (or triangle) and position are more
/// than [`OFF_MESH_WARN_FRACTION`] of the mesh's diagonal apart, the farthest first: the
/// index wins, and a file whose indices are another mesh's vertex order would otherwise
/// place them silently (its positions say where they belong).
fn warn_of_index_position_gaps(
    side: Side,
    landmarks: &Landmarks,
    resolved: &[NamedPoint],
    mesh_positions: &[Point3],
    report: &mut Report,
) {
    let diagonal = f64::from(bounding_diagonal(mesh_positions));
    let mut gaps: Vec<(&str, f64)> = landmarks
        .index_position_gaps(resolved)
        .into_iter()
        .map(|(name, gap)| (name, f64::from(gap)))
        .filter(|(_, gap)| *gap > OFF_MESH_WARN_FRACTION * diagonal)
        .collect();
    if gaps.is_empty() {
        return;
    }
    report.warnings.push(format!(
        "{} {side} landmarks name a vertex or triangle more than {:.0} % of the mesh's size \
         from their own position ({}); the vertex was used: are the indices for this mesh's \
         vertex order?",
        gaps.len(),
        OFF_MESH_WARN_FRACTION * 100.0,
        farthest_named(&mut gaps),
    ));
}

/// The [`OFF_MESH_NAMED`] farthest of `(name, distance)`, sorted so, as `a 0.1234, b
/// 0.0456, …` (the ellipsis when some are left out).
fn farthest_named(items: &mut [(&str, f64)]) -> String {
    items.sort_by(|a, b| b.1.total_cmp(&a.1));
    let named: Vec<String> =
        items.iter().take(OFF_MESH_NAMED).map(|(n, d)| format!("{n} {d:.4}")).collect();
    let more = if items.len() > OFF_MESH_NAMED { ", …" } else { "" };
    format!("{}{more}", named.join(", "))
}

/// A landmark farther than this fraction of its mesh's bounding-box diagonal from the
/// mesh's surface is warned about (about 5 mm on a head): clicked on the mesh or snapped
/// to it, a landmark lies on it (the ICT targets' within 0.04 mm), so one this far off was
/// placed on another mesh, or is where a cropped scan has no surface.
pub const OFF_MESH_WARN_FRACTION: f64 = 0.02;

/// When a side's landmarks' *median* distance from its mesh exceeds this fraction of the
/// mesh's diagonal the transfer is refused: the set is in another space or unit than the
/// mesh (local against world coordinates, centimetres against metres), and every stage
/// after it would stick a face fitted to somewhere else onto the target.
pub const OFF_MESH_REFUSE_FRACTION: f64 = 0.1;

/// The most landmarks an off-mesh warning names.
const OFF_MESH_NAMED: usize = 5;

/// Measures how far each of one side's used landmarks (`names`, `points`) lies from that
/// side's mesh and returns the summary (the report's `landmarks.off_target` /
/// `off_source`, that side's units); warns about those beyond [`OFF_MESH_WARN_FRACTION`]
/// of the mesh's diagonal, and refuses a set whose median is beyond
/// [`OFF_MESH_REFUSE_FRACTION`].
///
/// # Errors
/// [`TransferError::LandmarksOffMesh`] naming the side, the median, the farthest landmark
/// and the mesh's size.
pub fn check_on_mesh(
    side: Side,
    (names, points): (&[String], &[Point3]),
    (bvh, mesh): (&MeshBvh, &TriMesh),
    report: &mut Report,
) -> Result<Summary, TransferError> {
    let distances: Vec<f64> =
        bvh.closest_points(mesh, points).iter().map(|h| f64::from(h.distance)).collect();
    let summary = Summary::of(&distances);
    let diagonal = f64::from(mesh.diagonal());
    let mut off: Vec<(&str, f64)> = names
        .iter()
        .zip(&distances)
        .filter(|(_, d)| **d > OFF_MESH_WARN_FRACTION * diagonal)
        .map(|(name, d)| (name.as_str(), *d))
        .collect();
    // A median past the refusal is past the warning too, so nothing here is refused.
    if off.is_empty() {
        return Ok(summary);
    }
    let named = farthest_named(&mut off);
    if summary.median > OFF_MESH_REFUSE_FRACTION * diagonal {
        let (farthest, max) = off[0];
        return Err(TransferError::LandmarksOffMesh {
            side,
            median: summary.median,
            max,
            farthest: farthest.to_owned(),
            diagonal,
        });
    }
    report.warnings.push(format!(
        "{} {side} landmarks lie more than {:.0} % of the {side} mesh's size off its surface \
         (farthest: {named}): are they placed on this mesh?",
        off.len(),
        OFF_MESH_WARN_FRACTION * 100.0,
    ));
    Ok(summary)
}

/// A landmark is an outlier when the others put it more than this many times the median
/// leave-one-out error away. On the ICT targets with 68 clean landmarks the largest ratio
/// is 3.5 (2.6 with 0.3 mm of scan noise; 2.4 with 10 landmarks, 1.8 with 12); a pair of
/// brow landmarks with swapped labels is at 72, a lip corner clicked 15 mm off at 17.
pub const OUTLIER_RATIO: f64 = 8.0;

/// … and more than this fraction of the target landmarks' bounding-box diagonal away
/// (about 4 mm on a face), so a set of near-perfect landmarks drops none for a ratio
/// alone.
pub const OUTLIER_MIN_FRACTION: f64 = 0.02;

/// … and more than this many times its distance to the nearest other target landmark. A
/// landmark far from the rest (an ear tip, the crown, the back of the neck) is predicted
/// by extrapolation, 16–20× the median off on dev_units for correct clicks, but within
/// 0.15 of its spacing; a swapped label is 5–14 spacings off (the rest of the face puts
/// it where its namesake is), a lip corner 15 mm off the lip 0.8.
pub const OUTLIER_MIN_SPACINGS: f64 = 0.5;

/// At most this fraction of the landmarks is left out (at least one): a set with more
/// outliers than that is not repaired by dropping some, and the report shows its errors.
pub const MAX_OUTLIER_FRACTION: f64 = 0.1;

/// Fewest landmarks screened for outliers: with fewer, each one's leave-one-out
/// prediction is an extrapolation and no longer tells a misplaced landmark from a sparse
/// region.
pub const MIN_SCREENED_LANDMARKS: usize = 8;

/// Most landmarks screened: each round is `O(n³)` (about 50 ms at 400), and a file with
/// more is a dense correspondence from a tool rather than clicks.
pub const MAX_SCREENED_LANDMARKS: usize = 400;

/// Stage `landmark_outliers` (option `drop_landmark_outliers`): leaves out the landmarks
/// the rest contradict (files of [`MIN_SCREENED_LANDMARKS`] to [`MAX_SCREENED_LANDMARKS`]
/// landmarks; with the option off the errors are still reported). Each round computes
/// every landmark's leave-one-out error (how far the interpolating TPS through all the
/// others misses it, [`leave_one_out_errors`]) and drops the worst of those above
/// [`OUTLIER_RATIO`] × the median, [`OUTLIER_MIN_FRACTION`] of the landmarks' size and
/// [`OUTLIER_MIN_SPACINGS`] × its distance to the nearest other landmark, up to
/// [`MAX_OUTLIER_FRACTION`] of them; one at a time because an outlier also spoils its
/// neighbours' predictions (with a lip corner 15 mm off, its neighbours are at 9× the
/// median until it goes). Then `drop_swapped_pair` looks for a swapped pair among sets
/// too small for this screen, by the folds of the landmark warp.
///
/// A landmark that is wrong warps the whole region around it: the pair of swapped brow
/// labels on dev_permuted folds the forehead over (correspondence error 0.91 → 2.06 mm,
/// shape error 0.043 → 0.111); with both left out the rest of the landmarks and the
/// refinement recover it. The report lists what was dropped (`landmarks.outliers`) and
/// the leave-one-out errors of the landmarks used (`landmarks.leave_one_out`); the
/// resolved target landmarks the output carries are all of the file's.
#[must_use]
pub fn drop_outliers(
    mut pairs: LandmarkPairs,
    source_mesh: &TriMesh,
    options: &Options,
    report: &mut Report,
) -> LandmarkPairs {
    let max_dropped = ((pairs.names.len() as f64 * MAX_OUTLIER_FRACTION) as usize).max(1);
    let size = bounding_diagonal(&pairs.target.iter().map(to_f64).collect::<Vec<_>>());
    while let Some(errors) = screening_errors(&pairs) {
        report.landmarks.leave_one_out = Summary::of(&errors);
        if !options.drop_landmark_outliers
            || report.landmarks.outliers.len() >= max_dropped
            || pairs.names.len() <= MIN_SCREENED_LANDMARKS
        {
            break;
        }
        let median = report.landmarks.leave_one_out.median;
        let spacing = nearest_other_distances(&pairs.target);
        let is_outlier = |k: usize| {
            errors[k] > OUTLIER_RATIO * median
                && errors[k] > OUTLIER_MIN_FRACTION * size
                && errors[k] > OUTLIER_MIN_SPACINGS * spacing[k]
        };
        let Some(worst) = (0..errors.len())
            .filter(|&k| is_outlier(k))
            .max_by(|&a, &b| errors[a].total_cmp(&errors[b]))
        else {
            break;
        };
        let error = errors[worst];
        let name = pairs.names.remove(worst);
        pairs.source.remove(worst);
        pairs.target.remove(worst);
        report.warnings.push(format!(
            "landmark {name:?} is {error:.4} target units from where the other {} put it \
             ({:.0}× their median, {:.1}× its distance to the nearest other landmark): left \
             out (option drop_landmark_outliers); check its position and label",
            pairs.names.len(),
            error / median,
            error / spacing[worst]
        ));
        report.landmarks.outliers.push(LandmarkOutlier {
            name,
            reason: OutlierReason::LeaveOneOut,
            swapped_with: None,
            error: Some(error),
            median_error: Some(median),
        });
    }
    if options.drop_landmark_outliers {
        for _ in 0..MAX_SWAPPED_PAIRS {
            let found;
            (pairs, found) = drop_swapped_pair(pairs, source_mesh, options, report);
            if !found {
                break;
            }
        }
    }
    report.landmarks.used.clone_from(&pairs.names);
    pairs
}

/// Most swapped pairs `drop_swapped_pair` leaves out, one pair per search.
pub const MAX_SWAPPED_PAIRS: usize = 2;

/// Most landmarks searched for a swapped pair by `drop_swapped_pair` (each candidate is a
/// fit and a warp of the skin; larger sets are screened by their leave-one-out errors).
pub const MAX_SWAP_SEARCH_LANDMARKS: usize = 40;

/// The second half of `landmark_outliers`, for sets too small for the leave-one-out
/// screen to see a swap (10 landmarks: 1.6× the median): when the landmark warp turns
/// more than [`WARP_FOLD_WARNING_FRACTION`] of the skin inside out, and exchanging the
/// targets of one landmark near the folds with another's leaves (almost) no fold, or a
/// quarter of them at most (another pair is swapped too), the two labels were swapped,
/// and both are left out; then the search runs again, for [`MAX_SWAPPED_PAIRS`] pairs. On dev_sparse with `eye_l_0` and `eye_r_3`
/// exchanged: 156 folded triangles, 0 with the labels put back; eye joints 3.25 → 1.15 mm
/// (the clean file: 1.14). A fold no exchange repairs is only warned about (by [`fit`]).
fn drop_swapped_pair(
    mut pairs: LandmarkPairs,
    source_mesh: &TriMesh,
    options: &Options,
    report: &mut Report,
) -> (LandmarkPairs, bool) {
    let n = pairs.names.len();
    let limit = WARP_FOLD_WARNING_FRACTION * source_mesh.n_triangles() as f64;
    if !(MIN_SHARED_LANDMARKS + 2..=MAX_SWAP_SEARCH_LANDMARKS).contains(&n) {
        return (pairs, false);
    }
    // The folds of the warp onto `targets`, and whether its affine part mirrors (a
    // candidate exchange must not: mirroring a few landmarks can also unfold a warp).
    let p: Vec<Point3d> = pairs.source.iter().map(to_f64).collect();
    let folds_with = |targets: &[Point3]| -> Option<(Vec<usize>, bool)> {
        let q: Vec<Point3d> = targets.iter().map(to_f64).collect();
        let tps = Tps::fit(&p, &q, options.tps_regularisation).ok()?;
        let folds = warp_folds(source_mesh, &tps, &tps.apply_all(source_mesh.positions()));
        Some((folds, tps.linear().determinant() < 0.0))
    };
    let Some((folded, mirrored)) = folds_with(&pairs.target) else { return (pairs, false) };
    if folded.len() as f64 <= limit {
        return (pairs, false);
    }
    let suspects = nearest_landmark_indices(source_mesh, &folded, &pairs);
    let best = suspects
        .iter()
        .flat_map(|&i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
        .filter_map(|(i, j)| {
            let mut exchanged = pairs.target.clone();
            exchanged.swap(i, j);
            folds_with(&exchanged).filter(|&(_, m)| m == mirrored).map(|(f, _)| (f.len(), i, j))
        })
        .min();
    let Some((remaining, i, j)) =
        best.filter(|&(remaining, ..)| remaining as f64 <= limit.max(folded.len() as f64 / 4.0))
    else {
        return (pairs, false);
    };
    report.warnings.push(format!(
        "landmarks {:?} and {:?} look swapped: the landmark warp turns {} skin triangles \
         inside out with them as labelled and {remaining} with their positions exchanged; both \
         left out (option drop_landmark_outliers); check their labels",
        pairs.names[i],
        pairs.names[j],
        folded.len()
    ));
    let errors = screening_errors(&pairs);
    let median = errors.as_ref().map(|_| report.landmarks.leave_one_out.median);
    for (k, other) in [(i, j), (j, i)] {
        report.landmarks.outliers.push(LandmarkOutlier {
            name: pairs.names[k].clone(),
            reason: OutlierReason::Swapped,
            swapped_with: Some(pairs.names[other].clone()),
            error: errors.as_ref().map(|e| e[k]),
            median_error: median,
        });
    }
    for k in [i.max(j), i.min(j)] {
        pairs.names.remove(k);
        pairs.source.remove(k);
        pairs.target.remove(k);
    }
    report.landmarks.leave_one_out =
        screening_errors(&pairs).map_or_else(Summary::default, |e| Summary::of(&e));
    (pairs, true)
}

/// Per point, the distance to the nearest other point (brute force: landmark sets are
/// small; infinite for a lone point).
fn nearest_other_distances(points: &[Point3]) -> Vec<f64> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            points
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, q)| f64::from((p - q).norm()))
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

/// The leave-one-out errors of `pairs`, when there are enough to screen and the fit is
/// well posed (a degenerate set is left to [`fit`] to report).
fn screening_errors(pairs: &LandmarkPairs) -> Option<Vec<f64>> {
    if !(MIN_SCREENED_LANDMARKS..=MAX_SCREENED_LANDMARKS).contains(&pairs.names.len()) {
        return None;
    }
    let p: Vec<Point3d> = pairs.source.iter().map(to_f64).collect();
    let q: Vec<Point3d> = pairs.target.iter().map(to_f64).collect();
    leave_one_out_errors(&p, &q).ok()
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
    /// by `rule`, and where it came from (`units`, `inferred_units` or `landmarks`).
    #[must_use]
    pub fn tissue_scale(&self, rule: ShapeScale) -> (f64, &'static str) {
        match (rule, self.trusted_units(), self.inferred_scale) {
            (ShapeScale::Units, Some(units), _) => (units, "units"),
            (ShapeScale::Units, None, Some(inferred)) => (inferred, "inferred_units"),
            _ => (self.scale, "landmarks"),
        }
    }
}

/// The landmarks' median leave-one-out error (`landmark_error`, target units) in edge
/// lengths of the source skin scaled by the landmark warp (`warp_scale`, ∛|det A|): how
/// far, in the skin's own sampling, the landmarks leave the warp uncertain (0.2–0.25 on
/// the ICT files with 68 landmarks, 1.7 with twelve on a caricature, 3.6 with ten);
/// 0 when the source has no edges.
#[must_use]
pub fn landmark_spread(landmark_error: f64, warp_scale: f64, source_mesh: &TriMesh) -> f64 {
    let h_source = f64::from(source_mesh.mean_edge_length()) * warp_scale;
    if h_source > 0.0 && landmark_error.is_finite() { landmark_error / h_source } else { 0.0 }
}

/// The length units the two landmark files declare, each if it does.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeclaredUnits {
    pub source: Option<LengthUnit>,
    pub target: Option<LengthUnit>,
}

impl DeclaredUnits {
    /// The units `input`'s landmark files declare.
    #[must_use]
    pub fn of(input: &Input<'_>) -> Self {
        Self { source: input.source_landmarks.units, target: input.target_landmarks.units }
    }

    /// Target units per source unit, `None` unless both files declare a unit.
    #[must_use]
    pub fn ratio(self) -> Option<f64> {
        Some(self.source?.metres() / self.target?.metres())
    }
}

/// How far (as a factor either way) the landmarks' scale may be from a unit ratio and
/// still be taken for it ([`inferred_scale`]): identities differ in size by 2–13 % on the
/// ICT targets, and once one side's unit is known the nearest two candidate ratios are
/// 2.54× apart (inches and centimetres), so windows of ±25 % never overlap there.
const UNIT_RATIO_TOLERANCE: f64 = 1.25;

/// The unit ratio (target units per source unit) the landmarks' scale `landmark_scale`
/// points to, where at least one file declares no unit: every ratio of a unit the
/// undeclared side(s) may be in ([`LengthUnit::ALL`]) to the other side's, kept when it
/// is the only one within `UNIT_RATIO_TOLERANCE` of the landmarks' scale. `None` when
/// both files declare units (their ratio is the answer), when no ratio is that near, or
/// when two are (with neither side declared, 10 and 12 — centimetres to millimetres and
/// feet to inches — are both candidates for a scale of 11).
#[must_use]
pub fn inferred_scale(units: DeclaredUnits, landmark_scale: f64) -> Option<f64> {
    if units.ratio().is_some() || !(landmark_scale.is_finite() && landmark_scale > 0.0) {
        return None;
    }
    let either = |unit: Option<LengthUnit>| unit.map_or(LengthUnit::ALL.to_vec(), |u| vec![u]);
    let mut near: Vec<f64> = either(units.source)
        .into_iter()
        .flat_map(|s| either(units.target).into_iter().map(move |t| s.metres() / t.metres()))
        .filter(|ratio| (landmark_scale / ratio).ln().abs() <= UNIT_RATIO_TOLERANCE.ln())
        .collect();
    near.sort_by(f64::total_cmp);
    // Equal ratios of different pairs (every unit to itself) are one candidate.
    near.dedup_by(|a, b| (*a / *b - 1.0).abs() < 1e-9);
    match near.as_slice() {
        [only] => Some(*only),
        _ => None,
    }
}

/// The warning that names an inferred unit ratio.
fn inferred_units_warning(units: DeclaredUnits, inferred: f64, landmark_scale: f64) -> String {
    let undeclared = match (units.source, units.target) {
        (Some(_), None) => "the target landmark file declares",
        (None, Some(_)) => "the source landmark file declares",
        _ => "neither landmark file declares",
    };
    let named = units
        .source
        .and_then(|s| {
            LengthUnit::ALL
                .into_iter()
                .find(|t| (s.metres() / t.metres() / inferred - 1.0).abs() < 1e-9)
        })
        .map(|t| format!(" (the target in {})", t.symbol()))
        .unwrap_or_default();
    format!(
        "{undeclared} no units: what is scaled by the units (shape deltas and layer depths \
         with `shape_scale`/`layer_depth_scale` `units`) takes the unit ratio {inferred}{named} \
         nearest the landmarks' scale {landmark_scale:.4}; declare \"units\" to be sure"
    )
}

/// Fits the landmark TPS and warps the skin; `units` are what the landmark files declare
/// (their ratio, or one inferred where a file declares none with `infer_units`, sizes
/// what does not grow with the face).
///
/// # Errors
/// Degenerate landmark sets (coincident source landmarks, either side coplanar) from the
/// TPS fit.
pub fn fit(
    pairs: &LandmarkPairs,
    units: DeclaredUnits,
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
    let declared_scale = units.ratio();
    report.scale.declared_target_per_source = declared_scale;
    let inferred_scale = inferred_scale(units, scale).filter(|_| options.infer_units);
    report.scale.inferred_target_per_source = inferred_scale;
    if let Some(inferred) = inferred_scale {
        report.warnings.push(inferred_units_warning(units, inferred, scale));
    }
    let warped = tps.apply_all(source_mesh.positions());
    let folded = warp_folds(source_mesh, &tps, &warped);
    report.landmarks.warp_folds = folded.len();
    if folded.len() as f64 > WARP_FOLD_WARNING_FRACTION * source_mesh.n_triangles() as f64 {
        report.warnings.push(format!(
            "the landmark warp alone turns {} skin triangles inside out, nearest the \
             landmarks {}: are labels swapped or landmarks misplaced there?",
            folded.len(),
            nearest_landmarks(source_mesh, &folded, pairs).join(", ")
        ));
    }
    Ok(SparseWarp { tps, linear, rotation, scale, declared_scale, inferred_scale, warped })
}

/// A landmark warp that turns more than this fraction of the skin's triangles inside out
/// is reported as suspect. Clean ICT landmark files turn none, with 2 mm of noise on
/// every landmark 0.03 %; a swapped pair of labels 0.7–3.9 %, also among 10 landmarks,
/// where the leave-one-out screen cannot tell it.
pub const WARP_FOLD_WARNING_FRACTION: f64 = 0.001;

/// The skin triangles the landmark warp turns over: oriented against their image under
/// the warp's affine part, which a smooth warp follows (a mirroring landmark set is
/// reported on its own, by the sign of det A).
fn warp_folds(source_mesh: &TriMesh, tps: &Tps, warped: &[Point3]) -> Vec<usize> {
    let (linear, translation) = (tps.linear(), tps.translation());
    let affine: Vec<Point3> = source_mesh
        .positions()
        .par_iter()
        .map(|p| to_f32(&Point3d::from(linear * to_f64(p).coords + translation)))
        .collect();
    (0..source_mesh.n_triangles())
        .into_par_iter()
        .filter(|&k| {
            let t = &source_mesh.triangles()[k];
            face_normal_at(&affine, t).dot(&face_normal_at(warped, t)) < 0.0
        })
        .collect()
}

/// The names of the (up to three) landmarks nearest most of the `triangles`, most often
/// first.
fn nearest_landmarks(
    source_mesh: &TriMesh,
    triangles: &[usize],
    pairs: &LandmarkPairs,
) -> Vec<String> {
    nearest_landmark_indices(source_mesh, triangles, pairs)
        .into_iter()
        .map(|i| pairs.names[i].clone())
        .collect()
}

/// The (up to three) landmarks nearest most of the `triangles`, most often first.
fn nearest_landmark_indices(
    source_mesh: &TriMesh,
    triangles: &[usize],
    pairs: &LandmarkPairs,
) -> Vec<usize> {
    let mut counts = vec![0usize; pairs.names.len()];
    for &t in triangles {
        let [a, b, c] = source_mesh.triangle_points(t);
        let centre = Point3::from((a.coords + b.coords + c.coords) / 3.0);
        let nearest = (0..pairs.source.len()).min_by(|&i, &j| {
            (pairs.source[i] - centre)
                .norm_squared()
                .total_cmp(&(pairs.source[j] - centre).norm_squared())
        });
        if let Some(i) = nearest {
            counts[i] += 1;
        }
    }
    let mut order: Vec<usize> = (0..counts.len()).filter(|&i| counts[i] > 0).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(counts[i]));
    order.truncate(3);
    order
}

#[cfg(test)]
#[expect(clippy::suboptimal_flops, reason = "test arithmetic, not a hot path")]
mod tests {
    use super::*;
    use crate::geometry::math::Vector3;

    fn units(source: Option<&str>, target: Option<&str>) -> DeclaredUnits {
        DeclaredUnits {
            source: source.and_then(LengthUnit::parse),
            target: target.and_then(LengthUnit::parse),
        }
    }

    #[test]
    fn an_undeclared_unit_is_the_one_whose_ratio_alone_is_near_the_landmarks_scale() {
        // A source in metres: the target is in cm, m, mm or inches by its size.
        assert_eq!(inferred_scale(units(Some("m"), None), 87.1), Some(100.0));
        assert_eq!(inferred_scale(units(Some("m"), None), 1.12), Some(1.0));
        assert_eq!(inferred_scale(units(Some("m"), None), 1080.0), Some(1000.0));
        assert_eq!(inferred_scale(units(Some("m"), None), 36.0), Some(1.0 / 0.0254));
        // The source undeclared, the target in millimetres: the source was in centimetres.
        assert_eq!(inferred_scale(units(None, Some("mm")), 9.0), Some(0.01 / 0.001));
        // Neither: one ratio near 95 (100), two near 11 (10 = cm/mm, 12 = ft/in).
        assert_eq!(inferred_scale(units(None, None), 95.0), Some(100.0));
        assert_eq!(inferred_scale(units(None, None), 1.1), Some(1.0));
        assert_eq!(inferred_scale(units(None, None), 11.0), None);
    }

    #[test]
    fn no_unit_is_inferred_when_both_are_declared_or_no_ratio_is_near() {
        assert_eq!(inferred_scale(units(Some("m"), Some("cm")), 87.1), None);
        assert_eq!(inferred_scale(units(Some("m"), None), 60.0), None);
        assert_eq!(inferred_scale(units(Some("m"), None), 1.6), None);
        for bad in [f64::NAN, 0.0, -100.0, f64::INFINITY] {
            assert_eq!(inferred_scale(units(Some("m"), None), bad), None);
        }
    }

    /// Landmarks on a smoothly bent sheet (a face-like dome), 9 × 9 = 81 of them, and the
    /// same points under a smooth non-affine map as the target.
    fn dome_pairs() -> LandmarkPairs {
        let mut pairs = LandmarkPairs::default();
        for i in 0..9 {
            for j in 0..9 {
                let (x, y) = (f64::from(i) / 8.0 - 0.5, f64::from(j) / 8.0 - 0.5);
                let z = 0.3 * (1.0 - x * x - y * y);
                let source = Point3::new(x as f32, y as f32, z as f32);
                let target = Point3::new(
                    (1.1 * x + 0.05 * y * y) as f32,
                    (0.9 * y + 0.03 * x) as f32,
                    (z + 0.05 * x * y) as f32,
                );
                pairs.names.push(format!("l{i}{j}"));
                pairs.source.push(source);
                pairs.target.push(target);
            }
        }
        pairs
    }

    /// The dome's sheet itself, its landmarks at the vertices (two triangles per cell).
    fn dome_mesh(pairs: &LandmarkPairs) -> TriMesh {
        let mut triangles = Vec::new();
        for i in 0..8u32 {
            for j in 0..8u32 {
                let v = i * 9 + j;
                triangles.push([v, v + 9, v + 1]);
                triangles.push([v + 1, v + 9, v + 10]);
            }
        }
        TriMesh::new(pairs.source.clone(), triangles).expect("a valid grid")
    }

    fn screen(pairs: LandmarkPairs, options: &Options, report: &mut Report) -> LandmarkPairs {
        let mesh = dome_mesh(&dome_pairs());
        drop_outliers(pairs, &mesh, options, report)
    }

    fn names(report: &Report) -> Vec<&str> {
        report.landmarks.outliers.iter().map(|o| o.name.as_str()).collect()
    }

    #[test]
    fn a_landmark_warp_that_folds_the_skin_is_warned_about_near_its_landmarks() {
        let skin = crate::geometry::test_util::icosphere(3);
        // The icosahedron's twelve corners, on a sphere twice as large elsewhere.
        let mut pairs = LandmarkPairs::default();
        for v in 0..12 {
            let p = skin.positions()[v];
            pairs.names.push(format!("corner{v}"));
            pairs.source.push(p);
            pairs.target.push(Point3::from(p.coords * 2.0) + Vector3::new(1.0, 0.0, 0.0));
        }
        let mut report = Report::default();
        fit(&pairs, DeclaredUnits::default(), &skin, &Options::default(), &mut report)
            .expect("well-posed");
        assert_eq!(report.landmarks.warp_folds, 0);
        assert!(report.warnings.is_empty(), "{:?}", report.warnings);

        pairs.target.swap(0, 1);
        let mut report = Report::default();
        fit(&pairs, DeclaredUnits::default(), &skin, &Options::default(), &mut report)
            .expect("well-posed");
        let folds = report.landmarks.warp_folds;
        assert!(folds as f64 > WARP_FOLD_WARNING_FRACTION * skin.n_triangles() as f64, "{folds}");
        let warning = report.warnings.iter().find(|w| w.contains("inside out")).expect("warned");
        assert!(warning.contains("corner0") || warning.contains("corner1"), "{warning}");
    }

    #[test]
    fn among_few_landmarks_a_swapped_pair_is_found_by_the_folds_it_makes() {
        let skin = crate::geometry::test_util::icosphere(3);
        let mut pairs = LandmarkPairs::default();
        // Seven points spread over the sphere: too few for the leave-one-out screen.
        for v in [0, 9, 25, 60, 101, 200, 333] {
            let p = skin.positions()[v];
            pairs.names.push(format!("corner{v}"));
            pairs.source.push(p);
            pairs.target.push(Point3::from(p.coords * 2.0));
        }
        let mut report = Report::default();
        assert_eq!(
            drop_outliers(pairs.clone(), &skin, &Options::default(), &mut report).names.len(),
            7
        );
        assert!(report.landmarks.outliers.is_empty());

        pairs.target.swap(1, 3);
        let mut report = Report::default();
        let kept = drop_outliers(pairs.clone(), &skin, &Options::default(), &mut report);
        assert_eq!(
            kept.names,
            ["corner0", "corner25", "corner101", "corner200", "corner333"],
            "{:?}",
            report.warnings
        );
        let outliers = &report.landmarks.outliers;
        assert_eq!(outliers.len(), 2);
        assert!(outliers.iter().all(|o| o.reason == OutlierReason::Swapped && o.error.is_none()));
        assert_eq!(outliers[0].swapped_with.as_deref(), Some(outliers[1].name.as_str()));
        assert!(
            report.warnings.iter().any(|w| w.contains("look swapped")),
            "{:?}",
            report.warnings
        );

        // Off, the pair stays (and `fit` warns about the folds).
        let off = Options { drop_landmark_outliers: false, ..Options::default() };
        let mut report = Report::default();
        assert_eq!(drop_outliers(pairs, &skin, &off, &mut report).names.len(), 7);
    }

    #[test]
    fn two_swaps_that_fold_alike_drop_no_landmark_that_was_right() {
        // Exchanging either pair back leaves about half the folds, and so does exchanging
        // one of them with a third landmark: no single exchange is convincing, so none is
        // made (`fit` warns about the folds). Accepting "half the folds" would drop p550,
        // which is right, and keep p60, which is not.
        let skin = crate::geometry::test_util::icosphere(3);
        let mut pairs = LandmarkPairs::default();
        for v in [0, 9, 25, 60, 101, 200, 333, 400, 450, 500, 550] {
            let p = skin.positions()[v];
            pairs.names.push(format!("p{v}"));
            pairs.source.push(p);
            pairs.target.push(p);
        }
        pairs.target.swap(1, 3);
        pairs.target.swap(5, 8);
        let mut report = Report::default();
        let kept = drop_outliers(pairs, &skin, &Options::default(), &mut report);
        let swapped = ["p9", "p60", "p200", "p450"];
        assert!(names(&report).iter().all(|n| swapped.contains(n)), "{:?}", report.warnings);
        assert!(kept.names.len() >= 7);
    }

    #[test]
    fn a_clean_set_keeps_every_landmark_and_reports_their_errors() {
        let mut report = Report::default();
        let pairs = screen(dome_pairs(), &Options::default(), &mut report);
        assert_eq!(pairs.names.len(), 81);
        assert!(report.landmarks.outliers.is_empty());
        assert_eq!(report.landmarks.leave_one_out.count, 81);
        assert!(report.landmarks.leave_one_out.max > 0.0);
        assert_eq!(report.landmarks.used, pairs.names);
    }

    #[test]
    fn a_swapped_pair_is_left_out_and_named() {
        let mut pairs = dome_pairs();
        pairs.target.swap(20, 60);
        let (a, b) = (pairs.names[20].clone(), pairs.names[60].clone());
        let mut report = Report::default();
        let kept = screen(pairs, &Options::default(), &mut report);
        let mut dropped = names(&report);
        dropped.sort_unstable();
        assert_eq!(dropped, [a.as_str(), b.as_str()]);
        assert_eq!(kept.names.len(), 79);
        assert!(!kept.names.contains(&a) && !kept.names.contains(&b));
        assert_eq!(kept.source.len(), 79);
        assert_eq!(kept.target.len(), 79);
        assert!(report.landmarks.outliers.iter().all(|o| o.reason == OutlierReason::LeaveOneOut
            && o.error.expect("screened") > OUTLIER_RATIO * o.median_error.expect("screened")));
        assert_eq!(report.warnings.iter().filter(|w| w.contains("left out")).count(), 2);
    }

    #[test]
    fn a_lone_landmark_far_from_the_rest_is_kept_though_its_prediction_misses() {
        // An ear tip or the crown: three sheet widths away, predicted by extrapolation and
        // off by a fifth of a width (hundreds of times the sheet's median error), but a
        // small part of its distance to any other landmark.
        let mut pairs = dome_pairs();
        pairs.names.push("crown".into());
        pairs.source.push(Point3::new(0.0, 3.0, 0.0));
        pairs.target.push(Point3::new(0.2, 2.9, 0.1));
        let mut report = Report::default();
        let kept = screen(pairs, &Options::default(), &mut report);
        assert!(report.landmarks.outliers.is_empty(), "{:?}", report.landmarks.outliers);
        assert_eq!(kept.names.len(), 82);
        assert!(report.landmarks.leave_one_out.max > 50.0 * report.landmarks.leave_one_out.median);
    }

    #[test]
    fn with_the_option_off_or_too_few_landmarks_nothing_is_dropped() {
        let mut pairs = dome_pairs();
        pairs.target.swap(20, 60);
        let off = Options { drop_landmark_outliers: false, ..Options::default() };
        let mut report = Report::default();
        assert_eq!(screen(pairs.clone(), &off, &mut report).names.len(), 81);
        assert!(report.landmarks.outliers.is_empty());
        // The errors are still measured: the swapped pair stands out.
        assert!(report.landmarks.leave_one_out.max > 10.0 * report.landmarks.leave_one_out.median);

        let few = LandmarkPairs {
            names: pairs.names[..MIN_SCREENED_LANDMARKS - 1].to_vec(),
            source: pairs.source[..MIN_SCREENED_LANDMARKS - 1].to_vec(),
            target: pairs.target[..MIN_SCREENED_LANDMARKS - 1].to_vec(),
            ..LandmarkPairs::default()
        };
        let mut report = Report::default();
        assert_eq!(screen(few, &Options::default(), &mut report).names.len(), 7);
        assert_eq!(report.landmarks.leave_one_out.count, 0);
    }

    #[test]
    fn at_most_a_tenth_of_the_landmarks_is_dropped() {
        let mut pairs = dome_pairs();
        // Five swapped pairs in different parts of the sheet: 10 of 81 landmarks.
        for (a, b) in [(10, 12), (15, 33), (47, 65), (68, 70), (39, 41)] {
            pairs.target.swap(a, b);
        }
        let mut report = Report::default();
        let kept = screen(pairs, &Options::default(), &mut report);
        assert_eq!(report.landmarks.outliers.len(), 8);
        assert_eq!(kept.names.len(), 73);
    }

    /// [`check_on_mesh`] of the target side, its summary kept as the transfer keeps it.
    fn check_target(
        pairs: &LandmarkPairs,
        target: (&MeshBvh, &TriMesh),
        report: &mut Report,
    ) -> Result<(), TransferError> {
        let side = (pairs.names.as_slice(), pairs.target.as_slice());
        report.landmarks.off_target = check_on_mesh(Side::Target, side, target, report)?;
        Ok(())
    }

    /// The dome's source landmarks as the target's: they lie on the dome's mesh.
    fn on_the_dome() -> (LandmarkPairs, TriMesh, MeshBvh) {
        let mut pairs = dome_pairs();
        pairs.target.clone_from(&pairs.source);
        let mesh = dome_mesh(&pairs);
        let bvh = MeshBvh::build(&mesh);
        (pairs, mesh, bvh)
    }

    #[test]
    fn landmarks_on_the_target_pass_and_measure_zero() {
        let (pairs, mesh, bvh) = on_the_dome();
        let mut report = Report::default();
        check_target(&pairs, (&bvh, &mesh), &mut report).expect("on the mesh");
        assert_eq!(report.landmarks.off_target.count, 81);
        assert!(report.landmarks.off_target.max < 1e-6, "{:?}", report.landmarks.off_target);
        assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    }

    #[test]
    fn a_landmark_off_the_target_is_warned_about_by_name() {
        let (mut pairs, mesh, bvh) = on_the_dome();
        // 5 % of the diagonal above the sheet: past the warning's 2 %.
        let lift = 0.05 * mesh.diagonal();
        pairs.target[40].z += lift;
        pairs.target[3].z += 0.5 * lift;
        let mut report = Report::default();
        check_target(&pairs, (&bvh, &mesh), &mut report).expect("the median is on the mesh");
        assert!((report.landmarks.off_target.max - f64::from(lift)).abs() < 1e-4);
        assert_eq!(report.warnings.len(), 1, "{:?}", report.warnings);
        let warning = &report.warnings[0];
        // Farthest first.
        assert!(warning.starts_with("2 target landmarks"), "{warning}");
        let (l44, l03) = (warning.find("l44").expect("named"), warning.find("l03").expect("named"));
        assert!(l44 < l03, "{warning}");
    }

    #[test]
    fn landmarks_in_another_space_than_the_target_are_refused() {
        let (mut pairs, mesh, bvh) = on_the_dome();
        // The whole set moved by half the mesh's size, as landmarks in a parent's space.
        let shift = 0.5 * mesh.diagonal();
        for p in &mut pairs.target {
            p.x += shift;
            p.z += shift;
        }
        let mut report = Report::default();
        let err = check_target(&pairs, (&bvh, &mesh), &mut report).expect_err("elsewhere");
        let TransferError::LandmarksOffMesh { side, median, diagonal, ref farthest, max } = err
        else {
            panic!("unexpected error {err}");
        };
        assert_eq!(side, Side::Target);
        assert!(median > OFF_MESH_REFUSE_FRACTION * diagonal);
        assert!(max >= median && !farthest.is_empty());
        assert!(err.to_string().contains("scene coordinates and units"), "{err}");
    }

    #[test]
    fn source_landmarks_off_the_source_skin_are_refused_as_the_source_s() {
        let (mut pairs, mesh, bvh) = on_the_dome();
        for p in &mut pairs.source {
            p.y += 2.0 * mesh.diagonal();
        }
        let mut report = Report::default();
        let side = (pairs.names.as_slice(), pairs.source.as_slice());
        let err = check_on_mesh(Side::Source, side, (&bvh, &mesh), &mut report).expect_err("off");
        assert!(matches!(err, TransferError::LandmarksOffMesh { side: Side::Source, .. }));
        let message = err.to_string();
        assert!(message.starts_with("source landmarks lie off the source mesh"), "{message}");
        assert!(message.contains("the source file's scene coordinates"), "{message}");
    }
}
