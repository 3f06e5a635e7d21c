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
from mhr_cli.model import Model
from mhr_cli.rotations import euler_xyz_to_matrix

LN2 = math.log(2.0)
SOLVER = FitOptions(tolerance=1e-10)   # only the LM settings (floor, decrease, tolerance) are used


class JointRig:
    """A model prepared for joint-position IK: transform, ancestry, axis maths (shared by the frames)."""

    def __init__(self, model: Model):
        self.model = model
        d, sk = model.definition, model.skeleton
        self.J, self.P = sk.num_joints, d.num_parameters
        self.T = d.transform.reshape(self.J, 7, self.P)
        self.anc = ancestors(sk.parents)
        self.parents = sk.parents
        self.lo, self.hi, _ = d.limit_arrays()

    def forward(self, x: np.ndarray) -> dict:
        jp = (self.model.definition.transform @ x + self.model.definition.offsets).reshape(1, self.J, 7)
        st = self.model.skeleton_state(jp)
        return {"x": x, "jp": jp[0], "R": st.rotation[0], "t": st.translation[0], "s": st.scale[0]}

    def axes(self, c: dict) -> tuple[np.ndarray, np.ndarray]:
        """World translation directions and rotation axes per joint and channel ``(J, 3, 3)`` (rows)."""
        R, s, par = c["R"], c["s"], self.parents
        Rp = np.where((par >= 0)[:, None, None], R[np.maximum(par, 0)], np.eye(3))
        sp_ = np.where(par >= 0, s[np.maximum(par, 0)], 1.0)
        trans = np.swapaxes(Rp * sp_[:, None, None], 1, 2)
        ang = c["jp"][:, 3:6]
        zero = np.zeros(len(ang))
        M = Rp @ self.model.skeleton.pre_rotations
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
                 reference: np.ndarray, regularisation: float | np.ndarray = 1.0, limit_weight: float = 100.0):
        self.rig = rig
        self.joints = np.asarray(joints, np.int64)
        self.targets = np.asarray(targets, np.float64)
        self.w = np.asarray(weights, np.float64)
        self.ref = np.asarray(reference, np.float64)
        self.reg = np.broadcast_to(np.asarray(regularisation, np.float64), (rig.P,))
        self.limit_w = np.where(np.isfinite(rig.lo) | np.isfinite(rig.hi), limit_weight, 0.0)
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
            self._terms[key] = self.rig.terms(free)
        col, k, ch, coef = self._terms[key]
        trans, rot = self.rig.axes(c)
        n, m = len(self.joints), len(free)
        Jm = np.zeros((n, 3, m))
        t = c["t"]
        for a, i in enumerate(self.joints):
            above = self.rig.anc[i, k]
            d = c["t"][i] - t[k]                                     # (E, 3)
            vec = np.zeros((len(k), 3))
            is_t, is_r, is_s = ch < 3, (ch >= 3) & (ch < 6), ch == 6
            vec[is_t] = trans[k[is_t], ch[is_t]]
            vec[is_r] = np.cross(rot[k[is_r], ch[is_r] - 3], d[is_r])
            vec[is_s] = LN2 * d[is_s] * (k[is_s] != i)[:, None]
            vec *= (coef * above)[:, None]
            np.add.at(Jm[a].T, col, vec)
        return Jm.reshape(3 * n, m)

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
                        targets: np.ndarray, weights: np.ndarray, iterations: int = 20,
                        regularisation: float | np.ndarray = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The pose ``(P,)`` nearest to ``pose`` (over ``free``) that puts ``joints`` on ``targets``;
    returns it and each joint's remaining distance (cm) to its target."""
    problem = JointTargets(rig, joints, targets, weights, pose, regularisation)
    x, c, _ = levenberg_marquardt(problem, np.asarray(pose, np.float64).copy(), np.asarray(free, np.int64),
                                  iterations)
    return x, np.linalg.norm(c["p"] - problem.targets, axis=1)
