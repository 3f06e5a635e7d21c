"""Runs inside Blender's Python (``bpy``): build a small animated, skinned, shape-keyed rig, export
it with ``export_scene.fbx`` (default options, as a user would) and dump Blender's own evaluation.

    python blender_fbx_rig.py OUT.fbx OUT.npz [--frames 1,5,10,15,20]

The rig: an armature object (moved and turned, so object transforms matter) with a chain
root → mid → tip and a rolled side branch off ``mid``; a tube mesh parented to it with an Armature
modifier, weights of up to three bones per vertex (some deliberately not summing to 1), two shape
keys whose slider ranges are widened and whose keyed values leave [0, 1]; keys on a bone location,
a quaternion bone rotation, an Euler (XYZ) bone rotation, a bone scale and both shape-key values.
Scene at 24 fps. ``OUT.npz`` holds, per frame ``f``: ``mesh@f`` the depsgraph-evaluated vertices
in world space (Blender units = metres, Z up), ``head@f``/``tail@f`` the pose bones' world
heads/tails (bone order in ``_meta``), and ``_meta`` (JSON: names, shape-key values per frame,
fps, unit settings, Blender version).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import bpy  # type: ignore[import-not-found]  # first: bmesh and mathutils come with it
import bmesh  # type: ignore[import-not-found]
import numpy as np
from mathutils import Euler, Quaternion, Vector  # type: ignore[import-not-found]

BONES = {  # name: (head, tail, parent, roll in degrees)
    "root": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.6), None, 0.0),
    "mid": ((0.0, 0.0, 0.6), (0.0, 0.0, 1.3), "root", 0.0),
    "tip": ((0.0, 0.0, 1.3), (0.0, 0.0, 2.0), "mid", 0.0),
    "side": ((0.0, 0.0, 0.9), (0.4, 0.05, 1.1), "mid", 30.0),
}


def build() -> tuple[bpy.types.Object, bpy.types.Object]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 20

    arm_data = bpy.data.armatures.new("RigData")
    rig = bpy.data.objects.new("Rig", arm_data)
    scene.collection.objects.link(rig)
    rig.location = (0.3, -0.2, 0.1)
    rig.rotation_euler = (0.0, 0.0, math.radians(10.0))
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    for name, (head, tail, parent, roll) in BONES.items():
        eb = arm_data.edit_bones.new(name)
        eb.head, eb.tail, eb.roll = head, tail, math.radians(roll)
        if parent:
            eb.parent = arm_data.edit_bones[parent]
            eb.use_connect = tuple(eb.head) == tuple(arm_data.edit_bones[parent].tail)
    bpy.ops.object.mode_set(mode="OBJECT")

    bm = bmesh.new()
    rings, segs = 11, 10
    for r in range(rings):
        z = 2.0 * r / (rings - 1)
        radius = 0.18 + 0.04 * math.sin(math.pi * z / 2.0)
        for s in range(segs):
            a = 2 * math.pi * s / segs
            bm.verts.new((radius * math.cos(a), radius * math.sin(a), z))
    bm.verts.ensure_lookup_table()
    for r in range(rings - 1):
        for s in range(segs):
            a, b = r * segs + s, r * segs + (s + 1) % segs
            bm.faces.new([bm.verts[a], bm.verts[b], bm.verts[b + segs], bm.verts[a + segs]])
    bm.faces.new([bm.verts[s] for s in reversed(range(segs))])
    top = (rings - 1) * segs
    bm.faces.new([bm.verts[top + s] for s in range(segs)])
    me = bpy.data.meshes.new("TubeMesh")
    bm.to_mesh(me)
    bm.free()
    tube = bpy.data.objects.new("Tube", me)
    scene.collection.objects.link(tube)
    tube.parent = rig
    tube.matrix_parent_inverse = rig.matrix_world.inverted()
    mod = tube.modifiers.new("Armature", "ARMATURE")
    mod.object = rig

    groups = {n: tube.vertex_groups.new(name=n) for n in BONES}
    for v in me.vertices:
        x, y, z = v.co
        # linear blends along the chain, plus a side influence on the +x flank of the middle
        w_root = max(0.0, min(1.0, (0.9 - z) / 0.6))
        w_tip = max(0.0, min(1.0, (z - 1.0) / 0.6))
        w_mid = max(0.0, 1.0 - w_root - w_tip)
        w_side = 0.35 * max(0.0, x / 0.2) * max(0.0, 1.0 - abs(z - 1.0) / 0.4)
        scale = 1.0 if v.index % 3 else 0.8  # every third vertex's weights sum to 0.8: Blender normalises
        for name, w in (("root", w_root), ("mid", w_mid), ("tip", w_tip), ("side", w_side)):
            if w > 0:
                groups[name].add([v.index], w * scale, "REPLACE")

    tube.shape_key_add(name="Basis")
    bulge = tube.shape_key_add(name="Bulge", from_mix=False)
    twist = tube.shape_key_add(name="Twist", from_mix=False)
    for i, v in enumerate(me.vertices):
        x, y, z = v.co
        f = math.exp(-((z - 1.0) / 0.35) ** 2)
        bulge.data[i].co = Vector((x * (1 + 0.6 * f), y * (1 + 0.6 * f), z))
        a = 0.5 * z
        twist.data[i].co = Vector((x * math.cos(a) - y * math.sin(a), x * math.sin(a) + y * math.cos(a), z + 0.05 * z))
    bulge.slider_min, bulge.slider_max = -1.0, 1.0
    twist.slider_min, twist.slider_max = 0.0, 2.0
    for frame, bv, tv in ((1, 0.0, 0.0), (8, 1.0, 0.6), (14, -0.5, 1.5), (20, 0.4, 0.3)):
        bulge.value, twist.value = bv, tv
        bulge.keyframe_insert("value", frame=frame)
        twist.keyframe_insert("value", frame=frame)

    pb = rig.pose.bones
    pb["tip"].rotation_mode = "XYZ"
    keys = [  # frame, root location, mid quaternion (axis, deg), tip euler (deg), side scale
        (1, (0.0, 0.0, 0.0), ((1, 0, 0), 0.0), (0, 0, 0), 1.0),
        (7, (0.05, 0.1, 0.0), ((1, 0.3, 0), 35.0), (10, 0, 25), 1.2),
        (13, (0.1, -0.05, 0.08), ((0.2, 1, 0.1), -40.0), (-30, 15, 0), 0.9),
        (20, (-0.05, 0.0, 0.02), ((0, 0.4, 1), 60.0), (5, -20, 40), 1.3),
    ]
    for frame, loc, (axis, deg), eul, sc in keys:
        pb["root"].location = loc
        pb["root"].keyframe_insert("location", frame=frame)
        pb["mid"].rotation_quaternion = Quaternion(Vector(axis).normalized(), math.radians(deg))
        pb["mid"].keyframe_insert("rotation_quaternion", frame=frame)
        pb["tip"].rotation_euler = Euler([math.radians(a) for a in eul], "XYZ")
        pb["tip"].keyframe_insert("rotation_euler", frame=frame)
        pb["side"].scale = (sc, sc, sc)
        pb["side"].keyframe_insert("scale", frame=frame)
    return rig, tube


def dump(rig: bpy.types.Object, tube: bpy.types.Object, frames: list[int]) -> dict[str, np.ndarray]:
    scene = bpy.context.scene
    out: dict[str, np.ndarray] = {}
    keys = {}
    for f in frames:
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = tube.evaluated_get(dg)
        m = ev.to_mesh()
        co = np.empty(len(m.vertices) * 3)
        m.vertices.foreach_get("co", co)
        M = np.array(ev.matrix_world)
        out[f"mesh@{f}"] = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
        ev.to_mesh_clear()
        A = rig.matrix_world
        out[f"head@{f}"] = np.array([tuple(A @ b.head) for b in rig.pose.bones])
        out[f"tail@{f}"] = np.array([tuple(A @ b.tail) for b in rig.pose.bones])
        keys[f] = {kb.name: kb.value for kb in tube.data.shape_keys.key_blocks[1:]}
    out["rest"] = np.array([tuple(tube.matrix_world @ v.co) for v in tube.data.vertices])
    meta = {"blender": bpy.app.version_string, "fps": scene.render.fps / scene.render.fps_base,
            "bones": [b.name for b in rig.pose.bones], "shape_keys": keys,
            "unit_system": scene.unit_settings.system, "scale_length": scene.unit_settings.scale_length,
            "frames": frames}
    out["_meta"] = np.array(json.dumps(meta))
    return out


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("fbx")
    ap.add_argument("npz")
    ap.add_argument("--frames", default="1,5,10,15,20")
    args = ap.parse_args(argv)
    rig, tube = build()
    frames = [int(f) for f in args.frames.split(",")]
    data = dump(rig, tube, frames)
    bpy.context.scene.frame_set(1)
    result = bpy.ops.export_scene.fbx(filepath=os.path.abspath(args.fbx))
    if "FINISHED" not in result:
        raise SystemExit(f"FBX export failed: {result}")
    np.savez(args.npz, **data)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
