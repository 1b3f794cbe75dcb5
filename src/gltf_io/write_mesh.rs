//! Meshes of the GLB being written: the skin mesh and the influence-object meshes.
//!
//! Guarantees:
//! - vertex data is expressed in its node's frame (`local = inverse(node world) · p`);
//! - under a mirroring node frame, triangle winding is reversed (and strips or fans are
//!   written as TRIANGLES), the inverse of the reader's rule;
//! - every written NORMAL is unit length: given normals are renormalised, and missing or
//!   degenerate ones are replaced by area-weighted face normals (or +Z for an isolated
//!   vertex), so viewers can shade the mesh;
//! - WEIGHTS sum to 1 per vertex (normalised in `f64`, the rounding residual added to
//!   the largest weight); an unweighted vertex gets weight 1 on skin joint 0; a joint
//!   repeated within one vertex is merged into its first slot; zero-weight slots name
//!   joint 0;
//! - every value written is finite, and every per-vertex array has one entry per vertex.

use serde_json::{Map, Value, json};

use super::GltfError;
use super::frame::{Frame, UNIT_TOLERANCE};
use super::mesh::{flip_winding, scene_winding};
use super::write_bin::{ARRAY_BUFFER, BinWriter, Storage, TailPlan, write_vec3s};
use crate::geometry::math::{Point3, Vector3};
use crate::rig::{InfluenceObject, Primitive, PrimitiveMode, Skin, SkinWeights, VertexAttribute};

fn unwritable(what: impl Into<String>, problem: impl Into<String>) -> GltfError {
    GltfError::Unwritable { what: what.into(), problem: problem.into() }
}

fn check_finite(what: &str, values: impl IntoIterator<Item = f32>) -> Result<(), GltfError> {
    match values.into_iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(unwritable(what, format!("value {i} is not finite"))),
    }
}

fn check_len(what: &str, actual: usize, expected: usize) -> Result<(), GltfError> {
    if actual == expected {
        Ok(())
    } else {
        Err(unwritable(what, format!("has {actual} values, expected {expected}")))
    }
}

/// The skin's mesh JSON; `to_local` maps scene space into the skin node's frame.
pub(crate) fn skin_mesh(
    skin: &Skin,
    to_local: &Frame,
    morph_storage: Storage,
    bin: &mut BinWriter,
) -> Result<Value, GltfError> {
    let surface = &skin.surface;
    let n = surface.positions.len();
    let label = format!("skin mesh {:?}", surface.name);
    if n == 0 || surface.triangles.is_empty() {
        return Err(unwritable(label, "has no vertices or no triangles"));
    }
    let mut attributes = Map::new();
    attributes
        .insert("POSITION".into(), json!(positions(&label, &surface.positions, to_local, bin)?));
    let normals =
        unit_normals(surface.normals.as_deref(), &surface.positions, &surface.triangles, to_local);
    attributes.insert("NORMAL".into(), json!(bin.floats(&normals, 3, Some(ARRAY_BUFFER), false)));
    for a in &surface.passthrough {
        attributes.insert(a.name.clone(), json!(passthrough(a, n, to_local, bin)?));
    }
    for a in &skin.attributes {
        attributes.insert(a.name.clone(), json!(custom(a, n, bin)?));
    }
    for (set, (joints, weights)) in
        weight_sets(&skin.weights, n, skin.joints.len())?.into_iter().enumerate()
    {
        attributes.insert(format!("JOINTS_{set}"), json!(bin.joints(&joints, skin.joints.len())));
        attributes.insert(
            format!("WEIGHTS_{set}"),
            json!(bin.floats(&weights, 4, Some(ARRAY_BUFFER), false)),
        );
    }
    let indices = triangle_indices(&label, &surface.triangles, n, to_local.mirrors())?;
    let mut primitive =
        json!({"attributes": attributes, "indices": bin.indices(&indices), "mode": 4});
    let mut mesh = json!({"name": surface.name});
    if !skin.shapes.is_empty() {
        primitive["targets"] = json!(morph_targets(skin, n, to_local, morph_storage, bin)?);
        check_len("default shape weights", skin.default_shape_weights.len(), skin.shapes.len())?;
        check_finite("default shape weights", skin.default_shape_weights.iter().copied())?;
        let names: Vec<&str> = skin.shapes.iter().map(|s| s.name.as_str()).collect();
        mesh["weights"] = json!(skin.default_shape_weights);
        mesh["extras"] = json!({"targetNames": names});
    }
    mesh["primitives"] = json!([primitive]);
    Ok(mesh)
}

