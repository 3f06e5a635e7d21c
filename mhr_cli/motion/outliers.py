"""Outlier samples of per-frame estimates: rotation spikes, 180° flips, jumps of the translation.

A per-frame estimator fails now and then on a single frame or a few: one joint jumps and comes
back (a spike in angular velocity), the whole body turns round for a frame (the front/back
confusion of monocular estimates, a 180° flip of the root), or the depth of the body jumps.
Each test compares a sample with its neighbours in a short window and uses medians, so a run
of bad samples up to about half the window is found and does not hide itself. Distances
between rotations are geodesic and sign-invariant, so the tests work before the quaternion
hemispheres are made continuous (a flip would break that continuity).
"""
from __future__ import annotations

import warnings

import numpy as np

from mhr_cli.motion.so3 import qangle

FLIP = np.pi / 2   # a root sample further than this from its neighbours has turned round


def _nanmedian(stack: np.ndarray) -> np.ndarray:
    """Median over axis 0 ignoring NaN (NaN where a column has no number, without a warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(stack, axis=0)


def _neighbour_stack(x: np.ndarray, valid: np.ndarray, window: int) -> tuple[list[int], np.ndarray]:
    """Offsets -w..w without 0 and, per offset, which frames have a valid neighbour there ``(2w, F)``."""
    F = x.shape[0]
    offsets = [k for k in range(-window, window + 1) if k]
    ok = np.zeros((len(offsets), F), bool)
    for i, k in enumerate(offsets):
        lo, hi = max(0, -k), min(F, F - k)
        ok[i, lo:hi] = valid[lo + k:hi + k]
    return offsets, ok


def _shift(x: np.ndarray, k: int) -> np.ndarray:
    """``out[f] = x[f + k]`` where defined (edge values elsewhere; masked by the caller)."""
    idx = np.clip(np.arange(x.shape[0]) + k, 0, x.shape[0] - 1)
    return x[idx]


def _rolling_nanmedian(d: np.ndarray, window: int) -> np.ndarray:
    """Median of ``d`` over frames f-w..f+w (NaN ignored), per column."""
    F = d.shape[0]
    stack = np.full((2 * window + 1,) + d.shape, np.nan)
    for i, k in enumerate(range(-window, window + 1)):
        lo, hi = max(0, -k), min(F, F - k)
        stack[i, lo:hi] = d[lo + k:hi + k]
    return _nanmedian(stack)


def neighbour_distance(q: np.ndarray, valid: np.ndarray, window: int) -> np.ndarray:
    """Median geodesic distance (radians) of each sample ``(F, J)`` to its valid neighbours within
    ``window`` frames; NaN where a frame is invalid or has no valid neighbour."""
    offsets, ok = _neighbour_stack(q, valid, window)
    dist = np.full((len(offsets),) + q.shape[:-1], np.nan)
    for i, k in enumerate(offsets):
        a = qangle(q, _shift(q, k))
        dist[i] = np.where(ok[i][(...,) + (None,) * (q.ndim - 2)], a, np.nan)
    d = _nanmedian(dist)
    d[~valid] = np.nan
    return d


def rotation_outliers(q: np.ndarray, valid: np.ndarray, window: int, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``(F, J)`` that stand out from their neighbours by more than ``threshold`` radians.

    A sample's score is its median distance to its neighbours minus the typical score around it
    (the local median of the scores), so fast but smooth motion, where every sample is far from
    its neighbours, is not flagged. Returns the flags and the scores (radians).
    """
    d = neighbour_distance(q, valid, window)
    base = _rolling_nanmedian(d, window)
    score = np.nan_to_num(d - base, nan=0.0)
    return (score > threshold) & valid[:, None], score


def translation_outliers(x: np.ndarray, valid: np.ndarray, window: int, threshold: float) -> np.ndarray:
    """Frames ``(F,)`` whose translation (cm) is further than ``threshold`` from the median of its window
    (and further than five robust standard deviations of those distances)."""
    if valid.sum() < 3:
        return np.zeros(x.shape[0], bool)
    xm = np.where(valid[:, None], x, np.nan)
    med = _rolling_nanmedian(xm, window)
    dev = np.linalg.norm(x - med, axis=-1)
    dev[~valid] = np.nan
    sigma = 1.4826 * float(np.nanmedian(dev))
    return valid & (np.nan_to_num(dev, nan=0.0) > max(threshold, 5.0 * sigma))
