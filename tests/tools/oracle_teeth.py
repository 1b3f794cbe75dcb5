#!/usr/bin/env python3
"""What the teeth's error is made of: an output's upper and lower teeth against a truth
file's, with the similarity that carries the source teeth taken apart.

usage: oracle_teeth.py ICT_DIR TARGET_TRUTH.glb OUTPUT.glb

The truth's teeth are a similarity of the source's (0.05-0.4 mm residual, see
../shared/data/ict/README.md), and so are rigtransfer's (rigid layers). For each of
`TeethUpper` and `TeethLower` this fits the similarity (Umeyama) from the source teeth
to the truth's and to the output's and prints, in mm at the source's scale (as
../shared/eval/ict_eval.py measures):
- `err`: the output's mean vertex error;
- `scale`: the output's and the truth's scale, and the error with the truth's scale put
  in the output's place (the output's turn and centroid kept);
- `turn`: the angle between the two rotations, and the error with the truth's turn;
- `centroid`: the distance between the centroids, and the error with the truth's
  centroid.
On the ICT targets the centroid holds nearly all of it (docs/accuracy-notes.md, "Where
the error left comes from").
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from oracle_joints import similarity_parts  # noqa: E402

PARTS = ("TeethUpper", "TeethLower")


def part_world(doc, name):
    """The mesh node `name`'s positions in scene space, read as ict_eval reads them
    (an output's morph targets may be sparse accessors)."""
    node = doc.mesh_node(name)
    if node is None:
        raise SystemExit("no mesh node %s" % name)
    return np.asarray(doc.mesh_data(node, want_morphs=False)["world"], dtype=float)


def similarity(p, q):
    """(scale, rotation, centroid of p, centroid of q) of the least-squares p -> q."""
    return similarity_parts(p, q, np.ones(len(p)))


def turn_degrees(rot):
    return float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0))))


def split(source, truth, output, to_mm):
    s_t, r_t, mp, mq_t = similarity(source, truth)
    s_o, r_o, _, mq_o = similarity(source, output)

    def error_of(scale, rot, centre):
        moved = scale * (source - mp) @ rot.T + centre
        return float(np.linalg.norm(moved - truth, axis=1).mean() * to_mm)

    return (
        "err %.2f  scale %.3f/%.3f -> %.2f  turn %.1f deg -> %.2f  centroid %.2f -> %.2f"
        % (
            np.linalg.norm(output - truth, axis=1).mean() * to_mm,
            s_o,
            s_t,
            error_of(s_t, r_o, mq_o),
            turn_degrees(r_o @ r_t.T),
            error_of(s_o, r_t, mq_o),
            np.linalg.norm(mq_o - mq_t) * to_mm,
            error_of(s_o, r_o, mq_t),
        )
    )


def main(argv):
    if len(argv) != 4:
        sys.stderr.write(__doc__)
        return 2
    # ICT_DIR is ../shared/data/ict; the evaluator beside it reads the files.
    sys.path.insert(0, os.path.join(argv[1], "..", "..", "eval"))
    from ict_eval import Gltf

    source = Gltf(os.path.join(argv[1], "source_rig.glb"))
    truth = Gltf(argv[2])
    output = Gltf(argv[3])
    to_mm = float(truth.g.asset.extras["ict_truth"]["scale_to_source"]) * 1000.0
    for part in PARTS:
        s, t, o = (part_world(doc, part) for doc in (source, truth, output))
        if not (len(s) == len(t) == len(o)):
            sys.stderr.write("%s: vertex counts differ (source %d, truth %d, output %d)\n" % (part, len(s), len(t), len(o)))
            return 1
        print("%s  %s" % (part, split(s, t, o, to_mm)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
