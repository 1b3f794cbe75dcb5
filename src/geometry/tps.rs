//! Three-dimensional thin-plate splines (TPS): the smooth landmark warp of §5.1 of the
//! paper.
//!
//! Formula (Bookstein 1989; Rohr et al. 2001, "Landmark-based elastic registration using
//! approximating thin-plate splines", IEEE TMI 20(6)): with source landmarks `p_i` and
//! targets `q_i`,
//!
//! ```text
//! f(x) = A x + t + Σ_i w_i U(|x − p_i|),      U(r) = r
//! ```
//!
//! and the coefficients solve
//!
//! ```text
//! [ K − λI   P ] [ W ]   [ Q ]
//! [ Pᵀ       0 ] [ a ] = [ 0 ],     K_ij = |p_i − p_j|,  P_i = (1, x_i, y_i, z_i).
//! ```
//!
//! Why `U(r) = r`: `r` is the fundamental solution of the biharmonic operator in three
//! dimensions, so this `f` minimises the 3D bending energy. The paper prints
//! `U = |x − p_i|²`, which is wrong in 3D: with the side conditions `PᵀW = 0` that kernel
//! makes the non-affine part `Σ w_i |x − p_i|²` a constant, so the "spline" degenerates to
//! an affine fit.
//!
//! Why `K − λI` (approximating TPS, Rohr et al. §II-B): the biharmonic Green's function in
//! 3D is `−r`, and the smoothing term `λI` belongs on that kernel; with the `+r` kernel used
//! here it is therefore *subtracted*. On the subspace `PᵀW = 0` the matrix `λI − K` is then
//! positive definite for every `λ ≥ 0` (`−r` is conditionally positive definite), while
//! `K + λI` would be indefinite and amplify noise.
//!
//! Conventions:
//! - inputs are `f64`; the system is solved in `f64` by the null-space method: the side
//!   conditions are eliminated with four Householder reflections of `P`, and the
//!   symmetric positive definite rest is factored by Cholesky (faer's blocked LLᵀ), plus
//!   one step of iterative refinement (see `solve_normalised`);
//! - before solving, the source is centred on its centroid and scaled by its RMS radius,
//!   and so is the target (separately); the coefficients are folded back, so
//!   [`Tps::apply`], [`Tps::linear`] and [`Tps::translation`] all work in the original
//!   coordinates;
//! - `regularisation` is `λ` in those **normalised** units: the kernel is measured in
//!   source RMS radii and the targets in target RMS radii, so `λ` is dimensionless and
//!   means the same for any scale. `λ = 0` interpolates exactly; `λ ≈ 1e-3 … 1e-1` smooths
//!   landmark noise of roughly that fraction of the face size.
//!
//! Invariants of a fitted [`Tps`]: at least four landmark pairs, no two coincident on the
//! source side, neither side coplanar, all coefficients finite. Two *target* points may
//! coincide: the system depends on the source points alone, and the warp then closes the
//! gap between their source points (the inner lip landmarks of a closed mouth, snapped
//! to one vertex of a coarse scan).
//!
//! Cost: forming the system is `O(n²)`, the factorisation `O(n³)` (`n²` doubles of
//! memory for the kernel and about as much for its factor: 64 MB for 2000 centres);
//! evaluation is `O(n)` per point. Measured `Tps::fit` times (release build, 2 shared
//! cores, best of 7, 2026-12-16): 2.3 ms for 418 centres, 5.8 ms for 500, 29 ms for 1000,
//! 0.17 s for 2000, against 3.0, 7.4, 38 and 0.24 s in the same sitting for the LU of the
//! whole `(n + 4)²` system this module solved before; `apply_all` of 100k points with
//! 2000 centres: 0.26 s.

use rayon::prelude::*;

use crate::geometry::math::{
    COINCIDENT_REL, COPLANAR_REL, Matrix3d, MatrixXd, Point3, Point3d, Vector3d,
    centroid_and_radius, to_f32, to_f64,
};

/// Which landmark set an error refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Source,
    Target,
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Source => "source",
            Self::Target => "target",
        })
    }
}

/// Why a thin-plate spline could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TpsError {
    #[error("a thin-plate spline needs at least {needed} landmark pairs, got {n}")]
    TooFew { n: usize, needed: usize },
    #[error("{n_source} source landmarks but {n_target} target landmarks")]
    CountMismatch { n_source: usize, n_target: usize },
    #[error("landmark pair {index} has a non-finite coordinate")]
    NonFinite { index: usize },
    #[error("the regularisation must be finite and non-negative, got {value}")]
    InvalidRegularisation { value: f64 },
    #[error("{side} landmarks {first} and {second} coincide")]
    Coincident { side: Side, first: usize, second: usize },
    #[error("the {side} landmarks are (nearly) coplanar, so they cannot determine a 3D map")]
    Coplanar { side: Side },
    #[error("the thin-plate spline system is singular")]
    Singular,
}

/// The minimum number of landmark pairs: four non-coplanar points fix an affine map.
const MIN_LANDMARKS: usize = 4;

/// A fitted 3D thin-plate spline `f(x) = A (x − c) + b + Σ w_i |x − p_i|`.
///
/// # Invariants
/// `centres`, `targets` and `weights` have the same length `n ≥ 4`, and `blocks` holds
/// the first `LANES ⌊n / LANES⌋` of `centres` and `weights` again; every number is
/// finite. `c` is the source centroid (so the affine part is evaluated near its origin).
#[derive(Debug, Clone, PartialEq)]
pub struct Tps {
    /// Source landmarks `p_i`, original coordinates.
    centres: Vec<[f64; 3]>,
    /// Target landmarks `q_i`, kept for [`Tps::residuals`].
    targets: Vec<[f64; 3]>,
    /// Non-affine weights `w_i` in original units.
    weights: Vec<[f64; 3]>,
    /// The linear part `A`.
    linear: Matrix3d,
    /// The source centroid `c`.
    origin: Vector3d,
    /// `f`'s affine part at `c`: `b`.
    offset: Vector3d,
    /// The regularisation the fit used (normalised units).
    regularisation: f64,
    /// `centres` and `weights` again, [`LANES`] at a time and coordinate by coordinate,
    /// for [`Tps::apply`]'s kernel loop (the centres past the last whole block are read
    /// from `centres`).
    blocks: Vec<KernelBlock>,
}

/// Partial sums kept apart in [`Tps::apply`]'s kernel loop.
const LANES: usize = 4;

/// [`LANES`] centres and their weights, each coordinate in its own row: the kernel loop
/// then loads whole SIMD registers instead of gathering every lane's x, y and z from
/// interleaved triples (measured on the baseline x86-64 target, 200,000 points through
/// 403 centres: 152 → 125 ms on one thread; the same results to the bit, since each lane
/// sums its centres in the same order).
#[derive(Debug, Clone, PartialEq)]
struct KernelBlock {
    centre: [[f64; LANES]; 3],
    weight: [[f64; LANES]; 3],
}

/// The whole blocks of `centres` and `weights`, in order.
fn kernel_blocks(centres: &[[f64; 3]], weights: &[[f64; 3]]) -> Vec<KernelBlock> {
    centres
        .chunks_exact(LANES)
        .zip(weights.chunks_exact(LANES))
        .map(|(c, w)| KernelBlock {
            centre: std::array::from_fn(|k| std::array::from_fn(|l| c[l][k])),
            weight: std::array::from_fn(|k| std::array::from_fn(|l| w[l][k])),
        })
        .collect()
}

