//! Mesh primitives in scene space: the triangle surface of a skin or target, and the
//! primitives of influence objects.
//!
//! Guarantees:
//! - vertex counts are checked against [`Limits::max_vertices`] before any attribute is
//!   read, and triangle counts against [`Limits::max_triangles`];
//! - every index is below its primitive's vertex count; TRIANGLES and LINES index counts
//!   are multiples of 3 and 2;
//! - a surface concatenates its primitives (each must be TRIANGLES, TRIANGLE_STRIP or
//!   TRIANGLE_FAN; strips and fans become triangle lists, winding as in the glTF spec
//!   §3.7.2.1, dropping the degenerate triangles strips use as restarts);
//! - an attribute travels with a surface only when every primitive has it with the same
//!   width; otherwise it is dropped with a warning;
//! - positions, normals and tangents are in scene space (see [`Frame`]);
//! - scene-space triangles are counter-clockwise front faces: under a node whose world
//!   matrix mirrors (negative determinant), glTF shows the clockwise side (§3.7.2.1), so
//!   the winding is reversed, and an influence strip or fan becomes a TRIANGLES list.
//!
//! Label rule for custom (`_`-prefixed) attributes: an attribute is a
//! [`AttributeKind::Label`] when the file stores it as non-normalized integers, or when it
//! is a SCALAR float whose values are all whole numbers with at most
//! [`MAX_LABEL_VALUES`] distinct values (region ids stored as floats, as Blender does).
//! Everything else is [`AttributeKind::Continuous`].

use std::collections::{BTreeMap, BTreeSet};

use gltf::json;
use gltf::json::mesh::{Mode, Semantic};
use gltf::json::validation::Checked;

use super::GltfError;
use super::accessor::{AccessorReader, Expect, Floats, expect};
use super::frame::Frame;
use super::limits;
use crate::geometry::math::{Point3, Vector3};
use crate::rig::{AttributeKind, Primitive, PrimitiveMode, SurfaceMesh, VertexAttribute};

/// Most distinct values a float SCALAR attribute may take and still count as a label.
pub const MAX_LABEL_VALUES: usize = 256;

/// A triangle surface read from one mesh, with what travels with it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SurfaceRead {
    pub surface: SurfaceMesh,
    /// Custom (`_`-prefixed) attributes, with their kind.
    pub custom: Vec<VertexAttribute>,
    /// First vertex and vertex count of each primitive in the concatenated arrays.
    pub ranges: Vec<(usize, usize)>,
}

/// One mesh as used by one node.
pub(crate) struct MeshRef<'a> {
    pub mesh_idx: usize,
    pub mesh: &'a json::Mesh,
    /// Name used in messages and given to the surface: the node's name.
    pub label: String,
    /// Local → scene.
    pub frame: Frame,
}

/// The glTF name of an attribute semantic.
pub(crate) fn semantic_name(semantic: &Checked<Semantic>) -> String {
    semantic.to_string()
}

/// The accessor of a primitive attribute, if present.
pub(crate) fn attribute(primitive: &json::mesh::Primitive, semantic: Semantic) -> Option<usize> {
    primitive.attributes.get(&Checked::Valid(semantic)).map(|i| i.value())
}

/// Vertex count of each primitive (its POSITION count), checked against the limit.
pub(crate) fn primitive_vertex_counts(
    reader: &AccessorReader<'_>,
    mesh: &MeshRef<'_>,
) -> Result<Vec<usize>, GltfError> {
    let mut total = 0u64;
    let mut counts = Vec::with_capacity(mesh.mesh.primitives.len());
    for primitive in &mesh.mesh.primitives {
        // Validation guarantees every primitive has POSITION.
        let count = attribute(primitive, Semantic::Positions).map_or(Ok(0), |a| reader.count(a))?;
        total = total.saturating_add(count);
        limits::check(
            format!("vertex count of mesh {:?}", mesh.label),
            total,
            reader.limits().max_vertices,
        )?;
        counts.push(count as usize);
    }
    Ok(counts)
}

/// Total vertex count of a mesh (for choosing among meshes), without the limit check.
pub(crate) fn mesh_vertex_count(reader: &AccessorReader<'_>, mesh: &json::Mesh) -> u64 {
    mesh.primitives
        .iter()
        .filter_map(|p| attribute(p, Semantic::Positions))
        .filter_map(|a| reader.count(a).ok())
        .fold(0u64, u64::saturating_add)
}

