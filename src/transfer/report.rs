//! The transfer report: what was used, how well each stage did, and what looked odd.
//!
//! Distances are in scene units: source-side figures in the source's units, target-side
//! figures in the target's units (the report states both unit scales through
//! `scale.target_per_source`, the mean scale of the landmark TPS's linear part).

use serde::Serialize;

/// Mean, median, 95th percentile and maximum of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Summary {
    pub count: usize,
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl Summary {
    /// Summarises a sample (all zeros for an empty one). Non-finite values are ignored.
    #[must_use]
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let pct = |q: f64| {
            // Linear interpolation between order statistics, as numpy's default.
            let pos = q * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = pos.ceil() as usize;
            (v[hi] - v[lo]).mul_add(pos - lo as f64, v[lo])
        };
        Self {
            count: n,
            mean: v.iter().sum::<f64>() / n as f64,
            median: pct(0.5),
            p95: pct(0.95),
            max: v[n - 1],
        }
    }

    /// Summarises `f32` values.
    #[must_use]
    pub fn of_f32(values: &[f32]) -> Self {
        Self::of(&values.iter().map(|&x| f64::from(x)).collect::<Vec<_>>())
    }
}

/// A histogram with equal-width bins from 0 to `edges.last()`; the last bin also counts
/// everything beyond.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Histogram {
    pub edges: Vec<f64>,
    pub counts: Vec<usize>,
}

impl Histogram {
    /// `n_bins` equal bins over `[0, upper]`.
    #[must_use]
    pub fn of(values: &[f64], upper: f64, n_bins: usize) -> Self {
        let n_bins = n_bins.max(1);
        let upper = if upper > 0.0 && upper.is_finite() { upper } else { 1.0 };
        let width = upper / n_bins as f64;
        let edges = (0..=n_bins).map(|i| i as f64 * width).collect();
        let mut counts = vec![0; n_bins];
        for &x in values.iter().filter(|x| x.is_finite()) {
            let bin = ((x / width).floor().max(0.0) as usize).min(n_bins - 1);
            counts[bin] += 1;
        }
        Self { edges, counts }
    }
}

/// The landmark stage.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct LandmarkReport {
    pub used: Vec<String>,
    pub ignored_source_only: Vec<String>,
    pub ignored_target_only: Vec<String>,
    /// |TPS(p_i) − q_i| per used landmark, target units (0 for an interpolating TPS).
    pub tps_residual: Summary,
    /// Leave-one-out error of each used landmark: how far the interpolating TPS through
    /// all the other landmarks misses it, target units (stage `landmark_outliers`; all
    /// zeros below its minimum of landmarks). A consistent set has p95 within a few times
    /// the median.
    pub leave_one_out: Summary,
    /// Landmarks left out as contradicting the rest (option `drop_landmark_outliers`), in
    /// the order they were dropped.
    pub outliers: Vec<LandmarkOutlier>,
    /// Skin triangles the landmark warp alone turns inside out (against its affine part):
    /// 0 for a consistent landmark set; a swapped label or a misplaced click folds its
    /// region (warned above 0.1 % of the skin).
    pub warp_folds: usize,
    /// Each used target landmark's distance from the target surface, target units: about
    /// 0 for landmarks placed on the mesh (warned above 2 % of its diagonal; a median above
    /// 10 % refuses the transfer).
    pub off_target: Summary,
    /// The same for the source landmarks and the source skin, source units; measured only
    /// when some source landmark is given by position alone (count 0 otherwise: a vertex
    /// or a triangle lies on the skin).
    pub off_source: Summary,
}

/// A landmark the `landmark_outliers` stage left out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LandmarkOutlier {
    pub name: String,
    /// Why: `leave_one_out` (the others put it far from where it is) or `swapped` (the
    /// landmark warp folds the skin, and exchanging its position with `swapped_with`'s
    /// unfolds it).
    pub reason: OutlierReason,
    /// The other landmark of a swapped pair.
    pub swapped_with: Option<String>,
    /// Its leave-one-out error when it was dropped, target units (`None` for a swapped
    /// pair found among too few landmarks to screen).
    pub error: Option<f64>,
    /// The median leave-one-out error of the landmarks then in use (`None` likewise).
    pub median_error: Option<f64>,
}

