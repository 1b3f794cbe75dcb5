//! Stage `target_parts` (option `bind_target_parts`, beyond the paper): inner structures
//! modelled in the target mesh itself.
//!
//! A head exported with its eyes, teeth or tongue in the one mesh has pieces that the
//! skin correspondence must not animate. Located on the nearest skin like every other
//! vertex, an eyeball took the eyelid's weights and blink deltas: on dev_permuted with
//! the truth's eyeballs in the mesh, `eyeBlink_L` dented 1,164 of their 3,140 vertices by
//! up to 9.5 mm, and no eyeball turned with its eye joint.
//!
//! A *loose part* is a connected piece of the target (over its welded topology, so a UV
//! seam splits nothing) that holds no landmark and is not the largest piece. It is bound
//! to the transferred influence object O nearest it when the median distance d of its
//! vertices to O's surface satisfies
//!
//!   d ≤ `target_part_max_offset` · r_O  and  d < d_skin,
//!
//! r_O being O's RMS radius about its centroid and d_skin the part's median distance to
//! the stuck skin (a piece of skin left loose by a scan lies on the skin, not on a
//! tooth). A bound part's vertices take weight 1 on the joint that carries O (O's node or
//! its nearest ancestor among the skin's joints) and no shape deltas, so the part moves
//! as O does in every pose: an eyeball turns with its eye joint, the lower teeth open
//! with the jaw. Its attributes stay those of the skin nearest it, and it no longer
//! counts as beyond the source's surface. A part bound to nothing keeps the skin's
//! correspondence, and a warning counts such parts (a rough voxel remesh leaves a few
//! loose specks: 8 pieces, 506 vertices on voxel_thin4).
//!
//! On dev_permuted with the truth's structures appended the transferred eyeballs lie
//! 0.66–0.70 mm (median) from the target's own, against their RMS radius of 15 mm; the
//! teeth and tongue 1.2–2.0 mm from theirs (radius 27–33 mm), every other structure
//! 2.5 mm and more.
//!
//! Then the target says where its eyes and teeth are, which the skin does not
//! ([`fit_objects`], option `fit_target_parts`): each rigid object bound to parts is
//! fitted onto them by a point-to-plane ICP of its similarity, and the nodes following
//! that similarity move with it. On `make_stress_targets.py`'s eyes_in / mouth_in (GLB),
//! eye joints 0.90 → 0.014 mm from the truth's, eyeballs 1.14 → 0.05 mm, teeth and
//! tongue 2.4–2.7 → 0.05–0.07 mm, the jaw hinge 3.12 → 0.008 mm.

use rayon::prelude::*;
use serde::Serialize;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::closest::SurfacePoint;
use crate::geometry::math::{
    Matrix3d, Point3, Point3d, Vector3d, centroid_and_radius, median, to_f32, to_f64,
};
use crate::geometry::mesh::TriMesh;
use crate::geometry::procrustes::{Similarity, angle_between};
use crate::rig::{InfluenceObject, NodeId, Rig, SkinWeights};
use crate::transfer::correspondence::Correspondence;
use crate::transfer::layers::{Layers, move_rigidly};
use crate::transfer::{Options, Report};

/// Stage `target_parts`: the loose parts of the target and what they were bound to.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TargetPartsReport {
    /// Whether the stage ran (`bind_target_parts`).
    pub ran: bool,
    /// Connected pieces of the target besides the skin: no landmark on them, not the
    /// largest.
    pub loose_parts: usize,
    /// Their vertices.
    pub loose_vertices: usize,
    /// The parts bound to an influence object, one entry per object.
    pub bound: Vec<BoundReport>,
}

/// The loose parts bound to one influence object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoundReport {
    /// The influence object's node.
    pub object: String,
    /// The joint its vertices follow.
    pub joint: String,
    pub parts: usize,
    pub vertices: usize,
    /// The largest of the parts' median distances to the object's surface (target units).
    pub median_offset: f64,
    /// The object's RMS radius (target units).
    pub object_radius: f64,
    /// How a rigid object was moved onto its parts (`fit_target_parts`); `None` when it
    /// was not (not rigid, option off, or the fit did not bring it nearer).
    pub fit: Option<PartFitReport>,
}

