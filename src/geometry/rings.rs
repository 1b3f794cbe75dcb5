//! One-ring shape: umbrella offsets and the similarity that best carries a vertex's rest
//! one-ring onto its deformed one (the local step of as-similar-as-possible deformation).
//!
//! The umbrella offset of vertex `i` is `δ_i = x_i − mean_{j ∈ N(i)} x_j`, the uniform
//! Laplacian coordinate: what smoothing towards a shape has to keep (see
//! [`crate::geometry::smooth::smooth_vector_field_towards`]).
//!
//! The ring similarity (Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling",
//! §3, with a scale per ring as in as-similar-as-possible deformation) minimises
//!
//! ```text
//! E_i(s, R) = ∑_{j ∈ N(i)} |(x_j − x_i) − s R (r_j − r_i)|²
//! ```
//!
//! over rotations `R` and scales `s > 0`, with `r` the rest and `x` the deformed
//! positions: `R` is the polar rotation of `C = ∑ (x_j − x_i)(r_j − r_i)ᵀ` and
//! `s = tr(Rᵀ C) / ∑ |r_j − r_i|²`. `s R δ_i(r)` is then the rest ring's offset carried
//! into the deformed frame without its shear or stretch, and the relative residual
//! `√(E_i / ∑ |s R (r_j − r_i)|²)` measures how far the deformed ring is from a similar
//! copy of the rest ring (0 for any similarity transform of the mesh).

use rayon::prelude::*;

use crate::geometry::laplacian::ring_mean;
use crate::geometry::math::{Matrix3d, Point3, Vector3, Vector3d};
use crate::geometry::mesh::Adjacency;
use crate::geometry::smooth::polar_rotation;

/// Writes the umbrella offset `x_i − mean_j x_j` of every vertex into `out` (zero for a
/// vertex without neighbours); with `weights` (aligned with the adjacency's rows, each
/// summing to 1) the mean is the weighted one, `x_i − ∑_j w_ij x_j`.
///
/// # Panics
/// If `positions`, `out` or `weights` does not match `adjacency`.
pub fn umbrella_offsets(
    adjacency: &Adjacency,
    weights: Option<&[f32]>,
    positions: &[Point3],
    out: &mut [Vector3],
) {
    assert_eq!(positions.len(), adjacency.n_vertices(), "one position per vertex");
    assert_eq!(out.len(), adjacency.n_vertices(), "one offset per vertex");
    if let Some(weights) = weights {
        assert_eq!(weights.len(), adjacency.all_neighbours().len(), "one weight per edge");
    }
    let offsets = adjacency.offsets();
    out.par_iter_mut().enumerate().for_each(|(i, offset)| {
        let ring = adjacency.neighbours(i);
        *offset = if ring.is_empty() {
            Vector3::zeros()
        } else {
            let row = weights.map(|w| &w[offsets[i] as usize..offsets[i + 1] as usize]);
            positions[i].coords - ring_mean(ring, row, |j| positions[j].coords)
        };
    });
}

/// One ring's sums over its edges `dr = r_j − r_i`, `dx = x_j − x_i`: everything its fit
/// and residual need, in one pass.
struct RingSums {
    /// `C = ∑ dx drᵀ`.
    cross: Matrix3d,
    /// `∑ |dr|²`.
    rest_norm: f64,
    /// `∑ |dx|²`.
    deformed_norm: f64,
}

/// [`RingSums`] of vertex `i`'s ring.
fn ring_sums(adjacency: &Adjacency, rest: &[Point3], deformed: &[Point3], i: usize) -> RingSums {
    let mut sums = RingSums { cross: Matrix3d::zeros(), rest_norm: 0.0, deformed_norm: 0.0 };
    let (ri, xi) = (rest[i].cast::<f64>(), deformed[i].cast::<f64>());
    for &j in adjacency.neighbours(i) {
        let dr: Vector3d = rest[j as usize].cast::<f64>() - ri;
        let dx: Vector3d = deformed[j as usize].cast::<f64>() - xi;
        sums.cross += dx * dr.transpose();
        sums.rest_norm += dr.norm_squared();
        sums.deformed_norm += dx.norm_squared();
    }
    sums
}

/// The ring's scale `tr(Rᵀ C) / ∑ |r_j − r_i|²` for rotation `R`, if positive.
fn ring_scale(sums: &RingSums, rotation: &Matrix3d) -> Option<f64> {
    let fitted = (rotation.transpose() * sums.cross).trace();
    let rest_norm = sums.rest_norm;
    (rest_norm > 0.0 && fitted > 0.0 && fitted.is_finite()).then(|| fitted / rest_norm)
}

