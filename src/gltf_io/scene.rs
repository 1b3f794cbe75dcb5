//! The scene graph: which nodes belong to the scene, their parents, and local TRS.
//!
//! Guarantees of [`read_scene`]:
//! - the scene is the default scene, else scene 0, else (no scenes) every root node;
//! - a node listed as the child of two nodes, a node that is its own ancestor, or a
//!   scene entry that is not a root is an error naming the node;
//! - the rig's nodes are the scene's nodes in file order, so node ids follow the file;
//! - every transform is finite; rotations are normalised; a `matrix` is decomposed into
//!   TRS, with a warning when shear makes the decomposition inexact.

use gltf::json;

use super::GltfError;
use crate::geometry::math::{Matrix3d, Matrix4d, Quaternion, Vector3d};
use crate::rig::{Node, NodeId, Trs};

/// Decomposition error (largest matrix entry difference, relative to the largest scale)
/// above which a node matrix is reported as not a TRS.
const DECOMPOSITION_TOLERANCE: f64 = 1e-5;

/// The scene's nodes and the map from glTF node index to rig node.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Scene {
    pub nodes: Vec<Node>,
    /// `rig_id[gltf_node_idx]` is the node's id in the rig, or `None` outside the scene.
    pub rig_id: Vec<Option<NodeId>>,
    /// `gltf_idx[rig_node_idx]` is the node's index in the file.
    pub gltf_idx: Vec<usize>,
}

impl Scene {
    /// The rig id of a glTF node, or an error naming `what` uses it.
    pub fn require(
        &self,
        gltf_node_idx: usize,
        what: impl FnOnce() -> String,
    ) -> Result<NodeId, GltfError> {
        self.rig_id
            .get(gltf_node_idx)
            .copied()
            .flatten()
            .ok_or_else(|| GltfError::NodeNotInScene { what: what(), node_idx: gltf_node_idx })
    }
}

/// The display name of a glTF node: its name, or `node_<index>`.
pub(crate) fn node_name(root: &json::Root, node_idx: usize) -> String {
    root.nodes
        .get(node_idx)
        .and_then(|n| n.name.clone())
        .unwrap_or_else(|| format!("node_{node_idx}"))
}

/// The scene's nodes that carry a mesh, as `(glTF node index, mesh index)`, in file order.
pub(crate) fn mesh_nodes(root: &json::Root, scene: &Scene) -> Vec<(usize, usize)> {
    scene.gltf_idx.iter().filter_map(|&i| root.nodes[i].mesh.map(|m| (i, m.value()))).collect()
}

/// The first candidate node whose name is `name`, else the first whose mesh is named so.
pub(crate) fn find_by_name(
    root: &json::Root,
    candidates: &[(usize, usize)],
    name: &str,
) -> Option<(usize, usize)> {
    let node_named = candidates.iter().find(|(n, _)| root.nodes[*n].name.as_deref() == Some(name));
    let mesh_named = || {
        candidates
            .iter()
            .find(|(_, m)| root.meshes.get(*m).and_then(|m| m.name.as_deref()) == Some(name))
    };
    node_named.or_else(mesh_named).copied()
}

/// Reads the scene's nodes with their parents and local transforms.
///
/// # Errors
/// The hierarchy and transform errors listed in the module docs.
pub(crate) fn read_scene(
    root: &json::Root,
    warnings: &mut Vec<String>,
) -> Result<Scene, GltfError> {
    let parents = parent_table(root)?;
    check_acyclic(root, &parents)?;
    let roots = scene_roots(root, &parents)?;
    let in_scene = descendants(root, &roots);
    let gltf_idx: Vec<usize> = (0..root.nodes.len()).filter(|&i| in_scene[i]).collect();
    let mut rig_id = vec![None; root.nodes.len()];
    for (rig_idx, &i) in gltf_idx.iter().enumerate() {
        rig_id[i] = Some(NodeId(rig_idx));
    }
    let nodes = gltf_idx
        .iter()
        .map(|&i| {
            Ok(Node {
                name: node_name(root, i),
                parent: parents[i].and_then(|p| rig_id[p]),
                local: local_transform(root, i, warnings)?,
            })
        })
        .collect::<Result<Vec<_>, GltfError>>()?;
    Ok(Scene { nodes, rig_id, gltf_idx })
}

/// The parent of each node, from the `children` lists.
fn parent_table(root: &json::Root) -> Result<Vec<Option<usize>>, GltfError> {
    let mut parents: Vec<Option<usize>> = vec![None; root.nodes.len()];
    for (parent_idx, node) in root.nodes.iter().enumerate() {
        for child in node.children.iter().flatten() {
            let child_idx = child.value();
            if child_idx == parent_idx {
                return Err(GltfError::NodeCycle {
                    node_idx: child_idx,
                    name: node_name(root, child_idx),
                });
            }
            // Validation guarantees the index is in range.
            match parents.get_mut(child_idx) {
                Some(Some(first_parent)) => {
                    return Err(GltfError::NodeTwoParents {
                        node_idx: child_idx,
                        name: node_name(root, child_idx),
                        first_parent: *first_parent,
                        second_parent: parent_idx,
                    });
                }
                Some(slot) => *slot = Some(parent_idx),
                None => {}
            }
        }
    }
    Ok(parents)
}

