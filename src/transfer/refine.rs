//! Stage 2a (beyond the paper): `refine`, iterated warp and projection.
//!
//! The landmark TPS knows the target only at the landmarks; between them the warped skin
//! can sit millimetres off the target, and the paper's single closest-point step (STK)
//! then slides vertices sideways onto whatever surface is nearest (§5.3 folds). Here the
//! warp is re-fitted on the dense correspondences it produces, in the manner of a
//! non-rigid ICP with decreasing stiffness (Amberg et al. 2007):
//!
//! ```text
//! W₀ = TPS_landmarks(r)
//! for k = 1..n:
//!     c_i  = closest target point to W_{k−1}(r_i)                    (match)
//!     keep i when |c_i − W_i| ≤ d_max, ∠(n_W(i), n_T(c_i)) ≤ θ_max,
//!          and c_i is not on the target's open border               (trust)
//!     TPS_k = TPS(r_i → c_i over trusted FPS samples ∪ border pairs
//!                 ∪ landmarks, λ_i = λ_k · looseness_i)                  (fit)
//!     W_k  = TPS_k(r)
//! ```
//!
//! with λ_k falling geometrically from `refine_stiffness_start` to `refine_stiffness_end`:
//! a stiff first fit only corrects the large, smooth misfit; later fits follow finer
//! detail once the surfaces are close and the closest points can be trusted. Each warp is
//! fitted from the rest positions r (not composed), so errors do not accumulate.
//! Every pair's looseness is 1 except the mouth rim's border pairs
//! (`mouth_border_looseness`; `mouth_loop` says why).
//!
//! The trust test is the one of Robust Skin Weights Transfer (Abdrashitov et al. 2023): a
//! distance bound (a fraction of the target's bounding-box diagonal) and a normal angle.
//! The target normal n_T is not the raw face normal but the mean of the triangle's
//! corners' vertex normals after `match_normal_smoothing` umbrella steps: a scan's noise
//! or a remesher's slivers tilt single faces by tens of degrees, and the raw test then
//! refuses good matches (on a 4 mm voxel remesh of an ICT face, shape error 0.078 →
//! 0.072 and eye joints 1.84 → 1.27 mm with the smoothed test).
//! The border test keeps a cropped scan from dragging the part of the source it lacks
//! onto its edge.
//!
//! Stage `compatible_matches` (option of the same name, by default on closed targets
//! only): a sample whose nearest target point fails the normal test is matched instead to
//! the nearest point within `compatible_match_distance` of the diagonal whose normal
//! passes it ([`MatchFilter::match_compatible`]). On a closed target (a voxel remesh's
//! thin shell) the inner sheet lies under the face, so every sample the warp leaves under
//! the outer sheet is nearest to the inner one, which faces away: the refit went without
//! half its samples on a 4 mm voxel remesh (corr 4.12 → 3.44 mm with the stage) and
//! without a third on a 3 mm shell made of dev_decimated (2.42 → 1.82). On an open
//! target the refused samples are at the lips and lids, where a point facing the same
//! way a few millimetres off is the wrong lip, so `closed` leaves them refused.
//!
//! Stage `rim_matches` (option `match_rims`): a closed target has no border for the
//! source's neck cut to pair with; its creases stand in ([`BorderMatch`]), but a rough
//! remesh has creases all over the head. The rim of its outer sheet is found instead
//! ([`outer_rim`]): voxel_thin4's corr 3.44 → 2.56 mm, voxel_shell3's 2.04 → 1.77,
//! nearly all of it on the neck.

use rayon::prelude::*;
use serde::Serialize;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::closest::{SurfacePoint, closest_on_segment};
use crate::geometry::math::{Point3, Point3d, Vector3, bounding_diagonal, to_f32, to_f64};
use crate::geometry::mesh::{Border, BorderLoop, TriMesh};
use crate::geometry::sampling::farthest_point_sample;
use crate::geometry::smooth::smooth_vector_field;
use crate::geometry::tps::{Tps, TpsError};
use crate::rig::landmarks::LandmarkPairs;
use crate::transfer::options::CompatibleMatches;
use crate::transfer::report::{RefineIteration, Summary};
use crate::transfer::{Options, Report, TransferError};

/// Why a closest-point match was not trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Trusted,
    TooFar,
    NormalMismatch,
    OnBorder,
}

/// The trust test for closest-point matches onto one target surface.
pub struct MatchFilter<'a> {
    target: &'a TriMesh,
    /// Unit face normals of the target.
    target_normals: Vec<Vector3>,
    /// The target's open border, when a test needs it (`reject_border_matches` or
    /// `match_borders`); computed once for both.
    border: Option<Border>,
    reject_border: bool,
    max_distance: f32,
    min_cos: f32,
    /// Whether refine's samples whose nearest point fails the normal test look for the
    /// nearest one that passes it (`compatible_matches`), and within which distance.
    compatible: bool,
    compatible_distance: f32,
}

impl<'a> MatchFilter<'a> {
    /// The filter configured by `options` for `target`.
    #[must_use]
    pub fn new(target: &'a TriMesh, options: &Options) -> Self {
        let target_normals = judging_normals(target, options.match_normal_smoothing);
        let closed_only = options.compatible_matches == CompatibleMatches::Closed;
        let border = (options.reject_border_matches || options.match_borders || closed_only)
            .then(|| Border::of(target))
            .filter(|b| !b.is_empty());
        let compatible = match options.compatible_matches {
            CompatibleMatches::Off => false,
            CompatibleMatches::Closed => border.is_none(),
            CompatibleMatches::Always => true,
        };
        let max_distance = options.match_max_distance * target.diagonal();
        Self {
            target,
            target_normals,
            border,
            reject_border: options.reject_border_matches,
            max_distance,
            min_cos: options.match_max_angle.to_radians().cos(),
            compatible,
            compatible_distance: (options.compatible_match_distance * target.diagonal())
                .min(max_distance),
        }
    }

    /// Whether [`Self::match_compatible`] replaces anything on this target.
    #[must_use]
    pub const fn seeks_compatible(&self) -> bool {
        self.compatible
    }

    /// Stage `compatible_matches`: replaces each of `hits` (the nearest target points of
    /// `points`, whose unit normals are `normals`) that fails the normal test by the
    /// nearest target point within the compatible distance whose judging normal passes
    /// it, where there is one; returns how many were replaced. Does nothing unless
    /// [`Self::seeks_compatible`].
    pub fn match_compatible(
        &self,
        bvh: &MeshBvh,
        points: &[Point3],
        normals: &[Vector3],
        hits: &mut [SurfacePoint],
    ) -> usize {
        if !self.compatible {
            return 0;
        }
        let refused: Vec<usize> = (0..hits.len())
            .filter(|&i| self.judge(&normals[i], &hits[i]) == Verdict::NormalMismatch)
            .collect();
        let queries: Vec<Point3> = refused.iter().map(|&i| points[i]).collect();
        let found =
            bvh.closest_points_where(self.target, &queries, self.compatible_distance, |j, t| {
                normals[refused[j]].dot(&self.target_normals[t as usize]) >= self.min_cos
            });
        let mut replaced = 0;
        for (&i, hit) in refused.iter().zip(found) {
            if let Some(hit) = hit {
                hits[i] = hit;
                replaced += 1;
            }
        }
        replaced
    }

    /// Judges the match of a point with unit normal `normal` (zero when unknown) to `hit`.
    #[must_use]
    pub fn judge(&self, normal: &Vector3, hit: &SurfacePoint) -> Verdict {
        if hit.distance > self.max_distance {
            return Verdict::TooFar;
        }
        if self.reject_border
            && self.border.as_ref().is_some_and(|b| b.contains(self.target.triangles(), hit))
        {
            return Verdict::OnBorder;
        }
        let n_target = self.target_normals[hit.triangle as usize];
        if normal.norm_squared() > 0.0
            && n_target.norm_squared() > 0.0
            && normal.dot(&n_target) < self.min_cos
        {
            return Verdict::NormalMismatch;
        }
        Verdict::Trusted
    }
}

