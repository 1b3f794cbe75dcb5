//! Stage 4: layer structures warped by the dense correspondence (§5.4, Fig. 7).
//!
//! The landmark TPS knows the target only at a few points, so inner structures warped by
//! it drift away from the skin. Instead a second TPS is fitted on dense pairs
//! (r_i → STK(TPS(r_i))) at `dense_centres` farthest-point samples of the skin. Its
//! residual over all skin vertices is reported.
//!
//! Each influence object is then carried one of three ways ([`LayerMapping`], chosen by
//! its mean depth d under the source skin, D the source skin's bounding-box diagonal):
//! - **surface** (d ≤ `surface_layer_depth` · D, `surface_layers`: muscle sheets, fat
//!   layers): each vertex
//!   p with skin anchor q (triangle, barycentrics; `surface_layer_anchor`: by default
//!   p's foot along the skin's interpolated normals, searched from its nearest skin point
//!   facing the way the layer does, see `surface_anchors`) goes to the same barycentrics on
//!   the stuck skin q', plus its offset turned from the source skin normal to the stuck
//!   skin normal and scaled: p' = q' + s L R (p − q), R the landmark warp's rotation and L
//!   the least rotation taking R n_q onto n_q', and s the declared unit ratio
//!   (`layer_depth_scale: units`; the landmarks' ∛|det A| with `landmarks` or without
//!   declared units): tissue is about as thick under a large face as under a small one.
//!   The layer keeps its depth
//!   and follows the dense correspondence vertex by vertex, not the TPS's smooth average
//!   of it.
//! - **rigid** (deeper, `rigid_layers`: teeth, eyeballs, tongue): the similarity
//!   x ↦ s R x + t that best fits the dense warp over the object's vertices (Umeyama),
//!   with, for an object the skin does not wrap (`rigid_layer_scale: auto`: under a
//!   quarter of its vertices within the surface depth), the scale s of the skin
//!   correspondence's own similarity within three of the object's RMS radii: 20 mm deep
//!   behind the lips the TPS extrapolates from soft tissue and shrank the teeth. Bone-
//!   parented inner structures move rigidly in every pose of the rig, so the transfer keeps
//!   their shape as well; the nodes that carry them follow the same similarity (see
//!   [`crate::transfer::skeleton`]), so an eye joint stays at its eyeball's centre and the
//!   jaw pivot keeps its place relative to the lower teeth. The two eyeballs' pivots go
//!   where the dense warp puts them, evened out about the face's mirror plane (stage
//!   `mirror_pivots`, [`crate::transfer::mirror`]).
//!
//!   Rotation (stage `rigid_turn`, option `rigid_layer_turn`): an object not pinned at its
//!   joint (the teeth, tongue and gums) keeps the head's turn R_h
//!   ([`crate::transfer::turn`]) instead of the Umeyama rotation, with the least-squares
//!   scale along it and the centroids matched, s = Σ (y − ȳ)·R_h(x − x̄) / Σ |x − x̄|². In
//!   the ICT identities the teeth turn 0.2–2.6° from the head's pose, while the dense
//!   warp's fit, extrapolated under the lips, turned them 2.3–5.5° (1–3.5° from the truth,
//!   against 0.5–1.3° with R_h on the development targets). The teeth move little for it
//!   (the error is their position, 1.8–5 mm), but the jaw hinge, 75 mm behind them, moves
//!   with them (`rigid_layer_joints`) and took that rotation error at its lever arm: see
//!   the skeleton's figures. An eyeball keeps the warp's rotation about its pinned centre
//!   (with R_h: eyeball error 0.97 → 2.38 mm on dev_sparse, 0.81 → 1.18 on dev_units).
//! - **warp** (otherwise): every vertex through the dense TPS, normals by J⁻ᵀn.
//!
//! The Fig. 15 figure is computed here: each influence vertex's distance to the source
//! skin before, and to the target skin after.

use rayon::prelude::*;

use serde::Serialize;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::closest::SurfacePoint;
use crate::geometry::foot::normal_foot;
use crate::geometry::math::{
    Matrix3d, Point3, Point3d, Quaternion, Vector3, Vector3d, centroid_and_radius, to_f32, to_f64,
};
use crate::geometry::mesh::{Adjacency, TriMesh};
use crate::geometry::procrustes::{
    Similarity, angle_between, fit_similarity, fit_similarity_with_rotation,
};
use crate::geometry::sampling::farthest_point_sample;
use crate::geometry::smooth::smooth_vector_field;
use crate::geometry::tps::Tps;
use crate::geometry::walk::SurfaceWalk;
use crate::rig::landmarks::LandmarkPairs;
use crate::rig::{InfluenceObject, NodeId, Primitive, PrimitiveMode, Rig};
use crate::transfer::mirror::mirror_pivot_targets;
use crate::transfer::options::{RigidLayerScale, SurfaceAnchor};
use crate::transfer::refine::{LastRefit, fit_dropping_coincident};
use crate::transfer::report::{InfluenceReport, Summary};
use crate::transfer::sparse::SparseWarp;
use crate::transfer::{Options, Report, TransferError};

/// The dense warp: source scene space to target scene space.
#[derive(Debug, Clone)]
pub struct DenseWarp {
    pub tps: Tps,
}

impl DenseWarp {
    /// Warps one point.
    #[must_use]
    pub fn apply(&self, p: Point3d) -> Point3d {
        self.tps.apply(p)
    }
}

