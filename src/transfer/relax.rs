//! Stage 4 (beyond the paper): `relax`, the stuck skin evened out over the target.
//!
//! STK (Eq. 4) moves every warped vertex straight to its closest target point. Where the
//! warp sits off the surface the feet of those projections bunch up on ridges and spread
//! out in hollows (the ear's folds, the nasolabial crease, the crown when the warp is a
//! little small), so the stuck skin slides sideways by an amount that changes from one
//! vertex to the next; every target vertex located on it inherits that slide. Relaxing
//! takes the stick's correction c = stuck − warped and, `relax_iterations` times,
//!
//! ```text
//! c ← umbrella(c), relax_smoothing_steps steps of λ = 1/2 over the source mesh
//! s_i = nearest target point to w_i + c_i          (trusted matches only, judged as in stk)
//! c_i = s_i − w_i
//! ```
//!
//! a projected gradient flow of the correction's Dirichlet energy ∑_edges |c_i − c_j|²
//! constrained to the target surface: the skin keeps the shape the refined warp gave it
//! and lies on the target with the least variation of its correction, so neighbouring
//! vertices slide together instead of each taking its own foot point. Untrusted vertices
//! (a cropped scan's missing part) move with their smoothed correction and stay off the
//! surface, as in `stk`.
//!
//! The nearest point is the global one (a BVH search bounded by the last foot point; in
//! the first round, by the stick's) in the first round, every `GLOBAL_ROUND_EVERY` (8)
//! rounds and in the last; the rounds between walk the target
//! from the last foot point to a local nearest point ([`crate::geometry::walk`]), a few
//! triangle tests per vertex instead of a tree search, since each round moves the points
//! by about 10⁻⁵ of the target's size. The walk never jumps to another sheet, which
//! suits a flow that should slide along the surface; the global rounds let a vertex
//! change sheets where the smoothed correction carries it nearer to another one.
//! Measured on the ICT targets: the same accuracy as a global search every round (corr
//! within 1 %), relax about half the time.
//!
//! Two additions make the flow go further in the same rounds without losing what is
//! known (both measured on the ten ICT targets, see docs/accuracy-notes.md):
//!
//! - Landmark pins (`relax_pin_landmarks`): the skin vertex nearest each source landmark
//!   is held at the target point nearest where the landmark warp puts it (the target
//!   landmark itself when the landmark lies on a vertex and the landmark TPS
//!   interpolates), so c_pin is fixed and the flow is a Dirichlet problem with the
//!   landmarks as boundary values. Without pins a longer flow slides the well-landmarked
//!   face away from its landmarks (face-region error on dev_decimated 0.77 → 0.84 mm
//!   from 40 to 160 rounds); with them it stays at 0.73–0.75.
//! - Heavy-ball momentum β (`relax_momentum`): each round smooths
//!   c + β (c − c_previous) instead of c, the projected-gradient form of Polyak's
//!   heavy ball; the flow has the same fixed points and gets about 1/(1 − β) times as
//!   far per round (β = 0.5 over 40 rounds matches 80 plain rounds to within 1 % on
//!   the ICT targets, for half the searches).
//!
//! - Border hold (`relax_hold_borders`): each round, a source border vertex (the neck
//!   cut, the eye and mouth openings) whose moved position has a trusted point on the
//!   target's border, by `refine`'s border test ([`BorderMatch`]: within the match
//!   distance, facing its way), is put on that point rather than on the nearest surface
//!   point, so the skin's border slides along the target's. Without it such a vertex
//!   fails the trust test (its nearest point is on the target's border: the test that
//!   keeps a cropped scan's missing part off its edge) and stays where the warp put it,
//!   up to a millimetre off the target's rim, while its neighbours slide. Measured
//!   (shape error, off → on): dev_decimated 0.0601 → 0.0574, cropped 0.0602 → 0.0577,
//!   units 0.0502 → 0.0494, facemask 0.0438 → 0.0430, corr 0.2–1.4 % lower on most
//!   targets; it costs inner structures 1.5–2.6 % (the muscle sheets beside the mouth,
//!   which follow the stuck skin), eye joints unchanged. The mouth's rim alone gives the
//!   same figures; the neck cut alone changes nothing.
//!
//! - Rest shape (`relax_rest_shape` = w, default ¼): smoothing c alone keeps the refined
//!   warp's ring shape, its umbrella offsets δ(w) (vertex minus its neighbours' mean),
//!   and a TPS fitted in space shears and stretches the skin along the surface wherever
//!   the landmarks and border pairs pull unevenly. Each round the flow instead smooths c
//!   towards the offsets `w (s_i R_i δ_i(rest) − δ_i(warped))`
//!   ([`smooth_vector_field_towards`]), with `s_i R_i` the similarity that best carries
//!   vertex i's rest one-ring onto the stuck skin's ([`crate::geometry::rings`]): the
//!   skin's offsets tend to `(1 − w) δ(warped) + w s R δ(rest)`, a step towards as
//!   similar as possible. Measured (off → on, shape error): dev_decimated 0.0574 →
//!   0.0555, dev_permuted 0.0382 → 0.0371, units 0.0494 → 0.0476, facemask 0.0430 →
//!   0.0413 (corr 0.645 → 0.625); dev_sparse's corr 5.92 → 6.00 is the one loss. More
//!   weight over-regularises (½: corr 0.903 → 0.927 on permuted): the identities have
//!   ring distortion of their own (0.069 on permuted's truth, more than the relaxed
//!   skin's 0.053).
//!
//! - Pin falloff (`relax_pin_falloff` = R rings, default 8): within R rings of a pin
//!   (counted over the source skin) each round keeps part of the correction from before
//!   its smoothing, `c_i ← c_i + a_h (smoothed_i − c_i)` with `a_h` rising linearly from
//!   ½ at the pin to 1 at ring R (`PinFalloff`; rings over the surface, so a seam's
//!   copies are damped alike, as every copy of a pinned vertex is pinned: copies share
//!   their neighbours and stay equal only if treated alike). It is a per-vertex step of
//!   the flow, not a new energy: where the target is smooth the fixed points are the
//!   same, and the 40 rounds, which stop well short of them (see [`rounds`]), go less far
//!   around the pins, where the given correspondence already holds the skin and the
//!   stick's foot points are nearest right. Measured (off → on, corr / shape): cropped
//!   1.185 / 0.0551 → 1.174 / 0.0545, facemask 0.625 / 0.0413 → 0.621 / 0.0408, decimated
//!   1.549 / 0.0555 → 1.545 / 0.0549, units 1.154 / 0.0476 → 1.152 / 0.0470, sparse shape
//!   0.1452 → 0.1425; permuted, dense, seams, remeshed and caricature12 lose up to 0.001
//!   mm and 0.0003 (a ¼ share at the pin or 16 rings doubles both the gains and those
//!   losses).
//!
//! - Adaptive rounds (`relax_adaptive_rounds`): the flow runs up to three times
//!   `relax_iterations` rounds when the landmarks leave the warp uncertain (see
//!   [`rounds`]): dev_sparse corr 6.00 → 5.68, caricature12 2.21 → 1.91.
//!
//! - Mean-value weights (`skin_laplacian`): every umbrella step and ring offset averages
//!   a vertex's neighbours by the weights of [`crate::geometry::laplacian`] instead of
//!   equally. The skin's edges run from 2 mm (lips, lids) to 10 mm (scalp), and with
//!   equal weights a correction linear in position is no fixed point where a ring's
//!   centroid is not its vertex, so what the flow keeps was the tessellation's as much as
//!   the surface's. Measured (uniform → mean value, shape): dev_decimated 0.0549 →
//!   0.0531, cropped 0.0545 → 0.0528, permuted 0.0374 → 0.0367 (corr 0.899 → 0.887),
//!   lower on all twelve ICT targets; corr within +0.2 % where it is not lower.
//!
//! The report gives how far the skin moved along the target (`shift`), the folds of
//! the stuck skin before and after, how many vertices were pinned and how many border
//! vertices were held in the last round, the pin falloff and the vertices within it, the
//! rest shape's weight, the weights used and the stuck skin's mean ring distortion
//! before and after.

