"""Imports a glTF/GLB file with Blender's own importer and checks what came through.

Usage (Blender 3.4 from Debian, headless):

    blender -b --factory-startup --python-exit-code 2 \
        --python tests/tools/blender_import_check.py -- IN.glb EXPECT.json

EXPECT.json names what the import must produce; every key is optional and an absent or
empty list checks nothing:

    {"armature_bones": ["Neck", "Head", ...],
     "shape_keys": ["jawOpen", ...],
     "actions": ["Talk"],
     "meshes": ["TeethUpper", ...],
     "shape_key_extents": {"jawOpen": 0.0213, ...},
     "bone_turns": {"Eye_L": 1570, ...}}

The checks are:

- ``armature_bones``: one armature object has every named bone.
- ``shape_keys``: the skinned mesh (a mesh object with an Armature modifier, or else one
  parented to an armature) has every named shape key. With several skinned meshes, the
  one with the most matching keys is checked.
- ``actions``: for every clip name, an action exists whose name is the clip name or
  starts with it. Blender's importer names actions "Talk" or "Talk_<object>".
- ``meshes``: a mesh object with that object name exists. Blender's importer gives a
  skinned mesh node an EMPTY of the node's name and names the mesh object "<name>.001",
  so such a Blender rename also counts (listed under "renamed" in the report).
- ``shape_key_extents`` (an object, not a list): on the checked skinned mesh, each named
  shape key's largest vertex offset from the basis, in world space (so in the file's
  scene units whatever axis conversion the importer applies), is the given length within
  0.1 % (and 1e-7). A key that came through as zeros, or with its values at the wrong
  vertices, fails: it checks that Blender decoded the morph data, dense or sparse, and
  not only the names.
- ``bone_turns`` (an object): on the checked skinned mesh, exactly that many vertices
  weigh 1 on the named bone and nothing on any other, and when the bone alone is posed turned by 20°
  they move, rigidly (the distances between them kept within 10⁻⁴ of their reach from
  the bone's head): parts of the mesh bound to the bone (an eyeball modelled in the head
  mesh) turn with it in Blender's own skinning.

Output: one JSON line on stdout that starts with ``{"check": "blender_import_check"``
and holds what was found, what is missing and the exit status. Blender prints its own
lines around it, so callers look for that prefix. Missing items are also listed one per
line on stderr.

Exit status: 0 when everything expected is present, 1 when something is missing, and 2
when the file could not be imported or the arguments or EXPECT.json are unusable.
Blender exits 0 when a script raises, so this script catches everything and ends with
an explicit ``sys.exit(code)``; ``--python-exit-code 2`` also covers a script that
cannot even be compiled.
"""

import json
import os
import sys
import traceback

EXIT_OK = 0
EXIT_MISSING = 1
EXIT_IMPORT_FAILED = 2

EXPECT_KEYS = ("armature_bones", "shape_keys", "actions", "meshes")
EXTENT_KEY = "shape_key_extents"
TURN_KEY = "bone_turns"
EXTENT_TOLERANCE = (1e-3, 1e-7)  # relative, absolute


def emit(report):
    """Prints the one-line JSON report; it is what callers parse."""
    line = {"check": "blender_import_check"}
    line.update(report)
    sys.stdout.write(json.dumps(line, sort_keys=False) + "\n")
    sys.stdout.flush()


def message(err):
    """An exception's text on one line (Blender's operator errors end with a newline)."""
    return " ".join(str(err).split()) or type(err).__name__


def finish(report, code):
    """Prints the report, then leaves Blender with the given exit status."""
    report["exit"] = code
    emit(report)
    sys.stderr.flush()
    sys.exit(code)


