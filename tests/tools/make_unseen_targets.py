#!/usr/bin/env python3
"""Builds ICT-style test targets of the kinds rigtransfer has not been tuned on.

The four development targets in ../shared/data/ict are one identity each with a clean,
complete mesh. Studios send worse: scans that cover less than the source, noisy scans,
other units in oblique poses, dense meshes, caricatures with a dozen landmarks. This script
derives such targets, with exact truth files that ../shared/eval/ict_eval.py can score,
from the development truth files, by operations whose effect on the truth is known:

| name | from | operation | truth |
|---|---|---|---|
| `cropped` | dev_decimated | scanner crop: back of the head, the sides behind the ears and the neck cut away | the kept vertices' truth |
| `noisy` | dev_permuted | Gaussian noise, sigma 0.3 mm, on every vertex; normals recomputed | unchanged (noise moves the surface, not the correspondence) |
| `oblique` | dev_decimated | millimetres, rotated 35 deg about X, -25 deg about Y, 10 deg about Z, translated | the whole truth scene under the same similarity |
| `dense` | dev_permuted | one midpoint subdivision (about 45k vertices) | edge midpoints: the average of the two ends (exact: the correspondence is linear on triangles) |
| `caricature12` | dev_permuted | the identity's offset from the mean face (the source) doubled; 12 landmarks | ICT is linear in identity, so skin, teeth, eyes and joints are extrapolated the same way |
| `facemask` | dev_units | a face-only scan: the narrow face area kept (the source's `_REGION` 0), no forehead above the brows' band, ears, head or neck; centimetres, turned 15 deg | the kept vertices' truth |
| `remeshed` | dev_permuted | voxel remesh by vertex clustering (4 mm cells): one vertex per occupied cell, at the cell mean's closest point on the surface; triangles between three different cells | each vertex's closest point (triangle, barycentrics) on the original surface, as for the decimated targets |
| `holed` | dev_permuted | seven holes inside the surface, where a scan loses it: the crown under the hair (60 mm radius), under the chin (15 mm), behind each ear (10 mm), both nostrils (5 mm, their landmarks lost), a glare spot on a cheek (8 mm) | the kept vertices' truth |
| `seams` | dev_permuted | split along UV seams, as a textured asset's exporter writes it: every vertex where four UV islands meet (left/right of the midline, above/below a ring 5 cm up the head) is one copy per island, so the seams are open borders with coincident sides; normals per island | each copy has its vertex's truth |

Usage: make_unseen_targets.py SHARED_ICT_DIR OUT_DIR [NAME ...]

For each NAME it writes OUT_DIR/target_unseen_NAME.glb, ..._landmarks.json and
..._truth.glb. It is deterministic (fixed seeds). It needs numpy, scipy and pygltflib.
"""

import json
import math
import os
import struct
import sys

import numpy as np
import pygltflib

COMPONENT = {
    5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
    5125: np.uint32, 5126: np.float32,
}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


# ------------------------------------------------------------------------- glTF I/O

