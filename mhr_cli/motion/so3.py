"""Unit quaternions as rotations over time: products, log/exp, geodesic distance, SLERP.

Quaternions are ``(x, y, z, w)`` as in :mod:`mhr_cli.rotations`; every function broadcasts
over leading axes. Distances and interpolation are sign-invariant (``q`` and ``-q`` are the
same rotation), so they are safe on tracks whose hemisphere is not yet continuous.
"""
from __future__ import annotations

import numpy as np

EPS = 1e-12


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a · b`` (the rotation ``b`` first, then ``a``)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


_CONJ = np.array([-1.0, -1.0, -1.0, 1.0])


def qconj(q: np.ndarray) -> np.ndarray:
    """The inverse of a unit quaternion."""
    return np.asarray(q, np.float64) * _CONJ


def qnormalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` (the identity where ``|q|`` vanishes)."""
    q = np.asarray(q, np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    out = q / np.where(n > EPS, n, 1.0)
    return np.where(n > EPS, out, np.array([0.0, 0.0, 0.0, 1.0]))


def qlog(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis · angle, radians, angle ≤ π) of a unit quaternion, either sign."""
    q = np.asarray(q, np.float64)
    q = np.where(q[..., 3:4] < 0, -q, q)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    # angle / s → 2 as s → 0 (first-order: 2 / w)
    k = np.where(s > 1e-9, angle / np.where(s > 1e-9, s, 1.0), 2.0 / np.maximum(q[..., 3], EPS))
    return v * k[..., None]


def qexp(r: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (axis · angle, radians)."""
    r = np.asarray(r, np.float64)
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    k = np.where(angle > 1e-9, np.sin(half) / np.where(angle > 1e-9, angle, 1.0), 0.5 - angle * angle / 48.0)
    return np.concatenate([r * k[..., None], np.cos(half)[..., None]], axis=-1)


def qangle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic distance (radians, 0..π) between the rotations ``a`` and ``b``, either sign."""
    d = qmul(qconj(a), b)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., :3], axis=-1), np.abs(d[..., 3]))


def qslerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation from ``a`` (t = 0) to ``b`` (t = 1) the short way; t broadcasts."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    t = np.asarray(t, np.float64)
    b = np.where((np.sum(a * b, axis=-1) < 0)[..., None], -b, b)
    rel = qmul(qconj(a), b)
    return qmul(a, qexp(qlog(rel) * t[..., None] if t.ndim else qlog(rel) * t))

