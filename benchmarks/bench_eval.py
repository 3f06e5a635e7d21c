"""Benchmark ``Model.evaluate`` against smplx's SMPL-X forward, interleaved, and the memory of a batch.

Peer: the ``smplx`` package's SMPL-X forward (torch CPU, 2 threads) on a synthetic SMPL-X model with the
real array shapes (10475 vertices, 486 pose-corrective inputs), against MHR LOD2 (10661 vertices) with
its correctives. Rounds of every configuration are interleaved (one call each, in turn) and the best
time of each is kept, so a busy machine slows all of them alike and the ratios stay comparable.

Also: LOD1 at batch 1 against a bare numpy kernel doing only the same sparse products and
multiply-adds on random data of the same sizes (the cost of the arithmetic, without the model's
Python work); MHR-sized correctives (3000 hidden units, a local second layer with ~10 % non-zeros);
and the peak memory of one batch, each configuration in a fresh process (tracemalloc).

    python benchmarks/bench_eval.py [--assets DIR] [--rounds 7] [--lods 1,2] [--skip-memory]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, mhr_sized_correctives  # noqa: E402,F401  (machine: bench_load imports it)
from mhr_cli.assets import load_model  # noqa: E402
from mhr_cli.model import Model  # noqa: E402

BATCHES = (1, 64, 1024)
TORCH_THREADS = 2
MEMORY_CASES = ((1, 1), (1, 64), (1, 1024), (1, 4096), (2, 1), (2, 64), (2, 1024))


def random_poses(model: Model, F: int, seed: int = 0) -> np.ndarray:
    """In-limit random poses (uniform inside each limited parameter's range, ±0.3 elsewhere)."""
    rng = np.random.default_rng(seed)
    lo, hi, _ = model.definition.limit_arrays()
    lo = np.where(np.isfinite(lo), lo, -0.3)
    hi = np.where(np.isfinite(hi), hi, 0.3)
    pose = rng.uniform(lo, hi, (F, model.num_parameters))
    pose[:, model.definition.scale_mask()] *= 0.2
    return pose


def synthetic_smplx(folder: Path) -> Path:
    """An SMPL-X model file with the real array shapes and plausible structure (random values)."""
    rng = np.random.default_rng(0)
    V, J = 10475, 55
    parents = np.concatenate([[-1], np.maximum(0, np.arange(1, J) - 1 - rng.integers(0, 3, J - 1))])
    parents[1:] = np.minimum(parents[1:], np.arange(J - 1))
    kintree = np.stack([parents, np.arange(J)]).astype(np.int64)
    kintree[0, 0] = 4294967295
    weights = rng.random((V, J)) ** 8
    weights /= weights.sum(1, keepdims=True)
    Jreg = rng.random((J, V)) * (rng.random((J, V)) < 0.01)
    Jreg /= Jreg.sum(1, keepdims=True)
    faces = rng.integers(0, V, (20908, 3))
    path = folder / "SMPLX_NEUTRAL.npz"
    np.savez(path, v_template=rng.normal(0, 0.3, (V, 3)), shapedirs=rng.normal(0, 0.01, (V, 3, 400)),
             posedirs=rng.normal(0, 0.01, (V, 3, 486)), J_regressor=Jreg, weights=weights, kintree_table=kintree,
             f=faces, hands_componentsl=rng.normal(0, 1, (45, 45)), hands_componentsr=rng.normal(0, 1, (45, 45)),
             hands_meanl=np.zeros(45), hands_meanr=np.zeros(45), lmk_faces_idx=rng.integers(0, 20908, 51),
             lmk_bary_coords=np.full((51, 3), 1 / 3), dynamic_lmk_faces_idx=rng.integers(0, 20908, (79, 17)),
             dynamic_lmk_bary_coords=np.full((79, 17, 3), 1 / 3))
    return folder


def smplx_runner(batch: int) -> Callable[[], object] | None:
    """One SMPL-X forward of ``batch`` frames (torch CPU, ``TORCH_THREADS`` threads), or None without smplx."""
    try:
        import smplx
        import torch
    except ImportError as e:
        print(f"(smplx peer skipped: {e}; install with: pip install torch==2.13.0 smplx)")
        return None
    torch.set_num_threads(TORCH_THREADS)
    with tempfile.TemporaryDirectory() as tmp:
        body = smplx.create(str(synthetic_smplx(Path(tmp)) / "SMPLX_NEUTRAL.npz"), model_type="smplx",
                            gender="neutral", ext="npz", use_pca=False, num_betas=10, num_expression_coeffs=10,
                            use_face_contour=False)
    rng = np.random.default_rng(0)
    args = {k: torch.tensor(rng.normal(0, 0.3, (batch, n)), dtype=torch.float32) for k, n in
            (("global_orient", 3), ("body_pose", 63), ("left_hand_pose", 45), ("right_hand_pose", 45),
             ("jaw_pose", 3), ("leye_pose", 3), ("reye_pose", 3), ("betas", 10), ("expression", 10),
             ("transl", 3))}

    def run() -> None:
        with torch.no_grad():
            body(**args, return_verts=True)
    return run


def bare_kernel(model: Model) -> Callable[[], object]:
    """Batch-1 arithmetic of the evaluation on random data of the model's sizes: the corrective
    product ``h · S`` (S: the second layer's shape and non-zero count), the blended transforms
    ``W · A`` (W: V × J with the skin's non-zeros) and ``M · [x + d; 1]``; nothing else."""
    rng = np.random.default_rng(3)
    m = model.mesh
    V, J = m.num_vertices, model.skeleton.num_joints
    nnz_w = int((m.skin_weights > 0).sum())
    W = sp.csr_matrix((rng.random(nnz_w), (np.sort(rng.integers(0, V, nnz_w)), rng.integers(0, J, nnz_w))),
                      shape=(V, J))
    second = model.correctives.second if model.correctives is not None else sp.csr_matrix((1, 3 * V))
    H, nnz_s = second.shape[0], max(1, second.nnz)
    S = sp.csr_matrix((rng.normal(0, 0.1, nnz_s).astype(np.float32),
                       (rng.integers(0, H, nnz_s), rng.integers(0, 3 * V, nnz_s))), shape=(H, 3 * V))
    h = np.maximum(rng.normal(0, 1, (H, 1)), 0).astype(np.float32)
    A = rng.normal(0, 1, (J, 12))
    x0 = rng.normal(0, 50, (V, 3))

    def run() -> np.ndarray:
        d = np.asarray(S.T @ h).reshape(V, 3)
        x = x0 + d
        M = (W @ A).reshape(V, 3, 4)
        acc = M[:, :, 3] + M[:, :, 0] * x[:, :1]
        acc += M[:, :, 1] * x[:, 1:2]
        acc += M[:, :, 2] * x[:, 2:]
        return acc.astype(np.float32)
    return run


def interleaved_best(cases: dict[str, Callable[[], object]], rounds: int, min_seconds: float = 0.02) -> dict[str, float]:
    """Best seconds per call of each case over ``rounds`` interleaved rounds (one warm-up call each;
    a round repeats a fast case until ``min_seconds`` so timer resolution does not matter)."""
    reps = {}
    for name, fn in cases.items():
        t = time.perf_counter()
        fn()
        reps[name] = max(1, int(min_seconds / max(time.perf_counter() - t, 1e-6)))
    best = {name: float("inf") for name in cases}
    for _ in range(rounds):
        for name, fn in cases.items():
            t = time.perf_counter()
            for _ in range(reps[name]):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t) / reps[name])
    return best


