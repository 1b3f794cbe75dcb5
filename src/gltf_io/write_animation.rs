//! Animations of the GLB being written.
//!
//! Guarantees: each channel gets a sampler whose input (times, with `min`/`max` as the
//! spec requires) is shared with identical inputs of the same clip; times are finite and
//! strictly increasing; the output holds `keys × width` values (× 3 for CUBICSPLINE);
//! rotation values (the middle element for CUBICSPLINE) are unit quaternions; `weights`
//! channels target only the skin node. Clips without channels are skipped, since glTF
//! requires at least one channel per animation.

use std::collections::HashMap;

use serde_json::{Value, json};

use super::GltfError;
use super::frame::UNIT_TOLERANCE;
use super::write_bin::BinWriter;
use crate::rig::{Channel, Clip, Interpolation, Property, Rig};

fn unwritable(what: &str, problem: impl Into<String>) -> GltfError {
    GltfError::Unwritable { what: what.to_owned(), problem: problem.into() }
}

/// The `animations` array.
///
/// # Errors
/// [`GltfError::Unwritable`] naming the clip and channel that breaks a guarantee.
pub(crate) fn animations(rig: &Rig, bin: &mut BinWriter) -> Result<Vec<Value>, GltfError> {
    rig.clips
        .iter()
        .filter(|c| !c.channels.is_empty())
        .map(|clip| animation(rig, clip, bin))
        .collect()
}

fn animation(rig: &Rig, clip: &Clip, bin: &mut BinWriter) -> Result<Value, GltfError> {
    let mut inputs: HashMap<Vec<u32>, usize> = HashMap::new();
    let mut samplers = Vec::with_capacity(clip.channels.len());
    let mut channels = Vec::with_capacity(clip.channels.len());
    for (channel_idx, channel) in clip.channels.iter().enumerate() {
        let what = format!("channel {channel_idx} of clip {:?}", clip.name);
        let width = value_width(rig, channel, &what)?;
        let values = checked_values(channel, width, &what)?;
        check_times(&channel.times, &what)?;
        let key: Vec<u32> = channel.times.iter().map(|t| t.to_bits()).collect();
        let input = *inputs.entry(key).or_insert_with(|| bin.floats(&channel.times, 1, None, true));
        let components = if channel.property == Property::Weights { 1 } else { width };
        let output = bin.floats(&values, components, None, false);
        samplers.push(json!({"input": input, "output": output, "interpolation": interpolation_name(channel.interpolation)}));
        channels.push(json!({
            "sampler": samplers.len() - 1,
            "target": {"node": channel.node.0, "path": path_name(channel.property)},
        }));
    }
    Ok(json!({"name": clip.name, "channels": channels, "samplers": samplers}))
}

fn value_width(rig: &Rig, channel: &Channel, what: &str) -> Result<usize, GltfError> {
    match channel.property {
        Property::Translation | Property::Scale => Ok(3),
        Property::Rotation => Ok(4),
        Property::Weights if channel.node != rig.skin.node => {
            Err(unwritable(what, "animates morph weights of a node other than the skin"))
        }
        Property::Weights if rig.skin.shapes.is_empty() => {
            Err(unwritable(what, "animates morph weights, but the skin has no shapes"))
        }
        Property::Weights => Ok(rig.skin.shapes.len()),
    }
}

/// The channel's values, count-checked, finite, with rotations normalised.
fn checked_values(channel: &Channel, width: usize, what: &str) -> Result<Vec<f32>, GltfError> {
    let per_key = width * if channel.interpolation == Interpolation::CubicSpline { 3 } else { 1 };
    let expected = channel.times.len() * per_key;
    if channel.values.len() != expected {
        return Err(unwritable(
            what,
            format!(
                "has {} values, expected {expected} ({} keys × {per_key})",
                channel.values.len(),
                channel.times.len()
            ),
        ));
    }
    if let Some(i) = channel.values.iter().position(|v| !v.is_finite()) {
        return Err(unwritable(what, format!("value {i} is not finite")));
    }
    let mut values = channel.values.clone();
    if channel.property == Property::Rotation {
        // For CUBICSPLINE each key is (in-tangent, value, out-tangent); only the value is a rotation.
        let (stride, offset) =
            if channel.interpolation == Interpolation::CubicSpline { (12, 4) } else { (4, 0) };
        for key in values.chunks_exact_mut(stride) {
            let q = &mut key[offset..offset + 4];
            let norm = q.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt();
            if norm == 0.0 {
                return Err(unwritable(what, "has a zero rotation quaternion"));
            }
            if (norm - 1.0).abs() <= UNIT_TOLERANCE {
                continue;
            }
            q.iter_mut().for_each(|c| *c = (f64::from(*c) / norm) as f32);
        }
    }
    Ok(values)
}

fn check_times(times: &[f32], what: &str) -> Result<(), GltfError> {
    if times.is_empty() {
        return Err(unwritable(what, "has no keys"));
    }
    if let Some(i) = times.iter().position(|t| !t.is_finite()) {
        return Err(unwritable(what, format!("key time {i} is not finite")));
    }
    if let Some(i) = (1..times.len()).find(|&i| times[i] <= times[i - 1]) {
        return Err(unwritable(what, format!("key time {i} does not come after key {}", i - 1)));
    }
    Ok(())
}

fn interpolation_name(interpolation: Interpolation) -> &'static str {
    match interpolation {
        Interpolation::Linear => "LINEAR",
        Interpolation::Step => "STEP",
        Interpolation::CubicSpline => "CUBICSPLINE",
    }
}

fn path_name(property: Property) -> &'static str {
    match property {
        Property::Translation => "translation",
        Property::Rotation => "rotation",
        Property::Scale => "scale",
        Property::Weights => "weights",
    }
}