def parse_args(argv):
    """Returns (glb_path, expect) from the arguments after Blender's "--"."""
    if "--" not in argv:
        raise ValueError("missing '--' before IN.glb EXPECT.json")
    args = argv[argv.index("--") + 1:]
    if len(args) != 2:
        raise ValueError("expected exactly two arguments after '--': IN.glb EXPECT.json")
    glb_path, expect_path = args
    with open(expect_path, encoding="utf-8") as f:
        expect = json.load(f)
    if not isinstance(expect, dict):
        raise ValueError("%s must hold a JSON object" % expect_path)
    unknown = sorted(set(expect) - set(EXPECT_KEYS) - {EXTENT_KEY, TURN_KEY})
    if unknown:
        raise ValueError("unknown keys in %s: %s (allowed: %s)"
                         % (expect_path, ", ".join(unknown), ", ".join(EXPECT_KEYS)))
    for key in EXPECT_KEYS:
        value = expect.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ValueError("%s: '%s' must be a list of strings" % (expect_path, key))
        expect[key] = value
    extents = expect.get(EXTENT_KEY, {})
    if not isinstance(extents, dict) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in extents.values()):
        raise ValueError("%s: '%s' must map shape key names to numbers"
                         % (expect_path, EXTENT_KEY))
    expect[EXTENT_KEY] = extents
    turns = expect.get(TURN_KEY, {})
    if not isinstance(turns, dict) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in turns.values()):
        raise ValueError("%s: '%s' must map bone names to vertex counts"
                         % (expect_path, TURN_KEY))
    expect[TURN_KEY] = turns
    return glb_path, expect


def import_gltf(bpy, glb_path):
    """Imports the file into an empty scene; raises RuntimeError when Blender refuses it."""
    # The factory startup file has a cube, a camera and a light: start from nothing, so
    # only imported objects are seen.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if not os.path.isfile(glb_path):
        raise RuntimeError("no such file")
    result = bpy.ops.import_scene.gltf(filepath=glb_path)
    if "FINISHED" not in result:
        raise RuntimeError("import_scene.gltf returned %s" % sorted(result))


def skinned_meshes(bpy):
    """Mesh objects deformed by an armature: by modifier first, else by parent."""
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    by_modifier = [o for o in meshes
                   if any(m.type == "ARMATURE" and m.object is not None for m in o.modifiers)]
    if by_modifier:
        return by_modifier
    return [o for o in meshes if o.parent is not None and o.parent.type == "ARMATURE"]


def shape_key_names(obj):
    """The object's shape key names without the reference key ("Basis")."""
    keys = obj.data.shape_keys
    if keys is None:
        return []
    return [k.name for k in keys.key_blocks if k != keys.reference_key]


def shape_key_extents(obj):
    """Each shape key's largest vertex offset from the basis, in world space."""
    import numpy
    keys = obj.data.shape_keys
    if keys is None:
        return {}
    n = len(obj.data.vertices)
    basis = numpy.empty(3 * n)
    keys.reference_key.data.foreach_get("co", basis)
    rotation = numpy.array(obj.matrix_world.to_3x3())
    extents = {}
    for key in keys.key_blocks:
        if key == keys.reference_key:
            continue
        co = numpy.empty(3 * n)
        key.data.foreach_get("co", co)
        offsets = (co - basis).reshape(-1, 3) @ rotation.T
        extents[key.name] = float(numpy.linalg.norm(offsets, axis=1).max()) if n else 0.0
    return extents