/// Fits the dense TPS on farthest-point-sampled pairs of source and stuck positions.
///
/// # Errors
/// [`TransferError::DenseTps`] when the samples are degenerate even after dropping
/// centres whose stuck positions coincide.
pub fn fit_dense_warp(
    source_mesh: &TriMesh,
    stuck: &[Point3],
    landmarks: &LandmarkPairs,
    options: &Options,
    report: &mut Report,
) -> Result<DenseWarp, TransferError> {
    let samples = farthest_point_sample(source_mesh.positions(), options.dense_centres);
    let targets = smoothed_targets(source_mesh, stuck, options.dense_pair_smoothing);
    let mut p: Vec<Point3d> =
        samples.iter().map(|&i| to_f64(&source_mesh.positions()[i])).collect();
    let mut q: Vec<Point3d> = samples.iter().map(|&i| to_f64(&targets[i])).collect();
    if options.dense_landmarks {
        p.extend(landmarks.source.iter().map(to_f64));
        q.extend(landmarks.target.iter().map(to_f64));
    }
    // Two samples may stick to the same target point: one of them is dropped.
    let tps = fit_dropping_coincident(&p, &q, None, options.dense_regularisation)
        .map_err(TransferError::DenseTps)?;
    report_residual(&tps, source_mesh, stuck, options, report);
    Ok(DenseWarp { tps })
}

/// The dense warp from the pairs of the `refine` stage's last refit (trusted samples,
/// border and landmark pairs) with `dense_regularisation`, every pair as tight as the
/// others: the refit already averages the stick's sideways jitter out, so the layers need
/// no second sampling of the stuck skin. The teeth sit behind the lips and the eyeballs
/// under the lids, so the mouth's border pairs, loosened for the skin
/// (`mouth_border_looseness`), hold the layers at full strength (with the mouth at 30:
/// inner structures 2.535 → 2.490 mm on dev_decimated, 1.274 → 1.236 on dev_units, 3.360
/// → 3.322 on dev_sparse against the loosened refit itself; eye joints within 3 %). When
/// the last refit used the same smoothing and no loosened pair, its TPS and its warp of
/// the skin (`warped`) are the answer, not fitted again.
///
/// # Errors
/// [`TransferError::DenseTps`] when the pairs are degenerate.
pub fn fit_refined_warp(
    source_mesh: &TriMesh,
    stuck: &[Point3],
    (refit, warped): (&LastRefit, &[Point3]),
    options: &Options,
    report: &mut Report,
) -> Result<DenseWarp, TransferError> {
    if refit.stiffness == options.dense_regularisation && !refit.loosened {
        report_residual_of(&refit.tps, warped, stuck, options, report);
        return Ok(DenseWarp { tps: refit.tps.clone() });
    }
    let (p, q) = &refit.pairs;
    let tps = fit_dropping_coincident(p, q, None, options.dense_regularisation)
        .map_err(TransferError::DenseTps)?;
    report_residual(&tps, source_mesh, stuck, options, report);
    Ok(DenseWarp { tps })
}

fn report_residual(
    tps: &Tps,
    source_mesh: &TriMesh,
    stuck: &[Point3],
    options: &Options,
    report: &mut Report,
) {
    report_residual_of(tps, &tps.apply_all(source_mesh.positions()), stuck, options, report);
}

/// The residual |TPS(r) − STK(r)| over the skin, given `fitted` = TPS(r).
fn report_residual_of(
    tps: &Tps,
    fitted: &[Point3],
    stuck: &[Point3],
    options: &Options,
    report: &mut Report,
) {
    let residual: Vec<f64> =
        fitted.iter().zip(stuck).map(|(a, b)| f64::from((a - b).norm())).collect();
    report.layers.n_centres = tps.n_centres();
    report.layers.regularisation = options.dense_regularisation;
    report.layers.residual = Summary::of(&residual);
}

/// The stuck positions with their displacement field r|_F − r smoothed over the source
/// mesh (`iterations` umbrella steps, λ = 0.5): the stick's tangential jitter averages out
/// before the pairs drive the dense TPS.
fn smoothed_targets(source_mesh: &TriMesh, stuck: &[Point3], iterations: usize) -> Vec<Point3> {
    if iterations == 0 {
        return stuck.to_vec();
    }
    let mut field: Vec<Vector3> =
        stuck.iter().zip(source_mesh.positions()).map(|(s, r)| s - r).collect();
    smooth_vector_field(source_mesh.vertex_adjacency(), &mut field, iterations, 0.5);
    source_mesh.positions().iter().zip(&field).map(|(r, d)| r + d).collect()
}

/// How an influence object was carried onto the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LayerMapping {
    /// Every vertex through the dense TPS.
    #[default]
    Warp,
    /// Every vertex at its skin point's correspondence plus its turned, scaled offset.
    Surface,
    /// The similarity that best fits the dense warp over the object.
    Rigid,
}

/// Where a rigid layer's scale came from (`rigid_layer_scale`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleFrom {
    /// The dense warp's fit over the object's vertices.
    Warp,
    /// The skin correspondence's similarity around the object.
    Skin,
}

/// Where a rigid layer's rotation came from (`rigid_layer_turn`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationFrom {
    /// The dense warp's fit over the object's vertices.
    Warp,
    /// The head's turn ([`crate::transfer::turn`]).
    Turn,
}

