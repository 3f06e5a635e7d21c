"""The fitting objective and its solvers: robust vertex term, soft limits, priors; Levenberg-Marquardt.

``Problem`` is one frame's objective on a :class:`~mhr_cli.fit.forward.FitForward`;
``levenberg_marquardt`` minimises it over a subset of the variables and
``joint_levenberg_marquardt`` several frames that share some variables
(Schur complement); the damped systems are solved by Cholesky. Both only need a
problem's ``forward``, ``cost``, ``normal_equations`` and ``retract``, so the
SMPL fitter reuses them.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dposv

from mhr_cli.fit.forward import FitForward
from mhr_cli.fit.options import FitOptions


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
        H, g = rig.normal_products(c, free, w, r)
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


LAMBDA0 = 1e-3  # initial damping of every stage


def damping_diagonal(H: np.ndarray, opts: FitOptions) -> np.ndarray:
    """``diag H + μ·max diag H`` with μ = lm_floor / λ₀: what λ scales in a damped step."""
    d = np.diag(H).copy()
    d += opts.lm_floor / LAMBDA0 * max(d.max(), 1.0)
    return d


def solve_damped(H: np.ndarray, damping: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``(H + diag(damping))⁻¹ b`` by Cholesky, or None when that matrix is not positive definite."""
    A = H.copy()
    A[np.diag_indices_from(A)] += damping
    _, x, info = dposv(A, b, lower=False, overwrite_a=True, overwrite_b=False)
    return x if info == 0 else None


def lm_damping(lam: float, nu: float, gain: float, decrease: float) -> tuple[float, float]:
    """Levenberg-Marquardt's damping after a step of gain ratio ``gain`` (Nielsen's rule): an accepted
    step (gain > 0) lowers it, a rejected one raises it ever faster."""
    if gain > 0:
        return lam * max(decrease, 1 - (2 * gain - 1) ** 3), 2.0
    return lam * nu, nu * 2


def lm_update(lam: float, nu: float, cost: float, new: float, predicted: float, decrease: float
              ) -> tuple[float, float, float | None]:
    """A trial step's verdict: the new damping, and the cost's relative decrease if the step is
    accepted (the cost fell, by the gain ratio against the ``predicted`` decrease), else None."""
    gain = (cost - new) / predicted if predicted > 0 else -1.0
    lam, nu = lm_damping(lam, nu, gain, decrease)
    return lam, nu, ((cost - new) / max(cost, 1e-12) if gain > 0 else None)


def levenberg_marquardt(problem: Problem, x: np.ndarray, free: np.ndarray, iterations: int,
                        c: dict | None = None, tolerance: float | None = None) -> tuple[np.ndarray, dict, int]:
    """Minimise the problem over ``x[free]``; returns x, its evaluation and the iterations used.

    Each step solves ``(H + λ·(diag H + μ·max diag H)) δ = −g`` by Cholesky: Marquardt's scaled
    damping plus a floor on every variable (μ = ``lm_floor`` / λ₀) that shrinks with λ, so it tames
    near-singular directions in a stage's first steps and fades once the model is trusted. λ follows
    Nielsen's update from the gain ratio, shrinking by at most ``lm_decrease`` per step.
    """
    opts = problem.opts
    c = problem.forward(x) if c is None else c
    cost = problem.cost(c)
    lam, nu = LAMBDA0, 2.0
    it = 0
    for it in range(1, iterations + 1):
        H, g = problem.normal_equations(c, free)
        diag = damping_diagonal(H, opts)
        rel = 0.0
        for _ in range(10):
            step = solve_damped(H, lam * diag, -g)
            if step is None:   # not solvable: damp more
                lam, nu = lm_damping(lam, nu, -1.0, opts.lm_decrease)
                continue
            predicted = -(2 * g @ step + step @ H @ step)
            xn = problem.retract(x, free, step)
            cn = problem.forward(xn)
            new = problem.cost(cn)
            lam, nu, decrease = lm_update(lam, nu, cost, new, predicted, opts.lm_decrease)
            if decrease is not None:
                rel, x, c, cost = decrease, xn, cn, new
                break
        else:
            break
        if rel < (opts.tolerance if tolerance is None else tolerance):
            break
    return x, c, it