def bone_turn(bpy, mesh, bone):
    """Poses `bone` alone turned by 20° and returns (vertices weighing 1 on it alone, how far
    they moved at the most and on average, the largest change of the distance between two
    of them, their largest distance to the bone's head), all in world space; the pose is
    undone."""
    import math
    from mathutils import Euler
    armature = next(m.object for m in mesh.modifiers if m.type == "ARMATURE")
    group = mesh.vertex_groups.get(bone)
    if group is None or bone not in armature.pose.bones:
        return None
    def only_on_bone(vertex):
        weights = [(g.group, g.weight) for g in vertex.groups if g.weight > 1e-6]
        return len(weights) == 1 and weights[0][0] == group.index and weights[0][1] > 1 - 1e-6

    bound = [v.index for v in mesh.data.vertices if only_on_bone(v)]
    rest = [mesh.matrix_world @ mesh.data.vertices[i].co for i in bound]
    pose_bone = armature.pose.bones[bone]
    saved = (pose_bone.rotation_mode, pose_bone.rotation_euler.copy())
    pose_bone.rotation_mode = "XYZ"
    pose_bone.rotation_euler = Euler((math.radians(20.0), 0.0, 0.0), "XYZ")
    bpy.context.view_layer.update()
    evaluated = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
    posed_mesh = evaluated.to_mesh()
    posed = [evaluated.matrix_world @ posed_mesh.vertices[i].co for i in bound]
    evaluated.to_mesh_clear()
    head = armature.matrix_world @ pose_bone.head
    pose_bone.rotation_mode, pose_bone.rotation_euler = saved
    bpy.context.view_layer.update()
    moved = [(p - r).length for p, r in zip(posed, rest)]
    # Rigid: every vertex keeps its distance to a vertex half the list away.
    half = len(bound) // 2
    kept = [abs((posed[i] - posed[i - half]).length - (rest[i] - rest[i - half]).length)
            for i in range(len(bound))]
    reach = max(((r - head).length for r in rest), default=0.0)
    return (len(bound), max(moved, default=0.0), sum(moved) / max(len(moved), 1),
            max(kept, default=0.0), reach)


def is_blender_rename(object_name, name):
    """True when Blender made object_name from name by appending ".NNN" (a name clash)."""
    stem, dot, suffix = object_name.rpartition(".")
    return dot == "." and stem == name and len(suffix) == 3 and suffix.isdigit()


def check(bpy, expect):
    """Compares the imported scene with the expectation; returns (found, missing)."""
    found = {}
    missing = {}

    # Armatures and their bones: the armature that has the most expected bones is checked.
    armatures = {o.name: [b.name for b in o.data.bones]
                 for o in bpy.data.objects if o.type == "ARMATURE"}
    found["armatures"] = armatures
    want = expect["armature_bones"]
    if want:
        best = max(armatures.items(), key=lambda kv: len(set(want) & set(kv[1])),
                   default=(None, []))
        found["armature_checked"] = best[0]
        lacking = [b for b in want if b not in best[1]]
        if best[0] is None:
            missing["armature"] = ["no armature object"]
        if lacking:
            missing["armature_bones"] = lacking

    # Shape keys on the skinned mesh.
    skinned = skinned_meshes(bpy)
    found["skinned_meshes"] = [o.name for o in skinned]
    found["shape_keys"] = {o.name: shape_key_names(o)
                           for o in bpy.data.objects
                           if o.type == "MESH" and o.data.shape_keys is not None}
    want = expect["shape_keys"]
    if want:
        best = max(skinned, key=lambda o: len(set(want) & set(shape_key_names(o))),
                   default=None)
        found["skinned_mesh_checked"] = best.name if best else None
        have = shape_key_names(best) if best else []
        lacking = [k for k in want if k not in have]
        if best is None:
            missing["skinned_mesh"] = ["no mesh object deformed by an armature"]
        if lacking:
            missing["shape_keys"] = lacking

    # Shape key values: the largest offset of each named key.
    want = expect[EXTENT_KEY]
    if want:
        best = max(skinned, key=lambda o: len(set(want) & set(shape_key_names(o))),
                   default=None)
        have = shape_key_extents(best) if best else {}
        found[EXTENT_KEY] = have
        relative, absolute = EXTENT_TOLERANCE
        wrong = ["%s (%s, expected %.9g)" % (k, "absent" if k not in have else "%.9g" % have[k], v)
                 for k, v in sorted(want.items())
                 if k not in have or abs(have[k] - v) > relative * abs(v) + absolute]
        if wrong:
            missing[EXTENT_KEY] = wrong

    # Bones that turn the parts bound to them.
    want = expect[TURN_KEY]
    if want:
        mesh = next((o for o in skinned
                     if any(m.type == "ARMATURE" and m.object is not None for m in o.modifiers)),
                    None)
        turns = {}
        wrong = []
        for bone, count in sorted(want.items()):
            turn = bone_turn(bpy, mesh, bone) if mesh is not None else None
            if turn is None:
                wrong.append("%s (no such bone or vertex group)" % bone)
                continue
            n, largest, mean, kept, reach = turn
            turns[bone] = dict(vertices=n, moved_max=largest, moved_mean=mean,
                               distance_change_max=kept, reach=reach)
            if n != count:
                wrong.append("%s (%d vertices weigh 1 on it alone, expected %d)"
                             % (bone, n, count))
            elif n and (mean <= 0.05 * reach or kept > 1e-4 * reach):
                wrong.append("%s (its vertices moved %.3g on average, the distances between "
                             "them by up to %.3g of %.3g)" % (bone, mean, kept, reach))
        found[TURN_KEY] = turns
        if wrong:
            missing[TURN_KEY] = wrong

    # Actions: Blender names them after the clip, often with "_<object>" appended.
    actions = [a.name for a in bpy.data.actions]
    found["actions"] = actions
    lacking = [c for c in expect["actions"] if not any(a.startswith(c) for a in actions)]
    if lacking:
        missing["actions"] = lacking

    # Mesh objects by object name. Blender's importer gives a skinned mesh node an EMPTY
    # of the node's name and the mesh object the next free name ("Face" -> "Face.001"),
    # so a mesh object named "<name>.NNN" also counts, and is reported under "renamed".
    mesh_objects = [o.name for o in bpy.data.objects if o.type == "MESH"]
    found["meshes"] = mesh_objects
    renamed = {}
    lacking = []
    for name in expect["meshes"]:
        if name in mesh_objects:
            continue
        suffixed = [o for o in mesh_objects if is_blender_rename(o, name)]
        if suffixed:
            renamed[name] = suffixed[0]
        else:
            lacking.append(name)
    if renamed:
        found["renamed"] = renamed
    if lacking:
        missing["meshes"] = lacking

    return found, missing