/// A rigid layer's rotation: where it came from, and how far (degrees) it is from the
/// dense warp's own fit over the object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RigidTurn {
    pub from: RotationFrom,
    pub angle_from_warp: f64,
}

/// A rigid layer's scale (target units per source unit) and where it came from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RigidScale {
    pub scale: f64,
    pub from: ScaleFrom,
}

/// The carried influence objects, and the similarity of each rigid one (by its node).
#[derive(Debug, Clone)]
pub struct Layers {
    pub objects: Vec<InfluenceObject>,
    pub rigid: Vec<(NodeId, Similarity)>,
}

/// The scale of surface-layer depths (option `layer_depth_scale`, see
/// [`SparseWarp::tissue_scale`]), recorded in the report's `scale`.
pub fn depth_scale(warp: &SparseWarp, options: &Options, report: &mut Report) -> f64 {
    let (scale, from) = warp.tissue_scale(options.layer_depth_scale);
    report.scale.layer_depths = scale;
    report.scale.layer_depths_from = from.to_owned();
    scale
}

/// What the surface mapping needs of the skin on both sides.
pub struct SkinPair<'a> {
    pub source_mesh: &'a TriMesh,
    /// STK(TPS(r)) per skin vertex (the dense correspondence).
    pub stuck: &'a [Point3],
    /// Target units per source unit of depths under the skin ([`depth_scale`]).
    pub scale: f64,
    /// The landmark warp's rotation (polar part of its linear map): how the target is turned.
    pub rotation: Matrix3d,
    /// The head's turn (`shape_turn`), the rotation of the skin the head bone carries.
    pub turn: Matrix3d,
    /// The source and target landmark positions the warps used (stage `mirror_pivots`).
    pub landmarks: (&'a [Point3], &'a [Point3]),
}

/// Where the influence objects sit under the source skin: each object's vertices (all
/// primitives), their nearest skin points and their mean depth. It depends on the source
/// rig alone, so [`crate::transfer::run`] computes it while `refine` runs on the other
/// core (refine's TPS factorisations run on one thread), and keeps it in the
/// [`crate::transfer::SourceWork`] it is given, for the next transfer of the rig.
pub struct Placement {
    before: Vec<Vec<Point3>>,
    hits: Vec<Vec<SurfacePoint>>,
    depths: Vec<f32>,
    /// The source skin's BVH, for the surface layers' anchors ([`surface_anchors`]).
    bvh: MeshBvh,
}

/// Finds the [`Placement`] of every influence object of `source` under its skin.
#[must_use]
pub fn place_influences(source: &Rig, source_mesh: &TriMesh) -> Placement {
    let source_bvh = MeshBvh::build(source_mesh);
    // One batch of queries for all objects: most are deep (teeth, eyeballs), where each
    // search is slow, and one large batch is searched in Morton order on every thread.
    let before: Vec<Vec<Point3>> = source
        .influences
        .iter()
        .map(|object| object.primitives.iter().flat_map(|p| p.positions.iter().copied()).collect())
        .collect();
    let hits = split_like(&before, source_bvh.closest_points(source_mesh, &before.concat()));
    let depths: Vec<f32> = hits
        .iter()
        .map(|h| h.iter().map(|h| h.distance).sum::<f32>() / h.len().max(1) as f32)
        .collect();
    Placement { before, hits, depths, bvh: source_bvh }
}

