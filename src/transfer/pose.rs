//! Stage `open_mouth` (option `match_open_mouth`, beyond the paper): a target modelled with
//! its mouth open is matched by the source posed the same way.
//!
//! Characters are often sculpted with the mouth a little open (the inner mouth is easier
//! to model and to reach), while a face rig's neutral has it closed. The landmark warp
//! then has to tear the source's closed lips apart and bend the chin down, and everything
//! it carries follows that bend: on dev_permuted with its own `jawOpen` at 0.3 / 0.6 in
//! its neutral (`make_stress_targets.py`'s open_mouth3 / open_mouth6) the correspondence
//! went 0.89 → 1.16 / 1.62 mm, the jaw hinge 2.8 → 6.1 / 12.6 mm and the lower teeth
//! stayed closed inside an open mouth.
//!
//! The opening w of the source's jaw-opening shape Δ (option `open_mouth_shape`, default
//! ARKit's and ICT's `jawOpen`) is read off landmark pairs that lie close together on the
//! source, each pair's offset being what an identity barely changes and an open mouth
//! changes most (the inner lips):
//!
//! ```text
//! w = Σ_(i,j) r_ij · g_ij / Σ_(i,j) |g_ij|²,   over |a_i − a_j| < LOCAL_REACH · ρ
//! r_ij = S⁻¹(b_i) − S⁻¹(b_j) − (a_i − a_j),    g_ij = Δ(a_i) − Δ(a_j)
//! ```
//!
//! with a, b the source and target landmarks, S the least-squares similarity of the source
//! landmarks posed by the last estimate, a + w Δ(a), onto b (`OPENING_ROUNDS` rounds from
//! w = 0: fitted to the closed source, S takes up part of a wide opening, which then read
//! 0.89 for 1), and ρ the source landmarks' mean distance from their centroid. Fitted
//! through S alone (every landmark's residual) the identity leaks in: w = 0.13 on the
//! closed dev_permuted, 0.56 on the caricatured dev_sparse; the close pairs give |w| ≤ 0.05
//! on every closed development, unseen and stress target and 0.32 / 0.61 / 1.00 on
//! open_mouth3 / 6 / 10 (dev_permuted itself reads 0.03). Only w ≥ `MIN_OPENING` poses
//! the source (an identity's own lips stay below it); a landmark set without close pairs
//! that Δ moves (dev_sparse's ten) leaves the stage out.
//!
//! The posed source is the rest source with
//! - the skin at p + w Δ (normals with the shape's normal deltas);
//! - the joint whose skin Δ moves most (Σ weight² |Δ|², the jaw) turned about its origin h
//!   by exp(w ω), ω the rotation that through the rig's own skin weights best reproduces
//!   Δ, `min Σ_v |a_v (R(ω) − I)(p_v − h) − Δ_v|²` (a_v the weight of that joint and
//!   the joints under it), and with it every node and influence object under it (the
//!   lower teeth); for the ICT rig 22.6° about +X at w = 1 (its teeth turn 25.3°),
//!   reproducing 89 % of Δ's squared motion. A joint whose turn reproduces less than half
//!   (`MIN_EXPLAINED`), or the skin's dominant joint (a rig without a jaw bone, whose
//!   head would turn), is not turned;
//! - every other influence object within `surface_layer_depth` of the skin (a muscle
//!   sheet) moved by w Δ at its closest skin point, as it follows the skin; deeper ones
//!   (upper teeth, eyeballs) stay.
//!
//! The whole pipeline then runs on the posed source. Shape deltas, weights and attributes
//! are the rest rig's (`_SRCPOS` keeps naming rest positions), and the output's jaw joint
//! keeps the pose: its bind frame is open as the target is, so a clip's jaw rotation means
//! the same angle from closed on both characters. On open_mouth3 / 6 / 10: corr 0.86 /
//! 0.88 / 0.88 mm, jaw hinge 3.3 / 3.0 / 2.9 mm (unposed 1.16 / 1.62 / 2.47 and 6.1 / 12.6 /
//! 20.4; eye joints 0.01–0.12 mm worse, see docs/accuracy-notes.md).