use rayon::prelude::*;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::closest::SurfacePoint;
use crate::geometry::math::{Matrix3d, Point3, Vector3, nearest_point};
use crate::geometry::mesh::Adjacency;
use crate::geometry::mesh::TriMesh;
use crate::geometry::rings::{mean_ring_distortion, similar_rest_offsets, umbrella_offsets};
use crate::geometry::smooth::{smooth_vector_field_towards, smooth_vector_field_weighted};
use crate::geometry::walk::SurfaceWalk;
use crate::transfer::options::SkinLaplacian;
use crate::transfer::refine::{BorderMatch, MatchFilter, NearSegments, Verdict, skin_normals};
use crate::transfer::report::{RelaxReport, Summary};
use crate::transfer::stick::{Search, Stuck, count_folds, find_matches};
use crate::transfer::{Options, Report};

/// Umbrella step of the correction smoothing.
const RELAX_LAMBDA: f32 = 0.5;

/// The rest shape's ring fits ([`RestShape`]) are renewed every this many rounds: the
/// rings turn little from one round to the next (every round, every 2nd, 4th and 8th
/// gave the same figures on the ICT targets to within 0.4 %; every 4th costs a quarter).
const REST_SHAPE_EVERY: usize = 4;

/// How far (of the target's bounding-box diagonal) a held border vertex moves before its
/// candidate target border segments are listed again ([`NearSegments`]): a round moves
/// the skin by about 10⁻⁵ of the target's size, the whole flow by about 10⁻³.
const NEAR_SEGMENTS_MARGIN: f32 = 0.002;

/// Every this many rounds, and in the last, the matches are the global nearest points
/// (a BVH search); the rounds between walk the target from the last matches.
const GLOBAL_ROUND_EVERY: usize = 8;

/// Whether round `round` of `iterations` searches globally: the first (its points have
/// moved most from the stick's), every [`GLOBAL_ROUND_EVERY`]th, and the last.
fn is_global_round(round: usize, iterations: usize) -> bool {
    round == 0 || round + 1 == iterations || (round + 1).is_multiple_of(GLOBAL_ROUND_EVERY)
}

/// A skin vertex that `relax` holds at one target point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pin {
    pub vertex: usize,
    pub at: Point3,
}

/// What `relax` holds the skin to.
#[derive(Clone, Copy)]
pub struct Constraints<'a> {
    pub target_mesh: &'a TriMesh,
    /// The source skin's Laplacian weights (`skin_laplacian`,
    /// [`crate::geometry::laplacian`]); `None`: equal weights.
    pub skin_weights: Option<&'a [f32]>,
    /// The stick's match filter: untrusted matches leave a vertex off the surface.
    pub filter: Option<&'a MatchFilter<'a>>,
    pub pins: &'a [Pin],
    /// `relax_hold_borders`: the skin's border held on the target's.
    pub borders: Option<BorderHold<'a>>,
    /// The landmarks' median leave-one-out error in source edge lengths
    /// ([`crate::transfer::sparse::landmark_spread`]): how uncertain the warp the flow
    /// starts from is, which sets its length ([`rounds`]).
    pub landmark_spread: f64,
}