class Doc:
    """A glTF document whose accessors are decoded to numpy arrays (edited in place and
    re-encoded, one buffer view per accessor, by `save`)."""

    def __init__(self, path):
        self.g = pygltflib.GLTF2().load(path)
        blob = self.g.binary_blob()
        self.arrays = [self._decode(a, blob) for a in self.g.accessors]

    def _decode(self, acc, blob):
        if acc.sparse is not None:
            raise SystemExit("sparse accessors are not supported")
        dtype = COMPONENT[acc.componentType]
        width = WIDTH[acc.type]
        if acc.bufferView is None:
            return np.zeros((acc.count, width), dtype)
        view = self.g.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        item = np.dtype(dtype).itemsize * width
        stride = view.byteStride or item
        raw = np.frombuffer(blob, np.uint8, count=stride * (acc.count - 1) + item, offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, (acc.count, item), (stride, 1))
        return np.ascontiguousarray(rows).view(dtype).reshape(acc.count, width).copy()

    def node(self, name):
        for n in self.g.nodes:
            if n.name == name:
                return n
        raise SystemExit("no node %s" % name)

    def prim(self, name):
        return self.g.meshes[self.node(name).mesh].primitives[0]

    def attrs(self, prim):
        return {k: v for k, v in prim.attributes.__dict__.items() if v is not None}

    def world(self, node_name):
        parent = {}
        for i, n in enumerate(self.g.nodes):
            for c in n.children or []:
                parent[c] = i
        idx = next(i for i, n in enumerate(self.g.nodes) if n.name == node_name)
        m = np.eye(4)
        while idx is not None:
            m = local_matrix(self.g.nodes[idx]) @ m
            idx = parent.get(idx)
        return m

    def save(self, path):
        blob = bytearray()
        views = []
        for i, (acc, arr) in enumerate(zip(self.g.accessors, self.arrays)):
            arr = np.ascontiguousarray(arr.astype(COMPONENT[acc.componentType]))
            while len(blob) % 4:
                blob.append(0)
            offset = len(blob)
            blob.extend(arr.tobytes())
            views.append(pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=arr.nbytes))
            acc.bufferView = i
            acc.byteOffset = 0
            acc.count = len(arr)
            if acc.min is not None or acc.max is not None:
                acc.min = [float(x) for x in arr.min(axis=0)]
                acc.max = [float(x) for x in arr.max(axis=0)]
        for i, prim_acc in enumerate(index_accessors(self.g)):
            views[prim_acc].target = pygltflib.ELEMENT_ARRAY_BUFFER
        self.g.bufferViews = views
        self.g.buffers = [pygltflib.Buffer(byteLength=len(blob))]
        self.g.set_binary_blob(bytes(blob))
        self.g.save_binary(path)


def index_accessors(g):
    return sorted({p.indices for m in g.meshes for p in m.primitives if p.indices is not None})


def local_matrix(node):
    if node.matrix is not None:
        return np.array(node.matrix, float).reshape(4, 4).T
    t = np.array(node.translation or [0, 0, 0], float)
    x, y, z, w = node.rotation or [0, 0, 0, 1]
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    s = np.array(node.scale or [1, 1, 1], float)
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def write_target(path, positions, triangles):
    """A target as the development set has them: one static mesh node `Face` with
    POSITION, NORMAL and uint32 indices."""
    positions = positions.astype(np.float32)
    normals = vertex_normals(positions, triangles).astype(np.float32)
    indices = triangles.astype(np.uint32).reshape(-1)
    blob = positions.tobytes() + normals.tobytes() + indices.tobytes()
    n, nb = len(positions), positions.nbytes
    g = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="rigtransfer make_unseen_targets.py"),
        scene=0,
        scenes=[pygltflib.Scene(nodes=[0])],
        nodes=[pygltflib.Node(name="Face", mesh=0)],
        meshes=[pygltflib.Mesh(name="Face", primitives=[pygltflib.Primitive(
            attributes=pygltflib.Attributes(POSITION=0, NORMAL=1), indices=2)])],
        accessors=[
            pygltflib.Accessor(bufferView=0, componentType=5126, count=n, type="VEC3",
                               min=[float(v) for v in positions.min(0)],
                               max=[float(v) for v in positions.max(0)]),
            pygltflib.Accessor(bufferView=1, componentType=5126, count=n, type="VEC3"),
            pygltflib.Accessor(bufferView=2, componentType=5125, count=len(indices), type="SCALAR"),
        ],
        bufferViews=[
            pygltflib.BufferView(buffer=0, byteOffset=0, byteLength=nb, target=pygltflib.ARRAY_BUFFER),
            pygltflib.BufferView(buffer=0, byteOffset=nb, byteLength=nb, target=pygltflib.ARRAY_BUFFER),
            pygltflib.BufferView(buffer=0, byteOffset=2 * nb, byteLength=indices.nbytes,
                                 target=pygltflib.ELEMENT_ARRAY_BUFFER),
        ],
        buffers=[pygltflib.Buffer(byteLength=len(blob))],
    )
    g.set_binary_blob(blob)
    g.save_binary(path)


