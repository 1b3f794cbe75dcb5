#!/usr/bin/env python3
"""How well the skin alone places the eyes: eye-joint error of predictors that are given
the *true* dense correspondence, beside rigtransfer's own output.

usage: oracle_joints.py ICT_DIR TARGET_TRUTH.glb [OUTPUT.glb]

The truth file's `_SRCPOS` gives each target vertex its true point on the source skin,
so the pairs (source point -> target vertex) are the perfect skin correspondence. Two
predictors of the eye joints (the truth's sclera sphere centres) are fitted on it:
- `tps`: a thin-plate spline (biharmonic kernel |r| with an affine part, as the layers
  stage uses) on 1000 farthest-point samples, evaluated at the source's eye joints;
- `local`: the similarity (Umeyama, weights falling smoothly to 0 at R) of the skin
  within R = 20, 30, 45 mm of each source eye joint, applied to it.
Printed per eye, in mm at the source's scale (as ../shared/eval/ict_eval.py measures),
and, given OUTPUT.glb, the output's own eye-joint error beside them. On the ICT targets
both oracles leave 0.7-2.8 mm, more than rigtransfer's output on most: where an
identity's eyeballs sit is not fixed by its skin, so the skin correspondence, however
good, does not fix the eye joints either (see docs/accuracy-notes.md).
"""
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import make_unseen_targets as m  # noqa: E402

EYES = ("Eye_L", "Eye_R")


def joint(doc, name):
    return doc.world(name)[:3, 3]


def output_joints(ict_dir, path):
    """The eye joints of a rigtransfer output, read as ict_eval reads them (its morph
    targets are sparse accessors, which `make_unseen_targets.Doc` does not decode)."""
    sys.path.insert(0, os.path.join(ict_dir, "..", "..", "eval"))
    from ict_eval import Gltf

    doc = Gltf(path)
    world = doc.world_matrices()
    return {e: world[doc.nodes_named(e)[0]][:3, 3] for e in EYES}


def farthest_points(points, k):
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    for _ in range(min(k, len(points)) - 1):
        i = int(dist.argmax())
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return np.array(chosen)


def tps_oracle(src, tgt, at):
    from scipy.interpolate import RBFInterpolator
    k = farthest_points(src, 1000)
    return RBFInterpolator(src[k], tgt[k], kernel="linear", degree=1, smoothing=1e-6)(at)


def similarity_parts(p, q, w):
    """(scale, rotation, weighted centroid of p, of q) of the weighted least-squares
    similarity p -> q (Umeyama)."""
    w = w / w.sum()
    mp, mq = w @ p, w @ q
    x, y = p - mp, q - mq
    u, s, vt = np.linalg.svd((y * w[:, None]).T @ x)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = (s * np.diag(d)).sum() / (w * (x * x).sum(1)).sum()
    return scale, rot, mp, mq


def similarity(p, q, w):
    scale, rot, mp, mq = similarity_parts(p, q, w)
    return lambda a: scale * rot @ a + mq - scale * rot @ mp


def local_oracle(src, tgt, at, radius):
    d = np.linalg.norm(src - at, axis=1)
    near = d < radius
    if near.sum() < 10:
        return None
    w = (1.0 - (d[near] / radius) ** 2) ** 2
    return similarity(src[near], tgt[near], w)(at)


def main(argv):
    if len(argv) < 3:
        sys.stderr.write(__doc__)
        return 2
    source = m.Doc(os.path.join(argv[1], "source_rig.glb"))
    truth = m.Doc(argv[2])
    output = output_joints(argv[1], argv[3]) if len(argv) > 3 else None
    meta = truth.g.asset.extras["ict_truth"]
    to_mm = float(meta["scale_to_source"]) * 1000.0
    attrs = truth.attrs(truth.prim("Face"))
    src_points = np.asarray(truth.arrays[attrs["_SRCPOS"]], dtype=float)[:, :3]
    tgt_points = m.face_world(truth)
    at = np.array([joint(source, e) for e in EYES])
    rows = {e: [] for e in EYES}
    for e, p in zip(EYES, tps_oracle(src_points, tgt_points, at)):
        rows[e].append("tps %.3f" % (np.linalg.norm(p - joint(truth, e)) * to_mm))
    for radius_mm in (20, 30, 45):
        for e, a in zip(EYES, at):
            p = local_oracle(src_points, tgt_points, a, radius_mm / 1000.0)
            err = "n/a" if p is None else "%.3f" % (np.linalg.norm(p - joint(truth, e)) * to_mm)
            rows[e].append("local%d %s" % (radius_mm, err))
    if output is not None:
        for e in EYES:
            rows[e].append("output %.3f" % (np.linalg.norm(output[e] - joint(truth, e)) * to_mm))
    for e in EYES:
        print("%s  %s" % (e, "  ".join(rows[e])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
