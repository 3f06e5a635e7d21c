"""Benchmark ``Model.evaluate`` against smplx's SMPL-X forward, interleaved, and the memory of a batch.

Peer: the ``smplx`` package's SMPL-X forward (torch CPU, 2 threads) on a synthetic SMPL-X model with the
real array shapes (10475 vertices, 486 pose-corrective inputs), against MHR LOD2 (10661 vertices) with
its correctives. Rounds of every configuration are interleaved (one timed call each, in turn, after
warm-up calls that also start torch's thread pool); the best time of each configuration gives the main
ratios, and the ratio within each round gives their spread (min / median over rounds), so a busy
machine slows all configurations alike and shows up in the spread rather than in a single ratio.

Also: LOD1 at batch 1 against a bare numpy kernel doing only the same sparse products and
multiply-adds on random data of the same sizes (the cost of the arithmetic, without the model's
Python work); MHR-sized correctives (3000 hidden units, a local second layer with ~10 % non-zeros);
and the peak memory of one batch, each configuration in a fresh process (tracemalloc). The last lines
are Markdown rows the README's tables take as they are.

    python benchmarks/bench_eval.py [--quick] [--assets DIR] [--rounds 21,11,5] [--lods 1,2] [--skip-memory]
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
from mhr_cli.skinning import NO_KERNEL_VARIABLE, skinning_kernel  # noqa: E402
from mhr_cli.threads import EVAL_THREADS_VARIABLE, evaluation_threads  # noqa: E402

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
    """Batch-1 arithmetic of the evaluation on random data of the model's sizes, with the products the
    model uses: the corrective offsets ``Sᵀ · h`` (Sᵀ: CSR of the second layer's shape and non-zero
    count), the blended transforms ``W · A`` (W: V × J with the skin's non-zeros) and the in-place
    multiply-adds of ``M · [x + d; 1]`` into float32; nothing else."""
    rng = np.random.default_rng(3)
    m = model.mesh
    V, J = m.num_vertices, model.skeleton.num_joints
    nnz_w = int((m.skin_weights > 0).sum())
    W = sp.csr_matrix((rng.random(nnz_w), (np.sort(rng.integers(0, V, nnz_w)), rng.integers(0, J, nnz_w))),
                      shape=(V, J))
    second = model.correctives.second if model.correctives is not None else sp.csr_matrix((1, 3 * V))
    H, nnz_s = second.shape[0], max(1, second.nnz)
    St = sp.csr_matrix((rng.normal(0, 0.1, nnz_s).astype(np.float32),
                        (rng.integers(0, 3 * V, nnz_s), rng.integers(0, H, nnz_s))), shape=(3 * V, H))
    h = np.maximum(rng.normal(0, 1, (H, 1)), 0).astype(np.float32)
    A = rng.normal(0, 1, (J, 12))
    x0 = rng.normal(0, 50, (V, 3))
    x, acc, tmp = np.empty((V, 3)), np.empty((V, 3)), np.empty((V, 3))
    out = np.empty((V, 3), np.float32)

    def run() -> np.ndarray:
        d = np.asarray(St @ h, np.float64)
        np.add(x0, d.reshape(V, 3), out=x)
        M = (W @ A).reshape(V, 3, 4)
        np.copyto(acc, M[:, :, 3])
        for b in range(3):
            np.multiply(M[:, :, b], x[:, b:b + 1], out=tmp)
            np.add(acc, tmp, out=acc)
        out[...] = acc
        return out
    return run


def interleaved_rounds(cases: dict[str, Callable[[], object]], rounds: int, warmup_seconds: float = 0.3,
                       min_seconds: float = 0.02) -> dict[str, list[float]]:
    """Seconds of each case's fastest call in each of ``rounds`` interleaved rounds.

    Every case is first called for ``warmup_seconds`` (at least twice: caches, lazily built plans and
    torch's thread pool are warm before timing); a round calls a fast case repeatedly for about
    ``min_seconds`` and keeps its fastest call, so on a loaded machine a round measures the calls the
    scheduler left alone rather than an average over pre-emptions.
    """
    reps = {}
    for name, fn in cases.items():
        t0 = time.perf_counter()
        n = 0
        while n < 2 or time.perf_counter() - t0 < warmup_seconds:
            t = time.perf_counter()
            fn()
            last = time.perf_counter() - t
            n += 1
        reps[name] = max(1, int(min_seconds / max(last, 1e-6)))
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, fn in cases.items():
            fastest = float("inf")
            for _ in range(reps[name]):  # each call timed alone: a call the scheduler pre-empted is not the best
                t = time.perf_counter()
                fn()
                fastest = min(fastest, time.perf_counter() - t)
            times[name].append(fastest)
    return times


def spread(numerator: list[float], denominator: list[float]) -> tuple[float, float]:
    """Min and median over rounds of ``numerator[r] / denominator[r]``."""
    r = np.asarray(numerator) / np.asarray(denominator)
    return float(r.min()), float(np.median(r))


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


GOAL = "mhr LOD2 + its correctives"
PEER = "smplx SMPL-X"
KERNEL = "bare numpy kernel, LOD1 sizes"
LOD1_CORR = "mhr LOD1 + its correctives"
SIDE = ("mhr LOD2", "mhr LOD2 + MHR-size correctives")


ONE_THREAD = "mhr LOD2 + its correctives, 1 thread"
NUMPY_PATH = "mhr LOD2 + its correctives, numpy, 1 thr."


def with_environment(env: dict[str, str], fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` run with ``env`` set (the evaluation reads its thread count and kernel choice per call)."""
    def run() -> object:
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            return fn()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    return run


def evaluation_setup() -> str:
    """How this process evaluates: the compiled kernel or numpy, and the evaluation threads."""
    kernel = "compiled kernel" if skinning_kernel() is not None else "numpy path (kernel not built)"
    return f"mhr: {kernel}, {evaluation_threads()} evaluation threads"


def batch_cases(models: dict[int, Model], F: int, ident: np.ndarray, quick: bool) -> dict[str, Callable[[], object]]:
    """The configurations timed together at batch ``F`` (``quick``: only those the goals name)."""
    cases: dict[str, Callable[[], object]] = {}
    for lod, m in models.items():
        pose = random_poses(m, F)
        goal_case = (lod == 2) or (lod == 1 and F == 1)
        if not quick:
            cases[f"mhr LOD{lod}"] = lambda m=m, pose=pose: m.evaluate(ident, pose, correctives=False)
        if m.correctives is not None and (goal_case or not quick):
            cases[f"mhr LOD{lod} + its correctives"] = lambda m=m, pose=pose: m.evaluate(ident, pose)
        if not quick and lod == 2 and F > 1 and m.correctives is not None:   # what the kernel and threads give
            for label, env in ((ONE_THREAD, {EVAL_THREADS_VARIABLE: "1"}),
                               (NUMPY_PATH, {EVAL_THREADS_VARIABLE: "1", NO_KERNEL_VARIABLE: "1"})):
                cases[label] = with_environment(env, lambda m=m, pose=pose: m.evaluate(ident, pose))
        if not quick:
            big = Model(m.definition, m.skeleton, m.mesh, m.bind_world, mhr_sized_correctives(m), m.sources)
            cases[f"mhr LOD{lod} + MHR-size correctives"] = lambda m=big, pose=pose: m.evaluate(ident, pose)
        if F == 1 and lod == 1:
            cases[KERNEL] = bare_kernel(m)
    peer = smplx_runner(F)
    if peer is not None:
        cases[PEER] = peer
    return cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=None, help="assets folder (default: the embedded model)")
    ap.add_argument("--lods", default="1,2", help="comma-separated LODs (default: 1,2)")
    ap.add_argument("--rounds", default=None,
                    help="interleaved rounds at batch 1,64,1024 (default 21,11,5; --quick 9,5,3)")
    ap.add_argument("--quick", action="store_true",
                    help="only the configurations the goals name, fewer rounds, no memory processes")
    ap.add_argument("--skip-memory", action="store_true", help="skip the per-batch memory processes")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import torch
    from mhr_cli.assets import resolve_assets

    started = time.perf_counter()
    rounds = [int(x) for x in (args.rounds or ("9,5,3" if args.quick else "21,11,5")).split(",")]
    if len(rounds) != len(BATCHES):
        ap.error(f"--rounds takes {len(BATCHES)} comma-separated counts")
    folder = resolve_assets(args.assets)
    lods = [int(x) for x in args.lods.split(",")]
    torch.set_num_threads(TORCH_THREADS)
    load_before = load_average()
    print(f"machine: {machine()}, torch {torch.__version__} ({TORCH_THREADS} threads); load average {load_before}")
    print(evaluation_setup())
    models = {lod: load_model(folder, lod) for lod in lods}
    ident = np.random.default_rng(1).normal(0, 1, 45)
    rows: list[dict] = []
    per_round: dict[tuple[str, int], list[float]] = {}
    for F, R in zip(BATCHES, rounds):
        times = interleaved_rounds(batch_cases(models, F, ident, args.quick), R)
        for name, ts in times.items():
            per_round[(name, F)] = ts
            rows.append({"what": name, "batch": F, "seconds": min(ts), "fps": F / min(ts), "rounds": ts})
    load_after = load_average()
    print(f"load average after the timings: {load_after}")
    print(f"\n{'what (best of interleaved rounds)':<38} {'batch':>5} {'rounds':>6} {'ms/batch':>10} {'frames/s':>10}")
    for r in rows:
        print(f"{r['what']:<38} {r['batch']:>5} {len(r['rounds']):>6} {r['seconds'] * 1000:>10.3f} {r['fps']:>10.0f}")
    best = {k: min(v) for k, v in per_round.items()}
    cells: dict[str, str] = {}
    if any(w == PEER for w, _ in best) and 2 in models:
        print("\nratio MHR LOD2 / smplx SMPL-X, frames/s: best of each, and [min, median] of the per-round ratios"
              "\n(goal with its correctives: >= 3x at every batch):")
        for what in (GOAL,) + SIDE + (ONE_THREAD, NUMPY_PATH):
            if not any((what, F) in best for F in BATCHES):
                continue
            parts, cell = [], []
            for F in (F for F in BATCHES if (what, F) in best):
                ratio = best[(PEER, F)] / best[(what, F)]
                lo, med = spread(per_round[(PEER, F)], per_round[(what, F)])
                parts.append(f"batch {F}: {ratio:.2f}x [{lo:.2f}, {med:.2f}]")
                cell.append(f"{ratio:.2f}×")
            print(f"  {what:<34} " + "  ".join(parts))
            cells[what] = " · ".join(cell)
    if (KERNEL, 1) in best and (LOD1_CORR, 1) in best:
        ratio = best[(LOD1_CORR, 1)] / best[(KERNEL, 1)]
        lo, med = spread(per_round[(LOD1_CORR, 1)], per_round[(KERNEL, 1)])
        print(f"LOD1 batch 1 with its correctives / bare numpy kernel, time: {ratio:.2f}x "
              f"[min {lo:.2f}, median {med:.2f} over rounds] (goal <= 2x)")
        cells["kernel"] = f"{ratio:.2f}×"
    if cells:
        print("\nREADME row (run, load average before -> after | goal ratios | without correctives | MHR-size | kernel"
              " | batch 64 · 1024 in 1 thread | the same, numpy path):")
        print(f"| ? ({load_before.split()[0]} → {load_after.split()[0]}) | {cells.get(GOAL, '–')} | "
              f"{cells.get(SIDE[0], '–')} | {cells.get(SIDE[1], '–')} | {cells.get('kernel', '–')} | "
              f"{cells.get(ONE_THREAD, '–')} | {cells.get(NUMPY_PATH, '–')} |")
    if not (args.skip_memory or args.quick):
        print("\npeak memory of one batch with its correctives, each in a fresh process (tracemalloc, MB),"
              " as README rows:")
        print("| LOD | batch | peak | result | beyond result | process RSS before → peak |")
        for lod, F in MEMORY_CASES:
            if lod not in models:
                continue
            mem = batch_memory(str(folder), lod, F)
            print(f"| {lod} | {F} | {mem['peak_mb']:.1f} | {mem['result_mb']:.1f} | "
                  f"{mem['peak_mb'] - mem['result_mb']:.1f} | {mem['rss_before_mb']:.0f} → {mem['rss_peak_mb']:.0f} |")
            rows.append({"what": "memory", "lod": lod, "batch": F, **mem})
    print(f"\n({time.perf_counter() - started:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
