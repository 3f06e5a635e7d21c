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

and ∂v/∂θ = ∂v/∂jp · T. :meth:`FitForward.jacobian` assembles the dense ∂v/∂x (the
reference); the solvers use :meth:`FitForward.normal_products`, which evaluates only the
channels T drives (:class:`ChannelSet`) and forms JᵀWJ block by block
(:mod:`mhr_cli.fit.normal`).

For speed the world transforms are composed by pointer doubling (⌈log₂ depth⌉ batched
4×4 products instead of one per tree level) and LBS is one sparse product: every vertex's
blended transform Σ_k w_ik A_k applied to its rest position.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mhr_cli.fit.normal import BlockLayout
from mhr_cli.kinematics import local_transforms
from mhr_cli.model import Model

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


def doubling_rounds(parents: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rounds of :func:`compose_by_doubling`: (joints, the joint 2^k levels above each) per round k."""
    up = np.asarray(parents, np.int64).copy()
    rounds = []
    while (up >= 0).any():
        has = np.flatnonzero(up >= 0)
        rounds.append((has, up[has]))
        up[has] = up[up[has]]
    return rounds


def compose_by_doubling(rounds: list, local: np.ndarray) -> np.ndarray:
    """World transforms from local ones ``(J, 4, 4)`` by pointer doubling: ``world = parent · local`` down the tree.

    After round k each joint holds the product of itself and the 2^k − 1 joints above it, so a tree of
    depth D takes ⌈log₂ D⌉ batched products instead of D.
    """
    W = local.copy()
    for has, a in rounds:
        W[has] = np.matmul(np.take(W, a, axis=0), np.take(W, has, axis=0))
    return W


@dataclass(frozen=True)
class ChannelSet:
    """(vertex, joint) pair × channel derivatives to evaluate, rows by kind: translations, rotations, scales."""

    trans_row: np.ndarray     # translation rows: 3·joint + axis (a row of the (J·3, 3) directions), W_ij, i
    trans_W: np.ndarray
    trans_vertex: np.ndarray
    d_joint: np.ndarray       # the pairs whose P_ij − W_ij t_j the rotation and scale rows use: j, W_ij, i
    d_W: np.ndarray
    d_sum: sp.csr_matrix
    d_vertex: np.ndarray
    rot_d: np.ndarray         # rotation rows: which of those pairs, 3·joint + Euler axis
    rot_row: np.ndarray
    scale_d: np.ndarray       # scale rows: which of those pairs
    vertex: np.ndarray        # every row's vertex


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
        self._transform = sp.csr_matrix(d.transform)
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
        self._skin = self._skin_matrix()
        self.parents = sk.parents
        self.rounds = doubling_rounds(sk.parents)
        self._pairs_built = False  # the Jacobian's (vertex, joint) structure is built on first use
        lo, hi, lw = d.limit_arrays()
        self.lo, self.hi, self.lw = lo, hi, lw
        self._term_cache: dict[bytes, tuple] = {}
        self._layouts: dict[bytes, BlockLayout] = {}
        self.expr_rows = np.flatnonzero(np.abs(self.ex_shapes3).sum((0, 2)) > 0)  # vertices expressions move

    def _skin_matrix(self) -> sp.csr_matrix:
        """Sparse ``(V, J)`` skinning weights (LBS as one product with the joints' transforms)."""
        V, K = self.skin_w.shape
        m = sp.csr_matrix((self.skin_w.ravel(), (np.repeat(np.arange(V), K), self.skin_idx.ravel())),
                          shape=(V, self.J))
        m.eliminate_zeros()
        return m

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
        self._pair_sum = self._pair_sum_matrix()

    def _pair_sum_matrix(self, pairs: np.ndarray | None = None) -> sp.csr_matrix:
        """Sparse ``(pairs, V·K)``: row (i, j) sums vertex i's skinning slots at or below joint j (weights pw)."""
        pw, pv = (self.pw, self.pv) if pairs is None else (self.pw[pairs], self.pv[pairs])
        n, K = pw.shape
        m = sp.csr_matrix((pw.ravel(), (pv[:, None] * K + np.arange(K)).ravel(), np.arange(0, n * K + 1, K)),
                          shape=(n, self.V * K), copy=True)   # a copy: eliminate_zeros compacts in place
        m.eliminate_zeros()
        return m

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
        out._skin = out._skin_matrix()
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
        out._pair_sum = out._pair_sum_matrix()
        out._term_cache = {}
        out._layouts = {}
        out.expr_rows = np.flatnonzero(np.abs(out.ex_shapes3).sum((0, 2)) > 0)
        return out

    # -- forward -------------------------------------------------------------------
    def world_transforms(self, jp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One frame's joint parameters ``(J, 7)`` → world ``[s·R | t]`` ``(J, 4, 4)`` and scales s ``(J,)``
        (the model's local transforms, composed by doubling)."""
        sk = self.model.skeleton
        local = local_transforms(sk.offsets, sk.pre_rotations, jp[None], sk.rest_scales)
        L = np.zeros((self.J, 4, 4))
        L[:, :3, :3] = local.rotation[0] * local.scale[0, :, None, None]
        L[:, :3, 3] = local.translation[0]
        L[:, 3, 3] = 1.0
        W = compose_by_doubling(self.rounds, L)
        scale = local.scale[0].copy()
        for has, a in self.rounds:
            scale[has] = scale[a] * scale[has]
        return W, scale

    def forward(self, x: np.ndarray, rest_offset: np.ndarray | None = None) -> dict:
        """Evaluate one frame (``x`` = pose ‖ identity ‖ expression); returns vertices and the cache.

        ``rest_offset`` (V, 3) is added to the rest surface (the pose correctives, held fixed).
        """
        P, NI = self.P, self.NI
        pose, ident, expr = x[:P], x[P:P + NI], x[P + NI:]
        jp = (self._transform @ pose + self.offsets).reshape(self.J, 7)
        W, scale = self.world_transforms(jp)
        A = np.matmul(W, self.model.inverse_bind)[:, :3, :]            # (J, 3, 4) skinning transforms
        rest = self.base + (ident @ self.id_shapes + expr @ self.ex_shapes).reshape(self.V, 3)
        if rest_offset is not None:
            rest = rest + rest_offset
        blend = (self._skin @ A.reshape(self.J, 12)).reshape(self.V, 3, 4)   # Σ_k w_ik A_k per vertex
        verts = np.einsum("vab,vb->va", blend[:, :, :3], rest) + blend[:, :, 3]
        return {"x": x, "jp": jp, "R": W[:, :3, :3] / scale[:, None, None], "t": W[:, :3, 3], "s": scale,
                "A": A, "rest": rest, "blend": blend, "verts": verts}

    def slot_positions(self, c: dict) -> np.ndarray:
        """``A_k x_i`` for every skinning slot (vertex i, its k-th joint), ``(V·K, 3)``."""
        Ak = np.take(c["A"], self.skin_idx, axis=0)                    # (V, K, 3, 4)
        return (np.einsum("vkab,vb->vka", Ak[..., :3], c["rest"]) + Ak[..., 3]).reshape(-1, 3)

    def _axes(self, c: dict) -> tuple[np.ndarray, np.ndarray]:
        """World translation directions (J, 3, 3) and rotation axes (J, 3, 3), per channel (rows).

        With M = R_parent · Rpre and local rotation Rz·Ry·Rx: u_z = M e_z, u_y = M Rz e_y,
        u_x = M Rz Ry e_x (each Euler axis as the rotations before it have moved it).
        """
        R, s, par = c["R"], c["s"], self.parents
        Rp = np.where((par >= 0)[:, None, None], R[np.maximum(par, 0)], np.eye(3))
        sp_ = np.where(par >= 0, s[np.maximum(par, 0)], 1.0)
        trans = np.swapaxes(Rp * sp_[:, None, None], 1, 2)            # row c = s_p R_p e_c
        M = Rp @ self.model.skeleton.pre_rotations
        ang = c["jp"][:, 4:6]
        cy, cz = np.cos(ang[:, 0])[:, None], np.cos(ang[:, 1])[:, None]
        sy, sz = np.sin(ang[:, 0])[:, None], np.sin(ang[:, 1])[:, None]
        m0, m1, m2 = M[:, :, 0], M[:, :, 1], M[:, :, 2]
        rot = np.stack([cz * cy * m0 + sz * cy * m1 - sy * m2, cz * m1 - sz * m0, m2], axis=1)
        return trans, rot

    def channel_jacobian(self, c: dict) -> np.ndarray:
        """∂v/∂(joint channel) for every (vertex, joint) pair: ``(Npairs, 7, 3)`` (the dense reference)."""
        self._ensure_pairs()
        trans, rot = self._axes(c)
        pj = self.pj
        d = self._pair_sum @ self.slot_positions(c) - self.pW[:, None] * c["t"][pj]   # P_ij − W_ij t_j
        out = np.empty((len(pj), 7, 3))
        out[:, 0:3] = self.pW[:, None, None] * trans[pj]
        out[:, 3:6] = np.cross(rot[pj], d[:, None, :])
        out[:, 6] = LN2 * d
        return out

    def channel_set(self, pairs: np.ndarray, channels: np.ndarray) -> tuple[ChannelSet, np.ndarray]:
        """Prepare :meth:`channel_values` for the derivatives of (pair, channel) combinations; returns the
        set and the row of each combination in its values."""
        self._ensure_pairs()
        pairs, channels = np.asarray(pairs, np.int64), np.asarray(channels, np.int64)
        kind = np.where(channels < 3, 0, np.where(channels < 6, 1, 2))   # translation, rotation, scale
        order = np.argsort(kind, kind="stable")
        rows = np.empty(len(pairs), np.int64)
        rows[order] = np.arange(len(pairs))
        p, ch, k = pairs[order], channels[order], kind[order]
        need_d = np.unique(p[k > 0])
        d_of = np.full(len(self.pv), -1)
        d_of[need_d] = np.arange(len(need_d))
        t, r = k == 0, k == 1
        cs = ChannelSet(trans_row=3 * self.pj[p[t]] + ch[t], trans_W=self.pW[p[t]], trans_vertex=self.pv[p[t]],
                        d_joint=self.pj[need_d], d_W=self.pW[need_d], d_sum=self._pair_sum_matrix(need_d),
                        d_vertex=self.pv[need_d],
                        rot_d=d_of[p[r]], rot_row=3 * self.pj[p[r]] + ch[r] - 3, scale_d=d_of[p[k == 2]],
                        vertex=self.pv[p])
        return cs, rows

    def channel_values(self, c: dict, cs: ChannelSet, sw: np.ndarray) -> np.ndarray:
        """The derivatives of a :class:`ChannelSet` at evaluation ``c``, each times its vertex's √weight
        ``sw``: ``(rows, 3)``, only the channels the parameter transform drives (a third of the 7 per joint)."""
        trans, rot = self._axes(c)
        nt, nr = len(cs.trans_row), len(cs.rot_row)
        out = np.empty((len(cs.vertex), 3))
        out[:nt] = (cs.trans_W * sw[cs.trans_vertex])[:, None] * np.take(trans.reshape(-1, 3), cs.trans_row, axis=0)
        d = cs.d_sum @ self.slot_positions(c) - cs.d_W[:, None] * np.take(c["t"], cs.d_joint, axis=0)
        d *= sw[cs.d_vertex][:, None]                                                      # √w (P_ij − W_ij t_j)
        u, dr = np.take(rot.reshape(-1, 3), cs.rot_row, axis=0), np.take(d, cs.rot_d, axis=0)
        out[nt:nt + nr, 0] = u[:, 1] * dr[:, 2] - u[:, 2] * dr[:, 1]                      # u × d
        out[nt:nt + nr, 1] = u[:, 2] * dr[:, 0] - u[:, 0] * dr[:, 2]
        out[nt:nt + nr, 2] = u[:, 0] * dr[:, 1] - u[:, 1] * dr[:, 0]
        out[nt + nr:] = LN2 * np.take(d, cs.scale_d, axis=0)
        return out

    def pose_terms(self, col: np.ndarray) -> tuple[np.ndarray, ...]:
        """The terms of ∂v/∂θ in the parameters with a column ``col[p] ≥ 0``: pair, channel, coefficient,
        vertex and column of each (∂v_i/∂θ_p = Σ coefficient · ∂v_i/∂(channel of the pair's joint))."""
        self._ensure_pairs()
        keep = col[self.t_p] >= 0
        return self.t_pair[keep], self.t_c[keep], self.t_coef[keep], self.t_vert[keep], col[self.t_p[keep]]

    def _terms(self, free_pose: np.ndarray, n: int) -> tuple:
        key = free_pose.tobytes() + n.to_bytes(4, "little")
        if key not in self._term_cache:
            col = np.full(self.P, -1)
            col[free_pose] = np.arange(len(free_pose))
            pair, chan, coef, vert, tcol = self.pose_terms(col)
            base = (vert * 3) * n + tcol   # row (vertex, x) of a column
            self._term_cache[key] = (pair, chan, coef, np.concatenate([base, base + n, base + 2 * n]))
        return self._term_cache[key]

    def blended_linear(self, c: dict) -> np.ndarray:
        """``L_i = Σ_k w_ik A_k[:3, :3]`` (V, 3, 3): how a rest-surface offset of vertex i moves it."""
        return c["blend"][:, :, :3]

    def layout(self, free: np.ndarray) -> BlockLayout:
        """The block-sparse layout of ``∂v/∂x[free]`` (built once per free set)."""
        free = np.asarray(free, np.int64)
        key = free.tobytes()
        if key not in self._layouts:
            self._layouts[key] = BlockLayout(self, free)
        return self._layouts[key]

    def normal_products(self, c: dict, free: np.ndarray, w: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``JᵀWJ`` and ``JᵀWr`` for ``J = ∂v/∂x[free]``, per-vertex weights ``w`` and residuals ``r`` (V, 3),
        block by block (:mod:`mhr_cli.fit.normal`); equal to the dense products of :meth:`jacobian`."""
        layout = self.layout(free)
        sw = np.sqrt(w)
        return layout.products(layout.fill(self, c, sw), (r * sw[:, None]).ravel())

    def jacobian(self, c: dict, free: np.ndarray) -> np.ndarray:
        """``∂vertices/∂x[free]`` as a dense ``(V·3, n)`` matrix (rows vertex-major, xyz; columns in ``free``'s order):
        the reference for :meth:`normal_products` (which the solvers use)."""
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
            L = self.blended_linear(c)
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
