//! Farthest-point sampling: a well-spread subset of a point cloud, used to pick the
//! kernel centres of a dense thin-plate spline from thousands of correspondences.
//!
//! Algorithm (Gonzalez 1985, the greedy 2-approximation of the k-centre problem; Eldar et
//! al. 1997 for its use in sampling): start at the point farthest from the centroid, then
//! repeatedly take the point whose distance to the chosen set is largest, keeping a
//! per-point "distance to the nearest chosen point" array updated with each new pick.
//! `O(n_points · n)` time, `O(n_points)` memory.
//!
//! Determinism: ties go to the lowest index, and the parallel arg-max reduces with that
//! same total order, so the result is the same for any thread count.

use rayon::prelude::*;

use crate::geometry::math::{Point3, Vector3d};

/// Work per rayon task in the distance update.
const CHUNK: usize = 4096;

/// Marks an already chosen point in the distance array (real distances are `≥ 0`).
const CHOSEN: f32 = -1.0;

/// Picks `n` distinct, well-spread indices into `points`, in the order they were chosen.
///
/// The first is the point farthest from the centroid; each next one is the point farthest
/// from all chosen so far (squared Euclidean distance, ties to the lowest index). If
/// `n ≥ points.len()` every index is returned in order. Non-finite points never panic:
/// they are treated as infinitely far and so picked early.
///
/// ```
/// use rigtransfer::geometry::math::Point3;
/// use rigtransfer::geometry::sampling::farthest_point_sample;
/// let points: Vec<Point3> = (0..11).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
/// // 0 and 10 are equally far from the centroid (5): the lower index wins; then the
/// // farthest from 0 is 10, then the midpoint 5.
/// assert_eq!(farthest_point_sample(&points, 3), vec![0, 10, 5]);
/// assert_eq!(farthest_point_sample(&points, 20).len(), 11);
/// ```
#[must_use]
pub fn farthest_point_sample(points: &[Point3], n: usize) -> Vec<usize> {
    let n_points = points.len();
    if n >= n_points {
        return (0..n_points).collect();
    }
    if n == 0 {
        return Vec::new();
    }
    let centroid = points.iter().fold(Vector3d::zeros(), |acc, p| acc + p.coords.cast::<f64>())
        / n_points as f64;
    let centroid = Point3::from(centroid.cast::<f32>());
    let mut dist: Vec<f32> = points.iter().map(|p| (p - centroid).norm_squared()).collect();
    let first = argmax(&dist).unwrap_or(0);

    let mut chosen = Vec::with_capacity(n);
    dist.fill(f32::INFINITY);
    let mut last = first;
    for _ in 1..n {
        chosen.push(last);
        dist[last] = CHOSEN;
        let from = points[last];
        last = dist
            .par_chunks_mut(CHUNK)
            .zip(points.par_chunks(CHUNK))
            .enumerate()
            .map(|(c, (d_chunk, p_chunk))| {
                update_distances(d_chunk, p_chunk, from);
                farthest_in(d_chunk).map(|(d, i)| (d, c * CHUNK + i))
            })
            .reduce(|| None, better)
            .map_or(0, |(_, i)| i);
    }
    chosen.push(last);
    chosen
}

/// Lowers each distance to `from`'s where that is nearer. Branch-free, so the loop
/// vectorises: a chosen point's [`CHOSEN`] (−1) is below every squared distance, and the
/// NaN squared distance of a non-finite point (or from one) is below nothing, so neither
/// changes what it meets.
#[inline]
fn update_distances(dist: &mut [f32], points: &[Point3], from: Point3) {
    for (d, p) in dist.iter_mut().zip(points) {
        let x = (p - from).norm_squared();
        *d = if x < *d { x } else { *d };
    }
}

/// The largest distance of a chunk and its first index, `None` when every point in it
/// is chosen. Distances are never NaN (they start infinite and only take smaller values),
/// so the first index holding the maximum is the order of `better`: larger first, lower
/// index on ties. The maximum is found over eight lanes (a vectorisable reduction), then
/// its first index.
#[inline]
fn farthest_in(dist: &[f32]) -> Option<(f32, usize)> {
    const LANES: usize = 8;
    let mut lanes = [CHOSEN; LANES];
    let blocks = dist.chunks_exact(LANES);
    let rest = blocks.remainder();
    for block in blocks {
        for (m, &d) in lanes.iter_mut().zip(block) {
            *m = if d > *m { d } else { *m };
        }
    }
    let mut max = rest.iter().fold(CHOSEN, |m, &d| if d > m { d } else { m });
    for m in lanes {
        max = if m > max { m } else { max };
    }
    if max == CHOSEN {
        return None;
    }
    dist.iter().position(|&d| d == max).map(|i| (max, i))
}

