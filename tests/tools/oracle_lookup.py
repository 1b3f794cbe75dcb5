#!/usr/bin/env python3
"""The floor a closest-point lookup leaves on a target whose truth correspondence is the
source's own vertex order (dev_permuted and the targets derived from it by moving its
vertices, such as unseen_noisy).

usage: oracle_lookup.py ICT_DIR TARGET_TRUTH.glb [STEPS:LAMBDA ...]

The "truth skin" is the source topology placed at dev_permuted's true positions (the
perfect dense correspondence). Every vertex of the given truth file is looked up by its
closest point on that skin, as rigtransfer's correspondence stage does on its stuck skin,
and the source's shape deltas are interpolated there (dev_permuted is in the source's
frame and scale, so no turn or scale is applied). Printed: the correspondence error (mm)
and shape_rel (as ../shared/eval/ict_eval.py defines it) of that lookup, raw and after
each requested amount of umbrella smoothing over the target (default 1:0.25 2:0.5).
On a noisy copy the error left is the noise's part along the surface, which no lookup
by position can undo.
"""
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import make_unseen_targets as m  # noqa: E402


def shape_rel(pred, true):
    rel = []
    for name, t in true.items():
        norm = np.sqrt((t * t).sum())
        if norm > 0:
            rel.append(np.sqrt(((pred[name] - t) ** 2).sum()) / norm)
    return float(np.mean(rel))


def umbrella(field, neighbours, steps, lam):
    for _ in range(steps):
        mean = np.array([field[n].mean(0) if len(n) else field[i] for i, n in enumerate(neighbours)])
        field = field + lam * (mean - field)
    return field


def main(argv):
    if len(argv) < 3:
        sys.stderr.write(__doc__)
        return 2
    ict, truth_path = argv[1], argv[2]
    amounts = [tuple(float(x) for x in a.split(":")) for a in argv[3:]] or [(1, 0.25), (2, 0.5)]
    source = m.Doc(os.path.join(ict, "source_rig.glb"))
    permuted = m.Doc(os.path.join(ict, "target_dev_permuted_truth.glb"))
    target = m.Doc(truth_path)

    src_pos, src_tri = m.face_world(source), m.face_triangles(source)
    deltas = morphs(source)
    perm_pos = m.face_world(permuted)
    perm_src = true_source_points(permuted)
    from scipy.spatial import cKDTree
    dist, src_of = cKDTree(src_pos).query(perm_src)
    if dist.max() > 1e-7:
        sys.stderr.write("oracle_lookup: dev_permuted's truth is not the source's vertices\n")
        return 1
    truth_skin = np.zeros_like(src_pos)
    truth_skin[src_of] = perm_pos

    queries, tgt_tri = m.face_world(target), m.face_triangles(target)
    tri, bary, _ = m.closest_on_mesh(queries, truth_skin, src_tri)
    corners = src_tri[tri]
    found = (src_pos[corners] * bary[:, :, None]).sum(1)
    true_src = true_source_points(target)
    corr = np.linalg.norm(found - true_src, axis=1).mean() * 1000.0
    true_deltas = morphs(target)
    pred = {n: (deltas[n][corners] * bary[:, :, None]).sum(1) for n in true_deltas}
    print("corr_mm %.3f  shape_rel %.4f (raw lookup)" % (corr, shape_rel(pred, true_deltas)))

    neighbours = [set() for _ in range(len(queries))]
    for a, b, c in tgt_tri:
        neighbours[a] |= {b, c}
        neighbours[b] |= {a, c}
        neighbours[c] |= {a, b}
    neighbours = [np.array(sorted(n), dtype=np.int64) for n in neighbours]
    for steps, lam in amounts:
        smoothed = {n: umbrella(p, neighbours, int(steps), lam) for n, p in pred.items()}
        print("shape_rel %.4f after %d umbrella steps of %.3g" % (
            shape_rel(smoothed, true_deltas), int(steps), lam))
    return 0


def true_source_points(doc):
    """The truth file's `_SRCPOS`: each vertex's true point on the source."""
    attrs = doc.attrs(doc.prim("Face"))
    return np.asarray(doc.arrays[attrs["_SRCPOS"]], dtype=float)[:, :3]


def morphs(doc):
    """The Face mesh's shape deltas by name, turned into scene space."""
    prim = doc.prim("Face")
    linear = doc.world("Face")[:3, :3]
    extras = doc.g.meshes[doc.node("Face").mesh].extras or {}
    names = extras.get("targetNames") if isinstance(extras, dict) else None
    out = {}
    for k, target in enumerate(prim.targets or []):
        name = names[k] if names and k < len(names) else str(k)
        out[name] = np.asarray(doc.arrays[target["POSITION"]], dtype=float) @ linear.T
    return out


if __name__ == "__main__":
    sys.exit(main(sys.argv))
