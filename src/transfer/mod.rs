//! The transfer pipeline of Orvalho, Zacur and Susin (§5–6): a landmark thin-plate
//! spline, STK dense correspondence, layer structures warped by the dense
//! correspondence, closest-point attribute and weight transfer, shapes mapped by the
//! TPS's linear part (Eq. 5), the skeleton re-bound, and the clips adapted.
//!
//! Each stage is a function in its own module that takes what the earlier stages made
//! and returns a plain value, so a stage can be replaced (a better correspondence, a
//! local shape mapping) without touching the others. [`run`] wires them in order:
//!
//! 1. [`sparse`]: landmarks resolved and paired by name; landmarks the others contradict
//!    left out (beyond the paper, `landmark_outliers`; `drop_landmark_outliers: false`
//!    keeps them); TPS fitted (Eq. 1–3); the skin warped.
//! 2. [`orientation`] (beyond the paper; `orient_target`): a target wound inside out is
//!    matched against its reversed winding. [`refine`] (beyond the paper;
//!    `refine_iterations: 0` skips it): the warp re-fitted
//!    on trusted closest-point, border-to-border and landmark pairs with falling stiffness;
//!    on a closed target a sample whose nearest point faces away is matched to the nearest
//!    one facing its way (`compatible_matches`).
//! 3. [`stick`]: every warped skin vertex moved to its closest target point (Eq. 4).
//! 4. [`relax`] (beyond the paper; `relax_iterations: 0` skips it): the stick's correction
//!    smoothed over the skin and re-projected, so neighbours slide together.
//! 5. [`correspondence`]: every target vertex located on the stuck source surface (§5.5),
//!    on a triangle facing its way (beyond the paper; `facing_correspondence`); matches
//!    torn from their neighbours' moved back among them ([`tears`], beyond the paper;
//!    `mend_tears`).
//! 6. [`layers`]: a TPS on farthest-point-sampled dense pairs warps the influence
//!    objects (§5.4), with the paper's Fig. 15 distances.
//! 7. [`attributes`]: custom attributes and skin weights interpolated (§5.5, §5.6.1).
//! 8. [`shapes`]: shape deltas mapped by the similarity part of the landmark TPS (or its
//!    linear part, Eq. 5), carried, smoothed (§6.1).
//! 9. [`skeleton`]: node frames moved by the dense warp, bind matrices recomputed (§5.6).
//! 10. [`animation`]: clips kept; translation keys adapted by the shapes' delta map (§6.2).
//!
//! Invariant: the pipeline is pure. It never touches files, the network or a clock other
//! than for the stage timings in the report; results do not depend on the thread count.

pub mod animation;
pub mod attributes;
pub mod correspondence;
pub mod denoise;
pub mod layers;
pub mod mirror;
pub mod options;
pub mod orientation;
pub mod parts;
pub mod pose;
pub mod refine;
pub mod relax;
pub mod report;
pub mod shapes;
pub mod skeleton;
pub mod sparse;
pub mod stick;
pub mod tears;
pub mod turn;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

pub use options::Options;
pub use report::Report;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::laplacian::laplacian_weights;
use crate::geometry::math::Point3;
use crate::geometry::mesh::{MeshError, TriMesh};
pub use crate::geometry::tps::Side;
use crate::geometry::tps::TpsError;
use crate::rig::landmarks::{LandmarkError, Landmarks};
use crate::rig::{Rig, RigError, SurfaceMesh};

/// The stages, in the order [`run`] calls them; names appear in progress and the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Landmarks,
    Tps,
    Refine,
    Stick,
    Relax,
    Correspondence,
    Layers,
    Attributes,
    Shapes,
    Skeleton,
    Animation,
}

impl Stage {
    /// All stages in order.
    pub const ALL: [Stage; 11] = [
        Stage::Landmarks,
        Stage::Tps,
        Stage::Refine,
        Stage::Stick,
        Stage::Relax,
        Stage::Correspondence,
        Stage::Layers,
        Stage::Attributes,
        Stage::Shapes,
        Stage::Skeleton,
        Stage::Animation,
    ];