/// The relative residual `√(E / (s² ∑ |dr|²))` of the fit `s R`, from the sums: with `s`
/// the best scale for `R`, `E = ∑ |dx − s R dr|² = ∑ |dx|² − s² ∑ |dr|²`. The subtraction
/// costs f64 about three of its sixteen digits on a ring within 3 % of similar, far
/// below what the f32 positions resolve.
fn relative_residual(sums: &RingSums, scale: f64) -> f64 {
    (sums.deformed_norm / (scale * scale * sums.rest_norm) - 1.0).max(0.0).sqrt()
}

/// Iterations of the warm-started rotation fit per call ([`refined_rotation`]): each
/// call continues from the last, and a flow moves the rings little per round (the
/// iteration converges linearly, slowest on a boundary ring of two or three
/// neighbours; measured on the ICT targets, renewed every fourth round of `relax`,
/// the same figures as an SVD every round to within 0.6 %).
const WARM_ITERATIONS: usize = 2;

/// Rotation step (radians) below which the warm-started fit stops: far below what the
/// f32 positions it is applied to resolve.
const WARM_TOLERANCE: f64 = 1e-7;

/// `guess` turned towards the polar rotation of `cross` (Müller et al. 2016, Eq. 7: the
/// step `ω = ∑_c r_c × m_c / |∑_c r_c · m_c|` over the columns r_c of R and m_c of the
/// matrix), each step applied by the Cayley map of ω/2, which is a rotation without
/// trigonometry and agrees with exp(ω) to second order.
fn refined_rotation(cross: &Matrix3d, guess: &Matrix3d) -> Matrix3d {
    let mut rotation = *guess;
    for _ in 0..WARM_ITERATIONS {
        let (mut axis, mut along) = (Vector3d::zeros(), 0.0);
        for c in 0..3 {
            axis += rotation.column(c).cross(&cross.column(c));
            along += rotation.column(c).dot(&cross.column(c));
        }
        let step = axis / (along.abs() + f64::EPSILON);
        if !(step.norm() > WARM_TOLERANCE && step.iter().all(|x| x.is_finite())) {
            break;
        }
        let half = step * 0.5;
        let k = half.cross_matrix();
        let cayley = Matrix3d::identity() + (k + k * k) * (2.0 / (1.0 + half.norm_squared()));
        rotation = cayley * rotation;
    }
    rotation
}

/// The best similarity `s R` from vertex `i`'s rest ring to its deformed ring (module
/// docs), and the ring's relative residual; `None` where the rotation is not unique (a
/// ring collapsed to a line or a point, or a vertex without neighbours).
#[must_use]
pub fn ring_similarity(
    adjacency: &Adjacency,
    rest: &[Point3],
    deformed: &[Point3],
    i: usize,
) -> Option<(f64, Matrix3d, f64)> {
    let sums = ring_sums(adjacency, rest, deformed, i);
    let rotation = polar_rotation(&sums.cross)?;
    let scale = ring_scale(&sums, &rotation)?;
    Some((scale, rotation, relative_residual(&sums, scale)))
}

/// Writes `s_i R_i δ_i(rest)` into `out` for every vertex, the rest ring's umbrella
/// offset (`rest_offsets`) carried by the ring's best similarity onto `deformed`;
/// `fallback[i]` where the ring has no unique fit.
///
/// `rotations` holds each ring's rotation between calls: `None` fits it afresh (polar
/// decomposition by SVD), `Some` refines the last one by the iteration of Müller et
/// al. 2016 ("A robust method to extract the rotational part of deformations",
/// `refined_rotation`), a few cross products instead of an SVD, for a flow that calls
/// this every round with rings that move little.
///
/// Returns the mean relative residual of the fits made (as [`mean_ring_distortion`], which
/// it equals when every rotation was fitted afresh), so a caller that fits the rings
/// anyway need not measure them again.
///
/// # Panics
/// If any slice is not one entry per vertex of `adjacency`.
#[must_use = "the mean ring distortion of the fits; `let _ =` where it is not needed"]
pub fn similar_rest_offsets(
    adjacency: &Adjacency,
    rest: &[Point3],
    rest_offsets: &[Vector3],
    deformed: &[Point3],
    fallback: &[Vector3],
    rotations: &mut [Option<Matrix3d>],
    out: &mut [Vector3],
) -> f64 {
    let n = adjacency.n_vertices();
    for len in
        [rest.len(), rest_offsets.len(), deformed.len(), fallback.len(), rotations.len(), out.len()]
    {
        assert_eq!(len, n, "one entry per vertex");
    }
    let fits =
        out.par_iter_mut().zip(rotations.par_iter_mut()).enumerate().map(|(i, (offset, last))| {
            let sums = ring_sums(adjacency, rest, deformed, i);
            let rotation = match last {
                Some(guess) => Some(refined_rotation(&sums.cross, guess)),
                None => polar_rotation(&sums.cross),
            };
            *last = rotation;
            let fit = rotation.and_then(|r| Some((r, ring_scale(&sums, &r)?)));
            *offset = fit
                .map(|(r, scale)| (r * rest_offsets[i].cast::<f64>() * scale).cast::<f32>())
                .filter(|v| v.iter().all(|x| x.is_finite()))
                .unwrap_or(fallback[i]);
            fit.map(|(_, scale)| relative_residual(&sums, scale))
        });
    mean_of(fits)
}