/// Why the `landmark_outliers` stage left a landmark out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OutlierReason {
    LeaveOneOut,
    Swapped,
}

/// The STK stage (§5.3).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct StickReport {
    pub n_source_vertices: usize,
    /// Distance each warped source vertex moved to reach the target surface, target units.
    pub projection_distance: Summary,
    pub projection_histogram: Histogram,
    /// Source triangles whose orientation flips between the TPS warp and the stick.
    pub folds: usize,
    /// Source triangles that collapse to (near) zero area after sticking.
    pub collapsed: usize,
    /// Vertices left at their warped position because their match was not trusted
    /// (`stick_trusted_only`), by reason.
    pub kept_too_far: usize,
    pub kept_normal: usize,
    pub kept_border: usize,
}

/// The `relax` stage: the stuck skin evened out over the target.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct RelaxReport {
    /// Smooth-and-project rounds run (0: the stage was off).
    pub iterations: usize,
    /// Umbrella steps of the correction per round.
    pub smoothing_steps: usize,
    /// How far each stuck skin vertex moved along the target, target units.
    pub shift: Summary,
    /// Source triangles folded (orientation flipped against the warp) before and after.
    pub folds_before: usize,
    pub folds_after: usize,
    /// The flow's heavy-ball momentum β.
    pub momentum: f32,
    /// Skin vertices held at their landmark's target point (`relax_pin_landmarks`).
    pub pinned: usize,
    /// Skin border vertices held on the target's border in the last round
    /// (`relax_hold_borders`).
    pub border_held: usize,
    /// The landmarks' median leave-one-out error in source edges, which sets the rounds
    /// with `relax_adaptive_rounds`.
    pub landmark_spread: f64,
    /// The weight of the rest skin's ring shape in the flow (`relax_rest_shape`).
    pub rest_shape: f32,
    /// The neighbour weights of the flow's smoothing and ring offsets (`skin_laplacian`;
    /// `None` when the stage was off).
    pub laplacian: Option<crate::transfer::options::SkinLaplacian>,
    /// Rings around each pin over which the correction is smoothed less
    /// (`relax_pin_falloff`; 0 without pins), and the skin vertices within them.
    pub pin_falloff: usize,
    pub near_pins: usize,
    /// Mean relative residual of the stuck skin's one-rings against similar copies of
    /// the source's (0: every ring a turned and scaled copy), before and after.
    pub distortion_before: f64,
    pub distortion_after: f64,
}

/// One refit of the `refine` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct RefineIteration {
    /// TPS smoothing λ of this refit (normalised units).
    pub stiffness: f64,
    /// Pairs the refit used (landmarks, trusted samples, border and reverse pairs, less
    /// near-duplicates).
    pub n_pairs: usize,
    /// Skin samples matched to the target.
    pub n_samples: usize,
    /// Samples whose closest-point match was trusted, and why the rest were not.
    pub trusted: usize,
    pub rejected_too_far: usize,
    pub rejected_normal: usize,
    pub rejected_border: usize,
    /// Samples whose nearest point failed the normal test and that were matched to the
    /// nearest point facing their way instead (stage `compatible_matches`); they are
    /// counted among the verdicts above by their new match.
    pub compatible: usize,
    /// Source border vertices paired with the target's border.
    pub border_pairs: usize,
    /// Of those, the mouth opening's, fitted `mouth_border_looseness` times as loosely.
    pub mouth_border_pairs: usize,
    /// Target samples paired with the skin (symmetric match).
    pub reverse_pairs: usize,
    /// Distance of the warped samples to the target before this refit, target units.
    pub sample_distance: Summary,
}

/// The `refine` stage: iterated warp and projection before the final stick.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct RefineReport {
    pub iterations: Vec<RefineIteration>,
    /// Folds the paper's single stick of the landmark warp would have made; compare
    /// `stick.folds`, the folds after refinement.
    pub folds_straight: usize,
    /// What the target offered the border pairs: `open` (its open border), `creases` (a
    /// closed target: its sharp edges stand in for the border) or `none`.
    pub target_border: crate::transfer::refine::TargetBorder,
    /// Source border vertices of the mouth opening (0: no loop found near the lip
    /// landmarks); their pairs are loosened by `mouth_border_looseness`.
    pub mouth_border_vertices: usize,
    /// Whether stage `compatible_matches` ran on this target (option
    /// `compatible_matches`: `closed` runs it when the target has no open border).
    pub compatible_matches: bool,
}