    /// The stage's stable name.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Stage::Landmarks => "landmarks",
            Stage::Tps => "tps",
            Stage::Refine => "refine",
            Stage::Stick => "stk",
            Stage::Relax => "relax",
            Stage::Correspondence => "correspondence",
            Stage::Layers => "layers",
            Stage::Attributes => "attributes",
            Stage::Shapes => "shapes",
            Stage::Skeleton => "skeleton",
            Stage::Animation => "animation",
        }
    }

    /// Fraction of the pipeline done when this stage starts.
    #[must_use]
    pub fn start_fraction(self) -> f32 {
        let idx = Stage::ALL.iter().position(|&s| s == self).unwrap_or(0);
        idx as f32 / Stage::ALL.len() as f32
    }
}

/// Why a transfer could not be done.
#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    #[error("{side} landmarks: {source}")]
    Landmarks { side: Side, source: LandmarkError },
    #[error(
        "only {shared} landmark names are shared by source and target; at least {needed} \
         non-coplanar ones are needed (source only: {source_only:?}; target only: {target_only:?})"
    )]
    TooFewSharedLandmarks {
        shared: usize,
        needed: usize,
        source_only: Vec<String>,
        target_only: Vec<String>,
    },
    #[error(
        "{side} landmarks lie off the {side} mesh: their median distance from its surface is \
         {median:.4} and the farthest, {farthest:?}, is {max:.4} off, against the mesh's \
         bounding-box diagonal of {diagonal:.4}; landmark positions must be in the {side} \
         file's scene coordinates and units"
    )]
    LandmarksOffMesh { side: Side, median: f64, max: f64, farthest: String, diagonal: f64 },
    #[error("landmark warp: {0}")]
    LandmarkTps(TpsError),
    #[error("dense warp of the inner structures: {0}")]
    DenseTps(TpsError),
    #[error("{side} mesh: {source}")]
    Mesh { side: Side, source: MeshError },
    #[error("options: {0}")]
    Options(#[from] options::OptionsError),
    #[error("source rig: {0}")]
    Rig(#[from] RigError),
    #[error("output rig is inconsistent (a bug): {0}")]
    Output(RigError),
    #[error("the transfer was canceled")]
    Canceled,
}

/// What a transfer is given.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a> {
    pub source: &'a Rig,
    pub source_landmarks: &'a Landmarks,
    pub target: &'a SurfaceMesh,
    pub target_landmarks: &'a Landmarks,
    /// What earlier transfers of the same `source` computed from it alone, to reuse and
    /// to fill (see [`SourceWork`]); `None` computes it afresh.
    pub source_work: Option<&'a SourceWork>,
}

/// What a transfer computes from the source rig alone, kept beside a parsed rig so that
/// the next transfer of the same rig skips it: a rig is made once and used many times,
/// and the service's workers keep the rigs they parsed ([`crate::jobs::source_cache`]).
/// Today that is where the influence objects sit under the source skin
/// ([`layers::Placement`]): nearest-point queries from some 12k teeth, eyeball and muscle
/// vertices up to centimetres under the skin of the ICT rig, a slow kind of query
/// (about 30 ms on two cores, run beside `refine`). The first transfer fills it; later
/// ones read it (the report's `layers.placement_reused`).
///
/// A `SourceWork` belongs to the rig it was first used with. One given with another rig
/// (another skin or other influence objects, by a hash of their positions and
/// triangles) is ignored and the work done afresh.
#[derive(Default)]
pub struct SourceWork {
    /// The [`fingerprint`] of the rig the first transfer that used this was given.
    of: std::sync::OnceLock<u64>,
    placement: std::sync::OnceLock<layers::Placement>,
}

impl std::fmt::Debug for SourceWork {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SourceWork")
            .field("placed", &self.placement.get().is_some())
            .finish_non_exhaustive()
    }
}

impl SourceWork {
    /// Whether a transfer has filled this in.
    #[must_use]
    pub fn is_filled(&self) -> bool {
        self.placement.get().is_some()
    }