/// The mean of the present `values` (0 for none). They are computed in parallel but
/// summed in index order: a parallel reduction's grouping follows the work stealing, so
/// its last digits would vary between runs (the geometry core's invariant is that they do
/// not).
fn mean_of(values: impl IndexedParallelIterator<Item = Option<f64>>) -> f64 {
    let values: Vec<Option<f64>> = values.collect();
    let (sum, count) =
        values.iter().flatten().fold((0.0, 0_usize), |(sum, count), r| (sum + r, count + 1));
    if count == 0 { 0.0 } else { sum / count as f64 }
}

/// The mean relative ring residual of `deformed` against `rest` over the vertices with a
/// unique fit (module docs): 0 for a similarity transform of the mesh, about the shear
/// or relative stretch where the deformation has one.
#[must_use]
pub fn mean_ring_distortion(adjacency: &Adjacency, rest: &[Point3], deformed: &[Point3]) -> f64 {
    mean_of(
        (0..adjacency.n_vertices())
            .into_par_iter()
            .map(|i| ring_similarity(adjacency, rest, deformed, i).map(|(_, _, r)| r)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::math::Quaternion;
    use crate::geometry::test_util::face_grid;

    fn dome() -> (crate::geometry::mesh::TriMesh, Vec<Point3>) {
        let mesh = face_grid(6, 6);
        let rest: Vec<Point3> = mesh
            .positions()
            .iter()
            .map(|p| Point3::new(p.x, p.y, 0.3 * p.x.mul_add(p.x, p.y * p.y)))
            .collect();
        (mesh, rest)
    }

    #[test]
    fn a_similarity_transform_has_no_distortion_and_carries_the_offsets_exactly() {
        let (mesh, rest) = dome();
        let adjacency = mesh.vertex_adjacency();
        let turn = Quaternion::from_euler_angles(0.4, -0.7, 1.1).to_rotation_matrix();
        let turn32 = turn.into_inner().cast::<f32>();
        let moved: Vec<Point3> =
            rest.iter().map(|p| Point3::from(turn32 * p.coords * 2.5 + Vector3::x())).collect();
        assert!(mean_ring_distortion(adjacency, &rest, &moved) < 1e-5);
        let n = rest.len();
        let mut rest_offsets = vec![Vector3::zeros(); n];
        umbrella_offsets(adjacency, None, &rest, &mut rest_offsets);
        let mut moved_offsets = vec![Vector3::zeros(); n];
        umbrella_offsets(adjacency, None, &moved, &mut moved_offsets);
        let fallback = vec![Vector3::new(9.0, 9.0, 9.0); n];
        let carry = |rotations: &mut [Option<Matrix3d>]| {
            let mut carried = vec![Vector3::zeros(); n];
            let _ = similar_rest_offsets(
                adjacency,
                &rest,
                &rest_offsets,
                &moved,
                &fallback,
                rotations,
                &mut carried,
            );
            carried
        };
        let mut rotations = vec![None; n];
        for (c, m) in carry(&mut rotations).iter().zip(&moved_offsets) {
            assert!((c - m).norm() < 1e-4, "{c:?} vs {m:?}");
        }
        // Warm-started from a turn 0.02 rad off, as a flow's last round leaves it, the
        // iteration comes back to the same turn over the calls (linearly: a boundary
        // ring of two or three neighbours is the slowest).
        let off = Quaternion::from_euler_angles(0.02, 0.0, -0.01).to_rotation_matrix() * turn;
        let mut warm = vec![Some(off.into_inner()); n];
        let mut carried = Vec::new();
        for _ in 0..10 {
            carried = carry(&mut warm);
        }
        for (c, m) in carried.iter().zip(&moved_offsets) {
            assert!((c - m).norm() < 1e-4, "warm: {c:?} vs {m:?}");
        }
        let exact = turn.into_inner();
        let off_by = |fits: &[Option<Matrix3d>]| {
            fits.iter().map(|r| (r.expect("a fit") - exact).norm()).fold(0.0, f64::max)
        };
        assert!(off_by(&rotations) < 1e-5, "SVD fit {} off (f32 positions)", off_by(&rotations));
        assert!(off_by(&warm) < 1e-3, "warm fit {} off", off_by(&warm));
    }

    #[test]
    fn a_shear_is_measured_and_not_carried_into_the_offsets() {
        let (mesh, rest) = dome();
        let adjacency = mesh.vertex_adjacency();
        let sheared: Vec<Point3> =
            rest.iter().map(|p| Point3::new(0.4f32.mul_add(p.y, p.x), p.y, p.z)).collect();
        let distortion = mean_ring_distortion(adjacency, &rest, &sheared);
        assert!(distortion > 0.1, "a 0.4 shear measures {distortion}");
        // The residual from the ring's sums is the residual summed edge by edge.
        for i in [0, 10, 24] {
            let (scale, rotation, relative) =
                ring_similarity(adjacency, &rest, &sheared, i).expect("a fit");
            let edges = adjacency.neighbours(i).iter().map(|&j| {
                let dr = (rest[j as usize] - rest[i]).cast::<f64>();
                let dx = (sheared[j as usize] - sheared[i]).cast::<f64>();
                (
                    (dx - rotation * dr * scale).norm_squared(),
                    (rotation * dr * scale).norm_squared(),
                )
            });
            let (residual, fitted) = edges.fold((0.0, 0.0), |a, e| (a.0 + e.0, a.1 + e.1));
            assert!((relative - (residual / fitted).sqrt()).abs() < 1e-9, "vertex {i}");
        }
        let n = rest.len();
        let mut carried = vec![Vector3::zeros(); n];
        let fallback = vec![Vector3::new(1.0, 2.0, 3.0); n];
        let x = vec![Vector3::x(); n];
        // Fitting afresh measures what `mean_ring_distortion` measures.
        let mut fresh = vec![None; n];
        let fitted = similar_rest_offsets(
            adjacency,
            &rest,
            &x,
            &sheared,
            &fallback,
            &mut fresh,
            &mut carried,
        );
        assert!((fitted - distortion).abs() < 1e-12, "{fitted} vs {distortion}");
        // A ring collapsed to a point has no fit and takes the fallback.
        let collapsed = vec![Point3::origin(); rest.len()];
        let mut rotations = vec![None; n];
        let none_fitted = similar_rest_offsets(
            adjacency,
            &rest,
            &x,
            &collapsed,
            &fallback,
            &mut rotations,
            &mut carried,
        );
        assert!(carried.iter().all(|c| *c == Vector3::new(1.0, 2.0, 3.0)));
        assert_eq!(none_fitted, 0.0);
        assert_eq!(mean_ring_distortion(adjacency, &rest, &collapsed), 0.0);
    }

    /// The mean distortion is summed in index order: the same bits on one thread as on
    /// eight, where a parallel reduction groups the sums as the work was stolen.
    #[test]
    fn the_mean_distortion_does_not_depend_on_the_thread_count() {
        let mesh = crate::geometry::test_util::jittered(&face_grid(60, 60), 0.004, 3);
        let deformed: Vec<Point3> = mesh
            .positions()
            .iter()
            .map(|p| {
                Point3::new((0.3 * p.y).mul_add(p.y, p.x), p.y, 0.1f32.mul_add(p.x.sin(), p.z))
            })
            .collect();
        let on = |threads: usize| {
            let pool =
                rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a pool");
            pool.install(|| {
                mean_ring_distortion(mesh.vertex_adjacency(), mesh.positions(), &deformed)
            })
        };
        let one = on(1);
        assert!(one > 0.0);
        for threads in [2, 3, 8] {
            assert_eq!(on(threads).to_bits(), one.to_bits(), "{threads} threads");
        }
    }
}