fn positions(
    what: &str,
    points: &[Point3],
    to_local: &Frame,
    bin: &mut BinWriter,
) -> Result<usize, GltfError> {
    let local: Vec<f32> =
        points.iter().flat_map(|p| <[f32; 3]>::from(to_local.point((*p).into()))).collect();
    check_finite(&format!("POSITION of {what}"), local.iter().copied())?;
    Ok(bin.floats(&local, 3, Some(ARRAY_BUFFER), true))
}

/// Flat indices, with the winding reversed when the node frame mirrors (the inverse of
/// the reader's rule, so the file shows the scene's counter-clockwise front faces).
fn triangle_indices(
    what: &str,
    triangles: &[[u32; 3]],
    n_vertices: usize,
    mirrors: bool,
) -> Result<Vec<u32>, GltfError> {
    let mut triangles = triangles.to_vec();
    if mirrors {
        flip_winding(&mut triangles);
    }
    let flat: Vec<u32> = triangles.iter().flatten().copied().collect();
    match flat.iter().position(|&i| i as usize >= n_vertices) {
        None => Ok(flat),
        Some(i) => Err(unwritable(
            what,
            format!("triangle {} uses vertex {}, past {n_vertices} vertices", i / 3, flat[i]),
        )),
    }
}

/// Unit normals in the local frame, flattened (see the module guarantees).
fn unit_normals(
    given: Option<&[Vector3]>,
    points: &[Point3],
    triangles: &[[u32; 3]],
    to_local: &Frame,
) -> Vec<f32> {
    let computed = area_weighted_normals(points, triangles);
    let up = Vector3::z();
    (0..points.len())
        .flat_map(|i| {
            // `Frame::normal` normalises; only the fallbacks need a usable direction.
            let world = given
                .and_then(|g| g.get(i))
                .filter(|n| n.iter().all(|c| c.is_finite()) && n.norm() > 0.0)
                .copied()
                .or_else(|| computed[i].try_normalize(0.0))
                .unwrap_or(up);
            let local = to_local.normal(world.into());
            let local = if local.norm() > 0.5 { local } else { up };
            [local.x, local.y, local.z]
        })
        .collect()
}

/// Per-vertex sums of face normals weighted by face area (not normalised).
pub(crate) fn area_weighted_normals(points: &[Point3], triangles: &[[u32; 3]]) -> Vec<Vector3> {
    let mut normals = vec![Vector3::zeros(); points.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| points.get(i as usize).copied().unwrap_or_else(Point3::origin));
        // |(b − a) × (c − a)| is twice the area, so the sum is area-weighted.
        let face = (b - a).cross(&(c - a));
        for &i in t {
            if let Some(n) = normals.get_mut(i as usize) {
                *n += face;
            }
        }
    }
    normals
}

fn passthrough(
    a: &VertexAttribute,
    n: usize,
    to_local: &Frame,
    bin: &mut BinWriter,
) -> Result<usize, GltfError> {
    let what = format!("passthrough attribute {:?}", a.name);
    let allowed: &[usize] = if a.name == "TANGENT" {
        &[4]
    } else if has_set_suffix(&a.name, "TEXCOORD_") {
        &[2]
    } else if has_set_suffix(&a.name, "COLOR_") {
        &[3, 4]
    } else {
        return Err(unwritable(what, "is not a glTF TEXCOORD_n, COLOR_n or TANGENT attribute"));
    };
    if !allowed.contains(&a.components) {
        return Err(unwritable(what, format!("has {} components", a.components)));
    }
    check_len(&what, a.values.len(), n * a.components)?;
    check_finite(&what, a.values.iter().copied())?;
    let values =
        if a.name == "TANGENT" { tangents_to_local(&a.values, to_local) } else { a.values.clone() };
    Ok(bin.floats(&values, a.components, Some(ARRAY_BUFFER), false))
}

