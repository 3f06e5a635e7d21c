"""Rig views for exporters: per-joint local TRS, quaternions, the scale-only pose.

File formats (glTF, USD) animate joints by local translation / rotation /
scale. Momentum's local transform ``T(offset + t) · Rpre · R(rx,ry,rz) · S``
is exactly such a TRS, so exporting needs no approximation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mhr_cli.kinematics import euler_xyz_to_matrix


@dataclass(frozen=True)
class LocalTRS:
    """Local joint transforms ``(F, J, …)``: translation (cm), rotation matrices, uniform scale."""

    translation: np.ndarray  # (F, J, 3)
    rotation: np.ndarray     # (F, J, 3, 3)
    scale: np.ndarray        # (F, J)

    @property
    def quaternions(self) -> np.ndarray:
        """Rotations as unit quaternions ``(F, J, 4)`` in (x, y, z, w) order, w ≥ 0."""
        return matrix_to_quaternion(self.rotation)


def local_transforms(model, joint_params: np.ndarray) -> LocalTRS:  # noqa: ANN001
    """Joint parameters ``(F, J, 7)`` → local TRS of every joint."""
    s = model.skeleton
    jp = np.asarray(joint_params, dtype=np.float64)
    t = s.offsets[None] + jp[..., :3]
    R = np.matmul(s.pre_rotations[None], euler_xyz_to_matrix(jp[..., 3:6]))
    sc = np.exp2(jp[..., 6]) * s.rest_scales[None]
    return LocalTRS(t, R, sc)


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
    # w largest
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


def scale_only(model, pose: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """The pose with every non-scale parameter zeroed: the personalised skeleton at rest."""
    pose = np.array(pose, dtype=np.float64, copy=True)
    pose[..., ~model.definition.scale_mask()] = 0.0
    return pose