def main():
    report = {"file": None}
    try:
        glb_path, expect = parse_args(sys.argv)
        report["file"] = glb_path
    except Exception as e:  # Bad arguments or EXPECT.json: nothing can be checked.
        sys.stderr.write("blender_import_check: %s\n" % e)
        report["error"] = "arguments: %s" % e
        finish(report, EXIT_IMPORT_FAILED)

    try:
        # Blender 3.4's glTF importer still uses numpy.bool, which numpy 1.24 removed.
        import numpy
        numpy.bool = bool
        import bpy

        import_gltf(bpy, glb_path)
    except Exception as e:
        sys.stderr.write("blender_import_check: import of %s failed: %s\n" % (glb_path, message(e)))
        traceback.print_exc(file=sys.stderr)
        report["error"] = "import failed: %s" % message(e)
        finish(report, EXIT_IMPORT_FAILED)

    try:
        found, missing = check(bpy, expect)
    except Exception as e:
        sys.stderr.write("blender_import_check: inspecting the scene failed: %s\n" % e)
        traceback.print_exc(file=sys.stderr)
        report["error"] = "inspection failed: %s" % e
        finish(report, EXIT_IMPORT_FAILED)

    report["found"] = found
    report["missing"] = missing
    if missing:
        sys.stderr.write("blender_import_check: %s is missing:\n" % glb_path)
        for kind, names in missing.items():
            sys.stderr.write("  %s: %s\n" % (kind, ", ".join(names)))
        finish(report, EXIT_MISSING)
    finish(report, EXIT_OK)


try:
    main()
except SystemExit:
    raise
except BaseException as e:  # Anything unforeseen still ends with a non-zero status.
    sys.stderr.write("blender_import_check: unexpected error: %r\n" % e)
    traceback.print_exc(file=sys.stderr)
    emit({"file": None, "error": "unexpected: %r" % e, "exit": EXIT_IMPORT_FAILED})
    sys.exit(EXIT_IMPORT_FAILED)