/// Carries every influence object of `source`, placed under the skin as `placement`
/// says, onto the target ([`LayerMapping`]) and reports its distance to the skin on both
/// sides.
#[must_use]
pub fn warp_influences(
    source: &Rig,
    placement: &Placement,
    dense: &DenseWarp,
    skin: &SkinPair<'_>,
    target: (&MeshBvh, &TriMesh),
    options: &Options,
    report: &mut Report,
) -> Layers {
    let (target_bvh, target_mesh) = target;
    let Placement { before, hits, depths, bvh: source_bvh } = placement;
    let source_mesh = skin.source_mesh;
    let frames = SkinFrames::of(skin);
    let surface_depth = options.surface_layer_depth * source_mesh.diagonal();
    let shallow = |depth: f32| depth <= surface_depth;
    let deep: Vec<bool> = depths.iter().map(|&d| options.rigid_layers && !shallow(d)).collect();
    let vertices: Vec<&[Point3]> = before.iter().map(Vec::as_slice).collect();
    let pivots = pivots(source, &vertices, &deep);
    // Where each pivot goes: the dense warp's image, the eyes' evened out about the face's
    // mirror plane (stage `mirror_pivots`).
    let mut pivot_targets: Vec<Option<Point3d>> =
        pivots.iter().map(|p| p.map(|p| dense.apply(p))).collect();
    report.layers.mirror = mirror_pivot_targets(
        &pivots,
        &mut pivot_targets,
        skin.landmarks,
        options.pivot_mirror_share,
    );
    let contacts: Vec<f64> = hits.iter().map(|h| skin_contact(h, surface_depth)).collect();
    let mut rigid = Vec::new();
    let mut scales = vec![None; source.influences.len()];
    let mut turns = vec![None; source.influences.len()];
    let mut anchor_counts = vec![None; source.influences.len()];
    let walk = std::cell::OnceCell::new();
    let carried: Vec<(LayerMapping, Vec<Primitive>)> = source
        .influences
        .iter()
        .enumerate()
        .map(|(k, object)| {
            let similarity = deep[k]
                .then(|| {
                    let turned = options.rigid_layer_turn && pivots[k].is_none();
                    let pinned = pivots[k].zip(pivot_targets[k]);
                    let (fit, turn) =
                        rigid_fit(&before[k], dense, pinned, turned.then_some(&skin.turn))?;
                    turns[k] = Some(turn);
                    Some(scaled_fit(fit, &before[k], pivots[k], contacts[k], skin, options))
                })
                .flatten();
            if options.surface_layers && shallow(depths[k]) {
                let skin =
                    (source_mesh, source_bvh, walk.get_or_init(|| SurfaceWalk::new(source_mesh)));
                let (anchors, count) =
                    surface_anchors(object, &before[k], &hits[k], skin, &frames, options);
                anchor_counts[k] = Some(count);
                (LayerMapping::Surface, carry_on_skin(&object.primitives, &anchors, &frames))
            } else if let Some((sim, from)) = similarity {
                rigid.push((object.node, sim));
                scales[k] = Some(RigidScale { scale: sim.scale, from });
                (
                    LayerMapping::Rigid,
                    object.primitives.iter().map(|p| move_rigidly(p, &sim)).collect(),
                )
            } else {
                (
                    LayerMapping::Warp,
                    object.primitives.iter().map(|p| warp_primitive(p, dense)).collect(),
                )
            }
        })
        .collect();
    let after: Vec<Vec<Point3>> = carried
        .iter()
        .map(|(_, primitives)| {
            primitives.iter().flat_map(|p| p.positions.iter().copied()).collect()
        })
        .collect();
    let target_hits = split_like(&after, target_bvh.closest_points(target_mesh, &after.concat()));
    let objects = source
        .influences
        .iter()
        .zip(carried)
        .zip(hits.iter().zip(&target_hits))
        .enumerate()
        .map(|(k, ((object, (mapping, primitives)), (hits, target_hits)))| {
            let mut entry = influence_report(
                &object.mesh_name,
                mapping,
                hits.iter().map(|h| h.distance).collect(),
                target_hits.iter().map(|h| h.distance).collect(),
                skin.scale,
            );
            entry.skin_contact = contacts[k];
            entry.rigid_scale = scales[k];
            entry.rigid_turn = turns[k].filter(|_| mapping == LayerMapping::Rigid);
            entry.anchors = anchor_counts[k];
            report.influence_objects.push(entry);
            InfluenceObject { node: object.node, mesh_name: object.mesh_name.clone(), primitives }
        })
        .collect();
    Layers { objects, rigid }
}

/// `flat` cut into consecutive pieces as long as the `parts`.
fn split_like<T, U>(parts: &[Vec<T>], flat: Vec<U>) -> Vec<Vec<U>> {
    let mut rest = flat.into_iter();
    parts.iter().map(|part| rest.by_ref().take(part.len()).collect()).collect()
}

/// Per influence object, the world origin of the node carrying its node when that node
/// carries no other deep layer and lies within the object (within its RMS radius of its
/// centroid: an eye joint at its eyeball's centre, not the jaw hinge behind the teeth):
/// the pivot its similarity turns about, pinned where the dense warp puts the joint, so
/// the joint stays at the centre of what it rotates.
fn pivots(source: &Rig, vertices: &[&[Point3]], deep: &[bool]) -> Vec<Option<Point3d>> {
    let world = source.world_matrices();
    let parent = |object: &InfluenceObject| source.nodes.get(object.node.0).and_then(|n| n.parent);
    let carried = source.children_per_node(
        source.influences.iter().zip(deep).filter(|(_, d)| **d).map(|(object, _)| object.node),
    );
    source
        .influences
        .iter()
        .zip(vertices.iter().zip(deep))
        .map(|(object, (points, &deep))| {
            let NodeId(p) = parent(object).filter(|_| deep)?;
            let pivot = Point3d::new(world[p][(0, 3)], world[p][(1, 3)], world[p][(2, 3)]);
            (carried[p] == 1 && lies_within(&pivot, points)).then_some(pivot)
        })
        .collect()
}

/// Whether `p` is within the RMS radius of `points` of their centroid.
fn lies_within(p: &Point3d, points: &[Point3]) -> bool {
    if points.is_empty() {
        return false;
    }
    let (centre, radius) = centroid_and_radius(points.iter().map(to_f64));
    (p - centre).norm() <= radius
}

/// The similarity that best fits the dense warp over an object's `points`; with a
/// `pivot` (source point, where it goes), its translation is then set so the pivot goes
/// there.
fn rigid_fit(
    points: &[Point3],
    dense: &DenseWarp,
    pivot: Option<(Point3d, Point3d)>,
    turn: Option<&Matrix3d>,
) -> Option<(Similarity, RigidTurn)> {
    let from: Vec<Point3d> = points.iter().map(to_f64).collect();
    let to: Vec<Point3d> = dense.tps.apply_all(points).iter().map(to_f64).collect();
    let mut sim = fit_similarity(&from, &to)?;
    let mut rotation_from = RotationFrom::Warp;
    let mut angle_from_warp = 0.0;
    if let Some(turned) =
        turn.and_then(|rotation| fit_similarity_with_rotation(&from, &to, rotation))
    {
        angle_from_warp = angle_between(&turned.rotation, &sim.rotation);
        rotation_from = RotationFrom::Turn;
        sim = turned;
    }
    if let Some((pivot, to)) = pivot {
        sim.translation = to.coords - sim.rotation * pivot.coords * sim.scale;
    }
    Some((sim, RigidTurn { from: rotation_from, angle_from_warp }))
}

