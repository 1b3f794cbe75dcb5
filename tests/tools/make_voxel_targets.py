#!/usr/bin/env python3
"""Builds voxel remeshes of the development targets made by Blender's own voxel remesher,
with truths (most of dev_permuted; a few of dev_decimated and dev_sparse, other identities).

make_unseen_targets.py's `remeshed` clusters vertices on a voxel grid, which keeps the
face an open surface. A modelling tool's voxel remesher (Blender's Remesh modifier in
Voxel mode, ZBrush's DynaMesh) needs a closed volume: an open face scan is given a
thickness first (Solidify), and the remesh is then a closed shell, its outer sheet on
the face, an inner sheet the thickness below it, the eye and mouth openings and the neck
cut closed by rounded rims. This script builds such targets with Blender (3.4, run
headless) and derives their truths as make_unseen_targets.py does for `remeshed`: every
target vertex takes the attributes of its closest point on the identity's skin (so an
inner-sheet vertex those of the skin above it). `tests/engine/unseen.rs` guards
voxel_thin4 and voxel_dec_thin4; the others are for measuring, and the README's voxel
table lists what they all gave. Blender's output is sorted (`canonical`), so a target is
the same from run to run up to the last bit of its positions.

| name | Solidify | voxel | what it is |
|---|---|---|---|
| `voxel_shell3` | 6 mm inwards | 3 mm | a closed shell (59,660 vertices) |
| `voxel_outer3` | 6 mm inwards | 3 mm | `voxel_shell3`'s outer sheet alone (faces whose corners lie within 1.5 mm of the skin) |
| `voxel_thin4` | 3 mm inwards | 4 mm | a voxel larger than the shell is thick: 31,030 vertices, rough, creases everywhere |
| `voxel_dec_shell3` | 6 mm inwards | 3 mm | `voxel_shell3` made of dev_decimated's identity |
| `voxel_dec_thin4` | 3 mm inwards | 4 mm | `voxel_thin4` made of dev_decimated's identity |
| `voxel_sparse_shell2` | 4 mm inwards | 2 mm | a finer shell of dev_sparse's identity (its 10 landmarks) |

Usage: make_voxel_targets.py SHARED_ICT_DIR OUT_DIR [NAME ...]

Writes OUT_DIR/target_unseen_NAME.glb, ..._landmarks.json and ..._truth.glb (the names
make_unseen_targets.py uses, so the same scripts run both). Needs numpy, scipy,
pygltflib and Blender (`blender` on PATH, or RIGTRANSFER_BLENDER naming it).
"""

import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import make_unseen_targets as base  # noqa: E402

# Run inside Blender: import the target GLB, solidify it inwards, voxel-remesh it, and save
# the triangulated result's positions (glTF axes: Blender imports Y-up as Z-up) and faces.
BLENDER_SCRIPT = r'''
import sys
import numpy
numpy.bool = bool  # Blender 3.4's glTF importer still uses it; Debian's numpy 1.24 has not
import bmesh
import bpy
src, out, thickness, voxel = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
obj = [o for o in bpy.context.scene.objects if o.type == "MESH"][0]
solid = obj.modifiers.new("solidify", "SOLIDIFY")
solid.thickness = float(thickness)
solid.offset = -1.0
remesh = obj.modifiers.new("remesh", "REMESH")
remesh.mode = "VOXEL"
remesh.voxel_size = float(voxel)
remesh.adaptivity = 0.0
mesh = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
bm = bmesh.new()
bm.from_mesh(mesh)
bmesh.ops.triangulate(bm, faces=bm.faces[:])
world = obj.matrix_world
p = numpy.array([list(world @ v.co) for v in bm.verts])
t = numpy.array([[v.index for v in f.verts] for f in bm.faces])
numpy.savez(out, p=p[:, [0, 2, 1]] * [1.0, 1.0, -1.0], t=t)
'''


def blender():
    exe = os.environ.get("RIGTRANSFER_BLENDER") or shutil.which("blender")
    if not exe:
        raise SystemExit("make_voxel_targets.py needs Blender: put blender on PATH or set RIGTRANSFER_BLENDER")
    return exe


