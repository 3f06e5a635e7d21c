"""``mhr animate`` on a long clip runs in bounded memory: the peak grows by a few KB per frame.

Two clips of one walk (its first 1,000 frames and all 6,000) at the real LOD6, each animated by a
fresh ``mhr animate`` process; the slope of their peak memory (:mod:`tests.peak_memory`) is the
memory each frame costs: 7–8 KB on these clips (runs vary by a few MB), 18.3 KB before the pipeline
held its per-frame data compactly (``benchmarks/bench_animate_memory.py`` over 2,000, 10,000 and
40,000 frames: 8.8 KB; 21.9 before, over 2,000 and 10,000).
The bound lies halfway: room for the measurement's noise, and the old pipeline fails it.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tests.motion_synthetic import noisy_estimates, procedural_walk, write_stacked
from tests.peak_memory import peak_rss_kb

SHORT, LONG = 1000, 6000
MAX_KB_PER_FRAME = 12.0   # measured: 7.2–7.9 now, 18.3 before


def test_memory_per_frame_is_bounded(lod6_model, reference_dir: Path, tmp_path: Path) -> None:  # noqa: ANN001
    est = noisy_estimates(lod6_model, procedural_walk(lod6_model, LONG))
    head = est.frames < SHORT
    short = replace(est, frames=est.frames[head], mhr_model_params=est.mhr_model_params[head],
                    shape_params=est.shape_params[head], expr_params=est.expr_params[head],
                    pred_cam_t=est.pred_cam_t[head])
    peaks = {}
    for name, e in (("short", short), ("long", est)):
        clip = write_stacked(tmp_path / f"{name}.npz", e, fps=30.0)
        out = tmp_path / f"{name}_out.npz"
        kb, text = peak_rss_kb(["animate", str(clip), "-o", str(out), "--lod", "6", "--assets", str(reference_dir)])
        assert out.is_file() and f"{len(e.frames)} frames of" in text, text
        with np.load(out) as z:
            assert z["pose"].shape[0] == int(e.frames[-1]) + 1
        peaks[name] = kb
    per_frame = (peaks["long"] - peaks["short"]) / (LONG - SHORT)
    assert 0 < peaks["short"] and per_frame < MAX_KB_PER_FRAME, (peaks, per_frame)