/// The correspondence used for attributes, weights and shapes (§5.5).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct CorrespondenceReport {
    pub n_target_vertices: usize,
    /// How far the lookup surface (stage `correspondence_smoothing`) lies from the stuck
    /// skin, per skin vertex, target units (zeros with the stage off).
    pub lookup_offset: Summary,
    /// Distance of each target vertex to the stuck source surface, target units.
    pub distance: Summary,
    /// Facing test (`facing_correspondence`): target vertices whose closest stuck triangle
    /// faced away from them (the other lip, the other eyelid) and that were located on the
    /// nearest triangle facing their way instead.
    pub refaced: usize,
    /// Target vertices whose closest triangle faced away but that kept it, because no
    /// triangle facing their way lay within `facing_max_distance`.
    pub facing_kept: usize,
    /// Target vertices whose closest triangle faced away but that lie farther than
    /// `facing_max_offset` from the stuck skin (a closed shell's inner sheet), so the test
    /// left them at their closest point.
    pub facing_off_skin: usize,
    /// Stage `mend_tears` (`mend_tears`): matches torn from their neighbours'.
    pub tears: TearReport,
    /// Target vertices beyond the source's surface (`beyond_source_distance`).
    pub beyond_source: BeyondSourceReport,
}

/// Where the target covers more than the source (see [`crate::transfer::correspondence`]).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct BeyondSourceReport {
    /// Target vertices located on the source skin's border and farther from it than
    /// `threshold`.
    pub count: usize,
    /// `beyond_source_distance` × the stuck skin's diagonal, target units.
    pub threshold: f64,
    /// Their distances from the stuck skin, target units (all zeros for none).
    pub distance: Summary,
    /// Of them, those whose shape deltas were faded out (`beyond_source_fade`).
    pub faded: usize,
}

/// Stage `mend_tears` (see [`crate::transfer::tears`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Default)]
pub struct TearReport {
    /// Target vertices with fewer than half their neighbours' matches within
    /// `tear_hops` source edges of their own.
    pub candidates: usize,
    /// Of those, the ones whose neighbours agree among themselves (one neighbour's ball
    /// holds 80 % of their matches).
    pub torn: usize,
    /// Torn vertices located again among their neighbours' matches.
    pub mended: usize,
}

/// The dense warp of the layer structures (§5.4).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct LayerReport {
    pub n_centres: usize,
    pub regularisation: f64,
    /// |dense TPS(source vertex) − stuck vertex| over all skin vertices, target units.
    pub residual: Summary,
    /// Whether where the influence objects sit under the source skin came from an earlier
    /// transfer of the same rig ([`crate::transfer::SourceWork`]) instead of being
    /// searched again.
    pub placement_reused: bool,
    /// The joints that move with the one rigid layer they carry (`rigid_layer_joints`:
    /// the jaw with the lower teeth, an eye joint with its eyeball), by name.
    pub rigid_joints: Vec<String>,
    /// Stage `mirror_pivots`: the eye pivots evened out about the face's mirror plane.
    pub mirror: crate::transfer::mirror::MirrorReport,
}

/// The paper's Fig. 15 figure for one influence object: the distance of each of its
/// vertices to the skin surface, on the source and on the target.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct InfluenceReport {
    pub name: String,
    /// How the object was carried: `surface`, `rigid` or `warp` (see the layers stage).
    pub mapping: crate::transfer::layers::LayerMapping,
    pub n_vertices: usize,
    /// Per vertex, source units.
    pub source_distance_to_skin: Vec<f32>,
    /// Per vertex, target units.
    pub target_distance_to_skin: Vec<f32>,
    pub source_summary: Summary,
    pub target_summary: Summary,
    /// Target distances divided by the unit scale and compared with the source ones:
    /// mean |target/scale − source|, source units. 0 means the layer kept its depth.
    pub depth_change_mean: f64,
    /// The share of the object's vertices within `surface_layer_depth` of the source skin
    /// (how much of it the skin wraps; `rigid_layer_scale: auto` decides by it).
    pub skin_contact: f64,
    /// A rigid layer's scale (target units per source unit) and where it came from
    /// (`warp` or `skin`); null for the other mappings.
    pub rigid_scale: Option<crate::transfer::layers::RigidScale>,
    /// A rigid layer's rotation (`rigid_layer_turn`): `from` `turn` (the head's) or `warp`
    /// (the dense warp's fit over it, as for a layer pinned at its joint: an eyeball) and
    /// its `angle_from_warp` in degrees; null for the other mappings.
    pub rigid_turn: Option<crate::transfer::layers::RigidTurn>,
    /// A surface layer's anchors on the source skin (`surface_layer_anchor`): vertices
    /// turned to a facing skin point and vertices at their foot along the skin's normals;
    /// null for the other mappings.
    pub anchors: Option<crate::transfer::layers::AnchorCount>,
}

