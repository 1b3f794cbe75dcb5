//! Laplacian smoothing of per-vertex vector fields, and the rotation part of a linear map.
//!
//! Smoothing filter (the "umbrella" operator; Taubin 1995, "A signal processing approach
//! to fair surface design", SIGGRAPH, §3–4): one step maps every free vertex `i` with at
//! least one neighbour to
//!
//! ```text
//! x_i ← x_i + λ (mean_{j ∈ N(i)} x_j − x_i)
//! ```
//!
//! using the previous iterate for every neighbour (Jacobi order, double-buffered, so the
//! result does not depend on vertex order or thread count). `0 < λ ≤ 1` damps
//! high-frequency noise; `λ = 1` replaces each value by its neighbours' mean. Taubin's
//! λ|μ filter alternates a shrinking step `λ > 0` with an inflating step `μ < −λ`
//! (typically `λ = 0.5, μ = −0.53`) to smooth without shrinking the field's low
//! frequencies. Pinned vertices and isolated vertices keep their value. The `_weighted`
//! and `_towards` forms take neighbour weights `w_ij` (each row summing to 1, see
//! [`crate::geometry::laplacian`]) and use `∑_j w_ij x_j` for the mean.
//!
//! Polar rotation (Higham 1986, "Computing the polar decomposition"): for `M = U Σ Vᵀ`,
//! the rotation nearest to `M` in the Frobenius norm is `R = U D Vᵀ` with
//! `D = diag(1, 1, det(U Vᵀ))`, which flips the axis of the smallest singular value when
//! `M` contains a reflection, so `det R = +1`.

use rayon::prelude::*;

use crate::geometry::laplacian::ring_mean;
use crate::geometry::math::{Matrix3d, RANK_REL, Vector3};
use crate::geometry::mesh::Adjacency;

/// Why a field could not be smoothed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmoothError {
    #[error("the field has {found} vectors but the adjacency has {expected} vertices")]
    FieldLength { expected: usize, found: usize },
    #[error("the pinned mask has {found} entries but the adjacency has {expected} vertices")]
    PinnedLength { expected: usize, found: usize },
    #[error("there are {found} neighbour weights but the adjacency has {expected} entries")]
    WeightsLength { expected: usize, found: usize },
    #[error("vertex {vertex_idx} has a non-finite field value")]
    NonFinite { vertex_idx: usize },
    #[error("the smoothing factor must be finite, got {value}")]
    InvalidFactor { value: f32 },
}

/// Applies `iterations` umbrella-operator steps with factor `lambda` to `field` (see the
/// module docs for the exact filter), with no pinned vertices.
///
/// For a field sized by a validated owner (one vector per vertex of the mesh the
/// adjacency came from); [`smooth_vector_field_pinned`] checks and reports instead. A
/// non-finite `lambda` or field value leaves `field` unchanged.
///
/// # Panics
/// If `field.len() != adjacency.n_vertices()` (a broken caller invariant).
///
/// ```
/// use rigtransfer::geometry::math::Vector3;
/// use rigtransfer::geometry::smooth::smooth_vector_field;
/// use rigtransfer::geometry::test_util::face_grid;
/// let mesh = face_grid(2, 2);
/// let adjacency = mesh.vertex_adjacency();
/// // A spike at the centre vertex (index 4) spreads to its neighbours.
/// let mut field = vec![Vector3::zeros(); mesh.n_vertices()];
/// field[4] = Vector3::new(0.0, 0.0, 1.0);
/// smooth_vector_field(&adjacency, &mut field, 1, 0.5);
/// assert!((field[4].z - 0.5).abs() < 1e-6);
/// assert!(field[1].z > 0.0);
/// ```
pub fn smooth_vector_field(
    adjacency: &Adjacency,
    field: &mut [Vector3],
    iterations: usize,
    lambda: f32,
) {
    smooth_vector_field_weighted(adjacency, None, field, iterations, lambda);
}

/// [`smooth_vector_field`] with the neighbours averaged by `weights` (one per entry of
/// `adjacency.all_neighbours()`, each row summing to 1, see
/// [`crate::geometry::laplacian`]); `None` is the umbrella operator's equal weights.
///
/// # Panics
/// If `field` or `weights` does not match the adjacency (a broken caller invariant).
pub fn smooth_vector_field_weighted(
    adjacency: &Adjacency,
    weights: Option<&[f32]>,
    field: &mut [Vector3],
    iterations: usize,
    lambda: f32,
) {
    let steps = Steps { factors: &[lambda], pinned: None, offsets: None, weights };
    run_sized(adjacency, field, iterations, &steps, "smooth_vector_field");
}

