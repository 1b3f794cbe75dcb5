#!/usr/bin/env python3
"""Builds harder variants of the unseen kinds, for probing where the method breaks.

make_unseen_targets.py builds one target of each kind the issue names, and the test suite
guards their figures. Targets that will judge the work come with other strengths: more
noise, coarser remeshes, other landmark subsets, wilder caricatures, files that do not
declare their units, clicks a little off. This script derives such variants the same way
(exact truth files that ../shared/eval/ict_eval.py scores); they are for measuring, not
guarded by tests. The README's "Stress variants" table lists what they gave.

| name | from | operation |
|---|---|---|
| `noisy_perm015`, `noisy_perm05`, `noisy_perm10` | dev_permuted | Gaussian vertex noise, sigma 0.15 / 0.5 / 1 mm |
| `noisy_dec03`, `noisy_dec06` | dev_decimated | sigma 0.3 / 0.6 mm |
| `dense_noisy` | unseen_dense (45k vertices) | sigma 0.3 mm |
| `full_scan` | dev_permuted | every scan defect at once: unseen_dense's subdivision, unseen_holed's holes, cropped 1 cm behind the ears and 2 cm below the chin, 0.3 mm noise, millimetres, turned −20° about X and 30° about Y, 1.5 m from the origin |
| `upside_in` | dev_units | inches, turned 90 deg about Y and 170 about X |
| `oblique_sparse_nounits` | dev_sparse | x100 (centimetres), turned, no `units` in the landmark file |
| `cropped_hard` | dev_permuted | cut at the ears' plane and 1 cm below the chin |
| `cropped_units` | dev_units | cut 1 cm behind the ears and 2 cm below the chin |
| `holed_dec` | dev_decimated | make_unseen_targets.py's `holed` (seven holes inside the surface) on dev_decimated |
| `dec_other12` | dev_decimated | 12 landmarks, none on the brows or at the ears |
| `units_10` | dev_units | 10 landmarks: the eye corners, nose base, lip corners, chin and jaw ends |
| `car25` | dev_permuted | identity offset x2.5, the caricature12 landmarks |
| `car2_other12` | dev_permuted | x2, dec_other12's landmarks |
| `car15_8` | dev_permuted | x1.5, 8 landmarks |
| `remesh3`, `remesh6` | dev_permuted | vertex clustering with 3 / 6 mm cells |
| `lm_permuted_15`, `lm_permuted_30`, `lm_decimated_15` | dev_permuted / dev_decimated | every target landmark moved by Gaussian noise of 1.5 / 3 mm and snapped back onto the surface (clicking error) |
| `neck_long4`, `neck_long10`, `bust` | dev_permuted | more surface than the source: the neck continued 4 / 10 cm below its cut (a straight tube, one ring of 54 vertices per neck edge length), and 12 cm flaring to twice the neck's width (shoulders begun); the truth is dev_permuted's, which ict_eval scores on the covered vertices, matched by position |
| `eyes_in`, `mouth_in`, `all_in` | dev_permuted | the truth's eyeballs, its teeth, gums and tongue, or all five appended to the target's one mesh (a head exported with its eyes); the truth is dev_permuted's, scored on the face's vertices |
| `open_mouth3`, `open_mouth6`, `open_mouth10` | dev_permuted | modelled with the mouth open: the truth's own `jawOpen` at 0.3 / 0.6 / 1 added to the skin, the muscle sheets moved with it, the lower teeth turned with it (7.6 / 15.2 / 25.3 degrees about the truth's hinge); shape figures not meaningful (the truth keeps the closed neutral's deltas) |
| `anti_perm` | dev_permuted | a new identity: dev_permuted's offset from the mean face reversed (x −1), 68 landmarks |
| `blend_pu`, `blend_pu12` | dev_permuted, dev_units | a new identity: 0.7 × dev_permuted's offset plus 0.7 × dev_units' (its pose and units undone), 68 / the caricature12 landmarks |
| `blend_p_minus_u` | dev_permuted, dev_units | a new identity: dev_permuted's offset minus dev_units' |

Usage: make_stress_targets.py SHARED_ICT_DIR OUT_DIR [NAME ...]

Writes OUT_DIR/target_unseen_NAME.glb, ..._landmarks.json and ..._truth.glb (the names
make_unseen_targets.py uses, so the same scripts run both). Deterministic (fixed seeds).
Needs numpy, scipy and pygltflib.
"""

