//! Stage `mend_tears` (beyond the paper; option `mend_tears`): matches that tear away from
//! their neighbours' are moved back among them.
//!
//! The correspondence locates each target vertex on the stuck skin by itself. Where two
//! sheets of the skin lie a fraction of a millimetre apart (the lips where the mouth
//! closes, the lids), noise or a coarse tessellation can put a single target vertex on the
//! other sheet, and it then takes that sheet's weights and deltas: a vertex of the upper
//! lip that opens with the jaw. Its target neighbours sit on the right sheet, so on the
//! skin (in source edges, not in space: the sheets are as near in space as the error) its
//! match is far from theirs while theirs are near one another. The correspondence tears
//! there.
//!
//! The test, per target vertex v with match on the skin near source vertex c(v) (the
//! match's nearest corner), `H = tear_hops` source edges:
//! - v is a *candidate* if fewer than half of its target neighbours u have c(u) within H
//!   edges of c(v);
//! - a candidate is *torn* if one neighbour's H-edge ball holds the c(u) of at least 80 %
//!   of the neighbours: they agree among themselves. A target vertex on a seam that joins
//!   two source sheets (a voxel remesh's fused lips) has neighbours on both, none holds
//!   80 %, and its own match is as good as another;
//! - a torn vertex is located again: its closest point among the skin triangles around
//!   the agreeing neighbours' matches (their corners and those corners' neighbours).
//!
//! A target coarser than the skin has neighbours several source edges apart, so fewer of
//! its vertices pass the first test and fewer are moved: the stage errs on the side of the
//! plain closest point. Measured on the ICT targets (shape error, off → on, H = 5):
//! dev_sparse 0.1415 → 0.1365 (20 vertices mended), unseen_noisy 0.0533 → 0.0504 (4),
//! caricature12 0.0856 → 0.0845 (2), voxel_thin4 0.1533 → 0.1532 (3); every other
//! development and unseen target had none, and no correspondence, inner or eye figure
//! moved. At H = 3 the figures were 0.1377 / 0.0502 / 0.0845; with 67 % for agreement,
//! 0.1338 / 0.0495 / 0.0836 but voxel_shell3 0.0918 → 0.0934. Without the agreement test
//! (candidates moved to their nearest neighbours' triangles), remeshed 0.0409 → 0.0542:
//! its fused-lip seam vertices were moved onto the lower lip.

use rayon::prelude::*;

use crate::geometry::closest::{SurfacePoint, surface_point_on_triangle};
use crate::geometry::interp::nearest_corner;
use crate::geometry::mesh::{Adjacency, TriMesh, vertex_rows};
use crate::transfer::report::TearReport;

/// A candidate is a target vertex with fewer than this fraction of its neighbours' matches
/// near its own.
const CANDIDATE_NEAR: f32 = 0.5;
/// A candidate is torn when one neighbour's ball holds at least this fraction of the
/// neighbours' matches.
const AGREEING: f32 = 0.8;

/// Moves every torn match among its neighbours' (module docs). `hits` are on
/// `skin` (the lookup surface), one per vertex of `target`.
pub fn mend_tears(
    hits: &mut [SurfacePoint],
    skin: &TriMesh,
    target: &TriMesh,
    hops: usize,
) -> TearReport {
    let triangles = skin.triangles();
    let corner: Vec<u32> =
        hits.iter().map(|h| triangles[h.triangle as usize][nearest_corner(h.bary)]).collect();
    let rings = target.vertex_adjacency();
    let balls = || Ball::new(skin.vertex_adjacency(), hops);
    let candidates: Vec<usize> = (0..hits.len())
        .into_par_iter()
        .map_init(balls, |ball, v| is_candidate(ball, rings.neighbours(v), &corner, v).then_some(v))
        .flatten()
        .collect();
    let torn: Vec<(usize, Vec<u32>)> = candidates
        .par_iter()
        .map_init(balls, |ball, &v| {
            agreeing_neighbours(ball, rings.neighbours(v), &corner).map(|agree| (v, agree))
        })
        .flatten()
        .collect();
    let mut report = TearReport { candidates: candidates.len(), torn: torn.len(), mended: 0 };
    if torn.is_empty() {
        return report;
    }
    let incident = Incidence::of(skin);
    let found: Vec<Option<SurfacePoint>> = torn
        .par_iter()
        .map(|(v, agree)| {
            closest_among(
                skin,
                &incident,
                agree.iter().map(|&u| corner[u as usize]),
                target.positions()[*v],
            )
        })
        .collect();
    for ((v, _), hit) in torn.iter().zip(found) {
        if let Some(hit) = hit {
            hits[*v] = hit;
            report.mended += 1;
        }
    }
    report
}