/// Every pair `(i, j)`, `i < j`, closer than `tolerance`, in order (brute force, `O(n²)`).
fn coincident(points: &[Vector3d], tolerance: f64) -> impl Iterator<Item = (usize, usize)> + '_ {
    let t2 = tolerance * tolerance;
    (0..points.len())
        .flat_map(move |i| (i + 1..points.len()).map(move |j| (i, j)))
        .filter(move |&(i, j)| (points[i] - points[j]).norm_squared() <= t2)
}

/// The first pair `(i, j)`, `i < j`, closer than `tolerance`.
fn first_coincident(points: &[Vector3d], tolerance: f64) -> Option<(usize, usize)> {
    coincident(points, tolerance).next()
}

/// Every pair of `points` that [`Tps::fit`] would call coincident (closer than
/// [`COINCIDENT_REL`] times their RMS radius): refused among source points, a gap the
/// warp closes among target points.
#[must_use]
pub fn coincident_pairs(points: &[Point3d]) -> Vec<(usize, usize)> {
    if points.is_empty() {
        return Vec::new();
    }
    let (centroid, radius) = centroid_and_radius(points.iter().copied());
    let centred: Vec<Vector3d> = points.iter().map(|p| p - centroid).collect();
    coincident(&centred, COINCIDENT_REL * radius).collect()
}

/// Whether the (normalised, centred) point set is nearly coplanar: the ratio of the
/// smallest to the largest singular value of the stacked coordinates below
/// [`COPLANAR_REL`].
fn is_coplanar(points: &[Vector3d]) -> bool {
    let covariance = points.iter().fold(Matrix3d::zeros(), |acc, p| acc + p * p.transpose());
    let eigen = covariance.symmetric_eigenvalues();
    let max = eigen.max();
    let min = eigen.min().max(0.0);
    // Singular values are square roots of the covariance eigenvalues.
    !(max > 0.0 && (min / max).sqrt() >= COPLANAR_REL)
}

/// Normalises a point set: `(p − centroid) / rms_radius` per point.
fn normalise(points: &[Point3d], centroid: &Vector3d, radius: f64) -> Vec<Vector3d> {
    points.iter().map(|p| (p.coords - centroid) / radius).collect()
}

/// A pair of landmark sets checked for a fit and normalised (see the module docs).
struct Normalised {
    p: Vec<Vector3d>,
    q: Vec<Vector3d>,
    source_centroid: Vector3d,
    source_radius: f64,
    target_centroid: Vector3d,
    target_radius: f64,
}

impl Normalised {
    /// Checks `source → target` as [`Tps::fit`] documents its errors, then centres and
    /// scales each set to unit RMS radius.
    fn of(source: &[Point3d], target: &[Point3d], regularisation: f64) -> Result<Self, TpsError> {
        let n = source.len();
        if n != target.len() {
            return Err(TpsError::CountMismatch { n_source: n, n_target: target.len() });
        }
        if n < MIN_LANDMARKS {
            return Err(TpsError::TooFew { n, needed: MIN_LANDMARKS });
        }
        if let Some(index) = (0..n).find(|&i| {
            !source[i].coords.iter().chain(target[i].coords.iter()).all(|x| x.is_finite())
        }) {
            return Err(TpsError::NonFinite { index });
        }
        if !(regularisation.is_finite() && regularisation >= 0.0) {
            return Err(TpsError::InvalidRegularisation { value: regularisation });
        }
        let (source_centroid, source_radius) = centroid_and_radius(source.iter().copied());
        let (target_centroid, target_radius) = centroid_and_radius(target.iter().copied());
        let (source_centroid, target_centroid) = (source_centroid.coords, target_centroid.coords);
        // Coordinates whose squares overflow cannot be solved for.
        if !(source_radius.is_finite() && target_radius.is_finite()) {
            return Err(TpsError::Singular);
        }
        // A zero radius means every point coincides: report the first pair.
        if source_radius == 0.0 {
            return Err(TpsError::Coincident { side: Side::Source, first: 0, second: 1 });
        }
        if target_radius == 0.0 {
            return Err(TpsError::Coincident { side: Side::Target, first: 0, second: 1 });
        }
        let p = normalise(source, &source_centroid, source_radius);
        let q = normalise(target, &target_centroid, target_radius);
        // In normalised units both sets have RMS radius 1.
        if let Some((first, second)) = first_coincident(&p, COINCIDENT_REL) {
            return Err(TpsError::Coincident { side: Side::Source, first, second });
        }
        if is_coplanar(&p) {
            return Err(TpsError::Coplanar { side: Side::Source });
        }
        if is_coplanar(&q) {
            return Err(TpsError::Coplanar { side: Side::Target });
        }

        Ok(Self { p, q, source_centroid, source_radius, target_centroid, target_radius })
    }
}

impl Tps {
    /// Fits the spline mapping `source[i]` to `target[i]`.
    ///
    /// `regularisation` is `λ ≥ 0` in normalised units (see the module docs): 0
    /// interpolates, larger values trade landmark fidelity for smoothness.
    ///
    /// # Errors
    /// - [`TpsError::CountMismatch`], [`TpsError::TooFew`] (fewer than 4 pairs);
    /// - [`TpsError::NonFinite`] naming the first bad pair,
    ///   [`TpsError::InvalidRegularisation`];
    /// - [`TpsError::Coincident`] (with the [`Side`]) for two landmarks closer than
    ///   [`COINCIDENT_REL`] × their set's RMS radius; `second` is the later index, the
    ///   one to drop when retrying;
    /// - [`TpsError::Coplanar`] when either set is (nearly) coplanar or collinear;
    /// - [`TpsError::Singular`] if the solve fails or gives non-finite coefficients, or the
    ///   coordinates are so large that their squares overflow.
    ///
    /// ```
    /// use rigtransfer::geometry::math::Point3d;
    /// use rigtransfer::geometry::tps::Tps;
    /// let source = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]
    ///     .map(|[x, y, z]| Point3d::new(x, y, z));
    /// let target = source.map(|p| Point3d::new(2.0 * p.x + 1.0, p.y + 0.1 * p.z * p.z, p.z));
    /// let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
    /// for (p, q) in source.iter().zip(&target) {
    ///     assert!((tps.apply(*p) - q).norm() < 1e-9);
    /// }
    /// ```
    pub fn fit(
        source: &[Point3d],
        target: &[Point3d],
        regularisation: f64,
    ) -> Result<Self, TpsError> {
        Self::fit_weighted(source, target, regularisation, None)
    }

    /// [`Tps::fit`] with a smoothing of its own for each pair: pair `i` is fitted with
    /// `λ_i = regularisation × looseness[i]` (`λI` becomes `diag(λ_i)`, the weighted
    /// smoothing spline that minimises `Σ |f(p_i) − q_i|² / λ_i + bending energy`), so a
    /// pair of looseness 0 is interpolated and one of looseness 4 pulls a quarter as hard
    /// as one of looseness 1. `None` is looseness 1 everywhere.
    ///
    /// # Errors
    /// Those of [`Tps::fit`]; [`TpsError::InvalidRegularisation`] also for a looseness
    /// that is negative or not finite, [`TpsError::CountMismatch`] for a looseness list of
    /// another length than `source`.
    pub fn fit_weighted(
        source: &[Point3d],
        target: &[Point3d],
        regularisation: f64,
        looseness: Option<&[f64]>,
    ) -> Result<Self, TpsError> {
        if let Some(l) = looseness {
            if l.len() != source.len() {
                return Err(TpsError::CountMismatch { n_source: source.len(), n_target: l.len() });
            }
            if let Some(&value) = l.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
                return Err(TpsError::InvalidRegularisation { value });
            }
        }
        let Normalised { p, q, source_centroid, source_radius, target_centroid, target_radius } =
            Normalised::of(source, target, regularisation)?;
        let n = p.len();