import json
import os
import shutil
import sys

import numpy as np
from scipy.spatial import cKDTree

import make_unseen_targets as base


def truth_path(ict, src):
    return os.path.join(ict, "target_dev_%s_truth.glb" % src)


def landmarks_path(ict, src):
    return os.path.join(ict, "target_dev_%s_landmarks.json" % src)


def noisy(ict, out, name, src, sigma, seed, truth=None, landmarks=None):
    """Gaussian noise of `sigma` metres (world) on every Face vertex; landmarks at their
    vertices' noisy positions."""
    doc = base.Doc(truth or truth_path(ict, src))
    lms = base.load_landmarks(landmarks or landmarks_path(ict, src))
    rng = np.random.default_rng(seed)
    pos = doc.attrs(doc.prim("Face"))["POSITION"]
    world = doc.world("Face")
    scale = np.cbrt(abs(np.linalg.det(world[:3, :3])))
    before = base.face_world(doc)
    doc.arrays[pos] = doc.arrays[pos].astype(float) + rng.normal(0.0, sigma / scale,
                                                                 doc.arrays[pos].shape)
    after = base.face_world(doc)
    nearest = cKDTree(before)
    for lm in lms["landmarks"]:
        v = lm.get("vertex")
        if v is None:
            v = int(nearest.query(lm["position"])[1])
        lm["position"] = [float(x) for x in after[v]]
    base.save_set(out, name, doc, lms, {"derived": "%s with N(0, %g mm) vertex noise"
                                        % (src, sigma * 1000)})


def posed(ict, out, name, src, turns, scale, units, offset):
    """The truth scene under one similarity (`turns`: (axis, degrees) applied in order),
    declaring `units` (None: no declaration)."""
    doc = base.Doc(truth_path(ict, src))
    lms = base.load_landmarks(landmarks_path(ict, src))
    r = np.eye(3)
    for axis, degrees in turns:
        r = base.rotation(axis, degrees) @ r
    base.pose_scene(doc, lms, scale * r, offset)
    if units:
        lms["units"] = units
    else:
        lms.pop("units", None)
    meta = doc.g.asset.extras["ict_truth"]
    base.save_set(out, name, doc, lms, {
        "scale_to_source": float(meta["scale_to_source"]) / scale,
        "derived": "%s x%g, turned %s, units %s" % (src, scale, turns, units)})


def cropped(ict, out, name, src, behind_ears, below_chin):
    """A front scan: everything `behind_ears` metres behind the ears' plane and
    `below_chin` below the chin cut away."""
    doc = base.Doc(truth_path(ict, src))
    lms = base.load_landmarks(landmarks_path(ict, src))
    p = base.face_world(doc)
    at = base.landmark_vertices(p, lms)
    ears = 0.5 * (at["jaw_00"][2] + at["jaw_16"][2])
    inside = (p[:, 2] > ears - behind_ears) & (p[:, 1] > at["jaw_08"][1] - below_chin)
    base.cut_to(doc, lms, p, inside)
    base.save_set(out, name, doc, lms, {"derived": "%s cropped %g m behind the ears, %g m "
                                        "below the chin" % (src, behind_ears, below_chin)})


def landmark_subset(ict, out, name, src, keep):
    """A development target with only the landmarks named in `keep`."""
    for suffix in (".glb", "_truth.glb"):
        shutil.copy(os.path.join(ict, "target_dev_%s%s" % (src, suffix)),
                    os.path.join(out, "target_unseen_%s%s" % (name, suffix)))
    lms = base.load_landmarks(landmarks_path(ict, src))
    lms["landmarks"] = [lm for lm in lms["landmarks"] if lm["name"] in keep]
    with open(os.path.join(out, "target_unseen_%s_landmarks.json" % name), "w") as f:
        json.dump(lms, f, indent=1)