/// [`smooth_vector_field`] with optional pinned vertices (`pinned[i] == true` keeps
/// vertex `i` fixed) and every input checked.
///
/// # Errors
/// [`SmoothError::FieldLength`] / [`SmoothError::PinnedLength`] if the lengths do not
/// match the adjacency, [`SmoothError::NonFinite`] for a non-finite input value and
/// [`SmoothError::InvalidFactor`] for a non-finite `lambda`. On error `field` is unchanged.
///
/// ```
/// use rigtransfer::geometry::math::Vector3;
/// use rigtransfer::geometry::smooth::smooth_vector_field_pinned;
/// use rigtransfer::geometry::test_util::face_grid;
/// let mesh = face_grid(2, 2);
/// let adjacency = mesh.vertex_adjacency();
/// let mut field = vec![Vector3::zeros(); mesh.n_vertices()];
/// field[4] = Vector3::new(0.0, 0.0, 1.0);
/// let mut pinned = vec![false; mesh.n_vertices()];
/// pinned[4] = true;
/// smooth_vector_field_pinned(&adjacency, &mut field, 3, 0.5, Some(&pinned)).expect("lengths match");
/// assert_eq!(field[4].z, 1.0);
/// assert!(smooth_vector_field_pinned(&adjacency, &mut field, 1, 0.5, Some(&[true])).is_err());
/// ```
pub fn smooth_vector_field_pinned(
    adjacency: &Adjacency,
    field: &mut [Vector3],
    iterations: usize,
    lambda: f32,
    pinned: Option<&[bool]>,
) -> Result<(), SmoothError> {
    run(
        adjacency,
        field,
        iterations,
        &Steps { factors: &[lambda], pinned, offsets: None, weights: None },
    )
}

/// Umbrella steps towards the field whose umbrella offsets are `offsets`: each step maps
/// every free vertex to `x_i + λ (mean_j x_j + g_i − x_i)`, a Jacobi iteration of the
/// Poisson problem `x_i − mean_j x_j = g_i` (`g = 0`: [`smooth_vector_field`]). The flow
/// keeps a field's prescribed local differences where plain smoothing flattens them.
///
/// # Panics
/// If `field` or `offsets` is not one vector per vertex (a broken caller invariant).
///
/// ```
/// use rigtransfer::geometry::math::Vector3;
/// use rigtransfer::geometry::smooth::smooth_vector_field_towards;
/// use rigtransfer::geometry::test_util::face_grid;
/// let mesh = face_grid(3, 3);
/// let adjacency = mesh.vertex_adjacency();
/// // A field that already has the prescribed offsets is a fixed point.
/// let field: Vec<Vector3> = mesh.positions().iter().map(|p| p.coords * 2.0).collect();
/// let offsets: Vec<Vector3> = (0..field.len())
///     .map(|i| {
///         let ring = adjacency.neighbours(i);
///         let mean = ring.iter().map(|&j| field[j as usize]).sum::<Vector3>() / ring.len() as f32;
///         field[i] - mean
///     })
///     .collect();
/// let mut smoothed = field.clone();
/// smooth_vector_field_towards(&adjacency, None, &mut smoothed, &offsets, 10, 0.5);
/// assert!(smoothed.iter().zip(&field).all(|(a, b)| (a - b).norm() < 1e-5));
/// ```
pub fn smooth_vector_field_towards(
    adjacency: &Adjacency,
    weights: Option<&[f32]>,
    field: &mut [Vector3],
    offsets: &[Vector3],
    iterations: usize,
    lambda: f32,
) {
    let steps = Steps { factors: &[lambda], pinned: None, offsets: Some(offsets), weights };
    run_sized(adjacency, field, iterations, &steps, "smooth_vector_field_towards");
}

/// [`run`] for a field its owner sized: a non-finite value or factor leaves `field`
/// unchanged, and a length that does not match the adjacency is a broken caller
/// invariant (`caller` names the entry point in the panic).
fn run_sized(
    adjacency: &Adjacency,
    field: &mut [Vector3],
    iterations: usize,
    steps: &Steps<'_>,
    caller: &str,
) {
    match run(adjacency, field, iterations, steps) {
        Ok(()) | Err(SmoothError::NonFinite { .. } | SmoothError::InvalidFactor { .. }) => {}
        Err(
            e @ (SmoothError::FieldLength { .. }
            | SmoothError::PinnedLength { .. }
            | SmoothError::WeightsLength { .. }),
        ) => {
            panic!("{caller} called with a mismatched field: {e}")
        }
    }
}