    /// The kept placement, or `place()`'s, kept. `place` runs outside the cell's lock: it
    /// searches in parallel, and a rayon thread waiting inside a lock can pick up another
    /// job's task that wants the same lock. Two jobs that start together may then both
    /// place the objects; the first to finish is kept (they are equal).
    fn placement_or(&self, place: impl FnOnce() -> layers::Placement) -> &layers::Placement {
        self.placement.get().unwrap_or_else(|| {
            let placed = place();
            self.placement.get_or_init(|| placed)
        })
    }

    /// Whether this can serve `rig` with its skin `mesh`: it becomes theirs if it is
    /// no rig's yet, and serves only the skin and influence objects it became (a guard
    /// against a cache handing over another rig's work, whose hits index other skin
    /// triangles).
    fn serves(&self, rig: &Rig, mesh: &TriMesh) -> bool {
        let of = fingerprint(rig, mesh);
        *self.of.get_or_init(|| of) == of
    }
}

/// A hash of the skin's positions and triangles and of the influence objects' positions:
/// everything [`SourceWork`] keeps is a function of them (about 0.5 ms for the ICT rig).
fn fingerprint(source: &Rig, source_mesh: &TriMesh) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    let points = |hasher: &mut std::collections::hash_map::DefaultHasher, points: &[Point3]| {
        points.len().hash(hasher);
        for p in points {
            p.coords.iter().for_each(|x| x.to_bits().hash(hasher));
        }
    };
    points(&mut hasher, source_mesh.positions());
    source_mesh.triangles().hash(&mut hasher);
    for object in &source.influences {
        for primitive in &object.primitives {
            points(&mut hasher, &primitive.positions);
        }
    }
    hasher.finish()
}

/// What a transfer produces.
#[derive(Debug, Clone)]
pub struct Output {
    pub rig: Rig,
    pub report: Report,
}

/// Observers of a running transfer: progress reports and cooperative cancellation.
#[derive(Default, Clone, Copy)]
pub struct Hooks<'a> {
    /// Called when each stage starts, with the fraction of the pipeline done.
    pub progress: Option<&'a (dyn Fn(Stage, f32) + Sync)>,
    /// Checked between stages; when set, the transfer stops with [`TransferError::Canceled`].
    pub cancel: Option<&'a AtomicBool>,
}

struct Clock<'a> {
    hooks: Hooks<'a>,
    started: Option<(Stage, Instant)>,
    timings: Vec<report::StageTime>,
}

impl<'a> Clock<'a> {
    fn new(hooks: Hooks<'a>) -> Self {
        Self { hooks, started: None, timings: Vec::new() }
    }

    /// Closes the running stage, checks for cancellation and opens `stage`.
    fn enter(&mut self, stage: Stage) -> Result<(), TransferError> {
        self.close();
        if self.hooks.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(TransferError::Canceled);
        }
        if let Some(progress) = self.hooks.progress {
            progress(stage, stage.start_fraction());
        }
        self.started = Some((stage, Instant::now()));
        Ok(())
    }

    fn close(&mut self) {
        if let Some((stage, t0)) = self.started.take() {
            self.timings.push(report::StageTime {
                stage: stage.name().into(),
                ms: t0.elapsed().as_secs_f64() * 1e3,
            });
        }
    }
}

/// The target as the pipeline matches against it, and its BVH: with `orient_target`,
/// faces wound against their neighbours turned back, and the whole reversed when the
/// vote finds it wound inside out (see [`orientation`]).
fn oriented_target(
    source_mesh: &TriMesh,
    warped: &[Point3],
    target_mesh: TriMesh,
    options: &Options,
    report: &mut Report,
) -> (TriMesh, MeshBvh) {
    if !options.orient_target {
        let bvh = MeshBvh::build(&target_mesh);
        return (target_mesh, bvh);
    }
    // Faces wound against their neighbours first, so the vote sees one surface.
    let (target_mesh, rewound) = match target_mesh.consistently_wound() {
        Some((rewound, turned)) => {
            report.warnings.push(orientation::rewound_warning(turned, target_mesh.n_triangles()));
            (rewound, turned)
        }
        None => (target_mesh, 0),
    };
    let bvh = MeshBvh::build(&target_mesh);
    let max_distance = options.match_max_distance * target_mesh.diagonal();
    let mut vote = orientation::vote(source_mesh, warped, &target_mesh, &bvh, max_distance);
    vote.flipped = vote.facing_away > vote.facing;
    vote.rewound = rewound;
    report.orientation = vote;
    if !vote.flipped {
        return (target_mesh, bvh);
    }
    report.warnings.push(orientation::warning(&vote));
    let reversed = orientation::reversed(&target_mesh);
    let bvh = MeshBvh::build(&reversed);
    (reversed, bvh)
}

