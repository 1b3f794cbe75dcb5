//! Barycentric interpolation of per-vertex attributes, and skin-weight blending with
//! pruning and renormalisation (§5.5–5.6.1 of the paper: a target vertex takes the
//! attributes of its closest point on the stuck source surface).
//!
//! Conventions:
//! - attributes are flat `f32` arrays with `components` values per vertex (3 for a
//!   normal, 4 for a tangent or colour, …); `values[v * components + k]` is component `k`
//!   of vertex `v`;
//! - barycentrics `[u, v, w]` weight the triangle's corners in index order (as in
//!   [`SurfacePoint`](crate::geometry::closest::SurfacePoint)): `x = u·x_a + v·x_b + w·x_c`;
//! - discrete attributes (labels, region ids) are not blended: they take the value of
//!   [`nearest_corner`];
//! - skin weights are lists of `(joint, weight)`. Blending sums `bary_k · weight` per
//!   joint over the three corners in a fixed-capacity [`WeightScratch`] (no heap
//!   allocation per vertex), keeps the `k` largest and renormalises to sum 1.
//!
//! Invariants after [`interpolate_weights`] returns [`WeightOutcome::Normalised`]: at most
//! `max_influences` entries, every weight `> 0`, distinct joints, ordered by decreasing
//! weight (ties by increasing joint), sum 1 within `f32` rounding.

/// Why an attribute could not be interpolated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InterpError {
    #[error("an attribute needs at least one component")]
    NoComponents,
    #[error("attribute has {len} values, which is not a multiple of {components} components")]
    Shape { len: usize, components: usize },
    #[error("corner vertex {vertex_idx} is past the {n_vertices} attribute entries")]
    IndexOutOfRange { vertex_idx: u32, n_vertices: usize },
    #[error("output has room for {found} components, expected {expected}")]
    OutputLength { expected: usize, found: usize },
}

/// Interpolates one vertex attribute at barycentrics `bary` of triangle `tri`, writing
/// `components` values into `out`: `out[k] = Σ_c bary[c] · values[tri[c] · components + k]`.
///
/// For arrays whose shape is guaranteed by a validated owner (a rig's per-vertex
/// attribute with a triangle of the same skin); [`try_interpolate`] checks instead.
///
/// # Panics
/// If `out.len() != components` or a corner has no entry in `values` (a broken caller
/// invariant, not a data error).
///
/// ```
/// use rigtransfer::geometry::interp::interpolate;
/// // Two components per vertex, three vertices.
/// let values = [0.0, 10.0, 1.0, 20.0, 2.0, 30.0];
/// let mut out = [0.0; 2];
/// interpolate(&values, 2, [0, 1, 2], [0.5, 0.25, 0.25], &mut out);
/// assert_eq!(out, [0.75, 17.5]);
/// ```
#[inline]
#[expect(
    clippy::suboptimal_flops,
    reason = "mul_add is a libm call on the baseline x86-64 target; this runs per vertex and component"
)]
pub fn interpolate(
    values: &[f32],
    components: usize,
    tri: [u32; 3],
    bary: [f32; 3],
    out: &mut [f32],
) {
    assert_eq!(out.len(), components, "output slice must hold one attribute value");
    let row = |v: u32| &values[v as usize * components..(v as usize + 1) * components];
    let (ra, rb, rc) = (row(tri[0]), row(tri[1]), row(tri[2]));
    for (k, o) in out.iter_mut().enumerate() {
        *o = bary[0] * ra[k] + bary[1] * rb[k] + bary[2] * rc[k];
    }
}

/// [`interpolate`] with every shape checked first.
///
/// # Errors
/// [`InterpError::NoComponents`], [`InterpError::Shape`] if `values.len()` is not a
/// multiple of `components`, [`InterpError::OutputLength`] if `out.len() != components`,
/// and [`InterpError::IndexOutOfRange`] if a corner has no entry.
///
/// ```
/// use rigtransfer::geometry::interp::{InterpError, try_interpolate};
/// let values = [1.0, 2.0, 3.0];
/// let mut out = [0.0; 1];
/// try_interpolate(&values, 1, [0, 1, 2], [0.0, 0.5, 0.5], &mut out).expect("in range");
/// assert_eq!(out, [2.5]);
/// assert_eq!(
///     try_interpolate(&values, 1, [0, 1, 3], [0.0, 0.5, 0.5], &mut out),
///     Err(InterpError::IndexOutOfRange { vertex_idx: 3, n_vertices: 3 })
/// );
/// ```
pub fn try_interpolate(
    values: &[f32],
    components: usize,
    tri: [u32; 3],
    bary: [f32; 3],
    out: &mut [f32],
) -> Result<(), InterpError> {
    if components == 0 {
        return Err(InterpError::NoComponents);
    }
    if !values.len().is_multiple_of(components) {
        return Err(InterpError::Shape { len: values.len(), components });
    }
    if out.len() != components {
        return Err(InterpError::OutputLength { expected: components, found: out.len() });
    }
    let n_vertices = values.len() / components;
    if let Some(&vertex_idx) = tri.iter().find(|&&v| v as usize >= n_vertices) {
        return Err(InterpError::IndexOutOfRange { vertex_idx, n_vertices });
    }
    interpolate(values, components, tri, bary, out);
    Ok(())
}