/// Taubin's λ|μ smoothing: each iteration applies one step with `lambda` and one with
/// `mu` (see the module docs), which smooths without the shrinkage of plain Laplacian
/// smoothing.
///
/// # Errors
/// As [`smooth_vector_field_pinned`], also for a non-finite `mu`.
///
/// ```
/// use rigtransfer::geometry::math::Vector3;
/// use rigtransfer::geometry::smooth::taubin_smooth_vector_field;
/// use rigtransfer::geometry::test_util::face_grid;
/// let mesh = face_grid(4, 4);
/// let adjacency = mesh.vertex_adjacency();
/// // A constant field is a fixed point of any Laplacian filter.
/// let mut field = vec![Vector3::new(1.0, 2.0, 3.0); mesh.n_vertices()];
/// taubin_smooth_vector_field(&adjacency, &mut field, 5, 0.5, -0.53, None).expect("ok");
/// assert!(field.iter().all(|v| (v - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-5));
/// ```
pub fn taubin_smooth_vector_field(
    adjacency: &Adjacency,
    field: &mut [Vector3],
    iterations: usize,
    lambda: f32,
    mu: f32,
    pinned: Option<&[bool]>,
) -> Result<(), SmoothError> {
    run(
        adjacency,
        field,
        iterations,
        &Steps { factors: &[lambda, mu], pinned, offsets: None, weights: None },
    )
}

/// What every step of one smoothing call uses.
struct Steps<'a> {
    /// One step per factor, in turn.
    factors: &'a [f32],
    pinned: Option<&'a [bool]>,
    /// The umbrella offsets the steps smooth towards (none: 0).
    offsets: Option<&'a [Vector3]>,
    /// The neighbours' weights, aligned with the adjacency's rows (none: equal).
    weights: Option<&'a [f32]>,
}

/// Validates, then applies `iterations` rounds of the steps in `steps.factors`.
fn run(
    adjacency: &Adjacency,
    field: &mut [Vector3],
    iterations: usize,
    steps: &Steps<'_>,
) -> Result<(), SmoothError> {
    let Steps { factors, pinned, offsets, weights } = *steps;
    let n = adjacency.n_vertices();
    if field.len() != n {
        return Err(SmoothError::FieldLength { expected: n, found: field.len() });
    }
    if let Some(mask) = pinned
        && mask.len() != n
    {
        return Err(SmoothError::PinnedLength { expected: n, found: mask.len() });
    }
    if let Some(offsets) = offsets
        && offsets.len() != n
    {
        return Err(SmoothError::FieldLength { expected: n, found: offsets.len() });
    }
    if let Some(weights) = weights
        && weights.len() != adjacency.all_neighbours().len()
    {
        return Err(SmoothError::WeightsLength {
            expected: adjacency.all_neighbours().len(),
            found: weights.len(),
        });
    }
    if let Some(&value) = factors.iter().find(|f| !f.is_finite()) {
        return Err(SmoothError::InvalidFactor { value });
    }
    if let Some(vertex_idx) = field.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
        return Err(SmoothError::NonFinite { vertex_idx });
    }
    if iterations == 0 {
        return Ok(());
    }
    // Ping-pong between `field` and one scratch buffer kept per thread: a film-resolution
    // skin smooths 50 shapes of millions of vertices, and a fresh buffer per call would
    // fault in gigabytes of new pages. The buffer is taken out of its slot for the call,
    // not borrowed in place: while this thread waits inside a parallel step it may run
    // another smoothing call (another job's, injected into the same pool), which then
    // finds the slot empty and uses a buffer of its own.
    let mut scratch = SCRATCH.with_borrow_mut(std::mem::take);
    scratch.clear();
    scratch.resize(n, Vector3::zeros());
    let mut in_field = true;
    for _ in 0..iterations {
        for &factor in factors {
            if in_field {
                step(adjacency, field, &mut scratch, factor, steps);
            } else {
                step(adjacency, &scratch, field, factor, steps);
            }
            in_field = !in_field;
        }
    }
    if !in_field {
        field.copy_from_slice(&scratch);
    }
    if scratch.capacity() <= SCRATCH_KEEP {
        SCRATCH.with_borrow_mut(|slot| {
            if slot.capacity() < scratch.capacity() {
                *slot = scratch;
            }
        });
    }
    Ok(())
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Vec<Vector3>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Largest scratch buffer (elements) kept between calls; 4 M vertices is 48 MB.
const SCRATCH_KEEP: usize = 4 << 20;