/// Transfers the source rig onto the target surface.
///
/// # Errors
/// [`TransferError`] for bad landmarks, degenerate landmark sets, meshes the geometry core
/// rejects, options out of range, or cancellation.
pub fn run(input: Input<'_>, options: &Options, hooks: Hooks<'_>) -> Result<Output, TransferError> {
    // Each parallel loop started from a thread outside rayon's pool is handed to a pool
    // thread and waited for, even when it is too small to split; on a worker thread it
    // runs inline. The pipeline has dozens of such loops over the 11k-vertex skin, so it
    // runs on a worker (the service's jobs already do; the CLI and library callers get
    // the global pool).
    if rayon::current_thread_index().is_none() {
        return rayon::scope(|_| run_on_worker(input, options, hooks));
    }
    run_on_worker(input, options, hooks)
}

/// [`run`], on a rayon worker thread.
fn run_on_worker(
    input: Input<'_>,
    options: &Options,
    hooks: Hooks<'_>,
) -> Result<Output, TransferError> {
    options.validate()?;
    input.source.validate()?;
    let mut clock = Clock::new(hooks);
    let mut report = Report { version: 1, ..Report::default() };

    clock.enter(Stage::Landmarks)?;
    let (mut pairs, target_landmarks) = sparse::pair_landmarks(&input, &mut report)?;
    // A target sculpted with its mouth open is matched by the source posed so (`open_mouth`):
    // every later stage runs on the posed rig.
    let posed = pose::posed_source(input.source, &pairs, options, &mut report)
        .map_err(|source| TransferError::Mesh { side: Side::Source, source })?;
    let posed_rig;
    let input = match posed {
        Some((rig, landmarks)) => {
            posed_rig = rig;
            pairs.source = landmarks;
            // What a worker keeps of the rig is the rest rig's: the posed one is used once,
            // and must not claim the rig's kept work with its own fingerprint.
            Input { source: &posed_rig, source_work: None, ..input }
        }
        None => input,
    };
    let source_skin = &input.source.skin.surface;
    let source_mesh = TriMesh::new(source_skin.positions.clone(), source_skin.triangles.clone())
        .map_err(|source| TransferError::Mesh { side: Side::Source, source })?;
    let target_mesh = TriMesh::new(input.target.positions.clone(), input.target.triangles.clone())
        .map_err(|source| TransferError::Mesh { side: Side::Target, source })?;
    // The noise filter comes first: every later stage matches against the target's
    // surface (the output keeps the vertices as given).
    let denoise::Denoised { target_mesh, noise: target_noise } =
        denoise::denoised(target_mesh, options, &mut report)
            .map_err(|source| TransferError::Mesh { side: Side::Target, source })?;
    let pairs = sparse::drop_outliers(pairs, &source_mesh, options, &mut report);
    // Landmarks that name a vertex or a triangle lie on the skin; only positions can be
    // off it, and only then is the source skin's tree built here.
    if !input.source_landmarks.all_on_mesh() {
        let source_side = (pairs.names.as_slice(), pairs.source.as_slice());
        let bvh = MeshBvh::build(&source_mesh);
        report.landmarks.off_source =
            sparse::check_on_mesh(Side::Source, source_side, (&bvh, &source_mesh), &mut report)?;
    }

    clock.enter(Stage::Tps)?;
    let warp =
        sparse::fit(&pairs, sparse::DeclaredUnits::of(&input), &source_mesh, options, &mut report)?;

    clock.enter(Stage::Refine)?;
    let (target_mesh, target_bvh) =
        oriented_target(&source_mesh, &warp.warped, target_mesh, options, &mut report);
    let target_side = (pairs.names.as_slice(), pairs.target.as_slice());
    report.landmarks.off_target =
        sparse::check_on_mesh(Side::Target, target_side, (&target_bvh, &target_mesh), &mut report)?;
    let filter = refine::MatchFilter::new(&target_mesh, options);
    // Refinement runs its TPS factorisations on one thread; the work that needs only the
    // inputs runs beside it on the other core: where the influence objects sit under the
    // source skin (the layers stage's slow deep queries; kept in `SourceWork` for the
    // next transfer of this rig), and what the paper's single stick of the landmark warp
    // would have folded (for the report's before/after).
    let fresh = SourceWork::default();
    let source_work =
        input.source_work.filter(|w| w.serves(input.source, &source_mesh)).unwrap_or(&fresh);
    report.layers.placement_reused = source_work.is_filled();
    let (refined, (folds_straight, placement)) = rayon::join(
        || {
            refine::refine(
                &source_mesh,
                &warp.tps,
                &pairs,
                &target_bvh,
                &filter,
                options,
                &mut report,
            )
        },
        || {
            let folds_straight = (options.refine_iterations > 0).then(|| {
                let straight = target_bvh.closest_points(&target_mesh, &warp.warped);
                let stuck: Vec<_> = straight.iter().map(|h| h.point).collect();
                stick::count_folds(source_mesh.triangles(), &warp.warped, &stuck).0
            });
            let placement =
                source_work.placement_or(|| layers::place_influences(input.source, &source_mesh));
            (folds_straight, placement)
        },
    );
    let refined = refined?;
    if let Some(folds) = folds_straight {
        report.refine.folds_straight = folds;
    }
    // Without refinement the landmark warp stands.
    let warped = refined.as_ref().map_or(&warp.warped, |r| &r.warped);

    clock.enter(Stage::Stick)?;
    let mut stuck = stick::stick(
        &source_mesh,
        warped,
        &target_mesh,
        target_bvh,
        options.stick_trusted_only.then_some(&filter),
        &mut report,
    );

    clock.enter(Stage::Relax)?;
    // How uncertain the landmarks leave the warp (measured by the `landmark_outliers`
    // screen on the pairs the warps used): it sets relax's rounds and the shapes' filter.
    let landmark_spread =
        sparse::landmark_spread(report.landmarks.leave_one_out.median, warp.scale, &source_mesh);
    let pins = if options.relax_pin_landmarks && options.relax_iterations > 0 {
        relax::landmark_pins(
            &source_mesh,
            &pairs.source,
            &warp.warped,
            &target_mesh,
            &stuck.target_bvh,
        )
    } else {
        Vec::new()
    };
    // The skin's Laplacian weights (`skin_laplacian`), for relax and the lookup surface.
    let skin_weights = (options.relax_iterations > 0 || options.correspondence_smoothing_steps > 0)
        .then(|| laplacian_weights(&source_mesh, options.skin_laplacian.weights()))
        .flatten();
    let constraints = relax::Constraints {
        target_mesh: &target_mesh,
        skin_weights: skin_weights.as_deref(),
        filter: options.stick_trusted_only.then_some(&filter),
        pins: &pins,
        borders: refined
            .as_ref()
            .and_then(|r| r.borders.as_ref())
            .filter(|_| options.relax_hold_borders)
            .map(|matching| relax::BorderHold { matching, filter: &filter }),
        landmark_spread,
    };
    relax::relax(&source_mesh, warped, &mut stuck, constraints, options, &mut report);
    report.warnings.extend(stick::fold_warning(&report));
    report.warnings.extend(stick::uncovered_warning(&report, options.match_max_distance));

    clock.enter(Stage::Correspondence)?;
    let skin = correspondence::StuckSkin {
        source_mesh: &source_mesh,
        stuck: &stuck,
        warped,
        weights: skin_weights.as_deref(),
    };
    let mut corr = correspondence::locate(skin, &target_mesh, options, &mut report)
        .map_err(|source| TransferError::Mesh { side: Side::Source, source })?;

    clock.enter(Stage::Layers)?;
    let turn = turn::shape_turn(
        input.source,
        &source_mesh,
        &target_mesh,
        &corr,
        &warp,
        options,
        &mut report,
    );
    let refit = refined.as_ref().and_then(|r| Some((r.last.as_ref()?, r.warped.as_slice())));
    let dense = match refit {
        Some(refit) if options.layers_from_refine => {
            layers::fit_refined_warp(&source_mesh, &stuck.positions, refit, options, &mut report)?
        }
        _ => layers::fit_dense_warp(&source_mesh, &stuck.positions, &pairs, options, &mut report)?,
    };
    let mut layers = layers::warp_influences(
        input.source,
        placement,
        &dense,
        &layers::SkinPair {
            source_mesh: &source_mesh,
            stuck: &stuck.positions,
            scale: layers::depth_scale(&warp, options, &mut report),
            rotation: warp.rotation,
            turn,
            landmarks: (&pairs.source, &pairs.target),
        },
        (&stuck.target_bvh, &target_mesh),
        options,
        &mut report,
    );

    let bound = if options.bind_target_parts {
        let loose = parts::loose_parts(&target_mesh, &stuck.target_bvh, &pairs.target);
        let scene = parts::Scene {
            source: input.source,
            positions: &input.target.positions,
            objects: &layers.objects,
            source_mesh: &source_mesh,
            stuck: &stuck.positions,
        };
        parts::bind(&loose, &scene, options, &mut report)
    } else {
        Vec::new()
    };
    if options.fit_target_parts {
        parts::fit_objects(&bound, &input.target.positions, &mut layers, &mut report);
    }

    clock.enter(Stage::Attributes)?;
    let attributes =
        attributes::transfer_attributes(&input.source.skin, &corr, options, &mut report);
    let mut weights = attributes::transfer_weights(input.source, &corr, options, &mut report);
    if !bound.is_empty() {
        parts::apply(&bound, &mut weights, &mut corr, &mut report);
        attributes::count_weights(input.source, &weights, &mut report);
    }
    correspondence::warn_beyond_source(&mut report);

    clock.enter(Stage::Shapes)?;
    let delta = shapes::DeltaMap::of(&warp, &turn, options, &mut report);
    let shapes = shapes::transfer_shapes(
        &input.source.skin.shapes,
        &corr,
        shapes::Warps {
            sparse: &warp,
            dense: &dense,
            turn: &turn,
            delta: &delta,
            landmark_spread,
            target_noise,
        },
        &source_mesh,
        &target_mesh,
        options,
        &mut report,
    );

    clock.enter(Stage::Skeleton)?;
    let frames = skeleton::move_nodes(
        input.source,
        &dense,
        &turn,
        &layers.rigid,
        options.rigid_layer_joints,
    );
    report.layers.rigid_joints =
        frames.following.iter().map(|j| input.source.nodes[j.0].name.clone()).collect();

    clock.enter(Stage::Animation)?;
    let clips = animation::adapt_clips(input.source, &frames, &delta, &mut report);
    report.n_clips = clips.len();

    let source = input.source;
    let skin = crate::rig::Skin {
        node: source.skin.node,
        surface: SurfaceMesh { name: source.skin.surface.name.clone(), ..input.target.clone() },
        joints: source.skin.joints.clone(),
        skin_name: source.skin.skin_name.clone(),
        weights,
        attributes,
        shapes,
        default_shape_weights: source.skin.default_shape_weights.clone(),
    };
    let inverse_bind = skeleton::inverse_bind_matrices(&frames.world, &skin.joints);
    let rig = Rig {
        nodes: frames.nodes,
        skin,
        inverse_bind,
        influences: layers.objects,
        clips,
        landmarks: target_landmarks,
    };
    rig.validate().map_err(TransferError::Output)?;
    clock.close();
    report.timings = clock.timings;
    Ok(Output { rig, report })
}