/// Whether fewer than [`CANDIDATE_NEAR`] of `ring`'s matches lie within the ball around
/// `v`'s.
fn is_candidate(ball: &mut Ball<'_>, ring: &[u32], corner: &[u32], v: usize) -> bool {
    if ring.len() < 2 {
        return false;
    }
    let skin = ball.adjacency;
    // Most vertices' neighbours match on or next to their own corner: no search needed.
    let adjacent =
        |c: u32| c == corner[v] || skin.neighbours(corner[v] as usize).binary_search(&c).is_ok();
    let needed = CANDIDATE_NEAR * ring.len() as f32;
    if ring.iter().filter(|&&u| adjacent(corner[u as usize])).count() as f32 >= needed {
        return false;
    }
    ball.grow(corner[v]);
    (ring.iter().filter(|&&u| ball.contains(corner[u as usize])).count() as f32) < needed
}

/// The largest set of `ring`'s vertices whose matches one neighbour's ball holds, if it
/// is at least [`AGREEING`] of the ring.
fn agreeing_neighbours(ball: &mut Ball<'_>, ring: &[u32], corner: &[u32]) -> Option<Vec<u32>> {
    let mut best: Vec<u32> = Vec::new();
    for &u in ring {
        ball.grow(corner[u as usize]);
        let inside = ring.iter().filter(|&&w| ball.contains(corner[w as usize])).count();
        if inside > best.len() {
            best = ring.iter().copied().filter(|&w| ball.contains(corner[w as usize])).collect();
        }
    }
    (best.len() as f32 >= AGREEING * ring.len() as f32).then_some(best)
}

/// The closest point to `x` on the skin triangles around the given source vertices and
/// their neighbours.
fn closest_among(
    skin: &TriMesh,
    incident: &Incidence,
    corners: impl Iterator<Item = u32>,
    x: crate::geometry::math::Point3,
) -> Option<SurfacePoint> {
    let adjacency = skin.vertex_adjacency();
    let mut best: Option<SurfacePoint> = None;
    for c in corners {
        for &s in std::iter::once(&c).chain(adjacency.neighbours(c as usize)) {
            for &t in incident.of_vertex(s as usize) {
                let hit = surface_point_on_triangle(x, t, skin.triangle_points(t as usize));
                if best.is_none_or(|b| hit.distance < b.distance) {
                    best = Some(hit);
                }
            }
        }
    }
    best
}

/// The source vertices within `hops` edges of one vertex, by breadth-first search, with a
/// per-vertex stamp so that a thread reuses one buffer for every search.
struct Ball<'a> {
    adjacency: &'a Adjacency,
    hops: usize,
    stamp: Vec<u32>,
    epoch: u32,
    queue: Vec<u32>,
}

impl<'a> Ball<'a> {
    fn new(adjacency: &'a Adjacency, hops: usize) -> Self {
        Self {
            adjacency,
            hops,
            stamp: vec![0; adjacency.n_vertices()],
            epoch: 0,
            queue: Vec::new(),
        }
    }