/// Unit normals per target triangle for the normal test: the raw face normals, or with
/// `steps` > 0 the mean of the triangle's corners' vertex normals after `steps` umbrella
/// steps (a scan's noise averaged out over a few rings).
fn judging_normals(target: &TriMesh, steps: usize) -> Vec<Vector3> {
    let unit = |n: Vector3| n.try_normalize(0.0).unwrap_or_else(Vector3::zeros);
    if steps == 0 {
        return (0..target.n_triangles())
            .into_par_iter()
            .map(|t| unit(target.face_normal(t)))
            .collect();
    }
    let mut normals = target.vertex_normals();
    smooth_vector_field(target.vertex_adjacency(), &mut normals, steps, 0.5);
    target
        .triangles()
        .par_iter()
        .map(|tri| unit(tri.iter().map(|&v| normals[v as usize]).sum()))
        .collect()
}

/// Counts of each verdict.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Verdicts {
    pub trusted: usize,
    pub too_far: usize,
    pub normal_mismatch: usize,
    pub on_border: usize,
}

impl Verdicts {
    #[must_use]
    pub fn count(verdicts: &[Verdict]) -> Self {
        let mut c = Self::default();
        for v in verdicts {
            match v {
                Verdict::Trusted => c.trusted += 1,
                Verdict::TooFar => c.too_far += 1,
                Verdict::NormalMismatch => c.normal_mismatch += 1,
                Verdict::OnBorder => c.on_border += 1,
            }
        }
        c
    }
}

/// The verdicts on `hits`, the target matches of skin points whose unit normals are
/// `normals` (one per hit), however the matches were found.
#[must_use]
pub fn judge_matches(
    normals: &[Vector3],
    hits: &[SurfacePoint],
    filter: &MatchFilter<'_>,
) -> Vec<Verdict> {
    hits.par_iter().zip(normals).map(|(h, n)| filter.judge(n, h)).collect()
}

/// Area-weighted vertex normals of the source topology at `positions` (zero where the
/// positions cannot form the mesh).
#[must_use]
pub fn skin_normals(source_mesh: &TriMesh, positions: &[Point3]) -> Vec<Vector3> {
    source_mesh
        .vertex_normals_at(positions)
        .unwrap_or_else(|_| vec![Vector3::zeros(); positions.len()])
}

/// What the refinement produced.
pub struct Refined {
    /// The refined warp of every skin vertex.
    pub warped: Vec<Point3>,
    /// The last refit: the dense correspondence the layer structures are warped by.
    pub last: Option<LastRefit>,
    /// The border-to-border matching the refits used (`match_borders`); `relax` holds
    /// the skin's border on the target's with it (`relax_hold_borders`).
    pub borders: Option<BorderMatch>,
}

/// The last refit of the refinement.
pub struct LastRefit {
    /// Its pairs, source and target points.
    pub pairs: (Vec<Point3d>, Vec<Point3d>),
    /// Whether some pair was fitted looser than the rest ([`Tps::fit_weighted`]); then
    /// `tps` is not what the layers fit on the same pairs.
    pub loosened: bool,
    /// The TPS fitted on them, and the smoothing λ it was fitted with.
    pub tps: Tps,
    pub stiffness: f64,
}

/// Runs the refinement, starting from the landmark TPS; `None` when
/// `refine_iterations` is 0 (the landmark warp stands).
///
/// Each refit needs the current warp only at the samples and the border vertices, so
/// those are the only points warped per iteration (position by the TPS, normal by its
/// Jacobian as J⁻ᵀn); the whole skin is warped once at the end, and per iteration only
/// when the symmetric match needs the warped skin as a surface.
///
/// # Errors
/// [`TransferError::DenseTps`] when a refit is degenerate (the trusted samples are
/// coplanar, say).
pub fn refine(
    source_mesh: &TriMesh,
    landmark_tps: &Tps,
    landmarks: &LandmarkPairs,
    target_bvh: &MeshBvh,
    filter: &MatchFilter<'_>,
    options: &Options,
    report: &mut Report,
) -> Result<Option<Refined>, TransferError> {
    let n = options.refine_iterations;
    if n == 0 {
        return Ok(None);
    }
    let rest = source_mesh.positions();
    let rest_normals = source_mesh.vertex_normals();
    let samples = farthest_point_sample(rest, options.refine_centres);
    let source_border = Border::of(source_mesh);
    let mouth = mouth_loop(source_mesh, &source_border, landmarks);
    report.refine.mouth_border_vertices = mouth.len();
    report.refine.compatible_matches = filter.seeks_compatible();
    let rim = (options.match_borders && options.match_rims && filter.border.is_none())
        .then(|| {
            let outer_cut = source_border.longest_loop(source_mesh);
            outer_rim(source_mesh, &outer_cut, landmark_tps, filter)
        })
        .flatten();
    let closed = match &rim {
        Some(edges) => ClosedBorder::Rim(edges),
        _ if options.match_creases => ClosedBorder::Creases,
        _ => ClosedBorder::Nothing,
    };
    let borders = options
        .match_borders
        .then(|| BorderMatch::new(source_mesh, &source_border, filter, closed));
    report.refine.target_border = borders.as_ref().map_or(TargetBorder::None, |b| b.kind);
    let mut active: Vec<usize> = samples.clone();
    if let Some(b) = &borders {
        active.extend(b.vertices.iter().map(|&v| v as usize));
    }
    active.sort_unstable();
    active.dedup();
    let reverse = options
        .refine_symmetric
        .then(|| ReverseMatch::new(source_mesh, &source_border, filter, options.refine_centres));

    let mut current = landmark_tps.clone();
    let mut positions = vec![Point3::origin(); rest.len()];
    let mut normals = vec![Vector3::zeros(); rest.len()];
    let mut last = None;
    for k in 0..n {
        let stiffness = stiffness_at(options, k);
        warp_vertices(&current, rest, &rest_normals, &active, &mut positions, &mut normals);
        let sample_points: Vec<Point3> = samples.iter().map(|&i| positions[i]).collect();
        let sample_normals: Vec<Vector3> = samples.iter().map(|&i| normals[i]).collect();
        let mut hits = target_bvh.closest_points(filter.target, &sample_points);
        let distance: Vec<f64> = hits.iter().map(|h| f64::from(h.distance)).collect();
        let compatible =
            filter.match_compatible(target_bvh, &sample_points, &sample_normals, &mut hits);
        let verdicts = judge_matches(&sample_normals, &hits, filter);
        let counts = Verdicts::count(&verdicts);

        let mut p: Vec<Point3d> = landmarks.source.iter().map(to_f64).collect();
        let mut q: Vec<Point3d> = landmarks.target.iter().map(to_f64).collect();
        let mut looseness: Vec<f64> = vec![1.0; p.len()];
        for ((&i, hit), verdict) in samples.iter().zip(&hits).zip(&verdicts) {
            if *verdict == Verdict::Trusted {
                p.push(to_f64(&rest[i]));
                q.push(to_f64(&match_target(filter, &positions[i], hit, options)));
                looseness.push(1.0);
            }
        }
        let (mut n_border_pairs, mut n_mouth_pairs) = (0, 0);
        if let Some(borders) = &borders {
            for (v, point) in borders.pairs(&positions, &normals, filter) {
                p.push(to_f64(&rest[v as usize]));
                q.push(to_f64(&point));
                let in_mouth = mouth.binary_search(&v).is_ok();
                looseness.push(if in_mouth { options.mouth_border_looseness } else { 1.0 });
                n_border_pairs += 1;
                n_mouth_pairs += usize::from(in_mouth);
            }
        }
        let mut n_reverse_pairs = 0;
        if let Some(reverse) = &reverse {
            let warped = current.apply_all(rest);
            n_reverse_pairs = reverse.add_pairs(&warped, &mut p, &mut q);
            looseness.resize(p.len(), 1.0);
        }
        let looseness = looseness.iter().any(|&x| x != 1.0).then_some(looseness);
        let tps = fit_dropping_coincident(&p, &q, looseness.as_deref(), stiffness)
            .map_err(TransferError::DenseTps)?;
        report.refine.iterations.push(RefineIteration {
            stiffness,
            n_pairs: tps.n_centres(),
            n_samples: samples.len(),
            trusted: counts.trusted,
            rejected_too_far: counts.too_far,
            rejected_normal: counts.normal_mismatch,
            rejected_border: counts.on_border,
            compatible,
            border_pairs: n_border_pairs,
            mouth_border_pairs: n_mouth_pairs,
            reverse_pairs: n_reverse_pairs,
            sample_distance: Summary::of(&distance),
        });
        last = Some(((p, q), looseness.is_some(), stiffness));
        current = tps;
    }
    let warped = current.apply_all(rest);
    let last = last.map(|(pairs, loosened, stiffness)| LastRefit {
        pairs,
        loosened,
        tps: current,
        stiffness,
    });
    Ok(Some(Refined { warped, last, borders }))
}