        let lambdas = match looseness {
            None => Lambdas::Uniform(regularisation),
            Some(l) => Lambdas::PerPair(l.iter().map(|x| x * regularisation).collect()),
        };
        let solution = solve_normalised(&p, &q, &lambdas).ok_or(TpsError::Singular)?;

        // Fold the normalisation back: f(x) = c_t + s_t f̂((x − c_s) / s_s).
        let scale = target_radius / source_radius;
        let weights: Vec<[f64; 3]> = (0..n)
            .map(|i| [solution[(i, 0)] * scale, solution[(i, 1)] * scale, solution[(i, 2)] * scale])
            .collect();
        let mut linear = Matrix3d::zeros();
        for k in 0..3 {
            for j in 0..3 {
                // Row 1 + j of the affine block holds the coefficient of x̂_j for output k.
                linear[(k, j)] = solution[(n + 1 + j, k)] * scale;
            }
        }
        let offset = target_centroid
            + Vector3d::new(solution[(n, 0)], solution[(n, 1)], solution[(n, 2)]) * target_radius;
        let centres: Vec<[f64; 3]> = source.iter().map(|p| [p.x, p.y, p.z]).collect();
        let blocks = kernel_blocks(&centres, &weights);
        let tps = Self {
            centres,
            targets: target.iter().map(|p| [p.x, p.y, p.z]).collect(),
            weights,
            linear,
            origin: source_centroid,
            offset,
            regularisation,
            blocks,
        };
        let finite = tps.weights.iter().flatten().all(|x| x.is_finite())
            && tps.linear.iter().all(|x| x.is_finite())
            && tps.offset.iter().all(|x| x.is_finite());
        if finite { Ok(tps) } else { Err(TpsError::Singular) }
    }

    /// Maps one point.
    ///
    /// ```
    /// use rigtransfer::geometry::math::{Point3d, Vector3d};
    /// use rigtransfer::geometry::tps::Tps;
    /// let source = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    ///     .map(|[x, y, z]| Point3d::new(x, y, z));
    /// let target = source.map(|p| p + Vector3d::new(0.0, 0.0, 5.0));
    /// let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
    /// assert!((tps.apply(Point3d::new(0.3, 0.3, 0.3)) - Point3d::new(0.3, 0.3, 5.3)).norm() < 1e-9);
    /// ```
    #[must_use]
    #[inline]
    pub fn apply(&self, p: Point3d) -> Point3d {
        let sum = self.kernel_sum(p);
        let affine = self.linear * (p.coords - self.origin) + self.offset;
        Point3d::from(affine + sum)
    }

    /// `Σ w_i |p − c_i|`, in [`LANES`] independent partial sums so the compiler can keep
    /// them in SIMD registers (a single running sum is a serial dependency chain through
    /// the square roots); the lanes are added in a fixed order, so the result does not
    /// depend on the thread count.
    #[inline]
    #[expect(
        clippy::suboptimal_flops,
        reason = "mul_add is a libm call on the baseline x86-64 target; this is the evaluation loop"
    )]
    fn kernel_sum(&self, p: Point3d) -> Vector3d {
        let [x, y, z] = [p.x, p.y, p.z];
        let mut acc = [[0.0f64; LANES]; 3];
        for KernelBlock { centre: c, weight: w } in &self.blocks {
            for l in 0..LANES {
                let (dx, dy, dz) = (x - c[0][l], y - c[1][l], z - c[2][l]);
                let r = (dx * dx + dy * dy + dz * dz).sqrt();
                acc[0][l] += w[0][l] * r;
                acc[1][l] += w[1][l] * r;
                acc[2][l] += w[2][l] * r;
            }
        }
        let whole = self.blocks.len() * LANES;
        for (c, w) in self.centres[whole..].iter().zip(&self.weights[whole..]) {
            let (dx, dy, dz) = (x - c[0], y - c[1], z - c[2]);
            let r = (dx * dx + dy * dy + dz * dz).sqrt();
            acc[0][0] += w[0] * r;
            acc[1][0] += w[1] * r;
            acc[2][0] += w[2] * r;
        }
        Vector3d::new(acc[0].iter().sum(), acc[1].iter().sum(), acc[2].iter().sum())
    }

    /// Maps every point, in parallel; `f64` inside, output in input order.
    ///
    /// ```
    /// use rigtransfer::geometry::math::{Point3, Point3d};
    /// use rigtransfer::geometry::tps::Tps;
    /// let source = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    ///     .map(|[x, y, z]| Point3d::new(x, y, z));
    /// let target = source.map(|p| Point3d::from(p.coords * 3.0));
    /// let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
    /// let out = tps.apply_all(&[Point3::new(1.0, 2.0, 3.0)]);
    /// assert!((out[0] - Point3::new(3.0, 6.0, 9.0)).norm() < 1e-5);
    /// ```
    #[must_use]
    pub fn apply_all(&self, points: &[Point3]) -> Vec<Point3> {
        points.par_iter().map(|p| to_f32(&self.apply(to_f64(p)))).collect()
    }

    /// The linear part `A` of the affine term, in original coordinates. Paper Eq. 5 maps a
    /// source displacement `d` (a shape delta, say) to `A·d`, ignoring the non-affine part;
    /// [`Tps::jacobian`] gives the full local derivative instead.
    #[must_use]
    pub fn linear(&self) -> Matrix3d {
        self.linear
    }

    /// The translation `t` of the affine term, so the affine part is `A x + t`.
    #[must_use]
    pub fn translation(&self) -> Vector3d {
        self.offset - self.linear * self.origin
    }

    /// The full derivative `∂f/∂x` at `p`: `A + Σ w_i (p − p_i)ᵀ / |p − p_i|`.
    ///
    /// At a landmark itself the kernel `|x − p_i|` has a cone tip and no derivative; that
    /// term is taken as 0 (its subgradient's centre).
    #[must_use]
    pub fn jacobian(&self, p: Point3d) -> Matrix3d {
        self.apply_with_jacobian(p).1
    }

    /// [`Tps::apply`] and [`Tps::jacobian`] at `p` in one pass over the centres.
    ///
    /// ```
    /// use rigtransfer::geometry::math::Point3d;
    /// use rigtransfer::geometry::tps::Tps;
    /// let source = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]
    ///     .map(|[x, y, z]| Point3d::new(x, y, z));
    /// let target = source.map(|p| Point3d::new(p.x + 0.2 * p.y * p.y, p.y, p.z));
    /// let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
    /// let x = Point3d::new(0.3, 0.4, 0.2);
    /// let (mapped, j) = tps.apply_with_jacobian(x);
    /// assert!((mapped - tps.apply(x)).norm() < 1e-12);
    /// let h = 1e-6;
    /// let dy = (tps.apply(x + nalgebra::Vector3::y() * h) - tps.apply(x - nalgebra::Vector3::y() * h)) / (2.0 * h);
    /// assert!((j.column(1) - dy).norm() < 1e-6);
    /// ```
    #[must_use]
    #[expect(
        clippy::suboptimal_flops,
        reason = "mul_add is a libm call on the baseline x86-64 target; this is an evaluation loop"
    )]
    pub fn apply_with_jacobian(&self, p: Point3d) -> (Point3d, Matrix3d) {
        let x = [p.x, p.y, p.z];
        let mut value = [0.0f64; 3];
        // j[a][b] = ∂f_a/∂x_b of the kernel part.
        let mut j = [[0.0f64; 3]; 3];
        for (c, w) in self.centres.iter().zip(&self.weights) {
            let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
            let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let inv = if r > 0.0 { 1.0 / r } else { 0.0 };
            let u = [d[0] * inv, d[1] * inv, d[2] * inv];
            for a in 0..3 {
                value[a] += w[a] * r;
                for b in 0..3 {
                    j[a][b] += w[a] * u[b];
                }
            }
        }
        let affine = self.linear * (p.coords - self.origin) + self.offset;
        let kernel = Matrix3d::from_fn(|a, b| j[a][b]);
        (Point3d::from(affine + Vector3d::from(value)), self.linear + kernel)
    }

    /// `|f(p_i) − q_i|` for every landmark pair: ~0 for an exact fit, growing with the
    /// regularisation.
    #[must_use]
    pub fn residuals(&self) -> Vec<f64> {
        self.centres
            .iter()
            .zip(&self.targets)
            .map(|(p, q)| {
                (self.apply(Point3d::new(p[0], p[1], p[2])) - Point3d::new(q[0], q[1], q[2])).norm()
            })
            .collect()
    }

    /// Number of landmark pairs (kernel centres).
    #[must_use]
    pub fn n_centres(&self) -> usize {
        self.centres.len()
    }

    /// The regularisation `λ` of the fit (normalised units).
    #[must_use]
    pub fn regularisation(&self) -> f64 {
        self.regularisation
    }

    /// The non-affine weight vectors `w_i` (original units), one per centre.
    #[must_use]
    pub fn weights(&self) -> &[[f64; 3]] {
        &self.weights
    }
}