def clicked_off(ict, out, name, src, sigma, seed):
    """Every target landmark moved by Gaussian noise of `sigma` metres and snapped back to
    its closest point on the surface: a clicking error along the face."""
    doc = base.Doc(truth_path(ict, src))
    lms = base.load_landmarks(landmarks_path(ict, src))
    p, tris = base.face_world(doc), base.face_triangles(doc)
    rng = np.random.default_rng(seed)
    q = np.array([lm["position"] for lm in lms["landmarks"]])
    _, _, on = base.closest_on_mesh(q + rng.normal(0.0, sigma, q.shape), p, tris)
    lms["landmarks"] = [{"name": lm["name"], "position": [float(v) for v in x]}
                        for lm, x in zip(lms["landmarks"], on)]
    for suffix in (".glb", "_truth.glb"):
        shutil.copy(os.path.join(ict, "target_dev_%s%s" % (src, suffix)),
                    os.path.join(out, "target_unseen_%s%s" % (name, suffix)))
    with open(os.path.join(out, "target_unseen_%s_landmarks.json" % name), "w") as f:
        json.dump(lms, f, indent=1)


def units_identity_in_source_frame(ict):
    """dev_units' identity in the source's frame and metres (its truth's `similarity`
    undone): the skin by source vertex (matched on `_SRCPOS`, exact for a same-topology
    identity), and every inner structure's and scored joint's world positions."""
    doc = base.Doc(truth_path(ict, "units"))
    meta = doc.g.asset.extras["ict_truth"]
    sim = meta["similarity"]
    rot = np.array(sim["rotation_matrix"], float)
    move = np.array(sim["translation"], float)

    def to_source(world):
        return (world - move) @ rot / float(sim["units_per_metre"])

    face = doc.attrs(doc.prim("Face"))
    srcpos = doc.arrays[face["_SRCPOS"]].astype(float)
    inner = {}
    for name in meta["inner_names"]:
        w = doc.world(name)
        local = doc.arrays[doc.attrs(doc.prim(name))["POSITION"]].astype(float)
        inner[name] = to_source(local @ w[:3, :3].T + w[:3, 3])
    joints = {name: to_source(doc.world(name)[:3, 3]) for name in meta["joint_names"]}
    return srcpos, to_source(base.face_world(doc)), inner, joints


def blended_identity(ict, out, name, permuted, units, keep=None):
    """A new identity, `permuted` times dev_permuted's offset from the mean face (the
    source) plus `units` times dev_units': ICT is linear in identity, so skin, inner
    structures and joints blend alike; dev_permuted's topology, frame and landmark
    vertices (all of them, or those named in `keep`)."""
    srcpos_u, skin_u, inner_u, joints_u = units_identity_in_source_frame(ict)
    by_source = cKDTree(srcpos_u)

    def units_skin_at(srcpos):
        gap, at = by_source.query(srcpos)
        if gap.max() > 1e-7:
            raise SystemExit("%s: dev_units has no vertex at a source vertex (%.2g m)"
                             % (name, gap.max()))
        return skin_u[at]

    def blend(source_world, permuted_world, part):
        if part == "Face":
            units_world = units_skin_at(source_world)
        else:
            units_world = inner_u[part] if part in inner_u else joints_u[part]
        return (source_world + permuted * (permuted_world - source_world)
                + units * (units_world - source_world))

    base.new_identity(ict, out, name, blend, keep,
                      lambda n: "dev_permuted's identity offset from the mean face x%g plus "
                                "dev_units' x%g, %d landmarks" % (permuted, units, n))


def dense_noisy(ict, out):
    """unseen_dense with 0.3 mm of vertex noise."""
    scratch = os.path.join(out, "dense_base")
    os.makedirs(scratch, exist_ok=True)
    base.dense(ict, scratch)
    noisy(ict, out, "dense_noisy", "dense", 0.0003, 21,
          truth=os.path.join(scratch, "target_unseen_dense_truth.glb"),
          landmarks=os.path.join(scratch, "target_unseen_dense_landmarks.json"))
    shutil.rmtree(scratch)


def as_development(scratch, name):
    """Renames `scratch`'s target_unseen_NAME files to the development names, so the next
    builder reads them as dev_NAME."""
    for suffix in (".glb", "_truth.glb", "_landmarks.json"):
        os.replace(os.path.join(scratch, "target_unseen_%s%s" % (name, suffix)),
                   os.path.join(scratch, "target_dev_%s%s" % (name, suffix)))


