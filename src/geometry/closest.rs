//! The exact closest point on a triangle, and [`SurfacePoint`], the result of a mesh
//! nearest-point query.
//!
//! Algorithm: Ericson, *Real-Time Collision Detection* (2005), §5.1.5 "Closest point on
//! triangle to point". The plane of the triangle is split into seven Voronoi regions
//! (three vertex regions, three edge regions, the face); the region containing `p` is
//! found with six dot products, and the closest point is the corner, the projection onto
//! the edge, or the projection onto the face:
//!
//! - vertex A if `ab·ap ≤ 0` and `ac·ap ≤ 0` (likewise B, C);
//! - edge AB if `v_c = d1·d4 − d3·d2 ≤ 0`, `d1 ≥ 0`, `d3 ≤ 0`, at `t = d1 / (d1 − d3)`
//!   (likewise AC and BC);
//! - otherwise the face, with barycentrics proportional to `(v_a, v_b, v_c)`.
//!
//! Conventions: barycentrics `[u, v, w]` weight the corners `a, b, c`; they are all in
//! `[0, 1]` and sum to 1 (within rounding), and the returned point is always exactly
//! `u·a + v·b + w·c` as computed in `f32`.
//!
//! Robustness: a triangle whose area is negligible relative to its longest edge (see
//! [`DEGENERATE_TRIANGLE_REL`]) is treated as the union of its three edges, each a
//! clamped segment projection that also handles coincident endpoints, so collinear and
//! coincident corners still give a point on the triangle and finite barycentrics. For the
//! non-degenerate case every division has a denominator checked to be positive, so no
//! input yields a NaN unless `p` itself is not finite.

use crate::geometry::math::{DEGENERATE_TRIANGLE_REL, Point3};

/// A point on a mesh surface: which triangle, where inside it, and how far the query was.
///
/// # Invariants
/// `bary` is in `[0, 1]³` and sums to 1 within 1e-6; `point` is the bary-weighted sum of
/// the triangle's corners; `distance = |query − point|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Index of the triangle in the mesh.
    pub triangle: u32,
    /// Barycentric weights of the triangle's corners (in its index order).
    pub bary: [f32; 3],
    /// The point on the surface.
    pub point: Point3,
    /// Distance from the query to `point`.
    pub distance: f32,
}

/// Whether a triangle is degenerate for the nearest-point query:
/// `|ab × ac| ≤ DEGENERATE_TRIANGLE_REL · max_edge²` (this includes coincident corners).
#[inline]
#[must_use]
pub fn is_degenerate_triangle(a: &Point3, b: &Point3, c: &Point3) -> bool {
    let ab = b - a;
    let ac = c - a;
    let bc = c - b;
    let max_e2 = ab.norm_squared().max(ac.norm_squared()).max(bc.norm_squared());
    let twice_area = ab.cross(&ac).norm();
    // NaN counts as degenerate.
    twice_area.is_nan() || twice_area <= DEGENERATE_TRIANGLE_REL * max_e2
}

/// `num / den` clamped to `[0, 1]`, or 0 when the denominator is not positive.
#[inline(always)]
fn unit_ratio(num: f32, den: f32) -> f32 {
    if den > 0.0 { (num / den).clamp(0.0, 1.0) } else { 0.0 }
}

/// `u·a + v·b + w·c`.
#[inline(always)]
fn combine(a: &Point3, b: &Point3, c: &Point3, bary: [f32; 3]) -> Point3 {
    Point3::from(a.coords * bary[0] + b.coords * bary[1] + c.coords * bary[2])
}

/// Closest point on the segment `a b` to `p`: `(t, squared distance)` with the point at
/// `a + t (b − a)`, `t ∈ [0, 1]`; `t = 0` for a zero-length segment.
#[inline]
pub fn closest_on_segment(p: &Point3, a: &Point3, b: &Point3) -> (f32, f32) {
    let ab = b - a;
    let t = unit_ratio((p - a).dot(&ab), ab.norm_squared());
    let q = Point3::from(a.coords * (1.0 - t) + b.coords * t);
    (t, (p - q).norm_squared())
}