/// Reads a mesh as one triangle surface in scene space.
///
/// # Errors
/// A non-triangle primitive, bad indices, or any accessor error.
pub(crate) fn read_surface(
    reader: &AccessorReader<'_>,
    mesh: &MeshRef<'_>,
    warnings: &mut Vec<String>,
) -> Result<SurfaceRead, GltfError> {
    let counts = primitive_vertex_counts(reader, mesh)?;
    let mut positions = Vec::with_capacity(counts.iter().sum());
    let mut triangles = Vec::new();
    let mut ranges = Vec::with_capacity(counts.len());
    let mut per_primitive = Vec::with_capacity(counts.len());
    for (primitive_idx, (primitive, &n_vertices)) in
        mesh.mesh.primitives.iter().zip(&counts).enumerate()
    {
        let mode = triangle_mode(primitive, mesh, primitive_idx)?;
        let base = positions.len();
        positions.extend(read_positions(reader, primitive, mesh, primitive_idx, n_vertices)?);
        let indices = read_indices(reader, primitive, mesh, primitive_idx, n_vertices)?;
        let mut local = triangulate(mode, &indices, mesh, primitive_idx)?;
        if mesh.frame.mirrors() {
            // A mirroring node shows its clockwise side (spec §3.7.2.1); in scene space
            // the front faces must be counter-clockwise.
            flip_winding(&mut local);
        }
        limits::check(
            format!("triangle count of mesh {:?}", mesh.label),
            (triangles.len() + local.len()) as u64,
            reader.limits().max_triangles,
        )?;
        let base = base as u32;
        triangles.extend(local.iter().map(|t| t.map(|i| i + base)));
        ranges.push((base as usize, n_vertices));
        per_primitive.push(read_vertex_attributes(
            reader,
            primitive,
            mesh,
            primitive_idx,
            n_vertices,
        )?);
    }
    let merged = merge_attributes(per_primitive, &mesh.label, warnings);
    Ok(assemble_surface(mesh, positions, triangles, merged, ranges))
}

fn triangle_mode(
    primitive: &json::mesh::Primitive,
    mesh: &MeshRef<'_>,
    primitive_idx: usize,
) -> Result<Mode, GltfError> {
    match primitive.mode {
        Checked::Valid(m @ (Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan)) => Ok(m),
        Checked::Valid(other) => Err(GltfError::PrimitiveMode {
            mesh: mesh.label.clone(),
            primitive_idx,
            mode: mode_name(other).to_owned(),
        }),
        Checked::Invalid => Err(GltfError::PrimitiveMode {
            mesh: mesh.label.clone(),
            primitive_idx,
            mode: "invalid".into(),
        }),
    }
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Points => "POINTS",
        Mode::Lines => "LINES",
        Mode::LineLoop => "LINE_LOOP",
        Mode::LineStrip => "LINE_STRIP",
        Mode::Triangles => "TRIANGLES",
        Mode::TriangleStrip => "TRIANGLE_STRIP",
        Mode::TriangleFan => "TRIANGLE_FAN",
    }
}

fn attribute_label(name: &str, mesh: &MeshRef<'_>, primitive_idx: usize) -> String {
    format!("{name} of mesh {:?} primitive {primitive_idx}", mesh.label)
}

fn read_positions(
    reader: &AccessorReader<'_>,
    primitive: &json::mesh::Primitive,
    mesh: &MeshRef<'_>,
    primitive_idx: usize,
    n_vertices: usize,
) -> Result<Vec<Point3>, GltfError> {
    let Some(accessor) = attribute(primitive, Semantic::Positions) else {
        return Ok(Vec::new());
    };
    let label = attribute_label("POSITION", mesh, primitive_idx);
    let floats = reader.floats_exact(accessor, &label, &expect::POSITION, n_vertices)?;
    Ok(floats.values.chunks_exact(3).map(|p| mesh.frame.point([p[0], p[1], p[2]])).collect())
}

