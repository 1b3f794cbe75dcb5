//! Stage 6: shapes (§6.1, Eq. 5).
//!
//! For each shape, the source displacement Δx of every skin vertex is mapped by the
//! linear part A of the landmark TPS, Δx' = A Δx (Eq. 5, `shape_mapping: linear`), or by
//! a similarity, Δx' = s R Δx with R the turn of the target (by default that of the skin
//! the head bone carries, see [`crate::transfer::turn`]) and s the unit scale below (the
//! default, `similarity`), so a target in centimetres gets displacements a hundred times larger
//! than a source in metres and a turned target gets them turned. The default drops A's
//! axis stretch, which measures how the identity differs from the source's, not how far
//! its expressions move. The mapped field is carried to each target vertex by the
//! barycentric blend at its correspondence point, then smoothed on the target mesh (§6.1
//! step 6) with the umbrella operator Δ_i ← Δ_i + λ (mean of the neighbours' Δ − Δ_i).
//!
//! How much (stage `shape_smoothing`, beyond the paper). The filter trades blur for noise:
//! where the correspondence is right it only blurs the sharp lip and eyelid deltas, but
//! where it jitters from vertex to vertex (a scan's noise moves each vertex along the
//! surface too) or is uncertain by millimetres (a dozen landmarks), averaging neighbours
//! lowers the error, as a blurred prediction does under position uncertainty. So with
//! `shape_smoothing_adaptive` (the default) the amount, steps × λ, is measured on the
//! input: `8 (noise − 0.02)⁺ + 0.4 (spread − 1)⁺`, at most 2, where `noise` is the
//! target's [`surface_noise`] and `spread` the landmarks' median leave-one-out error in
//! source edge lengths (scaled to the target); it is applied in the fewest steps of at
//! most `shape_smoothing_lambda`. A clean 68-landmark target gets none (noise 0.011–0.033,
//! spread 0.2–0.3 on the ICT targets), 0.3 mm of scan noise about ½, 10 landmarks about 1.
//! Without it, `shape_smoothing_iterations` steps of `shape_smoothing_lambda`.
//!
//! The filter is defined at the source's resolution: one umbrella step diffuses over about
//! one edge length h, so on a target whose edges are longer than the source's (scaled to
//! target units) the same λ would blur a larger patch of face. The step applied is
//! therefore λ · min(1, (s h_source / h_target)²), s = ∛|det A| the TPS scale, which
//! keeps the smoothing radius the same in face terms whatever the target's density.
//! Normal deltas, when the source has them, are blended and turned by R only (with every
//! mapping).
//!
//! The scale s of the similarity (and of the local maps, which are rescaled by s over
//! ∛|det A|) is by default the ratio of the units the two landmark files declare, not the
//! landmarks' ∛|det A| (`shape_scale`): how far an expression moves the skin does not
//! grow with the size of the face (ICT's model, fitted to scans, adds the same expression
//! deltas to every identity), and ∛|det A| mixes the identity's size into the unit ratio.
//! A declared ratio more than 2× from ∛|det A| is not trusted (a mislabelled file would
//! scale every expression 100×): the landmark scale is used and the report warns.
//!
//! Last, the floor (stage `shape_floor`, `shape_delta_floor`): a delta shorter than that
//! fraction of its shape's largest one becomes exactly zero, and so does a normal delta
//! against its shape's largest normal delta. Blending and smoothing leak each shape a
//! few rings past where it moves, in amounts no one can see (at the default 10⁻⁴, under
//! a micrometre for a centimetre-deep shape), and the writer stores a shape's zeros for
//! free (a sparse morph target), so the floor shrinks the download (the 11k output 14.5 →
//! 9.3 MB) without changing what it shows (`shape_mm_mean` 0.01599 → 0.01601 mm on
//! dev_permuted). The ICT source's own shapes are alike: 54 % of their deltas are under
//! 10⁻⁴ of their shape's largest, 36 % exactly zero.

use rayon::prelude::*;

use crate::geometry::math::{Vector3, to_f64};
use crate::geometry::mesh::TriMesh;
use crate::geometry::noise::surface_noise;
use crate::geometry::smooth::polar_rotation;
use crate::geometry::smooth::smooth_vector_field;
use crate::rig::Shape;
use crate::transfer::correspondence::Correspondence;
use crate::transfer::layers::DenseWarp;
use crate::transfer::options::{ShapeMapping, ShapeScale};
use crate::transfer::report::{ShapeFloorReport, ShapeReport, ShapeSmoothingReport};
use crate::transfer::sparse::SparseWarp;
use crate::transfer::{Options, Report};

