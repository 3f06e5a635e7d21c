"""Benchmark of ``mhr animate``: accuracy against a known motion, and frames per second.

    python benchmarks/bench_animate.py                       # the default model and (if present) the real LOD6
    python benchmarks/bench_animate.py --frames 600 --runs 5

The motion is a procedural walk with foot contacts and a 120° turn (``tests.motion_synthetic``),
seen through SAM 3D Body-like per-frame estimates: 3° of noise on every rotation, 1.5 / 1.5 / 4 cm
on the camera-frame translation, a noisy identity and skeleton per frame, 4 single-joint spikes of
50°, one 180° flip of the body and 5 missing frames. Rows:

* **input**: the estimates as they are (the root from ``pred_cam_t``);
* **peer**: what the ComfyUI SAM 3D Body nodes do, a Savitzky-Golay filter (window 9, order 2) on
  the parameter numbers (Euler angles) and the translation, the gap filled linearly;
* **animate**: ``mhr animate`` with its defaults (One-Euro on SO(3), outliers, planted feet), and
  without planting.

Figures: rotation error against the truth (mean geodesic angle of the joints' own rotations,
degrees), jitter (mean joint acceleration, cm/frame²), foot slide of the contact points during the
animation's own contacts and while the truth's foot is planted (its first and last frames included,
where a contact may not have been found; mm/frame, mean and max), the worst bone-length change (cm), the
error left at the spike frames (degrees, mean over the spiked parameters) and at the flip frame
(root, degrees); then frames per second of the library (read, animate, write an .npz) and of the
command line (``python -m mhr_cli.cli animate``, interpreter start-up included), medians of
``--runs`` runs, and the peer's speed. Last, a batch of ``--clips`` clips (a folder of clip
folders) on the command line with ``--jobs 1`` and ``--jobs 2``: clips per second, start-up and
the workers' model loads included.
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REFERENCE, machine  # noqa: E402
from mhr_cli.assets import load_model  # noqa: E402
from mhr_cli.evaluate import RigOptions  # noqa: E402
from mhr_cli.motion import AnimateOptions, animate, output_kind, read_observations, write_animation  # noqa: E402
from mhr_cli.motion.contacts import FeetModel  # noqa: E402
from tests.motion_metrics import bone_lengths, foot_slide_mm, jitter, joint_positions, rotation_error_deg  # noqa: E402
from mhr_cli.motion.pipeline import CAMERA_TO_MODEL  # noqa: E402
from mhr_cli.motion.so3 import qangle  # noqa: E402
from mhr_cli.motion.space import PoseSpace  # noqa: E402
from tests.motion_synthetic import noisy_estimates, procedural_walk, write_frames  # noqa: E402


def raw_input(model, space: PoseSpace, est, F: int) -> np.ndarray:  # noqa: ANN001
    raw = np.full((F, model.num_parameters), np.nan)
    raw[est.frames] = est.mhr_model_params
    raw[np.ix_(est.frames, space.translation)] = space.translation_parameters(est.pred_cam_t * CAMERA_TO_MODEL)
    return raw


def peer(raw: np.ndarray) -> np.ndarray:
    """Savitzky-Golay on the parameter numbers, gaps filled linearly (the ComfyUI nodes' smoothing)."""
    F = len(raw)
    seen = ~np.isnan(raw[:, 0])
    filled = np.stack([np.interp(np.arange(F), np.flatnonzero(seen), raw[seen, k]) for k in range(raw.shape[1])], 1)
    return savgol_filter(filled, 9, 2, axis=0, mode="interp")


def figures(model, space: PoseSpace, pose: np.ndarray, truth, est, feet: FeetModel, seen: np.ndarray,  # noqa: ANN001
            contacts: np.ndarray | None = None) -> dict:
    names = model.parameter_names
    p = joint_positions(model, np.nan_to_num(pose))
    g0 = est.gap[0]
    stance = np.repeat(truth.stance, 2, axis=1)                 # l_heel, l_toe, r_heel, r_toe
    slide = foot_slide_mm(p[:g0, feet.joints], stance[:g0])
    b = bone_lengths(model, np.nan_to_num(pose)[seen])
    spikes = [abs(np.degrees(pose[f, names.index(n)] - truth.params.pose[f, names.index(n)])) for f, n in est.spikes]
    root = int(np.flatnonzero(space.joints == space.root)[0])
    flips = [float(np.degrees(qangle(space.quaternions(pose[f:f + 1])[0, root],
                                     space.quaternions(truth.params.pose[f:f + 1])[0, root]))) for f in est.flips]
    own = foot_slide_mm(p[:, feet.joints], contacts) if contacts is not None else None
    return {"own": None if own is None else (float(own.mean()), float(own.max())),
            "rot": float(rotation_error_deg(space, pose[seen], truth.params.pose[seen]).mean()),
            "jitter": jitter(p[:g0]), "slide_mean": float(slide.mean()), "slide_max": float(slide.max()),
            "bones": float(np.abs(b - b[:1]).max()), "spike": float(np.mean(spikes)), "flip": float(np.mean(flips))}


def median_seconds(fn, runs: int) -> float:  # noqa: ANN001
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench(label: str, model, assets: str | None, lod: int, frames: int, runs: int) -> None:  # noqa: ANN001
    space = PoseSpace(model)
    feet = FeetModel(model, np.ones(model.num_parameters, bool))
    truth = procedural_walk(model, frames)
    est = noisy_estimates(model, truth)
    with tempfile.TemporaryDirectory(prefix="mhr-bench-animate-") as d:
        folder = Path(d) / "frames"
        folder.mkdir()
        write_frames(folder, est)
        obs = read_observations(folder, model.num_parameters)
        raw = raw_input(model, space, est, frames)
        seen = ~np.isnan(raw[:, 0])
        rows = {"input": (raw, None), "peer (Euler Savitzky-Golay)": (peer(raw), None)}
        seg = animate(obs, model).segments[0]
        rows["mhr animate"] = (seg.params.pose, seg.contacts)
        seg = animate(obs, model, AnimateOptions(plant=False)).segments[0]
        rows["mhr animate --no-plant"] = (seg.params.pose, seg.contacts)
        figs = {k: figures(model, space, v, truth, est, feet, seen, c) for k, (v, c) in rows.items()}
        a0, j0 = figs["input"]["rot"], figs["input"]["jitter"]
        print(f"\n## {label}: {frames} frames at 30 fps ({len(est.frames)} with an estimate)\n")
        print("| | rotation error ° (÷ input) | jitter cm/frame² (÷ input) | foot slide in its contacts mm/frame "
              "mean / max | foot slide in the truth's stance mm/frame mean / max | bone length Δ cm "
              "| spike frames ° | flip frame ° |")
        print("|---|---|---|---|---|---|---|---|")
        for k, f in figs.items():
            own = "—" if f["own"] is None else f"{f['own'][0]:.2f} / {f['own'][1]:.2f}"
            print(f"| {k} | {f['rot']:.3f} ({a0 / f['rot']:.2f}×) | {f['jitter']:.3f} ({j0 / f['jitter']:.1f}×) | "
                  f"{own} | {f['slide_mean']:.2f} / {f['slide_max']:.2f} | {f['bones']:.2e} | {f['spike']:.2f} | "
                  f"{f['flip']:.2f} |")
        truth_jitter = jitter(joint_positions(model, truth.params.pose)[:est.gap[0]])
        print(f"\n(the truth's own jitter: {truth_jitter:.3f} cm/frame²)\n")

        out = Path(d) / "walk.npz"

        def library(plant: bool) -> None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                o = read_observations(folder, model.num_parameters)
                anim = animate(o, model, AnimateOptions(plant=plant))
                write_animation(anim, out, {model.lod: model}, output_kind(out), RigOptions(fps=anim.fps))

        def cli(plant: bool) -> None:
            args = [sys.executable, "-m", "mhr_cli.cli", "animate", str(folder), "-o", str(out), "--lod", str(lod)]
            if assets:
                args += ["--assets", assets]
            if not plant:
                args.append("--no-plant")
            done = subprocess.run(args, capture_output=True, text=True)
            assert done.returncode == 0, done.stderr

        library(False)   # warm-up (imports, caches)
        t_peer = median_seconds(lambda: peer(raw), runs)
        print("| frames/s (median of %d) | library: read, animate, write .npz | command line (with start-up) |" % runs)
        print("|---|---|---|")
        for plant in (False, True):
            lib = median_seconds(lambda: library(plant), runs)
            cmd = median_seconds(lambda: cli(plant), runs)
            print(f"| mhr animate{'' if plant else ' --no-plant'} | {frames / lib:.0f} | {frames / cmd:.0f} |")
        print(f"| peer (Savitzky-Golay on the numbers, no reading or writing) | {frames / t_peer:.0f} | — |")


def bench_batch(model, assets: str | None, lod: int, clips: int, frames: int, runs: int) -> None:  # noqa: ANN001
    """Clips per second of ``mhr animate CLIPS/ -o OUT/`` with 1 and 2 local worker processes."""
    with tempfile.TemporaryDirectory(prefix="mhr-bench-animate-batch-") as d:
        root = Path(d) / "clips"
        for i in range(clips):
            est = noisy_estimates(model, procedural_walk(model, frames, seed=i), seed=i + 1)
            (root / f"clip{i:02d}").mkdir(parents=True)
            write_frames(root / f"clip{i:02d}", est)
        out = Path(d) / "out"

        def cli(workers: int) -> None:
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            args = [sys.executable, "-m", "mhr_cli.cli", "animate", str(root), "-o", str(out), "--lod", str(lod),
                    "--jobs", str(workers)]
            if assets:
                args += ["--assets", assets]
            done = subprocess.run(args, capture_output=True, text=True)
            assert done.returncode == 0, done.stderr

        print(f"\n| batch of {clips} clips × {frames} frames (median of {runs}) | seconds | clips/s | frames/s | "
              "speed-up |")
        print("|---|---|---|---|---|")
        base = None
        for workers in (1, 2):
            t = median_seconds(lambda: cli(workers), runs)
            base = base or t
            print(f"| --jobs {workers} | {t:.2f} | {clips / t:.2f} | {clips * frames / t:.0f} | {base / t:.2f}× |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--clips", type=int, default=6, help="clips in the batch rows (0: no batch rows)")
    args = ap.parse_args()
    print(f"# mhr animate — {machine()}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bench("default model, LOD1", load_model(None, 1), None, 1, args.frames, args.runs)
        if args.clips:
            bench_batch(load_model(None, 1), None, 1, args.clips, args.frames, args.runs)
        if (REFERENCE / "lod6.fbx").is_file():
            bench("real MHR LOD6", load_model(REFERENCE, 6), str(REFERENCE), 6, args.frames, args.runs)


if __name__ == "__main__":
    main()