/// The primitive's indices (or `0..n` when it has none), each checked to be in range.
fn read_indices(
    reader: &AccessorReader<'_>,
    primitive: &json::mesh::Primitive,
    mesh: &MeshRef<'_>,
    primitive_idx: usize,
    n_vertices: usize,
) -> Result<Vec<u32>, GltfError> {
    let Some(accessor) = primitive.indices.map(|i| i.value()) else {
        return Ok((0..n_vertices as u32).collect());
    };
    let label = attribute_label("indices", mesh, primitive_idx);
    let indices = reader.uints(accessor, &label, &expect::INDICES)?;
    if let Some(position) = indices.iter().position(|&i| i as usize >= n_vertices) {
        return Err(GltfError::IndexOutOfRange {
            mesh: mesh.label.clone(),
            primitive_idx,
            position,
            index: indices[position],
            n_vertices,
        });
    }
    Ok(indices)
}

/// Triangle list of a TRIANGLES, TRIANGLE_STRIP or TRIANGLE_FAN index sequence.
pub(crate) fn triangulate(
    mode: Mode,
    indices: &[u32],
    mesh: &MeshRef<'_>,
    primitive_idx: usize,
) -> Result<Vec<[u32; 3]>, GltfError> {
    match mode {
        Mode::Triangles if !indices.len().is_multiple_of(3) => Err(GltfError::IndexCount {
            mesh: mesh.label.clone(),
            primitive_idx,
            count: indices.len(),
            multiple: 3,
        }),
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan => {
            Ok(primitive_mode(mode).triangles(indices))
        }
        other => Err(GltfError::PrimitiveMode {
            mesh: mesh.label.clone(),
            primitive_idx,
            mode: mode_name(other).to_owned(),
        }),
    }
}

/// Reverses the winding of every triangle (for frames that mirror).
pub(crate) fn flip_winding(triangles: &mut [[u32; 3]]) {
    for t in triangles {
        t.swap(1, 2);
    }
}

/// The format rule of a per-vertex attribute carried as floats, or `None` for the
/// attributes handled elsewhere (POSITION, JOINTS_n, WEIGHTS_n).
fn vertex_attribute_rule(semantic: &Semantic) -> Option<&'static Expect> {
    match semantic {
        Semantic::Normals => Some(&expect::NORMAL),
        Semantic::Tangents => Some(&expect::TANGENT),
        Semantic::Colors(_) => Some(&expect::COLOR),
        Semantic::TexCoords(_) => Some(&expect::TEXCOORD),
        Semantic::Extras(_) => Some(&expect::CUSTOM),
        Semantic::Positions | Semantic::Joints(_) | Semantic::Weights(_) => None,
    }
}

fn read_vertex_attributes(
    reader: &AccessorReader<'_>,
    primitive: &json::mesh::Primitive,
    mesh: &MeshRef<'_>,
    primitive_idx: usize,
    n_vertices: usize,
) -> Result<BTreeMap<String, Floats>, GltfError> {
    let mut out = BTreeMap::new();
    for (semantic, accessor) in &primitive.attributes {
        let Checked::Valid(valid) = semantic else { continue };
        let Some(rule) = vertex_attribute_rule(valid) else { continue };
        let name = semantic_name(semantic);
        let label = attribute_label(&name, mesh, primitive_idx);
        out.insert(name, reader.floats_exact(accessor.value(), &label, rule, n_vertices)?);
    }
    Ok(out)
}

/// Concatenates the attributes every primitive has with the same width.
fn merge_attributes(
    per_primitive: Vec<BTreeMap<String, Floats>>,
    mesh_label: &str,
    warnings: &mut Vec<String>,
) -> BTreeMap<String, Floats> {
    let names: BTreeSet<String> = per_primitive.iter().flat_map(|m| m.keys().cloned()).collect();
    let mut merged = BTreeMap::new();
    for name in names {
        let parts: Vec<&Floats> = per_primitive.iter().filter_map(|m| m.get(&name)).collect();
        let components = parts[0].components;
        if parts.len() != per_primitive.len() || parts.iter().any(|p| p.components != components) {
            warnings.push(format!(
                "mesh {mesh_label:?}: attribute {name} is missing from some primitives or changes width; dropped"
            ));
            continue;
        }
        let values = parts.iter().flat_map(|p| p.values.iter().copied()).collect();
        let from_integers = parts.iter().all(|p| p.from_integers);
        merged.insert(name, Floats { values, components, from_integers });
    }
    merged
}