/// Closest point on a degenerate triangle, treated as its three edges.
fn closest_on_degenerate(p: &Point3, a: &Point3, b: &Point3, c: &Point3) -> (Point3, [f32; 3]) {
    let (t_ab, d_ab) = closest_on_segment(p, a, b);
    let (t_bc, d_bc) = closest_on_segment(p, b, c);
    let (t_ca, d_ca) = closest_on_segment(p, c, a);
    // Ties go to the first edge in the order AB, BC, CA.
    let mut bary = [1.0 - t_ab, t_ab, 0.0];
    let mut best = d_ab;
    if d_bc < best {
        bary = [0.0, 1.0 - t_bc, t_bc];
        best = d_bc;
    }
    if d_ca < best {
        bary = [t_ca, 0.0, 1.0 - t_ca];
    }
    (combine(a, b, c, bary), bary)
}

/// The exact closest point on triangle `a b c` to `p`, with its barycentrics.
///
/// See the module documentation for the algorithm (Ericson §5.1.5) and the handling of
/// degenerate triangles. A non-finite `p` gives a non-finite point; nothing panics.
///
/// ```
/// use rigtransfer::geometry::closest::closest_point_on_triangle;
/// use rigtransfer::geometry::math::Point3;
/// let (a, b, c) = (Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0));
/// let (q, bary) = closest_point_on_triangle(Point3::new(0.25, 0.25, 3.0), a, b, c);
/// assert!((q - Point3::new(0.25, 0.25, 0.0)).norm() < 1e-6);
/// assert!((bary[0] - 0.5).abs() < 1e-6 && (bary[1] - 0.25).abs() < 1e-6);
/// ```
#[inline]
#[must_use]
pub fn closest_point_on_triangle(p: Point3, a: Point3, b: Point3, c: Point3) -> (Point3, [f32; 3]) {
    if is_degenerate_triangle(&a, &b, &c) {
        closest_on_degenerate(&p, &a, &b, &c)
    } else {
        closest_on_proper_triangle(p, a, b, c)
    }
}

/// [`closest_point_on_triangle`] with the degeneracy test already done: `degenerate` must
/// be [`is_degenerate_triangle`]`(a, b, c)` (the BVH caches it per triangle). Gives
/// bit-identical results.
#[inline]
#[must_use]
pub(crate) fn closest_point_on_classified_triangle(
    p: Point3,
    a: Point3,
    b: Point3,
    c: Point3,
    degenerate: bool,
) -> (Point3, [f32; 3]) {
    debug_assert_eq!(degenerate, is_degenerate_triangle(&a, &b, &c));
    if degenerate {
        closest_on_degenerate(&p, &a, &b, &c)
    } else {
        closest_on_proper_triangle(p, a, b, c)
    }
}

/// Ericson's Voronoi-region method for a triangle known not to be degenerate.
#[inline]
#[expect(
    clippy::suboptimal_flops,
    reason = "mul_add is a libm call on the baseline x86-64 target; this is the innermost loop"
)]
fn closest_on_proper_triangle(p: Point3, a: Point3, b: Point3, c: Point3) -> (Point3, [f32; 3]) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    // Vertex region A.
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    // Vertex region B.
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    // Edge region AB.
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = unit_ratio(d1, d1 - d3);
        let bary = [1.0 - v, v, 0.0];
        return (combine(&a, &b, &c, bary), bary);
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    // Vertex region C.
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    // Edge region AC.
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = unit_ratio(d2, d2 - d6);
        let bary = [1.0 - w, 0.0, w];
        return (combine(&a, &b, &c, bary), bary);
    }
    // Edge region BC.
    let va = d3 * d6 - d5 * d4;
    let e4 = d4 - d3;
    let e5 = d5 - d6;
    if va <= 0.0 && e4 >= 0.0 && e5 >= 0.0 {
        let w = unit_ratio(e4, e4 + e5);
        let bary = [0.0, 1.0 - w, w];
        return (combine(&a, &b, &c, bary), bary);
    }
    // Face region. In exact arithmetic va, vb, vc > 0 here; clamping guards rounding.
    let (va, vb, vc) = (va.max(0.0), vb.max(0.0), vc.max(0.0));
    let sum = va + vb + vc;
    if !(sum > 0.0 && sum.is_finite()) {
        return closest_on_degenerate(&p, &a, &b, &c);
    }
    let bary = [va / sum, vb / sum, vc / sum];
    (combine(&a, &b, &c, bary), bary)
}