/// The two warps a shape delta may be mapped by: the landmark TPS (Eq. 5) and the dense
/// warp (its local Jacobian).
#[derive(Clone, Copy)]
pub struct Warps<'a> {
    pub sparse: &'a SparseWarp,
    pub dense: &'a DenseWarp,
    /// The turn of the deltas (see [`crate::transfer::turn`]).
    pub turn: &'a nalgebra::Matrix3<f64>,
    /// The one map of every delta ([`DeltaMap::of`]).
    pub delta: &'a DeltaMap,
    /// The landmarks' median leave-one-out error in source edges
    /// ([`crate::transfer::sparse::landmark_spread`]; 0 when not screened).
    pub landmark_spread: f64,
    /// The target's [`surface_noise`] as given, when `target_denoise` measured it (else
    /// it is measured here, on `target_mesh`). The smoothing follows the scan's noise, not
    /// the filtered copy's: the filter leaves part of the uncertainty of where each vertex
    /// belongs (shape error with the filtered copy's noise → the scan's: 0.0549 → 0.0537
    /// at 0.3 mm of noise, 0.0895 → 0.0826 at 1 mm, lower on all five noisy targets).
    pub target_noise: Option<f64>,
}

/// How a displacement of the source maps into the target as a whole: `s R` (the
/// similarity mappings) or A (`linear`, Eq. 5). Shapes use it (the local mappings rescale
/// their maps to its `scale`), and so do the animation's translation keys, so a joint
/// that slides with an expression slides as far, and the same way, as the expression's
/// deltas move the skin.
#[derive(Debug, Clone, Copy)]
pub struct DeltaMap {
    pub matrix: nalgebra::Matrix3<f64>,
    /// The uniform scale in `matrix` (∛|det A| for `linear`).
    pub scale: f64,
}

impl DeltaMap {
    /// The map for `options.shape_mapping`, with the scale recorded in the report's
    /// `scale.shapes` (and a warning when declared units were not trusted).
    pub fn of(
        warp: &SparseWarp,
        turn: &nalgebra::Matrix3<f64>,
        options: &Options,
        report: &mut Report,
    ) -> Self {
        let scale = delta_scale(warp, options, report);
        let matrix = match options.shape_mapping {
            ShapeMapping::Linear => warp.linear,
            _ => turn * scale,
        };
        Self { matrix, scale }
    }
}