fn has_set_suffix(name: &str, prefix: &str) -> bool {
    name.strip_prefix(prefix)
        .is_some_and(|set| !set.is_empty() && set.bytes().all(|b| b.is_ascii_digit()))
}

/// Tangent xyz into the local frame (unit length), with `w` exactly ±1 and flipped when
/// the frame mirrors.
fn tangents_to_local(values: &[f32], to_local: &Frame) -> Vec<f32> {
    let flip = if to_local.mirrors() { -1.0 } else { 1.0 };
    values
        .chunks_exact(4)
        .flat_map(|t| {
            let v = to_local.vector([t[0], t[1], t[2]]);
            let v = v.try_normalize(0.0).unwrap_or_else(Vector3::x);
            let w = if t[3] < 0.0 { -flip } else { flip };
            [v.x, v.y, v.z, w]
        })
        .collect()
}

fn custom(a: &VertexAttribute, n: usize, bin: &mut BinWriter) -> Result<usize, GltfError> {
    let what = format!("custom attribute {:?}", a.name);
    if !a.name.starts_with('_') {
        return Err(unwritable(what, "custom attribute names must start with '_'"));
    }
    if !(1..=4).contains(&a.components) {
        return Err(unwritable(what, format!("has {} components (1 to 4 allowed)", a.components)));
    }
    check_len(&what, a.values.len(), n * a.components)?;
    check_finite(&what, a.values.iter().copied())?;
    Ok(bin.floats(&a.values, a.components, Some(ARRAY_BUFFER), false))
}

/// The JOINTS_n and WEIGHTS_n arrays of one influence set (VEC4 each).
pub(crate) type WeightSet = (Vec<u16>, Vec<f32>);

/// One `(joints, weights)` pair of VEC4 arrays per influence set (1 set for up to 4
/// influences, 2 for up to 8).
pub(crate) fn weight_sets(
    w: &SkinWeights,
    n: usize,
    n_joints: usize,
) -> Result<Vec<WeightSet>, GltfError> {
    let k = w.influences_per_vertex;
    if k > 8 {
        return Err(unwritable(
            "skin weights",
            format!("{k} influences per vertex; glTF output supports at most 8"),
        ));
    }
    if n_joints == 0 {
        return Err(unwritable("the skin", "has no joints"));
    }
    let width = if k > 4 { 8 } else { 4 };
    let mut joints = vec![0u16; n * width];
    let mut weights = vec![0f32; n * width];
    for v in 0..n {
        let slots: Vec<(u16, f32)> = if k == 0 { Vec::new() } else { w.vertex(v).collect() };
        let (j, x) = normalised_slots(&slots, width);
        joints[v * width..(v + 1) * width].copy_from_slice(&j);
        weights[v * width..(v + 1) * width].copy_from_slice(&x);
    }
    let split = |values: &[f32], set: usize| -> Vec<f32> {
        values.chunks_exact(width).flat_map(|c| c[set * 4..set * 4 + 4].iter().copied()).collect()
    };
    let split_joints = |values: &[u16], set: usize| -> Vec<u16> {
        values.chunks_exact(width).flat_map(|c| c[set * 4..set * 4 + 4].iter().copied()).collect()
    };
    Ok((0..width / 4).map(|set| (split_joints(&joints, set), split(&weights, set))).collect())
}

/// The slots of one vertex with duplicates merged, zero slots on joint 0, the weights
/// summing to 1 in `f32` as closely as rounding allows.
fn normalised_slots(slots: &[(u16, f32)], width: usize) -> (Vec<u16>, Vec<f32>) {
    let mut joints = vec![0u16; width];
    let mut weights = vec![0f64; width];
    for (s, &(joint, weight)) in slots.iter().enumerate().take(width) {
        if weight <= 0.0 {
            continue;
        }
        match (0..s).find(|&p| weights[p] > 0.0 && joints[p] == joint) {
            Some(first) => weights[first] += f64::from(weight),
            None => (joints[s], weights[s]) = (joint, f64::from(weight)),
        }
    }
    let sum: f64 = weights.iter().sum();
    if (sum - 1.0).abs() <= UNIT_TOLERANCE {
        // Already normalised to f32 precision: keep the stored values exactly.
        return (joints, weights.iter().map(|&w| w as f32).collect());
    }
    if sum <= 0.0 {
        weights[0] = 1.0;
        joints[0] = 0;
        return (joints, weights.iter().map(|&w| w as f32).collect());
    }
    let mut out: Vec<f32> = weights.iter().map(|&w| (w / sum) as f32).collect();
    let residual = 1.0 - out.iter().map(|&w| f64::from(w)).sum::<f64>();
    let largest = (0..width).max_by(|&a, &b| out[a].total_cmp(&out[b])).unwrap_or(0);
    out[largest] = (f64::from(out[largest]) + residual) as f32;
    (joints, out)
}