/// The corner (0, 1 or 2) with the largest barycentric weight; ties, and NaN weights, go
/// to the lowest corner. Used for discrete attributes such as region labels.
///
/// ```
/// use rigtransfer::geometry::interp::nearest_corner;
/// assert_eq!(nearest_corner([0.2, 0.5, 0.3]), 1);
/// assert_eq!(nearest_corner([0.4, 0.2, 0.4]), 0);
/// ```
#[must_use]
pub fn nearest_corner(bary: [f32; 3]) -> usize {
    let mut best = 0;
    for k in 1..3 {
        if bary[k] > bary[best] {
            best = k;
        }
    }
    best
}

/// Most distinct joints a [`WeightScratch`] holds: three corners of up to eight
/// influences each.
pub const MAX_SCRATCH_INFLUENCES: usize = 24;

/// A fixed-capacity accumulator of `(joint, weight)` pairs, kept on the stack.
///
/// When more than [`MAX_SCRATCH_INFLUENCES`] distinct joints arrive, the smallest entry is
/// evicted (or the newcomer dropped, if it is smaller) and [`WeightScratch::n_dropped`]
/// counts it, so a caller can report the loss.
#[derive(Debug, Clone, Copy)]
pub struct WeightScratch {
    joints: [u16; MAX_SCRATCH_INFLUENCES],
    weights: [f32; MAX_SCRATCH_INFLUENCES],
    len: usize,
    /// Contributions lost to the capacity limit since the last clear.
    n_dropped: usize,
    /// Contributions ignored because they were not finite or not positive.
    n_ignored: usize,
}

impl Default for WeightScratch {
    fn default() -> Self {
        Self::new()
    }
}

/// The result of renormalising blended weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightOutcome {
    /// The weights sum to 1.
    Normalised,
    /// Every weight was zero: the scratch is left empty (all-zero), for the caller to
    /// report or fill.
    AllZero,
}

impl WeightScratch {
    /// An empty scratch.
    #[must_use]
    pub const fn new() -> Self {
        Self {
            joints: [0; MAX_SCRATCH_INFLUENCES],
            weights: [0.0; MAX_SCRATCH_INFLUENCES],
            len: 0,
            n_dropped: 0,
            n_ignored: 0,
        }
    }

    /// Empties the scratch and its counters.
    pub fn clear(&mut self) {
        self.len = 0;
        self.n_dropped = 0;
        self.n_ignored = 0;
    }

    /// Number of entries.
    #[must_use]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no entries.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The joints of the entries.
    #[must_use]
    pub fn joints(&self) -> &[u16] {
        &self.joints[..self.len]
    }

    /// The weights of the entries (same order as [`WeightScratch::joints`]).
    #[must_use]
    pub fn weights(&self) -> &[f32] {
        &self.weights[..self.len]
    }

