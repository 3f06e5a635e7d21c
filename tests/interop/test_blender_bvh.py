"""Blender 4.2's BVH importer (default options) on what ``mhr animate`` / ``mhr export --format bvh`` write.

Run: ``python -m pytest -m blender tests/interop/test_blender_bvh.py`` (the bpy venv, see conftest).

A clip made from synthetic per-frame SAM 3D Body estimates (``mhr animate`` → parameters) is written
as BVH on MHR's own skeleton and on Mixamo's, Unity's and SMPL's, each with MHR's rest and a
T-pose rest; Blender imports each file as a user would (File > Import > BVH, defaults) and its pose
bones' heads must be ``mhr eval``'s world joint positions within 0.01 mm at the first frame, a
middle one and the last. Blender's BVH importer keeps the file's units and turns (x, y, z) into
(x, -z, y); BVH frame k is Blender frame k + 1.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.motion_synthetic import noisy_estimates, procedural_walk, write_frames
from mhr_cli.retarget import MAPS

pytestmark = pytest.mark.blender

HERE = Path(__file__).resolve().parent
FRAMES = 40
TOL_CM = 1e-3   # 0.01 mm


def mhr(*args: str, cwd: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)
    assert done.returncode == 0, done.stderr


@pytest.fixture(scope="module")
def clip(default_model, tmp_path_factory) -> tuple[Path, np.ndarray]:  # noqa: ANN001
    root = tmp_path_factory.mktemp("bvh-clip")
    (root / "frames").mkdir()
    truth = procedural_walk(default_model, FRAMES)
    write_frames(root / "frames", noisy_estimates(default_model, truth, spikes=2, flips=1, gap=3))
    mhr("animate", "frames", "--lod", "6", "-o", "walk.npz", cwd=root)
    mhr("eval", "--params", "walk.npz", "--lod", "6", "-o", "eval.npz", cwd=root)
    with np.load(root / "eval.npz") as z:
        return root, z["joints"].astype(np.float64)


def blender_heads(python: Path, path: Path, frames: list[int]) -> tuple[dict[str, np.ndarray], dict]:
    out = path.with_suffix(".blender.npz")
    done = subprocess.run([str(python), str(HERE / "blender_import.py"), str(path), str(out), "--frames",
                           ",".join(str(f + 1) for f in frames)], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, f"Blender could not import {path.name}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    with np.load(out) as z:
        return {k: z[k] for k in z.files if k != "_meta"}, json.loads(str(z["_meta"]))


CASES = [("mhr", "model")] + [(s, r) for s in ("mixamo", "unity", "smpl") for r in ("model", "tpose")]


@pytest.mark.parametrize("skeleton,rest", CASES)
def test_blender_bvh_import_matches_mhr_eval(blender_python: Path, clip, default_model, skeleton: str,
                                             rest: str) -> None:  # noqa: ANN001
    root, joints = clip
    name = f"{skeleton}_{rest}.bvh"
    mhr("export", "--params", "walk.npz", "--lod", "6", "--skeleton", skeleton, "--rest", rest, "-o", name, cwd=root)
    frames = [0, FRAMES // 2, FRAMES - 1]
    arrays, meta = blender_heads(blender_python, root / name, frames)
    (arm,) = meta["armatures"]
    bones = meta["armatures"][arm]["bones"]
    mhr_of = dict(zip(MAPS[skeleton].target_names, MAPS[skeleton].mhr_names)) if skeleton != "mhr" else \
        {n: n for n in default_model.skeleton.names}
    assert sorted(bones) == sorted(mhr_of)
    idx = [default_model.skeleton.index(mhr_of[b]) for b in bones]
    worst = 0.0
    for f in frames:
        got = arrays[f"head:{arm}@{f + 1}"]
        want = joints[f][idx]
        want = np.stack([want[:, 0], -want[:, 2], want[:, 1]], axis=1)      # Y up → Blender's Z up
        worst = max(worst, float(np.abs(got - want).max()))
    print({"case": name, "bones": len(bones), "max_error_mm": round(10 * worst, 5)})
    assert worst < TOL_CM, (name, worst)
    if rest == "tpose":
        # Blender's rest pose is the T-pose: the left upper arm points along +X
        rest_heads = dict(zip(bones, meta["armatures"][arm]["rest_heads"]))
        target = {m: t for t, m in mhr_of.items()}
        d = np.subtract(rest_heads[target["l_lowarm"]], rest_heads[target["l_uparm"]])
        np.testing.assert_allclose(d / np.linalg.norm(d), [1, 0, 0], atol=1e-5)
