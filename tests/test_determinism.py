"""Outputs are the same bytes whatever the engine and the BLAS thread count (issue 18).

One small batch on the embedded model's LOD6 (posed OBJ/PLY frames, rigged glTF with and without
the identity baked, USD, FBX, BVH from parameter files of 1, 3 and 70 frames, one identity varying
per frame) and a fit of a folder of targets (an ``.npy`` and an exported ``.obj``) run in fresh
processes: serially with 1, 2 and 4 OpenBLAS threads, with ``--jobs 2`` and with ``--scheduler
local:2`` (a Dask LocalCluster on loopback). Every output file's SHA-256 must agree.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from tests.distributed_helpers import target_vertices, write_params_json

ROOT = Path(__file__).resolve().parents[1]

# Runs the CLI after checking the thread count numpy's OpenBLAS really uses (a variable it ignored
# would make the comparison pass for nothing); OpenBLAS runs at most one thread per core, so on a
# 2-core machine the 4-thread run is a 2-thread one.
SCRIPT = """
import ctypes, os, sys
import numpy  # loads its OpenBLAS
lib = next(l.split()[-1] for l in open("/proc/self/maps") if "openblas" in l.lower() and "numpy" in l)
blas = ctypes.CDLL(lib)
get = next(getattr(blas, n) for n in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                                      "openblas_get_num_threads64_", "openblas_get_num_threads") if hasattr(blas, n))
want = min(int(sys.argv[1]), len(os.sched_getaffinity(0)))   # OpenBLAS caps its pool at the cores
assert get() == want, f"numpy's OpenBLAS runs {get()} threads, not {want}"
from mhr_cli.cli import main
sys.argv = ["mhr"] + sys.argv[2:]
main()
"""


def _mhr(args: list, threads: int = 2) -> None:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
               MKL_NUM_THREADS=str(threads), PYTHONPATH=str(ROOT))
    env.pop("MHR_SCHEDULER", None)
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(threads), *map(str, args)], capture_output=True,
                         text=True, env=env, cwd=ROOT, check=False, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix != ".journal"
            and not p.name.startswith("report")}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:  # noqa: ANN001
    from mhr_cli.assets import load_model

    folder = tmp_path_factory.mktemp("determinism")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(None, lod=6)
    (folder / "params").mkdir()
    for name, frames, seed in (("one", 1, 1), ("three", 3, 2), ("long", 70, 3)):
        write_params_json(model, folder / "params" / f"{name}.json", frames=frames, seed=seed)
    doc = json.loads((folder / "params" / "long.json").read_text())   # an identity that varies per frame
    doc["identity"] = (np.asarray(doc["identity"]) + np.random.default_rng(4).normal(0, 0.3, (70, 45))).tolist()
    (folder / "params" / "vary.json").write_text(json.dumps(doc))
    jobs = []
    for name in ("one", "three", "long", "vary"):
        jobs += [{"params": f"params/{name}.json", "output": f"{name}/f.obj"},
                 {"params": f"params/{name}.json", "output": f"{name}/f.ply"},
                 {"params": f"params/{name}.json", "output": f"{name}/rig.glb", "bake_correctives": True},
                 {"params": f"params/{name}.json", "output": f"{name}/rig.usda"}]
    jobs += [{"params": "params/three.json", "output": "three/baked.glb", "bake_identity": True},
             {"params": "params/three.json", "output": "three/rig.fbx"},
             {"params": "params/long.json", "output": "long/rig.bvh"}]
    (folder / "jobs.json").write_text(json.dumps({"defaults": {"lod": 6}, "jobs": jobs}))
    (folder / "targets").mkdir()
    np.save(folder / "targets" / "walk.npy", target_vertices(model, 2, seed=5))
    _mhr(["export", "--params", folder / "params" / "three.json", "--lod", 6, "--format", "obj",
          "-o", folder / "exported" / "pose.obj"])
    (folder / "exported" / "pose_0001.obj").rename(folder / "targets" / "pose.obj")
    return folder


def _run(inputs: Path, out: Path, threads: int = 2, engine: tuple = ()) -> dict[str, str]:
    _mhr(["export", "--params", inputs / "jobs.json", "-o", out / "export", *engine], threads)
    (out / "fit").mkdir()
    _mhr(["fit", "--vertices", inputs / "targets", "--lod", 6, "-o", out / "fit", *engine], threads)
    return _digests(out)


@pytest.fixture(scope="module")
def serial(inputs, tmp_path_factory) -> dict[str, str]:  # noqa: ANN001
    return _run(inputs, tmp_path_factory.mktemp("serial1"), threads=1)


def test_the_batch_is_big_enough(serial) -> None:  # noqa: ANN001
    frames = [k for k in serial if k.startswith("export/long/f_") and k.endswith(".obj")]
    assert len(frames) == 70                         # across the 64-frame evaluation blocks
    assert {"fit/walk.npz", "fit/pose.npz", "export/three/rig.fbx", "export/long/rig.bvh"} <= set(serial)


@pytest.mark.parametrize("threads", [2, 4])
def test_blas_threads_give_the_same_bytes(inputs, serial, tmp_path, threads) -> None:  # noqa: ANN001
    got = _run(inputs, tmp_path, threads=threads)
    assert got.keys() == serial.keys()
    assert [k for k in serial if got[k] != serial[k]] == []


@pytest.mark.parametrize("engine", [("--jobs", "2"), ("--scheduler", "local:2")], ids=["jobs2", "local2"])
def test_engines_give_the_same_bytes(inputs, serial, tmp_path, engine) -> None:  # noqa: ANN001
    if engine[0] == "--scheduler":
        pytest.importorskip("distributed", reason="the Dask engine needs mhr-cli[distributed]")
    got = _run(inputs, tmp_path, engine=engine)
    assert got.keys() == serial.keys()
    assert [k for k in serial if got[k] != serial[k]] == []
