//! Stage `mirror_pivots` (option `pivot_mirror_share`, beyond the paper): the two eye
//! pivots evened out about the face's mirror plane.
//!
//! An eyeball turns about its joint, which the layers stage pins where the dense warp
//! puts it ([`crate::transfer::layers`]). The warp places each eye from the skin around
//! it, and the two estimates err partly apart, while faces are nearly symmetric: the
//! development identities' eyes sit 0.2–0.6 mm from mirror images of each other about
//! the plane their landmarks' left and right pairs define. Each pivot's target p moves
//! towards its partner's mirror image,
//!
//! ```text
//! p_L ← (1 − w/2) p_L + (w/2) M(p_R),   p_R ← (1 − w/2) p_R + (w/2) M(p_L)
//! ```
//!
//! with M the reflection in the target's mirror plane and w the share
//! (`pivot_mirror_share`, default ½): w = 1 makes the pair exactly symmetric, w = ½
//! keeps half of what the warp says of the identity's own asymmetry. The pair is the two
//! rigid layers pinned at a joint (the eyeballs); the source plane is the one that
//! reflects one pivot onto the other. Landmarks pair up where one, farther than
//! [`PAIR_MIN_SIDE`] of the pivots' distance from that plane, has its reflection within
//! [`PAIR_TOLERANCE`] of it of another on the other side: the jaw line, the outer brows
//! and eye corners and the lip corners (16 pairs of the ICT file's 68, 3 of dev_sparse's
//! 10). The midface (nose base, inner eye corners, the lips between their corners) is
//! left out: it is where identities are least symmetric, and near the plane a pair says
//! little of its tilt. The pairs' target positions give the target plane, its normal the
//! mean of their left-minus-right differences and its offset the mean of their
//! midpoints. With fewer than [`MIN_PAIRS`] pairs, a target plane that puts a pivot on
//! the wrong side, or any other number of pinned layers than two, nothing moves. The
//! eyeballs follow their pivots and, with `rigid_layer_joints`, so do the eye joints.
//!
//! Measured (w = ½, eye joints, mm; 2026-12-25): dev_units 0.510 → 0.426 (straight
//! 0.33), unseen_facemask 0.646 → 0.599, dev_sparse 1.195 → 1.136, noisy_perm05 0.794 →
//! 0.730, cropped_units 0.728 → 0.706, dev_permuted 0.899 → 0.898; the losses
//! dev_decimated and oblique 1.037 → 1.050, blend_pu12 0.491 → 0.509 and noisy_dec06
//! 1.737 → 1.787. Over 29 development, unseen and stress targets 10 better by more than
//! 1 %, 4 worse (mean 1.075 → 1.062), inner structures (the eyeballs) alike (mean 1.890 →
//! 1.889). With every pair, the midface's too, 8 better and 8 worse (dev_units 0.458,
//! noisy_dec06 1.855); with pairs beyond a quarter of the pivots' distance 9 and 5. w = 1
//! (exactly symmetric, measured on the output's joints) gains more on some (dev_units
//! 0.36) and loses more on nine (dev_decimated 1.07: that identity's eyes are 0.6 mm from
//! symmetric about its landmarks' plane).

use serde::Serialize;

use crate::geometry::math::{Point3, Point3d, Vector3d, to_f64};

/// How near (× the distance between the two pivots) a landmark's reflection must lie to
/// another landmark for the two to pair.
pub const PAIR_TOLERANCE: f64 = 0.05;

/// How far from the source plane (× the distance between the two pivots) a landmark must
/// lie to pair: the jaw line, the outer brows and eye corners, the lip corners.
pub const PAIR_MIN_SIDE: f64 = 0.4;

/// The fewest landmark pairs that define a target plane.
pub const MIN_PAIRS: usize = 3;

/// What stage `mirror_pivots` did.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct MirrorReport {
    /// `pivot_mirror_share`.
    pub share: f64,
    /// Landmark pairs that defined the target's plane (0: the stage did not run).
    pub landmark_pairs: usize,
    /// RMS distance of each pair's left landmark from its right one's reflection in the
    /// target plane, target units: how symmetric the landmarks are.
    pub pair_residual: f64,
    /// How far each pivot moved, target units, in the order of the influence objects.
    pub moved: Vec<f64>,
}

/// A mirror plane: the points x with `normal · x = offset`.
#[derive(Debug, Clone, Copy)]
struct Plane {
    normal: Vector3d,
    offset: f64,
}

impl Plane {
    fn side(&self, p: &Point3d) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }

    fn reflect(&self, p: &Point3d) -> Point3d {
        p - self.normal * (2.0 * self.side(p))
    }
}