/// Vertices per task of [`step`].
const STEP_BLOCK: usize = 1024;

/// One Jacobi step `next_i = x_i + factor (mean_j x_j + g_i − x_i)`, with `g` the
/// umbrella `offsets` (none: 0).
fn step(
    adjacency: &Adjacency,
    current: &[Vector3],
    next: &mut [Vector3],
    factor: f32,
    &Steps { pinned, offsets, weights, .. }: &Steps<'_>,
) {
    // One task per block of vertices, walking the CSR offsets in step (no per-vertex
    // slicing of the adjacency).
    let spans_at = adjacency.offsets();
    let all = adjacency.all_neighbours();
    next.par_chunks_mut(STEP_BLOCK).enumerate().for_each(|(block, out)| {
        let first = block * STEP_BLOCK;
        let spans = spans_at[first..=first + out.len()].windows(2);
        for (k, (out, span)) in out.iter_mut().zip(spans).enumerate() {
            let i = first + k;
            let x = current[i];
            let neighbours = &all[span[0] as usize..span[1] as usize];
            if neighbours.is_empty() || pinned.is_some_and(|mask| mask[i]) {
                *out = x;
                continue;
            }
            let row = weights.map(|w| &w[span[0] as usize..span[1] as usize]);
            let mean = ring_mean(neighbours, row, |j| current[j]);
            *out = match offsets {
                None => x + (mean - x) * factor,
                Some(offsets) => x + (mean + offsets[i] - x) * factor,
            };
        }
    });
}

/// The rotation nearest to `m` (Frobenius norm): the orthogonal factor of its polar
/// decomposition, corrected to `det = +1` (see the module docs).
///
/// Returns `None` if `m` is not finite or has rank below 2 (middle singular value below
/// [`RANK_REL`] × the largest), where the nearest rotation is not unique.
///
/// ```
/// use rigtransfer::geometry::math::{Matrix3d, Quaternion, Vector3d};
/// use rigtransfer::geometry::smooth::polar_rotation;
/// let rotation = Quaternion::from_euler_angles(0.3, -0.2, 1.0).to_rotation_matrix().into_inner();
/// let stretched = rotation * Matrix3d::from_diagonal(&Vector3d::new(2.0, 0.5, 1.5));
/// let r = polar_rotation(&stretched).expect("full rank");
/// assert!((r - rotation).norm() < 1e-9);
/// assert!(polar_rotation(&Matrix3d::zeros()).is_none());
/// ```
#[must_use]
pub fn polar_rotation(m: &Matrix3d) -> Option<Matrix3d> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // nalgebra's `svd` sorts singular values in decreasing order.
    let s = svd.singular_values;
    if !(s[0] > 0.0 && s[1] > RANK_REL * s[0]) {
        return None;
    }
    let mut d = Matrix3d::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * v_t;
    r.iter().all(|x| x.is_finite()).then_some(r)
}

#[cfg(test)]
#[expect(clippy::suboptimal_flops, reason = "test arithmetic, not a hot path")]
mod tests {
    use super::*;
    use crate::geometry::math::Vector3d;
    use crate::geometry::test_util::{Lcg, face_grid, icosphere};

    /// Smoothing calls running side by side on rayon's pool: a worker waiting inside one
    /// call's parallel step steals another call's task, so the per-thread scratch buffer
    /// must not be held across the step (it was: `already mutably borrowed` panics under
    /// concurrent jobs). Every call must also give the single-threaded answer.
    #[test]
    fn concurrent_calls_share_the_pool_without_sharing_a_buffer() {
        let mesh = face_grid(150, 150);
        let adjacency = mesh.vertex_adjacency();
        let mut rng = Lcg::new(7);
        let start: Vec<Vector3> = (0..mesh.n_vertices())
            .map(|_| Vector3::new(rng.unit(), rng.unit(), rng.unit()))
            .collect();
        let mut expected = start.clone();
        smooth_vector_field(adjacency, &mut expected, 7, 0.5);
        // Jobs injected from outside the pool, as concurrent transfers are: a worker
        // waiting inside one call's step picks up another's whole job.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a pool");
        let same: usize = std::thread::scope(|threads| {
            let callers: Vec<_> = (0..4)
                .map(|_| {
                    threads.spawn(|| {
                        (0..16)
                            .filter(|_| {
                                pool.install(|| {
                                    let mut field = start.clone();
                                    smooth_vector_field(adjacency, &mut field, 7, 0.5);
                                    field == expected
                                })
                            })
                            .count()
                    })
                })
                .collect();
            callers.into_iter().map(|c| c.join().expect("no panic")).sum()
        });
        assert_eq!(same, 64);
    }