/// A rigid object fitted onto the target's own model of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartFitReport {
    pub iterations: usize,
    /// The parts' RMS distance to the object's surface before and after (target units).
    pub rms_before: f64,
    pub rms_after: f64,
    /// How far the fit moved the object's centroid (target units), and its scale factor.
    pub moved: f64,
    pub scale: f64,
}

/// The loose parts bound to one influence object: their vertices follow one joint
/// rigidly.
#[derive(Debug, Clone, PartialEq)]
pub struct Bound {
    /// Index into the influence objects.
    pub object: usize,
    /// Index into the skin's joints.
    pub joint: u16,
    pub vertices: Vec<u32>,
}

/// The connected pieces of `target` that hold none of `landmarks` (target positions,
/// each counted on the piece of its nearest surface point) and are not the largest; each
/// as its vertices, copies along seams included. Vertices no triangle uses are in none.
#[must_use]
pub fn loose_parts(target: &TriMesh, bvh: &MeshBvh, landmarks: &[Point3]) -> Vec<Vec<u32>> {
    let (label, sizes) = pieces(target);
    if sizes.len() < 2 {
        return Vec::new();
    }
    let mut skin = vec![false; sizes.len()];
    if let Some(largest) = (0..sizes.len()).max_by_key(|&p| (sizes[p], std::cmp::Reverse(p))) {
        skin[largest] = true;
    }
    for &landmark in landmarks {
        let hit = bvh.closest(target, landmark);
        let corner = target.triangles()[hit.triangle as usize][0] as usize;
        if let Some(p) = label[corner] {
            skin[p as usize] = true;
        }
    }
    let mut parts: Vec<Vec<u32>> = vec![Vec::new(); sizes.len()];
    for (v, p) in label.iter().enumerate() {
        if let Some(p) = p.filter(|&p| !skin[p as usize]) {
            parts[p as usize].push(v as u32);
        }
    }
    parts.retain(|part| !part.is_empty());
    parts
}

/// Each vertex's piece (over the welded edges; `None` for a vertex in no triangle) and
/// each piece's vertex count, pieces numbered from the lowest vertex.
fn pieces(mesh: &TriMesh) -> (Vec<Option<u32>>, Vec<usize>) {
    let adjacency = mesh.vertex_adjacency();
    let n = mesh.n_vertices();
    let mut used = vec![false; n];
    for triangle in mesh.triangles() {
        for &v in triangle {
            used[v as usize] = true;
        }
    }
    // The adjacency links representatives (one vertex per surface point); copies take
    // their representative's piece afterwards.
    let mut label: Vec<Option<u32>> = vec![None; n];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..n {
        if !used[start] || label[start].is_some() || mesh.representative(start) != start {
            continue;
        }
        let piece = sizes.len() as u32;
        label[start] = Some(piece);
        stack.push(start as u32);
        while let Some(v) = stack.pop() {
            for &u in adjacency.neighbours(v as usize) {
                if label[u as usize].is_none() {
                    label[u as usize] = Some(piece);
                    stack.push(u);
                }
            }
        }
        sizes.push(0);
    }
    for v in 0..n {
        if used[v] {
            label[v] = label[mesh.representative(v)];
            if let Some(p) = label[v] {
                sizes[p as usize] += 1;
            }
        }
    }
    (label, sizes)
}

/// One influence object as a surface to measure against.
struct ObjectSurface {
    index: usize,
    mesh: TriMesh,
    bvh: MeshBvh,
    centroid: Point3,
    radius: f32,
}

impl ObjectSurface {
    fn of(index: usize, object: &InfluenceObject) -> Option<Self> {
        let (positions, triangles) = object.triangle_soup();
        let mesh = TriMesh::new(positions, triangles).ok()?;
        let (centroid, radius) = centroid_and_rms_radius(mesh.positions());
        let bvh = MeshBvh::build(&mesh);
        Some(Self { index, mesh, bvh, centroid, radius })
    }

