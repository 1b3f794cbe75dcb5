//! Transfer options: every field optional in JSON, each with a documented default.
//!
//! Unknown fields are rejected, so a misspelt option fails loudly instead of being
//! silently ignored. [`Options::validate`] checks ranges once, before any stage runs.

use serde::{Deserialize, Serialize};

use crate::gltf_io::{Limits, WriteOptions};

/// How a shape's displacement at a source vertex is mapped into the target (§6.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeMapping {
    /// The paper's Eq. 5: one global linear map A (the landmark TPS's linear part).
    Linear,
    /// The local Jacobian of the dense warp at the vertex: deltas turn and stretch with
    /// the face around them.
    Jacobian,
    /// The local rotation of the dense warp (polar part of its Jacobian) times the global
    /// stretch of A: deltas turn with the local surface but keep one scale (a patch-wise
    /// delta transfer).
    LocalRotation,
    /// The similarity part of A only: its rotation times its uniform scale (cube root of
    /// det A). Deltas turn and grow with the face but are not stretched along the axes in
    /// which this identity differs from the source's.
    Similarity,
}

/// Where the size of a shape's displacement on the target comes from (§6.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeScale {
    /// The ratio of the length units both landmark files declare (`"units"`), so an
    /// expression moves the skin as many millimetres on the target as on the source.
    /// Falls back to `landmarks` when a file declares none, or when the declared ratio and
    /// the landmarks' scale disagree by more than 2× (a wrong declaration, or a character
    /// of another size); the report says which was used.
    Units,
    /// The landmark TPS's uniform scale ∛|det A|: displacements grow with the face.
    Landmarks,
}

/// Where a rigid layer's scale comes from (its rotation and the point it is pinned at are
/// always the dense warp's fit; see [`crate::transfer::layers`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RigidLayerScale {
    /// `skin` for an object the skin does not touch (under a quarter of its vertices
    /// within `surface_layer_depth` of the skin: teeth, tongue), `warp` for one it wraps
    /// (an eyeball under its lids).
    Auto,
    /// The dense warp's own fit over the object's vertices.
    Warp,
    /// The similarity of the skin correspondence within three of the object's RMS radii
    /// of its centre.
    Skin,
}

/// Where a surface layer's vertices hang from the source skin (see
/// [`crate::transfer::layers`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceAnchor {
    /// The nearest skin point.
    Nearest,
    /// The nearest skin point facing the way the layer does (its normals on the skin's
    /// side of most of its vertices): not the mouth's lining behind a cheek muscle.
    Facing,
    /// From the facing nearest point, the foot along the skin's interpolated normals:
    /// the point an offset layer was made from.
    Normal,
}

/// The weights the smoothing of the stick's correction over the source skin averages a
/// vertex's neighbours with (`relax`'s flow and ring offsets, `correspondence_smoothing`;
/// see [`crate::geometry::laplacian`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkinLaplacian {
    /// Equal weights (the umbrella operator over the skin's graph).
    Uniform,
    /// Cotangent weights (the discrete Laplace–Beltrami operator), clamped at 0.
    Cotangent,
    /// Floater's mean-value weights.
    MeanValue,
}

impl SkinLaplacian {
    /// The geometry core's name for the same weights.
    #[must_use]
    pub const fn weights(self) -> crate::geometry::laplacian::LaplacianWeights {
        use crate::geometry::laplacian::LaplacianWeights;
        match self {
            Self::Uniform => LaplacianWeights::Uniform,
            Self::Cotangent => LaplacianWeights::Cotangent,
            Self::MeanValue => LaplacianWeights::MeanValue,
        }
    }
}

/// Which turn (rotation from source to target scene) shape deltas get (§6.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeTurn {
    /// The rotation of the skin its dominant joint moves rigidly (the head bone of a face
    /// rig, in whose frame the expressions are sculpted), fitted to the dense
    /// correspondence there; `landmarks` when fewer than [`MIN_RIGID_SKIN_PAIRS`] target
    /// vertices lie on that skin or the source has no skin weights.
    RigidSkin,
    /// The landmarks' least-squares rigid rotation.
    Landmarks,
}

/// When `refine` matches a skin sample whose nearest target point faces away from it to
/// the nearest point that faces its way instead (see [`crate::transfer::refine`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CompatibleMatches {
    /// Never: such a sample is left out of the refit (the trust test's verdict).
    Off,
    /// On a closed target only (no open border: a voxel remesh's thin shell, a capped
    /// bust), where the inner sheet under the face is nearest to every sample the warp
    /// leaves under the outer one.
    Closed,
    /// On every target.
    Always,
}