/// The source border vertices (ascending) of the mouth opening: the loop, other than the
/// outer cut (the longest), with a vertex nearest the centroid of the paired landmarks
/// named `lip_inner_*`, or `lip_outer_*` when there are none (dev_sparse keeps only the
/// lip corners). Empty without such landmarks or without an inner loop.
///
/// Why the mouth alone is loosened: its border pairs (one per rim vertex, 74 on ICT,
/// against 150 skin samples) pin the source's inner lip rim to the target's, and where
/// the target's lips touch (a scan, a decimation that merged the contact line, a voxel
/// remesh) that rim is uncertain by millimetres while the lip deltas are the largest of
/// every expression. Loosened 100×, the pairs still say where the mouth is but
/// leave the lips to the skin samples (Options::mouth_border_looseness). The eye
/// openings' pairs are what places the eyelids over the eyeballs: loosening them as well
/// smoothed the shapes a little more but moved the eye joints up to 27 % (dev_sparse).
fn mouth_loop(source_mesh: &TriMesh, border: &Border, landmarks: &LandmarkPairs) -> Vec<u32> {
    let named = |prefix: &str| -> Vec<Point3> {
        landmarks
            .names
            .iter()
            .zip(&landmarks.source)
            .filter(|(name, _)| name.starts_with(prefix))
            .map(|(_, p)| *p)
            .collect()
    };
    let mut lips = named("lip_inner_");
    if lips.is_empty() {
        lips = named("lip_outer_");
    }
    if lips.is_empty() {
        return Vec::new();
    }
    let centre = Point3::from(lips.iter().map(|p| p.coords).sum::<Vector3>() / lips.len() as f32);
    let mut loops = border.loops(source_mesh);
    let Some(outer) = BorderLoop::longest(&loops) else {
        return Vec::new();
    };
    loops.remove(outer);
    let positions = source_mesh.positions();
    let nearest = |l: &BorderLoop| {
        l.vertices
            .iter()
            .map(|&v| (positions[v as usize] - centre).norm())
            .fold(f32::INFINITY, f32::min)
    };
    loops
        .into_iter()
        .min_by(|a, b| nearest(a).total_cmp(&nearest(b)))
        .map(|l| l.vertices)
        .unwrap_or_default()
}

/// Warps the `active` vertices: positions by `tps`, normals by its Jacobian (J⁻ᵀn).
fn warp_vertices(
    tps: &Tps,
    rest: &[Point3],
    rest_normals: &[Vector3],
    active: &[usize],
    positions: &mut [Point3],
    normals: &mut [Vector3],
) {
    let warped: Vec<(Point3, Vector3)> = active
        .par_iter()
        .map(|&i| {
            let x = to_f64(&rest[i]);
            let n = rest_normals[i].cast::<f64>();
            let (position, jacobian) = tps.apply_with_jacobian(x);
            let mapped = jacobian.try_inverse().map_or(n, |inv| inv.transpose() * n);
            let normal = mapped.try_normalize(0.0).unwrap_or(n).cast::<f32>();
            (to_f32(&position), normal)
        })
        .collect();
    for (&i, (p, n)) in active.iter().zip(warped) {
        positions[i] = p;
        normals[i] = n;
    }
}

/// Where sample `i` is asked to go: the closest point itself (point-to-point), or its
/// warped position moved only along the target normal onto the tangent plane there
/// (point-to-plane, the default). The latter does not pull the skin sideways: on a smooth,
/// landmark-free region (the back of the head) the closest point slides with the
/// curvature, and the sideways pull would carry the whole correspondence with it.
fn match_target(
    filter: &MatchFilter<'_>,
    warped: &Point3,
    hit: &SurfacePoint,
    options: &Options,
) -> Point3 {
    if !options.refine_point_to_plane {
        return hit.point;
    }
    let n = filter.target_normals[hit.triangle as usize];
    if n.norm_squared() == 0.0 {
        return hit.point;
    }
    warped + n * n.dot(&(hit.point - warped))
}

/// The target-to-source half of a symmetric match: target samples located on the warped
/// skin. Their pairs (the rest position of that skin point → the target sample) pull the
/// skin over every part of the target it should cover, which the source-to-target half
/// alone cannot do: a closest point never tells a vertex it is on the wrong part of a
/// smooth region, but a target region no skin point is near pulls the nearest skin over.
struct ReverseMatch<'a> {
    source_mesh: &'a TriMesh,
    source_border: &'a Border,
    filter: &'a MatchFilter<'a>,
    /// Farthest-point samples of the target and their unit vertex normals.
    samples: Vec<usize>,
    sample_normals: Vec<Vector3>,
}

impl<'a> ReverseMatch<'a> {
    fn new(
        source_mesh: &'a TriMesh,
        source_border: &'a Border,
        filter: &'a MatchFilter<'a>,
        n_samples: usize,
    ) -> Self {
        let target = filter.target;
        let samples = farthest_point_sample(target.positions(), n_samples);
        let normals = target.vertex_normals();
        let sample_normals = samples.iter().map(|&j| normals[j]).collect();
        Self { source_mesh, source_border, filter, samples, sample_normals }
    }

    /// Adds the trusted reverse pairs; returns how many.
    fn add_pairs(&self, warped: &[Point3], p: &mut Vec<Point3d>, q: &mut Vec<Point3d>) -> usize {
        let Ok(warped_mesh) = self.source_mesh.with_positions(warped.to_vec()) else {
            return 0;
        };
        let bvh = MeshBvh::build(&warped_mesh);
        let targets = self.filter.target.positions();
        let queries: Vec<Point3> = self.samples.iter().map(|&j| targets[j]).collect();
        let hits = bvh.closest_points(&warped_mesh, &queries);
        let mut added = 0;
        for ((query, hit), n_target) in queries.iter().zip(&hits).zip(&self.sample_normals) {
            // A target point nearest to the skin's border lies beyond what the source
            // covers (a longer neck, shoulders): it must not stretch the skin.
            if hit.distance > self.filter.max_distance
                || self.source_border.contains(self.source_mesh.triangles(), hit)
            {
                continue;
            }
            let n_skin = warped_mesh.face_normal(hit.triangle as usize).try_normalize(0.0);
            if n_skin.is_some_and(|n| n.dot(n_target) < self.filter.min_cos) {
                continue;
            }
            let [a, b, c] = self.source_mesh.triangle_points(hit.triangle as usize);
            let rest = a.coords * hit.bary[0] + b.coords * hit.bary[1] + c.coords * hit.bary[2];
            p.push(to_f64(&Point3::from(rest)));
            q.push(to_f64(query));
            added += 1;
        }
        added
    }
}