/// How far each target landmark lies from where the interpolating spline (`λ = 0`) fitted
/// on all the *other* pairs puts it: `|q_k − f₋ₖ(p_k)|`, in target units, one per pair.
///
/// A landmark clicked on the wrong feature, or two landmarks whose labels were swapped,
/// stand out by many times the median: the rest of the face predicts them elsewhere.
/// Computed in closed form from one factorisation (Rippa 1999, "An algorithm for
/// selecting a good value for the parameter c in radial basis function interpolation",
/// Adv. Comput. Math. 11; the kernel block of the inverse saddle-point matrix), not by `n`
/// refits: `O(n³)` in all.
///
/// # Errors
/// As [`Tps::fit`]; also [`TpsError::TooFew`] below five pairs (leaving one out must leave
/// a fit) and [`TpsError::Singular`] when leaving some pair out leaves a degenerate set.
///
/// ```
/// use rigtransfer::geometry::math::Point3d;
/// use rigtransfer::geometry::tps::leave_one_out_errors;
/// let source: Vec<Point3d> = (0..27)
///     .map(|i| Point3d::new(f64::from(i % 3), f64::from(i / 3 % 3), f64::from(i / 9)))
///     .collect();
/// let mut target = source.clone();
/// target[13].x += 0.5; // the centre of the cube, clicked half a cell off
/// let errors = leave_one_out_errors(&source, &target).expect("well-posed");
/// let worst = (0..27).max_by(|&a, &b| errors[a].total_cmp(&errors[b])).unwrap();
/// assert_eq!(worst, 13);
/// ```
pub fn leave_one_out_errors(source: &[Point3d], target: &[Point3d]) -> Result<Vec<f64>, TpsError> {
    let normalised = Normalised::of(source, target, 0.0)?;
    let n = normalised.p.len();
    if n <= MIN_LANDMARKS {
        return Err(TpsError::TooFew { n, needed: MIN_LANDMARKS + 1 });
    }
    let errors =
        leave_one_out_normalised(&normalised.p, &normalised.q).ok_or(TpsError::Singular)?;
    Ok(errors.into_iter().map(|e| e * normalised.target_radius).collect())
}