fn morph_targets(
    skin: &Skin,
    n: usize,
    to_local: &Frame,
    storage: Storage,
    bin: &mut BinWriter,
) -> Result<Vec<Value>, GltfError> {
    // Every shape's arrays in one batch (POSITION, then NORMAL when present), described
    // and checked here and streamed last by `write_morphs` (a film-resolution skin has
    // gigabytes of deltas: neither a per-shape copy nor the whole buffer is held).
    // Lengths are checked first and finiteness after, in shape order, so the first bad
    // shape is named as if they were written one by one.
    for shape in &skin.shapes {
        let what = format!("shape {:?}", shape.name);
        check_len(&what, shape.position_deltas.len(), n)?;
        if let Some(normal_deltas) = &shape.normal_deltas {
            check_len(&what, normal_deltas.len(), n)?;
        }
    }
    let arrays = morph_arrays(skin);
    let map = |k: usize, d: &Vector3| morph_value(to_local, arrays[k].1, d);
    let written = bin.deferred_vec3_batch(&arrays, map, Some(ARRAY_BUFFER), storage);
    let accessor = |k: usize, what: &str| -> Result<usize, GltfError> {
        let (accessor, finite) = written[k];
        if !finite {
            // Rare: look again for the index to name.
            check_finite(what, arrays[k].0.iter().flat_map(|d| map(k, d)))?;
        }
        Ok(accessor)
    };
    let mut k = 0;
    let mut targets = Vec::with_capacity(skin.shapes.len());
    for shape in &skin.shapes {
        let what = format!("shape {:?}", shape.name);
        let mut target = json!({ "POSITION": accessor(k, &what)? });
        k += 1;
        if shape.normal_deltas.is_some() {
            target["NORMAL"] = json!(accessor(k, &what)?);
            k += 1;
        }
        targets.push(target);
    }
    Ok(targets)
}

/// Streams the skin's morph data that [`morph_targets`] described, in its order and as
/// `plan` (the finished buffer's) lays it out: the bytes the buffer's deferred tail
/// holds. Answers the bytes written.
///
/// # Errors
/// The sink's.
pub(crate) fn write_morphs<W: std::io::Write + Send + ?Sized>(
    skin: &Skin,
    to_local: &Frame,
    plan: &TailPlan,
    out: &mut W,
) -> std::io::Result<usize> {
    let arrays = morph_arrays(skin);
    let values: Vec<&[Vector3]> = arrays.iter().map(|(values, _)| *values).collect();
    write_vec3s(out, &values, plan, |k, d| morph_value(to_local, arrays[k].1, d))
}

/// The skin's morph arrays in buffer order: per shape its POSITION deltas, then its
/// NORMAL deltas when present. The flag is true for POSITION arrays, which carry bounds
/// (glTF requires them) and map as vectors; NORMAL deltas map as normals.
fn morph_arrays(skin: &Skin) -> Vec<(&[Vector3], bool)> {
    let mut arrays: Vec<(&[Vector3], bool)> = Vec::new();
    for shape in &skin.shapes {
        arrays.push((&shape.position_deltas, true));
        if let Some(normal_deltas) = &shape.normal_deltas {
            arrays.push((normal_deltas, false));
        }
    }
    arrays
}

/// One morph delta in the node's frame.
fn morph_value(to_local: &Frame, is_position: bool, d: &Vector3) -> [f32; 3] {
    if is_position {
        to_local.vector((*d).into()).into()
    } else {
        to_local.normal_delta((*d).into()).into()
    }
}