/// The share of an object's vertices within `depth` of the source skin: how much of it the
/// skin wraps (an eyeball under its lids about half, the teeth a tenth).
fn skin_contact(hits: &[SurfacePoint], depth: f32) -> f64 {
    let near = hits.iter().filter(|h| h.distance <= depth).count();
    near as f64 / hits.len().max(1) as f64
}

/// The least share of an object's vertices near the skin for the skin to set its scale
/// (`rigid_layer_scale: auto`): the eyeballs are at 0.57 and the teeth and tongue at
/// 0.09–0.12 of the ICT rig (within 1.5 % of its diagonal).
const SKIN_HELD: f64 = 0.25;

/// How far around an object the skin's similarity sets its scale, in RMS radii of the
/// object: most of the face around the teeth, so the lips' own fullness averages out.
const SKIN_SCALE_RADII: f64 = 3.0;

/// `fit` with the scale [`RigidLayerScale`] chooses: for `skin` (or `auto` on an object
/// the skin does not wrap), the scale of the skin correspondence's similarity around the
/// object, the rotation kept and the anchor (`pivot`, else the object's centroid) sent
/// where `fit` sends it.
fn scaled_fit(
    fit: Similarity,
    points: &[Point3],
    pivot: Option<Point3d>,
    contact: f64,
    skin: &SkinPair<'_>,
    options: &Options,
) -> (Similarity, ScaleFrom) {
    let from_skin = match options.rigid_layer_scale {
        RigidLayerScale::Warp => false,
        RigidLayerScale::Skin => true,
        RigidLayerScale::Auto => contact < SKIN_HELD,
    };
    if !from_skin {
        return (fit, ScaleFrom::Warp);
    }
    let (centre, radius) = centroid_and_radius(points.iter().map(to_f64));
    let Some(scale) = skin_scale(centre, radius, skin) else {
        return (fit, ScaleFrom::Warp);
    };
    (rescaled(fit, scale, pivot.unwrap_or(centre)), ScaleFrom::Skin)
}

/// The scale of the similarity taking the source skin within [`SKIN_SCALE_RADII`] times
/// an object's RMS `radius` of its `centre` to the stuck skin (`None` with fewer than
/// three such vertices).
fn skin_scale(centre: Point3d, radius: f64, skin: &SkinPair<'_>) -> Option<f64> {
    let reach = SKIN_SCALE_RADII * radius;
    let (from, to): (Vec<Point3d>, Vec<Point3d>) = skin
        .source_mesh
        .positions()
        .iter()
        .zip(skin.stuck)
        .map(|(r, q)| (to_f64(r), to_f64(q)))
        .filter(|(r, _)| (r - centre).norm() <= reach)
        .unzip();
    fit_similarity(&from, &to).map(|sim| sim.scale).filter(|s| s.is_finite() && *s > 0.0)
}

/// `sim` with another scale and the same rotation, sending `anchor` where `sim` does.
fn rescaled(sim: Similarity, scale: f64, anchor: Point3d) -> Similarity {
    let image = sim.apply(&anchor);
    let translation = image.coords - sim.rotation * anchor.coords * scale;
    Similarity { scale, rotation: sim.rotation, translation }
}

/// `p` moved by `sim`, its normals turned.
pub(crate) fn move_rigidly(p: &Primitive, sim: &Similarity) -> Primitive {
    let positions = p.positions.iter().map(|x| to_f32(&sim.apply(&to_f64(x)))).collect();
    let normals = p
        .normals
        .as_ref()
        .map(|normals| normals.iter().map(|n| sim.turn(&n.cast::<f64>()).cast::<f32>()).collect());
    Primitive { mode: p.mode, positions, normals, indices: p.indices.clone() }
}

/// Vertex normals of the skin before and after the stick.
struct SkinFrames<'a> {
    skin: &'a SkinPair<'a>,
    rotation: Quaternion,
    source_normals: Vec<Vector3>,
    stuck_normals: Vec<Vector3>,
}

impl<'a> SkinFrames<'a> {
    fn of(skin: &'a SkinPair<'a>) -> Self {
        let source_normals = skin.source_mesh.vertex_normals();
        // The stuck skin shares the source's triangles; a degenerate stuck mesh (it cannot
        // be built) keeps the source normals, so offsets are only scaled, not turned.
        let stuck_normals = skin
            .source_mesh
            .vertex_normals_at(skin.stuck)
            .unwrap_or_else(|_| source_normals.clone());
        let rotation = Quaternion::from_matrix(&skin.rotation);
        Self { skin, rotation, source_normals, stuck_normals }
    }

