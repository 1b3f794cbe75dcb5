//! Stage 5: custom attributes and skin weights (§5.5, §5.6.1).
//!
//! Each target vertex takes the barycentric blend of the source values at its point on
//! the stuck source surface. Labels (a region id) are never blended: the nearest corner's
//! value is taken. Skin weights: every joint of the three corners is blended, then the
//! `max_influences` largest are kept and renormalised to sum to 1. A vertex whose blend is
//! all zero is bound fully to the first joint (glTF requires a weight sum of 1) and counted.

use rayon::prelude::*;

use crate::geometry::interp::{interpolate, nearest_corner};
use crate::rig::{AttributeKind, Rig, Skin, SkinWeights, VertexAttribute};
use crate::transfer::correspondence::Correspondence;
use crate::transfer::report::{AttributeReport, JointCount};
use crate::transfer::{Options, Report};

/// Transfers every custom attribute of the skin.
#[must_use]
pub fn transfer_attributes(
    skin: &Skin,
    corr: &Correspondence,
    options: &Options,
    report: &mut Report,
) -> Vec<VertexAttribute> {
    skin.attributes
        .iter()
        .map(|a| {
            let kind = effective_kind(a, options);
            report.attributes.push(AttributeReport {
                name: a.name.clone(),
                kind: match kind {
                    AttributeKind::Label => "label".into(),
                    AttributeKind::Continuous => "continuous".into(),
                },
                components: a.components,
            });
            transfer_attribute(a, kind, corr)
        })
        .collect()
}

fn effective_kind(a: &VertexAttribute, options: &Options) -> AttributeKind {
    if options.label_attributes.contains(&a.name) {
        AttributeKind::Label
    } else if options.continuous_attributes.contains(&a.name) {
        AttributeKind::Continuous
    } else {
        a.kind
    }
}

fn transfer_attribute(
    a: &VertexAttribute,
    kind: AttributeKind,
    corr: &Correspondence,
) -> VertexAttribute {
    let c = a.components;
    let mut values = vec![0.0f32; corr.hits.len() * c];
    values.par_chunks_mut(c).enumerate().for_each(|(v, out)| {
        let (tri, bary) = corr.corners(v);
        match kind {
            AttributeKind::Continuous => interpolate(&a.values, c, tri, bary, out),
            AttributeKind::Label => {
                let corner = tri[nearest_corner(bary)] as usize;
                out.copy_from_slice(&a.values[corner * c..(corner + 1) * c]);
            }
        }
    });
    VertexAttribute { name: a.name.clone(), kind, components: c, values }
}

/// Most joints one target vertex can gather from three source corners.
const MAX_GATHERED: usize = 24;

/// Transfers the skin weights, keeping `options.max_influences` per vertex.
#[must_use]
pub fn transfer_weights(
    source: &Rig,
    corr: &Correspondence,
    options: &Options,
    report: &mut Report,
) -> SkinWeights {
    let sw = &source.skin.weights;
    let k_out = if options.max_influences > 4 { 8 } else { 4 };
    let keep = options.max_influences;
    let n = corr.hits.len();
    let mut joints = vec![0u16; n * k_out];
    let mut weights = vec![0.0f32; n * k_out];
    let unweighted: usize = joints
        .par_chunks_mut(k_out)
        .zip(weights.par_chunks_mut(k_out))
        .enumerate()
        .map(|(v, (j_out, w_out))| {
            let (tri, bary) = corr.corners(v);
            let mut gathered = [(0u16, 0.0f32); MAX_GATHERED];
            let mut len = 0;
            for (corner, b) in tri.iter().zip(bary) {
                for (j, w) in sw.vertex(*corner as usize) {
                    if w == 0.0 {
                        continue;
                    }
                    match gathered[..len].iter_mut().find(|g| g.0 == j) {
                        Some(g) => g.1 += w * b,
                        None if len < MAX_GATHERED => {
                            gathered[len] = (j, w * b);
                            len += 1;
                        }
                        None => {}
                    }
                }
            }
            let g = &mut gathered[..len];
            // Largest first; ties by joint index so the result is deterministic.
            g.sort_unstable_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let kept = &g[..len.min(keep)];
            let sum: f32 = kept.iter().map(|x| x.1.max(0.0)).sum();
            if sum <= 0.0 {
                w_out[0] = 1.0;
                return 1;
            }
            for (slot, (j, w)) in kept.iter().enumerate() {
                j_out[slot] = *j;
                w_out[slot] = w.max(0.0) / sum;
            }
            0
        })
        .sum();
    let out = SkinWeights { influences_per_vertex: k_out, joints, weights };
    report_weights(source, &out, keep, unweighted, report);
    out
}

fn report_weights(
    source: &Rig,
    out: &SkinWeights,
    keep: usize,
    unweighted: usize,
    report: &mut Report,
) {
    report.weights.max_influences = keep;
    report.weights.n_unweighted = unweighted;
    count_weights(source, out, report);
    if unweighted > 0 {
        report.warnings.push(format!(
            "{unweighted} target vertices landed on unweighted source skin and were bound to the first joint"
        ));
    }
}

/// The report's influence histogram and per-joint dominant counts of `out` (again after
/// a later stage changed some weights: `target_parts`).
pub fn count_weights(source: &Rig, out: &SkinWeights, report: &mut Report) {
    let mut hist = vec![0usize; out.influences_per_vertex + 1];
    for v in 0..out.n_vertices() {
        hist[out.vertex(v).filter(|(_, w)| *w > 0.0).count()] += 1;
    }
    let dominant = |w: &SkinWeights, joint: u16| {
        (0..w.n_vertices()).filter(|&v| w.vertex(v).any(|(j, x)| j == joint && x > 0.5)).count()
    };
    report.weights.influence_count_histogram = hist;
    report.weights.dominant_vertices = source
        .skin
        .joints
        .iter()
        .enumerate()
        .map(|(slot, node)| JointCount {
            joint: source.nodes[node.0].name.clone(),
            source: dominant(&source.skin.weights, slot as u16),
            target: dominant(out, slot as u16),
        })
        .collect();
}