/// The default `open_mouth_shape`: ARKit's and ICT's name of the jaw-opening shape.
pub const DEFAULT_OPEN_MOUTH_SHAPE: &str = "jawOpen";

/// Fewest target vertices on the rigidly moved skin for `shape_turn: rigid_skin`.
pub const MIN_RIGID_SKIN_PAIRS: usize = 20;

/// Options of one transfer. `Options::default()` is what an empty `{}` means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Name of the skinned mesh node (or mesh) of the source to use as the skin when the
    /// rig has several. Default: the one the source landmark file's `"mesh"` names, else
    /// the skinned mesh with most vertices ([`crate::gltf_io::read_rig_for`]).
    pub skin_mesh: Option<String>,
    /// Name of the target's mesh node (or mesh) when the target file has several.
    /// Default: the target landmark file's `"mesh"`, when it names one of them.
    pub target_mesh: Option<String>,
    /// Smoothing λ of the landmark TPS (§5.1), in normalised units (landmark sets scaled to
    /// unit RMS radius). 0 interpolates the landmarks exactly; raise it (e.g. 0.01) for
    /// noisy landmarks from an automatic detector.
    pub tps_regularisation: f64,
    /// Leave out landmarks that the others contradict (a label swapped with another, a
    /// click on the wrong feature): stage `landmark_outliers`, see
    /// [`crate::transfer::sparse::drop_outliers`]. The report lists them.
    pub drop_landmark_outliers: bool,
    /// Number of dense correspondence pairs (farthest-point samples of the skin) that
    /// drive the TPS warping inner structures and joints (§5.4). More follows the surface
    /// more closely; the solve is cubic in this number.
    pub dense_centres: usize,
    /// Smoothing λ of the dense TPS, in normalised units. A little smoothing keeps the
    /// warp of the inner structures from copying the small wiggles of the stick step.
    pub dense_regularisation: f64,
    /// Umbrella smoothing steps applied to the dense displacement field (stuck − source)
    /// over the source mesh before sampling the dense pairs; averages out the stick's
    /// tangential jitter. 0 uses the raw stuck positions.
    pub dense_pair_smoothing: usize,
    /// Warp the layer structures and joints by a TPS fitted on the `refine` stage's last
    /// pairs (with `dense_regularisation`) instead of on `dense_centres` samples of the
    /// stuck skin. Ignored when `refine_iterations` is 0.
    pub layers_from_refine: bool,
    /// Also pin the dense TPS at the landmark pairs (the most trusted correspondences).
    pub dense_landmarks: bool,
    /// Influence objects whose mean depth under the source skin is at most
    /// `surface_layer_depth` (a fraction of the skin's bounding-box diagonal) are surface
    /// layers (muscle sheets, fat layers); the rest are deep layers (teeth, eyeballs).
    pub surface_layer_depth: f32,
    /// Surface layers follow the skin correspondence vertex by vertex, keeping their
    /// offset from the skin. Off: through the dense TPS.
    pub surface_layers: bool,
    /// Where each surface-layer vertex hangs from the source skin (see
    /// [`SurfaceAnchor`]).
    pub surface_layer_anchor: SurfaceAnchor,
    /// Deep layers move by the one similarity that best fits the dense warp over them,
    /// keeping their shape (turning about their joint when it lies inside them, as an eye
    /// joint does). Off: every vertex through the dense TPS.
    pub rigid_layers: bool,
    /// Where each rigid layer's scale comes from (see [`RigidLayerScale`]): deep in the
    /// head the dense TPS extrapolates from the lips and cheeks, whose soft tissue varies
    /// by identity, so the teeth take the head's scale around them.
    pub rigid_layer_scale: RigidLayerScale,
    /// Stage `rigid_turn` (beyond the paper): a rigid layer not pinned at the joint that
    /// carries it (the teeth, the tongue; not an eyeball, turned about its centre) turns
    /// with the head (`shape_turn`) instead of by the dense warp's rotation over it, which
    /// extrapolates 20 mm under the lips (see [`crate::transfer::layers`]).
    pub rigid_layer_turn: bool,
    /// Stage `rigid_joints` (beyond the paper): a joint that carries exactly one rigid
    /// layer and lies outside it (the jaw hinge behind the lower teeth) moves with that
    /// layer's similarity, so the hinge keeps its place relative to the teeth it opens;
    /// off, the dense warp places it (see [`crate::transfer::skeleton`]).
    pub rigid_layer_joints: bool,
    /// Stage `mirror_pivots` (beyond the paper): the share w in [0, 1] by which each of
    /// the two rigid layers pinned at their joints (the eyeballs) moves towards its
    /// partner's reflection in the face's mirror plane, which the landmarks' left and
    /// right pairs define; 0 leaves the dense warp's pivots (see
    /// [`crate::transfer::mirror`]).
    pub pivot_mirror_share: f64,
    /// Stage `target_parts` (beyond the paper): a connected piece of the target that holds
    /// no landmark, is not the largest and lies on a transferred influence object (an
    /// eyeball or teeth modelled in the head mesh) takes weight 1 on the joint carrying
    /// that object and no shape deltas; off, it is located on the skin like the rest (see
    /// [`crate::transfer::parts`]).
    pub bind_target_parts: bool,
    /// With `bind_target_parts`, a rigid object (eyeball, teeth) bound to loose parts is
    /// moved onto them by an ICP of its similarity, and the joints that follow it with it
    /// (see [`crate::transfer::parts::fit_objects`]); off, it stays where the skin put it.
    pub fit_target_parts: bool,
    /// How near a loose part must lie to an influence object to be bound to it: the
    /// median distance of its vertices to the object's surface, as a fraction of the
    /// object's RMS radius.
    pub target_part_max_offset: f64,
    /// Stage `open_mouth` (beyond the paper): a target modelled with its mouth open (read
    /// off close landmark pairs, the inner lips) is matched by the source posed the same
    /// way, its `open_mouth_shape` at that weight and the jaw turned with it (see
    /// [`crate::transfer::pose`]); off, the closed source is warped onto the open mouth.
    pub match_open_mouth: bool,
    /// The source shape that opens the jaw, for `match_open_mouth` (ARKit's and ICT's
    /// name); a source without it leaves the stage out.
    pub open_mouth_shape: String,
    /// Iterations of the `refine` stage (iterated warp and projection, a non-rigid ICP):
    /// the warp is re-fitted on trusted closest-point matches this many times before the
    /// final stick. 0 is the paper's single STK step.
    pub refine_iterations: usize,
    /// Farthest-point samples of the skin whose trusted matches drive each refit.
    pub refine_centres: usize,
    /// TPS smoothing λ (normalised units) of the first refit; later refits fall
    /// geometrically to `refine_stiffness_end`, so the warp first fixes the large misfit
    /// and then follows finer detail.
    pub refine_stiffness_start: f64,
    /// TPS smoothing λ of the last refit.
    pub refine_stiffness_end: f64,
    /// Refit towards the tangent plane at each match (move along the target normal only)
    /// rather than towards the closest point itself, so the refits do not slide the skin
    /// sideways.
    pub refine_point_to_plane: bool,
    /// Also match target samples to the warped skin (a symmetric ICP), so the skin is
    /// pulled over all of the target it should cover.
    pub refine_symmetric: bool,
    /// Pair the source's border (neck cut, eye and mouth openings) with the target's
    /// border when they are near and face the same way.
    pub match_borders: bool,
    /// On a closed target (no open border: a voxel remesh's thin shell, a capped bust),
    /// pair the source's outer cut (its longest border loop, the neck) with the target's
    /// creases (faces meeting at more than 60°: the shell's rim, the cap's seam) instead.
    /// With `match_rims` on this applies only where no outer sheet is found.
    pub match_creases: bool,
    /// On a closed target, pair the source's outer cut with the rim of the target's outer
    /// sheet instead of its creases: the border of the faces that face within 45° of the
    /// landmark-warped skin nearest them, where a thin shell's outer sheet turns under
    /// however a voxel remesher rounded it (stage `rim_matches`).
    pub match_rims: bool,
    /// How loosely the mouth opening's border pairs hold the refits: each is fitted with
    /// this many times the refit's smoothing λ (1: as tightly as every other pair; 0:
    /// interpolated). The mouth is the source border loop nearest the landmarks named
    /// `lip_inner_*` (else `lip_outer_*`); without such landmarks no loop is loosened. The
    /// layer warp (teeth, eyes, skeleton) is fitted on the same pairs at 1.
    pub mouth_border_looseness: f64,
    /// A closest-point match farther than this fraction of the target's bounding-box
    /// diagonal is not trusted (Robust Skin Weights Transfer uses 0.05).
    pub match_max_distance: f32,
    /// A match whose surface normals differ by more than this many degrees is not trusted
    /// (the other lip, the inside of an eyelid).
    pub match_max_angle: f32,
    /// Umbrella steps (λ = 1/2) over the target's vertex normals before the normal test
    /// judges against them (each triangle's normal is then the mean of its corners'): a
    /// scan's noise and a remesher's slivers turn raw face normals by tens of degrees,
    /// and good matches are refused. 0 judges by the raw face normals (the earlier rule).
    pub match_normal_smoothing: usize,
    /// Stage `compatible_matches` (beyond the paper): where `refine` matches a skin sample
    /// whose nearest target point faces away from it (the normal test fails), match it to
    /// the nearest point within `compatible_match_distance` that faces its way: `closed`
    /// (on closed targets only), `always` or `off`.
    pub compatible_matches: CompatibleMatches,
    /// How far (a fraction of the target's bounding-box diagonal, at most
    /// `match_max_distance`) a compatible match may lie, for `compatible_matches`.
    pub compatible_match_distance: f32,
    /// A match on the open border of the target (a cropped scan's edge) is not trusted:
    /// the source surface the target lacks is not dragged onto its edge.
    pub reject_border_matches: bool,
    /// In the final stick, vertices whose match is not trusted stay at their (refined)
    /// warped position instead of snapping to the closest target point.
    pub stick_trusted_only: bool,
    /// Turn triangles wound against their neighbours to agree with them, then vote whether
    /// the target is wound inside out (its normals into the head) and, if so, match
    /// against the reversed winding (`orientation`); the output keeps the input's
    /// triangles.
    pub orient_target: bool,
    /// Rounds of the `relax` stage (smooth the stick's correction over the skin, project
    /// again onto the target); 0 keeps the paper's plain stick.
    pub relax_iterations: usize,
    /// Umbrella steps (λ = 1/2) applied to the correction in each `relax` round.
    pub relax_smoothing_steps: usize,
    /// Heavy-ball momentum β of the `relax` flow in [0, 0.95]: each round starts from the
    /// last correction plus β times its last change, so the flow gets about 1/(1 − β)
    /// times as far in the same rounds; 0 = the plain flow.
    pub relax_momentum: f32,
    /// How much of the source's own one-ring shape the `relax` flow keeps, in [0, 1]:
    /// each ring's umbrella offset is `(1 − w)` the refined warp's plus `w` the rest
    /// skin's carried by the ring's best similarity onto the stuck skin (as similar as
    /// possible), so the flow also undoes the warp's local shear and stretch; 0 = the
    /// warp's shape only.
    pub relax_rest_shape: f32,
    /// The neighbour weights of the correction's smoothing over the source skin (see
    /// [`SkinLaplacian`]): the skin's edges are 2 mm on the lips and 10 mm on the scalp,
    /// and equal weights make what the smoothing keeps depend on that tessellation.
    pub skin_laplacian: SkinLaplacian,
    /// Run `relax` up to three times `relax_iterations` rounds when the landmarks leave
    /// the warp uncertain (their median leave-one-out error above half a source edge,
    /// the most from one and a half): few landmarks leave further to slide.
    pub relax_adaptive_rounds: bool,
    /// Hold the skin vertex nearest each source landmark at the target point the
    /// landmark warp gives it while `relax` slides the rest, so the flow cannot carry the
    /// given correspondence away.
    pub relax_pin_landmarks: bool,
    /// Rings of skin around each landmark pin over which `relax` smooths the correction
    /// less: half as much at the pin, rising linearly to full strength this many rings
    /// out, so the stuck skin keeps more of the projection's detail where the given
    /// correspondence holds it; 0 = the same smoothing everywhere (needs
    /// `relax_pin_landmarks`).
    pub relax_pin_falloff: usize,
    /// Hold each source border vertex (the neck cut, the eye and mouth openings) that
    /// `refine`'s border test matches to the target's border on that border while `relax`
    /// slides the rest, so the skin's openings lie on the target's (needs `match_borders`
    /// and `refine`, whose border test it uses).
    pub relax_hold_borders: bool,
    /// Locate each target vertex on the nearest stuck source triangle that faces its way
    /// (see `facing_max_angle`), not merely the nearest one, so a vertex of one lip or
    /// eyelid is not given the other's weights and shapes.
    pub facing_correspondence: bool,
    /// Largest angle, in degrees, between a target vertex's normal and the (warped) source
    /// triangle it is located on, for `facing_correspondence`.
    pub facing_max_angle: f32,
    /// How far (a fraction of the target's bounding-box diagonal) a target vertex may be
    /// moved to reach a triangle facing its way, for `facing_correspondence`.
    pub facing_max_distance: f32,
    /// How far (a fraction of the target's bounding-box diagonal) from the stuck skin a
    /// target vertex may lie and still take the facing test, for `facing_correspondence`:
    /// one farther off is on neither of two touching sheets (the inner sheet of a closed
    /// shell), and the nearest triangle facing its way is then a lining inside an opening.
    pub facing_max_offset: f32,
    /// Stage `mend_tears` (beyond the paper): a target vertex whose match lies more than
    /// `tear_hops` source edges from most of its neighbours' matches, while theirs agree,
    /// is located again among theirs (a single vertex put on the other lip or lid by noise
    /// or a coarse tessellation). See [`crate::transfer::tears`].
    pub mend_tears: bool,
    /// How many source edges from its neighbours' matches a match may lie before it counts
    /// as torn, for `mend_tears`.
    pub tear_hops: usize,
    /// How far past the source skin's border (a fraction of the stuck skin's bounding-box
    /// diagonal) a target vertex must lie to count as beyond the source's surface: the
    /// target covers more than the source there (a longer neck, shoulders). Such vertices
    /// are counted in the report's `correspondence.beyond_source` and named in a warning;
    /// they take the weights and attributes of the stuck skin's point nearest them, on its
    /// border, and its shapes faded out (`beyond_source_fade`).
    pub beyond_source_distance: f32,
    /// Stage `beyond_source` (beyond the paper): fade the shape deltas of target vertices
    /// beyond the source's surface out with their distance past it, from all of their
    /// border's at `beyond_source_distance` to none at twice that, so extra surface
    /// (shoulders, eye sockets) stays still where the skin's border moves.
    pub beyond_source_fade: bool,
    /// Umbrella steps (λ = ½, over the skin) on the stick's correction (stuck − warped)
    /// before the correspondence is looked up on the corrected skin, stage
    /// `correspondence_smoothing` (beyond the paper, whose lookup surface is the stuck skin
    /// itself: 0). See [`crate::transfer::correspondence`].
    pub correspondence_smoothing_steps: usize,
    /// How shape deltas are mapped into the target: `linear` (Eq. 5), `similarity`,
    /// `jacobian` or `local_rotation` (see [`ShapeMapping`]). Default `similarity`: an
    /// expression moves a wider face's skin as far as a narrower one's (scaled with the
    /// face's size, turned with its pose), so the axis stretch in Eq. 5's A, which comes
    /// from the identity, not the expression, only adds error (on the ICT targets shape
    /// error 0.086 → 0.072 permuted, 0.193 → 0.164 on a 12-landmark caricature).
    pub shape_mapping: ShapeMapping,
    /// How big mapped deltas are (`similarity`, `jacobian`, `local_rotation`; the paper's
    /// `linear` keeps A as printed): `units` (default) or `landmarks` (see [`ShapeScale`]).
    /// Default `units`: the size of a face says little about how far its expressions move
    /// the skin (ICT's scanned model is identity + expression, linear: its expression
    /// deltas are the same millimetres on every identity), while the landmark scale carries
    /// the identity's size: 2 % to 13 % off on the ICT targets, and 9 % on a target in
    /// centimetres, whose unit ratio the landmark files state exactly.
    pub shape_scale: ShapeScale,
    /// How the depth of a surface layer (a muscle sheet under the skin) is scaled onto the
    /// target: `units` (default: the declared unit ratio, falling back as `shape_scale`
    /// does) or `landmarks` (∛|det A|, depths grow with the face). Soft tissue is about
    /// as thick on a large face as on a small one (the ICT truth's muscle sheets lie 4 mm
    /// under every identity's skin); measured: inner-structure error on dev_units
    /// 1.276 → 1.228 mm, within ±0.5 % elsewhere.
    pub layer_depth_scale: ShapeScale,
    /// Stage `target_denoise` (beyond the paper): a target whose surface measures noisy
    /// ([`crate::geometry::noise::surface_noise`] above 0.04; every clean ICT mesh is at
    /// most 0.033) is filtered by Taubin's λ|μ smoothing (its border along itself) as much as it
    /// is noisy, and the transfer matches the skin to and looks the target's vertices up
    /// on the filtered surface; the output keeps the target's own vertices. See
    /// [`crate::transfer::denoise`]. Measured (corr / shape, off → on): 0.3 mm of noise
    /// 1.088 / 0.0575 → 0.985 / 0.0533, 1 mm 1.949 / 0.1067 → 1.316 / 0.0813.
    pub denoise_target: bool,
    /// Stage `unit_inference` (beyond the paper): when a landmark file declares no
    /// `units` (an OBJ scan's clicks, say), `units` scaling (`shape_scale`,
    /// `layer_depth_scale`) takes the unit ratio nearest the landmarks' scale ∛|det A|
    /// when exactly one ratio of the units a file may declare lies within 25 % of it
    /// (identities differ in size by 2–13 % on the ICT targets; the nearest two ratios
    /// once one side is known, 39.37 and 100 for a source in metres, are 2.54× apart),
    /// and warns naming it. `false`, or no such ratio: the landmarks' scale, as before.
    /// Measured: dev_sparse in centimetres, turned, with no units in its landmark file:
    /// shape error 0.2014 → 0.1414 (the declared file's 0.1415).
    pub infer_units: bool,
    /// How shape deltas are turned into the target (`similarity` mapping, and every
    /// mapping's normal deltas), and the skeleton's frames with them: `rigid_skin`
    /// (default) or `landmarks` (see
    /// [`ShapeTurn`]). The landmarks of another identity pin the pose down to 1–2.5°
    /// (the jaw line and lips differ with the face); the skin the head bone carries
    /// rigidly, matched densely, to 0.2–0.6° on most ICT targets, and every expression
    /// delta turns with the error.
    pub shape_turn: ShapeTurn,
    /// Iterations of the umbrella smoothing applied to each transferred shape on the
    /// target mesh (§6.1 step 6) when `shape_smoothing_adaptive` is off. 0 disables the
    /// filter in both modes. Default 1 (shape error on permuted 0.060 at 1 step, 0.063
    /// at 2, 0.071 at 4, before the adaptive amount).
    pub shape_smoothing_iterations: usize,
    /// Step of each smoothing iteration, in (0, 1], at the source's resolution (scaled down
    /// on coarser targets so the smoothing radius stays the same on the face).
    pub shape_smoothing_lambda: f32,
    /// Stage `shape_smoothing` (beyond the paper): smooth the shapes as much as the
    /// correspondence is uncertain, measured by the target's noise
    /// ([`crate::geometry::noise`]) and the landmarks' leave-one-out spread, instead of a
    /// fixed number of steps: none on a clean, well-landmarked mesh, where the filter only
    /// blurs the lip and eyelid deltas, more on a noisy scan or with a dozen landmarks.
    /// Steps are at most `shape_smoothing_lambda` each. See [`crate::transfer::shapes`].
    pub shape_smoothing_adaptive: bool,
    /// Carry the source shapes' normal deltas (glTF morph target NORMAL). `false` writes
    /// positions only: half the morph data, which is most of a dense output (a
    /// film-resolution file 1.55 GB → 0.82 GB), for pipelines whose DCC or engine
    /// recomputes the normals of a blended shape (Blender always does); a glTF viewer
    /// then shades every expression with the rest normals.
    pub shape_normals: bool,
    /// Stage `shape_floor`: a transferred delta shorter than this fraction of its shape's
    /// largest (a normal delta: of its shape's largest normal delta) is written as exactly
    /// zero, which a sparse morph target stores for free. In [0, 1]; 0 keeps every
    /// delta. Default 10⁻⁴: under a micrometre for a centimetre-deep shape, and the
    /// 11k output 14.5 → 9.3 MB. See [`crate::transfer::shapes`].
    pub shape_delta_floor: f64,
    /// Write each morph target as a sparse accessor over zeros where that is smaller
    /// (only the vertices a shape moves take space). `false` writes them dense, for an
    /// importer that lacks sparse accessors (glTF 2.0 requires them; Blender, three.js and
    /// the Khronos validator read them). The values are the same either way.
    pub sparse_morph_targets: bool,
    /// Skin influences kept per target vertex (4 to 8; above 4 writes JOINTS_1/WEIGHTS_1).
    pub max_influences: usize,
    /// Custom attributes to treat as labels (nearest-corner transfer) whatever the reader
    /// guessed.
    pub label_attributes: Vec<String>,
    /// Custom attributes to treat as continuous fields whatever the reader guessed.
    pub continuous_attributes: Vec<String>,
    /// Size limits for the input files.
    pub limits: Limits,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            skin_mesh: None,
            target_mesh: None,
            tps_regularisation: 0.0,
            drop_landmark_outliers: true,
            dense_centres: 1000,
            dense_regularisation: 0.01,
            dense_landmarks: false,
            surface_layer_depth: 0.015,
            surface_layers: true,
            rigid_layers: true,
            surface_layer_anchor: SurfaceAnchor::Normal,
            rigid_layer_scale: RigidLayerScale::Auto,
            rigid_layer_turn: true,
            rigid_layer_joints: true,
            pivot_mirror_share: 0.5,
            bind_target_parts: true,
            fit_target_parts: true,
            target_part_max_offset: 0.25,
            match_open_mouth: true,
            open_mouth_shape: DEFAULT_OPEN_MOUTH_SHAPE.into(),
            layers_from_refine: true,
            dense_pair_smoothing: 0,
            refine_iterations: 10,
            refine_centres: 150,
            refine_stiffness_start: 10.0,
            refine_stiffness_end: 0.01,
            refine_point_to_plane: true,
            refine_symmetric: false,
            match_borders: true,
            match_creases: true,
            match_rims: true,
            mouth_border_looseness: 100.0,
            match_max_distance: 0.05,
            match_max_angle: 45.0,
            match_normal_smoothing: 2,
            compatible_matches: CompatibleMatches::Closed,
            compatible_match_distance: 0.02,
            reject_border_matches: true,
            stick_trusted_only: true,
            orient_target: true,
            relax_iterations: 40,
            relax_smoothing_steps: 5,
            relax_momentum: 0.5,
            relax_rest_shape: 0.25,
            skin_laplacian: SkinLaplacian::MeanValue,
            relax_adaptive_rounds: true,
            relax_pin_falloff: 8,
            relax_pin_landmarks: true,
            relax_hold_borders: true,
            facing_correspondence: true,
            facing_max_angle: 100.0,
            facing_max_distance: 0.01,
            facing_max_offset: 0.003,
            mend_tears: true,
            tear_hops: 5,
            beyond_source_distance: 0.03,
            beyond_source_fade: true,
            correspondence_smoothing_steps: 2,
            shape_mapping: ShapeMapping::Similarity,
            shape_scale: ShapeScale::Units,
            layer_depth_scale: ShapeScale::Units,
            infer_units: true,
            denoise_target: true,
            shape_turn: ShapeTurn::RigidSkin,
            shape_smoothing_iterations: 1,
            shape_smoothing_lambda: 0.5,
            shape_smoothing_adaptive: true,
            shape_normals: true,
            shape_delta_floor: 1e-4,
            sparse_morph_targets: true,
            max_influences: 4,
            label_attributes: Vec::new(),
            continuous_attributes: Vec::new(),
            limits: Limits::default(),
        }
    }
}

