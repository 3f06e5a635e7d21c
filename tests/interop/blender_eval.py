"""Runs inside Blender's Python (the ``bpy`` module): import a file, dump evaluated meshes.

    python blender_eval.py INPUT OUTPUT.npz --frames 0,1,2 [--fps 30]

Imports ``.usd[a|c|z]`` with ``wm.usd_import`` or ``.glb``/``.gltf`` with ``import_scene.gltf``,
then for every frame writes each mesh object's depsgraph-evaluated vertices in world space
(Blender units, Z up), as ``OUTPUT.npz`` with ``{object}@{frame}`` arrays and a ``_meta`` JSON
string (object names, vertex counts, scene frame range, root transforms, Blender version).

Blender clamps shape-key values to each key's slider range, [0, 1] unless the importer widens
it; identity coefficients are signed and may exceed 1, so every key's range is widened to
[-10, 10] after import, the one step a user needs too (see docs/usd.md).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import bpy  # type: ignore[import-not-found]
import numpy as np


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--frames", default="0")
    ap.add_argument("--fps", type=float, default=30.0)
    args = ap.parse_args(argv)
    frames = [int(f) for f in args.frames.split(",")]

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    # Importers map seconds to frames through the scene rate: make it the file's.
    scene.render.fps = int(round(args.fps))
    scene.render.fps_base = scene.render.fps / args.fps
    path = args.input
    low = path.lower()
    if low.endswith((".usda", ".usdc", ".usdz", ".usd")):
        result = bpy.ops.wm.usd_import(filepath=path, set_frame_range=True)
    elif low.endswith((".glb", ".gltf")):
        result = bpy.ops.import_scene.gltf(filepath=path)
    else:
        raise SystemExit(f"unsupported file {path}")
    if "FINISHED" not in result:
        raise SystemExit(f"import of {path} failed: {result}")

    # The glTF importer adds display shapes for bones (an Icosphere): not part of the asset.
    bone_shapes = {pb.custom_shape.name for a in scene.objects if a.type == "ARMATURE"
                   for pb in a.pose.bones if pb.custom_shape is not None}
    meshes = [o for o in scene.objects if o.type == "MESH" and o.name not in bone_shapes]
    for o in meshes:
        keys = o.data.shape_keys
        if keys is not None:
            for kb in keys.key_blocks:
                kb.slider_min, kb.slider_max = -10.0, 10.0

    out: dict[str, np.ndarray] = {}
    for f in frames:
        scene.frame_set(f)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for o in meshes:
            ev = o.evaluated_get(depsgraph)
            mesh = ev.to_mesh()
            co = np.empty(len(mesh.vertices) * 3, np.float64)
            mesh.vertices.foreach_get("co", co)
            M = np.array(ev.matrix_world, dtype=np.float64)
            out[f"{o.name}@{f}"] = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
            ev.to_mesh_clear()
    meta = {
        "blender": bpy.app.version_string,
        "meshes": {o.name: len(o.data.vertices) for o in meshes},
        "shape_keys": {o.name: (len(o.data.shape_keys.key_blocks) - 1 if o.data.shape_keys else 0) for o in meshes},
        "armatures": [o.name for o in scene.objects if o.type == "ARMATURE"],
        "roots": {o.name: [list(r) for r in o.matrix_world] for o in scene.objects if o.parent is None},
        "frame_range": [scene.frame_start, scene.frame_end],
    }
    out["_meta"] = np.array(json.dumps(meta))
    np.savez(args.output, **out)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    # bpy 4.2 as a module can crash while tearing down after a glTF import; the output is
    # complete and closed by now, so leave without the teardown.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