/// Transfers every shape of the skin onto the target.
#[must_use]
pub fn transfer_shapes(
    shapes: &[Shape],
    corr: &Correspondence,
    Warps { sparse: warp, dense, turn, delta, landmark_spread, target_noise }: Warps<'_>,
    source_mesh: &TriMesh,
    target_mesh: &TriMesh,
    options: &Options,
    report: &mut Report,
) -> Vec<Shape> {
    let smoothing = smoothing_plan(
        options,
        warp.scale,
        (landmark_spread, target_noise),
        source_mesh,
        target_mesh,
    );
    report.shape_smoothing = smoothing.clone();
    let adjacency = (smoothing.steps > 0).then(|| target_mesh.vertex_adjacency());
    let (steps, lambda) = (smoothing.steps, smoothing.lambda as f32);
    let scale = delta.scale;
    let linear = delta.matrix.cast::<f32>();
    let rotation = turn.cast::<f32>();
    // A flat landmark map (scale 0) leaves the local maps as they are rather than NaN.
    let rescale = if warp.scale > 0.0 { scale / warp.scale } else { 1.0 };
    let local = local_maps(options.shape_mapping, warp, dense, source_mesh, rescale);
    let blends: Blends = (0..corr.hits.len()).into_par_iter().map(|v| corr.corners(v)).collect();
    // One task per shape: 53 shapes of an 11k skin are each too small to split well, and
    // the loops inside still split a film-resolution shape.
    let (shapes, reports): (Vec<Shape>, Vec<_>) = shapes
        .par_iter()
        .map(|shape| {
            let mut deltas = match &local {
                Some(maps) => {
                    let mapped: Vec<Vector3> =
                        shape.position_deltas.par_iter().zip(maps).map(|(d, m)| m * d).collect();
                    carry(&mapped, &blends, &nalgebra::Matrix3::identity())
                }
                None => carry(&shape.position_deltas, &blends, &linear),
            };
            fade_beyond_source(&mut deltas, &corr.beyond_fade);
            if let Some(adj) = &adjacency {
                smooth_vector_field(adj, &mut deltas, steps, lambda);
            }
            let mut normal_deltas =
                shape.normal_deltas.as_ref().filter(|_| options.shape_normals).map(|nd| {
                    let mut carried = carry(nd, &blends, &rotation);
                    fade_beyond_source(&mut carried, &corr.beyond_fade);
                    carried
                });
            let floor = options.shape_delta_floor;
            let target_max_displacement = max_norm(&deltas);
            let positions = apply_floor(&mut deltas, floor * target_max_displacement);
            let normals = normal_deltas.as_mut().map_or(Floored::default(), |nd| {
                let largest = max_norm(nd);
                apply_floor(nd, floor * largest)
            });
            let shape_report = ShapeReport {
                name: shape.name.clone(),
                source_max_displacement: max_norm(&shape.position_deltas),
                target_max_displacement,
                moved_vertices: deltas.len() - positions.zeros,
                floored_deltas: positions.floored + normals.floored,
            };
            let zeros = positions.zeros + normals.zeros;
            let all = deltas.len() + normal_deltas.as_ref().map_or(0, Vec::len);
            (
                Shape { name: shape.name.clone(), position_deltas: deltas, normal_deltas },
                (shape_report, (all, zeros)),
            )
        })
        .unzip();
    let (reports, counts): (Vec<ShapeReport>, Vec<(usize, usize)>) = reports.into_iter().unzip();
    report.shape_floor = ShapeFloorReport {
        floor: options.shape_delta_floor,
        floored_deltas: reports.iter().map(|r| r.floored_deltas).sum(),
        deltas: counts.iter().map(|c| c.0).sum(),
        zero_deltas: counts.iter().map(|c| c.1).sum(),
    };
    report.shapes.extend(reports);
    shapes
}

/// What [`apply_floor`] did to one delta array.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct Floored {
    /// Deltas that were not zero and are now.
    floored: usize,
    /// Deltas that are zero after the floor.
    zeros: usize,
}

/// Sets the deltas shorter than `floor` (and no others) to exactly zero. A floor of 0
/// changes nothing.
fn apply_floor(deltas: &mut [Vector3], floor: f64) -> Floored {
    // Squared lengths in f32: no square root or widening per delta (the floor is far
    // above f32's underflow, so the comparison is the same).
    let floor_squared = (floor * floor) as f32;
    let mut counts = Floored::default();
    for d in deltas.iter_mut() {
        if *d == Vector3::zeros() {
            counts.zeros += 1;
        } else if d.norm_squared() < floor_squared {
            *d = Vector3::zeros();
            counts.floored += 1;
            counts.zeros += 1;
        }
    }
    counts
}

/// The uniform scale of mapped deltas (module docs), recorded in the report's `scale`.
fn delta_scale(warp: &SparseWarp, options: &Options, report: &mut Report) -> f64 {
    let (scale, from) = match options.shape_mapping {
        ShapeMapping::Linear => (warp.scale, "linear"),
        _ => warp.tissue_scale(options.shape_scale),
    };
    // Units asked for and declared, landmarks used: the declaration was not trusted.
    if from == "landmarks"
        && options.shape_scale == ShapeScale::Units
        && let Some(declared) = warp.declared_scale
    {
        report.warnings.push(format!(
            "the landmark files' units say {declared} target units per source unit but the \
             landmarks say {:.4}: shapes were scaled by the landmarks (are the units right?)",
            warp.scale
        ));
    }
    report.scale.shapes = scale;
    report.scale.shapes_from = from.to_owned();
    scale
}