/// An option value outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("option {field} = {value} is invalid: {reason}")]
pub struct OptionsError {
    pub field: &'static str,
    pub value: String,
    pub reason: String,
}

impl Options {
    /// How the output GLB is to be encoded (`sparse_morph_targets`), for
    /// [`crate::gltf_io::prepare_glb_with`].
    #[must_use]
    pub fn write_options(&self) -> WriteOptions {
        WriteOptions { sparse_morphs: self.sparse_morph_targets }
    }

    /// Parses options JSON (`{}` gives the defaults) and validates it.
    ///
    /// # Errors
    /// A message naming the field that is unknown, mistyped or out of range.
    pub fn from_json(bytes: &[u8]) -> Result<Self, String> {
        let options: Self = serde_json::from_slice(bytes).map_err(|e| format!("options: {e}"))?;
        options.validate().map_err(|e| e.to_string())?;
        Ok(options)
    }

    /// Checks every range.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), OptionsError> {
        use Real::{Angle, Fraction, Looseness, Momentum, NonNegative, Positive, Step};
        // In field order of the checks; the first failing one is reported.
        let checks = [
            real("tps_regularisation", self.tps_regularisation, NonNegative),
            real("dense_regularisation", self.dense_regularisation, NonNegative),
            count("dense_centres", self.dense_centres, 10, 5000),
            real("surface_layer_depth", self.surface_layer_depth, Fraction),
            real("target_part_max_offset", self.target_part_max_offset, Fraction),
            real("pivot_mirror_share", self.pivot_mirror_share, Fraction),
            count("refine_iterations", self.refine_iterations, 0, 50),
            count("refine_centres", self.refine_centres, 10, 5000),
            real("refine_stiffness_start", self.refine_stiffness_start, NonNegative),
            real("refine_stiffness_end", self.refine_stiffness_end, NonNegative),
            real("mouth_border_looseness", self.mouth_border_looseness, Looseness),
            real("match_max_distance", self.match_max_distance, Positive),
            real("match_max_angle", self.match_max_angle, Angle),
            count("match_normal_smoothing", self.match_normal_smoothing, 0, 100),
            real("compatible_match_distance", self.compatible_match_distance, Positive),
            count("relax_iterations", self.relax_iterations, 0, 1000),
            count("relax_smoothing_steps", self.relax_smoothing_steps, 1, 100),
            real("relax_momentum", self.relax_momentum, Momentum),
            real("relax_rest_shape", self.relax_rest_shape, Fraction),
            count("relax_pin_falloff", self.relax_pin_falloff, 0, 100),
            real("facing_max_angle", self.facing_max_angle, Angle),
            real("facing_max_distance", self.facing_max_distance, Positive),
            real("facing_max_offset", self.facing_max_offset, Positive),
            count("tear_hops", self.tear_hops, 1, 50),
            real("beyond_source_distance", self.beyond_source_distance, Positive),
            count("correspondence_smoothing_steps", self.correspondence_smoothing_steps, 0, 100),
            count("shape_smoothing_iterations", self.shape_smoothing_iterations, 0, 1000),
            real("shape_smoothing_lambda", self.shape_smoothing_lambda, Step),
            real("shape_delta_floor", self.shape_delta_floor, Fraction),
            count("max_influences", self.max_influences, 1, 8),
        ];
        checks.into_iter().find_map(|check| check.err()).map_or(Ok(()), Err)
    }
}

