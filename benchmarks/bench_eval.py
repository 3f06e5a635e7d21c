"""Benchmark ``Model.evaluate``: frames/s per LOD, with and without correctives, batch 1/64/1024.

Peer: the ``smplx`` package's SMPL-X forward (torch, CPU) on a synthetic SMPL-X model with the
real array shapes (10475 vertices, 486 pose-corrective inputs), against MHR LOD2 (10661 vertices).

Also measures MHR-sized correctives (3000 hidden units, a local second layer with ~10 % non-zeros)
on LOD1, whatever the model's own corrective files hold, and the peak memory of a batch of 1024.

    python benchmarks/bench_eval.py [--assets DIR] [--runs 5] [--lods 1,2,6]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, median_time, mhr_sized_correctives  # noqa: E402
from mhr_cli.model import Model  # noqa: E402
from mhr_cli.assets import load_model

BATCHES = (1, 64, 1024)


def random_poses(model: Model, F: int, seed: int = 0) -> np.ndarray:
    """In-limit random poses (uniform inside each limited parameter's range, ±0.3 elsewhere)."""
    rng = np.random.default_rng(seed)
    lo, hi, _ = model.definition.limit_arrays()
    lo = np.where(np.isfinite(lo), lo, -0.3)
    hi = np.where(np.isfinite(hi), hi, 0.3)
    pose = rng.uniform(lo, hi, (F, model.num_parameters))
    pose[:, model.definition.scale_mask()] *= 0.2
    return pose


def bench_mhr(model: Model, runs: int, label: str, corr: bool) -> list[dict]:
    rows = []
    ident = np.random.default_rng(1).normal(0, 1, 45)
    for F in BATCHES:
        pose = random_poses(model, F)
        t = median_time(lambda: model.evaluate(ident, pose, correctives=corr), runs if F < 1024 else max(3, runs // 2))
        rows.append({"what": label, "lod": model.lod, "vertices": model.mesh.num_vertices,
                     "correctives": corr, "batch": F, "seconds": t, "fps": F / t})
    return rows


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


def bench_smplx(runs: int) -> list[dict]:
    try:
        import smplx
        import torch
    except ImportError as e:
        print(f"(smplx peer skipped: {e}; install with: pip install torch==2.13.0 smplx)")
        return []
    torch.set_num_threads(os.cpu_count() or 1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        body = smplx.create(str(synthetic_smplx(Path(tmp)) / "SMPLX_NEUTRAL.npz"), model_type="smplx", gender="neutral", ext="npz",
                            use_pca=False, num_betas=10, num_expression_coeffs=10, use_face_contour=False)
    rng = np.random.default_rng(0)
    for F in BATCHES:
        args = {k: torch.tensor(rng.normal(0, 0.3, (F, n)), dtype=torch.float32) for k, n in
                (("global_orient", 3), ("body_pose", 63), ("left_hand_pose", 45), ("right_hand_pose", 45),
                 ("jaw_pose", 3), ("leye_pose", 3), ("reye_pose", 3), ("betas", 10), ("expression", 10),
                 ("transl", 3))}

        def run() -> None:
            with torch.no_grad():
                body(**args, return_verts=True)

        t = median_time(run, runs if F < 1024 else max(3, runs // 2))
        rows.append({"what": "smplx SMPL-X (torch CPU)", "lod": "-", "vertices": 10475, "correctives": True,
                     "batch": F, "seconds": t, "fps": F / t})
    return rows


def peak_memory(assets: str | None, lod: int, batch: int, corr: bool) -> tuple[float, float]:
    """(peak RSS of a fresh process evaluating one batch, its RSS before the batch), MB."""
    code = f"""
import resource, sys, warnings, numpy as np
sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
warnings.simplefilter('ignore')
from benchmarks.bench_eval import load_model, random_poses
m = load_model({assets!r}, {lod})
pose = random_poses(m, {batch})
m.evaluate(np.zeros(45), pose[:1], correctives={corr})  # builds the plan
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
m.evaluate(np.zeros(45), pose, correctives={corr})
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, before / 1024)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    peak, before = out.stdout.strip().splitlines()[-1].split()
    return float(peak), float(before)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=None, help="assets folder (default: the embedded model)")
    ap.add_argument("--lods", default=None, help="comma-separated LODs (default: all present)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from mhr_cli.assets import available_lods, resolve_assets

    folder = resolve_assets(args.assets)
    lods = [int(x) for x in args.lods.split(",")] if args.lods else available_lods(folder)
    print(f"machine: {machine()}")
    rows: list[dict] = []
    for lod in lods:
        m = load_model(folder, lod)
        rows += bench_mhr(m, args.runs, "mhr", False)
        if m.correctives is not None:
            rows += bench_mhr(m, args.runs, "mhr (model's correctives)", True)
        if lod in (1, 2):
            big = Model(m.definition, m.skeleton, m.mesh, m.bind_world, mhr_sized_correctives(m), m.sources)
            rows += bench_mhr(big, args.runs, "mhr (MHR-size correctives)", True)
    rows += bench_smplx(args.runs)
    print(f"\n{'what':<30} {'LOD':>3} {'verts':>6} {'corr':>5} {'batch':>5} {'ms/batch':>10} {'frames/s':>10}")
    for r in rows:
        print(f"{r['what']:<30} {r['lod']!s:>3} {r['vertices']:>6} {'yes' if r['correctives'] else 'no':>5} "
              f"{r['batch']:>5} {r['seconds'] * 1000:>10.2f} {r['fps']:>10.0f}")
    peer = {r["batch"]: r["fps"] for r in rows if r["what"].startswith("smplx")}
    if peer:
        print("\nratio MHR LOD2 / smplx SMPL-X (frames/s, higher is better):")
        for r in rows:
            if r["lod"] == 2 and r["batch"] in peer:
                print(f"  {r['what']:<30} batch {r['batch']:>5}: {r['fps'] / peer[r['batch']]:.2f}x")
    if 1 in lods:
        for corr in (False, True):
            peak, before = peak_memory(str(folder), 1, 1024, corr)
            print(f"peak memory, LOD1 batch 1024 {'with' if corr else 'without'} correctives: "
                  f"{peak:.0f} MB peak RSS of the whole process ({before:.0f} MB before the batch)")
            rows.append({"what": "peak_memory", "lod": 1, "batch": 1024, "correctives": corr,
                         "process_peak_mb": peak, "before_batch_mb": before})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