/// The better of two candidates: larger distance, then lower index. NaN distances rank
/// below every number. Associative and commutative, so the parallel reduction is
/// deterministic.
#[inline]
fn better(a: Option<(f32, usize)>, b: Option<(f32, usize)>) -> Option<(f32, usize)> {
    match (a, b) {
        (None, x) | (x, None) => x,
        (Some((da, ia)), Some((db, ib))) => {
            let (ka, kb) = (
                if da.is_nan() { f32::NEG_INFINITY } else { da },
                if db.is_nan() { f32::NEG_INFINITY } else { db },
            );
            if ka > kb || (ka == kb && ia < ib) { a } else { b }
        }
    }
}

/// Index of the largest value (lowest index among ties, NaN ranked lowest).
fn argmax(values: &[f32]) -> Option<usize> {
    values.iter().enumerate().fold(None, |best, (i, &d)| better(best, Some((d, i)))).map(|(_, i)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::{Lcg, icosphere};

    #[test]
    fn small_cases() {
        assert!(farthest_point_sample(&[], 3).is_empty());
        let one = [Point3::new(1.0, 2.0, 3.0)];
        assert_eq!(farthest_point_sample(&one, 1), vec![0]);
        assert_eq!(farthest_point_sample(&one, 0), Vec::<usize>::new());
        // A square's corners plus its centre: the centre comes last.
        let square = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.5, 0.5, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
        ];
        assert_eq!(farthest_point_sample(&square, 4), vec![0, 4, 1, 3]);
    }

    #[test]
    fn duplicates_and_non_finite_points_still_give_distinct_indices() {
        let mut points = vec![Point3::new(1.0, 1.0, 1.0); 10];
        points[3] = Point3::new(f32::NAN, 0.0, 0.0);
        points[7] = Point3::new(f32::INFINITY, 0.0, 0.0);
        let picked = farthest_point_sample(&points, 6);
        assert_eq!(picked.len(), 6);
        let mut sorted = picked.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 6, "distinct: {picked:?}");
        assert!(picked.iter().all(|&i| i < points.len()));
    }

    #[test]
    fn spread_and_thread_independent() {
        let mesh = icosphere(4);
        let points = mesh.positions();
        let picked = farthest_point_sample(points, 200);
        let single = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool")
            .install(|| farthest_point_sample(points, 200));
        assert_eq!(picked, single);
        // Covering radius: every point is near a sample (the unit sphere has area 4π; 200
        // samples of a good spread leave a covering radius around 0.2).
        let cover = points
            .iter()
            .map(|p| picked.iter().map(|&i| (p - points[i]).norm()).fold(f32::INFINITY, f32::min))
            .fold(0.0f32, f32::max);
        assert!(cover < 0.3, "covering radius {cover}");
        // Against random picks the spread is much better.
        let mut rng = Lcg::new(0);
        let random: Vec<usize> = (0..200).map(|_| rng.below(points.len())).collect();
        let min_gap = |idx: &[usize]| {
            let mut gap = f32::INFINITY;
            for (a, &i) in idx.iter().enumerate() {
                for &j in &idx[a + 1..] {
                    if i != j {
                        gap = gap.min((points[i] - points[j]).norm());
                    }
                }
            }
            gap
        };
        assert!(min_gap(&picked) > min_gap(&random));
    }

    /// The greedy rule written out point by point, for comparison.
    fn reference(points: &[Point3], n: usize) -> Vec<usize> {
        let centroid = points.iter().fold(Vector3d::zeros(), |a, p| a + p.coords.cast::<f64>())
            / points.len() as f64;
        let centroid = Point3::from(centroid.cast::<f32>());
        let far = |d: &[f32]| argmax(d).expect("points");
        let from_centroid: Vec<f32> =
            points.iter().map(|p| (p - centroid).norm_squared()).collect();
        let mut chosen = vec![far(&from_centroid)];
        let mut dist = vec![f32::INFINITY; points.len()];
        while chosen.len() < n {
            let last = points[*chosen.last().expect("one")];
            for (d, p) in dist.iter_mut().zip(points) {
                *d = d.min((p - last).norm_squared());
            }
            for &c in &chosen {
                dist[c] = CHOSEN;
            }
            chosen.push(far(&dist));
        }
        chosen
    }

    #[test]
    fn the_chunked_search_picks_what_the_greedy_rule_picks() {
        // More points than one chunk, on a coarse lattice so that many distances tie.
        let mut rng = Lcg::new(7);
        let lattice = |rng: &mut Lcg| (rng.below(40) as f32) * 0.25;
        let points: Vec<Point3> = (0..3 * CHUNK + 123)
            .map(|_| Point3::new(lattice(&mut rng), lattice(&mut rng), lattice(&mut rng)))
            .collect();
        assert_eq!(farthest_point_sample(&points, 60), reference(&points, 60));
    }
}