    /// Makes the ball the vertices within `hops` edges of `centre`.
    fn grow(&mut self, centre: u32) {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            // After 2³² searches the stamps could collide with the new epoch.
            self.stamp.fill(0);
            self.epoch = 1;
        }
        let epoch = self.epoch;
        self.queue.clear();
        self.queue.push(centre);
        self.stamp[centre as usize] = epoch;
        let mut start = 0;
        for _ in 0..self.hops {
            let end = self.queue.len();
            for k in start..end {
                let s = self.queue[k] as usize;
                for &j in self.adjacency.neighbours(s) {
                    if self.stamp[j as usize] != epoch {
                        self.stamp[j as usize] = epoch;
                        self.queue.push(j);
                    }
                }
            }
            start = end;
        }
    }

    fn contains(&self, v: u32) -> bool {
        self.stamp[v as usize] == self.epoch
    }
}

/// The triangles around each vertex, in compressed rows.
struct Incidence {
    offsets: Vec<u32>,
    triangles: Vec<u32>,
}

impl Incidence {
    fn of(mesh: &TriMesh) -> Self {
        let (offsets, triangles) =
            vertex_rows(mesh.n_vertices(), mesh.triangles(), |t, tri| tri.map(|c| (c, t)));
        Self { offsets, triangles }
    }

    fn of_vertex(&self, v: usize) -> &[u32] {
        &self.triangles[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::bvh::MeshBvh;
    use crate::geometry::math::Point3;
    use crate::geometry::test_util::{face_grid, facing_sheets};

    /// Two sheets a millimetre apart with no edge between them, like closed lips, and the
    /// target: the lower sheet's grid.
    fn lips() -> (TriMesh, TriMesh) {
        (facing_sheets(8, 0.001), face_grid(8, 8))
    }

    /// Each target vertex matched on the upper sheet where `upper(v)`, else the lower.
    fn matches(
        skin: &TriMesh,
        target: &TriMesh,
        upper: impl Fn(usize) -> bool,
    ) -> Vec<SurfacePoint> {
        let bvh = MeshBvh::build(skin);
        let side = |v: usize| if upper(v) { 0.011 } else { -0.01 };
        let queries: Vec<Point3> = target
            .positions()
            .iter()
            .enumerate()
            .map(|(v, p)| Point3::new(p.x, p.y, side(v)))
            .collect();
        bvh.closest_points(skin, &queries)
    }

    fn on_upper(skin: &TriMesh, target: &TriMesh, hit: &SurfacePoint) -> bool {
        hit.triangle as usize >= skin.n_triangles() - target.n_triangles()
    }

    #[test]
    fn a_vertex_matched_on_the_other_sheet_is_put_back_among_its_neighbours() {
        let (skin, target) = lips();
        let wrong = 4 * 9 + 4; // an interior vertex of the 9 × 9 grid
        let mut hits = matches(&skin, &target, |v| v == wrong);
        let report = mend_tears(&mut hits, &skin, &target, 5);
        assert_eq!((report.torn, report.mended), (1, 1), "{report:?}");
        assert!(!on_upper(&skin, &target, &hits[wrong]));
        let x = target.positions()[wrong];
        assert!((hits[wrong].point - x).norm() < 1e-6, "on the lower sheet at the vertex");
        assert!(hits.iter().all(|h| !on_upper(&skin, &target, h)));
    }

    #[test]
    fn a_vertex_whose_neighbours_lie_on_both_sheets_keeps_its_match() {
        // Rows 0–3 on the lower sheet, rows 4–8 on the upper, and one vertex of row 3 on
        // the upper: it has two neighbours there and four below (a fused lip seam).
        let (skin, target) = lips();
        let seam = 3 * 9 + 4;
        let upper = |v: usize| v / 9 >= 4 || v == seam;
        let mut hits = matches(&skin, &target, upper);
        let before = hits.clone();
        let report = mend_tears(&mut hits, &skin, &target, 5);
        assert!(report.candidates >= 1, "{report:?}");
        assert_eq!(report.torn, 0, "{report:?}");
        assert_eq!(hits, before);
    }

    #[test]
    fn matches_that_agree_are_left_alone() {
        let (skin, target) = lips();
        let mut hits = matches(&skin, &target, |_| false);
        let before = hits.clone();
        let report = mend_tears(&mut hits, &skin, &target, 5);
        assert_eq!(report, TearReport::default());
        assert_eq!(hits, before);
    }
}