/// Landmark spread (source edges) above which `relax_adaptive_rounds` runs the flow
/// longer, and at which it runs it [`LONGEST_ROUNDS`] times as long: the ICT files with
/// 68 landmarks measure 0.2–0.25, twelve landmarks on a caricature 1.7, ten 3.6.
const SPREAD_LONGER_FROM: f64 = 0.5;
const SPREAD_LONGEST_AT: f64 = 1.5;
const LONGEST_ROUNDS: f64 = 3.0;

/// The rounds `relax` runs: `relax_iterations`, and with `relax_adaptive_rounds` up to
/// `LONGEST_ROUNDS` (3) times as many, rising linearly with the landmark spread from
/// `SPREAD_LONGER_FROM` (0.5) to `SPREAD_LONGEST_AT` (1.5). Few or uncertain landmarks
/// leave the warp off by centimetres where they are missing, and the flow has further to slide
/// (dev_sparse corr 6.00 / 5.75 / 5.68 / 5.64 mm at 40 / 80 / 120 / 200 rounds,
/// caricature12 2.21 / 2.01 / 1.91 / 1.90); a well-landmarked face is where 40 rounds
/// leave it best (80 rounds: shape 0.0555 → 0.0562 on dev_decimated, 0.0413 → 0.0423 on
/// facemask).
#[must_use]
pub fn rounds(options: &Options, landmark_spread: f64) -> usize {
    let base = options.relax_iterations;
    if !options.relax_adaptive_rounds || !landmark_spread.is_finite() {
        return base;
    }
    let ramp = ((landmark_spread - SPREAD_LONGER_FROM) / (SPREAD_LONGEST_AT - SPREAD_LONGER_FROM))
        .clamp(0.0, 1.0);
    (base as f64 * (LONGEST_ROUNDS - 1.0).mul_add(ramp, 1.0)).round() as usize
}

/// The border hold of `relax_hold_borders`: each round, a source border vertex whose
/// moved position has a trusted target border point (the `refine` stage's
/// [`BorderMatch`] test: near, facing its way) is put on that point instead of on the
/// nearest surface point, so the skin's border slides along the target's.
#[derive(Clone, Copy)]
pub struct BorderHold<'a> {
    pub matching: &'a BorderMatch,
    /// The match filter the border test takes its distance and angle bounds from.
    pub filter: &'a MatchFilter<'a>,
}

/// The pins of `relax_pin_landmarks`: the source skin vertex nearest each source landmark
/// (`landmarks`), held at the target point nearest to where the landmark warp put that
/// vertex (`landmark_warped`, per skin vertex). A vertex nearest two landmarks is pinned
/// once, by the first. On a seam every copy of the vertex is pinned to the same point
/// (copies share their neighbours, so one held alone would part from the others).
#[must_use]
pub fn landmark_pins(
    source_mesh: &TriMesh,
    landmarks: &[Point3],
    landmark_warped: &[Point3],
    target_mesh: &TriMesh,
    target_bvh: &MeshBvh,
) -> Vec<Pin> {
    // A scan of the skin per landmark (68 × 11k distances for ICT, 1 % of a transfer),
    // split over the pool.
    let nearest: Vec<Option<usize>> =
        landmarks.par_iter().map(|l| nearest_point(source_mesh.positions(), l)).collect();
    let mut pins: Vec<Pin> = Vec::with_capacity(landmarks.len());
    for vertex in nearest.into_iter().flatten().map(|v| source_mesh.representative(v)) {
        if pins.iter().any(|p| p.vertex == vertex) {
            continue;
        }
        let at = target_bvh.closest(target_mesh, landmark_warped[vertex]).point;
        pins.push(Pin { vertex, at });
    }
    if source_mesh.has_seams() {
        let mut held_at: Vec<Option<Point3>> = vec![None; source_mesh.n_vertices()];
        for pin in &pins {
            held_at[pin.vertex] = Some(pin.at);
        }
        let copies: Vec<Pin> = (0..source_mesh.n_vertices())
            .filter_map(|v| {
                let r = source_mesh.representative(v);
                let at = held_at[r].filter(|_| r != v)?;
                Some(Pin { vertex: v, at })
            })
            .collect();
        pins.extend(copies);
    }
    pins
}

