//! `read_rig`: a glTF/GLB source rig into the rig model.
//!
//! Guarantees: the returned rig passed [`Rig::validate`]; every position, normal and
//! delta is in scene space (node chain applied, or for a skinned mesh the one placement
//! all its joints agree on, see [`bind_placement`]); every oddity that was repaired rather
//! than refused (renormalised weights, dropped channels, inexact matrices, a skinned mesh
//! placed by its inverse bind matrices, a skinned rest pose that disagrees with the node
//! chain) is listed in the warnings.

use gltf::json;

use super::GltfError;
use super::accessor::AccessorReader;
use super::animation::{ClipContext, read_clips};
use super::document::Document;
use super::frame::Frame;
use super::glb::parse_container;
use super::limits::{self, Limits};
use super::mesh::{MeshRef, mesh_vertex_count, read_influence_primitives, read_surface};
use super::scene::{Scene, find_by_name, mesh_nodes, node_name, read_scene};
use super::shapes::read_shapes;
use super::skin::{
    REST_POSE_TOLERANCE, bind_placement, read_inverse_binds, read_weights, rest_pose_deviation,
};
use crate::geometry::math::{Matrix4d, Point3};
use crate::rig::{InfluenceObject, NamedPoint, NodeId, Rig, Skin, world_matrices};

/// Reads a source rig from glTF 2.0 bytes (GLB, or `.gltf` JSON with embedded buffers).
///
/// The skin is the mesh node with a skin named `skin_mesh` (a node name, else a mesh
/// name) or, by default, the skinned mesh with the most vertices. Every other mesh node
/// of the scene becomes an influence object. Returns the rig and the warnings.
///
/// # Errors
/// [`GltfError`] naming the offending part of the file: container, JSON, buffer,
/// accessor, node, mesh, skin or animation problems, a limit exceeded, or
/// [`GltfError::NoSkinnedMesh`].
///
/// # Example
/// ```
/// # use rigtransfer::gltf_io::{read_rig, write_glb, Limits};
/// # use rigtransfer::geometry::math::{Matrix4d, Point3};
/// # use rigtransfer::rig::*;
/// # let surface = SurfaceMesh { name: "Face".into(), normals: None, passthrough: vec![],
/// #     positions: vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)],
/// #     triangles: vec![[0, 1, 2]] };
/// # let skin = Skin { node: NodeId(1), surface, joints: vec![NodeId(0)], skin_name: "Rig".into(),
/// #     weights: SkinWeights { influences_per_vertex: 4, joints: vec![0; 12],
/// #         weights: [1.0, 0.0, 0.0, 0.0].repeat(3) },
/// #     attributes: vec![], shapes: vec![], default_shape_weights: vec![] };
/// # let nodes = vec![Node { name: "Root".into(), parent: None, local: Trs::identity() },
/// #     Node { name: "Face".into(), parent: None, local: Trs::identity() }];
/// # let rig = Rig { nodes, skin, inverse_bind: vec![Matrix4d::identity()], influences: vec![],
/// #     clips: vec![], landmarks: vec![] };
/// let glb = write_glb(&rig, &serde_json::Value::Null)?;
/// let (read, warnings) = read_rig(&glb, None, &Limits::default())?;
/// assert_eq!(read.skin.n_vertices(), 3);
/// assert_eq!(read.skin.surface.triangles, vec![[0, 1, 2]]);
/// assert!(warnings.is_empty());
/// # Ok::<(), rigtransfer::gltf_io::GltfError>(())
/// ```
pub fn read_rig(
    bytes: &[u8],
    skin_mesh: Option<&str>,
    limits: &Limits,
) -> Result<(Rig, Vec<String>), GltfError> {
    read_rig_for(bytes, skin_mesh, None, limits)
}

