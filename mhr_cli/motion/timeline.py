"""The timeline of a clip: gaps, segments, and samples filled in by interpolation.

Frames are numbered as the input names them; a frame with no usable estimate (missing file,
no detection, non-finite numbers, a different person) is a gap. Gaps up to ``max_gap`` frames
are filled (rotations by SLERP, vectors linearly) between the nearest good samples; a longer
gap ends the segment, and the clip goes on as a new segment after it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mhr_cli.motion.so3 import qslerp


@dataclass(frozen=True)
class Span:
    """Frames ``start`` .. ``stop - 1`` of the timeline (indices, not frame numbers)."""

    start: int
    stop: int

    @property
    def length(self) -> int:
        return self.stop - self.start


def runs(mask: np.ndarray) -> list[Span]:
    """Maximal runs of True in a boolean vector."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [Span(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def split_segments(valid: np.ndarray, max_gap: int) -> list[Span]:
    """Spans of the timeline separated by gaps longer than ``max_gap``; each starts and ends on a good frame."""
    valid = np.asarray(valid, bool)
    good = np.flatnonzero(valid)
    if not len(good):
        return []
    spans = []
    start = prev = int(good[0])
    for f in good[1:]:
        f = int(f)
        if f - prev - 1 > max_gap:
            spans.append(Span(start, prev + 1))
            start = f
        prev = f
    spans.append(Span(start, prev + 1))
    return spans


def _neighbours(ok: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every frame the nearest good frame at or before it, at or after it, and the blend (0..1)."""
    F = len(ok)
    idx = np.arange(F)
    good = np.flatnonzero(ok)
    k = np.searchsorted(good, idx, side="right") - 1
    prev = good[np.clip(k, 0, len(good) - 1)]
    nxt = good[np.clip(k + (~ok[idx]).astype(int), 0, len(good) - 1)]
    prev = np.where(k < 0, nxt, prev)            # before the first good frame: hold it
    nxt = np.where(idx > good[-1], prev, nxt)    # after the last: hold it
    span = np.maximum(nxt - prev, 1)
    t = np.where(nxt == prev, 0.0, (idx - prev) / span)
    return prev, nxt, t


def fill_rotations(q: np.ndarray, ok: np.ndarray, inplace: bool = False) -> np.ndarray:
    """Quaternions ``(F, J, 4)`` with the samples where ``ok`` ``(F, J)`` is False replaced by SLERP
    between the joint's nearest good samples (held at the ends); ``inplace``: in ``q`` itself (float64),
    which the interpolation reads only where ``ok`` (never a sample it has replaced)."""
    out = q if inplace and q.dtype == np.float64 else np.array(q, np.float64, copy=True)
    ok = np.broadcast_to(np.asarray(ok, bool), q.shape[:-1])
    for j in np.flatnonzero(~ok.all(axis=0)):
        col = ok[:, j]
        if not col.any():
            raise ValueError(f"joint {j} has no good sample to interpolate from")
        prev, nxt, t = _neighbours(col)
        bad = ~col
        out[bad, j] = qslerp(q[prev[bad], j], q[nxt[bad], j], t[bad])
    return out


def fill_vectors(x: np.ndarray, ok: np.ndarray, inplace: bool = False) -> np.ndarray:
    """Vectors ``(F, ...)`` with the frames where ``ok`` ``(F,)`` is False interpolated linearly;
    ``inplace``: in ``x`` itself (float64), which the interpolation reads only where ``ok``."""
    out = x if inplace and x.dtype == np.float64 else np.array(x, np.float64, copy=True)
    ok = np.asarray(ok, bool)
    if ok.all():
        return out
    if not ok.any():
        raise ValueError("no good frame to interpolate from")
    prev, nxt, t = _neighbours(ok)
    bad = ~ok
    tt = t[bad].reshape((-1,) + (1,) * (x.ndim - 1))
    out[bad] = (1 - tt) * x[prev[bad]] + tt * x[nxt[bad]]
    return out