    /// The entries as `(joint, weight)` pairs.
    pub fn iter(&self) -> impl Iterator<Item = (u16, f32)> + '_ {
        self.joints().iter().copied().zip(self.weights().iter().copied())
    }

    /// Contributions lost to the capacity limit since the last clear.
    #[must_use]
    pub fn n_dropped(&self) -> usize {
        self.n_dropped
    }

    /// Contributions ignored (not finite, or not positive) since the last clear.
    #[must_use]
    pub fn n_ignored(&self) -> usize {
        self.n_ignored
    }

    /// Adds `weight` to `joint`'s entry. Non-finite and non-positive weights are ignored
    /// (and counted by [`WeightScratch::n_ignored`]).
    pub fn add(&mut self, joint: u16, weight: f32) {
        if !(weight.is_finite() && weight > 0.0) {
            self.n_ignored += 1;
            return;
        }
        if let Some(i) = self.joints().iter().position(|&j| j == joint) {
            self.weights[i] += weight;
            return;
        }
        if self.len < MAX_SCRATCH_INFLUENCES {
            self.joints[self.len] = joint;
            self.weights[self.len] = weight;
            self.len += 1;
            return;
        }
        self.n_dropped += 1;
        let (smallest, &min) = self
            .weights
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .unwrap_or((0, &f32::INFINITY));
        if weight > min {
            self.joints[smallest] = joint;
            self.weights[smallest] = weight;
        }
    }

    /// Adds one corner's influences scaled by its barycentric weight.
    pub fn add_scaled(&mut self, influences: &[(u16, f32)], scale: f32) {
        for &(joint, weight) in influences {
            self.add(joint, weight * scale);
        }
    }

    /// Orders the entries by decreasing weight (ties by increasing joint) and keeps the
    /// first `k`.
    pub fn keep_largest(&mut self, k: usize) {
        // Insertion sort: at most 24 entries, no allocation, deterministic.
        for i in 1..self.len {
            let mut j = i;
            while j > 0 && self.before(j, j - 1) {
                self.joints.swap(j, j - 1);
                self.weights.swap(j, j - 1);
                j -= 1;
            }
        }
        self.len = self.len.min(k);
    }

    /// Whether entry `a` sorts before entry `b`.
    fn before(&self, a: usize, b: usize) -> bool {
        let (wa, wb) = (self.weights[a], self.weights[b]);
        wa > wb || (wa == wb && self.joints[a] < self.joints[b])
    }

    /// Scales the weights to sum 1. If they are all zero (or there are none) the scratch is
    /// emptied and [`WeightOutcome::AllZero`] reported.
    pub fn normalise(&mut self) -> WeightOutcome {
        let max = self.weights().iter().copied().fold(0.0f32, f32::max);
        // `max` folds from 0 with `f32::max`, so it is never NaN.
        if max <= 0.0 {
            self.len = 0;
            return WeightOutcome::AllZero;
        }
        // Dividing by the maximum first keeps the sum finite (and ≥ 1) for any finite input.
        let sum: f32 = self.weights().iter().map(|w| w / max).sum();
        for w in &mut self.weights[..self.len] {
            *w = (*w / max) / sum;
        }
        WeightOutcome::Normalised
    }
}

