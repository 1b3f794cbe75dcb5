//! Animations as clips of channels.
//!
//! Guarantees of [`read_clips`]:
//! - a channel targeting a node index past the node list is an error (the `gltf` crate
//!   does not check channel targets); a channel on a node outside the scene, or a
//!   `weights` channel on a node other than the skin node, is dropped with a warning;
//! - key times are finite and strictly increasing (the rig model and the glTF spec
//!   require it; equal times are reported as errors, not silently reordered);
//! - the output holds `keys × width` values (× 3 for CUBICSPLINE), with width 3
//!   (translation, scale), 4 (rotation) or the skin's shape count (weights);
//! - the keys of all channels together stay within [`Limits::max_animation_keys`],
//!   checked before the times are read.

use gltf::json;
use gltf::json::animation::{Interpolation as GltfInterpolation, Property as GltfProperty};
use gltf::json::validation::Checked;

use super::GltfError;
use super::accessor::{AccessorReader, Expect, expect};
use super::limits;
use super::scene::{Scene, node_name};
use crate::rig::{Channel, Clip, Interpolation, Property};

/// What the channels are read against.
pub(crate) struct ClipContext<'a> {
    pub scene: &'a Scene,
    /// glTF index of the skin node, the only node whose `weights` channels are kept.
    pub skin_node: usize,
    pub n_shapes: usize,
}

/// Reads every animation of the file.
///
/// # Errors
/// The channel, sampler and key errors in the module docs, or any accessor error.
pub(crate) fn read_clips(
    reader: &AccessorReader<'_>,
    ctx: &ClipContext<'_>,
    warnings: &mut Vec<String>,
) -> Result<Vec<Clip>, GltfError> {
    let mut n_keys = 0u64;
    reader
        .root()
        .animations
        .iter()
        .enumerate()
        .map(|(animation_idx, animation)| {
            let name =
                animation.name.clone().unwrap_or_else(|| format!("animation_{animation_idx}"));
            let mut channels = Vec::with_capacity(animation.channels.len());
            for (channel_idx, channel) in animation.channels.iter().enumerate() {
                if let Some(c) = read_channel(
                    reader,
                    ctx,
                    animation,
                    &name,
                    channel_idx,
                    channel,
                    &mut n_keys,
                    warnings,
                )? {
                    channels.push(c);
                }
            }
            Ok(Clip { name, channels })
        })
        .collect()
}

#[expect(
    clippy::too_many_arguments,
    reason = "one channel needs its whole context; a struct would only rename it"
)]
fn read_channel(
    reader: &AccessorReader<'_>,
    ctx: &ClipContext<'_>,
    animation: &json::Animation,
    animation_name: &str,
    channel_idx: usize,
    channel: &json::animation::Channel,
    n_keys: &mut u64,
    warnings: &mut Vec<String>,
) -> Result<Option<Channel>, GltfError> {
    let root = reader.root();
    let node_idx = channel.target.node.value();
    if node_idx >= root.nodes.len() {
        return Err(GltfError::ChannelNode {
            animation: animation_name.to_owned(),
            channel_idx,
            node_idx,
            n_nodes: root.nodes.len(),
        });
    }
    let drop =
        |why: &str| format!("animation {animation_name:?} channel {channel_idx} {why}; dropped");
    let Some(node) = ctx.scene.rig_id[node_idx] else {
        warnings.push(drop(&format!("targets node {node_idx}, which is not in the scene")));
        return Ok(None);
    };
    let (Checked::Valid(path), Some(sampler)) =
        (channel.target.path, animation.samplers.get(channel.sampler.value()))
    else {
        return Err(GltfError::Invalid {
            path: format!("animations.{animation_name}.channels[{channel_idx}]"),
            problem: "invalid target path or sampler".into(),
        });
    };
    let (property, width, output_rule) = match path {
        GltfProperty::Translation => (Property::Translation, 3, &expect::VEC3_OUTPUT),
        GltfProperty::Scale => (Property::Scale, 3, &expect::VEC3_OUTPUT),
        GltfProperty::Rotation => (Property::Rotation, 4, &expect::ROTATION_OUTPUT),
        GltfProperty::MorphTargetWeights if node_idx != ctx.skin_node => {
            warnings.push(drop(&format!(
                "animates the morph weights of {:?}, not the skin",
                node_name(root, node_idx)
            )));
            return Ok(None);
        }
        GltfProperty::MorphTargetWeights if ctx.n_shapes == 0 => {
            warnings.push(drop("animates morph weights, but the skin has no morph targets"));
            return Ok(None);
        }
        GltfProperty::MorphTargetWeights => {
            (Property::Weights, ctx.n_shapes, &expect::WEIGHTS_OUTPUT)
        }
    };
    let interpolation = match sampler.interpolation {
        Checked::Valid(GltfInterpolation::Linear) => Interpolation::Linear,
        Checked::Valid(GltfInterpolation::Step) => Interpolation::Step,
        Checked::Valid(GltfInterpolation::CubicSpline) => Interpolation::CubicSpline,
        Checked::Invalid => Interpolation::Linear,
    };
    let sampler_idx = channel.sampler.value();
    let sampler_ref = SamplerRef { animation: animation_name, sampler_idx };
    let times = read_times(reader, &sampler_ref, sampler.input.value(), n_keys)?;
    let per_key = width * if interpolation == Interpolation::CubicSpline { 3 } else { 1 };
    let values = read_output(
        reader,
        &sampler_ref,
        sampler.output.value(),
        output_rule,
        times.len(),
        per_key,
    )?;
    Ok(Some(Channel { node, property, interpolation, times, values }))
}

struct SamplerRef<'a> {
    animation: &'a str,
    sampler_idx: usize,
}

fn read_times(
    reader: &AccessorReader<'_>,
    sampler: &SamplerRef<'_>,
    accessor: usize,
    n_keys: &mut u64,
) -> Result<Vec<f32>, GltfError> {
    *n_keys = n_keys.saturating_add(reader.count(accessor)?);
    limits::check("animation key count", *n_keys, reader.limits().max_animation_keys)?;
    let label =
        format!("input of animation {:?} sampler {}", sampler.animation, sampler.sampler_idx);
    let times = reader.floats(accessor, &label, &expect::TIMES)?.values;
    if let Some(key_idx) = (1..times.len()).find(|&i| times[i] <= times[i - 1]) {
        return Err(GltfError::KeyTimes {
            animation: sampler.animation.to_owned(),
            sampler_idx: sampler.sampler_idx,
            key_idx,
            time: times[key_idx],
            previous: times[key_idx - 1],
        });
    }
    Ok(times)
}

fn read_output(
    reader: &AccessorReader<'_>,
    sampler: &SamplerRef<'_>,
    accessor: usize,
    rule: &Expect,
    n_keys: usize,
    per_key: usize,
) -> Result<Vec<f32>, GltfError> {
    let label =
        format!("output of animation {:?} sampler {}", sampler.animation, sampler.sampler_idx);
    let values = reader.floats(accessor, &label, rule)?.values;
    let expected = n_keys * per_key;
    if values.len() != expected {
        return Err(GltfError::SamplerOutput {
            animation: sampler.animation.to_owned(),
            sampler_idx: sampler.sampler_idx,
            count: values.len(),
            expected,
            n_keys,
            width: per_key,
        });
    }
    Ok(values)
}
