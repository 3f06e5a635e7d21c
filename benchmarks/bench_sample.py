"""Benchmark: loading the embedded default model (LOD1) after the first run, and the generator.

    python benchmarks/bench_sample.py [--generate]

Peer: loading the official MHR LOD6 from ../shared/reference/mhr through the same loader (the only
official LOD available here). Loads run in a fresh process each time (median of 5) with a warm import cache.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / ".." / "shared" / "reference" / "mhr"
SNIPPET = ("import time,warnings;warnings.simplefilter('ignore');t=time.perf_counter();"
           "from mhr_cli.assets import load_model;m=load_model({assets!r},{lod});print(time.perf_counter()-t)")


def load_seconds(assets: str | None, lod: int, runs: int, env: dict) -> float:
    times = []
    for _ in range(runs + 1):  # the first run fills the import cache
        out = subprocess.run([sys.executable, "-c", SNIPPET.format(assets=assets, lod=lod)], cwd=ROOT, env=env,
                             capture_output=True, text=True, check=True).stdout
        times.append(float(out.strip().splitlines()[-1]))
    return statistics.median(times[1:])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generate", action="store_true", help="also time a full regeneration (a few minutes)")
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), "?")
    print(f"machine: {os.cpu_count()} cores, {cpu}")
    env = dict(os.environ, PYTHONPATH=str(ROOT), MHR_CACHE_DIR=tempfile.mkdtemp(prefix="mhr-bench-"))
    ours = load_seconds(None, 1, args.runs, env)
    rows = [("load default LOD1 (18439 v, correctives)", ours, None)]
    if (REFERENCE / "lod6.fbx").is_file():
        peer = load_seconds(str(REFERENCE.resolve()), 6, args.runs, env)
        rows.append(("peer: load official LOD6 (595 v)", peer, ours / peer))
    if args.generate:
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "mhr_cli.sample", "-o", d], cwd=ROOT, env=env, check=True,
                           capture_output=True)
            rows.append(("generate all of sample_assets/", time.perf_counter() - t, None))
    print(f"{'what':44s} {'median s':>9s} {'ratio':>7s}")
    for what, s, ratio in rows:
        print(f"{what:44s} {s:9.3f} {'' if ratio is None else f'{ratio:7.2f}'}")


if __name__ == "__main__":
    main()