/// Relaxes `stuck` in place (see the module docs).
pub fn relax(
    source_mesh: &TriMesh,
    warped: &[Point3],
    stuck: &mut Stuck,
    constraints: Constraints<'_>,
    options: &Options,
    report: &mut Report,
) {
    let iterations = rounds(options, constraints.landmark_spread);
    if iterations == 0 {
        return;
    }
    let Constraints { target_mesh, skin_weights: weights, filter, pins, borders, landmark_spread } =
        constraints;
    let folds_before = count_folds(source_mesh.triangles(), warped, &stuck.positions).0;
    let adjacency = source_mesh.vertex_adjacency();
    let start = stuck.positions.clone();
    let mut correction: Vec<Vector3> =
        stuck.positions.iter().zip(warped).map(|(s, w)| s - w).collect();
    // The last round's projected correction, for the momentum term.
    let mut previous = correction.clone();
    let momentum = options.relax_momentum;
    let mut moved = vec![Point3::origin(); warped.len()];
    let mut offsets_scratch = vec![Vector3::zeros(); warped.len()];
    let walk = SurfaceWalk::new(target_mesh);
    if (filter.is_some() || borders.is_some()) && stuck.judged_by.len() != warped.len() {
        // A stick made without the filter: judge by the warped skin all the same.
        stuck.judged_by = skin_normals(source_mesh, warped);
    }
    // The last matches on the target: each round's points move little, so the search
    // starts from them; the first round's from the stick's (a search bounded by them is
    // still the global one).
    let mut feet: Option<Vec<SurfacePoint>> =
        (stuck.hits.len() == warped.len()).then(|| std::mem::take(&mut stuck.hits));
    // Where each pinned vertex is held, by vertex, for the per-vertex pass.
    let mut pinned_at: Vec<Option<Point3>> =
        vec![None; if pins.is_empty() { 0 } else { warped.len() }];
    for pin in pins {
        pinned_at[pin.vertex] = Some(pin.at);
    }
    // This round's target border point of each held border vertex, by vertex.
    let mut on_border: Vec<Option<Point3>> =
        vec![None; if borders.is_some() { warped.len() } else { 0 }];
    let mut held = 0;
    // Each border vertex's candidate target border segments, kept across rounds.
    let mut near_segments = NearSegments::new(NEAR_SEGMENTS_MARGIN * target_mesh.diagonal());
    let mut rest_shape = RestShape::new(source_mesh, weights, warped, options.relax_rest_shape);
    let mut near_pins = PinFalloff::new(source_mesh, pins, options.relax_pin_falloff);
    // Round 0 fits every ring of the stuck skin by SVD, which is what the distortion
    // measure does: its mean is the figure (without the rest shape, measured here).
    let mut distortion_before = None;
    for round in 0..iterations {
        near_pins.remember(&correction);
        match &mut rest_shape {
            None => smooth_vector_field_weighted(
                adjacency,
                weights,
                &mut correction,
                options.relax_smoothing_steps,
                RELAX_LAMBDA,
            ),
            Some(shape) => {
                if round % REST_SHAPE_EVERY == 0 {
                    let fitted =
                        shape.offsets_at(adjacency, &stuck.positions, &mut offsets_scratch);
                    distortion_before.get_or_insert(fitted);
                }
                smooth_vector_field_towards(
                    adjacency,
                    weights,
                    &mut correction,
                    &offsets_scratch,
                    options.relax_smoothing_steps,
                    RELAX_LAMBDA,
                );
            }
        }
        near_pins.damp(&mut correction);
        for pin in pins {
            correction[pin.vertex] = pin.at - warped[pin.vertex];
        }
        moved.par_iter_mut().zip(warped).zip(&correction).for_each(|((m, w), c)| *m = w + c);
        let search = match &feet {
            None => Search::Fresh,
            Some(f) if is_global_round(round, iterations) => Search::Near(f),
            Some(f) => Search::Walk(&walk, f),
        };
        let hits = find_matches(&moved, target_mesh, &stuck.target_bvh, search);
        if let Some(hold) = borders {
            on_border.fill(None);
            let pairs =
                hold.matching.pairs_near(&moved, &stuck.judged_by, hold.filter, &mut near_segments);
            held = pairs.len();
            for (v, point) in pairs {
                on_border[v as usize] = Some(point);
            }
        }
        // One pass per vertex: the trust test, the new position (a pinned vertex at its
        // pin, a held border vertex on the target's border) and the momentum step.
        // Matches are judged by the warped skin's normals, as in `stk` (the same ones),
        // not by the moving skin's: the warp says which way each part of the face looks,
        // and it does not drift with the smoothed correction (measured neutral on the ten
        // ICT targets, corr within ±0.3 %).
        let judged_by = &stuck.judged_by;
        stuck
            .positions
            .par_iter_mut()
            .zip(correction.par_iter_mut().zip(previous.par_iter_mut()))
            .enumerate()
            .for_each(|(i, (s, (c, previous)))| {
                let hit = &hits[i];
                let trusted =
                    filter.is_none_or(|f| f.judge(&judged_by[i], hit) == Verdict::Trusted);
                let held_at = pinned_at
                    .get(i)
                    .copied()
                    .flatten()
                    .or_else(|| on_border.get(i).copied().flatten());
                *s = match held_at {
                    Some(at) => at,
                    None if trusted => hit.point,
                    None => moved[i],
                };
                let projected = *s - warped[i];
                *c = projected + (projected - *previous) * momentum;
                *previous = projected;
            });
        feet = Some(hits);
    }
    let shift: Vec<f64> =
        stuck.positions.iter().zip(&start).map(|(a, b)| f64::from((a - b).norm())).collect();
    report.relax = RelaxReport {
        iterations,
        smoothing_steps: options.relax_smoothing_steps,
        shift: Summary::of(&shift),
        folds_before,
        folds_after: count_folds(source_mesh.triangles(), warped, &stuck.positions).0,
        momentum,
        pinned: pins.len(),
        border_held: held,
        rest_shape: options.relax_rest_shape,
        laplacian: Some(if weights.is_some() {
            options.skin_laplacian
        } else {
            SkinLaplacian::Uniform
        }),
        pin_falloff: if pins.is_empty() { 0 } else { options.relax_pin_falloff },
        near_pins: near_pins.near.len(),
        landmark_spread,
        distortion_before: distortion_before
            .unwrap_or_else(|| mean_ring_distortion(adjacency, source_mesh.positions(), &start)),
        distortion_after: mean_ring_distortion(
            adjacency,
            source_mesh.positions(),
            &stuck.positions,
        ),
    };
}

/// Share of a round's smoothing that a pinned vertex's correction takes
/// (`relax_pin_falloff`); it rises linearly to all of it at the falloff's last ring.
const SMOOTHING_AT_PIN: f32 = 0.5;

/// The smoothing falloff around the landmark pins (`relax_pin_falloff` = R rings): a
/// vertex h < R rings from the nearest pin keeps `1 − a_h` of its correction from before
/// each round's smoothing, `a_h = SMOOTHING_AT_PIN + (1 − SMOOTHING_AT_PIN) h / R`.
struct PinFalloff {
    /// Each vertex within the falloff and its share `a_h` of the smoothing.
    near: Vec<(u32, f32)>,
    /// Their corrections before this round's smoothing.
    before: Vec<Vector3>,
}