def vertex_normals(p, tris):
    """Area-weighted vertex normals (what a scanning tool writes)."""
    fn = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
    n = np.zeros_like(p, dtype=float)
    for k in range(3):
        np.add.at(n, tris[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1)


# --------------------------------------------------------------- resampling the truth

def resample_face(doc, corners, weights, triangles):
    """Replaces the truth's `Face` by new vertices, each a convex combination of old ones:
    vertex i = sum_k weights[i,k] * old[corners[i,k]]. Float attributes and morph deltas
    are interpolated, skin weights densified, interpolated and cut back to the four
    largest, `_REGION` taken from the corner of largest weight (the truth's rule)."""
    prim = doc.prim("Face")
    attrs = doc.attrs(prim)
    n_joints = 0
    if "JOINTS_0" in attrs:
        n_joints = int(doc.arrays[attrs["JOINTS_0"]].max()) + 1
    for name, acc in attrs.items():
        old = doc.arrays[acc]
        if name.startswith("JOINTS_") or name.startswith("WEIGHTS_"):
            continue
        if name == "_REGION":
            best = corners[np.arange(len(corners)), weights.argmax(1)]
            doc.arrays[acc] = old[best]
        else:
            doc.arrays[acc] = np.einsum("ik,ikj->ij", weights, old[corners].astype(float))
        if name == "NORMAL":
            v = doc.arrays[acc]
            doc.arrays[acc] = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    if n_joints:
        dense = np.zeros((len(doc.arrays[attrs["JOINTS_0"]]), n_joints))
        rows = np.arange(len(dense))[:, None]
        np.add.at(dense, (rows, doc.arrays[attrs["JOINTS_0"]].astype(int)),
                  doc.arrays[attrs["WEIGHTS_0"]].astype(float))
        mixed = np.einsum("ik,ikj->ij", weights, dense[corners])
        top = np.argsort(-mixed, axis=1)[:, :4]
        w = np.take_along_axis(mixed, top, 1)
        w /= np.maximum(w.sum(1, keepdims=True), 1e-12)
        doc.arrays[attrs["JOINTS_0"]] = top
        doc.arrays[attrs["WEIGHTS_0"]] = w
    for target in prim.targets or []:
        for acc in target.values() if isinstance(target, dict) else target.__dict__.values():
            if acc is not None:
                doc.arrays[acc] = np.einsum("ik,ikj->ij", weights, doc.arrays[acc][corners].astype(float))
    doc.arrays[prim.indices] = triangles.reshape(-1, 1)


def face_world(doc):
    m = doc.world("Face")
    p = doc.arrays[doc.attrs(doc.prim("Face"))["POSITION"]].astype(float)
    return p @ m[:3, :3].T + m[:3, 3]


def face_triangles(doc):
    return doc.arrays[doc.prim("Face").indices].reshape(-1, 3).astype(np.int64)


def one_hot(keep):
    return keep[:, None].repeat(3, 1), np.tile([1.0, 0.0, 0.0], (len(keep), 1))


def load_landmarks(path):
    with open(path) as f:
        return json.load(f)


def save_set(out_dir, name, doc, landmarks, meta_update):
    meta = doc.g.asset.extras["ict_truth"]
    meta.update(meta_update)
    meta["target"] = "unseen_" + name
    base = os.path.join(out_dir, "target_unseen_" + name)
    write_target(base + ".glb", face_world(doc), face_triangles(doc))
    doc.save(base + "_truth.glb")
    with open(base + "_landmarks.json", "w") as f:
        json.dump(landmarks, f, indent=1)


# ------------------------------------------------------------------------ the targets

def keep_inside(doc, inside):
    """Cuts the truth's Face down to the triangles whose corners are all `inside` (and the
    vertices they use); answers each old vertex's new index, -1 where it was cut away."""
    tris = face_triangles(doc)
    tris = tris[inside[tris].all(1)]
    keep = np.unique(tris)
    new_index = -np.ones(len(inside), np.int64)
    new_index[keep] = np.arange(len(keep))
    resample_face(doc, *one_hot(keep), new_index[tris])
    return new_index


def cropped(ict, out):
    """A front scan: everything behind the ears and below the chin is missing."""
    doc = Doc(os.path.join(ict, "target_dev_decimated_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_decimated_landmarks.json"))
    p = face_world(doc)
    by = {lm["name"]: np.array(lm["position"]) for lm in lms["landmarks"]}
    chin_y = by["jaw_08"][1]
    ear_z = 0.5 * (by["jaw_00"][2] + by["jaw_16"][2])
    inside = (p[:, 2] > ear_z - 0.025) & (p[:, 1] > chin_y - 0.03)
    new_index = keep_inside(doc, inside)
    # A landmark survives when the vertex nearest to it does (the rest were cut away).
    from scipy.spatial import cKDTree
    _, nearest = cKDTree(p).query([lm["position"] for lm in lms["landmarks"]])
    lms["landmarks"] = [lm for lm, v in zip(lms["landmarks"], nearest) if new_index[v] >= 0]
    save_set(out, "cropped", doc, lms, {"derived": "dev_decimated cropped to a front scan: "
                                        "z > ears - 2.5 cm, y > chin - 3 cm"})


def landmark_vertices(p, lms):
    """Each landmark's nearest vertex position, by name."""
    from scipy.spatial import cKDTree
    tree = cKDTree(p)
    return {lm["name"]: p[int(tree.query(lm["position"])[1])] for lm in lms["landmarks"]}


def cut_to(doc, lms, p, inside):
    """Cuts the truth's Face down to the triangles whose corners are all `inside`; a
    landmark survives when the vertex nearest it does (renumbered where it names one)."""
    from scipy.spatial import cKDTree
    new_index = keep_inside(doc, inside)
    _, nearest = cKDTree(p).query([lm["position"] for lm in lms["landmarks"]])
    kept = []
    for lm, v in zip(lms["landmarks"], nearest):
        if new_index[v] >= 0:
            lm = dict(lm)
            if "vertex" in lm:
                lm["vertex"] = int(new_index[lm["vertex"]])
            kept.append(lm)
    lms["landmarks"] = kept


def holed(ict, out, name, src):
    """A scan with the holes a structured-light or photogrammetry scan leaves inside its
    surface: the crown under the hair (60 mm radius), under the chin (15 mm), behind each
    ear (10 mm), both nostrils (5 mm, their landmarks lost) and a glare spot on the right
    cheek (8 mm). Each hole removes the vertices within its radius of a skin vertex."""
    doc = Doc(os.path.join(ict, "target_dev_%s_truth.glb" % src))
    lms = load_landmarks(os.path.join(ict, "target_dev_%s_landmarks.json" % src))
    p = face_world(doc)
    at = landmark_vertices(p, lms)
    up = np.array([0.0, 1.0, 0.0])
    back = np.array([0.0, 0.0, -1.0])
    holes = [
        (p[np.argmax(p[:, 1])], 0.06),
        (at["jaw_08"] - 0.025 * up + 0.02 * back, 0.015),
        (at["jaw_00"] + 0.015 * up + 0.025 * back, 0.010),
        (at["jaw_16"] + 0.015 * up + 0.025 * back, 0.010),
        (at["nose_base_1"], 0.005),
        (at["nose_base_3"], 0.005),
        (0.5 * (at["jaw_03"] + at["nose_base_0"]), 0.008),
    ]
    from scipy.spatial import cKDTree
    tree = cKDTree(p)
    inside = np.ones(len(p), bool)
    for centre, radius in holes:
        on_skin = p[int(tree.query(centre)[1])]
        inside &= np.linalg.norm(p - on_skin, axis=1) > radius
    cut_to(doc, lms, p, inside)
    save_set(out, name, doc, lms, {"derived": "%s with seven scan holes (crown, under the "
                                   "chin, behind the ears, nostrils, a cheek spot)" % src})


def facemask(ict, out):
    """A face-only scan (a structured-light mask): the narrow face area and nothing else."""
    doc = Doc(os.path.join(ict, "target_dev_units_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_units_landmarks.json"))
    region = doc.arrays[doc.attrs(doc.prim("Face"))["_REGION"]].reshape(-1)
    inside = np.rint(region) == 0
    new_index = keep_inside(doc, inside)
    # dev_units names each landmark's vertex: kept landmarks are re-indexed, the rest dropped.
    kept = []
    for lm in lms["landmarks"]:
        v = new_index[lm["vertex"]]
        if v >= 0:
            kept.append(dict(lm, vertex=int(v)))
    lms["landmarks"] = kept
    save_set(out, "facemask", doc, lms, {"derived": "dev_units cropped to the narrow face "
                                         "area (_REGION 0): a face-only scan"})


def seams(ict, out):
    """A textured studio asset: vertices split where UV islands meet, as glTF exporters
    must (one vertex per position *and* UV). Four islands: left/right of the midline and
    above/below a ring 5 cm up the head, so the seams cross the mouth, the nose, the
    forehead and the back of the head. Each island keeps the original index of its first
    corner's vertex; later islands get appended copies."""
    doc = Doc(os.path.join(ict, "target_dev_permuted_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_permuted_landmarks.json"))
    p = face_world(doc)
    tris = face_triangles(doc)
    centre = p[tris].mean(1)
    island = (centre[:, 0] > 0).astype(int) * 2 + (centre[:, 1] > 0.05).astype(int)
    first = -np.ones(len(p), np.int64)
    copies = {}
    origin = list(range(len(p)))
    split = tris.copy()
    for t, corners in enumerate(tris):
        for k, v in enumerate(corners):
            if first[v] < 0:
                first[v] = island[t]
            if first[v] == island[t]:
                continue
            key = (int(v), int(island[t]))
            if key not in copies:
                copies[key] = len(origin)
                origin.append(int(v))
            split[t, k] = copies[key]
    resample_face(doc, *one_hot(np.array(origin)), split)
    # The landmarks' vertices keep their indices (copies are appended).
    save_set(out, "seams", doc, lms, {"derived": "dev_permuted split along UV seams "
                                      "(midline and a ring 5 cm up): %d copies" % len(copies)})


def noisy(ict, out):
    """A scan with 0.3 mm of Gaussian noise on every vertex."""
    doc = Doc(os.path.join(ict, "target_dev_permuted_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_permuted_landmarks.json"))
    rng = np.random.default_rng(2001)
    pos = doc.attrs(doc.prim("Face"))["POSITION"]
    noise = rng.normal(0.0, 0.0003, doc.arrays[pos].shape)
    doc.arrays[pos] = doc.arrays[pos].astype(float) + noise
    p = face_world(doc)
    for lm in lms["landmarks"]:
        lm["position"] = [float(x) for x in p[lm["vertex"]]]
    save_set(out, "noisy", doc, lms, {"derived": "dev_permuted with N(0, 0.3 mm) vertex noise"})


def rotation(axis, degrees):
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    x, y, z = axis
    return np.array([
        [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
        [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
        [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
    ])


def pose_scene(doc, lms, linear, offset):
    """Puts the whole truth scene under one new root node x -> linear x + offset, and the
    landmarks with it."""
    m = np.eye(4)
    m[:3, :3] = linear
    m[:3, 3] = offset
    roots = list(doc.g.scenes[doc.g.scene or 0].nodes)
    doc.g.nodes.append(pygltflib.Node(name="UnseenPose", children=roots,
                                      matrix=[float(v) for v in m.T.reshape(-1)]))
    doc.g.scenes[doc.g.scene or 0].nodes = [len(doc.g.nodes) - 1]
    for lm in lms["landmarks"]:
        lm["position"] = [float(v) for v in m[:3, :3] @ np.array(lm["position"]) + m[:3, 3]]


def oblique(ict, out):
    """Millimetres, in a pose no landmark-free alignment would guess."""
    doc = Doc(os.path.join(ict, "target_dev_decimated_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_decimated_landmarks.json"))
    scale = 1000.0
    r = rotation((0, 0, 1), 10) @ rotation((0, 1, 0), -25) @ rotation((1, 0, 0), 35)
    pose_scene(doc, lms, scale * r, [120.0, -40.0, 300.0])
    lms["units"] = "mm"
    meta = doc.g.asset.extras["ict_truth"]
    save_set(out, "oblique", doc, lms, {
        "scale_to_source": float(meta["scale_to_source"]) / scale,
        "derived": "dev_decimated in mm, rotated 35 deg about X, -25 about Y, 10 about Z"})


def dense(ict, out):
    """One midpoint subdivision: about four times the triangles."""
    doc = Doc(os.path.join(ict, "target_dev_permuted_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_permuted_landmarks.json"))
    tris = face_triangles(doc)
    n = len(face_world(doc))
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), 1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    mid = n + inverse.reshape(3, -1).T  # per triangle: midpoints of edges 01, 12, 20
    a, b, c = tris.T
    m01, m12, m20 = mid.T
    new_tris = np.concatenate([
        np.stack([a, m01, m20], 1), np.stack([m01, b, m12], 1),
        np.stack([m20, m12, c], 1), np.stack([m01, m12, m20], 1)])
    corners = np.concatenate([np.stack([np.arange(n), np.arange(n), np.arange(n)], 1),
                              np.concatenate([unique, unique[:, :1]], 1)])
    weights = np.concatenate([np.tile([1.0, 0, 0], (n, 1)), np.tile([0.5, 0.5, 0], (len(unique), 1))])
    resample_face(doc, corners, weights, new_tris)
    save_set(out, "dense", doc, lms, {"derived": "dev_permuted, one midpoint subdivision"})


CARICATURE12_LANDMARKS = {
    "eye_r_0", "eye_r_3", "eye_l_0", "eye_l_3", "nose_bridge_3", "lip_outer_00",
    "lip_outer_06", "jaw_08", "brow_r_2", "brow_l_2", "jaw_00", "jaw_16"}


def caricature12(ict, out, target_name="caricature12", factor=2.0,
                 keep=CARICATURE12_LANDMARKS):
    """The identity's offset from the mean face doubled, with 12 landmarks (other
    factors and landmark sets for make_stress_targets.py)."""
    def scaled(source_world, permuted_world, _part):
        return source_world + factor * (permuted_world - source_world)

    new_identity(ict, out, target_name, scaled, keep,
                 lambda n: "dev_permuted identity offset from the mean face x%g, %d landmarks"
                           % (factor, n))


def new_identity(ict, out, target_name, identity, keep, describe):
    """dev_permuted's truth with another identity: `identity(source, permuted, part)` maps
    the source's and dev_permuted's world positions of one part ("Face": the skin by
    vertex, where `source` is each vertex's `_SRCPOS`; an inner structure's or a scored
    joint's name) to the new identity's. ICT is linear in identity, so skin, teeth, eyes
    and joints move alike; the shapes' deltas, weights and correspondence stay (the
    shapes are the same deltas on every identity). Keeps the landmarks named in `keep`
    (None: all), at their vertices' new positions."""
    doc = Doc(os.path.join(ict, "target_dev_permuted_truth.glb"))
    src = Doc(os.path.join(ict, "source_rig.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_permuted_landmarks.json"))
    meta = doc.g.asset.extras["ict_truth"]
    # Skin: the truth's _SRCPOS is each target vertex's own source position (same topology).
    face = doc.attrs(doc.prim("Face"))
    p = doc.arrays[face["POSITION"]].astype(float)
    srcpos = doc.arrays[face["_SRCPOS"]].astype(float)
    if np.abs(doc.world("Face") - np.eye(4)).max() > 1e-9:
        raise SystemExit("%s expects the truth's Face at the scene origin" % target_name)
    doc.arrays[face["POSITION"]] = identity(srcpos, p, "Face")
    # Inner structures and muscles: same vertex order as the source's.
    for name in meta["inner_names"]:
        tp = doc.arrays[doc.attrs(doc.prim(name))["POSITION"]].astype(float)
        tw, sw = doc.world(name), src.world(name)
        t_world = tp @ tw[:3, :3].T + tw[:3, 3]
        sp = src.arrays[src.attrs(src.prim(name))["POSITION"]].astype(float)
        s_world = sp @ sw[:3, :3].T + sw[:3, 3]
        new_world = identity(s_world, t_world, name)
        inv = np.linalg.inv(tw)
        doc.arrays[doc.attrs(doc.prim(name))["POSITION"]] = new_world @ inv[:3, :3].T + inv[:3, 3]
    # Joints: moved in world space, written back as local translations.
    for name in meta["joint_names"]:
        node = doc.node(name)
        t_world = doc.world(name)[:3, 3]
        s_world = src.world(name)[:3, 3]
        new_world = identity(s_world, t_world, name)
        parent = next((i for i, n in enumerate(doc.g.nodes)
                       if doc.g.nodes.index(node) in (n.children or [])), None)
        pw = np.eye(4) if parent is None else doc.world(doc.g.nodes[parent].name)
        local = np.linalg.inv(pw) @ np.append(new_world, 1.0)
        if node.matrix is not None:
            mat = np.array(node.matrix, float).reshape(4, 4).T
            mat[:3, 3] = local[:3]
            node.matrix = [float(v) for v in mat.T.reshape(-1)]
        else:
            node.translation = [float(v) for v in local[:3]]
    world = face_world(doc)
    lms["landmarks"] = [{"name": lm["name"], "position": [float(v) for v in world[lm["vertex"]]]}
                        for lm in lms["landmarks"] if keep is None or lm["name"] in keep]
    save_set(out, target_name, doc, lms, {"derived": describe(len(lms["landmarks"]))})


def closest_on_triangles(q, a, b, c):
    """Closest points to q[i] on triangles (a[i], b[i], c[i]) and their barycentrics
    (Ericson, Real-Time Collision Detection 5.1.5), vectorised."""
    ab, ac, ap = b - a, c - a, q - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = q - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = q - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    bary = np.zeros((len(q), 3))
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
    bary[:] = np.stack([1 - v - w, v, w], 1)
    rules = [
        ((d1 <= 0) & (d2 <= 0), lambda: np.stack([np.ones_like(d1), 0 * d1, 0 * d1], 1)),
        ((d3 >= 0) & (d4 <= d3), lambda: np.stack([0 * d1, np.ones_like(d1), 0 * d1], 1)),
        ((d6 >= 0) & (d5 <= d6), lambda: np.stack([0 * d1, 0 * d1, np.ones_like(d1)], 1)),
    ]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    edge_rules = [
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, 0 * d1], 1)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, 0 * d1, t_ac], 1)),
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([0 * d1, 1 - t_bc, t_bc], 1)),
    ]
    done = np.zeros(len(q), bool)
    for mask, value in rules:
        m = mask & ~done
        bary[m] = value()[m]
        done |= m
    for mask, value in edge_rules:
        m = mask & ~done
        bary[m] = value[m]
        done |= m
    point = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return point, bary


