//! The similarity x ↦ s R x + t that maps one point set onto another best in the
//! least-squares sense (Umeyama 1991).
//!
//! With centroids ā, b̄ and the cross-covariance Σ = Σᵢ (bᵢ − b̄)(aᵢ − ā)ᵀ = U S Vᵀ:
//! R = U D Vᵀ with D = diag(1, 1, sign det(U Vᵀ)), so R is a rotation, never a reflection;
//! s = tr(D S) / Σᵢ |aᵢ − ā|²; t = b̄ − s R ā.
//!
//! With the rotation R given ([`fit_similarity_with_rotation`]): s = Σᵢ (bᵢ − b̄)·R(aᵢ − ā)
//! / Σᵢ |aᵢ − ā|² and t = b̄ − s R ā, the least-squares scale along R with the centroids
//! matched.

use crate::geometry::math::{Matrix3d, Point3d, Vector3d};

/// A similarity transform: uniform scale, rotation, translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Matrix3d,
    pub translation: Vector3d,
}

impl Similarity {
    /// s R p + t.
    #[must_use]
    pub fn apply(&self, p: &Point3d) -> Point3d {
        Point3d::from(self.rotation * p.coords * self.scale + self.translation)
    }

    /// R v (a direction: turned, not scaled).
    #[must_use]
    pub fn turn(&self, v: &Vector3d) -> Vector3d {
        self.rotation * v
    }

    /// The inverse map, p ↦ Rᵀ(p − t) / s (not finite for a zero scale, which no fit
    /// returns).
    ///
    /// ```
    /// use nalgebra::{Rotation3, Vector3};
    /// use rigtransfer::geometry::math::Point3d;
    /// use rigtransfer::geometry::procrustes::Similarity;
    /// let a = Similarity { scale: 2.0, rotation: Rotation3::from_euler_angles(0.1, 0.2, 0.3).into_inner(), translation: Vector3::new(1.0, 0.0, 0.0) };
    /// let p = Point3d::new(0.3, -0.4, 0.5);
    /// assert!((a.inverse().apply(&a.apply(&p)) - p).norm() < 1e-12);
    /// ```
    #[must_use]
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.transpose();
        Self {
            scale: 1.0 / self.scale,
            rotation,
            translation: -(rotation * self.translation) / self.scale,
        }
    }

    /// This similarity followed by `next`: `next.apply(self.apply(p))` for every p.
    ///
    /// ```
    /// use nalgebra::{Rotation3, Vector3};
    /// use rigtransfer::geometry::math::Point3d;
    /// use rigtransfer::geometry::procrustes::Similarity;
    /// let a = Similarity { scale: 2.0, rotation: Rotation3::from_euler_angles(0.1, 0.2, 0.3).into_inner(), translation: Vector3::new(1.0, 0.0, 0.0) };
    /// let b = Similarity { scale: 0.5, rotation: Rotation3::from_euler_angles(-0.3, 0.0, 0.7).into_inner(), translation: Vector3::new(0.0, 2.0, -1.0) };
    /// let p = Point3d::new(0.3, -0.4, 0.5);
    /// assert!((a.then(&b).apply(&p) - b.apply(&a.apply(&p))).norm() < 1e-12);
    /// ```
    #[must_use]
    pub fn then(&self, next: &Self) -> Self {
        Self {
            scale: next.scale * self.scale,
            rotation: next.rotation * self.rotation,
            translation: next.rotation * self.translation * next.scale + next.translation,
        }
    }
}

/// The least-squares similarity taking `from[i]` to `to[i]`, or `None` when there are
/// fewer than three pairs, the slices differ in length, or `from` has no extent.
#[must_use]
pub fn fit_similarity(from: &[Point3d], to: &[Point3d]) -> Option<Similarity> {
    if from.len() != to.len() || from.len() < 3 {
        return None;
    }
    let n = from.len() as f64;
    let (ca, cb) = (centroid(from), centroid(to));
    let mut cross = Matrix3d::zeros();
    let mut spread = 0.0;
    for (a, b) in from.iter().zip(to) {
        let (da, db) = (a.coords - ca, b.coords - cb);
        cross += db * da.transpose();
        spread += da.norm_squared();
    }
    if spread <= f64::EPSILON * n {
        return None;
    }
    let svd = cross.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let flip = if (u * v_t).determinant() < 0.0 { -1.0 } else { 1.0 };
    let d = Matrix3d::from_diagonal(&Vector3d::new(1.0, 1.0, flip));
    let rotation = u * d * v_t;
    let trace = svd.singular_values[0] + svd.singular_values[1] + flip * svd.singular_values[2];
    let scale = trace / spread;
    let translation = cb - rotation * ca * scale;
    Some(Similarity { scale, rotation, translation })
}

