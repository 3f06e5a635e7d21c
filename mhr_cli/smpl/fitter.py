"""Fitting SMPL-family parameters to target meshes: Levenberg-Marquardt with analytic Jacobians.

Unknowns per frame: every joint's rotation (updated on the manifold,
R_j ← R_j·exp([δ_j]×), stored as axis-angle), the shape (betas and, for
SMPL-X, expression) coefficients and the translation. With world joint
transforms G_j, skinning A_k = G_k·T(−J_k), W_ij = Σ_{k below j} w_ik,
P_ij = Σ_{k below j} w_ik A_k x_i and L_i = Σ_k w_ik G_k^R:

    ∂v_i/∂δ_jc = u_jc × (P_ij − W_ij o_j)  +  L_i · Pd_i · vec(R_j [e_c]×)     (u_jc = G_j^R e_c)
    ∂v_i/∂β_b  = L_i S_ib  +  Σ_m W_im (G^R_parent(m) − G^R_m) (J_reg S_b)_m   (joints move with shape)
    ∂v_i/∂t    = I

(the second rotation term is the pose blendshapes, the second shape term the
regressed joints: A_k's translation is Σ_{m on k's chain} (G^R_parent(m) − G^R_m) J_m).
Internally everything is in centimetres so the MHR fitter's options apply.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from mhr_cli.fit.forward import ancestors
from mhr_cli.fit.options import FitOptions
from mhr_cli.fit.solve import Problem, joint_levenberg_marquardt, levenberg_marquardt, robust_cost, robust_weights
from mhr_cli.smpl.body import SmplModel, SmplParams, matrix_to_rotvec, rigid_transforms, rodrigues, skew
from mhr_cli.threads import single_blas_thread

CM = 100.0


def _apply3(L: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Per-vertex ``L[v] @ X[v]`` for (V, 3, 3) and (V, 3, n), as 9 broadcast products (faster than batched matmul)."""
    out = np.empty((X.shape[0], 3, X.shape[2]))
    for a in range(3):
        out[:, a] = L[:, a, 0, None] * X[:, 0] + L[:, a, 1, None] * X[:, 1] + L[:, a, 2, None] * X[:, 2]
    return out