use rayon::prelude::*;
use serde::Serialize;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::math::{
    Matrix3d, Matrix4d, Point3, Point3d, Quaternion, Vector3, Vector3d, nearest_point, to_f64,
};
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::procrustes::{Similarity, fit_similarity};
use crate::rig::landmarks::LandmarkPairs;
use crate::rig::{Node, NodeId, Rig, Shape};
use crate::transfer::layers::move_rigidly;
use crate::transfer::options::DEFAULT_OPEN_MOUTH_SHAPE;
use crate::transfer::{Options, Report};
use nalgebra::Rotation3;

/// Landmark pairs closer than this fraction of the landmarks' mean distance from their
/// centroid read the opening (0.1–0.3 gave the same w to within 0.01 on the ICT targets).
const LOCAL_REACH: f64 = 0.2;

/// Rounds of the opening's estimate, each with the landmarks' similarity fitted again to
/// the source posed by the last (on the ICT targets the third is within 0.002 of the
/// fifth; the first under-read a full opening as 0.89).
const OPENING_ROUNDS: usize = 4;

/// Gauss–Newton rounds of the jaw's turn after its small-angle solution (the third changes
/// ICT's by under 10⁻⁶ rad).
const TURN_ROUNDS: usize = 4;

/// The smallest opening that poses the source: the closed ICT targets read |w| ≤ 0.05.
pub const MIN_OPENING: f64 = 0.1;

/// The least share of the shape's motion the jaw's turn must reproduce to be used.
const MIN_EXPLAINED: f64 = 0.5;

/// Stage `open_mouth`: the opening read off the landmarks and how the source was posed.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct OpenMouthReport {
    /// Whether the stage ran (`match_open_mouth` and the source has the shape).
    pub ran: bool,
    /// The source's jaw-opening shape (`open_mouth_shape`, or the one shape named like it
    /// but for case and separators), when it has one.
    pub shape: Option<String>,
    /// Close landmark pairs the opening was read from.
    pub pairs: usize,
    /// The opening w read off them (the shape's weight; 0 when not read).
    pub opening: f64,
    /// Whether the source was posed (w ≥ 0.1), and then with w capped at 1.
    pub posed: bool,
    /// The joint turned with the opening, by how many degrees, and the share of the
    /// shape's squared motion that turn reproduces through the skin weights.
    pub joint: Option<String>,
    pub degrees: f64,
    pub explained: f64,
    /// The influence objects moved with the pose (under the joint, or on the skin).
    pub moved_objects: Vec<String>,
}

/// The source posed to the target's opening, and its landmarks moved with it; `None`
/// when the stage is off, the source lacks the shape, or the mouth reads closed.
///
/// # Errors
/// The posed skin's mesh error (a pose can only move vertices, so as the rest skin's).
pub fn posed_source(
    source: &Rig,
    pairs: &LandmarkPairs,
    options: &Options,
    report: &mut Report,
) -> Result<Option<(Rig, Vec<Point3>)>, MeshError> {
    if !options.match_open_mouth {
        return Ok(None);
    }
    let Some(shape) = find_shape(&source.skin.shapes, &options.open_mouth_shape) else {
        // A rig without ARKit's name is common; a name the caller chose is worth a word.
        if options.open_mouth_shape != DEFAULT_OPEN_MOUTH_SHAPE {
            report.warnings.push(format!(
                "open_mouth_shape {:?} names no shape of the source skin; the open_mouth stage \
                 was left out",
                options.open_mouth_shape
            ));
        }
        return Ok(None);
    };
    let out = &mut report.open_mouth;
    out.ran = true;
    out.shape = Some(shape.name.clone());
    // A landmark lies on the skin, at a vertex when the file names one: the nearest vertex's
    // delta is the shape's there (within an edge for a clicked position), and a scan costs
    // a closed-mouth transfer no tree.
    let skin = &source.skin.surface;
    let deltas: Vec<Vector3> = pairs
        .source
        .par_iter()
        .map(|p| {
            nearest_point(&skin.positions, p)
                .map_or_else(Vector3::zeros, |v| shape.position_deltas[v])
        })
        .collect();
    let Some((opening, used)) = read_opening(pairs, &deltas) else {
        return Ok(None);
    };
    out.opening = opening;
    out.pairs = used;
    if opening < MIN_OPENING {
        return Ok(None);
    }
    let w = opening.min(1.0) as f32;
    out.posed = true;
    let mut posed = source.clone();
    pose_skin(&mut posed, shape, w);
    // The node frames, once: the hinge's place and its parent's turn come from them.
    let world = source.world_matrices();
    if let Some(JawTurn { joint, turn, explained }) = jaw_turn(source, &world, shape) {
        let turn = Quaternion::from_scaled_axis(turn * f64::from(w));
        out.joint = Some(source.nodes[joint.0].name.clone());
        out.degrees = turn.angle().to_degrees();
        out.explained = explained;
        turn_subtree(&mut posed, source, &world, joint, &turn, &mut out.moved_objects);
    }
    let mesh = TriMesh::new(skin.positions.clone(), skin.triangles.clone())?;
    let depth = options.surface_layer_depth * mesh.diagonal();
    move_surface_objects(&mut posed, &mesh, shape, w, depth, &mut out.moved_objects);
    let landmarks = pairs.source.iter().zip(&deltas).map(|(p, d)| p + d * w).collect();
    Ok(Some((posed, landmarks)))
}