    #[test]
    fn hand_computed_path() {
        // A path 0 − 1 − 2 from a degenerate fan (three points on a line; not one point,
        // whose copies would be welded into one vertex): values 0, 3, 0.
        let positions =
            (0..3).map(|i| crate::geometry::math::Point3::new(i as f32, 0.0, 0.0)).collect();
        let mesh = crate::geometry::mesh::TriMesh::new(positions, vec![[0, 1, 1], [1, 2, 2]])
            .expect("accepted");
        let adjacency = mesh.vertex_adjacency();
        let mut field = vec![Vector3::zeros(), Vector3::new(3.0, 0.0, 0.0), Vector3::zeros()];
        smooth_vector_field(adjacency, &mut field, 1, 0.5);
        // x0 ← 0 + 0.5 (3 − 0) = 1.5; x1 ← 3 + 0.5 (0 − 3) = 1.5; x2 as x0.
        assert_eq!(field, vec![Vector3::new(1.5, 0.0, 0.0); 3]);
        // Pinning the middle keeps it.
        let mut field = vec![Vector3::zeros(), Vector3::new(3.0, 0.0, 0.0), Vector3::zeros()];
        smooth_vector_field_pinned(adjacency, &mut field, 2, 1.0, Some(&[false, true, false]))
            .expect("ok");
        assert_eq!(field[1], Vector3::new(3.0, 0.0, 0.0));
        assert_eq!(field[0], Vector3::new(3.0, 0.0, 0.0));
    }

    #[test]
    fn errors_leave_the_field_unchanged() {
        let grid = face_grid(2, 2);
        let adjacency = grid.vertex_adjacency();
        let mut short = vec![Vector3::zeros(); 3];
        assert_eq!(
            smooth_vector_field_pinned(adjacency, &mut short, 1, 0.5, None),
            Err(SmoothError::FieldLength { expected: 9, found: 3 })
        );
        let mut field = vec![Vector3::x(); 9];
        assert_eq!(
            smooth_vector_field_pinned(adjacency, &mut field, 1, 0.5, Some(&[true])),
            Err(SmoothError::PinnedLength { expected: 9, found: 1 })
        );
        assert!(matches!(
            taubin_smooth_vector_field(adjacency, &mut field, 1, 0.5, f32::NAN, None),
            Err(SmoothError::InvalidFactor { .. })
        ));
        field[5].y = f32::INFINITY;
        assert_eq!(
            smooth_vector_field_pinned(adjacency, &mut field, 1, 0.5, None),
            Err(SmoothError::NonFinite { vertex_idx: 5 })
        );
        assert_eq!(field[0], Vector3::x());
        // The unchecked form leaves a non-finite field alone.
        smooth_vector_field(adjacency, &mut field, 1, 0.5);
        assert_eq!(field[0], Vector3::x());
        let mut field = vec![Vector3::x(); 9];
        smooth_vector_field(adjacency, &mut field, 1, f32::NAN);
        assert_eq!(field, vec![Vector3::x(); 9]);
    }