/// Border-to-border matching: each border vertex of the source (the neck cut, the eye and
/// mouth openings) is paired with the closest point of the target's border, when that is
/// near and faces the same way. Nothing else tells where along a smooth, landmark-free
/// neck the cut lies; a closest point on the surface leaves the cut wherever the landmark
/// warp happened to put it.
///
/// A closed target (a voxel remesh of a face is a thin closed shell; a bust has its neck
/// capped) has no border, but its creases stand where the border would be: the shell's
/// rim where the outer sheet turns into the inner one, the seam of the cap. Such a target
/// offers its crease edges (faces meeting at more than [`CREASE_ANGLE`]) instead
/// (`match_creases`), each with the normals of both its faces, so a source border vertex
/// pairs with the side of the rim that faces its way; and only the source's outer cut is
/// paired with them (its longest border loop). Measured on dev_permuted closed by fans over its four
/// openings: corr 1.24 → 0.93 mm (open: 0.91); as a 2 mm closed shell: 1.56 → 1.14.
pub struct BorderMatch {
    /// Source border vertices.
    vertices: Vec<u32>,
    segments: Vec<Segment>,
    /// Each segment's bounding sphere (midpoint, half length), to skip segments that
    /// cannot be the nearest: `relax` asks for every border vertex's point each round.
    spheres: Vec<(Point3, f32)>,
    /// What the segments are.
    pub kind: TargetBorder,
}

/// A target border segment `(a, b, unit face normals of its triangles)` (an open border
/// edge has one triangle: both normals are its own).
type Segment = (Point3, Point3, [Vector3; 2]);

/// Degrees between face normals beyond which an edge of a closed target is a crease.
pub const CREASE_ANGLE: f32 = 60.0;

/// Degrees between a closed target's face and the landmark-warped skin's nearest face
/// beyond which the face is not on the target's outer sheet (`match_rims`): the trust
/// test's default angle (`match_max_angle`). Measured on the five closed voxel shells of
/// `make_voxel_targets.py` and two of a new identity (corr): 45° is best or within 0.1 %
/// on all; 60° is 1–7 % worse on six (voxel_shell3 1.77 → 1.90 mm), 30° and 75° worse
/// still (voxel_sparse_shell2 9.39 → 11.96 at 30°, voxel_shell3 2.59 at 75°).
pub const RIM_ANGLE: f32 = 45.0;

/// The share of a closed target's faces that must face away from the skin, in one piece
/// with the faces that do not face its way, for that piece to be an inner sheet
/// ([`outer_rim`]): a shell's inner sheet holds nearly half of them, the lining of a
/// capped target's mouth a few.
const INNER_SHEET_SHARE: f64 = 0.1;

/// What a closed target (no open border) offers [`BorderMatch`] instead of a border.
#[derive(Debug, Clone, Copy)]
pub enum ClosedBorder<'a> {
    /// Nothing: a closed target is not border-matched.
    Nothing,
    /// Its crease edges (`match_creases`).
    Creases,
    /// The rim of its outer sheet, these edges (`match_rims`, [`outer_rim`]).
    Rim(&'a [(u32, u8)]),
}

/// The rim of a closed target's outer sheet near the source's outer cut: its border
/// edges, or `None` where it has none.
///
/// A face is on the outer sheet when its normal, smoothed as the trust test smooths it,
/// lies within [`RIM_ANGLE`] of the normal of the landmark-warped skin's face nearest it
/// ([`facing_the_skin`]), and on the inner sheet when it faces away by more than
/// 180° − [`RIM_ANGLE`]. A thin shell's rim faces across, between the two, so the border
/// of the outer sheet ([`outer_sheet`]) runs where the sheet turns under, wherever a voxel
/// remesher rounded it. Of that border's chains ([`TriMesh::chains`]) the rim is the
/// longest that comes within the match distance of the warped outer cut: the eyes' and
/// mouth's rims are chains too, and so are a perforated shell's holes. A closed target
/// with no inner sheet under its outer cut (a bust whose neck is capped) has none, and its
/// creases are matched instead (`match_creases`). The warp need not be close: a neck the
/// landmarks leave 10 mm off still faces the way the target's does.
#[must_use]
pub fn outer_rim(
    source_mesh: &TriMesh,
    outer_cut: &[u32],
    landmark_tps: &Tps,
    filter: &MatchFilter<'_>,
) -> Option<Vec<(u32, u8)>> {
    let skin = source_mesh.with_positions(landmark_tps.apply_all(source_mesh.positions())).ok()?;
    let facing = facing_the_skin(&skin, filter);
    let border = filter.target.piece_border(&outer_sheet(filter.target, &facing));
    let cut: Vec<Point3> = outer_cut.iter().map(|&v| skin.positions()[v as usize]).collect();
    longest_chain_near(filter.target, border, &cut, filter.max_distance)
}

/// For each target face, the cosine between its normal (the trust test's, smoothed) and
/// the normal of `skin`'s face nearest its centroid.
fn facing_the_skin(skin: &TriMesh, filter: &MatchFilter<'_>) -> Vec<f32> {
    let target = filter.target;
    let centroids: Vec<Point3> = (0..target.n_triangles())
        .into_par_iter()
        .map(|t| {
            let [a, b, c] = target.triangle_points(t);
            Point3::from((a.coords + b.coords + c.coords) / 3.0)
        })
        .collect();
    MeshBvh::build(skin)
        .closest_points(skin, &centroids)
        .par_iter()
        .zip(filter.target_normals.par_iter())
        .map(|(hit, n)| {
            skin.face_normal(hit.triangle as usize).try_normalize(0.0).map_or(0.0, |m| m.dot(n))
        })
        .collect()
}

/// The faces of a closed target's outer sheet, by their cosine to the skin (`facing`):
/// those within [`RIM_ANGLE`], and every piece of the others that holds less than
/// [`INNER_SHEET_SHARE`] of the target's faces facing away by more than 180° −
/// [`RIM_ANGLE`]. Such a piece is a hole, not the way under: a rough remesh leaves faces on
/// the outer sheet that fail the test (a coarse voxel on a thin shell: thousands of border
/// edges across the head), and a capped mouth's lining faces the other lip.
fn outer_sheet(target: &TriMesh, facing: &[f32]) -> Vec<bool> {
    let min_cos = RIM_ANGLE.to_radians().cos();
    let mut outer: Vec<bool> = facing.iter().map(|&c| c >= min_cos).collect();
    let rest: Vec<bool> = outer.iter().map(|&o| !o).collect();
    let (piece, sizes) = target.pieces(&rest);
    let mut away = vec![0usize; sizes.len()];
    for (&p, &c) in piece.iter().zip(facing) {
        if p != u32::MAX && c <= -min_cos {
            away[p as usize] += 1;
        }
    }
    let inner_sheet = (INNER_SHEET_SHARE * target.n_triangles() as f64).ceil() as usize;
    for (o, &p) in outer.iter_mut().zip(&piece) {
        if p != u32::MAX && away[p as usize] < inner_sheet {
            *o = true;
        }
    }
    outer
}

/// Of the `border` edges, the longest chain that passes within `reach` of a point of
/// `cut`; `None` if none does.
fn longest_chain_near(
    target: &TriMesh,
    border: Vec<(u32, u8)>,
    cut: &[Point3],
    reach: f32,
) -> Option<Vec<(u32, u8)>> {
    let (chain, lengths) = target.chains(&border);
    let mut near = vec![false; lengths.len()];
    for (&(t, k), &c) in border.iter().zip(&chain) {
        if near[c as usize] {
            continue;
        }
        let tri = target.triangles()[t as usize];
        let [a, b] =
            [tri[k as usize], tri[(k as usize + 1) % 3]].map(|v| target.positions()[v as usize]);
        near[c as usize] = cut.iter().any(|p| closest_on_segment(p, &a, &b).1 <= reach * reach);
    }
    let rim = (0..lengths.len())
        .filter(|&c| near[c])
        .max_by(|&a, &b| lengths[a].total_cmp(&lengths[b]))?;
    Some(
        border.into_iter().zip(chain).filter(|&(_, c)| c as usize == rim).map(|(e, _)| e).collect(),
    )
}

