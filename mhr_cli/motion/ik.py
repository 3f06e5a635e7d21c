"""Inverse kinematics on joint positions, solved with the project's Levenberg-Marquardt.

:class:`JointTargets` is a problem for :func:`mhr_cli.fit.solve.levenberg_marquardt`: joints
pulled towards target positions, the parameters held near a reference pose, soft joint
limits. Its joint-position Jacobians follow :mod:`mhr_cli.fit.forward` (momentum's
``JointState`` derivatives), for a joint ``i`` and each channel of a joint ``k`` at or above it:

    ∂p_i/∂t_kc  = s_p R_p e_c              (translation, in the parent frame of k)
    ∂p_i/∂r_kc  = u_kc × (p_i − t_k)       (u_kc: the Euler axis c of k, in world)
    ∂p_i/∂sc_k  = ln 2 · (p_i − t_k)       (k strictly above i)

and ``∂p/∂θ = ∂p/∂jp · T`` through the parameter transform.
"""
from __future__ import annotations

import math

import numpy as np

from mhr_cli.fit.forward import ancestors
from mhr_cli.fit.options import FitOptions
from mhr_cli.fit.solve import levenberg_marquardt
from mhr_cli.kinematics import compose_world, depth_levels, local_transforms
from mhr_cli.model import Model
from mhr_cli.rotations import euler_xyz_to_matrix

LN2 = math.log(2.0)
SOLVER = FitOptions(tolerance=1e-7)    # only the LM settings (floor, decrease, tolerance) are used


