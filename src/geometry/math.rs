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
