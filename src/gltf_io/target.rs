//! `read_target`: the target face as a triangle surface, from glTF/GLB or OBJ.
//!
//! Choice of mesh in a glTF target: the mesh node named `target_mesh` (node name, else
//! mesh name); with no name given, the only mesh node of the scene; of several, the one
//! the landmark file names (its `"mesh"`, [`read_target_for`]), with a warning saying so.
//! Several mesh nodes and no name that picks one is an error listing them, rather than a
//! guess: a target file that also holds eyeballs or teeth must say which mesh is the face.
//!
//! Guarantees: POSITION, NORMAL and TANGENT are in scene space; TEXCOORD_n, COLOR_n and
//! TANGENT travel as passthrough attributes; skins, morph targets and custom attributes
//! of a target are ignored with a warning; a target without triangles is an error.

use super::GltfError;
use super::accessor::AccessorReader;
use super::document::Document;
use super::frame::Frame;
use super::glb::{looks_like_gltf, parse_container};
use super::limits::{self, Limits};
use super::mesh::{MeshRef, read_surface};
use super::obj::{looks_like_obj, read_obj};
use super::scene::{find_by_name, mesh_nodes, node_name, read_scene};
use crate::rig::{SurfaceMesh, world_matrices};

/// Reads a target surface from glTF 2.0 bytes (GLB or `.gltf` with embedded buffers) or
/// Wavefront OBJ text. Returns the surface and the warnings.
///
/// # Errors
/// [`GltfError::NotMesh`] when the bytes are neither; [`GltfError::AmbiguousTarget`],
/// [`GltfError::UnknownMesh`] or [`GltfError::NoMesh`] when no mesh can be chosen;
/// [`GltfError::NoTriangles`]; and every glTF or OBJ error with its location.
///
/// # Example
/// ```
/// use rigtransfer::gltf_io::{read_target, Limits};
///
/// let obj = b"o Face\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n";
/// let (surface, warnings) = read_target(obj, None, &Limits::default())?;
/// assert_eq!(surface.name, "Face");
/// assert_eq!(surface.positions.len(), 4);
/// assert_eq!(surface.triangles, vec![[0, 1, 2], [0, 2, 3]]);
/// assert!(warnings.is_empty());
/// # Ok::<(), rigtransfer::gltf_io::GltfError>(())
/// ```
pub fn read_target(
    bytes: &[u8],
    target_mesh: Option<&str>,
    limits: &Limits,
) -> Result<(SurfaceMesh, Vec<String>), GltfError> {
    read_target_for(bytes, target_mesh, None, limits)
}

/// [`read_target`] for landmarks that name their mesh (`landmarks_mesh`, the landmark
/// file's `"mesh"`): where the file has several mesh nodes and `target_mesh` names none,
/// the node so named is the target. Where the file has one mesh, that one is read
/// whatever the landmark file calls it (an OBJ's object or a node renamed on export).
///
/// # Errors
/// As [`read_target`]; [`GltfError::AmbiguousTarget`] also when `landmarks_mesh` is among
/// none of several mesh nodes.
///
/// ```
/// use rigtransfer::gltf_io::{Limits, read_target_for};
/// let obj = b"o Head\nv 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n";
/// let (surface, _) = read_target_for(obj, None, Some("Face"), &Limits::default())?;
/// assert_eq!(surface.name, "Head");
/// # Ok::<(), rigtransfer::gltf_io::GltfError>(())
/// ```
pub fn read_target_for(
    bytes: &[u8],
    target_mesh: Option<&str>,
    landmarks_mesh: Option<&str>,
    limits: &Limits,
) -> Result<(SurfaceMesh, Vec<String>), GltfError> {
    limits::check("input size in bytes", bytes.len() as u64, limits.max_input_bytes)?;
    if looks_like_gltf(bytes) {
        read_gltf_target(bytes, target_mesh, landmarks_mesh, limits)
    } else if looks_like_obj(bytes) {
        read_obj(bytes, limits)
    } else {
        Err(GltfError::NotMesh)
    }
}

fn read_gltf_target(
    bytes: &[u8],
    target_mesh: Option<&str>,
    landmarks_mesh: Option<&str>,
    limits: &Limits,
) -> Result<(SurfaceMesh, Vec<String>), GltfError> {
    let mut warnings = Vec::new();
    let doc = Document::parse(parse_container(bytes)?, limits, &mut warnings)?;
    let root = &doc.root;
    let reader = AccessorReader::new(&doc, limits);
    let scene = read_scene(root, &mut warnings)?;
    let candidates = mesh_nodes(root, &scene);
    let available = || candidates.iter().map(|(n, _)| node_name(root, *n)).collect::<Vec<_>>();
    let (node_idx, mesh_idx) = match (target_mesh, candidates.as_slice()) {
        (_, []) => return Err(GltfError::NoMesh),
        (Some(name), _) => find_by_name(root, &candidates, name).ok_or_else(|| {
            GltfError::UnknownMesh { kind: "mesh", name: name.to_owned(), available: available() }
        })?,
        (None, [only]) => *only,
        (None, _) => {
            let named = landmarks_mesh
                .and_then(|name| Some((name, find_by_name(root, &candidates, name)?)));
            let Some((name, chosen)) = named else {
                return Err(GltfError::AmbiguousTarget { available: available() });
            };
            warnings.push(format!(
                "the target file has {} mesh nodes; the landmark file's mesh {name:?} was used",
                candidates.len()
            ));
            chosen
        }
    };
    let Some(mesh) = root.meshes.get(mesh_idx) else { return Err(GltfError::NoMesh) };
    // Candidates come from the scene, so the node has a rig id.
    let Some(node_id) = scene.rig_id[node_idx] else { return Err(GltfError::NoMesh) };
    let frame = Frame::new(&world_matrices(&scene.nodes)[node_id.0]);
    let mesh_ref = MeshRef { mesh_idx, mesh, label: node_name(root, node_idx), frame };
    let read = read_surface(&reader, &mesh_ref, &mut warnings)?;
    warn_ignored_parts(&mesh_ref, root.nodes[node_idx].skin.is_some(), &read.custom, &mut warnings);
    if read.surface.triangles.is_empty() {
        return Err(GltfError::NoTriangles { mesh: mesh_ref.label });
    }
    Ok((read.surface, warnings))
}

fn warn_ignored_parts(
    mesh: &MeshRef<'_>,
    skinned: bool,
    custom: &[crate::rig::VertexAttribute],
    warnings: &mut Vec<String>,
) {
    let label = &mesh.label;
    if skinned
        || mesh
            .mesh
            .primitives
            .iter()
            .any(|p| p.attributes.keys().any(|k| k.to_string().starts_with("JOINTS_")))
    {
        warnings.push(format!(
            "target mesh {label:?}: its skin is ignored (the transfer makes a new one)"
        ));
    }
    if mesh.mesh.primitives.iter().any(|p| p.targets.as_ref().is_some_and(|t| !t.is_empty())) {
        warnings.push(format!("target mesh {label:?}: its morph targets are ignored"));
    }
    if !custom.is_empty() {
        let names: Vec<&str> = custom.iter().map(|a| a.name.as_str()).collect();
        warnings.push(format!(
            "target mesh {label:?}: custom attributes {} are ignored",
            names.join(", ")
        ));
    }
}