/// Solves the normalised system for the `(n + 4) × 3` coefficients `[Ŵ; â]` by the
/// null-space method. `None` if the reduced system is not positive definite (which
/// distinct, non-coplanar centres rule out) or the result is not finite.
///
/// With `P = H [R; 0]` (four Householder reflections, `H = H₀H₁H₂H₃`) and `Z` the last
/// `n − 4` columns of `H`, the side condition `PᵀW = 0` says `W = Z γ`, and the first
/// block row becomes
///
/// ```text
/// M γ = −Zᵀ Q,    M = Zᵀ (λI − K) Z = λI − (HᵀKH)₄..,₄..
/// ```
///
/// `M` is symmetric positive definite for every `λ ≥ 0` (the module docs: `−r` is
/// conditionally positive definite), so it is factored by Cholesky, half the work of the
/// LU of the whole `(n + 4)²` saddle-point system, and stable without pivoting. The
/// affine part then solves `R a = (Hᵀ (Q − (K − λI) W))₀..₄`. One step of iterative
/// refinement on `M γ` follows.
///
/// With per-pair smoothing `Λ = diag(λ_i)` the reduced matrix is `Zᵀ(Λ − K)Z`: `Λ` is
/// subtracted from the kernel's diagonal before the congruence, so `B = Hᵀ(K − Λ)H` and
/// the uniform `λ` of the formulas above is 0.
fn solve_normalised(p: &[Vector3d], q: &[Vector3d], lambdas: &Lambdas) -> Option<MatrixXd> {
    let n = p.len();
    let r = n - 4;
    let ReducedSystem { reflectors, b, cholesky } = ReducedSystem::of(p, lambdas)?;
    let lambda = lambdas.beside_the_kernel();
    let trailing = b.as_ref().submatrix(4, 4, r, r);
    let mut rhs = faer::Mat::<f64>::from_fn(n, 3, |i, k| q[i][k]);
    reflectors.apply_transpose(&mut rhs);
    // The reduced right-hand side c = −Zᵀ Q.
    let c = faer::Mat::<f64>::from_fn(r, 3, |i, k| -rhs[(i + 4, k)]);
    let mut gamma = c.clone();
    cholesky.solve_in_place(&mut gamma);
    // Iterative refinement: γ += M⁻¹ (c − M γ), with M γ = λγ − B₄..,₄.. γ.
    let bg = product(trailing, gamma.as_ref());
    let mut residual = faer::Mat::<f64>::from_fn(r, 3, |i, k| {
        lambda.mul_add(-gamma[(i, k)], c[(i, k)]) + bg[(i, k)]
    });
    cholesky.solve_in_place(&mut residual);
    gamma += &residual;
    // Hᵀ(K − λI)W = B [0; γ] − λ [0; γ]: its first four rows are B₀..₄,₄.. γ, so
    // R a = (HᵀQ)₀..₄ − B₀..₄,₄.. γ.
    let top = product(b.as_ref().submatrix(0, 4, 4, r), gamma.as_ref());
    let misfit = faer::Mat::<f64>::from_fn(4, 3, |i, k| rhs[(i, k)] - top[(i, k)]);
    let affine = reflectors.solve_r(&misfit)?;
    // W = H [0; γ].
    let mut weights =
        faer::Mat::<f64>::from_fn(n, 3, |i, k| if i < 4 { 0.0 } else { gamma[(i - 4, k)] });
    reflectors.apply(&mut weights);
    let x =
        MatrixXd::from_fn(n + 4, 3, |i, k| if i < n { weights[(i, k)] } else { affine[i - n][k] });
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The null-space form of the normalised system (see [`solve_normalised`]): the
/// reflections `H` of the affine basis, `B = HᵀKH`, and the Cholesky factor of
/// `M = λI − B₄..,₄..`.
struct ReducedSystem {
    reflectors: Reflectors,
    b: faer::Mat<f64>,
    cholesky: Cholesky,
}

/// The smoothing of a fit: one `λ` for every pair, or `λ_i` per pair.
enum Lambdas {
    Uniform(f64),
    PerPair(Vec<f64>),
}

impl Lambdas {
    /// The `λ` the reduced formulas add beside `B`: the uniform one, or 0 when the
    /// per-pair values were taken into `B = Hᵀ(K − Λ)H` itself.
    fn beside_the_kernel(&self) -> f64 {
        match self {
            Self::Uniform(lambda) => *lambda,
            Self::PerPair(_) => 0.0,
        }
    }
}

impl ReducedSystem {
    /// `None` when the affine basis is rank deficient or `M` is not positive definite.
    fn of(p: &[Vector3d], lambdas: &Lambdas) -> Option<Self> {
        let r = p.len() - 4;
        let reflectors = Reflectors::of_affine_basis(p)?;
        // B = HᵀKH (or Hᵀ(K − Λ)H), in place of K.
        let mut b = kernel_matrix(p);
        if let Lambdas::PerPair(per_pair) = lambdas {
            for (i, l) in per_pair.iter().enumerate() {
                b[(i, i)] -= l;
            }
        }
        let lambda = lambdas.beside_the_kernel();
        reflectors.congruence_in_place(&mut b);
        let trailing = b.as_ref().submatrix(4, 4, r, r);
        let m = faer::Mat::<f64>::from_fn(r, r, |i, j| {
            if i == j { lambda - trailing[(i, j)] } else { -trailing[(i, j)] }
        });
        let cholesky = Cholesky::factor(m)?;
        Some(Self { reflectors, b, cholesky })
    }
}

/// Rippa's leave-one-out errors of the normalised interpolating system, per pair (see
/// [`leave_one_out_errors`]). With `Z` the last `n − 4` columns of `H` and
/// `C = Z M⁻¹ Zᵀ` (`M` at `λ = 0`), the kernel weights are `W = −C Q` and `−C` is the
/// kernel block of the saddle-point matrix's inverse, so `e_k = W_k / C_kk`. `None` for
/// a non-finite result or a `C_kk` that vanishes (the other pairs are then degenerate:
/// coplanar, say).
fn leave_one_out_normalised(p: &[Vector3d], q: &[Vector3d]) -> Option<Vec<f64>> {
    let n = p.len();
    let r = n - 4;
    let system = ReducedSystem::of(p, &Lambdas::Uniform(0.0))?;
    // Zᵀ: the last r rows of Hᵀ I.
    let mut h_t = faer::Mat::<f64>::identity(n, n);
    system.reflectors.apply_transpose(&mut h_t);
    let z_t = h_t.as_ref().submatrix(4, 0, r, n).to_owned();
    let mut m_inv_z_t = z_t.clone();
    system.cholesky.solve_in_place(&mut m_inv_z_t);
    let q_mat = faer::Mat::<f64>::from_fn(n, 3, |i, k| q[i][k]);
    // C Q = Z (M⁻¹ Zᵀ Q).
    let g = product(m_inv_z_t.as_ref(), q_mat.as_ref());
    let c_q = product(z_t.transpose(), g.as_ref());
    let scale = (0..n).map(|k| (0..r).map(|j| z_t[(j, k)] * m_inv_z_t[(j, k)]).sum::<f64>());
    let errors: Vec<f64> = scale
        .enumerate()
        .map(|(k, c_kk)| {
            let w = (0..3).map(|d| c_q[(k, d)] * c_q[(k, d)]).sum::<f64>().sqrt();
            if c_kk > f64::EPSILON * n as f64 { w / c_kk } else { f64::NAN }
        })
        .collect();
    errors.iter().all(|e| e.is_finite()).then_some(errors)
}

/// `a b`, on one thread below [`PARALLEL_MIN_UNKNOWNS`] (faer's operators use its global
/// parallelism, whose hand-offs cost more than these products).
fn product(a: faer::MatRef<'_, f64>, b: faer::MatRef<'_, f64>) -> faer::Mat<f64> {
    let mut out = faer::Mat::<f64>::zeros(a.nrows(), b.ncols());
    faer::linalg::matmul::matmul(
        out.as_mut(),
        faer::Accum::Replace,
        a,
        b,
        1.0,
        parallelism(a.nrows()),
    );
    out
}

/// faer's parallelism for a system of `n` unknowns ([`PARALLEL_MIN_UNKNOWNS`]).
fn parallelism(n: usize) -> faer::Par {
    if n < PARALLEL_MIN_UNKNOWNS { faer::Par::Seq } else { faer::Par::rayon(0) }
}

/// The kernel matrix `K_ij = |p_i − p_j|`, filled one column per rayon task.
fn kernel_matrix(p: &[Vector3d]) -> faer::Mat<f64> {
    let n = p.len();
    let mut kernel = faer::Mat::<f64>::zeros(n, n);
    kernel.par_col_chunks_mut(1).enumerate().for_each(|(j, mut column)| {
        for i in 0..n {
            column[(i, 0)] = (p[i] - p[j]).norm();
        }
    });
    kernel
}

/// The Householder QR of the affine basis `P` (rows `(1, x, y, z)`): `P = H [R; 0]`.
struct Reflectors {
    /// Unit vectors `v_k` of `H_k = I − 2 v_k v_kᵀ`, zero above row `k`.
    v: [Vec<f64>; 4],
    /// The upper-triangular `R`.
    r: [[f64; 4]; 4],
}

impl Reflectors {
    /// `None` when `P` is rank deficient (which [`Tps::fit`]'s coplanarity test rules
    /// out before).
    fn of_affine_basis(p: &[Vector3d]) -> Option<Self> {
        // The columns of P, reduced in place to [R; 0].
        let mut columns: [Vec<f64>; 4] = std::array::from_fn(|k| {
            p.iter().map(|x| if k == 0 { 1.0 } else { x[k - 1] }).collect()
        });
        let mut v: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; p.len()]);
        let mut r = [[0.0; 4]; 4];
        for k in 0..4 {
            let head = columns[k][k];
            let norm = columns[k][k..].iter().map(|x| x * x).sum::<f64>().sqrt();
            // The reflection takes column k below the diagonal onto −sign(head)·norm·e_k,
            // the sign that avoids cancellation in v.
            let alpha = if head > 0.0 { -norm } else { norm };
            let vk = &mut v[k];
            vk[k..].copy_from_slice(&columns[k][k..]);
            vk[k] -= alpha;
            let length = vk[k..].iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm == 0.0 || length == 0.0 || !length.is_finite() {
                return None;
            }
            vk[k..].iter_mut().for_each(|x| *x /= length);
            for column in &mut columns[k..] {
                let dot: f64 = vk[k..].iter().zip(&column[k..]).map(|(a, b)| a * b).sum();
                column[k..].iter_mut().zip(&vk[k..]).for_each(|(c, vi)| *c -= 2.0 * dot * vi);
            }
            for (j, column) in columns.iter().enumerate().skip(k) {
                r[k][j] = column[k];
            }
        }
        Some(Self { v, r })
    }

    /// `x ← Hᵀ x = H₃H₂H₁H₀ x`.
    fn apply_transpose(&self, x: &mut faer::Mat<f64>) {
        for v in &self.v {
            reflect(v, x);
        }
    }

    /// `x ← H x = H₀H₁H₂H₃ x`.
    fn apply(&self, x: &mut faer::Mat<f64>) {
        for v in self.v.iter().rev() {
            reflect(v, x);
        }
    }

    /// `b ← HᵀbH` for symmetric `b`: each reflection is the rank-two update
    /// `HbH = b − 2 v wᵀ − 2 w vᵀ + 4 (vᵀw) v vᵀ = b − v uᵀ − u vᵀ` with `w = b v` and
    /// `u = 2w − 2(vᵀw) v`.
    fn congruence_in_place(&self, b: &mut faer::Mat<f64>) {
        let n = b.nrows();
        for v in &self.v {
            let w = product(b.as_ref(), faer::MatRef::from_column_major_slice(v, n, 1));
            let w = w.col_as_slice(0);
            let vw: f64 = v.iter().zip(w).map(|(a, b)| a * b).sum();
            let u: Vec<f64> = v.iter().zip(w).map(|(vi, wi)| 2.0 * (wi - vw * vi)).collect();
            for j in 0..n {
                let (vj, uj) = (v[j], u[j]);
                let column = b.col_as_slice_mut(j);
                for ((c, vi), ui) in column.iter_mut().zip(v).zip(&u) {
                    *c -= vi * uj + ui * vj;
                }
            }
        }
    }

    /// The affine coefficients `a` (four rows of three) from `R a = x₀..₄`, by back
    /// substitution.
    fn solve_r(&self, x: &faer::Mat<f64>) -> Option<[[f64; 3]; 4]> {
        let mut a = [[0.0; 3]; 4];
        for i in (0..4).rev() {
            let pivot = self.r[i][i];
            if pivot == 0.0 {
                return None;
            }
            for k in 0..3 {
                let known: f64 = (i + 1..4).map(|j| self.r[i][j] * a[j][k]).sum();
                a[i][k] = (x[(i, k)] - known) / pivot;
            }
        }
        Some(a)
    }
}