/// What a real-valued option must be.
#[derive(Debug, Clone, Copy)]
enum Real {
    NonNegative,
    Positive,
    /// In [0, 1].
    Fraction,
    /// Degrees in (0, 180].
    Angle,
    /// A step factor in (0, 1].
    Step,
    /// A momentum factor in [0, 0.95] (at 1 the flow would never settle).
    Momentum,
    /// A factor on a fit's smoothing in [0, 10⁶] (beyond, the pair is as good as absent
    /// and the system needlessly ill-conditioned).
    Looseness,
}

impl Real {
    fn admits(self, v: f64) -> bool {
        match self {
            Real::NonNegative => v.is_finite() && v >= 0.0,
            Real::Positive => v.is_finite() && v > 0.0,
            Real::Fraction => (0.0..=1.0).contains(&v),
            Real::Angle => v > 0.0 && v <= 180.0,
            Real::Step => v > 0.0 && v <= 1.0,
            Real::Momentum => (0.0..=0.95).contains(&v),
            Real::Looseness => (0.0..=1e6).contains(&v),
        }
    }

    fn reason(self) -> &'static str {
        match self {
            Real::NonNegative => "must be finite and >= 0",
            Real::Positive => "must be finite and > 0",
            Real::Fraction => "must be between 0 and 1",
            Real::Angle => "must be in (0, 180]",
            Real::Step => "must be in (0, 1]",
            Real::Momentum => "must be between 0 and 0.95",
            Real::Looseness => "must be between 0 and 1000000",
        }
    }
}