    /// Where a point `p` whose nearest source skin point is `hit` goes.
    fn carry(&self, p: &Point3, hit: &SurfacePoint) -> (Point3, Quaternion) {
        let tri = self.skin.source_mesh.triangles()[hit.triangle as usize];
        let blend = |field: &[Point3]| -> Vector3d {
            (0..3)
                .map(|k| field[tri[k] as usize].coords.cast::<f64>() * f64::from(hit.bary[k]))
                .sum()
        };
        let blend_dir = |field: &[Vector3]| -> Vector3d {
            (0..3).map(|k| field[tri[k] as usize].cast::<f64>() * f64::from(hit.bary[k])).sum()
        };
        let on_target = blend(self.skin.stuck);
        // The global turn, then the local one that takes the turned source normal onto the
        // stuck skin's: exact for a target that is a turned, scaled copy of the source.
        let turned = self.rotation * blend_dir(&self.source_normals);
        let local = Quaternion::rotation_between(&turned, &blend_dir(&self.stuck_normals))
            .unwrap_or_else(Quaternion::identity);
        let turn = local * self.rotation;
        let offset = (p - hit.point).cast::<f64>() * self.skin.scale;
        (Point3d::from(on_target + turn * offset).cast::<f32>(), turn)
    }
}

/// How a surface layer's vertices were anchored on the source skin
/// (`surface_layer_anchor`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct AnchorCount {
    /// Vertices whose nearest skin point faced away from them (another sheet of the skin,
    /// such as the mouth's lining behind a cheek muscle), anchored on the nearest skin
    /// point facing the way they do instead.
    pub facing_turned: usize,
    /// Vertices anchored at their foot along the skin's normals ([`normal_foot`]); the
    /// rest kept their (facing) nearest point.
    pub feet: usize,
}

/// Where each vertex of a surface layer hangs from the source skin: its nearest skin
/// point (`nearest`); else the nearest skin point facing the way the layer does at it
/// ([`facing_anchors`], `facing`); and with `normal` (the default), from there its foot
/// along the skin's interpolated normals, where an offset layer's vertex hangs from
/// exactly ([`feet_of`]). `hits` are the vertices' nearest skin points.
fn surface_anchors(
    object: &InfluenceObject,
    points: &[Point3],
    hits: &[SurfacePoint],
    (mesh, bvh, walk): (&TriMesh, &MeshBvh, &SurfaceWalk),
    frames: &SkinFrames<'_>,
    options: &Options,
) -> (Vec<SurfacePoint>, AnchorCount) {
    let normals: Vec<Vector3> =
        object.primitives.iter().flat_map(|p| p.normals.iter().flatten().copied()).collect();
    if options.surface_layer_anchor == SurfaceAnchor::Nearest || normals.len() != points.len() {
        return (hits.to_vec(), AnchorCount::default());
    }
    let (mut anchors, facing_turned) = facing_anchors(points, &normals, hits, mesh, bvh);
    let mut feet = 0;
    if options.surface_layer_anchor == SurfaceAnchor::Normal {
        let skin = (mesh, walk, frames.source_normals.as_slice());
        let found = feet_of(object, points, &anchors, skin);
        for (anchor, foot) in anchors.iter_mut().zip(found) {
            if let Some(foot) = foot {
                *anchor = foot;
                feet += 1;
            }
        }
    }
    (anchors, AnchorCount { facing_turned, feet })
}

/// The nearest skin point of each layer vertex among the skin's faces that turn the way
/// its `normals` do (the layer's side of the skin set by most of its `hits`), and how
/// many of them differ from `hits`.
fn facing_anchors(
    points: &[Point3],
    normals: &[Vector3],
    hits: &[SurfacePoint],
    mesh: &TriMesh,
    bvh: &MeshBvh,
) -> (Vec<SurfacePoint>, usize) {
    let facing_of = |t: u32, n: &Vector3| mesh.face_normal(t as usize).dot(n);
    let agreement: f32 = hits.iter().zip(normals).map(|(h, n)| facing_of(h.triangle, n)).sum();
    let side = if agreement < 0.0 { -1.0 } else { 1.0 };
    let faces_away = |i: usize, t: u32| facing_of(t, &normals[i]) * side <= 0.0;
    let away: Vec<usize> = (0..points.len()).filter(|&i| faces_away(i, hits[i].triangle)).collect();
    let queries: Vec<Point3> = away.iter().map(|&i| points[i]).collect();
    let turned =
        bvh.closest_points_where(mesh, &queries, mesh.diagonal(), |j, t| !faces_away(away[j], t));
    let mut anchors = hits.to_vec();
    let mut count = 0;
    for (&i, hit) in away.iter().zip(turned) {
        if let Some(hit) = hit {
            anchors[i] = hit;
            count += 1;
        }
    }
    (anchors, count)
}

/// Each layer vertex's foot along the skin's vertex `normals` ([`normal_foot`]), searched
/// from its anchor; a vertex whose search leaves the skin (its anchor across the mouth's
/// border from its foot, on the lip's rim) starts again from a neighbour's foot in the
/// layer, for up to [`FOOT_PASSES`] rounds.
fn feet_of(
    object: &InfluenceObject,
    points: &[Point3],
    anchors: &[SurfacePoint],
    (mesh, walk, normals): (&TriMesh, &SurfaceWalk, &[Vector3]),
) -> Vec<Option<SurfacePoint>> {
    let foot_from = |p: &Point3, start: &SurfacePoint| normal_foot(mesh, walk, normals, *p, start);
    let mut feet: Vec<Option<SurfacePoint>> =
        points.par_iter().zip(anchors).map(|(p, a)| foot_from(p, a)).collect();
    let neighbours = layer_neighbours(object, points.len());
    for _ in 0..FOOT_PASSES {
        let found: Vec<(usize, SurfacePoint)> = (0..points.len())
            .filter(|&i| feet[i].is_none())
            .filter_map(|i| {
                let mut starts = neighbours.neighbours(i).iter().filter_map(|&j| feet[j as usize]);
                starts.find_map(|start| foot_from(&points[i], &start)).map(|f| (i, f))
            })
            .collect();
        if found.is_empty() {
            break;
        }
        for (i, foot) in found {
            feet[i] = Some(foot);
        }
    }
    feet
}