/// `x ← (I − 2 v vᵀ) x`, column by column.
fn reflect(v: &[f64], x: &mut faer::Mat<f64>) {
    for k in 0..x.ncols() {
        let column = x.col_as_slice_mut(k);
        let dot: f64 = v.iter().zip(column.iter()).map(|(vi, xi)| vi * xi).sum();
        column.iter_mut().zip(v).for_each(|(xi, vi)| *xi -= 2.0 * dot * vi);
    }
}

/// Systems with fewer unknowns than this are factored on one thread. Measured in the
/// pipeline on this project's 2-core machine (2026-12-16, medians of 3–5 runs, with the
/// LU this solver used before): the refine stage's ten 418-unknown fits took twice as
/// long with faer's parallel LU as on one thread; the 1004-unknown dense warp of the
/// layers stage 356–373 ms parallel against 266–315 ms on one thread; at 2004 unknowns
/// both took 815 ms. Below a few thousand unknowns the blocks are too small to pay for
/// the hand-offs between threads.
const PARALLEL_MIN_UNKNOWNS: usize = 2048;

/// A Cholesky factorisation `M = L Lᵀ` (faer's blocked LLᵀ, in place), with the
/// parallelism chosen by size ([`PARALLEL_MIN_UNKNOWNS`]).
struct Cholesky {
    factor: faer::Mat<f64>,
    par: faer::Par,
}

impl Cholesky {
    /// `None` when `m` is not (numerically) positive definite.
    fn factor(mut factor: faer::Mat<f64>) -> Option<Self> {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::linalg::cholesky::llt::factor;
        let n = factor.nrows();
        let par = parallelism(n);
        let mut scratch =
            MemBuffer::new(factor::cholesky_in_place_scratch::<f64>(n, par, Default::default()));
        factor::cholesky_in_place(
            factor.as_mut(),
            Default::default(),
            par,
            MemStack::new(&mut scratch),
            Default::default(),
        )
        .ok()?;
        Some(Self { factor, par })
    }

    /// Overwrites `rhs` with the solution of `M x = rhs`.
    fn solve_in_place(&self, rhs: &mut faer::Mat<f64>) {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::linalg::cholesky::llt::solve;
        let n = self.factor.nrows();
        let mut scratch =
            MemBuffer::new(solve::solve_in_place_scratch::<f64>(n, rhs.ncols(), self.par));
        solve::solve_in_place(
            self.factor.as_ref(),
            rhs.as_mut(),
            self.par,
            MemStack::new(&mut scratch),
        );
    }
}

#[cfg(test)]
#[expect(clippy::suboptimal_flops, reason = "test arithmetic, not a hot path")]
mod tests {
    use super::*;
    use crate::geometry::test_util::Lcg;

    fn random_cloud(rng: &mut Lcg, n: usize, half: f64) -> Vec<Point3d> {
        (0..n)
            .map(|_| {
                Point3d::new(
                    (rng.unit_f64() * 2.0 - 1.0) * half,
                    (rng.unit_f64() * 2.0 - 1.0) * half,
                    (rng.unit_f64() * 2.0 - 1.0) * half,
                )
            })
            .collect()
    }

    /// A smooth non-affine test deformation.
    fn bend(p: &Point3d) -> Point3d {
        Point3d::new(p.x + 0.1 * (p.y * 2.0).sin(), p.y + 0.05 * p.x * p.z, p.z + 0.1 * p.x * p.x)
    }

    fn max_residual(tps: &Tps) -> f64 {
        tps.residuals().into_iter().fold(0.0, f64::max)
    }

    #[test]
    fn hand_computed_translation() {
        // Four corners of a tetrahedron moved by (1, 2, 3): the map is that translation.
        let source = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            .map(|[x, y, z]| Point3d::new(x, y, z));
        let shift = Vector3d::new(1.0, 2.0, 3.0);
        let target = source.map(|p| p + shift);
        let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
        assert!((tps.linear() - Matrix3d::identity()).norm() < 1e-12);
        assert!((tps.translation() - shift).norm() < 1e-12);
        assert!(
            (tps.apply(Point3d::new(10.0, -4.0, 2.0)) - Point3d::new(11.0, -2.0, 5.0)).norm()
                < 1e-9
        );
        assert_eq!(tps.n_centres(), 4);
    }

    #[test]
    fn reproduces_control_points_exactly() {
        let mut rng = Lcg::new(21);
        for &n in &[5, 12, 44, 150] {
            let source = random_cloud(&mut rng, n, 0.1);
            let offset = Vector3d::new(3.0, -2.0, 7.0);
            let source: Vec<Point3d> = source.iter().map(|p| p + offset).collect();
            let target: Vec<Point3d> = source.iter().map(bend).collect();
            let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
            let size = 0.1;
            assert!(max_residual(&tps) < 1e-9 * size, "n = {n}: residual {}", max_residual(&tps));
        }
    }

    #[test]
    fn reproduces_an_affine_map_everywhere() {
        let mut rng = Lcg::new(5);
        let source = random_cloud(&mut rng, 30, 1.0);
        let a = Matrix3d::new(1.2, 0.1, -0.3, 0.05, 0.9, 0.2, -0.1, 0.3, 1.1);
        let t = Vector3d::new(0.5, -1.0, 2.0);
        let target: Vec<Point3d> = source.iter().map(|p| Point3d::from(a * p.coords + t)).collect();
        let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
        assert!((tps.linear() - a).norm() < 1e-9);
        assert!((tps.translation() - t).norm() < 1e-9);
        let w_max = tps.weights().iter().flatten().fold(0.0f64, |m, w| m.max(w.abs()));
        assert!(w_max < 1e-9, "non-affine weights should vanish, got {w_max}");
        for p in random_cloud(&mut rng, 50, 5.0) {
            let expected = Point3d::from(a * p.coords + t);
            assert!((tps.apply(p) - expected).norm() < 1e-8);
            assert!((tps.jacobian(p) - a).norm() < 1e-8);
        }
    }