def closest_on_mesh(queries, p, tris, k=12):
    """Per query, the triangle, barycentrics and point of the closest point on the mesh,
    searched among the triangles around the k nearest vertices."""
    from scipy.spatial import cKDTree
    incident = [[] for _ in range(len(p))]
    for t, (i, j, l) in enumerate(tris):
        incident[i].append(t)
        incident[j].append(t)
        incident[l].append(t)
    _, near = cKDTree(p).query(queries, k=k)
    best_d = np.full(len(queries), np.inf)
    best_t = np.zeros(len(queries), np.int64)
    best_b = np.zeros((len(queries), 3))
    best_p = np.zeros((len(queries), 3))
    cand = [sorted({t for v in row for t in incident[v]}) for row in near]
    width = max(len(c) for c in cand)
    for slot in range(width):
        t = np.array([c[slot] if slot < len(c) else c[0] for c in cand])
        tri = tris[t]
        point, bary = closest_on_triangles(queries, p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]])
        d = np.linalg.norm(point - queries, axis=1)
        better = d < best_d
        best_d[better], best_t[better] = d[better], t[better]
        best_b[better], best_p[better] = bary[better], point[better]
    return best_t, best_b, best_p


def remesh_face(doc, lms, points, triangles, keep_points=False):
    """Replaces the truth's `Face` (at the scene origin) by a new mesh over the same
    surface: each of `points` takes the attributes of its closest point on the identity's
    skin and, unless `keep_points`, that point's position too. The landmarks (`lms`, with
    vertex indices into the old Face, or positions on it) become positions, as for the
    decimated targets: the closest point on the new surface to the identity's landmark."""
    p, tris = face_world(doc), face_triangles(doc)
    tri_of, bary, _ = closest_on_mesh(points, p, tris)
    resample_face(doc, tris[tri_of], bary, triangles)
    if keep_points:
        doc.arrays[doc.attrs(doc.prim("Face"))["POSITION"]] = points.astype(np.float32)
    # A decimated target's landmarks have no vertex: their positions are already points
    # of the identity's surface.
    true_points = np.array([p[lm["vertex"]] if "vertex" in lm else lm["position"]
                            for lm in lms["landmarks"]])
    _, _, on_surface = closest_on_mesh(true_points, face_world(doc), face_triangles(doc))
    lms["landmarks"] = [{"name": lm["name"], "position": [float(v) for v in q]}
                        for lm, q in zip(lms["landmarks"], on_surface)]