    /// The median distance of `points` to this surface, or `None` when their bounding
    /// spheres lie farther apart than `slack` (no query needed).
    fn median_distance(&self, points: &[Point3], sphere: (Point3, f32), slack: f32) -> Option<f32> {
        let (centre, radius) = sphere;
        if (centre - self.centroid).norm() > radius + self.radius + slack {
            return None;
        }
        let distances: Vec<f32> =
            self.bvh.closest_points(&self.mesh, points).iter().map(|h| h.distance).collect();
        Some(median_of(distances))
    }
}

/// The centroid of `points` and their RMS distance to it.
fn centroid_and_rms_radius(points: &[Point3]) -> (Point3, f32) {
    let (centroid, radius) = centroid_and_radius(points.iter().map(to_f64));
    (to_f32(&centroid), radius as f32)
}

/// The median of a list of distances (every list here has at least one).
fn median_of(mut values: Vec<f32>) -> f32 {
    median(&mut values)
}

/// The index among the skin's joints of the joint that carries `node`: itself or its
/// nearest ancestor that is one.
fn carrying_joint(source: &Rig, node: NodeId) -> Option<u16> {
    let mut at = Some(node);
    // A parent chain is at most as long as the node list (`Rig::validate` refuses
    // cycles; the bound keeps a bad rig from looping).
    for _ in 0..=source.nodes.len() {
        let here = at?;
        if let Some(k) = source.skin.joints.iter().position(|&j| j == here) {
            return u16::try_from(k).ok();
        }
        at = source.nodes.get(here.0).and_then(|n| n.parent);
    }
    None
}

/// What the binding needs of the transfer so far.
pub struct Scene<'a> {
    pub source: &'a Rig,
    /// The target's vertices as the output keeps them.
    pub positions: &'a [Point3],
    /// The transferred influence objects, in target scene space.
    pub objects: &'a [InfluenceObject],
    pub source_mesh: &'a TriMesh,
    /// The source skin's vertices stuck onto the target (the dense correspondence).
    pub stuck: &'a [Point3],
}