impl PinFalloff {
    fn new(source_mesh: &TriMesh, pins: &[Pin], rings: usize) -> Self {
        let Some(last_ring) = rings.checked_sub(1).filter(|_| !pins.is_empty()) else {
            return Self { near: Vec::new(), before: Vec::new() };
        };
        let sources: Vec<usize> = pins.iter().map(|p| p.vertex).collect();
        let limit = u32::try_from(last_ring).unwrap_or(u32::MAX);
        // Over the surface: a seam's copies keep equal corrections (they share their
        // neighbours) only if they are damped alike.
        let near: Vec<(u32, f32)> = source_mesh
            .hops_within(&sources, limit)
            .into_iter()
            .map(|(v, h)| {
                let ramp = h as f32 / rings as f32;
                (v, (1.0 - SMOOTHING_AT_PIN).mul_add(ramp, SMOOTHING_AT_PIN))
            })
            .collect();
        let before = vec![Vector3::zeros(); near.len()];
        Self { near, before }
    }

    fn remember(&mut self, correction: &[Vector3]) {
        for (b, &(v, _)) in self.before.iter_mut().zip(&self.near) {
            *b = correction[v as usize];
        }
    }

    /// Takes back `1 − a_h` of each near vertex's smoothing.
    fn damp(&self, correction: &mut [Vector3]) {
        for (b, &(v, share)) in self.before.iter().zip(&self.near) {
            let c = &mut correction[v as usize];
            *c = b + (*c - b) * share;
        }
    }
}

/// The rest skin's share of the ring shape the flow keeps (`relax_rest_shape` = w > 0):
/// the correction c = x − warped is smoothed towards the umbrella offsets
/// `w (s R δ(rest) − δ(warped))`, so x's offsets tend to `(1 − w) δ(warped) + w s R δ(rest)`.
struct RestShape<'a> {
    weight: f32,
    rest: &'a [Point3],
    rest_offsets: Vec<Vector3>,
    warped_offsets: Vec<Vector3>,
    /// Each ring's last rotation, the next round's starting guess.
    rotations: Vec<Option<Matrix3d>>,
}

impl<'a> RestShape<'a> {
    fn new(
        source_mesh: &'a TriMesh,
        weights: Option<&[f32]>,
        warped: &[Point3],
        weight: f32,
    ) -> Option<Self> {
        if weight <= 0.0 {
            return None;
        }
        let adjacency = source_mesh.vertex_adjacency();
        let n = warped.len();
        let mut rest_offsets = vec![Vector3::zeros(); n];
        umbrella_offsets(adjacency, weights, source_mesh.positions(), &mut rest_offsets);
        let mut warped_offsets = vec![Vector3::zeros(); n];
        umbrella_offsets(adjacency, weights, warped, &mut warped_offsets);
        let rotations = vec![None; n];
        Some(Self {
            weight,
            rest: source_mesh.positions(),
            rest_offsets,
            warped_offsets,
            rotations,
        })
    }

    /// The correction's offsets for skin positions `at` (rings without a unique fit keep
    /// the warp's shape: offset 0), and the mean ring distortion of the fits.
    fn offsets_at(&mut self, adjacency: &Adjacency, at: &[Point3], out: &mut [Vector3]) -> f64 {
        let distortion = similar_rest_offsets(
            adjacency,
            self.rest,
            &self.rest_offsets,
            at,
            &self.warped_offsets,
            &mut self.rotations,
            out,
        );
        out.par_iter_mut().zip(&self.warped_offsets).for_each(|(o, w)| *o = (*o - w) * self.weight);
        distortion
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::face_grid;
    use crate::transfer::refine::ClosedBorder;
    use crate::transfer::stick::stick;

    /// A flat sheet held above a target folded into a sharp ridge along x = 1/2 (a tent,
    /// z = −|x − 1/2|): every warped vertex near the ridge has the ridge line as its
    /// closest point, so the stick piles them onto it.
    fn sheet_over_a_ridge() -> (TriMesh, Vec<Point3>, TriMesh) {
        let source = face_grid(24, 8);
        let warped: Vec<Point3> =
            source.positions().iter().map(|p| Point3::new(p.x, p.y, 0.05)).collect();
        let flat = face_grid(24, 8);
        let ridge: Vec<Point3> =
            flat.positions().iter().map(|p| Point3::new(p.x, p.y, -(p.x - 0.5).abs())).collect();
        let target = flat.with_positions(ridge).expect("finite");
        (source, warped, target)
    }

    fn on_the_ridge(positions: &[Point3]) -> usize {
        positions.iter().filter(|p| (p.x - 0.5).abs() < 1e-4).count()
    }

    /// [`sheet_over_a_ridge`] stuck onto the ridge, with the stick's report.
    fn stuck_over_a_ridge() -> (TriMesh, Vec<Point3>, TriMesh, Stuck, Report) {
        let (source, warped, target) = sheet_over_a_ridge();
        let mut report = Report::default();
        let stuck = stick(&source, &warped, &target, MeshBvh::build(&target), None, &mut report);
        (source, warped, target, stuck, report)
    }

    fn free(target: &TriMesh) -> Constraints<'_> {
        Constraints {
            target_mesh: target,
            skin_weights: None,
            filter: None,
            pins: &[],
            borders: None,
            landmark_spread: 0.0,
        }
    }

    /// A flat sheet held 0.2 above the top of a dome (z = −(x − ½)² − (y − ½)², cut from
    /// the same grid) and stuck onto it: each foot lies out from under its vertex, by more
    /// the further out it is, a correction that varies over the whole sheet.
    fn stuck_over_a_dome() -> (TriMesh, Vec<Point3>, TriMesh, Stuck) {
        let source = face_grid(24, 24);
        let warped: Vec<Point3> =
            source.positions().iter().map(|p| Point3::new(p.x, p.y, 0.2)).collect();
        let flat = face_grid(24, 24);
        let dome = |p: &Point3| {
            Point3::new(p.x, p.y, -Vector3::new(p.x - 0.5, p.y - 0.5, 0.0).norm_squared())
        };
        let target =
            flat.with_positions(flat.positions().iter().map(dome).collect()).expect("finite");
        let stuck =
            stick(&source, &warped, &target, MeshBvh::build(&target), None, &mut Report::default());
        (source, warped, target, stuck)
    }