/// [`read_rig`] for landmarks that name their mesh (`landmarks_mesh`, the source landmark
/// file's `"mesh"`): where the file has several skinned meshes and `skin_mesh` names
/// none, the one so named is the skin rather than the largest (a full-body character's
/// body outweighs its face), with a warning when that is not the largest. Where it names
/// none of several, the largest is read and a warning says so. A file with one skinned
/// mesh is read at it whatever the landmark file calls it.
///
/// # Errors
/// As [`read_rig`].
pub fn read_rig_for(
    bytes: &[u8],
    skin_mesh: Option<&str>,
    landmarks_mesh: Option<&str>,
    limits: &Limits,
) -> Result<(Rig, Vec<String>), GltfError> {
    limits::check("input size in bytes", bytes.len() as u64, limits.max_input_bytes)?;
    let mut warnings = Vec::new();
    let doc = Document::parse(parse_container(bytes)?, limits, &mut warnings)?;
    let reader = AccessorReader::new(&doc, limits);
    let scene = read_scene(&doc.root, &mut warnings)?;
    let world = world_matrices(&scene.nodes);
    let wanted = Wanted { option: skin_mesh, landmarks: landmarks_mesh };
    let skin_node = choose_skinned_node(&reader, &scene, wanted, &mut warnings)?;
    let (skin, inverse_bind, placement) =
        read_skin(&reader, &scene, &world, skin_node, &mut warnings)?;
    let influences = read_influences(&reader, &scene, &world, skin_node, &mut warnings)?;
    let ctx = ClipContext { scene: &scene, skin_node, n_shapes: skin.shapes.len() };
    let clips = read_clips(&reader, &ctx, &mut warnings)?;
    let landmarks = read_landmarks(&doc.root, skin_node, &mut warnings);
    let rig = Rig { nodes: scene.nodes, skin, inverse_bind, influences, clips, landmarks };
    rig.validate()?;
    warn_on_rest_pose(&rig, &world, &placement, &mut warnings);
    Ok((rig, warnings))
}

/// Which skinned mesh a caller asked for: the `skin_mesh` option, else the landmark
/// file's mesh.
#[derive(Clone, Copy)]
struct Wanted<'a> {
    option: Option<&'a str>,
    landmarks: Option<&'a str>,
}

fn choose_skinned_node(
    reader: &AccessorReader<'_>,
    scene: &Scene,
    wanted: Wanted<'_>,
    warnings: &mut Vec<String>,
) -> Result<usize, GltfError> {
    let root = reader.root();
    let skinned: Vec<(usize, usize)> = mesh_nodes(root, scene)
        .into_iter()
        .filter(|(n, _)| root.nodes[*n].skin.is_some())
        .collect();
    let names = || skinned.iter().map(|(n, _)| node_name(root, *n)).collect::<Vec<_>>();
    if skinned.is_empty() {
        return Err(GltfError::NoSkinnedMesh);
    }
    if let Some(name) = wanted.option {
        return find_by_name(root, &skinned, name).map(|(n, _)| n).ok_or_else(|| {
            GltfError::UnknownMesh {
                kind: "skinned mesh",
                name: name.to_owned(),
                available: names(),
            }
        });
    }
    let size = |(_, m): (usize, usize)| {
        root.meshes.get(m).map_or(0, |mesh| mesh_vertex_count(reader, mesh))
    };
    // The first of the largest, in the scene's node order.
    let largest =
        skinned.iter().copied().reduce(|best, c| if size(c) > size(best) { c } else { best });
    let largest = largest.unwrap_or(skinned[0]);
    let Some(name) = wanted.landmarks.filter(|_| skinned.len() > 1) else {
        return Ok(largest.0);
    };
    let largest_name = node_name(root, largest.0);
    match find_by_name(root, &skinned, name) {
        Some(named) if named.0 == largest.0 => Ok(named.0),
        Some(named) => {
            warnings.push(format!(
                "the source file has {} skinned meshes; the landmark file's mesh {name:?} was used \
                 as the skin, not the largest ({largest_name:?})",
                skinned.len()
            ));
            Ok(named.0)
        }
        None => {
            warnings.push(format!(
                "the source landmark file's mesh {name:?} is none of the skinned meshes {:?}; \
                 the largest ({largest_name:?}) was used as the skin (option skin_mesh chooses)",
                names()
            ));
            Ok(largest.0)
        }
    }
}

/// The mesh of a scene node, seen from that node.
fn mesh_ref<'a>(
    root: &'a json::Root,
    scene: &Scene,
    world: &[Matrix4d],
    node_idx: usize,
) -> Option<(NodeId, MeshRef<'a>)> {
    let node_id = scene.rig_id[node_idx]?;
    let mesh_idx = root.nodes[node_idx].mesh?.value();
    let mesh = root.meshes.get(mesh_idx)?;
    let frame = Frame::new(&world[node_id.0]);
    Some((node_id, MeshRef { mesh_idx, mesh, label: node_name(root, node_idx), frame }))
}

