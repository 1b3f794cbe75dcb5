//! Nearest points found by walking the surface from a previous answer.
//!
//! When a batch of queries moves a little between rounds (an iterative solver such as
//! the `relax` stage), each new nearest point is almost always on the triangle of the
//! previous one or next to it. The walk starts there and descends:
//!
//! ```text
//! h ← nearest point on the start triangle
//! while h lies on an edge or a corner of its triangle (a zero barycentric):
//!     candidates ← the triangles across that edge, or around that corner
//!     h' ← the nearest point on the nearest candidate
//!     stop unless |q − h'|² < (1 − 10⁻⁵) |q − h|²;  h ← h'
//! ```
//!
//! Invariant: the answer is never farther than the start, and is a *local* minimum of
//! the distance over the surface (a point inside its triangle, or on an edge or corner
//! none of whose other triangles is nearer by more than the step threshold), not
//! necessarily the global nearest point a BVH gives: a walk never jumps across a gap to
//! another sheet (the other lip), and where one sheet creases toward the query each face
//! of the crease holds a minimum of its own, a hair apart. Callers that need the global
//! answer interleave BVH searches. The distance falls at every step, so a walk ends; one
//! longer than [`MAX_STEPS`] stops where it is and says so, for the caller to search
//! instead.

use crate::geometry::closest::{SurfacePoint, closest_point_on_triangle};
use crate::geometry::math::Point3;
use crate::geometry::mesh::{TriMesh, vertex_rows};

/// Steps after which a walk gives up: the start was far from the answer.
pub const MAX_STEPS: usize = 32;

/// A step is taken only when it brings the squared distance below this fraction of the
/// current one: rounding makes coplanar neighbours look a hair nearer, and a walk chasing
/// those would wander a flat region to [`MAX_STEPS`].
const IMPROVEMENT: f32 = 1.0 - 1e-5;

/// The triangles around every vertex of one mesh, in compressed sparse row form, to walk
/// that mesh's surface.
#[derive(Debug, Clone)]
pub struct SurfaceWalk {
    /// `n_vertices + 1` entries into `triangles`.
    offsets: Vec<u32>,
    /// Triangle indices around each vertex, ascending.
    triangles: Vec<u32>,
}

impl SurfaceWalk {
    /// Indexes the triangles around each vertex of `mesh`.
    #[must_use]
    pub fn new(mesh: &TriMesh) -> Self {
        // Around each surface point: a walk crosses the seams an exporter split the mesh
        // along (see `TriMesh::representative`), since the surface goes on there.
        let welded = mesh.welded_triangles();
        let corners = welded.as_deref().unwrap_or(mesh.triangles());
        let (offsets, triangles) = vertex_rows(mesh.n_vertices(), corners, |t, tri| {
            // A corner repeated within a triangle is listed once.
            (0..3).filter(move |&k| !tri[..k].contains(&tri[k])).map(move |k| (tri[k], t))
        });
        Self { offsets, triangles }
    }

    fn around(&self, v: u32) -> &[u32] {
        let v = v as usize;
        &self.triangles[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }

    /// The triangles other than `t` on the edge `u`–`v`.
    pub(crate) fn across(&self, t: u32, u: u32, v: u32) -> impl Iterator<Item = u32> + '_ {
        let at_v = self.around(v);
        self.around(u).iter().copied().filter(move |&s| s != t && at_v.binary_search(&s).is_ok())
    }

