"""Benchmark of ``mhr animate`` in the world: the standard metrics against ground-truth parameters.

    python benchmarks/bench_motion.py                   # every clip
    python benchmarks/bench_motion.py --clips pitched moving
    python benchmarks/bench_motion.py --clips --draws 24 --seed 100   # only the ends over noise draws

Clips (``tests/motion_synth.py``): ``short60`` / ``short120`` (a walk, SAM 3D Body-like noise, one
spike), ``walk150`` (turns, 4 spikes, a flip, 5 missing frames), ``pitched`` (standing, a static camera
20° down), ``rolled`` (walking, 10° pitch and 8° roll), ``moving`` (standing, the camera slides 2 m and
pans 30°; its TUM trajectory given), ``scaled`` (the same trajectory in units of 1/1.7 m, ``--camera-scale
auto``). Rows:

* **textbook**: a cubic smoothing spline per parameter, strength by GCV
  (``scipy.interpolate.make_smoothing_spline(lam=None)``), spikes dropped by a median test, angles unwrapped;
* **Savitzky-Golay**: the ComfyUI SAM 3D Body nodes' smoothing (window 9, order 2) on the numbers;
* **mhr animate** (``--root grounded`` where the camera is tilted or moving) and with ``--no-plant``.

The peers see the raw numbers, moved into the world by the true camera where it moves (they have no
way to read a trajectory). Metrics (joints in cm, as the model's): **W-MPJPE** (the first two frames
aligned rigidly), **WA-MPJPE** (the whole clip aligned by a similarity), **PA-MPJPE** (each frame),
**acceleration error** (cm/frame²), **foot sliding** (mm/frame of the contact joints while the truth's
foot is planted), and the ends' error ÷ the rest's (root-relative, 8 frames at each end).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine  # noqa: E402
from mhr_cli.assets import load_model  # noqa: E402
from mhr_cli.motion import AnimateOptions, animate  # noqa: E402
from mhr_cli.motion.camera import read_trajectory  # noqa: E402
from mhr_cli.motion.frames import Observations  # noqa: E402
from tests import motion_synth as ms  # noqa: E402

CLIPS = ("short60", "short120", "walk150", "pitched", "rolled", "moving", "scaled")
TILTED = ("pitched", "rolled", "moving", "scaled")


def observations(est: ms.Estimates) -> Observations:
    n = len(est.frames)
    return Observations(est.frames.astype(np.int64), [f"frame_{f:04d}.npz" for f in est.frames],
                        est.mhr_model_params.astype(np.float64), est.shape_params.astype(np.float64),
                        est.expr_params.astype(np.float64), est.pred_cam_t.astype(np.float64), np.ones(n, bool),
                        "clip", 30.0)


def bench_clip(model, name: str) -> None:  # noqa: ANN001
    clip = ms.clip(model, name)
    F = clip.truth.params.pose.shape[0]
    raw, seen = ms.raw_pose(model, clip.est, F)
    moving = name in ("moving", "scaled")
    if moving:
        raw = ms.in_world(model, raw, clip.R, clip.c)
    rows: dict[str, tuple[np.ndarray, float]] = {}
    t = time.perf_counter()
    rows["textbook (GCV spline per parameter)"] = (ms.gcv_spline_peer(model, raw, seen), time.perf_counter() - t)
    t = time.perf_counter()
    rows["Savitzky-Golay on the numbers"] = (ms.savgol_peer(raw, seen), time.perf_counter() - t)
    root = "grounded" if name in TILTED else "camera"
    with tempfile.TemporaryDirectory() as d:
        camera = None
        if moving:
            ms.write_tum(Path(d) / "traj.txt", clip.R, clip.c, 30.0, scale=1.7 if name == "scaled" else 1.0)
            camera = read_trajectory(Path(d) / "traj.txt")
        for label, plant in (("mhr animate", True), ("mhr animate --no-plant", False)):
            opts = AnimateOptions(root=root, plant=plant, camera_scale=None if name == "scaled" else 1.0)
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                anim = animate(observations(clip.est), model, opts, camera)
            rows[label] = (anim.segments[0].params.pose, time.perf_counter() - t)
            world = anim.segments[0].metadata().get("world", {})
    truth = clip.truth.params.pose
    print(f"\n## {name}: {F} frames" + (f"; {', '.join(f'{k} {v}' for k, v in world.items() if k != 'floor')}"
                                        if world else ""))
    print("\n| | W-MPJPE cm | WA-MPJPE cm | PA-MPJPE cm | accel. error cm/frame² | foot sliding mm/frame | "
          "ends ÷ rest | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    base = None
    for label, (pose, secs) in rows.items():
        m = ms.metrics(model, pose, truth, clip.truth.stance)
        base = base or m
        print(f"| {label} | {m['w_mpjpe']:.2f} | {m['wa_mpjpe']:.2f} ({m['wa_mpjpe'] / base['wa_mpjpe']:.2f}×) | "
              f"{m['pa_mpjpe']:.2f} | {m['accel']:.3f} ({m['accel'] / base['accel']:.2f}×) | "
              f"{m['foot_slide_mm']:.2f} | {m['edge_ratio']:.2f} | {secs:.2f} |")


DRAW_CLIPS = ("short60", "short120", "walk150")


def bench_draws(model, draws: int, seed: int) -> None:  # noqa: ANN001
    """The ends ÷ rest ratio of ``mhr animate --no-plant`` (root-relative joint error, first and last 8
    frames against the rest) over fresh noise draws of the walks: one draw's ends are only 16 frames."""
    print(f"\n## the ends over {draws} noise draws per walk (seeds {seed}–{seed + draws - 1}, --no-plant)")
    print("\n| clip | mean of the draws' ratios | pooled (mean ends ÷ mean rest) | median | largest | "
          "draws above 1.3 |")
    print("|---|---|---|---|---|---|")
    for name in DRAW_CLIPS:
        clip = ms.clip(model, name)
        truth = ms.view(model, clip.truth, clip.R, clip.c)
        q = ms.joints(model, truth.params.pose)
        ends, rest = [], []
        for k in range(seed, seed + draws):
            est = ms.noisy_estimates(model, truth, seed=k, **({} if name == "walk150" else
                                                              dict(spikes=1, flips=0, gap=0)))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pose = animate(observations(est), model, AnimateOptions(plant=False)).segments[0].params.pose
            e, r = ms.ends_and_rest(ms.joints(model, pose), q)
            ends.append(e)
            rest.append(r)
        r = np.asarray(ends) / np.asarray(rest)
        print(f"| {name} | {r.mean():.3f} | {np.mean(ends) / np.mean(rest):.3f} | {np.median(r):.3f} | "
              f"{r.max():.3f} | {np.mean(r > 1.3) * 100:.0f} % |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", nargs="*", default=list(CLIPS), choices=CLIPS)
    ap.add_argument("--draws", type=int, default=0, help="also the ends over this many noise draws per walk")
    ap.add_argument("--seed", type=int, default=100, help="the first draw's seed")
    args = ap.parse_args()
    print(f"# mhr animate in the world — {machine()}")
    print("(ratios against the textbook smoother, the first row)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(None, 1)
    for name in args.clips:
        bench_clip(model, name)
    if args.draws:
        bench_draws(model, args.draws, args.seed)


if __name__ == "__main__":
    main()
