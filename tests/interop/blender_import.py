"""Runs inside Blender's Python (``bpy``): import an FBX or BVH file as a user would, dump what Blender made.

    python blender_import.py INPUT OUTPUT.npz --frames 1,5,10

``.fbx`` goes through ``import_scene.fbx``, ``.bvh`` through ``import_anim.bvh``, ``.usd[a|c|z]``
through ``wm.usd_import`` and ``.glb``/``.gltf`` through ``import_scene.gltf``, all with their
DEFAULT options (no slider widening, no fps override: what a user sees after File > Import). For every requested
frame ``f`` the output holds:

* ``mesh:{object}@{f}``: the depsgraph-evaluated vertices of each mesh object, world space;
* ``head:{armature}@{f}`` / ``tail:{armature}@{f}``: the pose bones' world heads and tails, in
  the order of ``_meta["armatures"][armature]["bones"]``;
* ``_meta`` (JSON): Blender version, scene fps (as the importer left it) and frame range, unit
  settings, objects (type, parent, world matrix at the first frame), per mesh its vertex count
  and shape keys (name, slider_min, slider_max, value per frame), per armature its bones (name,
  parent, rest head/tail in armature space), actions (name, fcurve count, frame range, data
  paths), and the importer's report.

Blender units and axes are Blender's: Z up, and whatever scale the importer chose.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import bpy  # type: ignore[import-not-found]
import numpy as np


def import_file(path: str) -> set[str]:
    low = path.lower()
    if low.endswith(".fbx"):
        return bpy.ops.import_scene.fbx(filepath=path)
    if low.endswith(".bvh"):
        return bpy.ops.import_anim.bvh(filepath=path)
    if low.endswith((".usda", ".usdc", ".usdz", ".usd")):
        return bpy.ops.wm.usd_import(filepath=path, set_frame_range=True)
    if low.endswith((".glb", ".gltf")):
        return bpy.ops.import_scene.gltf(filepath=path)
    raise SystemExit(f"unsupported file {path}")


def matrix(m) -> list[list[float]]:  # noqa: ANN001
    return [list(map(float, row)) for row in m]


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--frames", default="1")
    args = ap.parse_args(argv)
    frames = [int(f) for f in args.frames.split(",")]

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    result = import_file(os.path.abspath(args.input))
    if "FINISHED" not in result:
        raise SystemExit(f"import of {args.input} failed: {result}")

    bone_shapes = {pb.custom_shape.name for a in scene.objects if a.type == "ARMATURE"
                   for pb in a.pose.bones if pb.custom_shape is not None}
    meshes = [o for o in scene.objects if o.type == "MESH" and o.name not in bone_shapes]
    armatures = [o for o in scene.objects if o.type == "ARMATURE"]

    out: dict[str, np.ndarray] = {}
    key_values: dict[str, dict[str, list[float]]] = {o.name: {} for o in meshes}
    for f in frames:
        scene.frame_set(f)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for o in meshes:
            ev = o.evaluated_get(depsgraph)
            mesh = ev.to_mesh()
            co = np.empty(len(mesh.vertices) * 3, np.float64)
            mesh.vertices.foreach_get("co", co)
            M = np.array(ev.matrix_world, dtype=np.float64)
            out[f"mesh:{o.name}@{f}"] = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
            ev.to_mesh_clear()
            if o.data.shape_keys is not None:
                for kb in o.data.shape_keys.key_blocks[1:]:
                    key_values[o.name].setdefault(kb.name, []).append(float(kb.value))
        for a in armatures:
            A = a.matrix_world
            out[f"head:{a.name}@{f}"] = np.array([tuple(A @ pb.head) for pb in a.pose.bones], np.float64).reshape(-1, 3)
            out[f"tail:{a.name}@{f}"] = np.array([tuple(A @ pb.tail) for pb in a.pose.bones], np.float64).reshape(-1, 3)
    scene.frame_set(frames[0])

    units = scene.unit_settings
    meta = {
        "blender": bpy.app.version_string,
        "input": os.path.basename(args.input),
        "frames": frames,
        "fps": scene.render.fps / scene.render.fps_base,
        "fps_int": scene.render.fps,
        "fps_base": scene.render.fps_base,
        "frame_range": [scene.frame_start, scene.frame_end],
        "units": {"system": units.system, "scale_length": units.scale_length, "length_unit": units.length_unit},
        "objects": {o.name: {"type": o.type, "parent": o.parent.name if o.parent else None,
                             "matrix_world": matrix(o.matrix_world)} for o in scene.objects},
        "meshes": {o.name: {
            "vertices": len(o.data.vertices),
            "modifiers": [m.type for m in o.modifiers],
            "vertex_groups": len(o.vertex_groups),
            "shape_keys": [{"name": kb.name, "slider_min": kb.slider_min, "slider_max": kb.slider_max,
                            "values": key_values[o.name].get(kb.name, [])}
                           for kb in (o.data.shape_keys.key_blocks[1:] if o.data.shape_keys else [])],
        } for o in meshes},
        "armatures": {a.name: {
            "bones": [pb.name for pb in a.pose.bones],
            "parents": [pb.parent.name if pb.parent else None for pb in a.pose.bones],
            "rest_heads": [list(b.head_local) for b in a.data.bones],
            "rest_tails": [list(b.tail_local) for b in a.data.bones],
        } for a in armatures},
        "actions": [{"name": act.name, "fcurves": len(act.fcurves), "frame_range": list(act.frame_range),
                     "data_paths": sorted({fc.data_path for fc in act.fcurves})} for act in bpy.data.actions],
        "result": sorted(result),
    }
    out["_meta"] = np.array(json.dumps(meta))
    np.savez(args.output, **out)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    # bpy 4.2 as a module can crash while tearing down; the output is complete by now.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