    /// The correction's Dirichlet energy ∑_edges |c_i − c_j|² (what the flow lowers) on
    /// [`stuck_over_a_dome`] after `rounds` rounds with `momentum`.
    fn unevenness_after(rounds: usize, momentum: f32) -> f32 {
        let (source, warped, target, mut stuck) = stuck_over_a_dome();
        let options =
            Options { relax_iterations: rounds, relax_momentum: momentum, ..Options::default() };
        relax(&source, &warped, &mut stuck, free(&target), &options, &mut Report::default());
        let c: Vec<Vector3> = stuck.positions.iter().zip(&warped).map(|(s, w)| s - w).collect();
        let adjacency = source.vertex_adjacency();
        (0..c.len())
            .flat_map(|i| adjacency.neighbours(i).iter().map(move |&j| (i, j as usize)))
            .map(|(i, j)| (c[i] - c[j]).norm_squared())
            .sum()
    }

    #[test]
    fn relaxing_spreads_the_vertices_a_stick_piles_onto_a_ridge() {
        let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
        let piled = on_the_ridge(&stuck.positions);
        let options = Options::default();
        relax(&source, &warped, &mut stuck, free(&target), &options, &mut report);
        let left = on_the_ridge(&stuck.positions);
        // The 9 vertices on x = 1/2 belong there; the stick adds its neighbours' columns.
        assert!(piled >= 27, "the stick piles columns onto the ridge: {piled}");
        assert!(left < piled / 2, "relaxed: {left} of {piled} left on the ridge");
        // Still on the target surface.
        let bvh = MeshBvh::build(&target);
        let off =
            stuck.positions.iter().map(|p| bvh.closest(&target, *p).distance).fold(0.0, f32::max);
        assert!(off < 1e-5, "relaxed skin is {off} off the target");
        assert_eq!(report.relax.iterations, options.relax_iterations);
        assert!(report.relax.shift.mean > 0.0);
    }

    #[test]
    fn uncertain_landmarks_lengthen_the_flow_up_to_three_times() {
        let options = Options::default();
        assert_eq!(options.relax_iterations, 40);
        // 68 clean landmarks, 2 mm of noise on them, twelve on a caricature, ten.
        let at = |spread: f64| rounds(&options, spread);
        assert_eq!((at(0.2), at(0.5), at(1.0), at(1.7), at(3.6)), (40, 40, 80, 120, 120));
        assert_eq!(at(f64::NAN), 40);
        let fixed = Options { relax_adaptive_rounds: false, ..Options::default() };
        assert_eq!(rounds(&fixed, 3.6), 40);
        let off = Options { relax_iterations: 0, ..Options::default() };
        assert_eq!(rounds(&off, 3.6), 0);
        // The report gives the rounds run.
        let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
        let constraints = Constraints { landmark_spread: 1.0, ..free(&target) };
        relax(&source, &warped, &mut stuck, constraints, &options, &mut report);
        assert_eq!((report.relax.iterations, report.relax.landmark_spread), (80, 1.0));
    }

    #[test]
    fn zero_iterations_leave_the_stick_as_it_was() {
        let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
        let before = stuck.positions.clone();
        let options = Options { relax_iterations: 0, ..Options::default() };
        relax(&source, &warped, &mut stuck, free(&target), &options, &mut report);
        assert_eq!(stuck.positions, before);
        assert_eq!(report.relax, RelaxReport::default());
    }

    #[test]
    fn momentum_reaches_the_same_evenness_in_fewer_rounds() {
        let settled = unevenness_after(400, 0.0);
        assert!(
            (unevenness_after(400, 0.5) - settled).abs() < 1e-3 * settled,
            "both flows settle at the same fixed point"
        );
        let plain = unevenness_after(40, 0.0) - settled;
        let heavy = unevenness_after(40, 0.5) - settled;
        assert!(plain > 0.02 * settled, "40 plain rounds have not settled: {plain} to go");
        assert!(
            heavy < 0.5 * plain,
            "after 40 rounds {heavy} to go with momentum, {plain} without"
        );
    }

    #[test]
    fn a_pinned_vertex_stays_at_its_pin_and_draws_its_neighbours_along() {
        let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
        let free_run = {
            let (_, _, _, mut s, mut r) = stuck_over_a_ridge();
            relax(&source, &warped, &mut s, free(&target), &Options::default(), &mut r);
            s.positions
        };
        // Row 4, column 6 (x = 1/4), held 1/8 further out along the slope (x = 1/8).
        let vertex = 4 * 25 + 6;
        let at = Point3::new(0.125, 0.5, -0.375);
        let pins = [Pin { vertex, at }];
        let constraints = Constraints { pins: &pins, ..free(&target) };
        relax(&source, &warped, &mut stuck, constraints, &Options::default(), &mut report);
        assert_eq!(stuck.positions[vertex], at);
        assert_eq!(report.relax.pinned, 1);
        // The neighbour on the ridge side follows the pin outwards.
        let next = vertex + 1;
        let (pinned_x, free_x) = (stuck.positions[next].x, free_run[next].x);
        assert!(pinned_x < free_x - 0.02, "neighbour at x = {pinned_x}, {free_x} without the pin");
    }