def voxel_remesh(glb, thickness, voxel):
    """Blender's voxel remesh of the target in `glb`: (positions, triangles)."""
    with tempfile.TemporaryDirectory() as tmp:
        script = os.path.join(tmp, "remesh.py")
        out = os.path.join(tmp, "remesh.npz")
        with open(script, "w") as f:
            f.write(BLENDER_SCRIPT)
        exe = blender()
        # Blender's embedded Python takes its standard library from the first python3.11
        # on PATH: its own folder must come first (see README.md here).
        env = dict(os.environ, PATH=os.path.dirname(os.path.realpath(exe)) + os.pathsep + os.environ.get("PATH", ""))
        subprocess.run([exe, "-b", "--factory-startup", "--python-exit-code", "2", "--python", script,
                        "--", glb, out, str(thickness), str(voxel)],
                       check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        data = np.load(out)
        return canonical(data["p"].astype(float), data["t"].astype(np.int64))


def canonical(p, t):
    """The mesh (p, t) with its vertices sorted by position and its triangles by their
    corners (each turned to start at its lowest index, winding kept): Blender's threaded
    remesher writes the same surface in an order that changes from run to run, and the
    transfer's figures change with it (voxel_thin4's corr by 1.6 %)."""
    order = np.lexsort((p[:, 2], p[:, 1], p[:, 0]))
    rank = np.empty(len(p), np.int64)
    rank[order] = np.arange(len(p))
    t = rank[t]
    turn = np.argmin(t, axis=1)
    t = np.stack([t[np.arange(len(t)), (turn + k) % 3] for k in range(3)], axis=1)
    t = t[np.lexsort((t[:, 2], t[:, 1], t[:, 0]))]
    return p[order], t


def outer_sheet(q, t, skin_p, skin_t, within=0.0015):
    """The faces of (q, t) whose corners all lie within `within` of the skin, and the
    vertices they use."""
    _, _, foot = base.closest_on_mesh(q, skin_p, skin_t)
    near = np.linalg.norm(q - foot, axis=1) < within
    kept = t[near[t].all(1)]
    used = np.unique(kept)
    renumber = -np.ones(len(q), np.int64)
    renumber[used] = np.arange(len(used))
    return q[used], renumber[kept]


def save_voxel_target(ict, out, name, thickness, voxel, outer_only=False, dev="permuted"):
    doc = base.Doc(os.path.join(ict, "target_dev_%s_truth.glb" % dev))
    lms = base.load_landmarks(os.path.join(ict, "target_dev_%s_landmarks.json" % dev))
    if np.abs(doc.world("Face") - np.eye(4)).max() > 1e-9:
        raise SystemExit("make_voxel_targets expects the truth's Face at the scene origin")
    p, tris = base.face_world(doc), base.face_triangles(doc)
    q, t = voxel_remesh(os.path.join(ict, "target_dev_%s.glb" % dev), thickness, voxel)
    if outer_only:
        q, t = outer_sheet(q, t, p, tris)
    # The remesh's own positions: its vertices lie off the skin (an inner sheet, rims).
    base.remesh_face(doc, lms, q, t, keep_points=True)
    what = "outer sheet of " if outer_only else ""
    base.save_set(out, name, doc, lms, {
        "derived": "%sdev_%s solidified %g mm inwards and voxel-remeshed at %g mm by Blender"
                   % (what, dev, thickness * 1000, voxel * 1000)})


BUILDERS = {
    "voxel_shell3": lambda i, o: save_voxel_target(i, o, "voxel_shell3", 0.006, 0.003),
    "voxel_outer3": lambda i, o: save_voxel_target(i, o, "voxel_outer3", 0.006, 0.003, True),
    "voxel_thin4": lambda i, o: save_voxel_target(i, o, "voxel_thin4", 0.003, 0.004),
    "voxel_dec_shell3": lambda i, o: save_voxel_target(i, o, "voxel_dec_shell3", 0.006, 0.003,
                                                       dev="decimated"),
    "voxel_dec_thin4": lambda i, o: save_voxel_target(i, o, "voxel_dec_thin4", 0.003, 0.004,
                                                      dev="decimated"),
    "voxel_sparse_shell2": lambda i, o: save_voxel_target(i, o, "voxel_sparse_shell2", 0.004,
                                                          0.002, dev="sparse"),
}


if __name__ == "__main__":
    sys.exit(base.main(sys.argv, BUILDERS, __doc__))