/// Skin weights on the target.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct WeightReport {
    pub max_influences: usize,
    /// Vertices by number of nonzero influences (index = count).
    pub influence_count_histogram: Vec<usize>,
    /// Target vertices whose interpolated weights were all zero (bound to the first joint).
    pub n_unweighted: usize,
    /// Per joint: vertices with weight > 0.5 on the source and on the target.
    pub dominant_vertices: Vec<JointCount>,
}

/// Vertex counts of one joint.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct JointCount {
    pub joint: String,
    pub source: usize,
    pub target: usize,
}

/// One transferred shape.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ShapeReport {
    pub name: String,
    /// Largest vertex displacement, source units.
    pub source_max_displacement: f64,
    /// Largest vertex displacement, target units.
    pub target_max_displacement: f64,
    /// Target vertices the shape moves (a delta that is not zero after the floor).
    pub moved_vertices: usize,
    /// Position and normal deltas set to zero by stage `shape_floor` (option
    /// `shape_delta_floor`).
    pub floored_deltas: usize,
}

/// Stage `shape_floor`: the transferred deltas set to exactly zero (see
/// [`crate::transfer::shapes`]).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ShapeFloorReport {
    /// The option `shape_delta_floor`: the fraction of each shape's largest delta below
    /// which a delta became zero.
    pub floor: f64,
    /// Position and normal deltas the floor set to zero.
    pub floored_deltas: usize,
    /// Position and normal deltas written, zeros included (vertices × arrays).
    pub deltas: usize,
    /// Of those, the ones that are zero: what a sparse morph target leaves out.
    pub zero_deltas: usize,
}

/// Stage `target_denoise`: how noisy the target measured and how much it was filtered.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct DenoiseReport {
    /// The target's noise level as given ([`crate::geometry::noise::surface_noise`]); 0
    /// when the stage is off.
    pub noise: f64,
    /// Taubin λ|μ iterations applied (0: the target was used as given).
    pub iterations: usize,
    /// Border vertices smoothed along their border instead of over the surface.
    pub along_border: usize,
    /// How far the filter moved each vertex (target units).
    pub moved: Summary,
}

/// Stage `shape_smoothing`: how much the transferred shapes were smoothed, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ShapeSmoothingReport {
    /// Whether the amount followed the target's noise (`shape_smoothing_adaptive`).
    pub adaptive: bool,
    /// The target's measured noise level ([`crate::geometry::noise::surface_noise`]),
    /// median residual over median edge length; 0 when not measured.
    pub target_noise: f64,
    /// The landmarks' median leave-one-out error in source edge lengths (scaled to the
    /// target): how loosely they pin the correspondence between them; 0 when not measured.
    pub landmark_spread: f64,
    /// Total smoothing, steps × λ at the source's resolution.
    pub amount: f64,
    /// Umbrella steps applied.
    pub steps: usize,
    /// λ of each step on the target (after the resolution scaling).
    pub lambda: f64,
}

/// One transferred custom attribute.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct AttributeReport {
    pub name: String,
    /// `label` (nearest corner) or `continuous` (barycentric blend).
    pub kind: String,
    pub components: usize,
}

/// One stage's wall time.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct StageTime {
    pub stage: String,
    pub ms: f64,
}

/// Which rotation turned the shape deltas (see [`crate::transfer::turn`]).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ShapeTurnReport {
    /// `rigid_skin` (fitted to the skin the dominant joint carries) or `landmarks`.
    pub from: String,
    /// The dominant joint's name, with `rigid_skin`.
    pub joint: Option<String>,
    /// Target vertices on that skin the rotation was fitted to (0 with `landmarks`).
    pub pairs: usize,
    /// Angle between the fitted rotation and the landmarks' rigid rotation, degrees.
    pub degrees_from_landmarks: Option<f64>,
}