/// The shape called `name`, or else the one shape whose name matches it ignoring case and
/// the separators `_`, `-`, `.` and spaces (`JawOpen`, `jaw_open`, `Jaw.Open`).
fn find_shape<'a>(shapes: &'a [Shape], name: &str) -> Option<&'a Shape> {
    let loose = |n: &str| -> String {
        n.chars()
            .filter(|c| !matches!(c, '_' | '-' | '.' | ' '))
            .flat_map(char::to_lowercase)
            .collect()
    };
    if let Some(exact) = shapes.iter().find(|s| s.name == name) {
        return Some(exact);
    }
    let wanted = loose(name);
    let mut alike = shapes.iter().filter(|s| loose(&s.name) == wanted);
    match (alike.next(), alike.next()) {
        (Some(one), None) => Some(one),
        _ => None,
    }
}

/// The opening w (module docs) and the pairs it was read from; `None` without close pairs
/// that the shape moves, or without a similarity of the landmarks.
fn read_opening(pairs: &LandmarkPairs, deltas: &[Vector3]) -> Option<(f64, usize)> {
    let a: Vec<Point3d> = pairs.source.iter().map(to_f64).collect();
    let b: Vec<Point3d> = pairs.target.iter().map(to_f64).collect();
    let g: Vec<Vector3d> = deltas.iter().map(|d| to_f64(&Point3::from(*d)).coords).collect();
    let centroid = a.iter().map(|p| p.coords).sum::<Vector3d>() / a.len() as f64;
    let spread = a.iter().map(|p| (p.coords - centroid).norm()).sum::<f64>() / a.len() as f64;
    let reach = LOCAL_REACH * spread;
    let close: Vec<(usize, usize)> = (0..a.len())
        .flat_map(|i| (i + 1..a.len()).map(move |j| (i, j)))
        .filter(|&(i, j)| (a[i] - a[j]).norm() < reach)
        .collect();
    let den: f64 = close.iter().map(|&(i, j)| (g[i] - g[j]).norm_squared()).sum();
    if den <= f64::EPSILON * spread * spread {
        return None;
    }
    let mut opening = 0.0;
    for _ in 0..OPENING_ROUNDS {
        let posed: Vec<Point3d> = a.iter().zip(&g).map(|(p, d)| p + d * opening).collect();
        let back = fit_similarity(&posed, &b)?.inverse();
        let back: Vec<Point3d> = b.iter().map(|p| back.apply(p)).collect();
        let num: f64 = close
            .iter()
            .map(|&(i, j)| ((back[i] - back[j]) - (a[i] - a[j])).dot(&(g[i] - g[j])))
            .sum();
        opening = num / den;
    }
    Some((opening, close.len()))
}