def full_scan(ict, out):
    """Every scan defect at once, as a head scan arrives: unseen_dense's 45k vertices,
    unseen_holed's holes, cropped 1 cm behind the ears and 2 cm below the chin, 0.3 mm of
    noise, in millimetres, turned and far from the origin."""
    scratch = os.path.join(out, "full_scan_steps")
    os.makedirs(scratch, exist_ok=True)
    base.dense(ict, scratch)
    as_development(scratch, "dense")
    base.holed(scratch, scratch, "holes", "dense")
    as_development(scratch, "holes")
    cropped(scratch, scratch, "crop", "holes", 0.01, 0.02)
    as_development(scratch, "crop")
    noisy(scratch, scratch, "noise", "crop", 0.0003, 41)
    as_development(scratch, "noise")
    posed(scratch, out, "full_scan", "noise", [((1, 0, 0), -20), ((0, 1, 0), 30)], 1000.0, "mm",
          [10.0, 1500.0, -300.0])
    shutil.rmtree(scratch)


def border_loops(tris):
    """The open border's loops of a triangle list, each in the winding's direction."""
    count = {}
    for t in tris:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            key = (min(a, b), max(a, b))
            count[key] = count.get(key, 0) + 1
    after = {}
    for t in tris:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            if count[(min(a, b), max(a, b))] == 1:
                after[int(a)] = int(b)
    loops, seen = [], set()
    for start in after:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = after[v]
        loops.append(np.array(loop))
    return loops


def extended(ict, out, name, length, flare):
    """dev_permuted with more surface than the source: its neck cut (the lowest border
    loop) continued `length` metres along the neck's axis in rings one neck edge apart,
    each ring pushed out from the axis by `flare` × (its depth / length)² of the cut's
    radius. The target's own vertices keep their indices and positions, so dev_permuted's
    truth scores them (ict_eval matches by position; the new ones have no truth)."""
    lms = base.load_landmarks(landmarks_path(ict, "permuted"))
    doc = base.Doc(truth_path(ict, "permuted"))
    p = base.face_world(doc)
    tris = base.face_triangles(doc)
    cut = min(border_loops(tris), key=lambda loop: p[loop, 1].mean())
    centre = p[cut].mean(0)
    above = (p[:, 1] > p[cut, 1].max()) & (p[:, 1] < p[cut, 1].max() + 0.03)
    axis = centre - p[above].mean(0)
    axis /= np.linalg.norm(axis)
    radial = p[cut] - centre
    radial -= np.outer(radial @ axis, axis)
    edge = np.linalg.norm(p[cut] - p[np.roll(cut, 1)], axis=1).mean()
    n_rings = max(1, int(round(length / edge)))
    rings, points = [cut], [p]
    for k in range(1, n_rings + 1):
        depth = k / n_rings
        points.append(p[cut] + depth * length * axis + flare * depth ** 2 * radial)
        rings.append(np.arange(len(cut)) + sum(len(x) for x in points[:-1]))
    new_tris = [tris]
    for upper, lower in zip(rings, rings[1:]):
        # The cut runs upper[i] -> upper[i + 1] in the existing triangles; the new ones
        # take the edge the other way round, so the winding agrees.
        nxt_u, nxt_l = np.roll(upper, -1), np.roll(lower, -1)
        new_tris += [np.stack([nxt_u, upper, lower], 1), np.stack([nxt_u, lower, nxt_l], 1)]
    path = os.path.join(out, "target_unseen_" + name)
    base.write_target(path + ".glb", np.vstack(points), np.vstack(new_tris))
    shutil.copyfile(truth_path(ict, "permuted"), path + "_truth.glb")
    with open(path + "_landmarks.json", "w") as f:
        json.dump(lms, f, indent=1)


def with_structures(ict, out, name, nodes):
    """dev_permuted with the truth's inner structures `nodes` appended to its one mesh, as
    a head exported with its eyes or teeth is; the face's vertices keep their indices and
    positions, so dev_permuted's truth scores them (the appended ones have no truth)."""
    doc = base.Doc(truth_path(ict, "permuted"))
    points, tris = [base.face_world(doc)], [base.face_triangles(doc)]
    for node in nodes:
        prim = doc.prim(node)
        m = doc.world(node)
        p = doc.arrays[doc.attrs(prim)["POSITION"]].astype(float)
        tris.append(doc.arrays[prim.indices].reshape(-1, 3).astype(np.int64)
                    + sum(len(x) for x in points))
        points.append(p @ m[:3, :3].T + m[:3, 3])
    path = os.path.join(out, "target_unseen_" + name)
    base.write_target(path + ".glb", np.vstack(points), np.vstack(tris))
    shutil.copyfile(truth_path(ict, "permuted"), path + "_truth.glb")
    shutil.copyfile(landmarks_path(ict, "permuted"), path + "_landmarks.json")