class SmplForward:
    """An SMPL-family model prepared for evaluation and Jacobians (cm)."""

    def __init__(self, model: SmplModel, num_betas: int | None = None, num_expression: int | None = None,
                 vertices: np.ndarray | None = None):
        """``vertices``: skin only this subset (joints still come from the whole surface)."""
        self.model = model
        nb = model.num_betas if num_betas is None else min(num_betas, model.num_betas)
        ne = model.num_expression if num_expression is None else min(num_expression, model.num_expression)
        self.NB, self.NE = nb, ne
        dirs = [model.shapedirs[:, :, :nb]]
        if ne:
            dirs.append(model.exprdirs[:, :, :ne])
        S_all = np.concatenate(dirs, axis=2) * CM                  # (V, 3, B)
        self.Jreg = model.J_regressor
        self.J0 = self.Jreg @ (model.v_template * CM)              # rest joints
        self.JS = np.einsum("jv,vab->jab", self.Jreg, S_all)       # (J, 3, B): joints are linear in the shape
        sel = np.arange(model.num_vertices) if vertices is None else np.asarray(vertices, np.int64)
        self.subset = sel
        self.S = S_all[sel]
        self.B = self.S.shape[2]
        self.vt = model.v_template[sel] * CM
        cols = (3 * sel[:, None] + np.arange(3)).ravel()
        self.posedirs = model.posedirs[:, cols] * CM               # (9(J-1), 3V)
        self.parents = model.parents
        self.J, self.V = model.num_joints, len(sel)
        self.N = 3 * self.J + self.B + 3
        w = model.weights[sel]
        K = int(max(1, (w > 0).sum(1).max()))
        order = np.argsort(-w, axis=1)[:, :K]
        self.skin_idx = order
        self.skin_w = np.take_along_axis(w, order, 1)
        anc = ancestors(self.parents)
        self.Wfull = w @ anc                                       # (V, J): weight of joints at or below j
        below = anc[self.skin_idx] & (self.skin_w > 0)[..., None]
        self.pv, self.pj = np.nonzero(below.any(1))
        self.pw = np.where(below[self.pv, :, self.pj], self.skin_w[self.pv], 0.0)
        self.pW = self.pw.sum(1)
        self.PD = self.posedirs.reshape(self.J - 1, 9, 3 * self.V)
        E = np.zeros((3, 3, 3))
        for c in range(3):
            E[c] = skew(np.eye(3)[c])
        self.E = E

    # variable layout: rotations (3J) | shape (B) | translation (3)
    @property
    def shape_slice(self) -> slice:
        return slice(3 * self.J, 3 * self.J + self.B)

    @property
    def transl_slice(self) -> slice:
        return slice(3 * self.J + self.B, self.N)

    def forward(self, x: np.ndarray) -> dict:
        R = rodrigues(x[:3 * self.J].reshape(self.J, 3))
        coeff = x[self.shape_slice]
        v_shaped = self.vt + self.S @ coeff
        joints = self.J0 + self.JS @ coeff
        feat = (R[1:] - np.eye(3)).reshape(-1)
        v_posed = v_shaped + (feat @ self.posedirs).reshape(self.V, 3)
        G, A = rigid_transforms(R[None], joints[None], self.parents)
        G, A = G[0], A[0]
        Ak = A[self.skin_idx]
        p_slot = np.einsum("vkab,vb->vka", Ak[..., :3, :3], v_posed) + Ak[..., :3, 3]
        verts = np.einsum("vk,vka->va", self.skin_w, p_slot) + x[self.transl_slice]
        return {"x": x, "R": R, "G": G, "Ak": Ak, "p_slot": p_slot, "verts": verts}

    def jacobian(self, c: dict, free: np.ndarray) -> np.ndarray:
        """``∂vertices/∂x[free]`` dense ``(3V, n)``."""
        V, J, B = self.V, self.J, self.B
        G, R = c["G"], c["R"]
        out = np.zeros((V, 3, self.N))
        # rotations, skinning part
        u = np.swapaxes(G[:, :3, :3], 1, 2)                        # u[j, c] = G_j^R e_c
        Pp = np.einsum("nk,nka->na", self.pw, c["p_slot"][self.pv])
        d = Pp - self.pW[:, None] * G[self.pj, :3, 3]
        rot = np.cross(u[self.pj], d[:, None, :])                 # (N, 3 channels, 3 xyz)
        flat = (self.pv[:, None] * 3 * self.N + 3 * self.pj[:, None] + np.arange(3)[None]).ravel()
        flat = np.concatenate([flat, flat + self.N, flat + 2 * self.N])
        out += np.bincount(flat, weights=np.moveaxis(rot, 2, 0).ravel(), minlength=out.size).reshape(out.shape)
        # rotations, pose blendshapes
        L = np.einsum("vk,vkab->vab", self.skin_w, c["Ak"][..., :3, :3])
        M = np.einsum("jab,cbd->jcad", R[1:], self.E).reshape(J - 1, 3, 9)     # vec(R_j [e_c]x)
        dpo = np.matmul(M, self.PD).reshape(3 * (J - 1), V, 3)                # (3(J-1), V, 3)
        out[:, :, 3:3 * J] += _apply3(L, np.ascontiguousarray(dpo.transpose(1, 2, 0)))
        # shape: rest surface and regressed joints
        D = np.empty((J, 3, 3))
        D[0] = np.eye(3) - G[0, :3, :3]
        D[1:] = G[self.parents[1:], :3, :3] - G[1:, :3, :3]
        Q = np.matmul(D, self.JS).reshape(J, 3 * B)
        out[:, :, self.shape_slice] = _apply3(L, self.S) + (self.Wfull @ Q).reshape(V, 3, B)
        out[:, :, self.transl_slice] = np.eye(3)[None]
        return out.reshape(3 * V, self.N)[:, free]


