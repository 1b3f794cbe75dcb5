//! Stage 4 (beyond the paper): `relax`, the stuck skin evened out over the target.
//!
//! STK (Eq. 4) moves every warped vertex straight to its closest target point. Where the
//! warp sits off the surface the feet of those projections bunch up on ridges and spread
//! out in hollows (the ear's folds, the nasolabial crease, the crown when the warp is a
//! little small), so the stuck skin slides sideways by an amount that changes from one
//! vertex to the next; every target vertex located on it inherits that slide. Relaxing
//! takes the stick's correction c = stuck − warped and, `relax_iterations` times,
//!
//! ```text
//! c ← umbrella(c), relax_smoothing_steps steps of λ = 1/2 over the source mesh
//! s_i = nearest target point to w_i + c_i          (trusted matches only, judged as in stk)
//! c_i = s_i − w_i
//! ```
//!
//! a projected gradient flow of the correction's Dirichlet energy ∑_edges |c_i − c_j|²
//! constrained to the target surface: the skin keeps the shape the refined warp gave it
//! and lies on the target with the least variation of its correction, so neighbouring
//! vertices slide together instead of each taking its own foot point. Untrusted vertices
//! (a cropped scan's missing part) move with their smoothed correction and stay off the
//! surface, as in `stk`.
//!
//! The nearest point is the global one (a BVH search bounded by the last foot point; in
//! the first round, by the stick's) in the first round, every `GLOBAL_ROUND_EVERY` (8)
//! rounds and in the last; the rounds between walk the target
//! from the last foot point to a local nearest point ([`crate::geometry::walk`]), a few
//! triangle tests per vertex instead of a tree search, since each round moves the points
//! by about 10⁻⁵ of the target's size. The walk never jumps to another sheet, which
//! suits a flow that should slide along the surface; the global rounds let a vertex
//! change sheets where the smoothed correction carries it nearer to another one.
//! Measured on the ICT targets: the same accuracy as a global search every round (corr
//! within 1 %), relax about half the time.
//!
//! The report gives how far the skin moved along the target (`shift`) and the folds of
//! the stuck skin before and after.

use crate::geometry::closest::SurfacePoint;
use crate::geometry::math::{Point3, Vector3};
use crate::geometry::mesh::TriMesh;
use crate::geometry::smooth::smooth_vector_field;
use crate::geometry::walk::SurfaceWalk;
use crate::transfer::refine::{MatchFilter, skin_normals};
use crate::transfer::report::{RelaxReport, Summary};
use crate::transfer::stick::{Search, Stuck, count_folds, project};
use crate::transfer::{Options, Report};

/// Umbrella step of the correction smoothing.
const RELAX_LAMBDA: f32 = 0.5;

/// Every this many rounds, and in the last, the matches are the global nearest points
/// (a BVH search); the rounds between walk the target from the last matches.
const GLOBAL_ROUND_EVERY: usize = 8;

/// Whether round `round` of `iterations` searches globally: the first (its points have
/// moved most from the stick's), every [`GLOBAL_ROUND_EVERY`]th, and the last.
fn is_global_round(round: usize, iterations: usize) -> bool {
    round == 0 || round + 1 == iterations || (round + 1).is_multiple_of(GLOBAL_ROUND_EVERY)
}