/// Binds each loose part to the influence object it models (module docs); returns the
/// bound vertices per object and fills `report.target_parts` (and a warning for parts
/// bound to nothing).
#[must_use]
pub fn bind(
    parts: &[Vec<u32>],
    scene: &Scene<'_>,
    options: &Options,
    report: &mut Report,
) -> Vec<Bound> {
    report.target_parts = TargetPartsReport {
        ran: true,
        loose_parts: parts.len(),
        loose_vertices: parts.iter().map(Vec::len).sum(),
        bound: Vec::new(),
    };
    if parts.is_empty() {
        return Vec::new();
    }
    let surfaces: Vec<ObjectSurface> = scene
        .objects
        .par_iter()
        .enumerate()
        .filter_map(|(k, object)| ObjectSurface::of(k, object))
        .collect();
    let skin_bvh = std::cell::OnceCell::new();
    let max_offset = options.target_part_max_offset as f32;
    let mut chosen: Vec<(usize, usize, f32)> = Vec::new(); // (part, surface, median)
    for (p, part) in parts.iter().enumerate() {
        let points = sampled(part, scene.positions, DECIDE_POINTS);
        let sphere = centroid_and_rms_radius(&points);
        let nearest = surfaces
            .iter()
            .enumerate()
            .filter_map(|(s, surface)| {
                let slack = max_offset * surface.radius;
                let d = surface.median_distance(&points, sphere, slack)?;
                (d <= slack).then_some((s, d))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((s, d)) = nearest else { continue };
        let skin = skin_bvh.get_or_init(|| {
            let mesh = scene.source_mesh.with_positions(scene.stuck.to_vec()).ok()?;
            let bvh = MeshBvh::build(&mesh);
            Some((mesh, bvh))
        });
        let to_skin = skin.as_ref().map_or(f32::INFINITY, |(mesh, bvh)| {
            median_of(bvh.closest_points(mesh, &points).iter().map(|h| h.distance).collect())
        });
        if d < to_skin {
            chosen.push((p, s, d));
        }
    }
    let mut bound: Vec<Bound> = Vec::new();
    for (s, surface) in surfaces.iter().enumerate() {
        let mine: Vec<&(usize, usize, f32)> = chosen.iter().filter(|c| c.1 == s).collect();
        let object = &scene.objects[surface.index];
        let Some(joint) = mine.first().and_then(|_| carrying_joint(scene.source, object.node))
        else {
            continue;
        };
        let vertices: Vec<u32> = mine.iter().flat_map(|c| parts[c.0].iter().copied()).collect();
        let name = |node: NodeId| scene.source.nodes[node.0].name.clone();
        report.target_parts.bound.push(BoundReport {
            object: name(object.node),
            joint: name(scene.source.skin.joints[joint as usize]),
            parts: mine.len(),
            vertices: vertices.len(),
            median_offset: f64::from(mine.iter().map(|c| c.2).fold(0.0, f32::max)),
            object_radius: f64::from(surface.radius),
            fit: None,
        });
        bound.push(Bound { object: surface.index, joint, vertices });
    }
    let bound_parts: usize = report.target_parts.bound.iter().map(|b| b.parts).sum();
    if bound_parts < parts.len() {
        let left = parts.len() - bound_parts;
        let bound_vertices: usize = report.target_parts.bound.iter().map(|b| b.vertices).sum();
        report.warnings.push(format!(
            "{left} loose piece(s) of the target ({} vertices) hold no landmark and model no \
             inner structure of the source: they are located on the skin like the rest \
             (report: target_parts)",
            report.target_parts.loose_vertices - bound_vertices
        ));
    }
    bound
}

/// Rounds of the fit of a rigid object onto its parts, at most.
const FIT_ROUNDS: usize = 30;

/// The largest turn of one round of that fit (radians).
const MAX_TURN: f64 = 0.05;

/// Vertices of a part that decide what it is bound to, and that its object is fitted to,
/// at most: an even stride through its vertex list (a median and a similarity of a few
/// hundred points are as good as of all; a scanned eyeball can have 100k vertices).
const DECIDE_POINTS: usize = 400;
const FIT_POINTS: usize = 4000;

/// At most about `n` of `vertices`' positions, every k-th.
fn sampled(vertices: &[u32], positions: &[Point3], n: usize) -> Vec<Point3> {
    let stride = vertices.len().div_ceil(n.max(1)).max(1);
    vertices.iter().step_by(stride).map(|&v| positions[v as usize]).collect()
}

/// Moves each rigid object that loose parts were bound to onto them (option
/// `fit_target_parts`): the target models where its eyes and teeth are, which the skin
/// does not say (the transferred eyeballs lie 0.7 mm from the target's own at the median,
/// the teeth 1.2). An ICP of the parts' vertices against the object's surface: each round
/// a point-to-plane step of the similarity towards them, for at most [`FIT_ROUNDS`]
/// rounds or until the distance stops falling; the nearest fit is kept. The fit is kept when it
/// brings the parts nearer (RMS) and changes the scale by under 20 %. The object's
/// similarity in `layers.rigid` takes it, so the nodes that follow that similarity move
/// with it: its own node, and with `rigid_layer_joints` the joint carrying it alone (an
/// eye joint stays at its eyeball's centre, the jaw hinge keeps its place to the teeth).
pub fn fit_objects(
    bound: &[Bound],
    positions: &[Point3],
    layers: &mut Layers,
    report: &mut Report,
) {
    // `bind` reported one entry per bound object, in this order.
    for (entry, b) in bound.iter().enumerate() {
        let object = &layers.objects[b.object];
        let Some(slot) = layers.rigid.iter().position(|(node, _)| *node == object.node) else {
            continue;
        };
        let Some(surface) = ObjectSurface::of(b.object, object) else { continue };
        let points = sampled(&b.vertices, positions, FIT_POINTS);
        let Some((fit, fit_report)) = fit_onto(&surface, &points) else { continue };
        if fit_report.rms_after >= fit_report.rms_before || (fit.scale - 1.0).abs() >= 0.2 {
            continue;
        }
        let object = &mut layers.objects[b.object];
        object.primitives = object.primitives.iter().map(|p| move_rigidly(p, &fit)).collect();
        layers.rigid[slot].1 = layers.rigid[slot].1.then(&fit);
        if let Some(entry) = report.target_parts.bound.get_mut(entry) {
            entry.fit = Some(fit_report);
        }
    }
}

/// The ICP of [`fit_objects`]: the similarity T moving `surface` onto `points`. Each
/// round looks the points up on the fixed surface through T⁻¹ (no tree is rebuilt) and
/// takes one point-to-plane step ([`plane_step`]): point-to-point rounds slide along a
/// row of teeth by a fraction of the gap each time and took 100 rounds to settle.
fn fit_onto(surface: &ObjectSurface, points: &[Point3]) -> Option<(Similarity, PartFitReport)> {
    let targets: Vec<Point3d> = points.iter().map(to_f64).collect();
    let identity =
        Similarity { scale: 1.0, rotation: Matrix3d::identity(), translation: Vector3d::zeros() };
    let lookup = |fit: &Similarity| {
        let inverse = fit.inverse();
        let pulled: Vec<Point3> = targets.iter().map(|p| to_f32(&inverse.apply(p))).collect();
        surface.bvh.closest_points(&surface.mesh, &pulled)
    };
    // Distances in the surface's frame are the target's divided by the fit's scale.
    let rms = |hits: &[SurfacePoint], fit: &Similarity| {
        let square = hits.iter().map(|h| f64::from(h.distance).powi(2)).sum::<f64>();
        fit.scale * (square / hits.len().max(1) as f64).sqrt()
    };
    let mut fit = identity;
    let mut hits = lookup(&fit);
    let rms_before = rms(&hits, &fit);
    let centre = to_f64(&surface.centroid);
    let (mut best, mut best_rms) = (fit, rms_before);
    let mut stalled = 0;
    let mut iterations = 0;
    // Closest points in f32 and the trimmed pairs leave a floor of a few 10⁻⁵ of the
    // object's size that the rounds wander about; they stop once two rounds in a row
    // gain under 0.5 % of the distance, or a round moves the object by under 10⁻⁴ of it.
    while iterations < FIT_ROUNDS && stalled < 2 {
        iterations += 1;
        let step = plane_step(surface, &hits, &targets, &fit)?;
        let next = fit.then(&step);
        let turned = angle_between(&next.rotation, &fit.rotation).to_radians();
        let shift = turned
            .mul_add(f64::from(surface.radius), (next.apply(&centre) - fit.apply(&centre)).norm());
        fit = next;
        hits = lookup(&fit);
        let now = rms(&hits, &fit);
        stalled = if now > 0.995 * best_rms { stalled + 1 } else { 0 };
        if now < best_rms {
            (best, best_rms) = (fit, now);
        }
        if shift <= 1e-4 * f64::from(surface.radius) {
            break;
        }
    }
    let fit = best;
    let report = PartFitReport {
        iterations,
        rms_before,
        rms_after: best_rms,
        moved: (fit.apply(&centre) - centre).norm(),
        scale: fit.scale,
    };
    Some((fit, report))
}

/// One Gauss–Newton step of the point-to-plane ICP: the small similarity δ (a turn ω, a
/// scale 1 + σ about the points' centroid c, a shift t) minimising
/// Σ (nᵢ · (δ(qᵢ) − pᵢ))², qᵢ the current fit's image of each point's closest surface
/// point and nᵢ its face normal there, linearised as
/// nᵢ·(qᵢ − pᵢ) + ω·(dᵢ × nᵢ) + σ nᵢ·dᵢ + nᵢ·t with dᵢ = qᵢ − c. Pairs farther than 2.5 ×
/// the median distance are left out (parts of the target the object does not model).
/// The turn is damped: about a sphere's centre (an eyeball) no pair constrains it, and it
/// stays as it was.
fn plane_step(
    surface: &ObjectSurface,
    hits: &[SurfacePoint],
    targets: &[Point3d],
    fit: &Similarity,
) -> Option<Similarity> {
    let cut = 2.5f32.mul_add(median_of(hits.iter().map(|h| h.distance).collect()), f32::EPSILON);
    let pairs: Vec<(Point3d, Vector3d, Point3d)> = hits
        .iter()
        .zip(targets)
        .filter(|(h, _)| h.distance <= cut)
        .filter_map(|(h, p)| {
            let normal = surface.mesh.face_normal(h.triangle as usize).cast::<f64>();
            let normal = fit.turn(&normal).try_normalize(f64::EPSILON)?;
            Some((fit.apply(&to_f64(&h.point)), normal, *p))
        })
        .collect();
    if pairs.len() < 7 {
        return None;
    }
    let n = pairs.len() as f64;
    let c = Point3d::from(pairs.iter().fold(Vector3d::zeros(), |s, (_, _, p)| s + p.coords) / n);
    let mut normal = nalgebra::SMatrix::<f64, 7, 7>::zeros();
    let mut rhs = nalgebra::SVector::<f64, 7>::zeros();
    let mut spread = 0.0;
    for (q, n, p) in &pairs {
        let d = q - c;
        spread += d.norm_squared();
        let turn = d.cross(n);
        let row = nalgebra::SVector::<f64, 7>::from_column_slice(&[
            turn.x,
            turn.y,
            turn.z,
            n.dot(&d),
            n.x,
            n.y,
            n.z,
        ]);
        normal += row * row.transpose();
        rhs -= row * n.dot(&(q - p));
    }
    // The turn damped by 10⁻³ of the spread: with 10⁻⁶ an eyeball, whose cornea barely
    // constrains its spin, kept turning 0.7° a round and never settled (on eyes_in).
    // Levenberg–Marquardt beyond that: damped more until a round turns by at most
    // MAX_TURN, a guard the ICT structures never reach (their first rounds turn ≤ 1.8°).
    let mut damping = 1e-3 * spread;
    let delta = loop {
        let mut damped = normal;
        for k in 0..3 {
            damped[(k, k)] += damping;
        }
        let delta = damped.cholesky()?.solve(&rhs);
        if Vector3d::new(delta[0], delta[1], delta[2]).norm() <= MAX_TURN || damping > spread {
            break delta;
        }
        damping *= 10.0;
    };
    let omega = Vector3d::new(delta[0], delta[1], delta[2]);
    let rotation = nalgebra::Rotation3::new(omega).into_inner();
    let scale = 1.0 + delta[3];
    let shift = Vector3d::new(delta[4], delta[5], delta[6]);
    // p ↦ c + s R (p − c) + t
    let translation = c.coords + shift - rotation * c.coords * scale;
    (scale > 0.0).then_some(Similarity { scale, rotation, translation })
}

/// Gives every bound vertex weight 1 on its joint and keeps it out of the shapes (its
/// share of the deltas is 0, as for a vertex far beyond the source); a bound vertex no
/// longer counts as beyond the source's surface (an eyeball behind the lids is not extra
/// skin), so `report.correspondence.beyond_source` is counted again without them.
pub fn apply(
    bound: &[Bound],
    weights: &mut SkinWeights,
    corr: &mut Correspondence,
    report: &mut Report,
) {
    let mut is_bound = vec![false; corr.hits.len()];
    for &v in bound.iter().flat_map(|b| &b.vertices) {
        is_bound[v as usize] = true;
    }
    corr.beyond.retain(|&v| !is_bound[v as usize]);
    corr.beyond_fade.retain(|&(v, _)| !is_bound[v as usize]);
    let threshold = report.correspondence.beyond_source.threshold;
    report.correspondence.beyond_source = corr.beyond_report(threshold);
    let k = weights.influences_per_vertex;
    for b in bound {
        for &v in &b.vertices {
            let slots = v as usize * k..(v as usize + 1) * k;
            weights.joints[slots.clone()].fill(0);
            weights.weights[slots.clone()].fill(0.0);
            weights.joints[slots.start] = b.joint;
            weights.weights[slots.start] = 1.0;
            corr.beyond_fade.push((v, 0.0));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::math::Vector3;
    use crate::geometry::test_util::{face_grid, icosphere};

    /// A grid (225 vertices) and a sphere (162) `lift` above it, as one mesh.
    fn grid_and_sphere(lift: f32) -> (TriMesh, usize) {
        let grid = face_grid(14, 14);
        let sphere = icosphere(2);
        let offset = grid.n_vertices() as u32;
        let mut positions = grid.positions().to_vec();
        positions.extend(sphere.positions().iter().map(|p| p * 0.2 + Vector3::new(0.5, 0.5, lift)));
        let mut triangles = grid.triangles().to_vec();
        triangles.extend(sphere.triangles().iter().map(|t| t.map(|v| v + offset)));
        (TriMesh::new(positions, triangles).expect("valid mesh"), grid.n_vertices())
    }

    #[test]
    fn the_piece_without_landmarks_is_loose_and_the_largest_is_not() {
        let (mesh, n_grid) = grid_and_sphere(-0.5);
        let bvh = MeshBvh::build(&mesh);
        let parts = loose_parts(&mesh, &bvh, &[]);
        assert_eq!(parts.len(), 1);
        assert_eq!(parts[0].len(), mesh.n_vertices() - n_grid);
        assert!(parts[0].iter().all(|&v| v as usize >= n_grid));
        // A landmark on the sphere makes it skin as well.
        let on_sphere = mesh.positions()[n_grid];
        assert!(loose_parts(&mesh, &bvh, &[on_sphere]).is_empty());
    }

    #[test]
    fn vertices_in_no_triangle_are_in_no_piece() {
        let grid = face_grid(3, 3);
        let mut positions = grid.positions().to_vec();
        positions.push(Point3::new(5.0, 5.0, 5.0));
        let mesh = TriMesh::new(positions, grid.triangles().to_vec()).expect("valid mesh");
        let (label, sizes) = pieces(&mesh);
        assert_eq!(sizes, vec![grid.n_vertices()]);
        assert_eq!(label.last(), Some(&None));
    }

    /// An ellipsoid (its turn is fixed by its shape) as an influence object.
    fn ellipsoid() -> InfluenceObject {
        let sphere = icosphere(3);
        let positions: Vec<Point3> = sphere
            .positions()
            .iter()
            .map(|p| Point3::new(p.x * 0.03, p.y * 0.02, p.z * 0.012))
            .collect();
        InfluenceObject {
            node: NodeId(0),
            mesh_name: "e".into(),
            primitives: vec![crate::rig::Primitive {
                mode: crate::rig::PrimitiveMode::Triangles,
                positions,
                normals: None,
                indices: Some(sphere.triangles().iter().flatten().copied().collect()),
            }],
        }
    }

    #[test]
    fn the_fit_moves_an_object_onto_a_moved_copy_of_itself() {
        let object = ellipsoid();
        let surface = ObjectSurface::of(0, &object).expect("a surface");
        let moved = Similarity {
            scale: 1.04,
            rotation: nalgebra::Rotation3::from_euler_angles(0.03, -0.05, 0.08).into_inner(),
            translation: Vector3d::new(0.002, -0.001, 0.0015),
        };
        let points: Vec<Point3> =
            surface.mesh.positions().iter().map(|p| to_f32(&moved.apply(&to_f64(p)))).collect();
        let (fit, report) = fit_onto(&surface, &points).expect("a fit");
        assert!(report.rms_after < 1e-3 * report.rms_before, "{report:?}");
        for p in surface.mesh.positions().iter().step_by(17) {
            let (a, b) = (fit.apply(&to_f64(p)), moved.apply(&to_f64(p)));
            assert!((a - b).norm() < 2e-6, "{a} vs {b}");
        }
        assert!((report.scale - 1.04).abs() < 1e-4);
    }
}