/// Per source vertex, the map a shape delta there goes through (times `rescale`), or
/// `None` for one global map.
fn local_maps(
    mapping: ShapeMapping,
    warp: &SparseWarp,
    dense: &DenseWarp,
    source_mesh: &TriMesh,
    rescale: f64,
) -> Option<Vec<nalgebra::Matrix3<f32>>> {
    // A = R_A S_A (polar): the local rotation replaces A's own turn R_A, not the target's
    // turn R from the rigid fit.
    let own_turn = polar_rotation(&warp.linear).unwrap_or_else(nalgebra::Matrix3::identity);
    let stretch = own_turn.transpose() * warp.linear;
    match mapping {
        ShapeMapping::Linear | ShapeMapping::Similarity => None,
        ShapeMapping::Jacobian | ShapeMapping::LocalRotation => Some(
            source_mesh
                .positions()
                .par_iter()
                .map(|p| {
                    let j = dense.tps.jacobian(to_f64(p));
                    let m = if mapping == ShapeMapping::Jacobian {
                        j
                    } else {
                        polar_rotation(&j).map_or(warp.linear, |r| r * stretch)
                    };
                    (m * rescale).cast::<f32>()
                })
                .collect(),
        ),
    }
}

/// Scales the deltas of the target vertices beyond the source's surface by their share
/// (stage `beyond_source`, see [`crate::transfer::correspondence`]).
fn fade_beyond_source(deltas: &mut [Vector3], fade: &[(u32, f32)]) {
    for &(v, share) in fade {
        deltas[v as usize] *= share;
    }
}

/// Each target vertex's source corners and barycentric weights, gathered once for all
/// shapes (the correspondence's hits hold them behind a triangle index).
type Blends = Vec<([u32; 3], [f32; 3])>;

/// Target vertices blended per rayon task: an 11k face is one task (its shapes already run
/// in parallel), a film-resolution one splits.
const CARRY_MIN_LEN: usize = 1 << 15;

/// Blends a per-source-vertex field at each target vertex's correspondence and maps it.
fn carry(field: &[Vector3], blends: &Blends, map: &nalgebra::Matrix3<f32>) -> Vec<Vector3> {
    blends
        .par_iter()
        .with_min_len(CARRY_MIN_LEN)
        .map(|(tri, bary)| {
            let blended = field[tri[0] as usize] * bary[0]
                + field[tri[1] as usize] * bary[1]
                + field[tri[2] as usize] * bary[2];
            map * blended
        })
        .collect()
}

/// Target noise at or below which the adaptive filter does nothing. Clean meshes measure
/// 0.011–0.033 (module docs of [`crate::geometry::noise`]): the few above the floor get at
/// most 0.1 from it, against ½ for 0.3 mm of scan noise.
const NOISE_FLOOR: f64 = 0.02;
/// Smoothing amount (steps × λ) per unit of noise above the floor.
const AMOUNT_PER_NOISE: f64 = 8.0;
/// Landmark leave-one-out error, in source edge lengths, below which the landmarks pin
/// the correspondence down well enough for no smoothing.
const SPREAD_FLOOR: f64 = 1.0;
/// Smoothing amount per source edge length of landmark error above the floor.
const AMOUNT_PER_SPREAD: f64 = 0.4;
/// The most the adaptive filter smooths (four steps of ½).
const MAX_AMOUNT: f64 = 2.0;
/// Amounts below this change no delta visibly and are not applied.
const MIN_AMOUNT: f64 = 0.05;

/// How many umbrella steps of which λ the shapes get (module docs): the fixed filter, or
/// with `shape_smoothing_adaptive` the amount the target's noise and the landmarks'
/// spread call for, in steps of at most `shape_smoothing_lambda`; either way scaled to
/// the target's resolution.
fn smoothing_plan(
    options: &Options,
    scale: f64,
    (landmark_spread, target_noise): (f64, Option<f64>),
    source_mesh: &TriMesh,
    target_mesh: &TriMesh,
) -> ShapeSmoothingReport {
    let adaptive = options.shape_smoothing_adaptive;
    let max_step = f64::from(options.shape_smoothing_lambda);
    let mut plan = ShapeSmoothingReport { adaptive, ..ShapeSmoothingReport::default() };
    if options.shape_smoothing_iterations == 0 {
        return plan;
    }
    // The source's edge length in target units, h = s h_source.
    let h_source = f64::from(source_mesh.mean_edge_length()) * scale;
    let step = if adaptive {
        plan.target_noise = target_noise.unwrap_or_else(|| f64::from(surface_noise(target_mesh)));
        plan.landmark_spread = landmark_spread;
        let amount = adaptive_amount(plan.target_noise, plan.landmark_spread);
        plan.steps = (amount / max_step).ceil() as usize;
        if plan.steps > 0 { amount / plan.steps as f64 } else { 0.0 }
    } else {
        plan.steps = options.shape_smoothing_iterations;
        max_step
    };
    if plan.steps > 0 {
        plan.amount = plan.steps as f64 * step;
        plan.lambda = step * resolution_factor(h_source, target_mesh);
    }
    plan
}