def remeshed(ict, out, target_name="remeshed", cell=0.004):
    """A voxel remesh by vertex clustering: a topology unrelated to the source's (other
    cell sizes for make_stress_targets.py)."""
    doc = Doc(os.path.join(ict, "target_dev_permuted_truth.glb"))
    lms = load_landmarks(os.path.join(ict, "target_dev_permuted_landmarks.json"))
    if np.abs(doc.world("Face") - np.eye(4)).max() > 1e-9:
        raise SystemExit("remeshed expects the truth's Face at the scene origin")
    p = face_world(doc)
    tris = face_triangles(doc)
    keys = np.floor(p / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    means = np.zeros((len(counts), 3))
    np.add.at(means, cluster, p)
    means /= counts[:, None]
    new_tris = cluster[tris]
    distinct = ((new_tris[:, 0] != new_tris[:, 1]) & (new_tris[:, 1] != new_tris[:, 2])
                & (new_tris[:, 0] != new_tris[:, 2]))
    new_tris = new_tris[distinct]
    _, first = np.unique(np.sort(new_tris, 1), axis=0, return_index=True)
    new_tris = new_tris[np.sort(first)]
    used = np.unique(new_tris)
    renumber = -np.ones(len(means), np.int64)
    renumber[used] = np.arange(len(used))
    remesh_face(doc, lms, means[used], renumber[new_tris])
    save_set(out, target_name, doc, lms, {
        "derived": "dev_permuted remeshed by %g mm vertex clustering, vertices on the surface"
                   % (cell * 1000)})


BUILDERS = {"cropped": cropped, "noisy": noisy, "oblique": oblique, "dense": dense,
            "caricature12": caricature12, "remeshed": remeshed, "facemask": facemask,
            "seams": seams, "holed": lambda i, o: holed(i, o, "holed", "permuted")}


def main(argv, builders=None, usage=__doc__):
    """Builds the targets argv names (all of `builders` when none), each by its
    `builder(ict, out)`; make_stress_targets.py passes its own."""
    builders = builders or BUILDERS
    if len(argv) < 3:
        sys.stderr.write(usage)
        return 2
    ict, out = argv[1], argv[2]
    names = argv[3:] or list(builders)
    os.makedirs(out, exist_ok=True)
    for name in names:
        if name not in builders:
            sys.stderr.write("unknown target %s (known: %s)\n" % (name, ", ".join(builders)))
            return 2
        builders[name](ict, out)
        print("wrote target_unseen_%s" % name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