    #[test]
    fn the_pin_falloff_keeps_more_of_the_stick_around_a_pin() {
        // Row 4, column 11 (x = 11/24), pinned where the stick put it, beside the ridge
        // the stick piles its neighbours onto.
        let vertex = 4 * 25 + 11;
        let run = |rings: usize| {
            let (source, warped, target, mut stuck, mut report) = stuck_over_a_ridge();
            let stuck_at = stuck.positions.clone();
            let pins = [Pin { vertex, at: stuck_at[vertex] }];
            // A short flow: the falloff slows it near the pins (its fixed points are the
            // same where the target is flat), and 40 rounds settle this small sheet.
            let options =
                Options { relax_pin_falloff: rings, relax_iterations: 2, ..Options::default() };
            let constraints = Constraints { pins: &pins, ..free(&target) };
            relax(&source, &warped, &mut stuck, constraints, &options, &mut report);
            let near = source.vertex_adjacency().hops_within(&[vertex], 2);
            let shift = near
                .iter()
                .map(|&(v, _)| (stuck.positions[v as usize] - stuck_at[v as usize]).norm())
                .sum::<f32>()
                / near.len() as f32;
            (shift, report.relax)
        };
        let (even, even_report) = run(0);
        let (damped, damped_report) = run(8);
        assert_eq!((even_report.pin_falloff, even_report.near_pins), (0, 0));
        let within = stuck_over_a_ridge().0.vertex_adjacency().hops_within(&[vertex], 7).len();
        assert_eq!((damped_report.pin_falloff, damped_report.near_pins), (8, within));
        assert!(even > 0.005, "the flow moves the pin's neighbours: {even}");
        assert!(damped < 0.8 * even, "two rings round the pin moved {damped}, {even} without");
    }

    #[test]
    fn landmark_pins_take_the_nearest_vertex_once_and_its_target_point() {
        let (source, warped, target) = sheet_over_a_ridge();
        let bvh = MeshBvh::build(&target);
        // Two landmarks nearest vertex 0 (the corner), one nearest vertex 26 (row 1, column 1).
        let landmarks = [
            Point3::new(0.01, 0.0, 0.0),
            Point3::new(0.0, 0.01, 0.0),
            Point3::new(0.05, 0.13, 0.0),
        ];
        let pins = landmark_pins(&source, &landmarks, &warped, &target, &bvh);
        let vertices: Vec<usize> = pins.iter().map(|p| p.vertex).collect();
        assert_eq!(vertices, [0, 26]);
        // Each is held at the target point nearest its warped position (z = 0.05 above the
        // tent z = −|x − 1/2|, so on the slope below and outwards).
        for pin in &pins {
            let expected = bvh.closest(&target, warped[pin.vertex]).point;
            assert!((pin.at - expected).norm() < 1e-6);
            assert!(
                (pin.at.z + (pin.at.x - 0.5).abs()).abs() < 1e-5,
                "on the target: {:?}",
                pin.at
            );
        }
    }

    #[test]
    fn a_seam_stays_closed_around_a_pin_on_it() {
        // The source skin split down x = ½ as an exporter splits a UV seam, floating over a
        // tent whose ridge (x = 0.4) the stick piles the seam's neighbours onto.
        let (_, split, _) = crate::geometry::mesh::tests::grid_split_down_the_middle();
        let warped: Vec<Point3> =
            split.positions().iter().map(|p| Point3::new(p.x, p.y, 0.05)).collect();
        let flat = face_grid(24, 16);
        let tent: Vec<Point3> =
            flat.positions().iter().map(|p| Point3::new(p.x, p.y, -(p.x - 0.4).abs())).collect();
        let target = flat.with_positions(tent).expect("finite");
        let bvh = MeshBvh::build(&target);
        // A landmark on the seam's middle vertex (x = ½, y = ½): it and its copy are held.
        let pins = landmark_pins(&split, &[Point3::new(0.5, 0.5, 0.0)], &warped, &target, &bvh);
        assert_eq!(pins.len(), 2, "{pins:?}");
        assert_eq!(split.representative(pins[0].vertex), split.representative(pins[1].vertex));
        let mut report = Report::default();
        let mut stuck = stick(&split, &warped, &target, bvh, None, &mut report);
        let constraints = Constraints { pins: &pins, ..free(&target) };
        relax(&split, &warped, &mut stuck, constraints, &Options::default(), &mut report);
        assert!(report.relax.near_pins > 10 && report.relax.shift.max > 0.01, "{:?}", report.relax);
        for v in 0..split.n_vertices() {
            let r = split.representative(v);
            assert_eq!(stuck.positions[v], stuck.positions[r], "vertex {v} parted from {r}");
        }
    }

    /// Distance of `p` from the unit square's edge, in its plane (z = 0).
    fn off_the_square_edge(p: &Point3) -> f32 {
        let inside = p.x.min(1.0 - p.x).min(p.y).min(1.0 - p.y).abs();
        inside.hypot(p.z)
    }

    /// The border test of an open source skin (`refine`'s, no closed target).
    fn open_border_match(source: &TriMesh, filter: &MatchFilter<'_>) -> BorderMatch {
        BorderMatch::new(
            source,
            &crate::geometry::mesh::Border::of(source),
            filter,
            ClosedBorder::Nothing,
        )
    }