/// Rounds of starting a surface layer's missing feet from their neighbours' feet.
const FOOT_PASSES: usize = 8;

/// The vertex adjacency along the triangles of an object's primitives (vertices numbered
/// across primitives, as [`Placement`] lists them); none for points and lines, nor for
/// a triangle with a corner out of its primitive.
fn layer_neighbours(object: &InfluenceObject, n: usize) -> Adjacency {
    let mut triangles = Vec::new();
    let mut start = 0u32;
    for p in &object.primitives {
        let count = p.positions.len() as u32;
        if p.mode == PrimitiveMode::Triangles {
            let corners = p.indices.clone().unwrap_or_else(|| (0..count).collect());
            triangles.extend(
                corners
                    .chunks_exact(3)
                    .filter(|tri| tri.iter().all(|&v| v < count))
                    .map(|tri| [start + tri[0], start + tri[1], start + tri[2]]),
            );
        }
        start += count;
    }
    Adjacency::of_triangles(n, &triangles)
}

/// The surface mapping of every primitive of one object; `hits` are its vertices' anchors
/// on the source skin ([`surface_anchors`]), in primitive order.
fn carry_on_skin(
    primitives: &[Primitive],
    hits: &[SurfacePoint],
    frames: &SkinFrames<'_>,
) -> Vec<Primitive> {
    let mut start = 0;
    primitives
        .iter()
        .map(|p| {
            let hits = &hits[start..start + p.positions.len()];
            start += p.positions.len();
            let carried: Vec<(Point3, Quaternion)> =
                p.positions.par_iter().zip(hits).map(|(x, h)| frames.carry(x, h)).collect();
            let normals = p.normals.as_ref().map(|normals| {
                normals
                    .iter()
                    .zip(&carried)
                    .map(|(n, (_, turn))| (turn * n.cast::<f64>()).cast::<f32>())
                    .collect()
            });
            Primitive {
                mode: p.mode,
                positions: carried.into_iter().map(|(x, _)| x).collect(),
                normals,
                indices: p.indices.clone(),
            }
        })
        .collect()
}

fn warp_primitive(p: &Primitive, dense: &DenseWarp) -> Primitive {
    let positions = dense.tps.apply_all(&p.positions);
    let normals = p.normals.as_ref().map(|normals| {
        p.positions
            .par_iter()
            .zip(normals.par_iter())
            .map(|(x, n)| {
                let j = dense.tps.jacobian(to_f64(x));
                let m = j.try_inverse().map(|inv| inv.transpose());
                let mapped = m.map_or(n.cast::<f64>(), |m| m * n.cast::<f64>());
                let len = mapped.norm();
                if len > 0.0 { (mapped / len).cast::<f32>() } else { *n }
            })
            .collect::<Vec<Vector3>>()
    });
    Primitive { mode: p.mode, positions, normals, indices: p.indices.clone() }
}

