"""Peak memory of ``mhr animate`` against the clip's length: the memory each frame costs.

    python benchmarks/bench_animate_memory.py                          # 2,000 / 10,000 / 40,000 frames, LOD6
    python benchmarks/bench_animate_memory.py --frames 2000 10000 --lod 1 -- --causal --no-plant

Each clip is a procedural walk seen through SAM 3D Body-like estimates (``tests.motion_synthetic``:
noise, spikes, a flip, a gap) in one stacked ``.npz`` (float32, as the estimator writes them); the
clips are kept in ``--cache`` (making 40,000 frames takes a minute or two). Every run is ``python -m
mhr_cli.cli animate CLIP -o OUT`` in a fresh process; its peak resident memory is its own ``VmHWM``
(:mod:`tests.peak_memory`: the high-water mark of the new program only; a child's ``ru_maxrss``
would also count the parent's memory it was forked from). The table gives it per length, then the memory per frame:
the least-squares slope of peak memory over frames (KB per frame), and the base it extrapolates to
at 0 frames; the last line extrapolates to 100,000 frames. Options after ``--`` go to every run.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REFERENCE, machine  # noqa: E402
from mhr_cli.assets import load_model  # noqa: E402
from tests.motion_synthetic import noisy_estimates, procedural_walk, write_stacked  # noqa: E402
from tests.peak_memory import peak_rss_kb  # noqa: E402


LONG = 10_000   # frames up to which the walk turns 120° over the clip


def clip(cache: Path, lod: int, frames: int, assets: Path | None) -> Path:
    """The stacked clip of ``frames`` frames (made once, then read from ``cache``)."""
    # a long walk turns more, in circles a few hundred metres wide: straight on, 100,000 frames would walk
    # 4 km away, and frames beyond ±1000 m of the camera are treated as gaps (only a third were kept)
    turn = 120.0 if frames <= LONG else 0.036 * frames
    path = cache / (f"walk_lod{lod}_{frames}.npz" if frames <= LONG else f"walk_lod{lod}_{frames}_turn{turn:g}.npz")
    if not path.is_file():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = load_model(assets, lod)
        est = noisy_estimates(model, procedural_walk(model, frames, turn_degrees=turn))
        write_stacked(path, est, fps=30.0)
    return path


def animate_args(path: Path, output: Path, lod: int, assets: Path | None, extra: list[str]) -> list[str]:
    """The arguments of one run (after ``mhr``)."""
    args = ["animate", str(path), "-o", str(output), "--lod", str(lod)]
    if assets is not None:
        args += ["--assets", str(assets)]
    return args + extra


def slope(frames: list[int], kb: list[int]) -> tuple[float, float]:
    """Least-squares line of peak memory over frames: (KB per frame, KB at 0 frames)."""
    a, b = np.polyfit(np.asarray(frames, float), np.asarray(kb, float), 1)
    return float(a), float(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[2000, 10000, 40000])
    ap.add_argument("--lod", type=int, default=6)
    ap.add_argument("--output", default="out.npz", help="output file name (its extension: the format)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "mhr-bench-animate-memory")
    ap.add_argument("extra", nargs="*", help="options for mhr animate (after --)")
    args = ap.parse_args()
    assets = REFERENCE if (REFERENCE / "lod6.fbx").is_file() else None
    args.cache.mkdir(parents=True, exist_ok=True)
    print(f"# mhr animate, peak memory — {machine()}")
    print(f"\nLOD{args.lod} ({'real MHR' if assets else 'default model'}), -o {args.output} "
          f"{' '.join(args.extra)}\n")
    print("| frames | peak RSS MB | output sha256 (first 16) |")
    print("|---|---|---|")
    kbs = []
    with tempfile.TemporaryDirectory(prefix="mhr-bench-animate-memory-") as d:
        for F in args.frames:
            path = clip(args.cache, args.lod, F, assets)
            out = Path(d) / args.output
            kb, _ = peak_rss_kb(animate_args(path, out, args.lod, assets, args.extra))
            kbs.append(kb)
            digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(Path(d).iterdir()))).hexdigest()
            for p in Path(d).iterdir():
                p.unlink()
            print(f"| {F} | {kb / 1024:.1f} | {digest[:16]} |", flush=True)
    if len(args.frames) >= 2:
        per, base = slope(args.frames, kbs)
        print(f"\nmemory per frame {per:.2f} KB (base {base / 1024:.0f} MB); 100,000 frames ≈ "
              f"{(base + per * 100_000) / 1024:.0f} MB (extrapolated)")


if __name__ == "__main__":
    main()