    #[test]
    fn smoothing_reduces_noise_and_taubin_shrinks_less() {
        let mesh = icosphere(3);
        let adjacency = mesh.vertex_adjacency();
        let mut rng = Lcg::new(6);
        // A slowly varying field plus noise.
        let clean: Vec<Vector3> =
            mesh.positions().iter().map(|p| Vector3::new(1.0, 2.0, 3.0) + p.coords * 0.1).collect();
        let noisy: Vec<Vector3> =
            clean.iter().map(|c| c + rng.point_in_cube(0.05).coords).collect();
        let error = |f: &[Vector3]| {
            f.iter().zip(&clean).map(|(a, b)| (a - b).norm()).sum::<f32>() / f.len() as f32
        };
        let mut laplace = noisy.clone();
        smooth_vector_field(adjacency, &mut laplace, 5, 0.5);
        let mut taubin = noisy.clone();
        taubin_smooth_vector_field(adjacency, &mut taubin, 5, 0.5, -0.53, None).expect("ok");
        assert!(error(&laplace) < 0.5 * error(&noisy), "{} vs {}", error(&laplace), error(&noisy));
        assert!(error(&taubin) < error(&noisy));
        // Shrinkage of a smooth field (the sphere's positions): Taubin keeps it closer.
        let positions: Vec<Vector3> = mesh.positions().iter().map(|p| p.coords).collect();
        let mut laplace = positions.clone();
        smooth_vector_field(adjacency, &mut laplace, 20, 0.5);
        let mut taubin = positions;
        taubin_smooth_vector_field(adjacency, &mut taubin, 20, 0.5, -0.53, None).expect("ok");
        let mean_norm = |f: &[Vector3]| f.iter().map(|v| v.norm()).sum::<f32>() / f.len() as f32;
        assert!(mean_norm(&laplace) < 0.99);
        assert!(
            (1.0 - mean_norm(&taubin)).abs() < (1.0 - mean_norm(&laplace)).abs(),
            "Taubin shrinks less"
        );
    }

    #[test]
    fn polar_rotation_properties() {
        let mut rng = Lcg::new(12);
        for _ in 0..200 {
            let m = Matrix3d::from_fn(|_, _| rng.unit_f64() * 2.0 - 1.0);
            let Some(r) = polar_rotation(&m) else { continue };
            assert!((r.transpose() * r - Matrix3d::identity()).norm() < 1e-9);
            assert!((r.determinant() - 1.0).abs() < 1e-9);
            // R is at least as close to M as the identity-free candidates ±I·det sign.
            assert!((m - r).norm() <= (m - Matrix3d::identity()).norm() + 1e-9);
        }
        // A reflection: the nearest rotation flips the smallest axis.
        let reflect = Matrix3d::from_diagonal(&Vector3d::new(3.0, 2.0, -1.0));
        let r = polar_rotation(&reflect).expect("full rank");
        assert!((r - Matrix3d::identity()).norm() < 1e-12);
        // Rank 2 is still unique; rank 1, zero and NaN are not.
        assert!(polar_rotation(&Matrix3d::from_diagonal(&Vector3d::new(1.0, 1.0, 0.0))).is_some());
        assert!(polar_rotation(&Matrix3d::from_diagonal(&Vector3d::new(1.0, 0.0, 0.0))).is_none());
        let mut nan = Matrix3d::identity();
        nan[(1, 2)] = f64::NAN;
        assert!(polar_rotation(&nan).is_none());
    }

    /// On a flat grid whose spacing grows along x, a field linear in position is a fixed
    /// point of mean-value smoothing; the equal-weight umbrella drifts it.
    #[test]
    fn weighted_smoothing_keeps_a_linear_field_on_an_uneven_mesh() {
        use crate::geometry::laplacian::{LaplacianWeights, laplacian_weights};
        let grid = face_grid(6, 6);
        let uneven: Vec<crate::geometry::math::Point3> = grid
            .positions()
            .iter()
            .map(|p| crate::geometry::math::Point3::new(p.x * p.x, p.y, 0.0))
            .collect();
        let grid = grid.with_positions(uneven).expect("same topology");
        let adjacency = grid.vertex_adjacency();
        let linear: Vec<Vector3> =
            grid.positions().iter().map(|p| Vector3::new(2.0 * p.x + p.y, 0.0, p.x)).collect();
        // The border is pinned, as boundary values.
        let border: Vec<bool> = grid
            .positions()
            .iter()
            .map(|p| p.x == 0.0 || p.x == 1.0 || p.y == 0.0 || p.y == 1.0)
            .collect();
        let drift = |weights: Option<&[f32]>| {
            let mut field = linear.clone();
            for _ in 0..20 {
                smooth_vector_field_weighted(adjacency, weights, &mut field, 1, 0.5);
                for (f, (l, &b)) in field.iter_mut().zip(linear.iter().zip(&border)) {
                    if b {
                        *f = *l;
                    }
                }
            }
            field.iter().zip(&linear).map(|(a, b)| (a - b).norm()).fold(0.0f32, f32::max)
        };
        let weights = laplacian_weights(&grid, LaplacianWeights::MeanValue).expect("weighted");
        assert!(drift(Some(&weights)) < 1e-5);
        assert!(drift(None) > 1e-2);
    }
}