    /// Walks from `start` (a point on triangle `start.triangle` of `mesh`, the mesh this
    /// index was built from) to a local nearest point of `query` (see the module docs).
    /// The flag is false when the walk hit [`MAX_STEPS`] and stopped short.
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// use rigtransfer::geometry::walk::SurfaceWalk;
    /// let mesh = face_grid(8, 8);
    /// let start = MeshBvh::build(&mesh).closest(&mesh, Point3::new(0.1, 0.1, 1.0));
    /// let (hit, done) = SurfaceWalk::new(&mesh).walk(&mesh, Point3::new(0.7, 0.6, 0.5), &start);
    /// assert!(done && (hit.point - Point3::new(0.7, 0.6, 0.0)).norm() < 1e-5);
    /// ```
    #[must_use]
    pub fn walk(
        &self,
        mesh: &TriMesh,
        query: Point3,
        start: &SurfacePoint,
    ) -> (SurfacePoint, bool) {
        let nearest_on = |t: u32| {
            let [a, b, c] = mesh.triangle_points(t as usize);
            let (point, bary) = closest_point_on_triangle(query, a, b, c);
            (t, point, bary, (query - point).norm_squared())
        };
        let (mut t, mut point, mut bary, mut d2) = nearest_on(start.triangle);
        for _ in 0..MAX_STEPS {
            let corners =
                mesh.triangles()[t as usize].map(|v| mesh.representative(v as usize) as u32);
            let zeros = bary.iter().filter(|&&w| w <= 0.0).count();
            let nearest_of = |candidates: &mut dyn Iterator<Item = u32>| {
                candidates.map(nearest_on).min_by(|x, y| x.3.total_cmp(&y.3))
            };
            let best = match zeros {
                // Inside the triangle: a stationary point of the distance.
                0 => None,
                // On the edge opposite the zero corner: the triangles across it.
                1 => {
                    let k = bary.iter().position(|&w| w <= 0.0).unwrap_or(0);
                    nearest_of(&mut self.across(t, corners[(k + 1) % 3], corners[(k + 2) % 3]))
                }
                // At the corner with the non-zero weight: the triangles around it.
                _ => {
                    let k = bary.iter().position(|&w| w > 0.0).unwrap_or(0);
                    nearest_of(&mut self.around(corners[k]).iter().copied().filter(|&s| s != t))
                }
            };
            match best {
                Some(next) if next.3 < d2 * IMPROVEMENT => (t, point, bary, d2) = next,
                _ => {
                    let hit = SurfacePoint { triangle: t, bary, point, distance: d2.sqrt() };
                    return (hit, true);
                }
            }
        }
        (SurfacePoint { triangle: t, bary, point, distance: d2.sqrt() }, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::bvh::MeshBvh;
    use crate::geometry::test_util::{Lcg, face_grid};

    /// A wavy sheet: z = 0.1 sin(6x) cos(5y) over the unit square.
    fn wavy() -> TriMesh {
        let flat = face_grid(30, 30);
        let wave = flat.positions().iter().map(|p| Point3::new(p.x, p.y, wave(p.x, p.y))).collect();
        flat.with_positions(wave).expect("finite")
    }

    fn wave(x: f32, y: f32) -> f32 {
        0.1 * (6.0 * x).sin() * (5.0 * y).cos()
    }

    #[test]
    fn a_walk_crosses_a_seam_the_mesh_was_split_along() {
        let (_, split, _) = crate::geometry::mesh::tests::grid_split_down_the_middle();
        let bvh = MeshBvh::build(&split);
        let start = bvh.closest(&split, Point3::new(0.2, 0.5, 0.1));
        let query = Point3::new(0.8, 0.4, 0.1);
        let (hit, done) = SurfaceWalk::new(&split).walk(&split, query, &start);
        assert!(done && (hit.point - Point3::new(0.8, 0.4, 0.0)).norm() < 1e-5, "{hit:?}");
    }

    #[test]
    fn small_moves_walk_to_the_global_nearest_point() {
        // Queries within 0.02 of the sheet, well inside its smallest radius of curvature
        // (about 0.28): the walk ends at the nearest point, or at the minimum of the
        // other face of a crease a hair farther (see the module docs).
        let mesh = wavy();
        let bvh = MeshBvh::build(&mesh);
        let walk = SurfaceWalk::new(&mesh);
        let mut rng = Lcg::new(7);
        let near_the_sheet = |rng: &mut Lcg| {
            let (x, y) = (rng.range(0.1, 0.9), rng.range(0.1, 0.9));
            Point3::new(x, y, wave(x, y) + rng.range(-0.02, 0.02))
        };
        for _ in 0..500 {
            let q = near_the_sheet(&mut rng);
            let start = bvh.closest(&mesh, q);
            let (dx, dy) = (rng.range(-0.03, 0.03), rng.range(-0.03, 0.03));
            let (x, y) = (q.x + dx, q.y + dy);
            let moved = Point3::new(x, y, wave(x, y) + rng.range(-0.02, 0.02));
            let (hit, done) = walk.walk(&mesh, moved, &start);
            let truth = bvh.closest(&mesh, moved);
            assert!(done);
            assert!(
                hit.distance >= truth.distance - 1e-6
                    && hit.distance < truth.distance.mul_add(1.01, 1e-6),
                "walked to {} where the nearest is {}",
                hit.distance,
                truth.distance
            );
            assert!(((hit.point - moved).norm() - hit.distance).abs() < 1e-5);
        }
    }

    #[test]
    fn a_walk_never_ends_farther_than_it_starts() {
        let mesh = wavy();
        let bvh = MeshBvh::build(&mesh);
        let walk = SurfaceWalk::new(&mesh);
        let mut rng = Lcg::new(11);
        for _ in 0..200 {
            let far = Point3::new(rng.range(0.0, 1.0), rng.range(0.0, 1.0), 0.3);
            let start =
                bvh.closest(&mesh, Point3::new(rng.range(0.0, 1.0), rng.range(0.0, 1.0), 0.3));
            let from_start = (far - start.point).norm();
            let (hit, _) = walk.walk(&mesh, far, &start);
            assert!(hit.distance <= from_start + 1e-5, "{} > {from_start}", hit.distance);
        }
    }

    #[test]
    fn a_walk_stays_on_its_sheet() {
        // Two parallel sheets 0.1 apart: a query just above the upper one, started on the
        // lower one, walks the lower sheet and does not jump the gap.
        let lower = face_grid(4, 4);
        let upper: Vec<Point3> =
            lower.positions().iter().map(|p| Point3::new(p.x, p.y, 0.1)).collect();
        let mut positions = lower.positions().to_vec();
        positions.extend(upper);
        let n = lower.n_vertices() as u32;
        let mut triangles = lower.triangles().to_vec();
        triangles.extend(lower.triangles().iter().map(|t| t.map(|v| v + n)));
        let mesh = TriMesh::new(positions, triangles).expect("valid");
        let walk = SurfaceWalk::new(&mesh);
        let start = MeshBvh::build(&mesh).closest(&mesh, Point3::new(0.5, 0.5, -1.0));
        let (hit, done) = walk.walk(&mesh, Point3::new(0.6, 0.5, 0.09), &start);
        assert!(done);
        assert!(hit.point.z.abs() < 1e-6, "stayed on the lower sheet: {:?}", hit.point);
    }
}