/// Blends the skin weights of a triangle's three corners at `bary` into `scratch`, keeps
/// the `max_influences` largest and renormalises.
///
/// `scratch` is cleared first; read the result with [`WeightScratch::iter`]. Check
/// [`WeightScratch::n_dropped`] if corners may carry more than
/// [`MAX_SCRATCH_INFLUENCES`] distinct joints together.
///
/// ```
/// use rigtransfer::geometry::interp::{WeightOutcome, WeightScratch, interpolate_weights};
/// let a = [(0u16, 1.0f32)];
/// let b = [(0u16, 0.5), (1, 0.5)];
/// let c = [(2u16, 1.0)];
/// let mut scratch = WeightScratch::new();
/// let outcome = interpolate_weights([&a, &b, &c], [0.5, 0.4, 0.1], 2, &mut scratch);
/// assert_eq!(outcome, WeightOutcome::Normalised);
/// // Joint 0: 0.5 + 0.2 = 0.7, joint 1: 0.2, joint 2: 0.1 (pruned), renormalised.
/// let got: Vec<(u16, f32)> = scratch.iter().collect();
/// assert_eq!(got.len(), 2);
/// assert_eq!(got[0].0, 0);
/// assert!((got[0].1 - 0.7 / 0.9).abs() < 1e-6 && (got[1].1 - 0.2 / 0.9).abs() < 1e-6);
/// ```
pub fn interpolate_weights(
    corners: [&[(u16, f32)]; 3],
    bary: [f32; 3],
    max_influences: usize,
    scratch: &mut WeightScratch,
) -> WeightOutcome {
    scratch.clear();
    for (influences, &b) in corners.iter().zip(&bary) {
        scratch.add_scaled(influences, b);
    }
    scratch.keep_largest(max_influences);
    scratch.normalise()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::Lcg;

    #[test]
    fn interpolate_hand_computed_and_errors() {
        let values = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
        let mut out = [0.0; 3];
        interpolate(&values, 3, [2, 0, 1], [1.0, 0.0, 0.0], &mut out);
        assert_eq!(out, [7.0, 8.0, 9.0]);
        try_interpolate(&values, 3, [0, 1, 2], [0.2, 0.3, 0.5], &mut out).expect("in range");
        for (o, e) in out.iter().zip([4.9, 5.9, 6.9]) {
            assert!((o - e).abs() < 1e-5);
        }
        assert_eq!(
            try_interpolate(&values, 3, [0, 1, 3], [0.2, 0.3, 0.5], &mut out),
            Err(InterpError::IndexOutOfRange { vertex_idx: 3, n_vertices: 3 })
        );
        assert_eq!(
            try_interpolate(&values, 2, [0, 1, 2], [0.2, 0.3, 0.5], &mut out),
            Err(InterpError::Shape { len: 9, components: 2 })
        );
        assert_eq!(
            try_interpolate(&values, 3, [0, 1, 2], [0.2, 0.3, 0.5], &mut out[..2]),
            Err(InterpError::OutputLength { expected: 3, found: 2 })
        );
        assert_eq!(
            try_interpolate(&[], 0, [0, 0, 0], [1.0, 0.0, 0.0], &mut []),
            Err(InterpError::NoComponents)
        );
        assert!(try_interpolate(&[], 1, [0, 0, 0], [1.0, 0.0, 0.0], &mut out[..1]).is_err());
    }

    #[test]
    fn nearest_corner_ties_and_nan() {
        assert_eq!(nearest_corner([0.0, 0.0, 1.0]), 2);
        assert_eq!(nearest_corner([1.0 / 3.0; 3]), 0);
        assert_eq!(nearest_corner([f32::NAN, 0.5, 0.2]), 0);
        assert_eq!(nearest_corner([0.2, f32::NAN, 0.5]), 2);
    }

    #[test]
    fn all_zero_weights_are_reported() {
        let zero = [(3u16, 0.0f32)];
        let mut scratch = WeightScratch::new();
        assert_eq!(
            interpolate_weights([&zero, &zero, &[]], [0.3, 0.3, 0.4], 4, &mut scratch),
            WeightOutcome::AllZero
        );
        assert!(scratch.is_empty());
        // NaN and negative weights are ignored, not propagated.
        let bad = [(1u16, f32::NAN), (2, -1.0), (4, f32::INFINITY)];
        let good = [(5u16, 2.0f32)];
        let outcome = interpolate_weights([&bad, &good, &bad], [0.2, 0.6, 0.2], 4, &mut scratch);
        assert_eq!(outcome, WeightOutcome::Normalised);
        assert_eq!(scratch.iter().collect::<Vec<_>>(), vec![(5, 1.0)]);
        assert_eq!(scratch.n_ignored(), 6);
    }

    #[test]
    fn overflow_keeps_the_largest_and_counts() {
        let mut scratch = WeightScratch::new();
        for j in 0..30u16 {
            scratch.add(j, f32::from(j) + 1.0);
        }
        assert_eq!(scratch.len(), MAX_SCRATCH_INFLUENCES);
        assert_eq!(scratch.n_dropped(), 6);
        scratch.keep_largest(4);
        assert_eq!(scratch.joints(), &[29, 28, 27, 26]);
    }

    #[test]
    fn keep_largest_orders_ties_by_joint() {
        let mut scratch = WeightScratch::new();
        for (j, w) in [(9u16, 0.25f32), (2, 0.25), (5, 0.5), (1, 0.25)] {
            scratch.add(j, w);
        }
        scratch.keep_largest(3);
        assert_eq!(scratch.joints(), &[5, 1, 2]);
        assert_eq!(scratch.normalise(), WeightOutcome::Normalised);
        assert!((scratch.weights().iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn property_blended_weights_are_normalised_and_pruned() {
        let mut rng = Lcg::new(42);
        let mut scratch = WeightScratch::new();
        for _ in 0..2000 {
            let mut corners: [Vec<(u16, f32)>; 3] = Default::default();
            for corner in &mut corners {
                let n = 1 + rng.below(8);
                let mut total = 0.0;
                for _ in 0..n {
                    let w = rng.unit();
                    total += w;
                    corner.push((rng.below(40) as u16, w));
                }
                // Normalised per vertex, as a valid skin is; duplicates within a corner
                // are allowed and simply add up.
                for (_, w) in corner.iter_mut() {
                    *w /= total.max(f32::MIN_POSITIVE);
                }
            }
            let (u, v) = (rng.unit(), rng.unit());
            let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
            let bary = [1.0 - u - v, u, v];
            let k = 1 + rng.below(8);
            let outcome =
                interpolate_weights([&corners[0], &corners[1], &corners[2]], bary, k, &mut scratch);
            if outcome == WeightOutcome::AllZero {
                assert!(scratch.is_empty());
                continue;
            }
            assert!(scratch.len() <= k);
            assert!(scratch.weights().iter().all(|&w| w > 0.0));
            assert!((scratch.weights().iter().sum::<f32>() - 1.0).abs() < 1e-5);
            let joints = scratch.joints();
            for (i, a) in joints.iter().enumerate() {
                assert!(!joints[i + 1..].contains(a), "distinct joints");
            }
            assert!(scratch.weights().windows(2).all(|w| w[0] >= w[1]), "sorted");
            assert_eq!(scratch.n_dropped(), 0);
        }
    }
}