fn assemble_surface(
    mesh: &MeshRef<'_>,
    positions: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    mut attributes: BTreeMap<String, Floats>,
    ranges: Vec<(usize, usize)>,
) -> SurfaceRead {
    let normals = attributes
        .remove("NORMAL")
        .map(|n| n.values.chunks_exact(3).map(|v| mesh.frame.normal([v[0], v[1], v[2]])).collect());
    let mut passthrough = Vec::new();
    let mut custom = Vec::new();
    for (name, floats) in attributes {
        if name.starts_with('_') {
            let kind = attribute_kind(&floats);
            custom.push(VertexAttribute {
                name,
                kind,
                components: floats.components,
                values: floats.values,
            });
        } else {
            let values = if name == "TANGENT" {
                tangents_to_scene(&mesh.frame, &floats.values)
            } else {
                floats.values
            };
            passthrough.push(VertexAttribute {
                name,
                kind: AttributeKind::Continuous,
                components: floats.components,
                values,
            });
        }
    }
    let surface =
        SurfaceMesh { name: mesh.label.clone(), positions, normals, triangles, passthrough };
    SurfaceRead { surface, custom, ranges }
}

/// Tangent xyz through the frame's linear part, renormalised; the handedness sign `w`
/// flips when the frame mirrors.
fn tangents_to_scene(frame: &Frame, values: &[f32]) -> Vec<f32> {
    let sign = if frame.mirrors() { -1.0 } else { 1.0 };
    values
        .chunks_exact(4)
        .flat_map(|t| {
            let v = frame.vector([t[0], t[1], t[2]]);
            let v = v.try_normalize(0.0).unwrap_or(v);
            [v.x, v.y, v.z, t[3] * sign]
        })
        .collect()
}

/// The kind of a custom attribute (see the label rule in the module docs).
pub(crate) fn attribute_kind(floats: &Floats) -> AttributeKind {
    if floats.from_integers {
        return AttributeKind::Label;
    }
    if floats.components != 1 || floats.values.iter().any(|v| v.fract() != 0.0) {
        return AttributeKind::Continuous;
    }
    let mut distinct = BTreeSet::new();
    for v in &floats.values {
        distinct.insert(v.to_bits());
        if distinct.len() > MAX_LABEL_VALUES {
            return AttributeKind::Continuous;
        }
    }
    AttributeKind::Label
}

/// Reads every primitive of an influence object (any mode) in scene space.
///
/// # Errors
/// Bad indices or any accessor error.
pub(crate) fn read_influence_primitives(
    reader: &AccessorReader<'_>,
    mesh: &MeshRef<'_>,
) -> Result<Vec<Primitive>, GltfError> {
    let counts = primitive_vertex_counts(reader, mesh)?;
    let mut out = Vec::with_capacity(counts.len());
    for (primitive_idx, (primitive, &n_vertices)) in
        mesh.mesh.primitives.iter().zip(&counts).enumerate()
    {
        let Checked::Valid(mode) = primitive.mode else {
            return Err(GltfError::PrimitiveMode {
                mesh: mesh.label.clone(),
                primitive_idx,
                mode: "invalid".into(),
            });
        };
        let positions = read_positions(reader, primitive, mesh, primitive_idx, n_vertices)?;
        let normals = match attribute(primitive, Semantic::Normals) {
            None => None,
            Some(accessor) => {
                let label = attribute_label("NORMAL", mesh, primitive_idx);
                let floats = reader.floats_exact(accessor, &label, &expect::NORMAL, n_vertices)?;
                Some(
                    floats
                        .values
                        .chunks_exact(3)
                        .map(|v| mesh.frame.normal([v[0], v[1], v[2]]))
                        .collect::<Vec<Vector3>>(),
                )
            }
        };
        let indices = match primitive.indices {
            None => None,
            Some(_) => Some(read_indices(reader, primitive, mesh, primitive_idx, n_vertices)?),
        };
        check_index_multiple(
            mode,
            indices.as_ref().map_or(n_vertices, Vec::len),
            mesh,
            primitive_idx,
        )?;
        let (mode, indices) = scene_winding(primitive_mode(mode), indices, n_vertices, &mesh.frame);
        out.push(Primitive { mode, positions, normals, indices });
    }
    Ok(out)
}