/// The least-squares similarity with the given `rotation` taking `from[i]` to `to[i]`
/// (module docs), or `None` when the slices are empty or differ in length, `from` has no
/// extent, or the scale is not positive.
#[must_use]
pub fn fit_similarity_with_rotation(
    from: &[Point3d],
    to: &[Point3d],
    rotation: &Matrix3d,
) -> Option<Similarity> {
    if from.is_empty() || from.len() != to.len() {
        return None;
    }
    let (ca, cb) = (centroid(from), centroid(to));
    let (along, spread) = from.iter().zip(to).fold((0.0, 0.0), |(along, spread), (a, b)| {
        let da = a.coords - ca;
        (along + (rotation * da).dot(&(b.coords - cb)), spread + da.norm_squared())
    });
    let scale = along / spread;
    (spread > 0.0 && scale.is_finite() && scale > 0.0).then(|| Similarity {
        scale,
        rotation: *rotation,
        translation: cb - rotation * ca * scale,
    })
}

/// The angle in degrees of the rotation taking `b` to `a`.
#[must_use]
pub fn angle_between(a: &Matrix3d, b: &Matrix3d) -> f64 {
    let cos = (((a * b.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees()
}

fn centroid(points: &[Point3d]) -> Vector3d {
    points.iter().fold(Vector3d::zeros(), |acc, p| acc + p.coords) / points.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn cloud() -> Vec<Point3d> {
        (0..40)
            .map(|i| {
                let t = f64::from(i);
                Point3d::new((t * 0.37).sin(), (t * 0.91).cos() * 2.0, t.mul_add(0.05, -1.0))
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_similarity_exactly() {
        let rotation = *Rotation3::from_axis_angle(&Vector3::y_axis(), 0.7).matrix()
            * *Rotation3::from_axis_angle(&Vector3::x_axis(), -0.3).matrix();
        let truth =
            Similarity { scale: 12.5, rotation, translation: Vector3d::new(3.0, -1.0, 8.0) };
        let from = cloud();
        let to: Vec<Point3d> = from.iter().map(|p| truth.apply(p)).collect();
        let fit = fit_similarity(&from, &to).expect("a spread cloud has a fit");
        assert!((fit.scale - 12.5).abs() < 1e-9, "{}", fit.scale);
        assert!((fit.rotation - rotation).norm() < 1e-9);
        assert!((fit.translation - truth.translation).norm() < 1e-8);
    }

    /// A similarity turning half a radian about z, scaling by 2, moving by (1, 2, 3).
    fn half_turned() -> Similarity {
        let rotation = *Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5).matrix();
        Similarity { scale: 2.0, rotation, translation: Vector3d::new(1.0, 2.0, 3.0) }
    }

    /// Points of a box corner and three arms, not coplanar.
    fn arms() -> Vec<Point3d> {
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [1.0, 1.0, 1.0]]
            .iter()
            .map(|&[x, y, z]| Point3d::new(x, y, z))
            .collect()
    }

    #[test]
    fn a_fit_with_the_right_rotation_recovers_the_scale_and_the_translation() {
        let sim = half_turned();
        let from = arms();
        let to: Vec<Point3d> = from.iter().map(|p| sim.apply(p)).collect();
        let fit = fit_similarity_with_rotation(&from, &to, &sim.rotation).expect("a fit");
        assert!((fit.scale - 2.0).abs() < 1e-12, "{}", fit.scale);
        assert!((fit.translation - sim.translation).norm() < 1e-12);
        assert!(
            (angle_between(&sim.rotation, &Matrix3d::identity()) - 0.5f64.to_degrees()).abs()
                < 1e-9
        );
    }

    #[test]
    fn a_fit_with_another_rotation_keeps_it_and_matches_the_centroids() {
        let sim = half_turned();
        let from = arms();
        let to: Vec<Point3d> = from.iter().map(|p| sim.apply(p)).collect();
        // The head turned 0.1 rad less than the object: the rotation given is kept, the
        // centroids still meet and the scale is what that rotation explains (cos 0.1 of it).
        let head = *Rotation3::from_axis_angle(&Vector3::z_axis(), 0.4).matrix();
        let fit = fit_similarity_with_rotation(&from, &to, &head).expect("a fit");
        assert_eq!(fit.rotation, head);
        let centre = |ps: &[Point3d]| ps.iter().map(|p| p.coords).sum::<Vector3d>() / 5.0;
        let moved: Vec<Point3d> = from.iter().map(|p| fit.apply(p)).collect();
        assert!((centre(&moved) - centre(&to)).norm() < 1e-12);
        assert!(fit.scale < 2.0 && fit.scale > 1.9, "{}", fit.scale);
        assert!(
            fit_similarity_with_rotation(&from[..1], &to[..1], &head).is_none(),
            "one point: no scale"
        );
    }

    #[test]
    fn a_mirrored_target_still_gets_a_rotation() {
        let from = cloud();
        let to: Vec<Point3d> = from.iter().map(|p| Point3d::new(-p.x, p.y, p.z)).collect();
        let fit = fit_similarity(&from, &to).expect("a spread cloud has a fit");
        assert!((fit.rotation.determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn too_few_or_coincident_points_have_no_fit() {
        let p = Point3d::new(1.0, 2.0, 3.0);
        assert!(fit_similarity(&[p, p], &[p, p]).is_none());
        assert!(fit_similarity(&[p, p, p], &[p, p, p]).is_none());
        assert!(fit_similarity(&cloud(), &cloud()[1..]).is_none());
    }
}