/// The adaptive filter's amount, `8 (noise − 0.02)⁺ + 0.4 (spread − 1)⁺` within [0, 2]
/// (0 below 0.05). The noise term is fitted to Gaussian vertex noise of σ = 0.1–0.5 mm on
/// the 11k ICT face, and σ = 0.3 mm on its decimation and in centimetres, where it is
/// within 1 % of the best fixed amount for each (amounts 0, ¼, ½, 1, 2 tried). The spread
/// term: with 68 landmarks their leave-one-out error is 0.2–0.3 source edges, with 12 on
/// a caricature 1.7 (best fixed amount about ½), with 10 on another 3.6 (best 1–2).
fn adaptive_amount(noise: f64, spread: f64) -> f64 {
    let from_spread = AMOUNT_PER_SPREAD * (spread - SPREAD_FLOOR).max(0.0);
    let amount = AMOUNT_PER_NOISE.mul_add((noise - NOISE_FLOOR).max(0.0), from_spread);
    if amount < MIN_AMOUNT { 0.0 } else { amount.min(MAX_AMOUNT) }
}

/// min(1, (s h_source / h_target)²) for `h_source` = s h_source: the same smoothing radius
/// on denser or coarser targets.
fn resolution_factor(h_source: f64, target_mesh: &TriMesh) -> f64 {
    let h_target = f64::from(target_mesh.mean_edge_length());
    if h_target <= 0.0 || !h_source.is_finite() {
        return 1.0;
    }
    (h_source / h_target).powi(2).min(1.0)
}

fn max_norm(v: &[Vector3]) -> f64 {
    f64::from(v.iter().map(Vector3::norm_squared).fold(0.0, f32::max)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::{icosphere, jittered};

    fn noisy_sphere(amplitude_in_edges: f32) -> TriMesh {
        let sphere = icosphere(4);
        jittered(&sphere, amplitude_in_edges * sphere.mean_edge_length(), 3)
    }

    #[test]
    fn a_clean_well_landmarked_target_is_not_smoothed_and_uncertainty_is() {
        assert_eq!(adaptive_amount(0.012, 0.2), 0.0);
        // Just above the floors: too little to apply.
        assert_eq!(adaptive_amount(0.024, 1.02), 0.0);
        assert!((adaptive_amount(0.085, 0.25) - 0.52).abs() < 1e-9);
        assert!((adaptive_amount(0.02, 3.5) - 1.0).abs() < 1e-9);
        assert!(adaptive_amount(0.1, 3.0) > adaptive_amount(0.1, 2.0));
        assert_eq!(adaptive_amount(1.0, 50.0), MAX_AMOUNT);
    }

    #[test]
    fn the_plan_follows_the_measured_noise_in_steps_no_larger_than_lambda() {
        let clean = icosphere(4);
        let noisy = noisy_sphere(0.3);
        let options = Options::default();
        let plan = |target: &TriMesh, options: &Options| {
            smoothing_plan(options, 1.0, (0.0, None), &clean, target)
        };
        let none = plan(&clean, &options);
        assert_eq!((none.steps, none.amount), (0, 0.0), "{none:?}");
        let some = plan(&noisy, &options);
        assert!(some.target_noise > 0.1, "{some:?}");
        assert!(some.steps >= 2 && some.lambda <= 0.5 + 1e-9, "{some:?}");
        assert!((some.amount - adaptive_amount(some.target_noise, 0.0)).abs() < 1e-9);
        // 0 iterations switch the filter off in both modes.
        let off = Options { shape_smoothing_iterations: 0, ..options.clone() };
        assert_eq!(plan(&noisy, &off).steps, 0);
        // The fixed filter ignores the noise.
        let fixed = Options { shape_smoothing_adaptive: false, ..options };
        let fixed = plan(&clean, &fixed);
        assert_eq!((fixed.steps, fixed.lambda, fixed.target_noise), (1, 0.5, 0.0));
    }
}