/// With one parent per node, a cycle is a walk up that never reaches a root.
fn check_acyclic(root: &json::Root, parents: &[Option<usize>]) -> Result<(), GltfError> {
    // 0 = unknown, 1 = on the current walk, 2 = known to reach a root.
    let mut state = vec![0u8; parents.len()];
    for start in 0..parents.len() {
        let mut walk = Vec::new();
        let mut cursor = Some(start);
        while let Some(i) = cursor {
            match state[i] {
                2 => break,
                1 => return Err(GltfError::NodeCycle { node_idx: i, name: node_name(root, i) }),
                _ => {
                    state[i] = 1;
                    walk.push(i);
                    cursor = parents[i];
                }
            }
        }
        for i in walk {
            state[i] = 2;
        }
    }
    Ok(())
}

fn scene_roots(root: &json::Root, parents: &[Option<usize>]) -> Result<Vec<usize>, GltfError> {
    let scene =
        root.scene.map(|s| s.value()).or(if root.scenes.is_empty() { None } else { Some(0) });
    let Some(scene) = scene.and_then(|s| root.scenes.get(s)) else {
        return Ok((0..parents.len()).filter(|&i| parents[i].is_none()).collect());
    };
    scene
        .nodes
        .iter()
        .map(|n| {
            let node_idx = n.value();
            match parents.get(node_idx).copied().flatten() {
                Some(parent_idx) => Err(GltfError::SceneNodeNotRoot {
                    node_idx,
                    name: node_name(root, node_idx),
                    parent_idx,
                }),
                None => Ok(node_idx),
            }
        })
        .collect()
}

fn descendants(root: &json::Root, roots: &[usize]) -> Vec<bool> {
    let mut seen = vec![false; root.nodes.len()];
    let mut stack: Vec<usize> = roots.to_vec();
    while let Some(i) = stack.pop() {
        if std::mem::replace(&mut seen[i], true) {
            continue;
        }
        stack.extend(root.nodes[i].children.iter().flatten().map(|c| c.value()));
    }
    seen
}

fn local_transform(
    root: &json::Root,
    node_idx: usize,
    warnings: &mut Vec<String>,
) -> Result<Trs, GltfError> {
    let node = &root.nodes[node_idx];
    let bad = |problem: &str| GltfError::NodeTransform {
        node_idx,
        name: node_name(root, node_idx),
        problem: problem.to_owned(),
    };
    if let Some(m) = node.matrix {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(bad("has a non-finite matrix"));
        }
        let matrix = Matrix4d::from_column_slice(&m.map(f64::from));
        let (trs, error) = decompose(&matrix);
        if error > DECOMPOSITION_TOLERANCE {
            warnings.push(format!(
                "node {node_idx} ({:?}) has a matrix with shear or projection that TRS cannot express; \
                 decomposed with max entry error {error:.3e}",
                node_name(root, node_idx)
            ));
        }
        return Ok(trs);
    }
    let t = node.translation.unwrap_or([0.0; 3]);
    let s = node.scale.unwrap_or([1.0; 3]);
    let r = node.rotation.as_ref().map_or([0.0, 0.0, 0.0, 1.0], |q| q.0);
    if t.iter().chain(&s).chain(&r).any(|v| !v.is_finite()) {
        return Err(bad("has a non-finite translation, rotation or scale"));
    }
    let q = nalgebra::Quaternion::new(
        f64::from(r[3]),
        f64::from(r[0]),
        f64::from(r[1]),
        f64::from(r[2]),
    );
    let rotation =
        Quaternion::try_new(q, 1e-12).ok_or_else(|| bad("has a zero rotation quaternion"))?;
    Ok(Trs {
        translation: Vector3d::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2])),
        rotation,
        scale: Vector3d::new(f64::from(s[0]), f64::from(s[1]), f64::from(s[2])),
    })
}

