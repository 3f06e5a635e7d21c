"""Moving the whole body rigidly: into a moving camera's world, or levelled onto the floor.

A rigid motion ``x → R x + t`` of the posed body changes only the root: its world rotation becomes
``R · W`` and its world position ``R p + t``. With the root's parent frame and pre-rotation fixed,
that is ``E' = Cᵀ R C E`` for the root's own rotation ``E`` (``C`` = parent rotation · pre-rotation) and
``t' = G⁻¹ (R p + t − p₀)`` for its translation channels (``p = p₀ + G t``, ``G`` the parent's rotation
and scale). Batched over frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mhr_cli.motion.so3 import qconj, qmul
from mhr_cli.motion.space import PoseSpace
from mhr_cli.rotations import matrix_to_quaternion


@dataclass(frozen=True)
class RootFrame:
    """Where the root sits in the world when its own rotation is the identity and its translation zero."""

    cq: np.ndarray       # (4,) C = parent rotation · pre-rotation, as a quaternion
    p0: np.ndarray       # (3,) the root's world position at zero translation
    G: np.ndarray        # (3, 3) world displacement of the root per unit of its translation channels

    @classmethod
    def of(cls, space: PoseSpace, skeleton_pose: np.ndarray) -> "RootFrame":
        """The root frame of a body (``skeleton_pose``'s skeleton parameters; the rest is ignored)."""
        model = space.model
        pose0 = np.where(space.skeleton, skeleton_pose, 0.0)[None]
        state = model.skeleton_state(model.joint_parameters(pose0))
        root = space.root
        parent = int(model.skeleton.parents[root])
        E0 = space.quaternions(pose0)[0, space.root_row]
        cq = qmul(matrix_to_quaternion(state.rotation[0, root]), qconj(E0))
        G = state.rotation[0, parent] * state.scale[0, parent] if parent >= 0 else np.eye(3)
        return cls(cq, state.translation[0, root].copy(), G)

    def move(self, q_root: np.ndarray, translation: np.ndarray, R: np.ndarray,
             t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The root's own rotation ``(F, 4)`` and translation channels ``(F, 3)`` after ``x → R x + t``
        (``R`` ``(3, 3)`` or ``(F, 3, 3)``, ``t`` ``(3,)`` or ``(F, 3)``)."""
        F = len(q_root)
        R = np.broadcast_to(R, (F, 3, 3))
        t = np.broadcast_to(t, (F, 3))
        qR = matrix_to_quaternion(np.ascontiguousarray(R))
        q = qmul(qconj(self.cq)[None], qmul(qR, qmul(self.cq[None], q_root)))
        p = self.p0 + translation @ self.G.T
        moved = np.einsum("fij,fj->fi", R, p) + t
        return q, np.linalg.solve(self.G, (moved - self.p0).T).T


__all__ = ["RootFrame"]
