"""The model's parameters seen as motion: joint rotations, root translation, skeleton, the rest.

MHR's 204 parameters drive the joints through a linear parameter transform. For filtering,
the parameters split into

* the **skeleton** (proportions, shared by the clip: :func:`mhr_cli.motion.body.skeleton_mask`);
* the **root translation** (the ``translation`` set): ``t_root = A_t · θ_t`` in centimetres;
* the **rotations**: every other parameter that drives a joint's Euler channels. Each such
  joint's own rotation ``Rz·Ry·Rx`` (without its pre-rotation) is what is filtered, on SO(3);
  the parameters come back from the filtered joint angles by least squares
  (``θ = θ_ref + A⁺ (e − A θ_ref)``, exact when ``e`` is reachable, and keeping ``θ_ref``'s
  share along directions the joints do not see);
* anything else (parameters that drive nothing here) is filtered as plain numbers.
"""
from __future__ import annotations

import numpy as np

from mhr_cli.model import Model
from mhr_cli.motion.body import skeleton_mask
from mhr_cli.rotations import euler_xyz_to_matrix, matrix_to_euler_xyz, matrix_to_quaternion, quaternion_to_matrix

TWO_PI = 2.0 * np.pi
BLOCK = 512   # frames converted between Euler angles, matrices and quaternions at once (temporaries bounded)