/// Decomposes an affine matrix into TRS; returns the TRS and the largest entry error of
/// its matrix relative to the input, divided by the largest scale.
///
/// Scale is the column norms (one negated when the determinant is negative); rotation is
/// the nearest rotation to the scale-free linear part.
pub(crate) fn decompose(m: &Matrix4d) -> (Trs, f64) {
    let linear: Matrix3d = m.fixed_view::<3, 3>(0, 0).into_owned();
    let mut scale =
        Vector3d::new(linear.column(0).norm(), linear.column(1).norm(), linear.column(2).norm());
    if linear.determinant() < 0.0 {
        scale.x = -scale.x;
    }
    let mut unscaled = linear;
    for c in 0..3 {
        if scale[c] != 0.0 {
            unscaled.column_mut(c).unscale_mut(scale[c]);
        }
    }
    let rotation = Quaternion::from_matrix(&unscaled);
    let trs = Trs { translation: Vector3d::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), rotation, scale };
    let rebuilt = trs.to_matrix();
    let error = (rebuilt - m).abs().max() / scale.abs().max().max(f64::MIN_POSITIVE);
    (trs, error)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root(json: &str) -> json::Root {
        json::Root::from_slice(json.as_bytes()).expect("fixture json")
    }

    #[test]
    fn hierarchy_and_parents_follow_file_order() {
        let r = root(
            r#"{"asset":{"version":"2.0"},"scenes":[{"nodes":[2]}],
            "nodes":[{"name":"b"},{"name":"unused"},{"name":"a","children":[0]}]}"#,
        );
        let scene = read_scene(&r, &mut Vec::new()).expect("valid");
        assert_eq!(scene.nodes.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), ["b", "a"]);
        assert_eq!(scene.nodes[0].parent, Some(NodeId(1)));
        assert_eq!(scene.rig_id, vec![Some(NodeId(0)), None, Some(NodeId(1))]);
        assert_eq!(scene.gltf_idx, vec![0, 2]);
    }

    #[test]
    fn no_scenes_means_every_root() {
        let r = root(r#"{"asset":{"version":"2.0"},"nodes":[{"children":[1]},{},{}]}"#);
        let scene = read_scene(&r, &mut Vec::new()).expect("valid");
        assert_eq!(scene.nodes.len(), 3);
        assert_eq!(scene.nodes[1].name, "node_1");
    }

    #[test]
    fn cycles_and_two_parents_name_the_node() {
        let r = root(
            r#"{"asset":{"version":"2.0"},"nodes":[{"name":"a","children":[1]},{"name":"b","children":[0]}]}"#,
        );
        assert!(matches!(read_scene(&r, &mut Vec::new()), Err(GltfError::NodeCycle { .. })));
        let r = root(r#"{"asset":{"version":"2.0"},"nodes":[{"name":"a","children":[0]}]}"#);
        assert_eq!(
            read_scene(&r, &mut Vec::new()),
            Err(GltfError::NodeCycle { node_idx: 0, name: "a".into() })
        );
        let r = root(
            r#"{"asset":{"version":"2.0"},"nodes":[{"children":[2]},{"children":[2]},{"name":"c"}]}"#,
        );
        assert_eq!(
            read_scene(&r, &mut Vec::new()),
            Err(GltfError::NodeTwoParents {
                node_idx: 2,
                name: "c".into(),
                first_parent: 0,
                second_parent: 1
            })
        );
    }

    #[test]
    fn matrix_nodes_decompose_exactly_without_shear() {
        let r = root(
            r#"{"asset":{"version":"2.0"},"nodes":[{"matrix":[0,2,0,0, -2,0,0,0, 0,0,2,0, 1,2,3,1]}]}"#,
        );
        let mut warnings = Vec::new();
        let scene = read_scene(&r, &mut warnings).expect("valid");
        let trs = scene.nodes[0].local;
        assert!((trs.scale - Vector3d::repeat(2.0)).norm() < 1e-12);
        assert!((trs.translation - Vector3d::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        assert!((trs.rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!(warnings.is_empty(), "{warnings:?}");
    }

    #[test]
    fn sheared_matrix_warns() {
        let r = root(
            r#"{"asset":{"version":"2.0"},"nodes":[{"matrix":[1,0,0,0, 0.5,1,0,0, 0,0,1,0, 0,0,0,1]}]}"#,
        );
        let mut warnings = Vec::new();
        read_scene(&r, &mut warnings).expect("valid");
        assert_eq!(warnings.len(), 1);
        assert!(warnings[0].contains("shear"), "{}", warnings[0]);
    }

    #[test]
    fn mirrored_matrix_keeps_the_mirror() {
        let m = Matrix4d::new_nonuniform_scaling(&Vector3d::new(1.0, -1.0, 1.0));
        let (trs, error) = decompose(&m);
        assert!(error < 1e-12, "{error}");
        assert!(trs.scale.x * trs.scale.y * trs.scale.z < 0.0);
    }

    #[test]
    fn zero_quaternion_is_an_error() {
        let r = root(r#"{"asset":{"version":"2.0"},"nodes":[{"name":"z","rotation":[0,0,0,0]}]}"#);
        assert!(matches!(
            read_scene(&r, &mut Vec::new()),
            Err(GltfError::NodeTransform { node_idx: 0, .. })
        ));
    }
}