/// What a target offers for border matching.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetBorder {
    /// Nothing: the source has no border, or matching is off.
    #[default]
    None,
    /// Its open border.
    Open,
    /// A closed target: its crease edges.
    Creases,
    /// A closed target: the rim of its outer sheet ([`outer_rim`]).
    Rim,
}

impl BorderMatch {
    /// The source's border vertices and the target's border segments: its open border, or
    /// for a closed target its creases (with `creases`; paired with the source's outer cut
    /// only). None when the source is closed, or the target offers neither. The target's
    /// border and trust-test normals come from `filter`.
    #[must_use]
    pub fn new(
        source_mesh: &TriMesh,
        source_border: &Border,
        filter: &MatchFilter<'_>,
        closed: ClosedBorder<'_>,
    ) -> Self {
        let target = filter.target;
        if source_border.is_empty()
            || (filter.border.is_none() && matches!(closed, ClosedBorder::Nothing))
        {
            return Self::none();
        }
        let ends = |t: u32, k: u8| {
            let tri = target.triangles()[t as usize];
            let a = target.positions()[tri[k as usize] as usize];
            (a, target.positions()[tri[(k as usize + 1) % 3] as usize])
        };
        // A crease is judged by its two faces' own normals: the smoothed normals of the
        // trust test blur a rim's two sides into one.
        let face = |t: u32| {
            target.face_normal(t as usize).try_normalize(0.0).unwrap_or_else(Vector3::zeros)
        };
        let (segments, kind): (Vec<Segment>, _) = match &filter.border {
            Some(border) => (
                border
                    .edges()
                    .into_iter()
                    .map(|(t, k)| {
                        let (a, b) = ends(t, k);
                        let n = filter.target_normals[t as usize];
                        (a, b, [n, n])
                    })
                    .collect(),
                TargetBorder::Open,
            ),
            None if let ClosedBorder::Rim(rim) = closed => (
                rim.par_iter()
                    .map(|&(t, k)| {
                        let (a, b) = ends(t, k);
                        let n = filter.target_normals[t as usize];
                        (a, b, [n, n])
                    })
                    .collect(),
                TargetBorder::Rim,
            ),
            None => (
                target
                    .crease_edges(CREASE_ANGLE.to_radians().cos())
                    .into_par_iter()
                    .map(|(t, k, u)| {
                        let (a, b) = ends(t, k);
                        (a, b, [face(t), face(u)])
                    })
                    .collect(),
                TargetBorder::Creases,
            ),
        };
        if segments.is_empty() {
            return Self::none();
        }
        let vertices: Vec<u32> = match kind {
            // Only the outer cut (the neck, a mask's outline) is paired with creases: a
            // closed target folds or fills the eye and mouth openings, and the eyelid and
            // lip margins are creases too (a 2 mm closed shell of dev_permuted: eye joints
            // 1.23 → 1.89 mm when the openings were paired as well, 1.23 without).
            TargetBorder::Creases | TargetBorder::Rim => source_border.longest_loop(source_mesh),
            _ => (0..source_mesh.n_vertices())
                .filter(|&v| source_border.has_vertex(v))
                .map(|v| v as u32)
                .collect(),
        };
        // One pair per border point: a seam's copies of it would only repeat it.
        let vertices = vertices
            .into_iter()
            .filter(|&v| source_mesh.representative(v as usize) == v as usize)
            .collect();
        let spheres = segments
            .iter()
            .map(|(a, b, _)| (Point3::from((a.coords + b.coords) * 0.5), 0.5 * (b - a).norm()))
            .collect();
        Self { vertices, segments, spheres, kind }
    }

    /// Nothing to match: no pairs, ever.
    fn none() -> Self {
        Self {
            vertices: Vec::new(),
            segments: Vec::new(),
            spheres: Vec::new(),
            kind: TargetBorder::None,
        }
    }

    /// For each source border vertex, its trusted target border point: `(vertex, point)`.
    #[must_use]
    pub fn pairs(
        &self,
        warped: &[Point3],
        normals: &[Vector3],
        filter: &MatchFilter<'_>,
    ) -> Vec<(u32, Point3)> {
        if self.segments.is_empty() {
            return Vec::new();
        }
        self.vertices
            .par_iter()
            .filter_map(|&v| self.pair_of(v, warped, normals, filter, 0..self.segments.len()))
            .collect()
    }

    /// [`BorderMatch::pairs`] for a caller that asks again and again while the points move
    /// little (`relax`, every round): each border vertex keeps the segments that can hold
    /// its nearest point while it stays within `near.margin` of where they were listed, so
    /// a round tests a few segments per vertex instead of the whole target border. The
    /// answers are the ones `pairs` gives (see [`NearSegments`]).
    #[must_use]
    pub fn pairs_near(
        &self,
        warped: &[Point3],
        normals: &[Vector3],
        filter: &MatchFilter<'_>,
        near: &mut NearSegments,
    ) -> Vec<(u32, Point3)> {
        if self.segments.is_empty() {
            return Vec::new();
        }
        near.lists.resize_with(self.vertices.len(), || (Point3::origin(), None));
        let margin = near.margin;
        self.vertices
            .par_iter()
            .zip(near.lists.par_iter_mut())
            .filter_map(|(&v, (anchor, list))| {
                let p = warped[v as usize];
                if list.is_none() || (p - *anchor).norm() > margin {
                    *anchor = p;
                    *list = Some(self.segments_near(&p, margin));
                }
                let listed = list.as_deref().unwrap_or_default();
                self.pair_of(v, warped, normals, filter, listed.iter().map(|&k| k as usize))
            })
            .collect()
    }

    /// The segments a point within `margin` of `p` may find nearest, in index order: by
    /// the triangle inequality (module docs of [`NearSegments`]) every segment whose
    /// nearest possible point from p is within the skip bound plus 2·margin (with slack
    /// for rounding).
    fn segments_near(&self, p: &Point3, margin: f32) -> Vec<u32> {
        let bound = 2.01f32.mul_add(margin, self.skip_bound(p, 0..self.spheres.len()));
        (0..self.spheres.len())
            .filter(|&k| {
                let (c, r) = &self.spheres[k];
                (p - c).norm() - r <= bound
            })
            .map(|k| k as u32)
            .collect()
    }

    /// No point of a segment is further from p than |p − c| + r, none nearer than
    /// |p − c| − r: segments whose nearest possible point is beyond the best farthest one
    /// (with a margin for rounding) cannot hold the answer.
    fn skip_bound(&self, p: &Point3, segments: impl Iterator<Item = usize>) -> f32 {
        1.0001
            * segments
                .map(|k| {
                    let (c, r) = &self.spheres[k];
                    (p - c).norm() + r
                })
                .fold(f32::INFINITY, f32::min)
    }

    /// Border vertex `v`'s trusted target border point among `segments` (ascending), if
    /// any.
    fn pair_of(
        &self,
        v: u32,
        warped: &[Point3],
        normals: &[Vector3],
        filter: &MatchFilter<'_>,
        segments: impl Iterator<Item = usize> + Clone,
    ) -> Option<(u32, Point3)> {
        let p = warped[v as usize];
        let normal = normals[v as usize];
        let faces = |n: &Vector3| {
            normal.norm_squared() == 0.0
                || n.norm_squared() == 0.0
                || normal.dot(n) >= filter.min_cos
        };
        let bound = self.skip_bound(&p, segments.clone());
        let mut best = (f32::INFINITY, p, false);
        for k in segments {
            let ((a, b, [n, m]), (c, r)) = (&self.segments[k], &self.spheres[k]);
            if (p - c).norm() - r > bound {
                continue;
            }
            let (t, d2) = closest_on_segment(&p, a, b);
            if d2 < best.0 {
                let on = Point3::from(a.coords * (1.0 - t) + b.coords * t);
                best = (d2, on, faces(n) || faces(m));
            }
        }
        let (d2, point, facing) = best;
        (d2.sqrt() <= filter.max_distance && facing).then_some((v, point))
    }
}

