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

from mhr_cli.motion.so3 import qangle, qslerp

FLIP = np.pi / 2   # a root sample further than this from its neighbours has turned round


CHUNK = 512       # frames per block of the medians: their temporaries (window × chunk × joints) stay bounded
JOINTS = 8        # joints whose rotation outliers are found at once


def _nanmedian(stack: np.ndarray) -> np.ndarray:
    """Median over axis 0 ignoring NaN (NaN where a column has no number, without a warning), in blocks of
    :data:`CHUNK` along axis 1 (the frames): each column's median is its own, so the values are the same."""
    if stack.ndim < 2 or stack.shape[1] <= CHUNK:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(stack, axis=0)
    out = np.empty(stack.shape[1:])
    for f0 in range(0, stack.shape[1], CHUNK):
        out[f0:f0 + CHUNK] = _nanmedian(stack[:, f0:f0 + CHUNK])
    return out


def _rolling_nanmedian(d: np.ndarray, window: int) -> np.ndarray:
    """Median of ``d`` over frames f-w..f+w (NaN ignored), per column; built in blocks of :data:`CHUNK`
    frames, so memory does not grow with the window times the clip's length."""
    F = d.shape[0]
    out = np.empty(d.shape)
    for f0 in range(0, F, CHUNK):
        f1 = min(F, f0 + CHUNK)
        stack = np.full((2 * window + 1, f1 - f0) + d.shape[1:], np.nan)
        for i, k in enumerate(range(-window, window + 1)):
            lo, hi = max(f0, -k), min(f1, F - k)   # frames f of the block whose f + k is in the clip
            if lo < hi:
                stack[i, lo - f0:hi - f0] = d[lo + k:hi + k]
        out[f0:f1] = _nanmedian(stack)
    return out


def neighbour_distance(q: np.ndarray, valid: np.ndarray, window: int) -> np.ndarray:
    """How far (radians) each sample ``(F, J)`` is from what its neighbours predict: the median, over
    k = 1..window, of its distance to the SLERP midpoint of the samples k frames before and after
    (steady motion cancels out); NaN where a sample is invalid or no pair of valid neighbours exists.
    ``valid`` is ``(F,)`` or per sample ``(F, J)``."""
    F = q.shape[0]
    valid = np.broadcast_to(valid.reshape(valid.shape + (1,) * (q.ndim - 1 - valid.ndim)), q.shape[:-1])
    d = np.empty(q.shape[:-1])
    for f0 in range(0, F, CHUNK):   # in blocks of frames: each sample's distances are its own
        idx = np.arange(f0, min(F, f0 + CHUNK))
        dist = np.full((window, len(idx)) + q.shape[1:-1], np.nan)
        for k in range(1, window + 1):
            a, b = np.clip(idx - k, 0, F - 1), np.clip(idx + k, 0, F - 1)
            inside = ((idx - k >= 0) & (idx + k < F)).reshape((len(idx),) + (1,) * (q.ndim - 2))
            ok = inside & valid[a] & valid[b]
            dist[k - 1] = np.where(ok, qangle(q[idx], qslerp(q[a], q[b], 0.5)), np.nan)
        d[idx] = _nanmedian(dist)
    d[~valid] = np.nan
    return d


def _rolling_max(x: np.ndarray, window: int) -> np.ndarray:
    F = x.shape[0]
    out = x.copy()
    for k in range(1, min(window, F - 1) + 1):    # a window wider than the clip reaches its ends only
        out[k:] = np.maximum(out[k:], x[:F - k])
        out[:F - k] = np.maximum(out[:F - k], x[k:])
    return out


def rotation_outliers(q: np.ndarray, valid: np.ndarray, window: int, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``(F, J)`` that stand out from their neighbours by more than ``threshold`` radians (see
    :func:`_joint_outliers`), :data:`JOINTS` joints at a time: a joint's tests look at its own track only,
    so the flags and scores are those of all joints at once, and the temporaries stay a few tracks wide."""
    flags = np.zeros(q.shape[:-1], bool)
    score = np.zeros(q.shape[:-1])
    for j0 in range(0, q.shape[1], JOINTS):
        js = slice(j0, j0 + JOINTS)
        flags[:, js], score[:, js] = _joint_outliers(q[:, js], valid, window, threshold)
    return flags, score


def _joint_outliers(q: np.ndarray, valid: np.ndarray, window: int, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``(F, J)`` that stand out from their neighbours by more than ``threshold`` radians.

    A sample's score is its distance from its neighbours' prediction minus the typical distance
    around it (the median over a four times wider window), so noise and fast motion, which raise
    every sample's distance alike, are not flagged. A bad sample also spoils its neighbours'
    predictions, so outliers are taken one per neighbourhood at a time, the worst first (a local
    maximum of the score), and the scores recomputed without them until none is left.
    Returns the flags and each sample's score (radians) when it was flagged, or at the end.
    """
    flags = np.zeros(q.shape[:-1], bool)
    score = np.zeros(q.shape[:-1])
    for _ in range(4 * window):
        ok = valid[:, None] & ~flags
        d = neighbour_distance(q, ok, window)
        base = _rolling_nanmedian(d, 4 * window)
        s = np.nan_to_num(d - base, nan=-np.inf)
        new = (s > threshold) & (s >= _rolling_max(s, window)) & ok
        score = np.where(flags, score, np.maximum(s, 0.0))
        if not new.any():
            break
        flags |= new
    return flags, score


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