/// Relaxes `stuck` in place (see the module docs); `filter` as for the stick.
pub fn relax(
    source_mesh: &TriMesh,
    warped: &[Point3],
    stuck: &mut Stuck,
    target_mesh: &TriMesh,
    filter: Option<&MatchFilter<'_>>,
    options: &Options,
    report: &mut Report,
) {
    let iterations = options.relax_iterations;
    if iterations == 0 {
        return;
    }
    let folds_before = count_folds(source_mesh.triangles(), warped, &stuck.positions).0;
    let adjacency = source_mesh.vertex_adjacency();
    let start = stuck.positions.clone();
    let mut correction: Vec<Vector3> =
        stuck.positions.iter().zip(warped).map(|(s, w)| s - w).collect();
    let mut moved = vec![Point3::origin(); warped.len()];
    let walk = SurfaceWalk::new(target_mesh);
    if filter.is_some() && stuck.judged_by.len() != warped.len() {
        // A stick made without the filter: judge by the warped skin all the same.
        stuck.judged_by = skin_normals(source_mesh, warped);
    }
    // The last matches on the target: each round's points move little, so the search
    // starts from them; the first round's from the stick's (a search bounded by them is
    // still the global one).
    let mut feet: Option<Vec<SurfacePoint>> =
        (stuck.hits.len() == warped.len()).then(|| std::mem::take(&mut stuck.hits));
    for round in 0..iterations {
        smooth_vector_field(
            &adjacency,
            &mut correction,
            options.relax_smoothing_steps,
            RELAX_LAMBDA,
        );
        for ((m, w), c) in moved.iter_mut().zip(warped).zip(&correction) {
            *m = w + c;
        }
        let search = match &feet {
            None => Search::Fresh,
            Some(f) if is_global_round(round, iterations) => Search::Near(f),
            Some(f) => Search::Walk(&walk, f),
        };
        // Matches are judged by the warped skin's normals, as in `stk` (the same ones),
        // not by the moving skin's: the warp says which way each part of the face looks,
        // and it does not drift with the smoothed correction (measured neutral on the ten
        // ICT targets, corr within ±0.3 %).
        let (positions, hits, _) =
            project(&stuck.judged_by, &moved, target_mesh, &stuck.target_bvh, filter, search);
        stuck.positions = positions;
        feet = Some(hits);
        for ((c, s), w) in correction.iter_mut().zip(&stuck.positions).zip(warped) {
            *c = s - w;
        }
    }
    let shift: Vec<f64> =
        stuck.positions.iter().zip(&start).map(|(a, b)| f64::from((a - b).norm())).collect();
    report.relax = RelaxReport {
        iterations,
        smoothing_steps: options.relax_smoothing_steps,
        shift: Summary::of(&shift),
        folds_before,
        folds_after: count_folds(source_mesh.triangles(), warped, &stuck.positions).0,
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::bvh::MeshBvh;
    use crate::geometry::test_util::face_grid;
    use crate::transfer::stick::stick;

    /// A flat sheet held above a target folded into a sharp ridge along x = 1/2 (a tent,
    /// z = −|x − 1/2|): every warped vertex near the ridge has the ridge line as its
    /// closest point, so the stick piles them onto it.
    fn sheet_over_a_ridge() -> (TriMesh, Vec<Point3>, TriMesh) {
        let source = face_grid(24, 8);
        let warped: Vec<Point3> =
            source.positions().iter().map(|p| Point3::new(p.x, p.y, 0.05)).collect();
        let flat = face_grid(24, 8);
        let ridge: Vec<Point3> =
            flat.positions().iter().map(|p| Point3::new(p.x, p.y, -(p.x - 0.5).abs())).collect();
        let target = flat.with_positions(ridge).expect("finite");
        (source, warped, target)
    }

    fn on_the_ridge(positions: &[Point3]) -> usize {
        positions.iter().filter(|p| (p.x - 0.5).abs() < 1e-4).count()
    }

    /// [`sheet_over_a_ridge`] stuck onto the ridge, with the stick's report.
    fn stuck_over_a_ridge() -> (TriMesh, Vec<Point3>, TriMesh, Stuck, Report) {
        let (source, warped, target) = sheet_over_a_ridge();
        let mut report = Report::default();
        let stuck = stick(&source, &warped, &target, MeshBvh::build(&target), None, &mut report);
        (source, warped, target, stuck, report)
    }

    #[test]
    fn relaxing_spreads_the_vertices_a_stick_piles_onto_a_ridge() {
        let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
        let piled = on_the_ridge(&stuck.positions);
        let options = Options::default();
        relax(&source, &warped, &mut stuck, &target, None, &options, &mut report);
        let left = on_the_ridge(&stuck.positions);
        // The 9 vertices on x = 1/2 belong there; the stick adds its neighbours' columns.
        assert!(piled >= 27, "the stick piles columns onto the ridge: {piled}");
        assert!(left < piled / 2, "relaxed: {left} of {piled} left on the ridge");
        // Still on the target surface.
        let bvh = MeshBvh::build(&target);
        let off =
            stuck.positions.iter().map(|p| bvh.closest(&target, *p).distance).fold(0.0, f32::max);
        assert!(off < 1e-5, "relaxed skin is {off} off the target");
        assert_eq!(report.relax.iterations, options.relax_iterations);
        assert!(report.relax.shift.mean > 0.0);
    }

    #[test]
    fn zero_iterations_leave_the_stick_as_it_was() {
        let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
        let before = stuck.positions.clone();
        let options = Options { relax_iterations: 0, ..Options::default() };
        relax(&source, &warped, &mut stuck, &target, None, &options, &mut report);
        assert_eq!(stuck.positions, before);
        assert_eq!(report.relax, RelaxReport::default());
    }
}