fn pose_skin(posed: &mut Rig, shape: &Shape, w: f32) {
    let surface = &mut posed.skin.surface;
    for (p, d) in surface.positions.iter_mut().zip(&shape.position_deltas) {
        *p += d * w;
    }
    if let (Some(normals), Some(deltas)) = (&mut surface.normals, &shape.normal_deltas) {
        for (n, d) in normals.iter_mut().zip(deltas) {
            *n = (*n + d * w).try_normalize(0.0).unwrap_or(*n);
        }
    }
}

/// The joint whose skin the shape moves most and the small rotation ω about its origin
/// that reproduces the shape through the skin weights (module docs), with the share of the
/// shape's squared motion it reproduces; `None` when the shape moves no weighted skin but
/// the dominant joint's (a rig without a jaw bone: turning the head would not open the
/// mouth), the rotation is not determined, or it reproduces less than `MIN_EXPLAINED`.
fn jaw_turn(source: &Rig, world: &[Matrix4d], shape: &Shape) -> Option<JawTurn> {
    let skin = &source.skin;
    let n_joints = skin.joints.len();
    let (mut moved, mut carried) = (vec![0.0f64; n_joints], vec![0.0f64; n_joints]);
    for (v, d) in shape.position_deltas.iter().enumerate() {
        for (slot, weight) in skin.weights.vertex(v) {
            moved[usize::from(slot)] += f64::from(weight * weight * d.norm_squared());
            carried[usize::from(slot)] += f64::from(weight);
        }
    }
    let dominant = carried.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?.0;
    let (slot, _) =
        moved.iter().enumerate().filter(|(_, m)| **m > 0.0).max_by(|a, b| a.1.total_cmp(b.1))?;
    if slot == dominant {
        return None;
    }
    let joint = skin.joints[slot];
    let in_subtree: Vec<bool> =
        skin.joints.iter().map(|&j| is_under(&source.nodes, j, joint)).collect();
    let hinge = world[joint.0].fixed_view::<3, 1>(0, 3).into_owned();
    // Each vertex's weight on the subtree, its offset from the hinge and its delta.
    let lever: Vec<(f64, Vector3d, Vector3d)> = (0..skin.weights.n_vertices())
        .map(|v| {
            let a = skin
                .weights
                .vertex(v)
                .filter(|(slot, _)| in_subtree[usize::from(*slot)])
                .map(|(_, w)| f64::from(w))
                .sum();
            let x = to_f64(&skin.surface.positions[v]).coords - hinge;
            (a, x, to_f64(&Point3::from(shape.position_deltas[v])).coords)
        })
        .collect();
    // The small-angle solution first, then Gauss–Newton on the blend a (R − I) x itself:
    // the chord a turn makes is shorter than its arc (22.1° → 22.6° for ICT's jawOpen).
    let (mut normal, mut rhs) = (Matrix3d::zeros(), Vector3d::zeros());
    for (a, x, d) in &lever {
        // a ω × x = −a [x]× ω; the normal equations of min |−a [x]× ω − Δ|².
        let cross = x.cross_matrix();
        normal += cross.transpose() * cross * (a * a);
        rhs -= cross.transpose() * d * *a;
    }
    let mut rotation = Rotation3::new(normal.try_inverse()? * rhs);
    for _ in 0..TURN_ROUNDS {
        let (mut normal, mut rhs) = (Matrix3d::zeros(), Vector3d::zeros());
        for (a, x, d) in &lever {
            // exp(δ) R x ≈ R x − [R x]× δ.
            let turned = rotation * x;
            let jacobian = -turned.cross_matrix() * *a;
            normal += jacobian.transpose() * jacobian;
            rhs -= jacobian.transpose() * ((turned - x) * *a - d);
        }
        rotation = Rotation3::new(normal.try_inverse()? * rhs) * rotation;
    }
    let turn = rotation.scaled_axis();
    let total: f64 = lever.iter().map(|(_, _, d)| d.norm_squared()).sum();
    let missed: f64 =
        lever.iter().map(|(a, x, d)| ((rotation * x - x) * *a - d).norm_squared()).sum();
    let explained = 1.0 - missed / total;
    (turn.iter().all(|x| x.is_finite()) && explained >= MIN_EXPLAINED).then_some(JawTurn {
        joint,
        turn,
        explained,
    })
}