/// The check of a real option; the value is printed in its own type (an f32 as typed).
fn real<T: Into<f64> + ToString + Copy>(
    field: &'static str,
    value: T,
    rule: Real,
) -> Result<(), OptionsError> {
    if rule.admits(value.into()) {
        Ok(())
    } else {
        Err(OptionsError { field, value: value.to_string(), reason: rule.reason().to_owned() })
    }
}

/// The check of a count option within `min..=max`.
fn count(field: &'static str, value: usize, min: usize, max: usize) -> Result<(), OptionsError> {
    if (min..=max).contains(&value) {
        return Ok(());
    }
    let reason = if min == 0 {
        format!("must be <= {max}")
    } else {
        format!("must be between {min} and {max}")
    };
    Err(OptionsError { field, value: value.to_string(), reason })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refusal(json: &str) -> OptionsError {
        let options: Options = serde_json::from_str(json).expect("well-formed options");
        options.validate().expect_err("out of range")
    }

    #[test]
    fn defaults_are_valid() {
        assert_eq!(Options::default().validate(), Ok(()));
    }

    #[test]
    fn each_kind_of_range_names_the_field_the_value_and_the_rule() {
        // One option per rule; an f32 option's value prints as written, not widened.
        let cases = [
            (
                r#"{"tps_regularisation": -1}"#,
                "tps_regularisation",
                "-1",
                "must be finite and >= 0",
            ),
            (r#"{"match_max_distance": 0}"#, "match_max_distance", "0", "must be finite and > 0"),
            (
                r#"{"surface_layer_depth": 1.1}"#,
                "surface_layer_depth",
                "1.1",
                "must be between 0 and 1",
            ),
            (r#"{"facing_max_angle": 181}"#, "facing_max_angle", "181", "must be in (0, 180]"),
            (
                r#"{"shape_smoothing_lambda": 0}"#,
                "shape_smoothing_lambda",
                "0",
                "must be in (0, 1]",
            ),
            (r#"{"relax_momentum": 0.96}"#, "relax_momentum", "0.96", "must be between 0 and 0.95"),
            (r#"{"refine_iterations": 51}"#, "refine_iterations", "51", "must be <= 50"),
            (
                r#"{"mouth_border_looseness": 2e6}"#,
                "mouth_border_looseness",
                "2000000",
                "must be between 0 and 1000000",
            ),
            (r#"{"max_influences": 0}"#, "max_influences", "0", "must be between 1 and 8"),
        ];
        for (json, field, value, reason) in cases {
            let e = refusal(json);
            assert_eq!(
                (e.field, e.value.as_str(), e.reason.as_str()),
                (field, value, reason),
                "{json}"
            );
        }
        assert_eq!(
            refusal(r#"{"max_influences": 0}"#).to_string(),
            "option max_influences = 0 is invalid: must be between 1 and 8"
        );
    }

    #[test]
    fn the_first_failing_check_in_field_order_is_reported() {
        let e = refusal(r#"{"max_influences": 0, "dense_centres": 1}"#);
        assert_eq!(e.field, "dense_centres");
    }
}