    #[test]
    fn scaled_targets_scale_the_linear_part() {
        let mut rng = Lcg::new(8);
        let source = random_cloud(&mut rng, 20, 1.0);
        let target: Vec<Point3d> = source.iter().map(bend).collect();
        let scaled: Vec<Point3d> = target.iter().map(|p| Point3d::from(p.coords * 100.0)).collect();
        let base = Tps::fit(&source, &target, 0.0).expect("well-posed");
        let big = Tps::fit(&source, &scaled, 0.0).expect("well-posed");
        assert!((big.linear() - base.linear() * 100.0).norm() < 1e-9 * 100.0);
        // Regularisation is in normalised units, so it is scale-free too.
        let base = Tps::fit(&source, &target, 0.05).expect("well-posed");
        let big = Tps::fit(&source, &scaled, 0.05).expect("well-posed");
        assert!((big.linear() - base.linear() * 100.0).norm() < 1e-8 * 100.0);
    }

    #[test]
    fn regularised_fit_is_close_and_smoother() {
        let mut rng = Lcg::new(13);
        let source = random_cloud(&mut rng, 60, 1.0);
        // Noisy landmarks: a smooth map plus 1% noise.
        let target: Vec<Point3d> = source
            .iter()
            .map(|p| {
                let noise =
                    Vector3d::new(rng.unit_f64() - 0.5, rng.unit_f64() - 0.5, rng.unit_f64() - 0.5);
                bend(p) + noise * 0.02
            })
            .collect();
        let exact = Tps::fit(&source, &target, 0.0).expect("well-posed");
        let mut last_residual = 0.0;
        let mut last_bending = f64::INFINITY;
        for &lambda in &[1e-3, 1e-2, 1e-1] {
            let smooth = Tps::fit(&source, &target, lambda).expect("well-posed");
            let residual = max_residual(&smooth);
            let bending: f64 = smooth.weights().iter().flatten().map(|w| w * w).sum();
            assert!(residual > 0.0);
            assert!(residual > last_residual, "residual grows with λ");
            assert!(bending < last_bending, "non-affine energy shrinks with λ");
            // Stays close: within a few noise amplitudes of the targets.
            assert!(residual < 0.05, "λ = {lambda}: residual {residual}");
            for p in random_cloud(&mut rng, 20, 1.0) {
                let d = (smooth.apply(p) - exact.apply(p)).norm();
                assert!(d.is_finite() && d < 0.1);
            }
            last_residual = residual;
            last_bending = bending;
        }
        let exact_bending: f64 = exact.weights().iter().flatten().map(|w| w * w).sum();
        assert!(last_bending < exact_bending);
    }

    /// The null-space solve satisfies the whole saddle-point system of the module docs:
    /// the side conditions `Σ w_i = 0`, `Σ w_i p_iᵀ = 0`, and the smoothed interpolation
    /// `f(p_i) − q_i = λ ŵ_i` in normalised units, which is `λ · s_s · w_i` in the
    /// original ones (`s_s` the source's RMS radius).
    #[test]
    fn the_null_space_solve_satisfies_the_saddle_point_system() {
        let mut rng = Lcg::new(21);
        for (n, lambda) in [(5, 0.0), (60, 0.0), (60, 0.05), (400, 0.01), (400, 3.0)] {
            let source: Vec<Point3d> = random_cloud(&mut rng, n, 2.0)
                .iter()
                .map(|p| p + Vector3d::new(5.0, -1.0, 0.5))
                .collect();
            let target: Vec<Point3d> = source.iter().map(|p| bend(p) * 0.3).collect();
            let tps = Tps::fit(&source, &target, lambda).expect("well-posed");
            let (_, source_radius) = centroid_and_radius(source.iter().copied());
            let w: Vec<Vector3d> =
                tps.weights().iter().map(|w| Vector3d::new(w[0], w[1], w[2])).collect();
            let size = w.iter().map(|w| w.norm()).fold(0.0, f64::max).max(1.0);
            let sum: Vector3d = w.iter().sum();
            assert!(sum.norm() < 1e-9 * size, "n {n}: Σ w = {sum}");
            let moment = source.iter().zip(&w).fold(Matrix3d::zeros(), |acc, (p, w)| {
                acc + w * (p.coords - Vector3d::new(5.0, -1.0, 0.5)).transpose()
            });
            assert!(moment.norm() < 1e-9 * size, "n {n}: Σ w pᵀ = {moment}");
            for ((p, q), w) in source.iter().zip(&target).zip(&w) {
                let misfit = tps.apply(*p) - q - w * (lambda * source_radius);
                assert!(misfit.norm() < 1e-9, "n {n}, λ {lambda}: misfit {misfit}");
            }
        }
    }