struct JawTurn {
    joint: NodeId,
    /// ω: axis times radians at full weight of the shape.
    turn: Vector3d,
    /// The share of the shape's squared motion the turn reproduces.
    explained: f64,
}

/// Whether `node` is `root` or lies under it.
fn is_under(nodes: &[Node], node: NodeId, root: NodeId) -> bool {
    let mut at = Some(node);
    for _ in 0..=nodes.len() {
        match at {
            Some(n) if n == root => return true,
            Some(n) => at = nodes[n.0].parent,
            None => return false,
        }
    }
    false
}

/// Turns `joint` (in its parent's frame, so everything under it follows) and the influence
/// objects under it by `turn` about the joint's origin.
fn turn_subtree(
    posed: &mut Rig,
    source: &Rig,
    world: &[Matrix4d],
    joint: NodeId,
    turn: &Quaternion,
    moved: &mut Vec<String>,
) {
    let hinge = Point3d::from(world[joint.0].fixed_view::<3, 1>(0, 3).into_owned());
    let parent_turn = source.nodes[joint.0].parent.map_or_else(Quaternion::identity, |p| {
        let mut linear = world[p.0].fixed_view::<3, 3>(0, 0).into_owned();
        for mut column in linear.column_iter_mut() {
            column.normalize_mut();
        }
        Quaternion::from_matrix(&linear)
    });
    let local = &mut posed.nodes[joint.0].local;
    local.rotation = parent_turn.inverse() * turn * parent_turn * local.rotation;
    let rotation = turn.to_rotation_matrix().into_inner();
    let about_hinge =
        Similarity { scale: 1.0, rotation, translation: hinge.coords - rotation * hinge.coords };
    for object in &mut posed.influences {
        if !is_under(&source.nodes, object.node, joint) {
            continue;
        }
        for primitive in &mut object.primitives {
            *primitive = move_rigidly(primitive, &about_hinge);
        }
        moved.push(source.nodes[object.node.0].name.clone());
    }
}

/// Moves every influence object not yet moved whose mean distance to the skin is within
/// `depth` by `w Δ` at each vertex's closest skin point.
fn move_surface_objects(
    posed: &mut Rig,
    mesh: &TriMesh,
    shape: &Shape,
    w: f32,
    depth: f32,
    moved: &mut Vec<String>,
) {
    let bvh = MeshBvh::build(mesh);
    for object in &mut posed.influences {
        let name = &posed.nodes[object.node.0].name;
        if moved.contains(name) || object.n_vertices() == 0 {
            continue;
        }
        let points: Vec<Point3> =
            object.primitives.iter().flat_map(|p| p.positions.iter().copied()).collect();
        let hits = bvh.closest_points(mesh, &points);
        let mean = hits.iter().map(|h| f64::from(h.distance)).sum::<f64>() / hits.len() as f64;
        if mean > f64::from(depth) {
            continue;
        }
        let positions = object.primitives.iter_mut().flat_map(|p| p.positions.iter_mut());
        for (p, hit) in positions.zip(&hits) {
            let t = mesh.triangles()[hit.triangle as usize];
            let d: Vector3 =
                (0..3).map(|k| shape.position_deltas[t[k] as usize] * hit.bary[k]).sum();
            *p += d * w;
        }
        moved.push(name.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(name: &str) -> Shape {
        Shape { name: name.into(), position_deltas: Vec::new(), normal_deltas: None }
    }

    #[test]
    fn the_shape_is_found_by_its_name_then_alike_but_for_case_and_separators() {
        let shapes = [shape("JawOpen"), shape("jaw_Forward"), shape("mouthClose")];
        assert_eq!(find_shape(&shapes, "jawOpen").map(|s| s.name.as_str()), Some("JawOpen"));
        assert_eq!(
            find_shape(&shapes, "jaw forward").map(|s| s.name.as_str()),
            Some("jaw_Forward")
        );
        assert!(find_shape(&shapes, "jawLeft").is_none());
        // Two alike and none exact: neither is guessed.
        let twins = [shape("jaw_open"), shape("JawOpen")];
        assert!(find_shape(&twins, "jawopen.").is_none());
        assert_eq!(find_shape(&twins, "JawOpen").map(|s| s.name.as_str()), Some("JawOpen"));
    }
}