/// Moves the targets of the two pinned pivots towards each other's reflection (module
/// docs). `pivots` holds each influence object's source pivot, `targets` where the dense
/// warp puts it (the same entries are `Some`), `landmarks` the source and target
/// landmark positions the warps used.
pub fn mirror_pivot_targets(
    pivots: &[Option<Point3d>],
    targets: &mut [Option<Point3d>],
    landmarks: (&[Point3], &[Point3]),
    share: f64,
) -> MirrorReport {
    let mut report = MirrorReport { share, ..MirrorReport::default() };
    if share <= 0.0 {
        return report;
    }
    let pinned: Vec<usize> = (0..pivots.len()).filter(|&k| pivots[k].is_some()).collect();
    let &[a, b] = pinned.as_slice() else {
        return report;
    };
    let (Some(from_a), Some(from_b), Some(to_a), Some(to_b)) =
        (pivots[a], pivots[b], targets[a], targets[b])
    else {
        return report;
    };
    let Some(source_plane) = bisector(&from_a, &from_b) else {
        return report;
    };
    let source: Vec<Point3d> = landmarks.0.iter().map(to_f64).collect();
    let target: Vec<Point3d> = landmarks.1.iter().map(to_f64).collect();
    let apart = (from_a - from_b).norm();
    let pairs =
        mirror_pairs(&source, &source_plane, (PAIR_MIN_SIDE * apart, PAIR_TOLERANCE * apart));
    if pairs.len() < MIN_PAIRS {
        return report;
    }
    let Some(plane) = fitted_plane(&target, &pairs) else {
        return report;
    };
    // The target plane must keep the pivots on the sides the source plane has them on.
    if plane.side(&to_a) * source_plane.side(&from_a) <= 0.0
        || plane.side(&to_b) * source_plane.side(&from_b) <= 0.0
    {
        return report;
    }
    let half = share / 2.0;
    let new_a = to_a + (plane.reflect(&to_b) - to_a) * half;
    let new_b = to_b + (plane.reflect(&to_a) - to_b) * half;
    targets[a] = Some(new_a);
    targets[b] = Some(new_b);
    report.landmark_pairs = pairs.len();
    report.pair_residual = (pairs
        .iter()
        .map(|&(l, r)| (plane.reflect(&target[r]) - target[l]).norm_squared())
        .sum::<f64>()
        / pairs.len() as f64)
        .sqrt();
    report.moved = vec![0.0; pivots.len()];
    report.moved[a] = (new_a - to_a).norm();
    report.moved[b] = (new_b - to_b).norm();
    report
}

/// The plane that reflects `a` onto `b` (`None` if they coincide); `a` is on its
/// positive side.
fn bisector(a: &Point3d, b: &Point3d) -> Option<Plane> {
    let normal = (a - b).try_normalize(f64::EPSILON)?;
    Some(Plane { normal, offset: normal.dot(&(a.coords + b.coords)) / 2.0 })
}

/// `(positive, negative)` landmark index pairs: each landmark farther than `min_side`
/// on the plane's positive side with the landmark on the other side nearest its
/// reflection, within `tolerance`.
fn mirror_pairs(
    points: &[Point3d],
    plane: &Plane,
    (min_side, tolerance): (f64, f64),
) -> Vec<(usize, usize)> {
    (0..points.len())
        .filter(|&i| plane.side(&points[i]) > min_side)
        .filter_map(|i| {
            let image = plane.reflect(&points[i]);
            let (j, distance) = (0..points.len())
                .filter(|&j| plane.side(&points[j]) < -min_side)
                .map(|j| (j, (points[j] - image).norm()))
                .min_by(|x, y| x.1.total_cmp(&y.1))?;
            (distance <= tolerance).then_some((i, j))
        })
        .collect()
}

