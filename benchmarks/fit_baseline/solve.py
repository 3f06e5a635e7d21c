"""The fitting objective and its solvers: robust vertex term, soft limits, priors; Levenberg-Marquardt.

``Problem`` is one frame's objective on a :class:`~benchmarks.fit_baseline.forward.FitForward`;
``levenberg_marquardt`` minimises it over a subset of the variables and
``joint_levenberg_marquardt`` several frames that share some variables
(Schur complement). Both only need a problem's ``forward``, ``cost``,
``normal_equations`` and ``retract``, so the SMPL fitter reuses them.
"""
from __future__ import annotations

import numpy as np

from benchmarks.fit_baseline.forward import FitForward
from benchmarks.fit_baseline.options import FitOptions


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

    def __init__(self, rig: FitForward, target: np.ndarray, weights: np.ndarray | None, opts: FitOptions):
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
