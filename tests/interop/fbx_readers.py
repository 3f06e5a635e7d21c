"""Third-party FBX readers as the tests run them: the Autodesk FBX SDK (through FBX2glTF) and ufbx.

* **FBX SDK 2019.2**, statically linked in FBX2glTF 0.9.7 (npm ``fbx2gltf``, pinned in
  tests/tools/package.json; its Linux binary ships without the executable bit, which
  :func:`fbx2gltf_binary` sets). The SDK reads the FBX, FBX2glTF writes what the SDK's scene holds
  as glTF (metres, skin, morph targets, the take baked at 24/30/60 fps), and the project's own glTF
  evaluation (``tests/gltf_reader.py``) poses it.
* **ufbx** (pip ``ufbx``; the loader of Godot and many engines) in strict mode: its own evaluation
  of the take, blend shapes and skinning (``evaluate_scene(..., evaluate_skinning=True)``).
"""
from __future__ import annotations

import os
import re
import stat
import subprocess
from pathlib import Path
from typing import Sequence

import numpy as np

TOOLS = Path(__file__).resolve().parents[1] / "tools"
FBX2GLTF = TOOLS / "node_modules" / "fbx2gltf" / "bin" / "Linux" / "FBX2glTF"
INSTALL_HINT = "npm ci --prefix tests/tools"
BAKE_RATES = {24.0: "bake24", 30.0: "bake30", 60.0: "bake60"}


class ReaderUnavailable(RuntimeError):
    """A reader the interop tests need is not installed (the message says how to install it)."""


def fbx2gltf_binary() -> Path:
    """FBX2glTF's Linux binary, made executable (npm unpacks it without the x bit)."""
    if not FBX2GLTF.is_file():
        raise ReaderUnavailable(f"{FBX2GLTF} missing: run `{INSTALL_HINT}`")
    mode = FBX2GLTF.stat().st_mode
    if not mode & stat.S_IXUSR:
        os.chmod(FBX2GLTF, mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return FBX2GLTF


def fbx_sdk_version() -> str:
    """``FBX2glTF 0.9.7 (FBX SDK 2019.2)``: the converter's version and the SDK it links."""
    done = subprocess.run([str(fbx2gltf_binary()), "--version"], capture_output=True, text=True, timeout=60)
    m = re.search(r"(\d+\.\d+\.\d+)", done.stdout + done.stderr)
    return f"FBX2glTF {m.group(1) if m else '?'} (FBX SDK 2019.2)"


def fbx_sdk_to_glb(fbx: Path, out_dir: Path, fps: float) -> tuple[Path, str]:
    """Convert ``fbx`` with the FBX SDK (FBX2glTF, the take baked at ``fps``); (GLB path, its log)."""
    rate = BAKE_RATES.get(float(fps))
    if rate is None:
        raise ValueError(f"FBX2glTF bakes at 24, 30 or 60 fps only, not {fps}")
    out = out_dir / fbx.stem
    done = subprocess.run([str(fbx2gltf_binary()), "--binary", "--anim-framerate", rate, "-i", str(fbx), "-o", str(out)],
                          capture_output=True, text=True, timeout=300)
    glb = out.with_suffix(".glb")
    if done.returncode != 0 or not glb.is_file():
        raise RuntimeError(f"FBX2glTF failed on {fbx} (exit {done.returncode}):\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    return glb, done.stdout + done.stderr


def ufbx_version() -> str:
    from importlib.metadata import version

    return f"ufbx {version('ufbx')}"


def ufbx_pose(path: Path, times: Sequence[float]) -> tuple[list[np.ndarray], dict]:
    """ufbx's skinned + morphed control points (file units, FBX vertex order) at each time, and facts
    about the scene (warnings, units, take span, counts). Strict mode: any oddity is an error."""
    import ufbx

    scene = ufbx.load_file(str(path), strict=True)
    try:
        frames = []
        for t in times:
            ev = ufbx.evaluate_scene(scene, scene.anim, float(t), evaluate_skinning=True)
            try:
                frames.append(np.array(ev.meshes[0].skinned_position.values, np.float64))
            finally:
                ev.free()  # free explicitly, evaluated scene first: ufbx 0.0.5 crashes if the GC frees the parent first
        facts = {"warnings": len(scene.metadata.warnings), "unit_meters": scene.settings.unit_meters,
                 "meshes": len(scene.meshes), "blend_channels": len(scene.blend_channels),
                 "clusters": len(scene.skin_clusters),
                 "takes": [(s.name, s.time_begin, s.time_end) for s in scene.anim_stacks]}
    finally:
        scene.free()
    return frames, facts