    /// With a smoothing per pair the interpolation rows read `f(p_i) − q_i = λ_i ŵ_i`: a
    /// pair of looseness 0 is met exactly, a loose one is missed by more, and looseness 1
    /// everywhere is the uniform fit.
    #[test]
    fn per_pair_smoothing_satisfies_its_saddle_point_system() {
        let mut rng = Lcg::new(5);
        let source: Vec<Point3d> = random_cloud(&mut rng, 80, 1.5);
        let target: Vec<Point3d> = source.iter().map(|p| bend(p) * 2.0).collect();
        let lambda = 0.05;
        let looseness: Vec<f64> = (0..80).map(|i| [0.0, 1.0, 5.0][i % 3]).collect();
        let tps =
            Tps::fit_weighted(&source, &target, lambda, Some(&looseness)).expect("well-posed");
        let (_, source_radius) = centroid_and_radius(source.iter().copied());
        let mut missed = [0.0f64; 3];
        for (i, ((p, q), w)) in source.iter().zip(&target).zip(tps.weights()).enumerate() {
            let w = Vector3d::new(w[0], w[1], w[2]);
            let error = tps.apply(*p) - q;
            let misfit = error - w * (lambda * looseness[i] * source_radius);
            assert!(misfit.norm() < 1e-9, "pair {i}: misfit {misfit}");
            missed[i % 3] += error.norm();
        }
        assert!(missed[0] < 1e-9, "looseness 0 interpolates: {missed:?}");
        assert!(missed[2] > 2.0 * missed[1], "looser pairs are missed by more: {missed:?}");

        let ones = vec![1.0; 80];
        let uniform = Tps::fit(&source, &target, lambda).expect("well-posed");
        let weighted =
            Tps::fit_weighted(&source, &target, lambda, Some(&ones)).expect("well-posed");
        let x = Point3d::new(0.3, -0.2, 0.1);
        assert!((uniform.apply(x) - weighted.apply(x)).norm() < 1e-10);
        assert_eq!(
            Tps::fit_weighted(&source, &target, lambda, Some(&ones[..79])),
            Err(TpsError::CountMismatch { n_source: 80, n_target: 79 })
        );
        let mut bad = ones.clone();
        bad[7] = -1.0;
        assert_eq!(
            Tps::fit_weighted(&source, &target, lambda, Some(&bad)),
            Err(TpsError::InvalidRegularisation { value: -1.0 })
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut rng = Lcg::new(3);
        let source = random_cloud(&mut rng, 15, 1.0);
        let target: Vec<Point3d> = source.iter().map(bend).collect();
        let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
        let p = Point3d::new(0.2, -0.1, 0.3);
        let h = 1e-6;
        let j = tps.jacobian(p);
        for axis in 0..3 {
            let mut e = Vector3d::zeros();
            e[axis] = h;
            let fd = (tps.apply(p + e) - tps.apply(p - e)) / (2.0 * h);
            assert!((j.column(axis) - fd).norm() < 1e-6);
        }
    }

    #[test]
    fn leave_one_out_errors_equal_refits_without_each_pair() {
        let mut rng = Lcg::new(41);
        let source = random_cloud(&mut rng, 30, 0.1);
        // Other units and a moved origin on the target side, as a target scene has.
        let target: Vec<Point3d> =
            source.iter().map(|p| bend(&(p * 10.0)) + Vector3d::new(3.0, -1.0, 2.0)).collect();
        let errors = leave_one_out_errors(&source, &target).expect("well-posed");
        for k in 0..source.len() {
            let (p, q): (Vec<Point3d>, Vec<Point3d>) =
                (0..source.len()).filter(|&i| i != k).map(|i| (source[i], target[i])).unzip();
            let refit = Tps::fit(&p, &q, 0.0).expect("well-posed");
            let expected = (refit.apply(source[k]) - target[k]).norm();
            assert!(
                (errors[k] - expected).abs() <= 1e-7 * (1.0 + expected),
                "pair {k}: {} against a refit's {expected}",
                errors[k]
            );
        }
    }

    #[test]
    fn leave_one_out_needs_a_fit_without_each_pair() {
        let source: Vec<Point3d> =
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
                .map(|[x, y, z]| Point3d::new(x, y, z))
                .to_vec();
        assert_eq!(
            leave_one_out_errors(&source, &source),
            Err(TpsError::TooFew { n: 4, needed: 5 })
        );
        // Without the apex, the other four lie in one plane.
        let mut source = source;
        source[3] = Point3d::new(1.0, 1.0, 0.0);
        source.push(Point3d::new(0.5, 0.5, 1.0));
        assert_eq!(leave_one_out_errors(&source, &source), Err(TpsError::Singular));
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let tetra: Vec<Point3d> =
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
                .iter()
                .map(|&[x, y, z]| Point3d::new(x, y, z))
                .collect();
        assert_eq!(
            Tps::fit(&tetra[..3], &tetra[..3], 0.0),
            Err(TpsError::TooFew { n: 3, needed: 4 })
        );
        assert_eq!(Tps::fit(&[], &[], 0.0), Err(TpsError::TooFew { n: 0, needed: 4 }));
        assert_eq!(
            Tps::fit(&tetra, &tetra[..3], 0.0),
            Err(TpsError::CountMismatch { n_source: 4, n_target: 3 })
        );
        let mut nan = tetra.clone();
        nan[2].y = f64::NAN;
        assert_eq!(Tps::fit(&nan, &tetra, 0.0), Err(TpsError::NonFinite { index: 2 }));
        assert_eq!(Tps::fit(&tetra, &nan, 0.0), Err(TpsError::NonFinite { index: 2 }));
        let mut inf = tetra.clone();
        inf[0].x = f64::INFINITY;
        assert_eq!(Tps::fit(&inf, &tetra, 0.0), Err(TpsError::NonFinite { index: 0 }));
        assert_eq!(
            Tps::fit(&tetra, &tetra, -1.0),
            Err(TpsError::InvalidRegularisation { value: -1.0 })
        );
        assert!(matches!(
            Tps::fit(&tetra, &tetra, f64::NAN),
            Err(TpsError::InvalidRegularisation { .. })
        ));
        // Duplicates, on either side.
        let mut dup = tetra.clone();
        dup.push(tetra[1]);
        let mut dup_target = tetra.clone();
        dup_target.push(Point3d::new(1.0, 1.0, 1.0));
        assert_eq!(
            Tps::fit(&dup, &dup_target, 0.0),
            Err(TpsError::Coincident { side: Side::Source, first: 1, second: 4 })
        );
        assert_eq!(coincident_pairs(&dup), vec![(1, 4)]);
        assert!(coincident_pairs(&tetra).is_empty());
        // Coincident targets are a warp that closes a gap, not a degenerate system.
        let closing = Tps::fit(&dup_target, &dup, 0.0).expect("distinct source points");
        let (a, b) = (closing.apply(dup_target[1]), closing.apply(dup_target[4]));
        assert!((a - b).norm() < 1e-9 && (a - dup[1]).norm() < 1e-9, "{a} {b}");
        let huge: Vec<Point3d> = tetra.iter().map(|p| Point3d::from(p.coords * 1e200)).collect();
        assert_eq!(Tps::fit(&huge, &tetra, 0.0), Err(TpsError::Singular));
        let same = vec![Point3d::new(1.0, 1.0, 1.0); 5];
        assert!(matches!(Tps::fit(&same, &dup_target, 0.0), Err(TpsError::Coincident { .. })));
        // Coplanar and collinear sets.
        let plane: Vec<Point3d> =
            (0..9).map(|i| Point3d::new(f64::from(i % 3), f64::from(i / 3), 2.0)).collect();
        let mut rng = Lcg::new(1);
        let cloud = random_cloud(&mut rng, 9, 1.0);
        assert_eq!(Tps::fit(&plane, &cloud, 0.0), Err(TpsError::Coplanar { side: Side::Source }));
        assert_eq!(Tps::fit(&cloud, &plane, 0.0), Err(TpsError::Coplanar { side: Side::Target }));
        let line: Vec<Point3d> = (0..6).map(|i| Point3d::new(f64::from(i), 0.0, 0.0)).collect();
        assert_eq!(
            Tps::fit(&line, &cloud[..6], 0.0),
            Err(TpsError::Coplanar { side: Side::Source })
        );
        // Nearly coplanar (thickness 1e-5 of the extent) is still rejected.
        let mut thin = plane.clone();
        thin[4].z += 1e-5;
        assert_eq!(Tps::fit(&thin, &cloud, 0.0), Err(TpsError::Coplanar { side: Side::Source }));
    }

    #[test]
    fn apply_all_matches_apply() {
        let mut rng = Lcg::new(17);
        let source = random_cloud(&mut rng, 25, 1.0);
        let target: Vec<Point3d> = source.iter().map(bend).collect();
        let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
        let points: Vec<Point3> = (0..100).map(|_| rng.point_in_cube(1.0)).collect();
        let mapped = tps.apply_all(&points);
        for (p, m) in points.iter().zip(&mapped) {
            assert_eq!(*m, to_f32(&tps.apply(to_f64(p))));
        }
    }

    #[test]
    fn solve_timing_smoke() {
        // A timing print for a mid-sized system; release-build timings for 500/1000/2000
        // centres are in the crate report (the dev profile does not optimise this crate).
        let mut rng = Lcg::new(99);
        let source = random_cloud(&mut rng, 200, 1.0);
        let target: Vec<Point3d> = source.iter().map(bend).collect();
        let start = std::time::Instant::now();
        let tps = Tps::fit(&source, &target, 0.0).expect("well-posed");
        println!("tps: fitted {} centres in {:?}", tps.n_centres(), start.elapsed());
        assert!(max_residual(&tps) < 1e-9);
    }
}
