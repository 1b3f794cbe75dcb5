//! Edge weights of a surface Laplacian, one per entry of a mesh's vertex adjacency.
//!
//! The umbrella operator averages a vertex's neighbours with equal weights (the graph
//! Laplacian). On a mesh whose edge lengths vary (the ICT head: about 2 mm edges on the
//! lips and eyelids, 10 mm on the scalp) its fixed points depend on the tessellation: a
//! field linear in position is not one where the ring's centroid is not its vertex, and
//! a flow that smooths a field with it drifts the field towards the coarse side. The
//! weighted operator `x_i ← x_i + λ (∑_j w_ij x_j − x_i)` with `∑_j w_ij = 1` keeps
//! linear fields on a flat mesh when the weights are:
//!
//! - **cotangent** (Pinkall & Polthier 1993; Meyer et al. 2003, Eq. 8): `w_ij ∝
//!   cot α_ij + cot β_ij`, the angles opposite edge ij in its two triangles: the
//!   discrete Laplace–Beltrami operator, whose harmonic fields minimise the Dirichlet
//!   energy of the surface itself, not of its graph. Obtuse triangles give negative
//!   weights; they are clamped at 0 so each step stays an average (a maximum principle).
//! - **mean value** (Floater 2003, Eq. 5.1): `w_ij ∝ (tan(θ_ij/2) + tan(θ'_ij/2)) /
//!   |x_j − x_i|`, the angles at vertex i on either side of edge ij: positive on every
//!   mesh and as exact for linear fields on flat rings.
//!
//! A row whose weights sum to zero (isolated vertex, only degenerate triangles) falls
//! back to equal weights. Copies of one surface point (seams, see
//! [`crate::geometry::mesh`]) share their representative's row, as the adjacency does.

use crate::geometry::math::{Point3, Vector3};
use crate::geometry::mesh::TriMesh;

/// Which weights a surface Laplacian gives a vertex's neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaplacianWeights {
    /// Equal weights: the umbrella operator over the mesh's graph.
    Uniform,
    /// Cotangent weights, clamped at 0 (the discrete Laplace–Beltrami operator).
    Cotangent,
    /// Floater's mean-value weights (always positive).
    MeanValue,
}

/// The normalised weights `w_ij` (each row sums to 1) aligned with
/// `mesh.vertex_adjacency().all_neighbours()`; `None` for [`LaplacianWeights::Uniform`],
/// which the smoothing code runs without weights.
#[must_use]
pub fn laplacian_weights(mesh: &TriMesh, kind: LaplacianWeights) -> Option<Vec<f32>> {
    if kind == LaplacianWeights::Uniform {
        return None;
    }
    let adjacency = mesh.vertex_adjacency();
    let offsets = adjacency.offsets();
    let neighbours = adjacency.all_neighbours();
    let positions = mesh.positions();
    let mut weights = vec![0.0f64; neighbours.len()];
    let welded = mesh.welded_triangles();
    let triangles = welded.as_deref().unwrap_or_else(|| mesh.triangles());
    let mut add = |v: u32, u: u32, w: f64| {
        let (start, end) = (offsets[v as usize] as usize, offsets[v as usize + 1] as usize);
        if let Ok(k) = neighbours[start..end].binary_search(&u) {
            weights[start + k] += w;
        }
    };
    for tri in triangles {
        let corners = tri.map(|v| positions[v as usize]);
        for k in 0..3 {
            let (i, j, l) = (tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]);
            let (pi, pj, pl) = (corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]);
            match kind {
                LaplacianWeights::Cotangent => {
                    // The angle at i is opposite edge jl.
                    if let Some(cot) = cotangent(&pi, &pj, &pl) {
                        add(j, l, 0.5 * cot);
                        add(l, j, 0.5 * cot);
                    }
                }
                LaplacianWeights::MeanValue => {
                    if let Some(half_tan) = half_angle_tangent(&pi, &pj, &pl) {
                        let (dj, dl) = (f64::from((pj - pi).norm()), f64::from((pl - pi).norm()));
                        if dj > 0.0 {
                            add(i, j, half_tan / dj);
                        }
                        if dl > 0.0 {
                            add(i, l, half_tan / dl);
                        }
                    }
                }
                LaplacianWeights::Uniform => {}
            }
        }
    }
    let mut normalised = vec![0.0f32; neighbours.len()];
    for v in 0..adjacency.n_vertices() {
        let r = mesh.representative(v);
        let (start, end) = (offsets[v] as usize, offsets[v + 1] as usize);
        let (rs, re) = (offsets[r] as usize, offsets[r + 1] as usize);
        let row = &weights[rs..re];
        let sum: f64 = row.iter().map(|w| w.max(0.0)).sum();
        for (out, w) in normalised[start..end].iter_mut().zip(row) {
            *out = if sum > 0.0 { (w.max(0.0) / sum) as f32 } else { 1.0 / row.len() as f32 };
        }
    }
    Some(normalised)
}