class JointRig:
    """A model prepared for joint-position IK: transform, ancestry, axis maths (shared by the frames).

    With ``joints``, only those joints and their ancestors are evaluated (the others cannot move
    them): a foot's IK needs 9 of MHR's 127 joints.
    """

    def __init__(self, model: Model, joints: np.ndarray | None = None):
        self.model = model
        d, sk = model.definition, model.skeleton
        J, self.P = sk.num_joints, d.num_parameters
        if joints is None:
            keep = np.arange(J)
        else:
            keep = np.flatnonzero(ancestors(sk.parents)[np.asarray(joints, np.int64)].any(axis=0))
        self.keep = keep
        self.slot = np.full(J, -1)
        self.slot[keep] = np.arange(len(keep))
        self.J = len(keep)
        rows = (7 * keep[:, None] + np.arange(7)).reshape(-1)
        self.transform = d.transform[rows]
        self.offsets_p = d.offsets[rows]
        self.T = self.transform.reshape(self.J, 7, self.P)
        self.parents = np.where(sk.parents[keep] >= 0, self.slot[np.maximum(sk.parents[keep], 0)], -1)
        self.levels = depth_levels(self.parents)
        self.anc = ancestors(self.parents)
        self.offsets, self.pre, self.rest_scales = sk.offsets[keep], sk.pre_rotations[keep], sk.rest_scales[keep]
        self.lo, self.hi, _ = d.limit_arrays()

    def forward(self, x: np.ndarray) -> dict:
        jp = (self.transform @ x + self.offsets_p).reshape(1, self.J, 7)
        loc = local_transforms(self.offsets, self.pre, jp, self.rest_scales)
        if self.J > 32:   # the whole skeleton: by levels
            st = compose_world(self.parents, loc, self.levels)
            return {"x": x, "jp": jp[0], "R": st.rotation[0], "t": st.translation[0], "s": st.scale[0]}
        # a short chain: joint by joint is faster than numpy's per-level overhead
        Rl, tl, sl = loc.rotation[0], loc.translation[0], loc.scale[0]
        R, t, s = np.empty((self.J, 3, 3)), np.empty((self.J, 3)), np.empty(self.J)
        for j, p in enumerate(self.parents):
            if p < 0:
                R[j], t[j], s[j] = Rl[j], tl[j], sl[j]
            else:
                R[j] = R[p] @ Rl[j]
                t[j] = t[p] + s[p] * (R[p] @ tl[j])
                s[j] = s[p] * sl[j]
        return {"x": x, "jp": jp[0], "R": R, "t": t, "s": s}

    def axes(self, c: dict) -> tuple[np.ndarray, np.ndarray]:
        """World translation directions and rotation axes per joint and channel ``(J, 3, 3)`` (rows)."""
        R, s, par = c["R"], c["s"], self.parents
        Rp = np.where((par >= 0)[:, None, None], R[np.maximum(par, 0)], np.eye(3))
        sp_ = np.where(par >= 0, s[np.maximum(par, 0)], 1.0)
        trans = np.swapaxes(Rp * sp_[:, None, None], 1, 2)
        ang = c["jp"][:, 3:6]
        zero = np.zeros(len(ang))
        M = Rp @ self.pre
        Mz = M @ euler_xyz_to_matrix(np.stack([zero, zero, ang[:, 2]], -1))
        Ry = euler_xyz_to_matrix(np.stack([zero, ang[:, 1], zero], -1))
        rot = np.stack([(Mz @ Ry)[:, :, 0], Mz[:, :, 1], M[:, :, 2]], axis=1)
        return trans, rot

    def terms(self, free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nonzero transform entries of the free parameters: (column in ``free``, joint, channel, coefficient)."""
        sub = self.T[:, :, free]
        k, ch, col = np.nonzero(sub)
        return col, k, ch, sub[k, ch, col]


class JointTargets:
    """One frame's IK problem: ``Σ w_i |p_i(θ) − target_i|² + Σ λ_k (θ_k − θ_ref,k)² + soft limits``
    (``λ`` one number or one per parameter, in cm² per unit² of the parameter)."""

    def __init__(self, rig: JointRig, joints: np.ndarray, targets: np.ndarray, weights: np.ndarray,
                 reference: np.ndarray, regularisation: float | np.ndarray = 1.0,
                 limit_weight: float | np.ndarray = 100.0):
        self.rig = rig
        self.joints = rig.slot[np.asarray(joints, np.int64)]
        if np.any(self.joints < 0):
            raise ValueError("a target joint is not in the rig's evaluated joints")
        self.targets = np.asarray(targets, np.float64)
        self.w = np.asarray(weights, np.float64)
        self.ref = np.asarray(reference, np.float64)
        self.reg = np.broadcast_to(np.asarray(regularisation, np.float64), (rig.P,))
        self.limit_w = np.where(np.isfinite(rig.lo) | np.isfinite(rig.hi), np.broadcast_to(limit_weight, (rig.P,)), 0.0)
        self.opts = SOLVER
        self._terms: dict[bytes, tuple] = {}

    def forward(self, x: np.ndarray) -> dict:
        c = self.rig.forward(x)
        c["p"] = c["t"][self.joints]
        return c

    @staticmethod
    def retract(x: np.ndarray, free: np.ndarray, step: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[free] += step
        return out

    def _violation(self, x: np.ndarray) -> np.ndarray:
        return x - np.clip(x, self.rig.lo, self.rig.hi)

    def cost(self, c: dict) -> float:
        r = c["p"] - self.targets
        x = c["x"]
        v = self._violation(x)
        return float(self.w @ np.sum(r * r, axis=1) + self.reg @ ((x - self.ref) ** 2) + self.limit_w @ (v * v))

    def jacobian(self, c: dict, free: np.ndarray) -> np.ndarray:
        """``∂p/∂θ[free]`` ``(3n, m)`` for the target joints."""
        key = free.tobytes()
        if key not in self._terms:
            col, k, ch, coef = self.rig.terms(free)
            self._terms[key] = (col, k, ch, coef, ch < 3, (ch >= 3) & (ch < 6), ch == 6,
                                self.rig.anc[self.joints][:, k] * coef[None])   # (n, E)
        col, k, ch, coef, is_t, is_r, is_s, weight = self._terms[key]
        trans, rot = self.rig.axes(c)
        n, m = len(self.joints), len(free)
        t = c["t"]
        d = t[self.joints][:, None, :] - t[k][None]                # (n, E, 3)
        vec = np.zeros(d.shape)
        vec[:, is_t] = trans[k[is_t], ch[is_t]][None]
        u, v = rot[k[is_r], ch[is_r] - 3][None], d[:, is_r]
        vec[:, is_r] = np.stack([u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1], u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
                                 u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]], axis=-1)
        vec[:, is_s] = LN2 * d[:, is_s] * (k[is_s][None, :, None] != self.joints[:, None, None])
        vec *= weight[..., None]
        Jm = np.zeros((n, m, 3))
        for a in range(n):
            np.add.at(Jm[a], col, vec[a])
        return np.swapaxes(Jm, 1, 2).reshape(3 * n, m)

    def normal_equations(self, c: dict, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Jm = self.jacobian(c, free)
        r = (c["p"] - self.targets).reshape(-1)
        sw = np.repeat(self.w, 3)
        H = Jm.T @ (Jm * sw[:, None])
        g = Jm.T @ (r * sw)
        x = c["x"][free]
        H[np.diag_indices_from(H)] += self.reg[free]
        g += self.reg[free] * (x - self.ref[free])
        v = self._violation(c["x"])[free]
        lw = self.limit_w[free] * (v != 0)
        H[np.diag_indices_from(H)] += lw
        g += lw * v
        return H, g


def solve_joint_targets(rig: JointRig, pose: np.ndarray, free: np.ndarray, joints: np.ndarray,
                        targets: np.ndarray, weights: np.ndarray, iterations: int = 12,
                        regularisation: float | np.ndarray = 1.0,
                        limit_weight: float | np.ndarray = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """The pose ``(P,)`` nearest to ``pose`` (over ``free``) that puts ``joints`` on ``targets``;
    returns it and each joint's remaining distance (cm) to its target."""
    problem = JointTargets(rig, joints, targets, weights, pose, regularisation, limit_weight)
    x, c, _ = levenberg_marquardt(problem, np.asarray(pose, np.float64).copy(), np.asarray(free, np.int64),
                                  iterations)
    return x, np.linalg.norm(c["p"] - problem.targets, axis=1)