fn read_skin(
    reader: &AccessorReader<'_>,
    scene: &Scene,
    world: &[Matrix4d],
    skin_node: usize,
    warnings: &mut Vec<String>,
) -> Result<(Skin, Vec<Matrix4d>, Matrix4d), GltfError> {
    let root = reader.root();
    let node = &root.nodes[skin_node];
    let (Some((node_id, mesh)), Some(skin_idx)) =
        (mesh_ref(root, scene, world, skin_node), node.skin.map(|s| s.value()))
    else {
        return Err(GltfError::NoSkinnedMesh);
    };
    let Some(gltf_skin) = root.skins.get(skin_idx) else {
        return Err(GltfError::Invalid {
            path: format!("nodes[{skin_node}].skin"),
            problem: "index out of range".into(),
        });
    };
    let mut read = read_surface(reader, &mesh, warnings)?;
    if read.surface.triangles.is_empty() {
        return Err(GltfError::NoTriangles { mesh: mesh.label.clone() });
    }
    let (joints, inverse_bind) = read_joints(reader, scene, gltf_skin, skin_idx)?;
    let joint_worlds: Vec<Matrix4d> = joints.iter().map(|j| world[j.0]).collect();
    let mut placement = world[node_id.0];
    let mut mesh = mesh;
    if let Some(bind) =
        bind_placement(&read.surface.positions, &placement, &joint_worlds, &inverse_bind)
    {
        warnings.push(placed_by_binds_warning(&mesh.label));
        placement = bind;
        mesh.frame = Frame::new(&bind);
        // The first read's warnings stand for this one: the data are the same.
        read = read_surface(reader, &mesh, &mut Vec::new())?;
    }
    let weights = read_weights(reader, &mesh, &read.ranges, joints.len(), warnings)?;
    let shapes = read_shapes(reader, &mesh, &read.ranges, node.weights.as_deref(), warnings)?;
    let skin = Skin {
        node: node_id,
        surface: read.surface,
        joints,
        skin_name: gltf_skin.name.clone().unwrap_or_default(),
        weights,
        attributes: read.custom,
        shapes: shapes.shapes,
        default_shape_weights: shapes.default_weights,
    };
    Ok((skin, inverse_bind, placement))
}

/// [`bind_placement`] of a skinned influence object; `None` also where its skin cannot be
/// read (the object was never skinned here, only placed, so a broken skin of a mesh that
/// is not the chosen one is not an error).
fn influence_bind(
    reader: &AccessorReader<'_>,
    scene: &Scene,
    world: &[Matrix4d],
    skin_idx: usize,
    node_id: NodeId,
    positions: &[Point3],
) -> Option<Matrix4d> {
    let gltf_skin = reader.root().skins.get(skin_idx)?;
    let (joints, inverse_bind) = read_joints(reader, scene, gltf_skin, skin_idx).ok()?;
    let joint_worlds: Vec<Matrix4d> = joints.iter().map(|j| world[j.0]).collect();
    bind_placement(positions, &world[node_id.0], &joint_worlds, &inverse_bind)
}

/// Skin `skin_idx`'s joints (within the joint limit, each a node of the scene) and its
/// inverse bind matrices.
fn read_joints(
    reader: &AccessorReader<'_>,
    scene: &Scene,
    gltf_skin: &json::Skin,
    skin_idx: usize,
) -> Result<(Vec<NodeId>, Vec<Matrix4d>), GltfError> {
    limits::check(
        format!("joint count of skin {skin_idx}"),
        gltf_skin.joints.len() as u64,
        reader.limits().max_joints,
    )?;
    let joints = gltf_skin
        .joints
        .iter()
        .enumerate()
        .map(|(slot, j)| scene.require(j.value(), || format!("joint {slot} of skin {skin_idx}")))
        .collect::<Result<Vec<_>, _>>()?;
    let inverse_bind = read_inverse_binds(reader, gltf_skin, skin_idx)?;
    Ok((joints, inverse_bind))
}