/// Per source border vertex, the target border segments that can hold its nearest point
/// while it stays within `margin` of where they were listed ([`BorderMatch::pairs_near`]).
///
/// Why the list is enough: with `m` the margin, `p₀` the listing point and `p` the
/// vertex now (`|p − p₀| ≤ m`), each segment's distance bounds `|p − c| ∓ r` move by at
/// most `m`, so the skip bound at p (1.0001 × the least `|p − c| + r`) is at most the
/// one at p₀ plus 1.0001·m, and a segment that passes the skip test at p has
/// `|p₀ − c| − r ≤ bound(p₀) + 2.0001·m`: it is listed. The segment giving the least
/// bound at p is listed too, so the bound over the list is the bound over all, and the
/// list in index order meets the same candidates in the same order: the same answer.
#[derive(Debug, Clone)]
pub struct NearSegments {
    margin: f32,
    /// Per border vertex (in `BorderMatch` order): where its list was made, and the list.
    lists: Vec<(Point3, Option<Vec<u32>>)>,
}

impl NearSegments {
    /// Lists kept while their vertex moves at most `margin` (target units): a larger one
    /// lists more segments and renews them less often.
    #[must_use]
    pub fn new(margin: f32) -> Self {
        Self { margin: margin.max(0.0), lists: Vec::new() }
    }
}

/// λ_k of iteration `k`: geometric from the start to the end stiffness.
fn stiffness_at(options: &Options, k: usize) -> f64 {
    let n = options.refine_iterations;
    if n <= 1 || k + 1 >= n {
        // The last refit uses exactly the end value, so the layers stage can tell when its
        // own fit would be the same system.
        return options.refine_stiffness_end;
    }
    let t = k as f64 / (n - 1) as f64;
    let (a, b) = (options.refine_stiffness_start, options.refine_stiffness_end);
    if a > 0.0 && b > 0.0 { a * (b / a).powf(t) } else { (b - a).mul_add(t, a) }
}

/// Relative distance (to each side's bounding-box size) under which two pairs count as
/// the same point: far above the TPS's own coincidence tolerance, so the solve also stays
/// well conditioned.
const DUPLICATE_REL: f64 = 1e-5;

/// Drops every pair whose source or target point nearly repeats an earlier pair's (a
/// forward and a reverse match that found the same spot, say). Refitting after each
/// [`TpsError::Coincident`] would cost one dense solve per duplicate.
fn drop_near_duplicates(p: &[Point3d], q: &[Point3d]) -> Vec<usize> {
    let tol_p = (DUPLICATE_REL * bounding_diagonal(p)).powi(2);
    let tol_q = (DUPLICATE_REL * bounding_diagonal(q)).powi(2);
    let mut kept: Vec<usize> = Vec::with_capacity(p.len());
    for (i, (&a, &b)) in p.iter().zip(q).enumerate() {
        let repeats = kept
            .iter()
            .any(|&k| (p[k] - a).norm_squared() <= tol_p || (q[k] - b).norm_squared() <= tol_q);
        if !repeats {
            kept.push(i);
        }
    }
    kept
}

/// Fits a TPS, dropping the later of two coincident centres (two samples that matched
/// the same target point) until the set is well posed.
///
/// # Errors
/// Any other [`TpsError`], or too few pairs left.
pub fn fit_dropping_coincident(
    p: &[Point3d],
    q: &[Point3d],
    looseness: Option<&[f64]>,
    regularisation: f64,
) -> Result<Tps, TpsError> {
    let kept = drop_near_duplicates(p, q);
    let (mut p, mut q): (Vec<Point3d>, Vec<Point3d>) = kept.iter().map(|&i| (p[i], q[i])).unzip();
    let mut looseness: Option<Vec<f64>> = looseness.map(|l| kept.iter().map(|&i| l[i]).collect());
    loop {
        match Tps::fit_weighted(&p, &q, regularisation, looseness.as_deref()) {
            Ok(tps) => return Ok(tps),
            Err(TpsError::Coincident { second, .. }) if p.len() > 10 => {
                p.remove(second);
                q.remove(second);
                if let Some(l) = &mut looseness {
                    l.remove(second);
                }
            }
            Err(e) => return Err(e),
        }
    }
}

#[cfg(test)]
#[expect(clippy::suboptimal_flops, reason = "test geometry, not a hot path")]
mod tests {
    use super::*;
    use crate::geometry::test_util::face_grid;

    /// A curved open sheet (a cap) and the same sheet under a smooth non-affine warp that
    /// the landmarks, all near the middle, do not pin down at the border.
    fn sheet_and_warped() -> (TriMesh, TriMesh) {
        let grid = face_grid(24, 24);
        let lift = |p: &Point3| {
            let (x, y) = (p.x - 0.5, p.y - 0.5);
            Point3::new(x, y, 0.4 * (x * x + y * y))
        };
        let source: Vec<Point3> = grid.positions().iter().map(lift).collect();
        let bend = |p: &Point3| {
            let (x, y, z) = (p.x, p.y, p.z);
            Point3::new(x + 0.06 * (3.0 * y).sin(), 1.1 * y + 0.25 * x * x, z + 0.2 * x * y)
        };
        let target: Vec<Point3> = source.iter().map(bend).collect();
        let triangles = grid.triangles().to_vec();
        (
            TriMesh::new(source, triangles.clone()).expect("valid sheet"),
            TriMesh::new(target, triangles).expect("valid warped sheet"),
        )
    }

    fn landmark_pairs(source: &TriMesh, target: &TriMesh) -> LandmarkPairs {
        // Vertices (i, j) of the 25 × 25 grid, inside the middle half.
        let picks = [(8, 8), (16, 8), (8, 16), (16, 16), (12, 12), (12, 7), (7, 13), (17, 12)];
        let idx: Vec<usize> = picks.iter().map(|&(i, j)| j * 25 + i).collect();
        LandmarkPairs {
            names: idx.iter().map(|i| format!("v{i}")).collect(),
            source: idx.iter().map(|&i| source.positions()[i]).collect(),
            target: idx.iter().map(|&i| target.positions()[i]).collect(),
            source_only: Vec::new(),
            target_only: Vec::new(),
        }
    }

    /// Mean distance of each stuck source vertex from its true counterpart.
    fn correspondence_error(options: &Options) -> (f32, Report) {
        let (source, target) = sheet_and_warped();
        let pairs = landmark_pairs(&source, &target);
        let p: Vec<Point3d> = pairs.source.iter().map(to_f64).collect();
        let q: Vec<Point3d> = pairs.target.iter().map(to_f64).collect();
        let landmark_tps = Tps::fit(&p, &q, 0.0).expect("landmarks are well posed");
        let bvh = MeshBvh::build(&target);
        let filter = MatchFilter::new(&target, options);
        let mut report = Report::default();
        let warped = refine(&source, &landmark_tps, &pairs, &bvh, &filter, options, &mut report)
            .expect("refits are well posed")
            .map_or_else(|| landmark_tps.apply_all(source.positions()), |r| r.warped);
        let hits = bvh.closest_points(&target, &warped);
        let error = hits
            .iter()
            .zip(target.positions())
            .map(|(h, truth)| (h.point - truth).norm())
            .sum::<f32>()
            / hits.len() as f32;
        (error, report)
    }