class PoseSpace:
    """How one model's parameters split into skeleton, root translation, rotations and the rest."""

    def __init__(self, model: Model):
        d = model.definition
        J, P = model.skeleton.num_joints, d.num_parameters
        T = d.transform.reshape(J, 7, P)
        self.model = model
        self.skeleton = skeleton_mask(model)
        names = d.parameter_names
        tset = set(d.parameter_sets.get("translation", ())) or {"root_tx", "root_ty", "root_tz"}
        self.translation = np.array([i for i, n in enumerate(names) if n in tset], np.int64)
        rot_cols = (np.abs(T[:, 3:6]).sum(axis=(0, 1)) > 0) & ~self.skeleton
        rot_cols[self.translation] = False
        self.rotation = np.flatnonzero(rot_cols)
        self.joints = np.flatnonzero(np.abs(T[:, 3:6][:, :, self.rotation]).sum(axis=(1, 2)) > 0)
        used = np.zeros(P, bool)
        used[self.skeleton | rot_cols] = True
        used[self.translation] = True
        self.other = np.flatnonzero(~used)
        # joint Euler channels of the rotation joints ← rotation parameters
        self.A = T[self.joints, 3:6][:, :, self.rotation].reshape(3 * len(self.joints), len(self.rotation))
        self.A_pinv = np.linalg.pinv(self.A, rcond=1e-10)
        self.euler_offset = d.offsets.reshape(J, 7)[self.joints, 3:6]
        # the root: the joint the translation parameters move
        tr = np.abs(T[:, :3][:, :, self.translation]).sum(axis=(1, 2))
        self.root = int(np.argmax(tr)) if len(self.translation) else 0
        self.A_t = T[self.root, :3][:, self.translation]
        self.root_row = int(np.flatnonzero(self.joints == self.root)[0]) if self.root in self.joints else None
        # parameters that are one joint's Euler angle (coefficient ±1, nothing else): a whole turn added
        # to them is the same rotation, so they can be wrapped into their limits
        col = T.reshape(J * 7, P)
        nz = np.abs(col) > 0
        single = (nz.sum(axis=0) == 1) & np.isclose(np.abs(col).sum(axis=0), 1.0)
        channel = np.argmax(nz, axis=0) % 7
        self.wrappable = np.flatnonzero(single & (channel >= 3) & (channel < 6) & rot_cols)
        self._other_cols = np.setdiff1d(np.arange(P), self.rotation)
        T_other = T[self.joints, 3:6][:, :, self._other_cols]
        self._T_other = T_other if np.any(T_other) else None
        lo, hi, _ = d.limit_arrays()
        self.lo, self.hi = lo, hi

    # -- rotations ---------------------------------------------------------------------
    def euler(self, pose: np.ndarray) -> np.ndarray:
        """The rotation joints' own Euler angles ``(F, Jr, 3)`` (rx, ry, rz) of parameters ``(F, P)``."""
        e = self.A @ pose[:, self.rotation].T
        return e.T.reshape(pose.shape[0], len(self.joints), 3) + self.euler_offset[None] + \
            self._other_rotation(pose)

    def _other_rotation(self, pose: np.ndarray) -> np.ndarray | float:
        """Euler contributions of parameters outside the rotation set (none in MHR; kept general)."""
        if self._T_other is None:
            return 0.0
        return np.einsum("jcp,fp->fjc", self._T_other, pose[:, self._other_cols])

    def quaternions(self, pose: np.ndarray) -> np.ndarray:
        """Rotation joints' own rotations as unit quaternions ``(F, Jr, 4)``, :data:`BLOCK` frames at a
        time (each frame's conversion is its own: the temporaries do not grow with the clip)."""
        q = np.empty((pose.shape[0], len(self.joints), 4))
        for f0 in range(0, len(q), BLOCK):
            q[f0:f0 + BLOCK] = matrix_to_quaternion(euler_xyz_to_matrix(self.euler(pose[f0:f0 + BLOCK])))
        return q

    def rotation_parameters(self, q: np.ndarray, ref_pose: np.ndarray) -> np.ndarray:
        """Rotation parameters ``(F, R)`` whose joint rotations are closest to ``q`` ``(F, Jr, 4)``.

        Each joint's Euler angles are taken continuous along the frames, starting from (and
        staying near) those of ``ref_pose``; then least squares from ``ref_pose``'s values. In blocks
        of :data:`BLOCK` frames, the continuity carried from one block to the next.
        """
        out = np.empty((len(q), len(self.rotation)))
        prev: np.ndarray | None = None
        for f0 in range(0, len(q), BLOCK):
            b = slice(f0, f0 + BLOCK)
            e = matrix_to_euler_xyz(quaternion_to_matrix(q[b]))
            e = unwrap_euler(e, self.euler(ref_pose[b]) if prev is None else prev[None])
            prev = e[-1]
            e = e - self.euler_offset[None] - self._other_rotation(ref_pose[b])
            theta_ref = ref_pose[b, self.rotation]
            resid = e.reshape(e.shape[0], -1) - theta_ref @ self.A.T
            out[b] = theta_ref + resid @ self.A_pinv.T
        return out

    def wrap_into(self, pose: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """``pose`` with each single-angle parameter outside ``[lo, hi]`` moved by whole turns into
        them where that fits (the same rotation); a long turn of the body stays within ±π limits."""
        out = pose.copy()
        k = self.wrappable
        v = out[:, k]
        turns = np.where(v > hi[k], -np.ceil((v - hi[k]) / TWO_PI), np.where(v < lo[k], np.ceil((lo[k] - v) / TWO_PI), 0))
        w = v + turns * TWO_PI
        ok = (w >= lo[k]) & (w <= hi[k])
        out[:, k] = np.where(ok, w, v)
        return out

    # -- root translation ------------------------------------------------------------------
    def root_translation(self, pose: np.ndarray) -> np.ndarray:
        """The root joint's translation channels (cm) ``(F, 3)`` from the translation parameters."""
        return pose[:, self.translation] @ self.A_t.T

    def translation_parameters(self, t_cm: np.ndarray) -> np.ndarray:
        """Translation parameters ``(F, 3)`` that move the root by ``t_cm`` ``(F, 3)``."""
        return np.linalg.lstsq(self.A_t, np.asarray(t_cm, np.float64).T, rcond=None)[0].T


def _equivalent(e: np.ndarray) -> np.ndarray:
    """The other Euler XYZ triple of the same rotation: (rx + π, π − ry, rz + π)."""
    return np.stack([e[..., 0] + np.pi, np.pi - e[..., 1], e[..., 2] + np.pi], axis=-1)


def _nearest_turn(e: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return e + TWO_PI * np.round((ref - e) / TWO_PI)


def unwrap_euler(e: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Euler XYZ triples ``(F, J, 3)`` made continuous along the frames: each frame takes, among the
    equivalent triples (the two solutions, ± whole turns per angle), the one closest to the previous
    frame's choice, and the first frame the one closest to ``ref[0]`` (the unfiltered estimate)."""
    out = np.empty_like(e)
    prev = ref[0]
    for f in range(e.shape[0]):
        a = _nearest_turn(e[f], prev)
        b = _nearest_turn(_equivalent(e[f]), prev)
        pick = np.where((np.abs(b - prev).sum(-1) < np.abs(a - prev).sum(-1))[..., None], b, a)
        prev = out[f] = pick
    return out