/// The closest point to `p` on triangle `triangle` of a mesh, as a [`SurfacePoint`].
#[inline]
#[must_use]
pub fn surface_point_on_triangle(p: Point3, triangle: u32, corners: [Point3; 3]) -> SurfacePoint {
    let [a, b, c] = corners;
    let (point, bary) = closest_point_on_triangle(p, a, b, c);
    SurfacePoint { triangle, bary, point, distance: (p - point).norm() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::Lcg;

    fn p(x: f32, y: f32, z: f32) -> Point3 {
        Point3::new(x, y, z)
    }

    /// Asserts the closest point and barycentrics against hand-computed values.
    fn check(query: Point3, expect_point: Point3, expect_bary: [f32; 3]) {
        let (a, b, c) = (p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(0.0, 1.0, 0.0));
        let (q, bary) = closest_point_on_triangle(query, a, b, c);
        assert!((q - expect_point).norm() < 1e-6, "{query:?}: got {q:?}, want {expect_point:?}");
        for k in 0..3 {
            assert!((bary[k] - expect_bary[k]).abs() < 1e-6, "{query:?}: bary {bary:?}");
        }
    }

    #[test]
    fn right_triangle_all_seven_voronoi_regions() {
        // Vertex regions.
        check(p(-1.0, -1.0, 0.5), p(0.0, 0.0, 0.0), [1.0, 0.0, 0.0]);
        check(p(2.0, -0.5, 0.0), p(1.0, 0.0, 0.0), [0.0, 1.0, 0.0]);
        check(p(-0.5, 2.0, -1.0), p(0.0, 1.0, 0.0), [0.0, 0.0, 1.0]);
        // Edge regions.
        check(p(0.3, -2.0, 1.0), p(0.3, 0.0, 0.0), [0.7, 0.3, 0.0]);
        check(p(-3.0, 0.6, 0.0), p(0.0, 0.6, 0.0), [0.4, 0.0, 0.6]);
        check(p(1.0, 1.0, 0.0), p(0.5, 0.5, 0.0), [0.0, 0.5, 0.5]);
        // Face region, from either side.
        check(p(0.2, 0.3, 5.0), p(0.2, 0.3, 0.0), [0.5, 0.2, 0.3]);
        check(p(0.2, 0.3, -5.0), p(0.2, 0.3, 0.0), [0.5, 0.2, 0.3]);
    }

    #[test]
    fn degenerate_triangles_give_points_on_the_segment() {
        // Collinear with the middle corner last: a --- c --- b.
        let (a, b, c) = (p(0.0, 0.0, 0.0), p(2.0, 0.0, 0.0), p(1.0, 0.0, 0.0));
        let (q, bary) = closest_point_on_triangle(p(1.5, 1.0, 0.0), a, b, c);
        assert!((q - p(1.5, 0.0, 0.0)).norm() < 1e-6);
        assert!((bary.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(bary.iter().all(|w| (0.0..=1.0).contains(w)));
        // Beyond the ends.
        let (q, _) = closest_point_on_triangle(p(-3.0, 0.0, 0.0), a, b, c);
        assert_eq!(q, a);
        // Two coincident corners.
        let (q, bary) = closest_point_on_triangle(p(0.5, 1.0, 0.0), a, a, b);
        assert!((q - p(0.5, 0.0, 0.0)).norm() < 1e-6);
        assert!((bary.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // All three coincident.
        let (q, bary) = closest_point_on_triangle(p(1.0, 2.0, 3.0), b, b, b);
        assert_eq!(q, b);
        assert_eq!(bary, [1.0, 0.0, 0.0]);
        assert!(is_degenerate_triangle(&a, &b, &c));
        assert!(!is_degenerate_triangle(&a, &b, &p(0.0, 1.0, 0.0)));
    }

    #[test]
    fn non_finite_query_does_not_panic() {
        let (a, b, c) = (p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(0.0, 1.0, 0.0));
        let (q, _) = closest_point_on_triangle(p(f32::NAN, 0.0, 0.0), a, b, c);
        assert!(!q.coords.iter().all(|x| x.is_finite()) || q == a || q == b || q == c);
        let (q, _) = closest_point_on_triangle(p(f32::INFINITY, 0.0, 0.0), a, b, c);
        assert!(q.coords.iter().all(|x| x.is_finite()) || q.x.is_nan());
    }

    /// Brute-force reference: minimise over a fine barycentric grid plus the edges.
    fn sampled_distance(query: &Point3, a: &Point3, b: &Point3, c: &Point3) -> f32 {
        let n = 100;
        let mut best = f32::INFINITY;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (v, w) = (i as f32 / n as f32, j as f32 / n as f32);
                let q = combine(a, b, c, [1.0 - v - w, v, w]);
                best = best.min((query - q).norm());
            }
        }
        best
    }

    #[test]
    fn random_triangles_match_sampling_and_barycentrics_sum_to_one() {
        let mut rng = Lcg::new(7);
        for _ in 0..300 {
            let a = rng.point_in_cube(1.0);
            let b = rng.point_in_cube(1.0);
            let c = rng.point_in_cube(1.0);
            let query = rng.point_in_cube(2.0);
            let (q, bary) = closest_point_on_triangle(query, a, b, c);
            assert!((bary.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{bary:?}");
            assert!(bary.iter().all(|w| (0.0..=1.0).contains(w)));
            assert!((q - combine(&a, &b, &c, bary)).norm() < 1e-6);
            let d = (query - q).norm();
            let sampled = sampled_distance(&query, &a, &b, &c);
            // The sampled minimum can only be larger (coarse grid), never smaller.
            assert!(d <= sampled + 1e-5, "exact {d} vs sampled {sampled}");
            let edge = (b - a).norm().max((c - a).norm()).max((c - b).norm());
            assert!(sampled - d < edge * 0.02 + 1e-5, "exact {d} vs sampled {sampled}");
        }
    }

    #[test]
    fn random_degenerate_triangles_are_valid() {
        let mut rng = Lcg::new(11);
        for i in 0..300 {
            let a = rng.point_in_cube(1.0);
            let b = rng.point_in_cube(1.0);
            // Collinear (c on the line ab, possibly outside the segment) or coincident.
            let c = match i % 3 {
                0 => a + (b - a) * rng.range(-1.0, 2.0),
                1 => a,
                _ => b,
            };
            let query = rng.point_in_cube(2.0);
            let (q, bary) = closest_point_on_triangle(query, a, b, c);
            assert!(bary.iter().all(|w| w.is_finite() && (0.0..=1.0).contains(w)));
            assert!((bary.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            let d = (query - q).norm();
            let best_segment = [(a, b), (b, c), (c, a)]
                .iter()
                .map(|(s, e)| closest_on_segment(&query, s, e).1.sqrt())
                .fold(f32::INFINITY, f32::min);
            assert!((d - best_segment).abs() < 1e-5);
        }
    }
}
