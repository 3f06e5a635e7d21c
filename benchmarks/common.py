"""Shared pieces of the benchmark scripts: the machine line, medians, MHR-sized correctives."""
from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(os.environ.get("MHR_REFERENCE", ROOT / ".." / "shared" / "reference" / "mhr")).resolve()


def machine() -> str:
    """CPU model, core count and library versions, for the tables."""
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def median_time(fn: Callable[[], object], runs: int, warmup: bool = True) -> float:
    """Median wall time of ``fn`` over ``runs`` calls (after one warm-up call)."""
    if warmup:
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(statistics.median(times))


def real_first_layer() -> sp.csr_matrix | None:
    """MHR's real first corrective layer from the shared reference data (read in place), or None."""
    act = REFERENCE / "corrective_activation.npz"
    if not act.is_file():
        return None
    with np.load(act) as z:
        r, c = z["0.sparse_indices"]
        return sp.csr_matrix((z["0.sparse_weight"].astype(np.float32), (r, c)), shape=z["posedirs_sparse_mask"].shape)


def mhr_sized_correctives(model, density: float = 0.10, seed: int = 0):  # noqa: ANN001, ANN201
    """Correctives of MHR's size for timing: 3000 hidden units (MHR's real first layer when the shared
    data is present, else 24 units per joint on its own features) and a second layer where each unit
    moves the ``density`` fraction of vertices nearest its joint (MHR's is local, ~10 % non-zeros)."""
    from mhr_cli.correctives import Correctives

    rng = np.random.default_rng(seed)
    J = model.skeleton.num_joints
    per_joint = 3000 // (J - 2)
    first = real_first_layer()
    if first is None or first.shape[1] != 6 * (J - 2):
        rows = np.repeat(np.arange(3000), 6)
        joint = 2 + np.minimum(rows // per_joint, J - 3)
        cols = 6 * (joint - 2) + np.tile(np.arange(6), 3000)
        first = sp.csr_matrix((rng.normal(0, 1, rows.size).astype(np.float32), (rows, cols)), shape=(3000, 6 * (J - 2)))
    H = first.shape[0]
    V = model.mesh.num_vertices
    k = max(1, int(density * V))
    centres = model.bind_world[:, :3, 3]
    r_idx, c_idx = [], []
    for h in range(H):
        j = 2 + min(h // per_joint, J - 3)
        near = np.argpartition(np.linalg.norm(model.mesh.vertices - centres[j], axis=1), k - 1)[:k]
        r_idx.append(np.full(3 * k, h))
        c_idx.append((3 * near[:, None] + np.arange(3)).ravel())
    r = np.concatenate(r_idx)
    second = sp.csr_matrix((rng.normal(0, 0.05, r.size).astype(np.float32), (r, np.concatenate(c_idx))),
                           shape=(H, 3 * V))
    return Correctives(first, second)
