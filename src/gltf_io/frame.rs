//! Moving vertex data between a node's frame and the scene.
//!
//! Conventions: points use the full affine matrix, direction vectors (morph position
//! deltas, tangents) its linear part `L`, normals and normal deltas the inverse transpose
//! `L⁻ᵀ` (the cofactor matrix when `L` is singular). Normals are renormalised; deltas are
//! not, since they add to a normal before that normal is renormalised.
//!
//! The reader builds a [`Frame`] from a node's world matrix (local → scene); the writer
//! builds one from its inverse (scene → local), so the same code maps both ways.

use crate::geometry::math::{Matrix3d, Matrix4d, Point3, Vector3, Vector3d};

/// A vector whose length is within this of 1 counts as unit length.
pub(crate) const UNIT_TOLERANCE: f64 = 1e-6;

/// An affine map with the derived maps for vectors and normals.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Frame {
    matrix: Matrix4d,
    linear: Matrix3d,
    normal: Matrix3d,
    mirrors: bool,
    /// The linear part is exactly the identity (the usual case): vectors pass unchanged,
    /// which is what the f64 product gives them too, without the per-vertex work.
    identity_linear: bool,
    /// The whole map is exactly the identity: points pass unchanged too.
    identity: bool,
}

impl Frame {
    /// The frame of an affine matrix.
    pub fn new(matrix: &Matrix4d) -> Self {
        let linear: Matrix3d = matrix.fixed_view::<3, 3>(0, 0).into_owned();
        let normal = linear.try_inverse().map_or_else(|| cofactor(&linear), |inv| inv.transpose());
        Self {
            matrix: *matrix,
            linear,
            normal,
            mirrors: linear.determinant() < 0.0,
            identity_linear: linear == Matrix3d::identity(),
            identity: *matrix == Matrix4d::identity(),
        }
    }

    /// True when the map reverses orientation (negative determinant).
    pub fn mirrors(&self) -> bool {
        self.mirrors
    }

    pub fn point(&self, p: [f32; 3]) -> Point3 {
        if self.identity {
            return Point3::from(p);
        }
        let v = self.matrix
            * nalgebra::Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
        Point3::new(v.x as f32, v.y as f32, v.z as f32)
    }

    pub fn vector(&self, v: [f32; 3]) -> Vector3 {
        if self.identity_linear {
            return Vector3::from(v);
        }
        (self.linear * to_f64(v)).cast::<f32>()
    }

    /// A unit normal in the target frame; a zero normal stays zero. A result already of
    /// unit length within [`UNIT_TOLERANCE`] is not divided again, so that reading and
    /// writing the same normals is exact instead of drifting by an ulp each time.
    pub fn normal(&self, n: [f32; 3]) -> Vector3 {
        let m = self.normal * to_f64(n);
        let len = m.norm();
        if len == 0.0 || (len - 1.0).abs() <= UNIT_TOLERANCE {
            m.cast::<f32>()
        } else {
            (m / len).cast::<f32>()
        }
    }

    pub fn normal_delta(&self, d: [f32; 3]) -> Vector3 {
        if self.identity_linear {
            return Vector3::from(d);
        }
        (self.normal * to_f64(d)).cast::<f32>()
    }
}

fn to_f64(v: [f32; 3]) -> Vector3d {
    Vector3d::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))
}

/// The cofactor matrix `det(L)·L⁻ᵀ`, defined even when `L` is singular.
fn cofactor(l: &Matrix3d) -> Matrix3d {
    let (a, b, c) = (l.column(0), l.column(1), l.column(2));
    Matrix3d::from_columns(&[b.cross(&c), c.cross(&a), a.cross(&b)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_use_the_inverse_transpose() {
        // Non-uniform scale: a 45° normal must tilt towards the squashed axis.
        let m = Matrix4d::new_nonuniform_scaling(&Vector3d::new(2.0, 1.0, 1.0));
        let f = Frame::new(&m);
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let n = f.normal([s, s, 0.0]);
        let expected = Vector3::new(0.5, 1.0, 0.0).normalize();
        assert!((n - expected).norm() < 1e-6, "{n:?}");
        assert_eq!(f.point([1.0, 1.0, 1.0]), Point3::new(2.0, 1.0, 1.0));
        assert_eq!(f.vector([1.0, 1.0, 1.0]), Vector3::new(2.0, 1.0, 1.0));
    }

    #[test]
    fn frame_and_inverse_round_trip() {
        let m = Matrix4d::new_translation(&Vector3d::new(1.0, 2.0, 3.0))
            * Matrix4d::from_scaled_axis(Vector3d::new(0.3, -0.2, 0.9))
            * Matrix4d::new_nonuniform_scaling(&Vector3d::new(1.5, 0.5, 2.0));
        let there = Frame::new(&m);
        let back = Frame::new(&m.try_inverse().expect("invertible"));
        let p = back.point(there.point([0.1, 0.2, 0.3]).into());
        assert!((p - Point3::new(0.1, 0.2, 0.3)).norm() < 1e-6);
        let n = back.normal(there.normal([0.0, 0.6, 0.8]).into());
        assert!((n - Vector3::new(0.0, 0.6, 0.8)).norm() < 1e-6);
    }

    #[test]
    fn singular_frames_still_map_normals() {
        let m = Matrix4d::new_nonuniform_scaling(&Vector3d::new(1.0, 1.0, 0.0));
        let f = Frame::new(&m);
        assert_eq!(f.normal([0.0, 0.0, 1.0]), Vector3::new(0.0, 0.0, 1.0));
    }
}
