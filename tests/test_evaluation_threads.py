"""Evaluation gives the same bytes at any BLAS thread count (issue 18): each count in a fresh process."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# One shared identity (folded into the rest shape by a BLAS-sized tensordot), then per-frame identities,
# expressions and correctives (the sparse offset products), at batch 1 and in a batch: every path.
SCRIPT = """
import ctypes, hashlib, warnings
import numpy as np
warnings.simplefilter("ignore")
# the thread count numpy's OpenBLAS really runs with, so the test cannot pass by the variable being ignored
lib = next(l.split()[-1] for l in open("/proc/self/maps") if "openblas" in l.lower() and "numpy" in l)
blas = ctypes.CDLL(lib)
get = next(getattr(blas, n) for n in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                                      "openblas_get_num_threads64_", "openblas_get_num_threads") if hasattr(blas, n))
print(get())
from mhr_cli.assets import load_model
h = hashlib.sha256()
for lod in (1, 2):
    m = load_model(None, lod=lod)
    rng = np.random.default_rng(lod)
    ident, pose, expr = rng.normal(0, 1, (5, 45)), rng.normal(0, 0.4, (5, m.num_parameters)), rng.random((5, 72))
    for posed in (m.evaluate(ident[0], pose), m.evaluate(ident, pose, expr), m.evaluate(ident[1], pose[1], expr[1]),
                  m.evaluate(ident[2], pose[:3], correctives=False)):
        for a in (posed.vertices, posed.state.rotation, posed.state.translation, posed.state.scale):
            h.update(np.ascontiguousarray(a).tobytes())
print(h.hexdigest())
"""


def _digest(threads: int) -> str:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
               MKL_NUM_THREADS=str(threads), PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, cwd=ROOT,
                         check=False)
    assert res.returncode == 0, res.stderr
    used, digest = res.stdout.split()
    assert int(used) == threads, f"numpy's OpenBLAS ran {used} threads, not {threads}"
    return digest


def test_one_and_two_blas_threads_give_the_same_bytes() -> None:
    one, two = _digest(1), _digest(2)
    assert len(one) == 64 and one == two