def batch_memory(assets: str | None, lod: int, batch: int, corr: bool = True) -> dict:
    """Peak memory of evaluating one batch, in a fresh process: tracemalloc's peak during the call (numpy and
    scipy allocate through it), the result's own size, and the RSS before and after (MB)."""
    code = f"""
import json, sys, tracemalloc, warnings, numpy as np
def status(key):  # this process's own RSS figures (ru_maxrss would carry the parent's peak across exec)
    return next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith(key + ':')) / 1024
sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
warnings.simplefilter('ignore')
from benchmarks.bench_eval import load_model, random_poses
m = load_model({assets!r}, {lod})
pose = random_poses(m, {batch})
ident = np.random.default_rng(1).normal(0, 1, 45)
m.evaluate(ident, pose[:1], correctives={corr})  # builds the per-model plan and the identity's rest shape
rss0 = status('VmRSS')
tracemalloc.start()
posed = m.evaluate(ident, pose, correctives={corr})
peak = tracemalloc.get_traced_memory()[1] / 2**20
tracemalloc.stop()
out = (posed.vertices.nbytes + posed.state.rotation.nbytes + posed.state.translation.nbytes
       + posed.state.scale.nbytes + posed.joint_parameters.nbytes) / 2**20
print(json.dumps({{"peak_mb": peak, "result_mb": out, "rss_before_mb": rss0,
                  "rss_peak_mb": status('VmHWM')}}))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=None, help="assets folder (default: the embedded model)")
    ap.add_argument("--lods", default="1,2", help="comma-separated LODs (default: 1,2)")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved rounds (batch 1024: half, at least 3)")
    ap.add_argument("--skip-memory", action="store_true", help="skip the per-batch memory processes")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import torch
    from mhr_cli.assets import resolve_assets

    folder = resolve_assets(args.assets)
    lods = [int(x) for x in args.lods.split(",")]
    print(f"machine: {machine()}, torch {torch.__version__} ({TORCH_THREADS} threads); load average {load_average()}")
    models = {lod: load_model(folder, lod) for lod in lods}
    ident = np.random.default_rng(1).normal(0, 1, 45)
    rows: list[dict] = []
    for F in BATCHES:
        cases: dict[str, Callable[[], object]] = {}
        for lod, m in models.items():
            pose = random_poses(m, F)
            cases[f"mhr LOD{lod}"] = lambda m=m, pose=pose: m.evaluate(ident, pose, correctives=False)
            if m.correctives is not None:
                cases[f"mhr LOD{lod} + its correctives"] = lambda m=m, pose=pose: m.evaluate(ident, pose)
            big = Model(m.definition, m.skeleton, m.mesh, m.bind_world, mhr_sized_correctives(m), m.sources)
            cases[f"mhr LOD{lod} + MHR-size correctives"] = lambda m=big, pose=pose: m.evaluate(ident, pose)
            if F == 1 and lod == 1:
                cases["bare numpy kernel, LOD1 sizes"] = bare_kernel(m)
        peer = smplx_runner(F)
        if peer is not None:
            cases["smplx SMPL-X"] = peer
        best = interleaved_best(cases, args.rounds if F < 1024 else max(3, args.rounds // 2))
        for name, t in best.items():
            rows.append({"what": name, "batch": F, "seconds": t, "fps": F / t})
    print(f"load average after the timings: {load_average()}")
    print(f"\n{'what (best of interleaved rounds)':<38} {'batch':>5} {'ms/batch':>10} {'frames/s':>10}")
    for r in rows:
        print(f"{r['what']:<38} {r['batch']:>5} {r['seconds'] * 1000:>10.3f} {r['fps']:>10.0f}")
    fps = {(r["what"], r["batch"]): r["fps"] for r in rows}
    if any(w == "smplx SMPL-X" for w, _ in fps) and 2 in models:
        print("\nratio MHR LOD2 / smplx SMPL-X, frames/s (goal with its correctives: >= 3x at every batch):")
        for what in ("mhr LOD2", "mhr LOD2 + its correctives", "mhr LOD2 + MHR-size correctives"):
            if (what, 1) in fps:
                print(f"  {what:<34} " + "  ".join(f"batch {F}: {fps[(what, F)] / fps[('smplx SMPL-X', F)]:.2f}x"
                                                     for F in BATCHES))
    if ("bare numpy kernel, LOD1 sizes", 1) in fps:
        ratio = fps[("bare numpy kernel, LOD1 sizes", 1)] / fps[("mhr LOD1 + its correctives", 1)]
        print(f"LOD1 batch 1 with its correctives / bare numpy kernel, time: {ratio:.2f}x (goal <= 2x)")
    if not args.skip_memory:
        print(f"\npeak memory of one batch with its correctives, each in a fresh process (tracemalloc, MB):")
        print(f"{'LOD':>3} {'batch':>5} {'peak':>8} {'result':>8} {'beyond result':>14} {'RSS before':>11} {'RSS peak':>9}")
        for lod, F in MEMORY_CASES:
            if lod not in models:
                continue
            mem = batch_memory(str(folder), lod, F)
            print(f"{lod:>3} {F:>5} {mem['peak_mb']:>8.1f} {mem['result_mb']:>8.1f} "
                  f"{mem['peak_mb'] - mem['result_mb']:>14.1f} {mem['rss_before_mb']:>11.0f} {mem['rss_peak_mb']:>9.0f}")
            rows.append({"what": "memory", "lod": lod, "batch": F, **mem})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