fn influence_report(
    name: &str,
    mapping: LayerMapping,
    source: Vec<f32>,
    target: Vec<f32>,
    scale: f64,
) -> InfluenceReport {
    let scale = if scale > 0.0 { scale } else { 1.0 };
    let n = source.len().max(1) as f64;
    let depth_change_mean = source
        .iter()
        .zip(&target)
        .map(|(&s, &t)| (f64::from(t) / scale - f64::from(s)).abs())
        .sum::<f64>()
        / n;
    InfluenceReport {
        name: name.to_owned(),
        mapping,
        n_vertices: source.len(),
        source_summary: Summary::of_f32(&source),
        target_summary: Summary::of_f32(&target),
        source_distance_to_skin: source,
        target_distance_to_skin: target,
        depth_change_mean,
        skin_contact: 0.0,
        rigid_scale: None,
        rigid_turn: None,
        anchors: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::icosphere;

    fn hit_at(distance: f32) -> SurfacePoint {
        SurfacePoint { triangle: 0, bary: [1.0, 0.0, 0.0], point: Point3::origin(), distance }
    }

    /// A similarity turning half a radian about z, scaling by 2, moving by (1, 2, 3).
    fn turned() -> Similarity {
        let rotation = *nalgebra::Rotation3::from_axis_angle(&Vector3d::z_axis(), 0.5).matrix();
        Similarity { scale: 2.0, rotation, translation: Vector3d::new(1.0, 2.0, 3.0) }
    }

    #[test]
    fn skin_contact_is_the_share_of_vertices_within_the_depth() {
        let hits = [hit_at(0.5), hit_at(1.0), hit_at(1.5), hit_at(3.0)];
        assert!((skin_contact(&hits, 1.0) - 0.5).abs() < 1e-12);
        assert_eq!(skin_contact(&[], 1.0), 0.0);
    }

    #[test]
    fn rescaled_keeps_the_rotation_and_the_anchors_image() {
        let sim = turned();
        let anchor = Point3d::new(0.3, -0.2, 0.7);
        let out = rescaled(sim, 1.5, anchor);
        assert_eq!(out.scale, 1.5);
        assert_eq!(out.rotation, sim.rotation);
        assert!((out.apply(&anchor) - sim.apply(&anchor)).norm() < 1e-12);
        let other = Point3d::new(1.3, -0.2, 0.7);
        let moved = out.apply(&other) - out.apply(&anchor);
        assert!((moved.norm() - 1.5).abs() < 1e-12, "{moved}");
    }

    /// A skin grown 1.2× about its centre: a deep object the skin barely touches takes
    /// that scale with `auto`, keeps the warp's with `warp`, and one it wraps keeps the
    /// warp's too.
    #[test]
    fn the_skin_sets_the_scale_of_an_object_it_does_not_wrap() {
        let source_mesh = icosphere(2);
        let stuck: Vec<Point3> = source_mesh.positions().iter().map(|p| p * 1.2).collect();
        let rotation = Matrix3d::identity();
        let skin = SkinPair {
            source_mesh: &source_mesh,
            stuck: &stuck,
            scale: 1.0,
            rotation,
            turn: rotation,
            landmarks: (&[], &[]),
        };
        let inside: Vec<Point3> =
            source_mesh.positions().iter().map(|p| Point3::from(p.coords * 0.5)).collect();
        let fit = Similarity { scale: 0.9, rotation, translation: Vector3d::zeros() };
        let mut options = Options::default();

        let (sim, from) = scaled_fit(fit, &inside, None, 0.1, &skin, &options);
        assert_eq!(from, ScaleFrom::Skin);
        assert!((sim.scale - 1.2).abs() < 1e-5, "{}", sim.scale);
        // The object's centre (the origin) stays where the warp's fit put it.
        assert!(sim.translation.norm() < 1e-6, "{}", sim.translation);

        let (sim, from) = scaled_fit(fit, &inside, None, 0.6, &skin, &options);
        assert_eq!((from, sim.scale), (ScaleFrom::Warp, 0.9));

        options.rigid_layer_scale = RigidLayerScale::Warp;
        let (_, from) = scaled_fit(fit, &inside, None, 0.1, &skin, &options);
        assert_eq!(from, ScaleFrom::Warp);
        options.rigid_layer_scale = RigidLayerScale::Skin;
        let (_, from) = scaled_fit(fit, &inside, None, 0.6, &skin, &options);
        assert_eq!(from, ScaleFrom::Skin);
    }

    /// A sheet made by moving every vertex of a coarse sphere inward along its normal: its
    /// vertices hang from their own skin vertices (`normal`), not from the nearest points,
    /// which lie on the faces beside them (`nearest`).
    #[test]
    fn an_offset_sheet_hangs_from_the_vertices_it_was_made_from() {
        let mesh = icosphere(2);
        let normals = mesh.vertex_normals();
        let points: Vec<Point3> =
            mesh.positions().iter().zip(&normals).map(|(x, n)| x - n * 0.2).collect();
        let object = InfluenceObject {
            node: NodeId(0),
            mesh_name: "Sheet".into(),
            primitives: vec![Primitive {
                mode: PrimitiveMode::Triangles,
                positions: points.clone(),
                normals: Some(normals.clone()),
                indices: Some(mesh.triangles().iter().flatten().copied().collect()),
            }],
        };
        let bvh = MeshBvh::build(&mesh);
        let walk = SurfaceWalk::new(&mesh);
        let hits = bvh.closest_points(&mesh, &points);
        let stuck = mesh.positions().to_vec();
        let skin = SkinPair {
            source_mesh: &mesh,
            stuck: &stuck,
            scale: 1.0,
            rotation: Matrix3d::identity(),
            turn: Matrix3d::identity(),
            landmarks: (&[], &[]),
        };
        let frames = SkinFrames::of(&skin);
        let mut options = Options::default();
        let (anchors, count) =
            surface_anchors(&object, &points, &hits, (&mesh, &bvh, &walk), &frames, &options);
        assert_eq!(count, AnchorCount { facing_turned: 0, feet: points.len() });
        for (anchor, x) in anchors.iter().zip(mesh.positions()) {
            assert!((anchor.point - x).norm() < 1e-5, "{anchor:?} for {x}");
        }
        options.surface_layer_anchor = SurfaceAnchor::Nearest;
        let (anchors, count) =
            surface_anchors(&object, &points, &hits, (&mesh, &bvh, &walk), &frames, &options);
        assert_eq!(count, AnchorCount::default());
        assert!(anchors.iter().zip(mesh.positions()).all(|(a, x)| (a.point - x).norm() > 1e-3));
    }

    #[test]
    fn layer_neighbours_follow_the_triangles_across_primitives() {
        let triangle = |offset: f32| Primitive {
            mode: PrimitiveMode::Triangles,
            positions: (0..3).map(|k| Point3::new(offset + k as f32, 0.0, 0.0)).collect(),
            normals: None,
            indices: None,
        };
        let object = InfluenceObject {
            node: NodeId(0),
            mesh_name: "Two".into(),
            primitives: vec![triangle(0.0), triangle(10.0)],
        };
        let neighbours = layer_neighbours(&object, 6);
        assert_eq!(neighbours.neighbours(0), [1, 2]);
        assert_eq!(neighbours.neighbours(4), [3, 5]);
    }
}