    #[test]
    fn refinement_reduces_the_sliding_of_a_single_stick() {
        let straight = Options { refine_iterations: 0, ..Options::default() };
        let (e_straight, _) = correspondence_error(&straight);
        let (e_refined, report) = correspondence_error(&Options::default());
        assert!(
            e_refined < 0.8 * e_straight,
            "refined {e_refined} should be under 0.8 × straight {e_straight} (measured 0.74)"
        );
        let iterations = &report.refine.iterations;
        assert_eq!(iterations.len(), Options::default().refine_iterations);
        assert!(iterations.iter().all(|it| it.border_pairs > 0), "the sheet's border is matched");
        let first = iterations[0].sample_distance.mean;
        let last = iterations[iterations.len() - 1].sample_distance.mean;
        assert!(last < first, "the skin approaches the target: {first} -> {last}");
    }

    #[test]
    fn without_border_matching_the_border_is_left_where_the_landmarks_put_it() {
        let (e_with, _) = correspondence_error(&Options::default());
        let (e_without, report) =
            correspondence_error(&Options { match_borders: false, ..Options::default() });
        assert!(e_with < e_without, "border pairs help: {e_with} vs {e_without}");
        assert!(report.refine.iterations.iter().all(|it| it.border_pairs == 0));
    }

    #[test]
    fn a_cropped_target_does_not_drag_the_skin_onto_its_edge() {
        // Keep the target's triangles whose corners all have y ≤ 0.2: the top of the
        // sheet is missing, and matches onto the new edge must be refused.
        let (_, full) = sheet_and_warped();
        let kept: Vec<[u32; 3]> = full
            .triangles()
            .iter()
            .filter(|t| t.iter().all(|&v| full.positions()[v as usize].y <= 0.2))
            .copied()
            .collect();
        let target = TriMesh::new(full.positions().to_vec(), kept).expect("cropped sheet");
        let options = Options::default();
        let filter = MatchFilter::new(&target, &options);
        let bvh = MeshBvh::build(&target);
        // A point above the crop, near the missing part, lands on the edge: not trusted.
        let above = Point3::new(0.0, 0.24, 0.02);
        let hit = bvh.closest(&target, above);
        assert_eq!(filter.judge(&Vector3::zeros(), &hit), Verdict::OnBorder);
        // A point over the kept part is trusted.
        let inside = bvh.closest(&target, Point3::new(0.0, -0.1, 0.01));
        assert_eq!(filter.judge(&Vector3::zeros(), &inside), Verdict::Trusted);
    }

