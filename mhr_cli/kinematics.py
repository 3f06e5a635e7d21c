"""Parameter transform and forward kinematics, in Momentum's conventions.

Per joint the 7 joint parameters are ``tx ty tz rx ry rz sc``. The local
transform is ``T(offset + t) · Rpre · Rz(rz) · Ry(ry) · Rx(rx) · S(2^sc)`` and
``world = parent · local`` (momentum's ``JointState::set``). Scale is uniform,
so a world transform is kept as (rotation R, translation t, scale s) and a
point maps to ``t + s · R · p``. The local transform is exactly a TRS, which is
what file formats animate, so exporting needs no approximation.

All functions are pure and batched over a leading frame axis F.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mhr_cli.constants import PARAMS_PER_JOINT
from mhr_cli.rotations import euler_xyz_to_matrix


def apply_parameter_transform(transform: np.ndarray | sp.spmatrix, offsets: np.ndarray,
                              model_params: np.ndarray) -> np.ndarray:
    """Model parameters ``(F, P)`` → joint parameters ``(F, J, 7)`` (``transform`` dense or sparse ``(7J, P)``)."""
    if sp.issparse(transform):
        jp = np.asarray(transform @ np.ascontiguousarray(np.asarray(model_params, np.float64).T)).T + offsets
    else:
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
class LocalTRS:
    """Local joint transforms ``(F, J, …)``: translation (cm), rotation matrices, uniform scale."""

    translation: np.ndarray  # (F, J, 3)
    rotation: np.ndarray     # (F, J, 3, 3)
    scale: np.ndarray        # (F, J)


def local_transforms(offsets: np.ndarray, pre_rotations: np.ndarray, joint_params: np.ndarray,
                     rest_scales: np.ndarray | None = None) -> LocalTRS:
    """Joint parameters ``(F, J, 7)`` → every joint's local ``T(offset + t) · Rpre · R(euler) · S``."""
    jp = np.asarray(joint_params, dtype=np.float64)
    t = offsets[None] + jp[..., :3]
    R = np.matmul(pre_rotations[None], euler_xyz_to_matrix(jp[..., 3:6]))
    s = np.exp2(jp[..., 6])
    if rest_scales is not None:
        s = s * rest_scales[None]
    return LocalTRS(t, R, s)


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


def compose_world(parents: np.ndarray, local: LocalTRS, levels: list[np.ndarray] | None = None) -> SkeletonState:
    """Local transforms → world transforms down the hierarchy (``world = parent · local``).

    Joints are put in depth order, so each level is one contiguous slice and one 4×4 product
    (scale folded into the matrices, divided out of the rotation at the end): the Python work is
    per level, not per joint, and each frame's result is independent of the batch it is in.
    """
    parents = np.asarray(parents)
    levels = levels if levels is not None else depth_levels(parents)
    order = np.concatenate(levels)
    pos = np.empty(len(order), np.int64)
    pos[order] = np.arange(len(order))
    parent_pos = pos[np.maximum(parents[order], 0)]  # roots' entry unused
    ls = np.take(local.scale, order, axis=1)
    F, J = ls.shape
    L = np.zeros((F, J, 4, 4))
    np.multiply(np.take(local.rotation, order, axis=1), ls[..., None, None], out=L[..., :3, :3])
    L[..., :3, 3] = np.take(local.translation, order, axis=1)
    L[..., 3, 3] = 1.0
    world = np.empty_like(L)
    s = np.empty((F, J))
    a = 0
    for group in levels:
        b = a + len(group)
        if parents[group[0]] < 0:  # roots (a level is either all roots or none: depth 0)
            world[:, a:b], s[:, a:b] = L[:, a:b], ls[:, a:b]
        else:
            par = parent_pos[a:b]
            np.matmul(np.take(world, par, axis=1), L[:, a:b], out=world[:, a:b])
            np.multiply(np.take(s, par, axis=1), ls[:, a:b], out=s[:, a:b])
        a = b
    world = np.take(world, pos, axis=1)
    s = np.take(s, pos, axis=1)
    return SkeletonState(world[..., :3, :3] / s[..., None, None], world[..., :3, 3], s)


def forward_kinematics(parents: np.ndarray, offsets: np.ndarray, pre_rotations: np.ndarray,
                       joint_params: np.ndarray, rest_scales: np.ndarray | None = None,
                       levels: list[np.ndarray] | None = None) -> SkeletonState:
    """Joint parameters ``(F, J, 7)`` → world :class:`SkeletonState` (float64)."""
    return compose_world(parents, local_transforms(offsets, pre_rotations, joint_params, rest_scales), levels)

