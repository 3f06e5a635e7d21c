"""Parameter transform and forward kinematics, in Momentum's conventions.

Per joint the 7 joint parameters are ``tx ty tz rx ry rz sc``. The local
transform is ``T(offset + t) · Rpre · Rz(rz) · Ry(ry) · Rx(rx) · S(2^sc)`` and
``world = parent · local`` (momentum's ``JointState::set``). Scale is uniform,
so a world transform is kept as (rotation R, translation t, scale s) and a
point maps to ``t + s · R · p``.

All functions are pure and batched over a leading frame axis F.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PARAMS_PER_JOINT = 7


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
    """Inverse of :func:`euler_xyz_to_matrix` (one of the two solutions; ry in [-π/2, π/2])."""
    R = np.asarray(R, dtype=np.float64)
    sy = np.clip(-R[..., 2, 0], -1.0, 1.0)
    ry = np.arcsin(sy)
    rx = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    rz = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([rx, ry, rz], axis=-1)


def apply_parameter_transform(transform: np.ndarray, offsets: np.ndarray, model_params: np.ndarray) -> np.ndarray:
    """Model parameters ``(F, P)`` → joint parameters ``(F, J, 7)``."""
    jp = model_params @ transform.T + offsets
    return jp.reshape(model_params.shape[0], -1, PARAMS_PER_JOINT)


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joints grouped by depth, so each group's parents are all in earlier groups."""
    parents = np.asarray(parents)
    depth = np.zeros(len(parents), np.int64)
    for j, p in enumerate(parents):
        if p >= j:
            raise ValueError(f"joint {j}'s parent {p} does not come before it")
        depth[j] = 0 if p < 0 else depth[p] + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)]


@dataclass(frozen=True)
class SkeletonState:
    """World transforms of every joint: ``p_world = t + s · R · p_local``."""

    rotation: np.ndarray     # (F, J, 3, 3)
    translation: np.ndarray  # (F, J, 3)
    scale: np.ndarray        # (F, J)

    def matrices(self) -> np.ndarray:
        """``(F, J, 4, 4)`` homogeneous world matrices (rotation times scale)."""
        F, J = self.scale.shape
        m = np.zeros((F, J, 4, 4))
        m[..., :3, :3] = self.rotation * self.scale[..., None, None]
        m[..., :3, 3] = self.translation
        m[..., 3, 3] = 1.0
        return m


def forward_kinematics(parents: np.ndarray, offsets: np.ndarray, pre_rotations: np.ndarray,
                       joint_params: np.ndarray, rest_scales: np.ndarray | None = None,
                       levels: list[np.ndarray] | None = None) -> SkeletonState:
    """Joint parameters ``(F, J, 7)`` → world :class:`SkeletonState` (float64)."""
    jp = np.asarray(joint_params, dtype=np.float64)
    F, J, _ = jp.shape
    local_t = offsets[None] + jp[..., :3]
    local_r = np.matmul(pre_rotations[None], euler_xyz_to_matrix(jp[..., 3:6]))
    local_s = np.exp2(jp[..., 6])
    if rest_scales is not None:
        local_s = local_s * rest_scales[None]
    R = np.empty((F, J, 3, 3))
    t = np.empty((F, J, 3))
    s = np.empty((F, J))
    for group in levels if levels is not None else depth_levels(parents):
        par = parents[group]
        if par[0] < 0:  # roots (a level is either all roots or none: depth 0)
            R[:, group], t[:, group], s[:, group] = local_r[:, group], local_t[:, group], local_s[:, group]
            continue
        pR, pt, ps = R[:, par], t[:, par], s[:, par]
        R[:, group] = np.matmul(pR, local_r[:, group])
        t[:, group] = pt + ps[..., None] * np.einsum("fjab,fjb->fja", pR, local_t[:, group])
        s[:, group] = ps * local_s[:, group]
    return SkeletonState(R, t, s)


def invert_rigid_scale(R: np.ndarray, t: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Inverse of ``p ↦ t + s R p`` as ``(..., 4, 4)`` matrices."""
    inv = np.zeros(R.shape[:-2] + (4, 4))
    Rt = np.swapaxes(R, -1, -2) / s[..., None, None]
    inv[..., :3, :3] = Rt
    inv[..., :3, 3] = -np.einsum("...ab,...b->...a", Rt, t)
    inv[..., 3, 3] = 1.0
    return inv