/// Triangle primitives under a mirroring frame become TRIANGLES with reversed winding,
/// so that scene-space front faces are counter-clockwise; anything else is unchanged.
pub(crate) fn scene_winding(
    mode: PrimitiveMode,
    indices: Option<Vec<u32>>,
    n_vertices: usize,
    frame: &Frame,
) -> (PrimitiveMode, Option<Vec<u32>>) {
    if !frame.mirrors() || !mode.draws_triangles() {
        return (mode, indices);
    }
    let sequence = indices.unwrap_or_else(|| (0..n_vertices as u32).collect());
    let mut triangles = mode.triangles(&sequence);
    flip_winding(&mut triangles);
    (PrimitiveMode::Triangles, Some(triangles.into_iter().flatten().collect()))
}

fn check_index_multiple(
    mode: Mode,
    count: usize,
    mesh: &MeshRef<'_>,
    primitive_idx: usize,
) -> Result<(), GltfError> {
    let multiple = match mode {
        Mode::Triangles => 3,
        Mode::Lines => 2,
        _ => 1,
    };
    if count.is_multiple_of(multiple) {
        Ok(())
    } else {
        Err(GltfError::IndexCount { mesh: mesh.label.clone(), primitive_idx, count, multiple })
    }
}

pub(crate) fn primitive_mode(mode: Mode) -> PrimitiveMode {
    match mode {
        Mode::Points => PrimitiveMode::Points,
        Mode::Lines => PrimitiveMode::Lines,
        Mode::LineLoop => PrimitiveMode::LineLoop,
        Mode::LineStrip => PrimitiveMode::LineStrip,
        Mode::Triangles => PrimitiveMode::Triangles,
        Mode::TriangleStrip => PrimitiveMode::TriangleStrip,
        Mode::TriangleFan => PrimitiveMode::TriangleFan,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::math::Matrix4d;

    fn mesh_ref(mesh: &json::Mesh) -> MeshRef<'_> {
        MeshRef { mesh_idx: 0, mesh, label: "m".into(), frame: Frame::new(&Matrix4d::identity()) }
    }

    fn empty_mesh() -> json::Mesh {
        serde_json::from_str(r#"{"primitives":[]}"#).expect("mesh json")
    }

    #[test]
    fn strips_alternate_winding_and_drop_restarts() {
        let mesh = empty_mesh();
        let m = mesh_ref(&mesh);
        let t = triangulate(Mode::TriangleStrip, &[0, 1, 2, 3], &m, 0).expect("strip");
        assert_eq!(t, vec![[0, 1, 2], [1, 3, 2]]);
        let t = triangulate(Mode::TriangleStrip, &[0, 1, 2, 2, 3, 4], &m, 0)
            .expect("strip with restart");
        // One repeated index makes two degenerate triangles and flips the parity, as in GL.
        assert_eq!(t, vec![[0, 1, 2], [2, 4, 3]]);
    }

    #[test]
    fn fans_share_the_first_vertex() {
        let mesh = empty_mesh();
        let t = triangulate(Mode::TriangleFan, &[0, 1, 2, 3], &mesh_ref(&mesh), 0).expect("fan");
        assert_eq!(t, vec![[1, 2, 0], [2, 3, 0]]);
    }

    #[test]
    fn triangle_lists_need_a_multiple_of_three() {
        let mesh = empty_mesh();
        let err = triangulate(Mode::Triangles, &[0, 1, 2, 0], &mesh_ref(&mesh), 1)
            .expect_err("4 indices");
        assert_eq!(
            err,
            GltfError::IndexCount { mesh: "m".into(), primitive_idx: 1, count: 4, multiple: 3 }
        );
    }

    #[test]
    fn label_rule() {
        let f = |values: Vec<f32>, components, from_integers| Floats {
            values,
            components,
            from_integers,
        };
        assert_eq!(attribute_kind(&f(vec![0.0, 1.0, 2.0, 1.0], 1, false)), AttributeKind::Label);
        assert_eq!(attribute_kind(&f(vec![0.0, 0.5], 1, false)), AttributeKind::Continuous);
        assert_eq!(attribute_kind(&f(vec![0.0, 1.0, 2.0], 3, false)), AttributeKind::Continuous);
        assert_eq!(attribute_kind(&f(vec![3.0, 7.0], 2, true)), AttributeKind::Label);
        let many: Vec<f32> = (0..=MAX_LABEL_VALUES as u32).map(|v| v as f32).collect();
        assert_eq!(attribute_kind(&f(many, 1, false)), AttributeKind::Continuous);
    }
}
