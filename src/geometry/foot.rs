//! The foot of a point along a surface's interpolated vertex normals (Phong projection).
//!
//! A layer under the skin made by offsetting it (a muscle sheet: each skin vertex moved
//! a depth d inward along its normal) is defined by the normal field, not by nearest
//! points: on a curved patch the nearest point of an offset vertex lies on a face beside
//! its vertex, offset along that face's normal rather than the vertex's. The foot of `p`
//! is the surface point q = Σ αₖ xₖ of a triangle with
//!
//! ```text
//! p = q + τ n(α),   n(α) = Σ αₖ nₖ   (αₖ ≥ 0, Σ αₖ = 1; nₖ the unit vertex normals)
//! ```
//!
//! so an offset vertex x − d n(x) has its own vertex as foot, with τ = −d. On one
//! triangle the condition is that p lies in the plane of the offset triangle
//! yₖ = xₖ + τ nₖ, det[y₁ − y₀, y₂ − y₀, p − y₀] = 0, a cubic in τ solved by Newton's
//! method from the last τ; α are then p's barycentrics in that triangle. When one is
//! negative the foot lies beyond that edge, and the search walks across it, starting
//! from a nearest point (where the offsets of a tight ridge cross, a point has a foot
//! on each side; the walk finds the one beside its start).
//!
//! Invariant: a returned foot has α inside its triangle (to 10⁻⁴, or 1 % where the walk
//! circles a corner) and p − q parallel to n(α) up to that; `None` where the walk leaves
//! the surface or finds no root.

use crate::geometry::closest::SurfacePoint;
use crate::geometry::math::{Point3, Point3d, Vector3, Vector3d};
use crate::geometry::mesh::TriMesh;
use crate::geometry::walk::SurfaceWalk;

/// Triangles a search crosses before it gives up: the start was far from the foot.
const MAX_STEPS: usize = 16;

/// Barycentrics this far below 0 still count as inside: positions in f32 metres round a
/// foot at a vertex (an offset vertex's) to a few 10⁻⁶ of a 2 mm edge.
const INSIDE: f64 = -1e-4;

/// Where a walk cycles or runs out of steps around a foot on an edge or a corner, the
/// best triangle seen is taken if its lowest barycentric is above this (a 1 % slip).
const SLIP: f64 = -1e-2;

/// Newton steps on one triangle's cubic.
const NEWTON_STEPS: usize = 20;

/// The foot of `query` along `normals` (one unit normal per vertex of `mesh`), searched
/// from `start`, a point of `mesh` near it (see the module docs).
#[must_use]
pub fn normal_foot(
    mesh: &TriMesh,
    walk: &SurfaceWalk,
    normals: &[Vector3],
    query: Point3,
    start: &SurfacePoint,
) -> Option<SurfacePoint> {
    let p = query.cast::<f64>();
    let mut triangle = start.triangle;
    let face = mesh.face_normal(triangle as usize).cast::<f64>();
    // Newton starts at the distance, on the side the face puts p: where the start is on
    // an edge that p is level with, (p − q)·n is 0 and far from the root.
    let offset = p - start.point.cast::<f64>();
    let mut tau = offset.norm().copysign(offset.dot(&face));
    let mut visited = [u32::MAX; MAX_STEPS];
    let mut best: Option<(f64, SurfacePoint)> = None;
    for step in 0..MAX_STEPS {
        if visited[..step].contains(&triangle) {
            break;
        }
        visited[step] = triangle;
        let corners = mesh.triangles()[triangle as usize];
        let x = corners.map(|v| mesh.positions()[v as usize].cast::<f64>());
        let n = corners.map(|v| normals[v as usize].cast::<f64>());
        let Some((alpha, root)) = foot_on_triangle(p, &x, &n, tau) else { break };
        tau = root;
        let (k, lowest) = lowest_of(alpha);
        if lowest >= INSIDE {
            return Some(surface_point(triangle, alpha, &x, p));
        }
        if best.as_ref().is_none_or(|(b, _)| lowest > *b) {
            best = Some((lowest, surface_point(triangle, alpha, &x, p)));
        }
        let reps = corners.map(|v| mesh.representative(v as usize) as u32);
        match walk.across(triangle, reps[(k + 1) % 3], reps[(k + 2) % 3]).next() {
            Some(next) => triangle = next,
            None => break,
        }
    }
    best.filter(|(lowest, _)| *lowest >= SLIP).map(|(_, foot)| foot)
}

/// The index and value of the lowest of three barycentrics.
fn lowest_of(alpha: [f64; 3]) -> (usize, f64) {
    (0..3).fold((0, alpha[0]), |(k, a), j| if alpha[j] < a { (j, alpha[j]) } else { (k, a) })
}

