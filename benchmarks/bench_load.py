"""Benchmark model loading: first load (FBX import) and second load (from the import cache), per LOD.

Each measurement runs in a fresh process with its own empty cache folder, timing ``load_model`` only.

    python benchmarks/bench_load.py [--assets DIR] [--runs 3]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_eval import machine  # noqa: E402

CODE = """
import sys, time, warnings
sys.path.insert(0, {root!r})
warnings.simplefilter('ignore')
from mhr_cli.assets import load_model
t = time.perf_counter()
load_model({assets!r}, {lod})
print(time.perf_counter() - t)
"""


def timed_load(assets: str, lod: int, cache: str) -> float:
    env = dict(os.environ, MHR_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", CODE.format(root=str(ROOT), assets=assets, lod=lod)],
                         capture_output=True, text=True, check=True, env=env)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=None)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    from mhr_cli.assets import available_lods, resolve_assets

    folder = str(resolve_assets(args.assets))
    print(f"machine: {machine()}\n")
    print(f"{'LOD':>3} {'first load s':>13} {'second load s':>14}")
    for lod in available_lods(folder):
        first, second = [], []
        for _ in range(args.runs):
            with tempfile.TemporaryDirectory() as cache:
                first.append(timed_load(folder, lod, cache))
                second.append(timed_load(folder, lod, cache))
        print(f"{lod:>3} {np.median(first):>13.3f} {np.median(second):>14.3f}")


if __name__ == "__main__":
    main()