/// The mean of `value` over one vertex's ring `neighbours`: equal weights for `None`,
/// else the row's `weights` (aligned with `neighbours`, summing to 1). The ring must not
/// be empty.
#[inline]
pub fn ring_mean(
    neighbours: &[u32],
    weights: Option<&[f32]>,
    value: impl Fn(usize) -> Vector3,
) -> Vector3 {
    match weights {
        None => {
            neighbours.iter().fold(Vector3::zeros(), |acc, &j| acc + value(j as usize))
                / neighbours.len() as f32
        }
        Some(weights) => neighbours
            .iter()
            .zip(weights)
            .fold(Vector3::zeros(), |acc, (&j, &w)| acc + value(j as usize) * w),
    }
}

/// `cot` of the angle at `a` in triangle (a, b, c); `None` when degenerate.
fn cotangent(a: &Point3, b: &Point3, c: &Point3) -> Option<f64> {
    let (u, v): (Vector3, Vector3) = (b - a, c - a);
    let cross = f64::from(u.cross(&v).norm());
    let dot = f64::from(u.dot(&v));
    (cross > 0.0 && cross.is_finite()).then(|| dot / cross)
}

/// `tan(θ/2)` of the angle θ at `a` in triangle (a, b, c), `sin θ / (1 + cos θ)`; `None`
/// when degenerate.
fn half_angle_tangent(a: &Point3, b: &Point3, c: &Point3) -> Option<f64> {
    let (u, v): (Vector3, Vector3) = (b - a, c - a);
    let (nu, nv) = (f64::from(u.norm()), f64::from(v.norm()));
    if nu <= 0.0 || nv <= 0.0 {
        return None;
    }
    let cos = f64::from(u.dot(&v)) / (nu * nv);
    let sin = f64::from(u.cross(&v).norm()) / (nu * nv);
    let t = sin / (1.0 + cos);
    t.is_finite().then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::face_grid;

    /// On a flat grid whose spacing grows along x and y, both weightings reproduce each
    /// interior vertex from its ring (a linear field is a fixed point); equal weights do not.
    #[test]
    fn weighted_rings_reproduce_linear_fields_on_an_uneven_flat_mesh() {
        let grid = face_grid(4, 4);
        let uneven: Vec<Point3> =
            grid.positions().iter().map(|p| Point3::new(p.x * p.x, p.y.powf(1.5), 0.0)).collect();
        let grid = grid.with_positions(uneven).expect("same topology");
        let adjacency = grid.vertex_adjacency();
        let interior = 12; // (2, 2) of the 5 × 5 grid
        let (s, e) =
            (adjacency.offsets()[interior] as usize, adjacency.offsets()[interior + 1] as usize);
        let ring = &adjacency.all_neighbours()[s..e];
        let at = |j: u32| grid.positions()[j as usize].coords;
        let centre = at(interior as u32);
        for kind in [LaplacianWeights::Cotangent, LaplacianWeights::MeanValue] {
            let weights = laplacian_weights(&grid, kind).expect("weighted");
            let mean: Vector3 = ring.iter().zip(&weights[s..e]).map(|(&j, &w)| at(j) * w).sum();
            assert!((mean - centre).norm() < 1e-5, "{kind:?}: {mean:?} vs {centre:?}");
        }
        let uniform: Vector3 = ring.iter().map(|&j| at(j)).sum::<Vector3>() / ring.len() as f32;
        assert!((uniform - centre).norm() > 1e-2);
        assert!(laplacian_weights(&grid, LaplacianWeights::Uniform).is_none());
    }
}