    #[test]
    fn held_border_vertices_slide_along_the_target_border_and_the_rest_stay_trusted() {
        // The warp overshoots the target square by 2 % and floats 0.01 above it: the
        // nearest target point of every skin border vertex is on the target's border,
        // which the trust test refuses, so without the hold the rim stays in the air.
        let source = face_grid(12, 12);
        let warped: Vec<Point3> = source
            .positions()
            .iter()
            .map(|p| {
                Point3::new(1.02f32.mul_add(p.x - 0.5, 0.5), 1.02f32.mul_add(p.y - 0.5, 0.5), 0.01)
            })
            .collect();
        let target = face_grid(12, 12);
        let options = Options::default();
        let filter = MatchFilter::new(&target, &options);
        let matching = open_border_match(&source, &filter);
        let rim: Vec<usize> = (0..source.n_vertices())
            .filter(|&v| {
                let p = source.positions()[v];
                p.x.min(1.0 - p.x).min(p.y).min(1.0 - p.y) < 1e-6
            })
            .collect();
        let run = |hold: bool| {
            let mut report = Report::default();
            let mut stuck = stick(
                &source,
                &warped,
                &target,
                MeshBvh::build(&target),
                Some(&filter),
                &mut report,
            );
            let constraints = Constraints {
                filter: Some(&filter),
                borders: hold.then_some(BorderHold { matching: &matching, filter: &filter }),
                ..free(&target)
            };
            relax(&source, &warped, &mut stuck, constraints, &options, &mut report);
            (stuck.positions, report.relax.border_held)
        };
        let (loose, none_held) = run(false);
        let (held, n_held) = run(true);
        assert_eq!(none_held, 0);
        assert_eq!(n_held, rim.len(), "every rim vertex has a trusted border point");
        for &v in &rim {
            assert!(off_the_square_edge(&loose[v]) > 0.005, "unheld rim vertex {v} on the edge");
            assert!(off_the_square_edge(&held[v]) < 1e-5, "held rim vertex {v} off the edge");
        }
        // Along the edge the held rim keeps its order and spacing: no vertex piles onto a
        // corner.
        let bottom: Vec<f32> = rim.iter().filter(|&&v| v <= 12).map(|&v| held[v].x).collect();
        assert!(bottom.windows(2).all(|w| w[1] - w[0] > 0.5 / 12.0), "{bottom:?}");
        // The interior lies on the target either way.
        for v in (0..source.n_vertices()).filter(|v| !rim.contains(v)) {
            assert!(held[v].z.abs() < 1e-5 && loose[v].z.abs() < 1e-5, "vertex {v} off the target");
        }
    }

    #[test]
    fn kept_candidate_segments_give_the_pairs_the_whole_target_border_gives() {
        let source = face_grid(12, 12);
        // Target border segments of 0.01, shorter than the lists' margin: a list made
        // without it would miss the segment a vertex reaches before its list is renewed.
        let target = face_grid(100, 100);
        let options = Options::default();
        let filter = MatchFilter::new(&target, &options);
        let matching = open_border_match(&source, &filter);
        let normals = vec![Vector3::z(); source.n_vertices()];
        // The skin drifts and turns a little each round, beyond the lists' margin every
        // ten rounds, so lists are both reused and renewed.
        let mut near = NearSegments::new(0.03);
        for round in 0..30 {
            let t = round as f32;
            let (s, c) = (0.002 * t).sin_cos();
            let turn = nalgebra::Matrix2::new(c, -s, s, c);
            let at: Vec<Point3> = source
                .positions()
                .iter()
                .map(|p| {
                    let q = turn * nalgebra::Vector2::new(p.x - 0.5, p.y - 0.5);
                    Point3::new(t.mul_add(0.003, q.x + 0.5), q.y + 0.5, t * 0.001)
                })
                .collect();
            let whole = matching.pairs(&at, &normals, &filter);
            assert!(!whole.is_empty());
            assert_eq!(
                matching.pairs_near(&at, &normals, &filter, &mut near),
                whole,
                "round {round}"
            );
        }
    }

    /// A wavy source sheet (z = 0.05 sin 6x sin 6y, so its rings have offsets to keep)
    /// warped with a shear along the flat target plane's x (x + 0.4 y) and flattened
    /// onto it: the stick leaves the shear, which only the rest shape can see.
    fn sheared_onto_a_plane() -> (TriMesh, Vec<Point3>, TriMesh, Stuck) {
        let grid = face_grid(16, 16);
        let wavy: Vec<Point3> = grid
            .positions()
            .iter()
            .map(|p| Point3::new(p.x, p.y, 0.05 * (6.0 * p.x).sin() * (6.0 * p.y).sin()))
            .collect();
        let source = grid.with_positions(wavy).expect("finite");
        let warped: Vec<Point3> = grid
            .positions()
            .iter()
            .map(|p| Point3::new(0.4f32.mul_add(p.y, p.x), p.y, 0.0))
            .collect();
        let plane = face_grid(4, 4);
        let wide = plane
            .positions()
            .iter()
            .map(|p| Point3::new(4.0f32.mul_add(p.x, -1.5), 4.0f32.mul_add(p.y, -1.5), 0.0));
        let target = plane.with_positions(wide.collect()).expect("finite");
        let stuck =
            stick(&source, &warped, &target, MeshBvh::build(&target), None, &mut Report::default());
        (source, warped, target, stuck)
    }

    #[test]
    fn the_rest_shape_undoes_a_shear_the_warp_put_along_the_target() {
        let run = |weight: f32| {
            let (source, warped, target, mut stuck) = sheared_onto_a_plane();
            let options = Options { relax_rest_shape: weight, ..Options::default() };
            let mut report = Report::default();
            relax(&source, &warped, &mut stuck, free(&target), &options, &mut report);
            assert!(stuck.positions.iter().all(|p| p.z.abs() < 1e-6), "left the plane");
            report.relax
        };
        let (kept, undone) = (run(0.0), run(1.0));
        assert_eq!(kept.rest_shape, 0.0);
        assert!(kept.distortion_before > 0.1, "the shear measures {}", kept.distortion_before);
        // On a plane the warp's own shape is already met: nothing moves without the rest.
        assert!((kept.distortion_after - kept.distortion_before).abs() < 1e-6);
        assert!(kept.shift.max < 1e-6, "moved {} without the rest shape", kept.shift.max);
        assert!(
            undone.distortion_after < 0.5 * undone.distortion_before,
            "rest shape 1: distortion {} -> {}",
            undone.distortion_before,
            undone.distortion_after
        );
    }
}