/// p's barycentrics in the offset triangle xₖ + τ nₖ whose plane holds it, and that τ, by
/// Newton's method from `tau`; `None` for a degenerate triangle or no convergence.
fn foot_on_triangle(
    p: Point3d,
    x: &[Point3d; 3],
    n: &[Vector3d; 3],
    tau: f64,
) -> Option<([f64; 3], f64)> {
    let (e1, e2, r) = (x[1] - x[0], x[2] - x[0], p - x[0]);
    let (de1, de2, dr) = (n[1] - n[0], n[2] - n[0], -n[0]);
    let size = e1.norm().max(e2.norm());
    if size <= 0.0 {
        return None;
    }
    let mut tau = tau;
    let mut converged = false;
    for _ in 0..NEWTON_STEPS {
        let (a, b, c) = (e1 + de1 * tau, e2 + de2 * tau, r + dr * tau);
        let cross = a.cross(&b);
        let f = cross.dot(&c);
        let df = (de1.cross(&b) + a.cross(&de2)).dot(&c) + cross.dot(&dr);
        if df == 0.0 || !df.is_finite() {
            return None;
        }
        let step = f / df;
        tau -= step;
        if step.abs() <= 1e-9 * size {
            converged = true;
            break;
        }
    }
    if !converged || !tau.is_finite() {
        return None;
    }
    let (a, b, c) = (e1 + de1 * tau, e2 + de2 * tau, r + dr * tau);
    let (d00, d01, d11) = (a.dot(&a), a.dot(&b), b.dot(&b));
    let (d20, d21) = (c.dot(&a), c.dot(&b));
    let det = d00.mul_add(d11, -(d01 * d01));
    if det <= f64::EPSILON * d00 * d11 {
        return None;
    }
    let v = d11.mul_add(d20, -(d01 * d21)) / det;
    let w = d00.mul_add(d21, -(d01 * d20)) / det;
    Some(([1.0 - v - w, v, w], tau))
}

/// The surface point with barycentrics `alpha` (clamped into the triangle) and its
/// distance to `p`.
fn surface_point(triangle: u32, alpha: [f64; 3], x: &[Point3d; 3], p: Point3d) -> SurfacePoint {
    let clamped = alpha.map(|a| a.max(0.0));
    let sum: f64 = clamped.iter().sum();
    let bary = clamped.map(|a| a / sum);
    let point =
        Point3d::from(x[0].coords * bary[0] + x[1].coords * bary[1] + x[2].coords * bary[2]);
    SurfacePoint {
        triangle,
        bary: bary.map(|a| a as f32),
        point: point.cast::<f32>(),
        distance: (p - point).norm() as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::bvh::MeshBvh;
    use crate::geometry::test_util::{face_grid, icosphere};

    /// Every vertex of a coarse sphere moved inward along its normal has its own vertex as
    /// foot, while its nearest point lies on a face beside it.
    #[test]
    fn an_offset_vertex_has_its_own_vertex_as_foot() {
        let mesh = icosphere(2);
        let normals = mesh.vertex_normals();
        let (bvh, walk) = (MeshBvh::build(&mesh), SurfaceWalk::new(&mesh));
        let mut nearest_elsewhere = 0;
        for (v, (x, n)) in mesh.positions().iter().zip(&normals).enumerate() {
            let inner = x - n * 0.3;
            let start = bvh.closest(&mesh, inner);
            nearest_elsewhere += usize::from((start.point - x).norm() > 1e-3);
            let foot = normal_foot(&mesh, &walk, &normals, inner, &start).expect("a foot");
            assert!((foot.point - x).norm() < 1e-5, "vertex {v}: {foot:?}");
            assert!((foot.distance - 0.3).abs() < 1e-5);
        }
        assert_eq!(nearest_elsewhere, mesh.n_vertices(), "the nearest points are the vertices");
    }

    /// On a flat sheet the foot is the nearest point, on either side.
    #[test]
    fn on_a_plane_the_foot_is_the_nearest_point() {
        let mesh = face_grid(6, 6);
        let normals = mesh.vertex_normals();
        let (bvh, walk) = (MeshBvh::build(&mesh), SurfaceWalk::new(&mesh));
        for query in [Point3::new(0.31, 0.72, 0.2), Point3::new(0.55, 0.13, -0.4)] {
            let start = bvh.closest(&mesh, Point3::new(0.9, 0.9, 0.0));
            let foot = normal_foot(&mesh, &walk, &normals, query, &start).expect("a foot");
            assert!((foot.point - Point3::new(query.x, query.y, 0.0)).norm() < 1e-5, "{foot:?}");
            assert!((foot.distance - query.z.abs()).abs() < 1e-5);
        }
    }

    #[test]
    fn a_point_beyond_the_border_has_no_foot() {
        let mesh = face_grid(4, 4);
        let normals = mesh.vertex_normals();
        let (bvh, walk) = (MeshBvh::build(&mesh), SurfaceWalk::new(&mesh));
        let outside = Point3::new(1.5, 0.5, 0.3);
        let start = bvh.closest(&mesh, outside);
        assert!(normal_foot(&mesh, &walk, &normals, outside, &start).is_none());
    }
}
