//! Stage 8: animation clips (§6.2).
//!
//! Clips keep their names and timing. Rotation keys q(t) of a node become
//! q'(t) = q'₀ q₀⁻¹ q(t), where q₀ and q'₀ are its source and target rest rotations (the
//! identity change for every non-root node, see [`crate::transfer::skeleton`]), so
//! rotation curves carry over. Morph-weight curves are copied. Translation keys t(t), in
//! the parent's frame, are adapted with the map M the shapes' deltas go through
//! ([`DeltaMap`]: s R by default, the landmark TPS's linear part A with
//! `shape_mapping: linear` as in the paper):
//! t'(t) = t'₀ + L (t(t) − t₀), with L = (W'_parent)⁻¹ M W_parent the map M written in
//! the parent's old and new frames. A lip joint that slides 3 mm with a smile then
//! slides as far, and the same way, as the smile's shape moves the skin around it: scaled
//! by the declared units (0.3 cm on a target in centimetres), turned with the head, and
//! not stretched along the axes in which the identity differs (A would lengthen it by
//! the face's own growth). Since the frames turn by the same R, L = s I in the default
//! mapping. Scale keys keep their ratio to the rest scale. Cubic-spline tangents follow
//! the same linear maps without the offsets.

use crate::geometry::math::{Matrix3d, Quaternion, Vector3d};
use crate::rig::{Channel, Clip, Interpolation, Property, Rig};
use crate::transfer::Report;
use crate::transfer::shapes::DeltaMap;
use crate::transfer::skeleton::Frames;

/// Adapts every clip of the source to the moved frames.
#[must_use]
pub fn adapt_clips(
    source: &Rig,
    frames: &Frames,
    delta: &DeltaMap,
    report: &mut Report,
) -> Vec<Clip> {
    let mut dropped = 0;
    let clips = source
        .clips
        .iter()
        .map(|clip| {
            let channels = clip
                .channels
                .iter()
                .filter(|ch| {
                    // The skin node is re-rooted with the identity; moving it would break
                    // the bind pose, and glTF ignores a skinned mesh node's transform anyway.
                    let keep = ch.node != source.skin.node || ch.property == Property::Weights;
                    if !keep {
                        dropped += 1;
                    }
                    keep
                })
                .map(|ch| adapt_channel(ch, source, frames, &delta.matrix))
                .collect();
            Clip { name: clip.name.clone(), channels }
        })
        .collect();
    if dropped > 0 {
        report.warnings.push(format!(
            "{dropped} animation channels moved the skinned mesh node and were dropped"
        ));
    }
    clips
}

fn adapt_channel(ch: &Channel, source: &Rig, frames: &Frames, delta: &Matrix3d) -> Channel {
    let n = ch.node.0;
    let old = &source.nodes[n].local;
    let new = &frames.nodes[n].local;
    let mut values = ch.values.clone();
    let cubic = ch.interpolation == Interpolation::CubicSpline;
    match ch.property {
        Property::Translation => {
            let map = parent_frame_map(source, frames, n, delta);
            for (i, v) in values.chunks_exact_mut(3).enumerate() {
                let x = Vector3d::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
                // In a cubic spline every key is (in-tangent, value, out-tangent).
                let is_tangent = cubic && i % 3 != 1;
                let y = if is_tangent {
                    map * x
                } else {
                    new.translation + map * (x - old.translation)
                };
                write3(v, &y);
            }
        }
        Property::Rotation => {
            let turn = new.rotation * old.rotation.inverse();
            for (i, v) in values.chunks_exact_mut(4).enumerate() {
                let q = nalgebra::Quaternion::new(
                    f64::from(v[3]),
                    f64::from(v[0]),
                    f64::from(v[1]),
                    f64::from(v[2]),
                );
                let is_tangent = cubic && i % 3 != 1;
                let r = turn.quaternion() * q;
                let r = if is_tangent { r } else { Quaternion::from_quaternion(r).into_inner() };
                v.copy_from_slice(&[r.i as f32, r.j as f32, r.k as f32, r.w as f32]);
            }
        }
        Property::Scale => {
            let ratio = Vector3d::from_fn(|c, _| {
                if old.scale[c] != 0.0 { new.scale[c] / old.scale[c] } else { 1.0 }
            });
            for v in values.chunks_exact_mut(3) {
                let x = Vector3d::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
                write3(v, &x.component_mul(&ratio));
            }
        }
        Property::Weights => {}
    }
    Channel {
        node: ch.node,
        property: ch.property,
        interpolation: ch.interpolation,
        times: ch.times.clone(),
        values,
    }
}

/// `linear` (the delta map M) written in node `n`'s parent frame: (W'_parent)⁻¹ M W_parent
/// (3×3 parts).
fn parent_frame_map(source: &Rig, frames: &Frames, n: usize, linear: &Matrix3d) -> Matrix3d {
    match frames.nodes[n].parent {
        Some(p) => {
            let old: Matrix3d = frames.source_world[p.0].fixed_view::<3, 3>(0, 0).into_owned();
            let new: Matrix3d = frames.world[p.0].fixed_view::<3, 3>(0, 0).into_owned();
            new.try_inverse().map_or(*linear, |inv| inv * linear * old)
        }
        None => {
            // A root in the output that had a parent in the source (the skin node) keeps
            // its source parent's frame as the old one.
            match source.nodes[n].parent {
                Some(p) => *linear * frames.source_world[p.0].fixed_view::<3, 3>(0, 0),
                None => *linear,
            }
        }
    }
}

fn write3(v: &mut [f32], x: &Vector3d) {
    v[0] = x.x as f32;
    v[1] = x.y as f32;
    v[2] = x.z as f32;
}