/// The plane between the pairs' target positions: normal the mean of positive − negative,
/// offset the mean of their midpoints along it.
fn fitted_plane(points: &[Point3d], pairs: &[(usize, usize)]) -> Option<Plane> {
    let sum: Vector3d = pairs.iter().map(|&(l, r)| points[l] - points[r]).sum();
    let normal = sum.try_normalize(f64::EPSILON)?;
    let offset = pairs
        .iter()
        .map(|&(l, r)| normal.dot(&(points[l].coords + points[r].coords)) / 2.0)
        .sum::<f64>()
        / pairs.len() as f64;
    Some(Plane { normal, offset })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Landmarks in mirror pairs about x = 0 (and one on it), turned and moved as a
    /// target would be.
    fn landmarks() -> (Vec<Point3>, Vec<Point3>) {
        // Four pairs beyond 0.4 of the pivots' distance (5) from the plane, one nearer.
        let half =
            [(3.0, 1.0, 0.5), (2.5, -1.0, 1.0), (4.0, 0.0, -0.5), (3.5, 2.0, 0.8), (1.0, 1.5, 0.2)];
        let mut source = Vec::new();
        for &(x, y, z) in &half {
            source.push(Point3::new(x, y, z));
            source.push(Point3::new(-x, y, z));
        }
        source.push(Point3::new(0.0, -2.0, 1.5));
        let target = source.iter().map(|p| to_target(to_f64(p)).cast()).collect();
        (source, target)
    }

    /// The target's placement: turned, scaled 1.5 and moved.
    fn turn() -> nalgebra::Rotation3<f64> {
        nalgebra::Rotation3::from_euler_angles(0.1, 0.4, -0.2)
    }

    fn to_target(p: Point3d) -> Point3d {
        turn() * p * 1.5 + Vector3d::new(1.0, 2.0, 3.0)
    }

    #[test]
    fn an_uneven_pair_of_eyes_moves_halfway_to_symmetric_and_an_even_one_stays() {
        let (source, target) = landmarks();
        let (left, right) = (Point3d::new(2.5, 0.5, -1.0), Point3d::new(-2.5, 0.5, -1.0));
        let pivots = vec![None, Some(left), Some(right)];
        let even = vec![None, Some(to_target(left)), Some(to_target(right))];
        let mut targets = even.clone();
        let report = mirror_pivot_targets(&pivots, &mut targets, (&source, &target), 0.5);
        assert_eq!(report.landmark_pairs, 4, "the pair near the plane is left out");
        assert!(report.pair_residual < 1e-5, "{report:?}");
        assert_eq!(targets[0], None);
        for k in 1..3 {
            assert!(targets[k].zip(even[k]).is_some_and(|(m, e)| (m - e).norm() < 1e-5));
        }
        // The left eye 0.3 off its mirror place: both move by a quarter of it, and the
        // pair is then half as far from symmetric.
        let (to_left, to_right) =
            (to_target(left) + Vector3d::new(0.0, 0.3, 0.0), to_target(right));
        let uneven = vec![None, Some(to_left), Some(to_right)];
        let mut targets = uneven.clone();
        let report = mirror_pivot_targets(&pivots, &mut targets, (&source, &target), 0.5);
        assert_eq!(report.moved[0], 0.0);
        assert!((report.moved[1] - 0.075).abs() < 1e-4, "{report:?}");
        assert!((report.moved[2] - 0.075).abs() < 1e-4, "{report:?}");
        // The target's plane is the source's x = 0 carried by the target's placement.
        let normal = turn() * Vector3d::x();
        let plane = Plane { normal, offset: normal.dot(&to_target(Point3d::origin()).coords) };
        let asymmetry = |t: &[Option<Point3d>]| match (t[1], t[2]) {
            (Some(l), Some(r)) => (plane.reflect(&r) - l).norm(),
            _ => f64::INFINITY,
        };
        assert!((asymmetry(&targets) / asymmetry(&uneven) - 0.5).abs() < 1e-3);
        // Share 1: exactly symmetric.
        let mut full = uneven.clone();
        mirror_pivot_targets(&pivots, &mut full, (&source, &target), 1.0);
        assert!(asymmetry(&full) < 1e-5, "{}", asymmetry(&full));
    }

    #[test]
    fn without_two_pinned_layers_or_landmark_pairs_nothing_moves() {
        let (source, target) = landmarks();
        let one = vec![Some(Point3d::new(2.5, 0.5, -1.0)), None];
        let mut targets = vec![Some(Point3d::new(9.0, 9.0, 9.0)), None];
        let report = mirror_pivot_targets(&one, &mut targets, (&source, &target), 0.5);
        assert_eq!((report.landmark_pairs, targets[0]), (0, Some(Point3d::new(9.0, 9.0, 9.0))));
        // Two pivots, but only midline landmarks: no pairs.
        let pivots = vec![Some(Point3d::new(2.5, 0.5, -1.0)), Some(Point3d::new(-2.5, 0.5, -1.0))];
        let midline = vec![
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, -1.0, 1.0),
            Point3::new(0.0, 0.0, 2.0),
        ];
        let mut targets =
            vec![Some(Point3d::new(3.0, 0.0, 0.0)), Some(Point3d::new(-2.0, 0.0, 0.0))];
        let report = mirror_pivot_targets(&pivots, &mut targets, (&midline, &midline), 0.5);
        assert_eq!(report.landmark_pairs, 0);
        assert_eq!(targets[0], Some(Point3d::new(3.0, 0.0, 0.0)));
        // Share 0 is off.
        let report = mirror_pivot_targets(&pivots, &mut targets, (&source, &target), 0.0);
        assert_eq!(report.landmark_pairs, 0);
    }
}