def open_mouth(ict, out, name, weight):
    """dev_permuted sculpted with its mouth open: the truth's own `jawOpen` shape at
    `weight` added to its skin (ICT's expressions are that identity's), its muscle sheets
    moved with the skin vertex each lies under, its lower teeth
    turned with the jaw, weight x the source hinge's 25.33 degrees about +X through the
    truth's Jaw joint; the landmarks at their vertices' new places. The skin's shape deltas
    and the jaw hinge's place stay the truth's (the deltas of a mouth-open neutral are not
    defined by ICT; ict_eval's shape figure is not meaningful here, corr and inner are).
    Not dev_decimated: its decimation fused the lips (a contact-line vertex has neighbours
    on both lips), so opening it by its vertices' deltas stretches a sheet across the mouth
    and leaves its inner-lip landmarks no vertex of their own lip to move with (tried: the
    stage read 0.18-0.28 of the 0.5 built in)."""
    doc = base.Doc(truth_path(ict, "permuted"))
    lms = base.load_landmarks(landmarks_path(ict, "permuted"))
    face = doc.prim("Face")
    names = doc.g.meshes[doc.node("Face").mesh].extras["targetNames"]
    target = face.targets[names.index("jawOpen")]
    delta = target["POSITION"] if isinstance(target, dict) else target.POSITION
    pos = doc.attrs(face)["POSITION"]
    before = base.face_world(doc)
    skin_depth = 0.004 * np.cbrt(abs(np.linalg.det(doc.world("Face")[:3, :3])))
    under_skin = cKDTree(before - skin_depth * base.vertex_normals(before, base.face_triangles(doc)))
    doc.arrays[pos] = doc.arrays[pos].astype(float) + weight * doc.arrays[delta].astype(float)
    p = base.face_world(doc)
    # A muscle sheet is its skin's triangles 4 mm in: each vertex moves with its skin vertex.
    for node in MUSCLES:
        muscle = doc.attrs(doc.prim(node))["POSITION"]
        m = doc.world(node)
        world = doc.arrays[muscle].astype(float) @ m[:3, :3].T + m[:3, 3]
        skin_vertex = under_skin.query(world)[1]
        world += p[skin_vertex] - before[skin_vertex]
        doc.arrays[muscle] = (world - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
    for lm in lms["landmarks"]:
        lm["position"] = [float(x) for x in p[lm["vertex"]]]
    hinge = doc.world("Jaw")[:3, 3]
    turn = base.rotation((1.0, 0.0, 0.0), weight * JAW_OPEN_DEGREES)
    teeth = doc.attrs(doc.prim("TeethLower"))["POSITION"]
    m = doc.world("TeethLower")
    world = doc.arrays[teeth].astype(float) @ m[:3, :3].T + m[:3, 3]
    turned = (world - hinge) @ turn.T + hinge
    doc.arrays[teeth] = (turned - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
    base.save_set(out, name, doc, lms, {"derived": "dev_permuted with jawOpen x%g in its neutral"
                                        " (lower teeth turned %.1f degrees)"
                                        % (weight, weight * JAW_OPEN_DEGREES)})


# The source rig's hinge: jawOpen turns the lower teeth 25.33 degrees about +X (ICT README).
JAW_OPEN_DEGREES = 25.33


EYES = ["Eyeball_L", "Eyeball_R"]
MOUTH = ["TeethUpper", "TeethLower", "GumsTongue"]
MUSCLES = ["Muscle_Zygomaticus_L", "Muscle_Zygomaticus_R", "Muscle_Frontalis",
           "Muscle_OrbicularisOris"]

NO_BROWS_OR_EARS = {"eye_r_0", "eye_r_3", "eye_l_0", "eye_l_3", "nose_base_2", "nose_bridge_0",
                    "lip_outer_00", "lip_outer_06", "lip_outer_03", "lip_outer_09", "jaw_08",
                    "jaw_04"}
TEN_WITH_JAW_ENDS = {"eye_r_0", "eye_r_3", "eye_l_0", "eye_l_3", "nose_base_2", "lip_outer_00",
                     "lip_outer_06", "jaw_08", "jaw_00", "jaw_16"}
EIGHT = {"eye_r_0", "eye_l_3", "nose_bridge_3", "lip_outer_00", "lip_outer_06", "jaw_08",
         "jaw_00", "jaw_16"}

BUILDERS = {
    "noisy_perm015": lambda i, o: noisy(i, o, "noisy_perm015", "permuted", 0.00015, 9),
    "noisy_perm05": lambda i, o: noisy(i, o, "noisy_perm05", "permuted", 0.0005, 10),
    "noisy_perm10": lambda i, o: noisy(i, o, "noisy_perm10", "permuted", 0.001, 8),
    "noisy_dec03": lambda i, o: noisy(i, o, "noisy_dec03", "decimated", 0.0003, 12),
    "noisy_dec06": lambda i, o: noisy(i, o, "noisy_dec06", "decimated", 0.0006, 7),
    "dense_noisy": dense_noisy,
    "full_scan": full_scan,
    "upside_in": lambda i, o: posed(i, o, "upside_in", "units", [((0, 1, 0), 90), ((1, 0, 0), 170)],
                                    1 / 2.54, "in", [3.0, -2.0, 10.0]),
    "oblique_sparse_nounits": lambda i, o: posed(i, o, "oblique_sparse_nounits", "sparse",
                                                 [((0, 0, 1), -30), ((0, 1, 0), 60)], 100.0,
                                                 None, [5.0, 5.0, -50.0]),
    "cropped_hard": lambda i, o: cropped(i, o, "cropped_hard", "permuted", 0.0, 0.01),
    "cropped_units": lambda i, o: cropped(i, o, "cropped_units", "units", 0.01, 0.02),
    "holed_dec": lambda i, o: base.holed(i, o, "holed_dec", "decimated"),
    "dec_other12": lambda i, o: landmark_subset(i, o, "dec_other12", "decimated", NO_BROWS_OR_EARS),
    "units_10": lambda i, o: landmark_subset(i, o, "units_10", "units", TEN_WITH_JAW_ENDS),
    "car25": lambda i, o: base.caricature12(i, o, "car25", 2.5),
    "car2_other12": lambda i, o: base.caricature12(i, o, "car2_other12", 2.0, NO_BROWS_OR_EARS),
    "car15_8": lambda i, o: base.caricature12(i, o, "car15_8", 1.5, EIGHT),
    "remesh3": lambda i, o: base.remeshed(i, o, "remesh3", 0.003),
    "remesh6": lambda i, o: base.remeshed(i, o, "remesh6", 0.006),
    "lm_permuted_15": lambda i, o: clicked_off(i, o, "lm_permuted_15", "permuted", 0.0015, 31),
    "lm_permuted_30": lambda i, o: clicked_off(i, o, "lm_permuted_30", "permuted", 0.003, 33),
    "lm_decimated_15": lambda i, o: clicked_off(i, o, "lm_decimated_15", "decimated", 0.0015, 32),
    "eyes_in": lambda i, o: with_structures(i, o, "eyes_in", EYES),
    "mouth_in": lambda i, o: with_structures(i, o, "mouth_in", MOUTH),
    "all_in": lambda i, o: with_structures(i, o, "all_in", EYES + MOUTH),
    "open_mouth3": lambda i, o: open_mouth(i, o, "open_mouth3", 0.3),
    "open_mouth6": lambda i, o: open_mouth(i, o, "open_mouth6", 0.6),
    "open_mouth10": lambda i, o: open_mouth(i, o, "open_mouth10", 1.0),
    "neck_long4": lambda i, o: extended(i, o, "neck_long4", 0.04, 0.0),
    "neck_long10": lambda i, o: extended(i, o, "neck_long10", 0.10, 0.0),
    "bust": lambda i, o: extended(i, o, "bust", 0.12, 1.0),
    "anti_perm": lambda i, o: blended_identity(i, o, "anti_perm", -1.0, 0.0),
    "blend_pu": lambda i, o: blended_identity(i, o, "blend_pu", 0.7, 0.7),
    "blend_p_minus_u": lambda i, o: blended_identity(i, o, "blend_p_minus_u", 1.0, -1.0),
    "blend_pu12": lambda i, o: blended_identity(i, o, "blend_pu12", 0.7, 0.7,
                                                base.CARICATURE12_LANDMARKS),
}


if __name__ == "__main__":
    sys.exit(base.main(sys.argv, BUILDERS, __doc__))
