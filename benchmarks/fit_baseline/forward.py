"""MHR's forward pass in float64 with analytic Jacobians, for fitting.

The forward model is MHR's (pose correctives enter as a fixed rest offset):

    jp = T·θ + c                      parameter transform (linear, sparse)
    (R_j, t_j, s_j) = FK(jp)          Momentum's JointState
    x_i = x̄_i + B_id·β + B_ex·ε       blendshapes (linear)
    v_i = Σ_k w_ik · A_k(θ) · x_i      LBS, A_k = world_k · bind_k⁻¹

Derivatives of a vertex moved by the joints below joint j (momentum's
``JointState`` derivatives), with W_ij = Σ_{k below j} w_ik and
P_ij = Σ_{k below j} w_ik A_k x_i:

    ∂v_i/∂t_jc = W_ij · s_p R_p e_c                (translation in the parent frame)
    ∂v_i/∂r_jc = u_jc × (P_ij − W_ij t_j)          (u_jc: the Euler axis in world)
    ∂v_i/∂sc_j = ln 2 · (P_ij − W_ij t_j)
    ∂v_i/∂β_s  = (Σ_k w_ik A_k[:3,:3]) · B_s,i

and ∂v/∂θ = ∂v/∂jp · T.
"""
from __future__ import annotations

import math

import numpy as np

from mhr_cli.model import Model
from mhr_cli.rotations import euler_xyz_to_matrix

LN2 = math.log(2.0)


def ancestors(parents: np.ndarray) -> np.ndarray:
    """``anc[j, k]``: joint k is j or one of j's ancestors."""
    J = len(parents)
    anc = np.zeros((J, J), bool)
    for j in range(J):
        anc[j, j] = True
        if parents[j] >= 0:
            anc[j] |= anc[parents[j]]
    return anc


