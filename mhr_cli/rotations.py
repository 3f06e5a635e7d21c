"""Rotation conventions: Momentum's Euler angles, unit quaternions, continuity over frames.

Momentum (and FBX's XYZ order) compose a joint's Euler rotation as ``Rz(rz) · Ry(ry) · Rx(rx)``.
Quaternions are ``(x, y, z, w)`` (glTF's and UsdSkel's order). All functions are pure and
broadcast over leading axes.
"""
from __future__ import annotations

import numpy as np

from mhr_cli.constants import EULER_ORDERS

GIMBAL_EPS = 1e-10
AXIS = {"X": 0, "Y": 1, "Z": 2}
__all__ = ["EULER_ORDERS", "euler_xyz_to_matrix", "matrix_to_euler_xyz", "axis_matrix", "euler_to_matrix",
           "matrix_to_euler", "matrix_to_quaternion", "quaternion_to_matrix", "continuous_quaternions"]


def euler_xyz_to_matrix(angles: np.ndarray) -> np.ndarray:
    """Euler XYZ angles (radians, ``(..., 3)``) → ``Rz · Ry · Rx`` as ``(..., 3, 3)``."""
    a = np.asarray(angles, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    cx, cy, cz = c[..., 0], c[..., 1], c[..., 2]
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    out = np.empty(a.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cz
    out[..., 0, 1] = -cx * sz + sx * sy * cz
    out[..., 0, 2] = sx * sz + cx * sy * cz
    out[..., 1, 0] = cy * sz
    out[..., 1, 1] = cx * cz + sx * sy * sz
    out[..., 1, 2] = -sx * cz + cx * sy * sz
    out[..., 2, 0] = -sy
    out[..., 2, 1] = sx * cy
    out[..., 2, 2] = cx * cy
    return out


def matrix_to_euler_xyz(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_xyz_to_matrix`, ry in [-π/2, π/2].

    At gimbal lock (cos ry = 0) only rz ∓ rx is defined; rx = 0 is taken.
    """
    R = np.asarray(R, dtype=np.float64)
    sy = np.clip(-R[..., 2, 0], -1.0, 1.0)
    lock = np.abs(R[..., 2, 0]) > 1.0 - GIMBAL_EPS
    rx = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    ry = np.where(lock, -np.sign(R[..., 2, 0]) * (np.pi / 2), np.arcsin(sy))
    rz = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([rx, ry, rz], axis=-1)


def axis_matrix(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about one axis (0, 1, 2 = X, Y, Z) by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """``R = R_a(α) · R_b(β) · R_c(γ)`` for ``order`` = "abc" and angles (α, β, γ) radians ``(..., 3)``."""
    a = np.asarray(angles, np.float64)
    out = axis_matrix(AXIS[order[0]], a[..., 0])
    for k in (1, 2):
        out = out @ axis_matrix(AXIS[order[k]], a[..., k])
    return out


def matrix_to_euler(R: np.ndarray, order: str) -> np.ndarray:
    """Angles (α, β, γ) radians with ``R = R_a(α) R_b(β) R_c(γ)``, β in [-π/2, π/2] (Tait-Bryan)."""
    i, j, k = (AXIS[c] for c in order)
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    R = np.asarray(R, np.float64)
    sb = np.clip(sign * R[..., i, k], -1.0, 1.0)
    beta = np.arcsin(sb)
    lock = np.abs(sb) > 1.0 - 1e-12
    alpha = np.where(lock, np.arctan2(sign * R[..., k, j], R[..., j, j]), np.arctan2(-sign * R[..., j, k], R[..., k, k]))
    gamma = np.where(lock, 0.0, np.arctan2(-sign * R[..., i, j], R[..., i, i]))
    return np.stack([alpha, beta, gamma], axis=-1)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` → unit quaternions ``(..., 4)`` (x, y, z, w), w ≥ 0.

    Shepperd's method: pick the largest of the four candidates for stability.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
    qw = np.stack([(R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
                   (R[..., 1, 0] - R[..., 0, 1]) / s, 0.25 * s], axis=-1)
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2
    qx = np.stack([0.25 * s, (R[..., 0, 1] + R[..., 1, 0]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
                   (R[..., 2, 1] - R[..., 1, 2]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 1e-300)) * 2
    qy = np.stack([(R[..., 0, 1] + R[..., 1, 0]) / s, 0.25 * s, (R[..., 1, 2] + R[..., 2, 1]) / s,
                   (R[..., 0, 2] - R[..., 2, 0]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 1e-300)) * 2
    qz = np.stack([(R[..., 0, 2] + R[..., 2, 0]) / s, (R[..., 1, 2] + R[..., 2, 1]) / s, 0.25 * s,
                   (R[..., 1, 0] - R[..., 0, 1]) / s], axis=-1)
    for i, c in enumerate((qw, qx, qy, qz)):
        q = np.where((k == i)[..., None], c, q) if i else c
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` (x, y, z, w) → rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def continuous_quaternions(q: np.ndarray, inplace: bool = False) -> np.ndarray:
    """Flip signs along the frame axis (axis 0) so consecutive keys lie in one hemisphere.

    Interpolating between such keys takes the short way; the rotations are unchanged. ``inplace``:
    the signs of ``q`` itself (a float64 array) are flipped, no copy is made.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[0] < 2:
        return q if inplace else q.copy()
    dots = np.einsum("...c,...c->...", q[1:], q[:-1])
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    out = q if inplace else q.copy()
    out[1:] *= flips[..., None]
    return out
