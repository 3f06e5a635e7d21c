"""Fitting MHR parameters to target meshes: Levenberg-Marquardt with analytic Jacobians.

The unknowns of a frame are the 204 model parameters θ (pose and skeleton
scale), 45 identity and 72 expression coefficients. The forward model is MHR's
without pose correctives (see :func:`Rig.forward`):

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

and ∂v/∂θ = ∂v/∂jp · T. The objective is a robust (Geman-McClure or Huber,
by IRLS) sum over vertices, plus soft joint-limit penalties and small priors on
identity and expression; it is solved in stages (rigid, body, everything).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from mhr_cli.errors import FitError
from mhr_cli.kinematics import euler_xyz_to_matrix, matrix_to_euler_xyz

LN2 = math.log(2.0)


@dataclass
class FitOptions:
    """Objective and solver settings (lengths in cm)."""

    robust: str = "gm"            # gm (Geman-McClure) | huber | none
    sigma: float = 1.0            # floor of the robust scale, cm
    sigma_factor: float = 3.0     # robust scale = max(sigma, factor · median residual) per stage
    limit_weight: float = 10.0    # per vertex, cm² per (unit of parameter)²
    identity_prior: float = 1e-4  # per vertex, cm² per unit²
    expression_prior: float = 1e-4
    max_iterations: tuple[int, int, int] = (6, 2, 25)   # rigid, each body level, all
    warm_iterations: int = 12
    warm_tolerance: float = 1e-4  # a warm start is close: stop once an iteration gains < 0.01 %
    tolerance: float = 1e-7       # relative decrease of the objective that counts as converged
    restage_error: float = 10.0   # cm: a warm start worse than this (median) is re-fitted in stages
    max_fit_vertices: int | None = 2000  # denser meshes are fitted on a fixed sample of this many vertices
    hands_in_levels: bool = True  # fingers join the coarse-to-fine levels (else only the last stage)
    lm_decrease: float = 1 / 3   # smallest factor λ shrinks by after a good step (Nielsen: 1/3)
    lm_floor: float = 1e-6       # damping on every variable, relative to the largest curvature: tames
    #                              near-singular directions (e.g. finger scale vs finger pose) that would
    #                              otherwise make the first Gauss-Newton steps of a stage overshoot
    correctives: bool = True      # include the model's pose correctives (when it has them)
    corrective_rounds: int = 2
    corrective_iterations: int = 6   # LM iterations per corrective round
    warm_corrective_rounds: int = 0  # extra rounds after a warm start (it starts with the predicted pose's correctives)


@dataclass
class FitResult:
    """Parameters of F frames and their per-frame mean vertex error (mm)."""

    identity: np.ndarray          # (F, 45)
    pose: np.ndarray              # (F, P)
    expression: np.ndarray        # (F, 72)
    vertex_error_mm: np.ndarray   # (F,) mean per-vertex distance to the target
    vertex_error_max_mm: np.ndarray  # (F,)
    iterations: np.ndarray        # (F,)
    notes: list[str] = field(default_factory=list)
    correctives: bool = False     # whether the fit included the model's pose correctives


def _ancestors(parents: np.ndarray) -> np.ndarray:
    J = len(parents)
    anc = np.zeros((J, J), bool)
    for j in range(J):
        anc[j, j] = True
        if parents[j] >= 0:
            anc[j] |= anc[parents[j]]
    return anc


class Rig:
    """An MHR model prepared for fast float64 evaluation and Jacobians (no correctives)."""

    def __init__(self, model, vertices: np.ndarray | None = None) -> None:  # noqa: ANN001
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
        self.parents = sk.parents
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
        anc = _ancestors(self.parents)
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

    def restrict(self, rows: np.ndarray) -> "Rig":
        """The same rig on a subset of its vertices (``rows`` index this rig's vertices), by slicing."""
        self._ensure_pairs()
        rows = np.asarray(rows, np.int64)
        out = object.__new__(Rig)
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


# -- objective ------------------------------------------------------------------------

def robust_weights(e: np.ndarray, kind: str, sigma: float) -> np.ndarray:
    """IRLS weights ρ'(e)/(2e) of the per-vertex distances ``e``."""
    if kind == "gm":
        return (sigma * sigma / (sigma * sigma + e * e)) ** 2
    if kind == "huber":
        return np.where(e <= sigma, 1.0, sigma / np.maximum(e, 1e-12))
    return np.ones_like(e)


def robust_cost(e: np.ndarray, kind: str, sigma: float) -> np.ndarray:
    """ρ(e) per vertex (equal to e² for small e)."""
    if kind == "gm":
        s2 = sigma * sigma
        return s2 * e * e / (s2 + e * e)
    if kind == "huber":
        return np.where(e <= sigma, e * e, 2 * sigma * e - sigma * sigma)
    return e * e


def gram(Jw: np.ndarray, sparse_cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``JwᵀJw`` using that the trailing ``sparse_cols`` (expressions) are zero outside vertex ``rows``."""
    k = int(sparse_cols.sum())
    if k == 0 or len(rows) * 3 > 0.6 * Jw.shape[0] or not np.all(sparse_cols[len(sparse_cols) - k:]):
        return Jw.T @ Jw
    n = Jw.shape[1] - k
    r3 = (3 * rows[:, None] + np.arange(3)).ravel()
    H = np.empty((Jw.shape[1],) * 2)
    Ja = Jw[:, :n]
    Je = Jw[r3, n:]
    H[:n, :n] = Ja.T @ Ja
    H[:n, n:] = Ja[r3].T @ Je
    H[n:, :n] = H[:n, n:].T
    H[n:, n:] = Je.T @ Je
    return H


class Problem:
    """One frame's objective: robust vertex term + joint limits + priors."""

    def __init__(self, rig: Rig, target: np.ndarray, weights: np.ndarray | None, opts: FitOptions):
        self.rig, self.target, self.opts = rig, np.asarray(target, np.float64), opts
        self.vw = np.ones(rig.V) if weights is None else np.asarray(weights, np.float64)
        veff = float(self.vw.sum())
        self.limit_w = opts.limit_weight * veff * rig.lw
        self.limit_w = np.where(np.isfinite(rig.lo) | np.isfinite(rig.hi), self.limit_w, 0.0)
        self.prior = np.zeros(rig.N)
        self.prior[rig.identity_indices] = opts.identity_prior * veff
        self.prior[rig.expression_indices] = opts.expression_prior * veff
        self.sigma = opts.sigma
        self.kind = opts.robust
        self.rest_offset: np.ndarray | None = None  # pose correctives of the current estimate

    def forward(self, x: np.ndarray) -> dict:
        return self.rig.forward(x, self.rest_offset)

    @staticmethod
    def retract(x: np.ndarray, free: np.ndarray, step: np.ndarray) -> np.ndarray:
        """``x`` moved by ``step`` on the free variables (plain addition: MHR's parameters are Euclidean)."""
        out = x.copy()
        out[free] += step
        return out

    def errors(self, c: dict) -> np.ndarray:
        return np.linalg.norm(c["verts"] - self.target, axis=1)

    def cost(self, c: dict) -> float:
        e = self.errors(c)
        x = c["x"]
        pose = x[:self.rig.P]
        viol = pose - np.clip(pose, self.rig.lo, self.rig.hi)
        return float(self.vw @ robust_cost(e, self.kind, self.sigma)
                     + self.limit_w @ (viol * viol) + self.prior @ (x * x))

    def normal_equations(self, c: dict, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton ``H = JᵀWJ`` and ``g = JᵀWr`` for the free variables (the cost is ≈ rᵀWr + 2gᵀδ + δᵀHδ).

        W holds the vertex weights times the IRLS weights of the robust loss; limits and priors add
        their (diagonal) terms.
        """
        rig = self.rig
        r = c["verts"] - self.target
        e = np.linalg.norm(r, axis=1)
        w = self.vw * robust_weights(e, self.kind, self.sigma)
        Jw = rig.jacobian(c, free)
        sw = np.repeat(np.sqrt(w), 3)
        Jw *= sw[:, None]
        g = Jw.T @ (r.reshape(-1) * sw)
        H = gram(Jw, free >= rig.P + rig.NI, rig.expr_rows)
        x = c["x"]
        k = np.flatnonzero(free < rig.P)   # positions of the pose parameters among the free ones
        if len(k):
            fpose = free[k]
            pose = x[fpose]
            viol = pose - np.clip(pose, rig.lo[fpose], rig.hi[fpose])
            lw = self.limit_w[fpose] * (viol != 0)
            H[k, k] += lw
            g[k] += lw * viol
        pr = self.prior[free]
        H[np.diag_indices_from(H)] += pr
        g += pr * x[free]
        return H, g


def levenberg_marquardt(problem: Problem, x: np.ndarray, free: np.ndarray, iterations: int,
                        c: dict | None = None, tolerance: float | None = None) -> tuple[np.ndarray, dict, int]:
    """Minimise the problem over ``x[free]``; returns x, its evaluation and the iterations used.

    Marquardt's scaled damping with Nielsen's update of λ from the gain ratio.
    """
    opts = problem.opts
    c = problem.forward(x) if c is None else c
    cost = problem.cost(c)
    lam, nu = 1e-3, 2.0
    it = 0
    for it in range(1, iterations + 1):
        H, g = problem.normal_equations(c, free)
        diag = np.diag(H).copy()
        floor = opts.lm_floor * max(diag.max(), 1.0)
        rel = 0.0
        for _ in range(10):
            A = H + np.diag(lam * diag + floor)
            try:
                step = np.linalg.solve(A, -g)
            except np.linalg.LinAlgError:
                lam *= nu
                nu *= 2
                continue
            predicted = -(2 * g @ step + step @ H @ step)
            xn = problem.retract(x, free, step)
            cn = problem.forward(xn)
            new = problem.cost(cn)
            gain = (cost - new) / predicted if predicted > 0 else -1.0
            if gain > 0:
                rel = (cost - new) / max(cost, 1e-12)
                x, c, cost = xn, cn, new
                lam *= max(opts.lm_decrease, 1 - (2 * gain - 1) ** 3)
                nu = 2.0
                break
            lam *= nu
            nu *= 2
        else:
            break
        if rel < (opts.tolerance if tolerance is None else tolerance):
            break
    return x, c, it


def joint_levenberg_marquardt(problems: list, xs: np.ndarray, local: np.ndarray, shared: np.ndarray,
                              iterations: int, tolerance: float = 1e-7) -> np.ndarray:
    """LM over frames with per-frame ``local`` and common ``shared`` variables.

    The normal equations have an arrow structure; the shared block is solved on the Schur
    complement, then each frame's local block by back-substitution.
    """
    xs = xs.copy()
    xs[:, shared] = xs[0, shared]
    cs = [p.forward(x) for p, x in zip(problems, xs)]
    cost = sum(p.cost(c) for p, c in zip(problems, cs))
    lam, nu = 1e-3, 2.0
    nl, ns = len(local), len(shared)
    free = np.concatenate([local, shared])
    for _ in range(iterations):
        blocks = [p.normal_equations(c, free) for p, c in zip(problems, cs)]
        rel = None
        for _ in range(10):
            S = np.zeros((ns, ns))
            b = np.zeros(ns)
            facts = []
            dS = np.zeros(ns)
            predicted = 0.0
            for H, g in blocks:
                A = H[:nl, :nl] + np.diag(lam * np.diag(H[:nl, :nl]) + 1e-9)
                B = H[:nl, nl:]
                AB = np.linalg.solve(A, B)
                Aa = np.linalg.solve(A, g[:nl])
                S += H[nl:, nl:] - B.T @ AB
                b += g[nl:] - B.T @ Aa
                dS += np.diag(H[nl:, nl:])
                facts.append((AB, Aa))
            try:
                ds = np.linalg.solve(S + np.diag(lam * dS + 1e-9), -b)
            except np.linalg.LinAlgError:
                lam *= nu
                nu *= 2
                continue
            new_xs = xs.copy()
            for f, ((AB, Aa), (H, g)) in enumerate(zip(facts, blocks)):
                step = np.concatenate([-Aa - AB @ ds, ds])
                predicted += -(2 * g @ step + step @ H @ step)
                new_xs[f] = problems[f].retract(xs[f], free, step)
            new_cs = [p.forward(x) for p, x in zip(problems, new_xs)]
            new = sum(p.cost(c) for p, c in zip(problems, new_cs))
            gain = (cost - new) / predicted if predicted > 0 else -1.0
            if gain > 0:
                rel = (cost - new) / max(cost, 1e-12)
                xs, cs, cost = new_xs, new_cs, new
                lam *= max(1 / 3, 1 - (2 * gain - 1) ** 3)
                nu = 2.0
                break
            lam *= nu
            nu *= 2
        if rel is None or rel < tolerance:
            break
    return xs


# -- staged fitting -------------------------------------------------------------------

def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotation R minimising Σ w ‖R (src − c_s) − (dst − c_d)‖²."""
    w = w / w.sum()
    cs, cd = w @ src, w @ dst
    Hm = ((src - cs) * w[:, None]).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(Hm)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T


class Fitter:
    """Fits MHR parameters to target vertices of one LOD (see the module docstring)."""

    def __init__(self, model, options: FitOptions | None = None,  # noqa: ANN001
                 vertex_weights: np.ndarray | None = None):
        self.opts = options or FitOptions()
        self.full = rig = Rig(model)
        if vertex_weights is not None:
            vertex_weights = np.asarray(vertex_weights, np.float64).reshape(-1)
            if vertex_weights.shape != (rig.V,) or np.any(vertex_weights < 0) or not np.all(np.isfinite(vertex_weights)):
                raise FitError(f"vertex weights must be {rig.V} non-negative finite numbers, got shape "
                               f"{vertex_weights.shape}")
            if vertex_weights.sum() <= 0:
                raise FitError("vertex weights are all zero")
        # A dense LOD is fitted on a fixed random sample of its vertices (same density as the mesh, so
        # hands and face keep their share); errors are still measured on every vertex.
        limit = self.opts.max_fit_vertices
        if limit and rig.V > limit:
            pool = np.arange(rig.V) if vertex_weights is None else np.flatnonzero(vertex_weights > 0)
            sel = np.sort(np.random.default_rng(0).choice(pool, min(limit, len(pool)), replace=False))
            rig = self.rig = Rig(model, sel)
        else:
            sel = np.arange(rig.V)
            self.rig = rig
        self.sel = sel
        self.vw_full = vertex_weights
        self.vw = None if vertex_weights is None else vertex_weights[sel]
        d = model.definition
        names = d.parameter_names
        self.rigid = rig.pose_indices("rigid")
        if len(self.rigid) == 0:  # a definition without parameter sets: the root joint's parameters
            self.rigid = np.array([i for i, n in enumerate(names) if n.startswith("root_")], np.int64)
        scale = np.flatnonzero(d.scale_mask())
        fingers = rig.pose_indices("fingers")
        body = np.setdiff1d(np.arange(rig.P), scale) if self.opts.hands_in_levels else np.setdiff1d(np.arange(rig.P), np.union1d(scale, fingers))
        self.all_free = np.concatenate([np.arange(rig.P), rig.identity_indices, rig.expression_indices])
        self.scale_idx = scale
        self.root_joint = self._root_joint()
        self.torso = self._torso_vertices()
        self.body_levels = self._body_levels(body)
        self._rigs: dict[bytes, Rig] = {}
        self.use_correctives = bool(self.opts.correctives and model.correctives is not None)
        self._second_sel = None

    def _body_levels(self, body: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Coarse-to-fine body stages down the kinematic tree: (free parameters, vertex mask) per level.

        A parameter's level is the depth of the shallowest joint it drives; a vertex's level that of
        its main joint. Level L frees the body parameters up to L and fits only the vertices up to L,
        so a limb segment is oriented by its own vertices before its children move (this avoids
        e.g. a backwards elbow compensated by a twisted upper arm).
        """
        rig = self.rig
        par = rig.parents
        depth = np.zeros(rig.J, np.int64)
        for j in range(rig.J):
            depth[j] = 0 if par[j] < 0 else depth[par[j]] + 1
        Tj = np.abs(rig.transform.reshape(rig.J, 7, rig.P)).sum(1) > 0   # (J, P) joint driven by parameter
        plevel = np.array([depth[Tj[:, p]].min() if Tj[:, p].any() else 0 for p in range(rig.P)])
        jlevel = np.zeros(rig.J, np.int64)
        for j in range(rig.J):
            drivers = np.flatnonzero(Tj[j][body])
            jlevel[j] = plevel[body[drivers]].min() if len(drivers) else (jlevel[par[j]] if par[j] >= 0 else 0)
        main = rig.skin_idx[np.arange(rig.V), np.argmax(rig.skin_w, axis=1)]
        vlevel = jlevel[main]
        levels = []
        rigid_level = plevel[self.rigid].max() if len(self.rigid) else 0
        for L in np.unique(plevel[body]):
            if L <= rigid_level:
                continue
            free = np.union1d(body[plevel[body] <= L], self.rigid)
            mask = vlevel <= L
            if levels and len(levels[-1][0]) == len(free):
                continue
            levels.append((free, mask))
        if not levels or len(levels[-1][0]) < len(np.union1d(body, self.rigid)):
            levels.append((np.union1d(body, self.rigid), np.ones(rig.V, bool)))
        else:
            levels[-1] = (levels[-1][0], np.ones(rig.V, bool))
        # the whole body level also fits the identity (shape couples with pose; solving it here
        # saves the expensive last stage many iterations)
        levels[-1] = (np.concatenate([levels[-1][0], rig.identity_indices]), levels[-1][1])
        return levels

    def _torso_vertices(self) -> np.ndarray:
        """Vertices skinned mainly to the trunk: the root and the chain of its largest subtrees (the spine).

        The rigid initialisation aligns these only, since limbs may be posed far from the rest pose.
        """
        rig = self.rig
        j = self.root_joint
        if j < 0:
            return np.arange(rig.V)
        par = rig.parents
        size = np.ones(rig.J, np.int64)
        for k in range(rig.J - 1, 0, -1):
            if par[k] >= 0:
                size[par[k]] += size[k]
        chain = [j]
        while True:
            kids = np.flatnonzero(par == chain[-1])
            if len(kids) == 0:
                break
            best = kids[np.argmax(size[kids])]
            if size[best] * 2 < size[chain[-1]] - 1 and len(chain) > 1:
                break
            chain.append(int(best))
        main = rig.skin_idx[np.arange(rig.V), np.argmax(rig.skin_w, axis=1)]
        torso = np.flatnonzero(np.isin(main, chain))
        return torso if len(torso) >= 10 else np.arange(rig.V)

    def _root_joint(self) -> int:
        """The joint the rigid rotation parameters drive (for the Kabsch initialisation)."""
        Tj = self.rig.transform.reshape(self.rig.J, 7, self.rig.P)
        rot = self.rigid[np.abs(Tj[:, 3:6][:, :, self.rigid]).sum((0, 1)) > 0]
        if len(rot) != 3:
            return -1
        joints = np.flatnonzero(np.abs(Tj[:, 3:6][:, :, rot]).sum((1, 2)) > 0)
        return int(joints[0]) if len(joints) == 1 else -1

    def _restricted(self, prob: Problem, mask: np.ndarray) -> Problem:
        """``prob`` on the masked vertices only, least squares; small subsets get their own (cached) rig."""
        idx = np.flatnonzero(mask & (prob.vw > 0))
        if len(idx) > 0.8 * self.rig.V or len(idx) < 10:
            sub = Problem(self.rig, prob.target, prob.vw * mask if len(idx) >= 10 else prob.vw, self.opts)
        else:
            key = idx.tobytes()
            if key not in self._rigs:
                self._rigs[key] = self.rig.restrict(idx)
            sub = Problem(self._rigs[key], prob.target[idx], prob.vw[idx], self.opts)
        sub.kind = "none"
        return sub

    def problem(self, target: np.ndarray) -> Problem:
        """The objective for a full-mesh target (restricted to the fitted vertex sample)."""
        return Problem(self.rig, np.asarray(target)[self.sel], self.vw, self.opts)

    def _set_sigma(self, prob: Problem, c: dict, robust: bool = True) -> None:
        """Robust scale for the next stage; early stages (far from the target) use plain least squares."""
        e = prob.errors(c)
        prob.kind = self.opts.robust if robust else "none"
        prob.sigma = max(self.opts.sigma, self.opts.sigma_factor * float(np.median(e)))

    def initial_rotation(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Set the root rotation so the current surface faces like the target (weighted Kabsch)."""
        j = self.root_joint
        if j < 0:
            return x
        rig = self.rig
        c = rig.forward(x)
        w = np.ones(rig.V) if self.vw is None else self.vw.copy()
        t = self.torso
        R = _kabsch(c["verts"][t], target[t], w[t] + 1e-12)
        Tj = rig.transform.reshape(rig.J, 7, rig.P)
        rot_params = self.rigid[np.abs(Tj[j, 3:6][:, self.rigid]).sum(0) > 0]
        # world rotation of the root = R_parent · Rpre · E(angles); we want R · (current world rotation)
        par = rig.parents[j]
        Rp = np.eye(3) if par < 0 else c["R"][par]
        pre = self.model_pre(j)
        current = c["R"][j]
        E = pre.T @ Rp.T @ (R @ current)
        angles = matrix_to_euler_xyz(E)
        x = x.copy()
        # channel rx, ry, rz of the root = coef · param (+ offset)
        for ch in range(3):
            p = rot_params[np.abs(Tj[j, 3 + ch, rot_params]) > 0]
            if len(p) == 1:
                x[p[0]] = (angles[ch] - rig.offsets[7 * j + 3 + ch]) / Tj[j, 3 + ch, p[0]]
        return x

    def model_pre(self, j: int) -> np.ndarray:
        return self.rig.model.skeleton.pre_rotations[j]

    def fit_frame(self, target: np.ndarray, init: np.ndarray | None = None,
                  fixed: np.ndarray | None = None) -> tuple[np.ndarray, dict, int]:
        """Fit one frame. ``init`` warm-starts (skipping the rigid/body stages when it is close);
        ``fixed`` lists variables held at their ``init`` values (e.g. a shared identity)."""
        rig, opts = self.rig, self.opts
        prob = self.problem(target)
        keep = (lambda f: f) if fixed is None else (lambda f: np.setdiff1d(f, fixed))
        total = 0
        if init is not None:
            x = init.astype(np.float64).copy()
            c = rig.forward(x)
            if np.median(prob.errors(c)) <= opts.restage_error:
                self._set_sigma(prob, c)
                prob.rest_offset = self.corrective_offsets(x)
                x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), opts.warm_iterations,
                                               tolerance=opts.warm_tolerance)
                return self._with_correctives(prob, x, c, it, keep, rounds=opts.warm_corrective_rounds)
        else:
            x = np.zeros(rig.N)
        x = self.initial_rotation(x, prob.target)
        n_rigid, n_body, n_all = opts.max_iterations
        # 1. rigid, on the trunk
        trunk = np.zeros(rig.V, bool)
        trunk[self.torso] = True
        x, c, it = levenberg_marquardt(self._restricted(prob, trunk), x, keep(self.rigid), n_rigid)
        total += it
        # 2. body, coarse to fine down the tree (least squares: far from the target robust
        #    weights would discard the very vertices that must move)
        for free, mask in self.body_levels:
            x, c, it = levenberg_marquardt(self._restricted(prob, mask), x, keep(free), n_body)
            total += it
        c = rig.forward(x)
        # 3. everything: hands, skeleton scale, identity, expression; robust
        self._set_sigma(prob, c)
        x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), n_all, c)
        return self._with_correctives(prob, x, c, total + it, keep)

    def corrective_offsets(self, x: np.ndarray, full: bool = False) -> np.ndarray | None:
        """Pose-corrective rest offsets at ``x`` on the fitted vertices (all of them if ``full``)."""
        if not self.use_correctives:
            return None
        from mhr_cli.skinning import pose_features

        model = self.full.model
        h = model.correctives.hidden(pose_features(model.joint_parameters(x[None, :self.full.P])))
        if full:
            second = model.correctives.second
        else:
            if self._second_sel is None:  # only the sampled vertices' columns
                cols = (3 * self.sel[:, None] + np.arange(3)).ravel()
                self._second_sel = model.correctives.second[:, cols]
            second = self._second_sel
        return np.asarray(second.T @ h[0]).reshape(-1, 3).astype(np.float64)

    def _with_correctives(self, prob: Problem, x: np.ndarray, c: dict, its: int, keep,  # noqa: ANN001
                          rounds: int | None = None) -> tuple:
        """Include the pose correctives: refit with them held at the current pose, a few times.

        Their Jacobian is left out (they are small and change slowly with the pose), so this
        is a fixed-point iteration on top of Gauss-Newton.
        """
        rounds = self.opts.corrective_rounds if rounds is None else rounds
        for _ in range(rounds if self.use_correctives else 0):
            prob.rest_offset = self.corrective_offsets(x)
            x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), self.opts.corrective_iterations)
            its += it
        return x, c, its

    def vertices(self, x: np.ndarray) -> np.ndarray:
        """All vertices of the model at ``x`` (with correctives when they are used), float64 cm."""
        return self.full.forward(x, self.corrective_offsets(x, full=True))["verts"]

    def fit_shared(self, targets: np.ndarray, xs: np.ndarray, shared: np.ndarray, iterations: int = 5) -> np.ndarray:
        """Joint LM over several frames whose ``shared`` variables are common (Schur complement)."""
        probs = [self.problem(t) for t in targets]
        for p, x in zip(probs, xs):
            p.rest_offset = self.corrective_offsets(x)
            self._set_sigma(p, p.forward(x))
        return joint_levenberg_marquardt(probs, xs, np.setdiff1d(self.all_free, shared), shared, iterations)

    def fit_sequence(self, targets: np.ndarray, single_identity: bool = False,
                     progress: Callable[[int], None] | None = None, keyframes: int = 4) -> FitResult:
        """Fit F frames, each warm-started from the previous one."""
        from mhr_cli.threads import single_blas_thread

        with single_blas_thread():
            return self._fit_sequence(targets, single_identity, progress, keyframes)

    def _fit_sequence(self, targets: np.ndarray, single_identity: bool,
                      progress: Callable[[int], None] | None, keyframes: int) -> FitResult:
        targets = np.asarray(targets, np.float64)
        rig = self.rig
        F = targets.shape[0]
        xs = np.zeros((F, rig.N))
        its = np.zeros(F, np.int64)
        fixed = None
        init = None
        notes = []
        if single_identity:
            # identity and skeleton scale are shared: estimate them jointly on a few keyframes
            shared = np.concatenate([self.scale_idx, rig.identity_indices])
            keys = np.unique(np.linspace(0, F - 1, min(keyframes, F)).round().astype(int))
            kx = np.stack([self.fit_frame(targets[k])[0] for k in keys])
            kx = self.fit_shared(targets[keys], kx, shared)
            init = kx[0].copy()
            fixed = shared
            notes.append(f"identity and skeleton scale shared, estimated on frames {keys.tolist()}")
        for f in range(F):
            if f >= 2 and init is not None:
                # constant-velocity prediction from the two previous frames, if it predicts better
                pred = xs[f - 1] + (xs[f - 1] - xs[f - 2])
                if fixed is not None:
                    pred[fixed] = xs[f - 1][fixed]
                prob = self.problem(targets[f])
                if np.median(prob.errors(self.rig.forward(pred))) < np.median(prob.errors(self.rig.forward(init))):
                    init = pred
            x, c, it = self.fit_frame(targets[f], init, fixed)
            xs[f], its[f] = x, it
            init = x
            if progress is not None:
                progress(f)
        if single_identity and F > 1:
            xs = self.fit_shared(targets, xs, fixed, iterations=2)
        err = np.stack([np.linalg.norm(self.vertices(x) - t, axis=1) for x, t in zip(xs, targets)])
        if self.vw_full is not None:  # with weights/masks the error is over what was fitted
            w = self.vw_full / self.vw_full.sum()
            mean, worst = err @ w, np.where(self.vw_full > 0, err, 0).max(1)
        else:
            mean, worst = err.mean(1), err.max(1)
        P, NI = rig.P, rig.NI
        return FitResult(xs[:, P:P + NI].copy(), xs[:, :P].copy(), xs[:, P + NI:].copy(),
                         mean * 10.0, worst * 10.0, its, notes, self.use_correctives)


def fit_vertices(model, targets: np.ndarray, single_identity: bool = False,  # noqa: ANN001
                 vertex_weights: np.ndarray | None = None, options: FitOptions | None = None,
                 progress: Callable[[int], None] | None = None) -> FitResult:
    """Fit MHR parameters to ``targets`` (F, V, 3) cm in the model frame at the model's LOD."""
    targets = np.asarray(targets, np.float64)
    if targets.ndim == 2:
        targets = targets[None]
    V = model.mesh.num_vertices
    if targets.ndim != 3 or targets.shape[1:] != (V, 3):
        raise FitError(f"target vertices have shape {targets.shape}, the LOD{model.lod} model needs (F, {V}, 3)")
    if targets.shape[0] == 0:
        raise FitError("no target frames")
    bad = ~np.isfinite(targets)
    if bad.any():
        f, v, _ = (int(i) for i in np.argwhere(bad)[0])
        raise FitError(f"target vertices[{f}, {v}] is not finite")
    return Fitter(model, options, vertex_weights).fit_sequence(targets, single_identity, progress)
