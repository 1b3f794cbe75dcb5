//! Stage 2: STK, the dense correspondence of §5.3 (Eq. 4): r|_F = STK_F(TPS(r)).
//!
//! Every warped skin vertex moves to its closest point on the target surface (exact
//! point-to-triangle distance over a BVH). A source triangle *folds* when its normal
//! after sticking points against its normal after the TPS; it *collapses* when sticking
//! shrinks its area below [`COLLAPSE_RATIO`] of the warped area.
//!
//! With `stick_trusted_only` a vertex whose match fails the [`MatchFilter`] test (too far,
//! normals disagree, on the target's open border) keeps its refined warp position: after
//! `refine` that position is already close to the surface, and snapping it would drag the
//! part of the source a cropped target lacks onto the target's edge.

use rayon::prelude::*;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::closest::SurfacePoint;
use crate::geometry::math::{Point3, Vector3};
use crate::geometry::mesh::{TriMesh, face_normal_at};
use crate::geometry::walk::SurfaceWalk;
use crate::transfer::Report;
use crate::transfer::refine::{MatchFilter, Verdict, Verdicts, judge_matches, skin_normals};
use crate::transfer::report::{Histogram, Summary};

/// Area ratio under which a stuck triangle counts as collapsed.
pub const COLLAPSE_RATIO: f32 = 1e-4;

/// The stuck skin and the target index reused by later stages.
pub struct Stuck {
    /// STK(TPS(r)) per skin vertex, on the target surface.
    pub positions: Vec<Point3>,
    pub target_bvh: MeshBvh,
    /// The warped skin's vertex normals the matches were judged by (empty without a
    /// filter); `relax` judges its matches by the same ones.
    pub judged_by: Vec<Vector3>,
    /// The closest target point of each warped vertex (trusted or not). `relax` takes
    /// them (leaving this empty) to bound its first search.
    pub hits: Vec<SurfacePoint>,
}

/// Sticks the warped skin onto the target. With `filter` (option `stick_trusted_only`), a
/// vertex whose match is not trusted stays where the warp put it.
#[must_use]
pub fn stick(
    source_mesh: &TriMesh,
    warped: &[Point3],
    target_mesh: &TriMesh,
    target_bvh: MeshBvh,
    filter: Option<&MatchFilter<'_>>,
    report: &mut Report,
) -> Stuck {
    let normals = filter.map_or_else(Vec::new, |_| skin_normals(source_mesh, warped));
    let (positions, hits, verdicts) =
        project(&normals, warped, target_mesh, &target_bvh, filter, Search::Fresh);
    let kept = Verdicts::count(&verdicts);
    report.stick.kept_too_far = kept.too_far;
    report.stick.kept_normal = kept.normal_mismatch;
    report.stick.kept_border = kept.on_border;
    let (folds, collapsed) = count_folds(source_mesh.triangles(), warped, &positions);
    let d64: Vec<f64> = hits.iter().map(|h| f64::from(h.distance)).collect();
    let summary = Summary::of(&d64);
    report.stick.n_source_vertices = warped.len();
    report.stick.projection_distance = summary;
    report.stick.projection_histogram = Histogram::of(&d64, summary.max, 20);
    report.stick.folds = folds;
    report.stick.collapsed = collapsed;
    Stuck { positions, target_bvh, judged_by: normals, hits }
}

/// The warning for source triangles left folded over on the target (§5.3): after `relax`
/// when it ran (it unfolds most of what the stick folds), else after the stick.
#[must_use]
pub fn fold_warning(report: &Report) -> Option<String> {
    let (folds, after) = if report.relax.iterations > 0 {
        (report.relax.folds_after, "sticking and relaxing")
    } else {
        (report.stick.folds, "sticking")
    };
    (folds > 0).then(|| {
        format!(
            "{folds} source triangles fold over after {after} to the target (§5.3); \
             more landmarks near them usually help"
        )
    })
}

/// The warning for skin vertices the stick found no target surface near: the target
/// covers less of the head than the source, the reverse of
/// [`crate::transfer::correspondence`]'s vertices beyond the source. `None` when every
/// vertex found some (every complete ICT target: the refused ones there face away or land
/// on an opening's border), and without `stick_trusted_only`, which alone judges them.
#[must_use]
pub fn uncovered_warning(report: &Report, match_max_distance: f32) -> Option<String> {
    let (far, total) = (report.stick.kept_too_far, report.stick.n_source_vertices);
    (far > 0).then(|| {
        format!(
            "{far} of the source skin's {total} vertices ({:.1} %) found no target surface \
             within {:.0} % of the target's diagonal (match_max_distance): the target covers \
             less than the source there (a cropped scan, a face mask, holes); they stay where \
             the warp puts them, off the target (report: stick.kept_too_far)",
            100.0 * far as f64 / total.max(1) as f64,
            100.0 * match_max_distance,
        )
    })
}