fn placed_by_binds_warning(label: &str) -> String {
    format!(
        "skinned mesh {label:?} was read where its joints and inverse bind matrices place it, not \
         its node's transform (glTF ignores a skinned mesh node's transform; gltfpack stores \
         its dequantization there)"
    )
}

fn read_influences(
    reader: &AccessorReader<'_>,
    scene: &Scene,
    world: &[Matrix4d],
    skin_node: usize,
    warnings: &mut Vec<String>,
) -> Result<Vec<InfluenceObject>, GltfError> {
    let root = reader.root();
    let mut out = Vec::new();
    for (node_idx, _) in mesh_nodes(root, scene) {
        if node_idx == skin_node {
            continue;
        }
        let Some((node_id, mut mesh)) = mesh_ref(root, scene, world, node_idx) else { continue };
        let mut primitives = read_influence_primitives(reader, &mesh)?;
        if let Some(skin_idx) = root.nodes[node_idx].skin.map(|s| s.value()) {
            warnings.push(format!(
                "skinned mesh {:?} is not the chosen skin; read as a static influence object in its rest pose",
                mesh.label
            ));
            let positions: Vec<Point3> =
                primitives.iter().flat_map(|p| p.positions.iter().copied()).collect();
            if let Some(bind) = influence_bind(reader, scene, world, skin_idx, node_id, &positions)
            {
                warnings.push(placed_by_binds_warning(&mesh.label));
                mesh.frame = Frame::new(&bind);
                primitives = read_influence_primitives(reader, &mesh)?;
            }
        }
        let mesh_name = mesh.mesh.name.clone().unwrap_or_else(|| format!("mesh_{}", mesh.mesh_idx));
        out.push(InfluenceObject { node: node_id, mesh_name, primitives });
    }
    Ok(out)
}

/// Landmarks stored by the writer as `extras.landmarks` on the skin node (scene space).
fn read_landmarks(
    root: &json::Root,
    skin_node: usize,
    warnings: &mut Vec<String>,
) -> Vec<NamedPoint> {
    let Some(extras) = root.nodes[skin_node].extras.as_ref() else { return Vec::new() };
    let Ok(value) = serde_json::from_str::<serde_json::Value>(extras.get()) else {
        return Vec::new();
    };
    let Some(list) = value.get("landmarks") else { return Vec::new() };
    let parsed: Option<Vec<NamedPoint>> =
        list.as_array().and_then(|items| items.iter().map(parse_landmark).collect());
    parsed.unwrap_or_else(|| {
        warnings.push("the skin node's extras.landmarks is malformed; ignored".into());
        Vec::new()
    })
}

fn parse_landmark(item: &serde_json::Value) -> Option<NamedPoint> {
    let name = item.get("name")?.as_str()?.to_owned();
    let p = item.get("position")?.as_array()?;
    let coords: Vec<f32> = p.iter().map(|v| v.as_f64().map(|v| v as f32)).collect::<Option<_>>()?;
    match coords[..] {
        [x, y, z] if coords.iter().all(|c| c.is_finite()) => {
            Some(NamedPoint { name, position: Point3::new(x, y, z) })
        }
        _ => None,
    }
}

/// `placement`: the map the skin was read through (its node chain, or its bind map).
fn warn_on_rest_pose(
    rig: &Rig,
    world: &[Matrix4d],
    placement: &Matrix4d,
    warnings: &mut Vec<String>,
) {
    let joint_worlds: Vec<Matrix4d> = rig.skin.joints.iter().map(|j| world[j.0]).collect();
    let skin = &rig.skin;
    let Some(deviation) = rest_pose_deviation(
        &skin.surface.positions,
        &skin.weights,
        placement,
        &joint_worlds,
        &rig.inverse_bind,
    ) else {
        return;
    };
    let size = bounding_diagonal(&skin.surface.positions);
    if deviation > REST_POSE_TOLERANCE * size {
        warnings.push(format!(
            "the skinned rest pose (joints × inverse bind matrices) differs from the node chain by up to {deviation:.3e} \
             ({:.2}% of the mesh size); the node chain is used",
            100.0 * deviation / size.max(f64::MIN_POSITIVE)
        ));
    }
}

fn bounding_diagonal(points: &[Point3]) -> f64 {
    let Some(first) = points.first() else { return 0.0 };
    let (lo, hi) = points.iter().fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    f64::from((hi - lo).norm())
}