class FitForward:
    """An MHR model prepared for fast float64 evaluation and Jacobians (no correctives)."""

    def __init__(self, model: Model, vertices: np.ndarray | None = None) -> None:
        """``vertices``: evaluate only this subset of the mesh (fitting a dense LOD on a sample)."""
        self.model = model
        d, sk, m = model.definition, model.skeleton, model.mesh
        sel = np.arange(m.num_vertices) if vertices is None else np.asarray(vertices, np.int64)
        self.subset = sel
        self.P = d.num_parameters
        self.J = sk.num_joints
        self.V = len(sel)
        self.NI = m.identity_shapes.shape[0]
        self.NE = m.expression_shapes.shape[0]
        self.N = self.P + self.NI + self.NE
        self.transform = d.transform
        self.offsets = d.offsets
        self.base = m.vertices[sel].astype(np.float64)
        self.id_shapes3 = m.identity_shapes[:, sel].astype(np.float64)
        self.ex_shapes3 = m.expression_shapes[:, sel].astype(np.float64)
        self.id_shapes = self.id_shapes3.reshape(self.NI, -1)   # (NI, 3V)
        self.ex_shapes = self.ex_shapes3.reshape(self.NE, -1)   # (NE, 3V)
        w = m.skin_weights[sel].astype(np.float64)
        idx = m.skin_indices[sel].astype(np.int64)
        w = np.where(w > 0, w, 0.0)
        self.skin_idx, self.skin_w = idx, w
        self.parents = sk.parents
        self._pairs_built = False  # the Jacobian's (vertex, joint) structure is built on first use
        lo, hi, lw = d.limit_arrays()
        self.lo, self.hi, self.lw = lo, hi, lw
        self._term_cache: dict[bytes, tuple] = {}
        self.expr_rows = np.flatnonzero(np.abs(self.ex_shapes3).sum((0, 2)) > 0)  # vertices expressions move

    def _ensure_pairs(self) -> None:
        """(vertex, joint) pairs and the terms of ∂v/∂θ; built once, only for rigs that need Jacobians."""
        if self._pairs_built:
            return
        self._pairs_built = True
        idx, w = self.skin_idx, self.skin_w
        Tj = self.transform.reshape(self.J, 7, self.P)
        active = np.abs(Tj).sum((1, 2)) > 0
        anc = ancestors(self.parents)
        below = anc[idx] & (w > 0)[..., None]          # (V, K, J): slot's joint is at or below j
        pair = below.any(1) & active[None]
        self.pv, self.pj = np.nonzero(pair)
        self.pw = np.where(below[self.pv, :, self.pj], w[self.pv], 0.0)  # (Npairs, K)
        self.pW = self.pw.sum(1)
        # Terms of ∂v/∂θ: (pair, channel, parameter, coefficient) for every nonzero of T in the pair's joint.
        jj, cc, pp = np.nonzero(Tj)
        coef = Tj[jj, cc, pp]
        order = np.argsort(jj, kind="stable")
        jj, cc, pp, coef = jj[order], cc[order], pp[order], coef[order]
        count = np.bincount(jj, minlength=self.J)
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        reps = count[self.pj]
        first = np.repeat(start[self.pj], reps)
        within = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
        t = first + within
        self.t_pair = np.repeat(np.arange(len(self.pj)), reps)
        self.t_c, self.t_p, self.t_coef = cc[t], pp[t], coef[t]
        self.t_vert = self.pv[self.t_pair]

    def restrict(self, rows: np.ndarray) -> "FitForward":
        """The same rig on a subset of its vertices (``rows`` index this rig's vertices), by slicing."""
        self._ensure_pairs()
        rows = np.asarray(rows, np.int64)
        out = object.__new__(FitForward)
        out.__dict__.update(self.__dict__)
        out.subset = self.subset[rows]
        out.V = len(rows)
        out.base = self.base[rows]
        out.id_shapes3, out.ex_shapes3 = self.id_shapes3[:, rows], self.ex_shapes3[:, rows]
        out.id_shapes = out.id_shapes3.reshape(self.NI, -1)
        out.ex_shapes = out.ex_shapes3.reshape(self.NE, -1)
        out.skin_idx, out.skin_w = self.skin_idx[rows], self.skin_w[rows]
        new_index = np.full(self.V, -1)
        new_index[rows] = np.arange(len(rows))
        keep = new_index[self.pv] >= 0
        pair_index = np.cumsum(keep) - 1
        out.pv, out.pj = new_index[self.pv[keep]], self.pj[keep]
        out.pw, out.pW = self.pw[keep], self.pW[keep]
        kt = keep[self.t_pair]
        out.t_pair = pair_index[self.t_pair[kt]]
        out.t_c, out.t_p, out.t_coef = self.t_c[kt], self.t_p[kt], self.t_coef[kt]
        out.t_vert = out.pv[out.t_pair]
        out._term_cache = {}
        out.expr_rows = np.flatnonzero(np.abs(out.ex_shapes3).sum((0, 2)) > 0)
        return out

    # -- forward -------------------------------------------------------------------
    def forward(self, x: np.ndarray, rest_offset: np.ndarray | None = None) -> dict:
        """Evaluate one frame (``x`` = pose ‖ identity ‖ expression); returns vertices and the cache.

        ``rest_offset`` (V, 3) is added to the rest surface (the pose correctives, held fixed).
        """
        P, NI = self.P, self.NI
        pose, ident, expr = x[:P], x[P:P + NI], x[P + NI:]
        jp = (self.transform @ pose + self.offsets).reshape(1, self.J, 7)
        state = self.model.skeleton_state(jp)
        A = self.model.skinning_transforms(state)[0, :, :3, :]          # (J, 3, 4)
        rest = self.base + (ident @ self.id_shapes + expr @ self.ex_shapes).reshape(self.V, 3)
        if rest_offset is not None:
            rest = rest + rest_offset
        Ak = A[self.skin_idx]                                          # (V, K, 3, 4)
        p_slot = np.einsum("vkab,vb->vka", Ak[..., :3], rest) + Ak[..., 3]
        verts = np.einsum("vk,vka->va", self.skin_w, p_slot)
        return {"x": x, "jp": jp[0], "R": state.rotation[0], "t": state.translation[0], "s": state.scale[0],
                "Ak": Ak, "p_slot": p_slot, "verts": verts}

    def _axes(self, c: dict) -> tuple[np.ndarray, np.ndarray]:
        """World translation directions (J, 3, 3) and rotation axes (J, 3, 3), per channel (rows)."""
        R, s, par = c["R"], c["s"], self.parents
        Rp = np.where((par >= 0)[:, None, None], R[np.maximum(par, 0)], np.eye(3))
        sp_ = np.where(par >= 0, s[np.maximum(par, 0)], 1.0)
        trans = np.swapaxes(Rp * sp_[:, None, None], 1, 2)            # row c = s_p R_p e_c
        ang = c["jp"][:, 3:6]
        M = Rp @ self.model.skeleton.pre_rotations                     # R_p · Rpre
        Rz = euler_xyz_to_matrix(np.stack([0 * ang[:, 0], 0 * ang[:, 0], ang[:, 2]], -1))
        Ry = euler_xyz_to_matrix(np.stack([0 * ang[:, 0], ang[:, 1], 0 * ang[:, 0]], -1))
        Mz = M @ Rz
        rot = np.stack([(Mz @ Ry)[:, :, 0], Mz[:, :, 1], M[:, :, 2]], axis=1)  # u_x, u_y, u_z
        return trans, rot

    def channel_jacobian(self, c: dict) -> np.ndarray:
        """∂v/∂(joint channel) for every (vertex, joint) pair: ``(Npairs, 7, 3)``."""
        self._ensure_pairs()
        trans, rot = self._axes(c)
        pj = self.pj
        Ppair = np.einsum("nk,nka->na", self.pw, c["p_slot"][self.pv])
        d = Ppair - self.pW[:, None] * c["t"][pj]
        out = np.empty((len(pj), 7, 3))
        out[:, 0:3] = self.pW[:, None, None] * trans[pj]
        out[:, 3:6] = np.cross(rot[pj], d[:, None, :])
        out[:, 6] = LN2 * d
        return out

    def _terms(self, free_pose: np.ndarray, n: int) -> tuple:
        self._ensure_pairs()
        key = free_pose.tobytes() + n.to_bytes(4, "little")
        if key not in self._term_cache:
            col = np.full(self.P, -1)
            col[free_pose] = np.arange(len(free_pose))
            keep = col[self.t_p] >= 0
            base = (self.t_vert[keep] * 3) * n + col[self.t_p[keep]]   # row (vertex, x) of a column
            self._term_cache[key] = (self.t_pair[keep], self.t_c[keep], self.t_coef[keep],
                                     np.concatenate([base, base + n, base + 2 * n]))
        return self._term_cache[key]

    def jacobian(self, c: dict, free: np.ndarray) -> np.ndarray:
        """``∂vertices/∂x[free]`` as a dense ``(V·3, n)`` matrix (rows vertex-major, xyz; columns in ``free``'s order)."""
        free = np.asarray(free)
        if np.any(np.diff(free) < 0):
            order = np.argsort(free, kind="stable")
            Js = self.jacobian(c, free[order])
            out = np.empty_like(Js)
            out[:, order] = Js
            return out
        P, NI = self.P, self.NI
        fp = free[free < P]
        fi = free[(free >= P) & (free < P + NI)] - P
        fe = free[free >= P + NI] - P - NI
        n = len(free)
        if len(fp):
            Jc = self.channel_jacobian(c)
            tp, tc, tcoef, flat = self._terms(fp, n)
            vals = Jc[tp, tc] * tcoef[:, None]                          # (M, 3)
            J = np.bincount(flat, weights=vals.T.ravel(), minlength=self.V * 3 * n).reshape(self.V, 3, n)
        else:
            J = np.zeros((self.V, 3, n))
        if len(fi) or len(fe):
            L = np.einsum("vk,vkab->vab", self.skin_w, c["Ak"][..., :3])  # blended linear part
            if len(fi):
                J[:, :, len(fp):len(fp) + len(fi)] = np.einsum("vab,svb->vas", L, self.id_shapes3[fi])
            if len(fe):
                rows = self.expr_rows
                J[rows, :, len(fp) + len(fi):] = np.einsum("vab,svb->vas", L[rows], self.ex_shapes3[fe][:, rows])
        return J.reshape(self.V * 3, n)

    # -- parameter groups ----------------------------------------------------------
    def pose_indices(self, *sets: str, exclude: tuple[str, ...] = ()) -> np.ndarray:
        d = self.model.definition
        names = d.parameter_names
        chosen = set()
        for s in sets:
            chosen |= set(d.parameter_sets.get(s, []))
        if not sets:
            chosen = set(names)
        for s in exclude:
            chosen -= set(d.parameter_sets.get(s, []))
        return np.array([i for i, n in enumerate(names) if n in chosen], np.int64)

    @property
    def identity_indices(self) -> np.ndarray:
        return np.arange(self.P, self.P + self.NI)

    @property
    def expression_indices(self) -> np.ndarray:
        return np.arange(self.P + self.NI, self.N)