    /// A flat sheet whose vertices are pushed up or down by a fixed pseudo-random
    /// amount of up to 0.7 of an edge: its face normals scatter by tens of degrees,
    /// while the surface as a whole faces +z.
    fn noisy_sheet() -> TriMesh {
        let flat = face_grid(20, 20);
        let bumped: Vec<Point3> = flat
            .positions()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let hash = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
                let wobble = (hash as f32 / (1u64 << 24) as f32 - 0.5) * 0.07;
                Point3::new(p.x, p.y, wobble)
            })
            .collect();
        flat.with_positions(bumped).expect("finite")
    }

    /// How many of the noisy sheet's triangles the filter judges not to face +z.
    fn normal_mismatches(steps: usize) -> usize {
        let target = noisy_sheet();
        let options =
            Options { match_max_angle: 30.0, match_normal_smoothing: steps, ..Options::default() };
        let filter = MatchFilter::new(&target, &options);
        (0..target.n_triangles() as u32)
            .filter(|&t| {
                let [a, b, c] = target.triangle_points(t as usize);
                let centre = Point3::from((a.coords + b.coords + c.coords) / 3.0);
                let hit = SurfacePoint {
                    triangle: t,
                    bary: [1.0 / 3.0; 3],
                    point: centre,
                    distance: 0.0,
                };
                filter.judge(&Vector3::z(), &hit) == Verdict::NormalMismatch
            })
            .count()
    }

    #[test]
    fn smoothed_normals_trust_the_matches_a_noisy_surface_would_refuse() {
        let raw = normal_mismatches(0);
        let smoothed = normal_mismatches(2);
        assert!(raw > 100, "raw face normals of the noisy sheet scatter: {raw} of 800 refused");
        assert!(smoothed * 4 < raw, "two umbrella steps: {smoothed} refused against {raw} raw");
    }

    /// A closed thin shell, as a voxel remesher makes of an open scan: the unit sphere
    /// facing out and, `thickness` under it, a second sphere facing in.
    fn thin_shell(thickness: f32) -> TriMesh {
        let outer = crate::geometry::test_util::icosphere(4);
        let n = outer.n_vertices() as u32;
        let mut positions = outer.positions().to_vec();
        positions.extend(outer.positions().iter().map(|p| p * (1.0 - thickness)));
        let mut triangles = outer.triangles().to_vec();
        triangles.extend(outer.triangles().iter().map(|t| [t[0] + n, t[2] + n, t[1] + n]));
        TriMesh::new(positions, triangles).expect("two spheres")
    }

    /// Points just under the outer sheet of [`thin_shell`]`(0.05)`, facing out, with their
    /// nearest matches: all on the inner sheet.
    fn points_under_the_skin(shell: &TriMesh, bvh: &MeshBvh) -> (Vec<Point3>, Vec<Vector3>) {
        let directions = [Vector3::x(), -Vector3::y(), Vector3::new(0.6, 0.0, 0.8)];
        let points: Vec<Point3> = directions.iter().map(|d| Point3::from(d * 0.96)).collect();
        for hit in bvh.closest_points(shell, &points) {
            assert!(
                (hit.point.coords.norm() - 0.95).abs() < 0.01,
                "{:?} is on the inner sheet",
                hit
            );
        }
        (points, directions.to_vec())
    }

    #[test]
    fn on_a_closed_shell_a_sample_facing_out_is_matched_to_the_outer_sheet() {
        let shell = thin_shell(0.05);
        let bvh = MeshBvh::build(&shell);
        let (points, normals) = points_under_the_skin(&shell, &bvh);
        let filter = MatchFilter::new(&shell, &Options::default());
        assert!(filter.seeks_compatible(), "the shell has no open border");
        let mut hits = bvh.closest_points(&shell, &points);
        let refused = judge_matches(&normals, &hits, &filter);
        assert!(refused.iter().all(|v| *v == Verdict::NormalMismatch), "{refused:?}");

        assert_eq!(filter.match_compatible(&bvh, &points, &normals, &mut hits), 3);
        for hit in &hits {
            assert!((hit.point.coords.norm() - 1.0).abs() < 0.01, "{hit:?} is on the outer sheet");
        }
        let verdicts = judge_matches(&normals, &hits, &filter);
        assert!(verdicts.iter().all(|v| *v == Verdict::Trusted), "{verdicts:?}");
    }

    #[test]
    fn compatible_matches_stay_within_their_distance_and_off_when_asked() {
        let shell = thin_shell(0.05);
        let bvh = MeshBvh::build(&shell);
        let (points, normals) = points_under_the_skin(&shell, &bvh);
        let nearest = bvh.closest_points(&shell, &points);
        // The outer sheet is 0.04 away, 1.2 % of the shell's diagonal (2√3).
        for options in [
            Options { compatible_matches: CompatibleMatches::Off, ..Options::default() },
            Options { compatible_match_distance: 0.01, ..Options::default() },
        ] {
            let filter = MatchFilter::new(&shell, &options);
            let mut hits = nearest.clone();
            assert_eq!(filter.match_compatible(&bvh, &points, &normals, &mut hits), 0);
            assert_eq!(hits, nearest);
        }
        // An open sheet is not searched unless `always`.
        let sheet = face_grid(4, 4);
        assert!(!MatchFilter::new(&sheet, &Options::default()).seeks_compatible());
        let always =
            Options { compatible_matches: CompatibleMatches::Always, ..Options::default() };
        assert!(MatchFilter::new(&sheet, &always).seeks_compatible());
    }

    #[test]
    fn stiffness_falls_geometrically_from_start_to_end() {
        let options = Options {
            refine_iterations: 3,
            refine_stiffness_start: 1.0,
            refine_stiffness_end: 0.01,
            ..Options::default()
        };
        let got: Vec<f64> = (0..3).map(|k| stiffness_at(&options, k)).collect();
        for (g, want) in got.iter().zip([1.0, 0.1, 0.01]) {
            assert!((g - want).abs() < 1e-12, "{got:?}");
        }
    }

    /// A 9×9 sheet with two one-cell holes, an "eye" up at (2, 6) and a "mouth" down at
    /// (6, 2), and landmarks named as the lip landmark files name them.
    fn sheet_with_two_openings() -> TriMesh {
        let grid = face_grid(9, 9);
        // face_grid makes two triangles per cell, row by row.
        let cell = |i: usize, j: usize| 2 * (j * 9 + i);
        let (eye, mouth) = (cell(2, 6), cell(6, 2));
        let triangles: Vec<[u32; 3]> = grid
            .triangles()
            .iter()
            .enumerate()
            .filter(|(t, _)| ![eye, eye + 1, mouth, mouth + 1].contains(t))
            .map(|(_, tri)| *tri)
            .collect();
        TriMesh::new(grid.positions().to_vec(), triangles).expect("valid sheet")
    }

    fn named(names: &[&str], at: Point3) -> LandmarkPairs {
        LandmarkPairs {
            names: names.iter().map(|n| (*n).to_owned()).collect(),
            source: vec![at; names.len()],
            target: vec![at; names.len()],
            ..LandmarkPairs::default()
        }
    }

    #[test]
    fn the_mouth_is_the_inner_loop_nearest_the_lip_landmarks() {
        let sheet = sheet_with_two_openings();
        let border = Border::of(&sheet);
        // The mouth hole's corners: vertices (6..=7, 2..=3) of the 10×10 lattice.
        let mouth: Vec<u32> = vec![26, 27, 36, 37];
        let near_mouth = Point3::new(0.7, 0.2, 0.0);
        let near_eye = Point3::new(0.3, 0.7, 0.0);
        let lips = named(&["lip_inner_0", "lip_inner_4"], near_mouth);
        assert_eq!(mouth_loop(&sheet, &border, &lips), mouth);
        // The corners alone (dev_sparse keeps lip_outer_00 and _06) find it too.
        let corners = named(&["lip_outer_00", "lip_outer_06"], near_mouth);
        assert_eq!(mouth_loop(&sheet, &border, &corners), mouth);
        // Inner-lip landmarks win over outer ones, wherever those are.
        let mut both = named(&["lip_outer_00"], near_eye);
        both.names.push("lip_inner_2".to_owned());
        both.source.push(near_mouth);
        both.target.push(near_mouth);
        assert_eq!(mouth_loop(&sheet, &border, &both), mouth);
        // No lip landmark: nothing is loosened. Never the outer cut, however near.
        assert!(mouth_loop(&sheet, &border, &named(&["eye_r_0"], near_mouth)).is_empty());
        let at_edge = named(&["lip_inner_0"], Point3::new(1.0, 0.0, 0.0));
        assert_eq!(mouth_loop(&sheet, &border, &at_edge), mouth);
    }

    #[test]
    fn near_duplicate_pairs_are_dropped_once() {
        let p = vec![
            Point3d::new(0.0, 0.0, 0.0),
            Point3d::new(0.0, 0.0, 0.0),
            Point3d::new(1.0, 0.0, 0.0),
        ];
        let q = vec![
            Point3d::new(0.0, 0.0, 0.0),
            Point3d::new(2.0, 0.0, 0.0),
            Point3d::new(1.0, 0.0, 0.0),
        ];
        let kept = drop_near_duplicates(&p, &q);
        assert_eq!(kept, vec![0, 2]);
        assert_eq!(q[kept[1]], Point3d::new(1.0, 0.0, 0.0));
    }

    /// The upper half (z > 0.05) of the unit icosphere: an open cap, its rim near the
    /// equator.
    fn dome() -> TriMesh {
        let sphere = crate::geometry::test_util::icosphere(3);
        let up = |v: u32| sphere.positions()[v as usize].z > 0.05;
        let kept: Vec<[u32; 3]> =
            sphere.triangles().iter().copied().filter(|t| t.iter().all(|&v| up(v))).collect();
        TriMesh::new(sphere.positions().to_vec(), kept).expect("a cap of the sphere")
    }

    /// [`dome`] closed as a voxel remesher closes an open scan: the dome facing out,
    /// `thickness` under it a second dome facing in, and a strip joining their rims; or,
    /// `capped`, the dome closed by a flat fan over its rim (no inner sheet).
    fn closed_dome(thickness: f32, capped: bool) -> TriMesh {
        let outer = dome();
        let n = outer.n_vertices() as u32;
        let rim: Vec<(u32, u32)> = Border::of(&outer)
            .edges()
            .into_iter()
            .map(|(t, k)| {
                let tri = outer.triangles()[t as usize];
                (tri[k as usize], tri[(k as usize + 1) % 3])
            })
            .collect();
        let mut positions = outer.positions().to_vec();
        let mut triangles = outer.triangles().to_vec();
        if capped {
            positions.push(Point3::new(0.0, 0.0, 0.05));
            triangles.extend(rim.iter().map(|&(a, b)| [b, a, n]));
        } else {
            positions.extend(outer.positions().iter().map(|p| p * (1.0 - thickness)));
            triangles.extend(outer.triangles().iter().map(|t| [t[0] + n, t[2] + n, t[1] + n]));
            triangles.extend(rim.iter().flat_map(|&(a, b)| [[b, a, a + n], [b, a + n, b + n]]));
        }
        TriMesh::new(positions, triangles).expect("a closed dome")
    }

    fn identity_warp() -> Tps {
        let corners = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            .map(|[x, y, z]| Point3d::new(x, y, z));
        Tps::fit(&corners, &corners, 0.0).expect("well-posed")
    }

    #[test]
    fn the_rim_of_a_closed_shell_is_where_its_outer_sheet_turns_under() {
        let skin = dome();
        let cut = Border::of(&skin).longest_loop(&skin);
        let shell = closed_dome(0.05, false);
        let filter = MatchFilter::new(&shell, &Options::default());
        assert!(filter.border.is_none(), "the shell is closed");
        let rim = outer_rim(&skin, &cut, &identity_warp(), &filter).expect("the shell has a rim");
        // One loop around the dome, on the outer sheet, near its edge (smoothed normals
        // turn within a ring or two of the strip).
        assert!(rim.len() > 20, "{} rim edges", rim.len());
        let (_, lengths) = shell.chains(&rim);
        assert_eq!(lengths.len(), 1);
        for &(t, k) in &rim {
            let p = shell.positions()[shell.triangles()[t as usize][k as usize] as usize];
            assert!((p.coords.norm() - 1.0).abs() < 1e-4 && p.z < 0.45, "{p:?} is on the rim");
        }
        // The source's cut pairs with it.
        let matching =
            BorderMatch::new(&skin, &Border::of(&skin), &filter, ClosedBorder::Rim(&rim));
        assert_eq!(matching.kind, TargetBorder::Rim);
        let normals = skin.vertex_normals();
        let pairs = matching.pairs(skin.positions(), &normals, &filter);
        assert!(
            pairs.len() * 2 > matching.vertices.len(),
            "{} of {} paired",
            pairs.len(),
            matching.vertices.len()
        );
    }

    #[test]
    fn a_closed_target_without_an_inner_sheet_has_no_rim() {
        let capped = closed_dome(0.05, true);
        let filter = MatchFilter::new(&capped, &Options::default());
        assert!(filter.border.is_none(), "the capped dome is closed");
        let skin = dome();
        let cut = Border::of(&skin).longest_loop(&skin);
        assert!(outer_rim(&skin, &cut, &identity_warp(), &filter).is_none());
    }
}