/// Units of the two sides.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ScaleReport {
    /// Cube root of |det A| of the landmark TPS's linear part: target units per source unit.
    pub target_per_source: f64,
    /// Target units per source unit by the units both landmark files declare (`null`
    /// unless both do).
    pub declared_target_per_source: Option<f64>,
    /// Where a file declares no unit, the unit ratio nearest the landmarks' scale (option
    /// `infer_units`; `null` when both declare one or no ratio is near enough).
    pub inferred_target_per_source: Option<f64>,
    /// The scale shape deltas were mapped with (see the `shape_scale` option).
    pub shapes: f64,
    /// Where `shapes` came from: `units` (the declared ratio), `inferred_units` (the
    /// inferred one), `landmarks` (∛|det A|) or `linear` (the `linear` mapping's A, as
    /// Eq. 5 prints it).
    pub shapes_from: String,
    /// The scale surface-layer depths were given (option `layer_depth_scale`) and where
    /// it came from (`units`, `inferred_units` or `landmarks`).
    pub layer_depths: f64,
    pub layer_depths_from: String,
    /// The turn shape deltas were given (option `shape_turn`).
    pub shapes_turn: ShapeTurnReport,
}

/// Everything a transfer reports.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Report {
    pub version: u32,
    pub scale: ScaleReport,
    pub landmarks: LandmarkReport,
    /// Stage `open_mouth`: the source posed to a target modelled with its mouth open.
    pub open_mouth: crate::transfer::pose::OpenMouthReport,
    /// The `orient_target` vote (zeros when the option is off).
    pub orientation: crate::transfer::orientation::OrientationReport,
    pub refine: RefineReport,
    pub stick: StickReport,
    pub relax: RelaxReport,
    pub correspondence: CorrespondenceReport,
    pub layers: LayerReport,
    pub influence_objects: Vec<InfluenceReport>,
    /// Stage `target_parts`: inner structures modelled in the target mesh.
    pub target_parts: crate::transfer::parts::TargetPartsReport,
    pub weights: WeightReport,
    pub shapes: Vec<ShapeReport>,
    pub shape_smoothing: ShapeSmoothingReport,
    pub shape_floor: ShapeFloorReport,
    pub denoise: DenoiseReport,
    pub attributes: Vec<AttributeReport>,
    pub n_clips: usize,
    /// Whether the service reused the source rig a previous job read from the same file
    /// (its read time is then only the target's); always false from the CLI.
    pub source_from_cache: bool,
    pub timings: Vec<StageTime>,
    pub warnings: Vec<String>,
}

impl Report {
    /// Adds what the shell measured around the pipeline: the readers' warnings (first,
    /// prefixed by their side) and the read and write times (first and last stage).
    pub fn add_io(
        &mut self,
        source_warnings: Vec<String>,
        target_warnings: Vec<String>,
        read_ms: f64,
        write_ms: f64,
    ) {
        let mut warnings: Vec<String> =
            source_warnings.into_iter().map(|w| format!("source: {w}")).collect();
        warnings.extend(target_warnings.into_iter().map(|w| format!("target: {w}")));
        warnings.append(&mut self.warnings);
        self.warnings = warnings;
        self.timings.insert(0, StageTime { stage: "read".into(), ms: read_ms });
        self.timings.push(StageTime { stage: "write".into(), ms: write_ms });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_matches_hand_computed_percentiles() {
        let s = Summary::of(&[4.0, 1.0, 3.0, 2.0, f64::NAN]);
        assert_eq!(s.count, 4);
        assert!((s.mean - 2.5).abs() < 1e-12);
        assert!((s.median - 2.5).abs() < 1e-12);
        assert!((s.p95 - 3.85).abs() < 1e-12);
        assert_eq!(s.max, 4.0);
        assert_eq!(Summary::of(&[]), Summary::default());
    }

    #[test]
    fn histogram_clamps_outliers_into_the_last_bin() {
        let h = Histogram::of(&[0.0, 0.49, 0.5, 0.99, 7.0], 1.0, 2);
        assert_eq!(h.edges, [0.0, 0.5, 1.0]);
        assert_eq!(h.counts, [2, 3]);
    }
}
