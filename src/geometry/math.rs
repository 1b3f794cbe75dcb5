//! Scalar and vector aliases, and the named tolerances of the geometry core.
//!
//! Conventions: right-handed, Y-up and metres as in glTF (the core itself is unit-free),
//! counter-clockwise front faces. Vertex data is stored in `f32`; linear systems are
//! solved and transforms composed in `f64`. This is the only module that names
//! `nalgebra` types directly; the rest of the crate uses these aliases.

/// Storage scalar for vertex data.
pub type Real = f32;
/// A point in storage precision.
pub type Point3 = nalgebra::Point3<f32>;
/// A vector in storage precision.
pub type Vector3 = nalgebra::Vector3<f32>;
/// A point in solve precision.
pub type Point3d = nalgebra::Point3<f64>;
/// A vector in solve precision.
pub type Vector3d = nalgebra::Vector3<f64>;
/// A 3×3 matrix in solve precision (the linear part of an affine map).
pub type Matrix3d = nalgebra::Matrix3<f64>;
/// A dense matrix in solve precision (linear systems such as the TPS fit).
pub type MatrixXd = nalgebra::DMatrix<f64>;
/// A homogeneous 4×4 transform in solve precision (node transforms, bind matrices).
pub type Matrix4d = nalgebra::Matrix4<f64>;
/// A unit quaternion in solve precision (node rotations).
pub type Quaternion = nalgebra::UnitQuaternion<f64>;

/// Converts a storage point to solve precision.
#[must_use]
pub fn to_f64(p: &Point3) -> Point3d {
    p.cast::<f64>()
}

/// Converts a solve-precision point to storage precision.
#[must_use]
pub fn to_f32(p: &Point3d) -> Point3 {
    p.cast::<f32>()
}

/// The length of the axis-aligned bounding box's diagonal of `points` (0 for none or one),
/// in their own precision.
///
/// ```
/// use rigtransfer::geometry::math::{Point3, bounding_diagonal};
/// let points = [Point3::new(0.0, 0.0, 0.0), Point3::new(3.0, 0.0, 0.0), Point3::new(1.0, 4.0, 0.0)];
/// assert_eq!(bounding_diagonal(&points), 5.0);
/// assert_eq!(bounding_diagonal::<f32>(&[]), 0.0);
/// ```
#[must_use]
pub fn bounding_diagonal<T: nalgebra::RealField + Copy>(points: &[nalgebra::Point3<T>]) -> T {
    let Some(first) = points.first() else { return T::zero() };
    let (lo, hi) = points[1..].iter().fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    (hi - lo).norm()
}

/// The centroid of `points` and their RMS distance from it, summed in solve precision
/// (the origin and 0 for none). The iterator is walked twice.
///
/// ```
/// use rigtransfer::geometry::math::{Point3d, centroid_and_radius};
/// let points = [Point3d::new(-1.0, 0.0, 0.0), Point3d::new(1.0, 0.0, 0.0)];
/// assert_eq!(centroid_and_radius(points), (Point3d::origin(), 1.0));
/// ```
#[must_use]
pub fn centroid_and_radius<I>(points: I) -> (Point3d, f64)
where
    I: IntoIterator<Item = Point3d>,
    I::IntoIter: Clone,
{
    let points = points.into_iter();
    let (sum, count) =
        points.clone().fold((Vector3d::zeros(), 0_usize), |(sum, n), p| (sum + p.coords, n + 1));
    let n = count.max(1) as f64;
    let centroid = Point3d::from(sum / n);
    let spread = points.map(|p| (p - centroid).norm_squared()).sum::<f64>();
    (centroid, (spread / n).sqrt())
}

/// Index of the point of `points` nearest `to` (`None` for no points): a scan, for a few
/// queries against a mesh without a tree.
///
/// ```
/// use rigtransfer::geometry::math::{Point3, nearest_point};
/// let points = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
/// assert_eq!(nearest_point(&points, &Point3::new(0.8, 0.1, 0.0)), Some(1));
/// assert_eq!(nearest_point(&[], &Point3::origin()), None);
/// ```
#[must_use]
pub fn nearest_point(points: &[Point3], to: &Point3) -> Option<usize> {
    points
        .iter()
        .map(|p| (p - to).norm_squared())
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// The median (upper middle element) of `values`, 0 when empty; reorders `values`.
///
/// ```
/// use rigtransfer::geometry::math::median;
/// assert_eq!(median(&mut [1.0, 100.0, 2.0, 3.0, 200.0]), 3.0);
/// assert_eq!(median(&mut []), 0.0);
/// ```
pub fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let middle = values.len() / 2;
    *values.select_nth_unstable_by(middle, f32::total_cmp).1
}

/// Largest absolute coordinate [`crate::geometry::mesh::TriMesh`] accepts.
///
/// Squared distances and squared cross products of edges stay far from `f32` overflow
/// below this bound (`(2·10⁸)⁴ ≈ 1.6·10³³ < 3.4·10³⁸`); a face model in metres is many
/// orders of magnitude smaller.
pub const MAX_COORDINATE_ABS: Real = 1.0e8;

/// A triangle is degenerate (zero area for the nearest-point query) when
/// `|ab × ac| ≤ DEGENERATE_TRIANGLE_REL · max_edge²`, i.e. when the sine of its largest
/// angle is below about this value. Such triangles are treated as their three edges.
pub const DEGENERATE_TRIANGLE_REL: Real = 1.0e-6;

/// Two landmarks coincide when they are closer than this times the RMS radius of their
/// point set.
pub const COINCIDENT_REL: f64 = 1.0e-6;

/// A landmark set is coplanar (cannot pin down a 3D affine map) when the smallest singular
/// value of its centred coordinates is below this times the largest.
pub const COPLANAR_REL: f64 = 1.0e-3;

/// A 3×3 matrix is rank-deficient for [`crate::geometry::smooth::polar_rotation`] when its
/// middle singular value is below this times the largest.
pub const RANK_REL: f64 = 1.0e-9;