class SmplProblem(Problem):
    """One frame's objective for an SMPL-family model (robust vertex term + shape prior)."""

    def __init__(self, rig: SmplForward, target: np.ndarray, weights: np.ndarray | None, opts: FitOptions):
        self.rig, self.target, self.opts = rig, np.asarray(target, np.float64), opts
        self.vw = np.ones(rig.V) if weights is None else np.asarray(weights, np.float64)
        veff = float(self.vw.sum())
        self.limit_w = np.zeros(0)
        self.prior = np.zeros(rig.N)
        self.prior[rig.shape_slice] = opts.identity_prior * veff
        self.prior[3:3 * rig.J] = 1e-6 * veff  # keeps unobserved joints (eyes) at rest
        self.sigma, self.kind = opts.sigma, opts.robust

    def forward(self, x: np.ndarray) -> dict:
        return self.rig.forward(x)

    def cost(self, c: dict) -> float:
        e = self.errors(c)
        x = c["x"]
        return float(self.vw @ robust_cost(e, self.kind, self.sigma) + self.prior @ (x * x))

    def normal_equations(self, c: dict, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = c["verts"] - self.target
        e = np.linalg.norm(r, axis=1)
        w = self.vw * robust_weights(e, self.kind, self.sigma)
        Jw = self.rig.jacobian(c, free) * np.repeat(np.sqrt(w), 3)[:, None]
        H = Jw.T @ Jw
        g = Jw.T @ (r.reshape(-1) * np.repeat(np.sqrt(w), 3))
        x = c["x"]
        H[np.diag_indices_from(H)] += self.prior[free]
        g += self.prior[free] * x[free]
        return H, g

    def retract(self, x: np.ndarray, free: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Rotations: R ← R·exp([δ]×) per joint; shape and translation add."""
        out = x.copy()
        nrot = 3 * self.rig.J
        isrot = free < nrot
        out[free[~isrot]] += step[~isrot]
        if isrot.any():
            delta = np.zeros(nrot)
            delta[free[isrot]] = step[isrot]
            joints = np.unique(free[isrot] // 3)
            Rj = rodrigues(x[:nrot].reshape(-1, 3)[joints]) @ rodrigues(delta.reshape(-1, 3)[joints])
            out[:nrot].reshape(-1, 3)[joints] = matrix_to_rotvec(Rj)
        return out


class SmplFitter:
    """Staged fitting of SMPL-family parameters to targets in the model's topology (metres)."""

    def __init__(self, model: SmplModel, options: FitOptions | None = None, num_betas: int | None = None,
                 num_expression: int | None = None):
        self.opts = options or FitOptions()
        self.full = SmplForward(model, num_betas, num_expression)
        limit = self.opts.max_fit_vertices
        if limit and model.num_vertices > limit:
            sel = np.sort(np.random.default_rng(0).choice(model.num_vertices, limit, replace=False))
            self.rig = SmplForward(model, num_betas, num_expression, sel)
        else:
            sel = np.arange(model.num_vertices)
            self.rig = self.full
        self.sel = sel
        rig = self.rig
        par = rig.parents
        depth = np.zeros(rig.J, np.int64)
        for j in range(1, rig.J):
            depth[j] = depth[par[j]] + 1
        main = rig.skin_idx[:, 0]
        body_joints = np.arange(1, 22 if model.kind != "smpl" else 24)
        self.rigid = np.concatenate([np.arange(3), np.arange(rig.transl_slice.start, rig.N)])
        self.levels = []
        for L in range(1, int(depth[body_joints].max()) + 1):
            js = body_joints[depth[body_joints] <= L]
            free = np.concatenate([self.rigid, (3 * js[:, None] + np.arange(3)).ravel()])
            mask = np.isin(main, np.concatenate([[0], js]))
            self.levels.append((np.sort(free), mask))
        self.all_free = np.arange(rig.N)
        self.shape_idx = np.arange(rig.shape_slice.start, rig.shape_slice.stop)

    def problem(self, target: np.ndarray, weights: np.ndarray | None = None) -> SmplProblem:
        return SmplProblem(self.rig, np.asarray(target, np.float64)[self.sel] * CM, weights, self.opts)

    def fit_frame(self, target_m: np.ndarray, init: np.ndarray | None = None,
                  fixed: np.ndarray | None = None) -> tuple[np.ndarray, dict, int]:
        return self._fit_frame(target_m, init, fixed)[:3]

    def _fit_frame(self, target_m: np.ndarray, init: np.ndarray | None, fixed: np.ndarray | None,
                   cold: bool = False) -> tuple[np.ndarray, dict, int, bool]:
        """:meth:`fit_frame`, and whether a warm start was far from the target (re-fitted in stages).
        ``cold``: ignore ``init`` except for the ``fixed`` variables (a restart from the rest pose)."""
        rig, opts = self.rig, self.opts
        prob = self.problem(target_m)
        keep = (lambda f: f) if fixed is None else (lambda f: np.setdiff1d(f, fixed))
        far = False
        if init is not None and not cold:
            x = init.copy()
            c = rig.forward(x)
            if np.median(prob.errors(c)) <= opts.restage_error:
                prob.sigma = max(opts.sigma, opts.sigma_factor * float(np.median(prob.errors(c))))
                return (*levenberg_marquardt(prob, x, keep(self.all_free), opts.warm_iterations, c), False)
            far = True
        else:
            x = np.zeros(rig.N)
            if init is not None and fixed is not None:
                x[fixed] = init[fixed]
            # start centred on the target
            x[rig.transl_slice] = prob.target.mean(0) - rig.forward(x)["verts"].mean(0)
        total = 0
        c = None
        for free, mask in [(self.rigid, np.isin(rig.skin_idx[:, 0], [0]))] + self.levels:
            sub = SmplProblem(rig, prob.target, prob.vw * mask if mask.sum() >= 10 else prob.vw, opts)
            sub.kind = "none"
            x, c, it = levenberg_marquardt(sub, x, keep(free), opts.max_iterations[1] + 2, c)
            total += it
        prob.sigma = max(opts.sigma, opts.sigma_factor * float(np.median(prob.errors(c))))
        x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), opts.max_iterations[2], c)
        return x, c, total + it, far

    def fit_warm(self, target_m: np.ndarray, init: np.ndarray, fixed: np.ndarray | None,
                 previous_error: float | None) -> tuple[np.ndarray, bool, float]:
        """A sequence frame warm-started from ``init``, never worse than fitting it alone: on a jump (the
        start far from the target, or an error far above the previous frame's ``previous_error``, mean
        over the fitted vertices, cm) the frame is also fitted cold and the better fit kept (as
        :meth:`mhr_cli.fit.fitter.Fitter.fit_warm`). Returns the parameters, whether the cold fit
        was kept and its mean error over the fitted vertices."""
        x, c, _, far = self._fit_frame(target_m, init, fixed)
        prob = self.problem(target_m)
        err = float(prob.errors(c).mean())
        opts = self.opts
        if not far and (previous_error is None or err <= opts.jump_ratio * previous_error + opts.jump_margin):
            return x, False, err
        xc, cc, _, _ = self._fit_frame(target_m, init, fixed, cold=True)
        target = np.asarray(target_m, np.float64) * CM
        full = [float(np.linalg.norm(self.full.forward(v)["verts"] - target, axis=1).mean()) for v in (x, xc)]
        if full[1] < full[0]:
            return xc, True, float(prob.errors(cc).mean())
        return x, False, err

    def fit_sequence(self, targets_m: np.ndarray, single_shape: bool = True,
                     progress: Callable[[int], None] | None = None) -> tuple[SmplParams, np.ndarray]:
        """Fit F frames (targets in metres); returns the parameters and per-frame mean errors (mm)."""
        with single_blas_thread():
            return self._fit_sequence(np.asarray(targets_m, np.float64), single_shape, progress)

    def _fit_sequence(self, targets: np.ndarray, single_shape: bool,
                      progress: Callable[[int], None] | None) -> tuple[SmplParams, np.ndarray]:
        rig = self.rig
        F = len(targets)
        xs = np.zeros((F, rig.N))
        init, fixed = None, None
        if single_shape:
            keys = np.unique(np.linspace(0, F - 1, min(4, F)).round().astype(int))
            kx = np.stack([self.fit_frame(targets[k])[0] for k in keys])
            probs = [self.problem(targets[k]) for k in keys]
            local = np.setdiff1d(self.all_free, self.shape_idx)
            kx = joint_levenberg_marquardt(probs, kx, local, self.shape_idx, 5)
            init, fixed = kx[0], self.shape_idx
        previous = None
        for f in range(F):
            if init is None:
                xs[f], c, _ = self.fit_frame(targets[f])
                previous = float(self.problem(targets[f]).errors(c).mean())
            else:
                xs[f], _, previous = self.fit_warm(targets[f], init, fixed, previous)
            init = xs[f]
            if progress is not None:
                progress(f)
        err = np.stack([np.linalg.norm(self.full.forward(x)["verts"] - t * CM, axis=1) for x, t in zip(xs, targets)])
        J = rig.J
        coeff = xs[:, rig.shape_slice]
        betas = coeff[:, :rig.NB]
        expr = coeff[:, rig.NB:] if rig.NE else None
        if single_shape:
            betas = betas[:1]
            expr = None if expr is None else expr[:1]
        params = SmplParams(betas, xs[:, :3 * J].reshape(F, J, 3), xs[:, rig.transl_slice] / CM, expr,
                            rig.model.gender)
        return params, err.mean(1) * 10.0