def arrow_step(blocks: list, damping: list, lam: float, nl: int) -> list | None:
    """Damped steps of frames with local (first ``nl``) and shared variables, or None if not positive definite.

    Frame f's normal equations are [[A_f, B_f], [B_fᵀ, C_f]]; with the damping added to A_f and C_f the
    shared step solves the Schur complement (Σ_f C_f − B_fᵀA_f⁻¹B_f) δs = −Σ_f (g_s,f − B_fᵀA_f⁻¹g_l,f) and
    each frame's local step is δl_f = −A_f⁻¹(g_l,f + B_f δs) (one Cholesky factorisation of A_f).
    """
    ns = blocks[0][0].shape[0] - nl
    S, b, solved = np.zeros((ns, ns)), np.zeros(ns), []
    for (H, g), d in zip(blocks, damping):
        A = H[:nl, :nl].copy()
        A[np.diag_indices_from(A)] += lam * d[:nl] + 1e-9
        B = H[:nl, nl:]
        _, X, info = dposv(A, np.column_stack([B, g[:nl]]), lower=False, overwrite_a=True)
        if info != 0:
            return None
        AB, Ag = X[:, :ns], X[:, ns]
        S += H[nl:, nl:] - B.T @ AB
        S[np.diag_indices_from(S)] += lam * d[nl:] + 1e-9
        b += g[nl:] - B.T @ Ag
        solved.append((AB, Ag))
    ds = solve_damped(S, np.zeros(ns), -b)
    if ds is None:
        return None
    return [np.concatenate([-Ag - AB @ ds, ds]) for AB, Ag in solved]


def joint_levenberg_marquardt(problems: list, xs: np.ndarray, local: np.ndarray, shared: np.ndarray,
                              iterations: int, tolerance: float | None = None) -> np.ndarray:
    """LM over frames with per-frame ``local`` and common ``shared`` variables (which start at the frames' mean).

    The normal equations have an arrow structure; the shared block is solved on the Schur
    complement, then each frame's local block by back-substitution (:func:`arrow_step`). The
    damping is Marquardt's alone (no floor: the frames start from their own fits), λ is updated
    as in :func:`levenberg_marquardt`.
    """
    opts = problems[0].opts
    tolerance = opts.tolerance if tolerance is None else tolerance
    xs = xs.copy()
    xs[:, shared] = xs[:, shared].mean(0)
    cs = [p.forward(x) for p, x in zip(problems, xs)]
    cost = sum(p.cost(c) for p, c in zip(problems, cs))
    lam, nu = LAMBDA0, 2.0
    free = np.concatenate([local, shared])
    for _ in range(iterations):
        blocks = [p.normal_equations(c, free) for p, c in zip(problems, cs)]
        damping = [np.diag(H).copy() for H, _ in blocks]
        rel = None
        for _ in range(10):
            steps = arrow_step(blocks, damping, lam, len(local))
            if steps is None:   # not solvable: damp more
                lam, nu = lm_damping(lam, nu, -1.0, opts.lm_decrease)
                continue
            predicted = sum(-(2 * g @ st + st @ H @ st) for (H, g), st in zip(blocks, steps))
            new_xs = np.stack([p.retract(x, free, st) for p, x, st in zip(problems, xs, steps)])
            new_cs = [p.forward(x) for p, x in zip(problems, new_xs)]
            new = sum(p.cost(c) for p, c in zip(problems, new_cs))
            lam, nu, rel = lm_update(lam, nu, cost, new, predicted, opts.lm_decrease)
            if rel is not None:
                xs, cs, cost = new_xs, new_cs, new
                break
        if rel is None or rel < tolerance:
            break
    return xs