/// How [`project`] finds each point's match on the target.
#[derive(Clone, Copy)]
pub enum Search<'a> {
    /// The global nearest point, by a BVH search from scratch.
    Fresh,
    /// The global nearest point, by a BVH search bounded by earlier matches of the same
    /// points (one per point): cheaper when the points moved little since.
    Near(&'a [SurfacePoint]),
    /// A local nearest point, walked over the target from earlier matches of the same
    /// points (see [`crate::geometry::walk`]): a few triangle tests per point when the
    /// points moved little, but it never jumps to another sheet. A walk that does not
    /// settle falls back to the bounded search.
    Walk(&'a SurfaceWalk, &'a [SurfacePoint]),
}

/// Every point moved to its match on the target (found as `search` says), except, with
/// `filter`, the points whose match is not trusted, which stay; the angle test of the
/// filter uses `normals` (one per point; unused without a filter). Returns the moved
/// points, the matches and (with `filter`) the verdicts.
pub fn project(
    normals: &[Vector3],
    points: &[Point3],
    target_mesh: &TriMesh,
    target_bvh: &MeshBvh,
    filter: Option<&MatchFilter<'_>>,
    search: Search<'_>,
) -> (Vec<Point3>, Vec<SurfacePoint>, Vec<Verdict>) {
    let hits = find_matches(points, target_mesh, target_bvh, search);
    let verdicts = filter.map_or_else(Vec::new, |f| judge_matches(normals, &hits, f));
    let positions = hits
        .iter()
        .enumerate()
        .map(|(i, h)| match verdicts.get(i) {
            Some(Verdict::Trusted) | None => h.point,
            Some(_) => points[i],
        })
        .collect();
    (positions, hits, verdicts)
}

/// Each point's match on the target, found as `search` says (no trust test).
pub fn find_matches(
    points: &[Point3],
    target_mesh: &TriMesh,
    target_bvh: &MeshBvh,
    search: Search<'_>,
) -> Vec<SurfacePoint> {
    match search {
        Search::Fresh => target_bvh.closest_points(target_mesh, points),
        Search::Near(previous) => {
            let feet: Vec<Point3> = previous.iter().map(|h| h.point).collect();
            target_bvh.closest_points_near(target_mesh, points, &feet)
        }
        Search::Walk(walk, previous) => points
            .par_iter()
            .zip(previous)
            .map(|(&q, start)| match walk.walk(target_mesh, q, start) {
                (hit, true) => hit,
                (hit, false) => target_bvh.closest_near(target_mesh, q, hit.point),
            })
            .collect(),
    }
}

/// Counts triangles whose orientation flips, and those that collapse, between two
/// embeddings of the same topology.
#[must_use]
pub fn count_folds(triangles: &[[u32; 3]], before: &[Point3], after: &[Point3]) -> (usize, usize) {
    triangles
        .par_iter()
        .map(|t| {
            let n0 = face_normal_at(before, t);
            let n1 = face_normal_at(after, t);
            let area0 = n0.norm();
            let area1 = n1.norm();
            if area0 == 0.0 {
                (0, 0)
            } else if area1 <= COLLAPSE_RATIO * area0 {
                (0, 1)
            } else if n0.dot(&n1) < 0.0 {
                (1, 0)
            } else {
                (0, 0)
            }
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
}

#[cfg(test)]
mod fold_warning_tests {
    use super::*;

    #[test]
    fn the_warning_counts_the_folds_the_correspondence_is_left_with() {
        let mut report = Report::default();
        report.stick.folds = 5;
        assert!(fold_warning(&report).is_some_and(|w| w.starts_with("5 source triangles")));
        report.relax.iterations = 40;
        report.relax.folds_before = 5;
        assert_eq!(fold_warning(&report), None, "relax unfolded them all");
        report.relax.folds_after = 2;
        assert!(fold_warning(&report).is_some_and(|w| w.starts_with("2 source triangles")));
    }

    #[test]
    fn the_uncovered_warning_counts_the_skin_the_target_does_not_reach() {
        let mut report = Report::default();
        report.stick.n_source_vertices = 1000;
        report.stick.kept_normal = 40;
        report.stick.kept_border = 20;
        assert_eq!(uncovered_warning(&report, 0.05), None, "refused for other reasons only");
        report.stick.kept_too_far = 250;
        let warning = uncovered_warning(&report, 0.05).expect("a quarter uncovered");
        assert!(
            warning.starts_with("250 of the source skin's 1000 vertices (25.0 %)"),
            "{warning}"
        );
        assert!(warning.contains("within 5 % of the target's diagonal"), "{warning}");
    }
}