/// The mesh JSON of an influence object; `to_local` maps into its node's frame.
pub(crate) fn influence_mesh(
    inf: &InfluenceObject,
    to_local: &Frame,
    bin: &mut BinWriter,
) -> Result<Value, GltfError> {
    let primitives = inf
        .primitives
        .iter()
        .enumerate()
        .map(|(primitive_idx, p)| {
            influence_primitive(
                &format!("{:?} primitive {primitive_idx}", inf.mesh_name),
                p,
                to_local,
                bin,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    if primitives.is_empty() {
        return Err(unwritable(
            format!("influence object {:?}", inf.mesh_name),
            "has no primitives",
        ));
    }
    Ok(json!({"name": inf.mesh_name, "primitives": primitives}))
}

fn influence_primitive(
    what: &str,
    p: &Primitive,
    to_local: &Frame,
    bin: &mut BinWriter,
) -> Result<Value, GltfError> {
    let n = p.positions.len();
    if n == 0 {
        return Err(unwritable(what, "has no vertices"));
    }
    let mut attributes = Map::new();
    attributes.insert("POSITION".into(), json!(positions(what, &p.positions, to_local, bin)?));
    if let Some(normals) = &p.normals {
        check_len(&format!("normals of {what}"), normals.len(), n)?;
        let triangles: Vec<[u32; 3]> = Vec::new();
        let flat = unit_normals(Some(normals), &p.positions, &triangles, to_local);
        attributes.insert("NORMAL".into(), json!(bin.floats(&flat, 3, Some(ARRAY_BUFFER), false)));
    }
    let (mode, indices) = scene_winding(p.mode, p.indices.clone(), n, to_local);
    let mut primitive = json!({"attributes": attributes, "mode": mode_enum(mode)});
    if let Some(indices) = &indices {
        if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n) {
            return Err(unwritable(what, format!("index {bad} is past its {n} vertices")));
        }
        if indices.is_empty() {
            return Err(unwritable(what, "has an empty index list"));
        }
        primitive["indices"] = json!(bin.indices(indices));
    }
    Ok(primitive)
}

fn mode_enum(mode: PrimitiveMode) -> u32 {
    match mode {
        PrimitiveMode::Points => 0,
        PrimitiveMode::Lines => 1,
        PrimitiveMode::LineLoop => 2,
        PrimitiveMode::LineStrip => 3,
        PrimitiveMode::Triangles => 4,
        PrimitiveMode::TriangleStrip => 5,
        PrimitiveMode::TriangleFan => 6,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_normalised_merged_and_never_empty() {
        let (j, w) = normalised_slots(&[(2, 0.5), (2, 0.25), (1, 0.25), (3, 0.0)], 4);
        assert_eq!(j, vec![2, 0, 1, 0]);
        assert_eq!(w.iter().sum::<f32>(), 1.0);
        assert!((w[0] - 0.75).abs() < 1e-7);
        let (j, w) = normalised_slots(&[(5, 0.0); 4], 4);
        assert_eq!((j, w), (vec![0; 4], vec![1.0, 0.0, 0.0, 0.0]));
    }

    #[test]
    fn third_weights_round_to_a_unit_sum() {
        let (_, w) = normalised_slots(&[(0, 1.0), (1, 1.0), (2, 1.0)], 4);
        let sum: f64 = w.iter().map(|&x| f64::from(x)).sum();
        assert!((sum - 1.0).abs() < 1e-7, "{sum}");
    }

    #[test]
    fn eight_influences_split_into_two_sets() {
        let w = SkinWeights {
            influences_per_vertex: 8,
            joints: (0..8).collect(),
            weights: vec![0.125; 8],
        };
        let sets = weight_sets(&w, 1, 8).expect("valid");
        assert_eq!(sets.len(), 2);
        assert_eq!(sets[1].0, vec![4, 5, 6, 7]);
    }

    #[test]
    fn area_weighting_favours_the_large_face() {
        let p = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 0.1),
        ];
        let n = area_weighted_normals(&p, &[[0, 1, 2], [0, 3, 1]]);
        assert!(n[0].normalize().z > 0.99);
    }
}
