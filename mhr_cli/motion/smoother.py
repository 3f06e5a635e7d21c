"""The offline smoother: a penalised (smoothing-spline) fit per joint, its strength from the data's own noise.

Every track — a joint's rotation as a hemisphere-continuous quaternion, each axis of the root
translation, each expression coefficient — is fitted by the discrete smoothing spline (the
Whittaker–Henderson smoother): ``x̂ = argmin |y − x|² + λ |D₂ x|²``, ``D₂`` the second differences,
the discrete form of the cubic smoothing spline (natural ends: the fit goes straight on at the
ends instead of bending back, so neither end has a transient). It is zero phase, and linear in
the quaternion's numbers, so rotating the whole track rotates the result.

The strength ``λ`` is chosen per joint by Stein's unbiased risk estimate (SURE, Mallows' C_p) from
that joint's **noise**, estimated from the data: the robust scale (a trimmed RMS, 90 % kept) of the
third differences of its track, which white noise inflates 20-fold in variance while a smooth motion
hardly moves them. All four numbers of a joint's quaternion share its ``λ``: the smoothest one whose
risk is within two standard deviations of the least (the risk of a short clip is itself noisy, and a
noise estimate a little low makes a rougher ``λ`` look best; the position error is flat around its
minimum, the acceleration error — jitter — is not). ``λ`` is searched on a grid with the fit, residual and trace of the smoother from one
eigendecomposition of ``D₂ᵀD₂`` per track length (long tracks in overlapping windows). Samples far
from the fit (more than 2 σ) pull it with a bounded weight (Huber's M-estimate by pseudo-observations),
which matters at the ends, where the outlier tests cannot look.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache



import numpy as np

ORDER = 2                                   # penalty on second differences: the cubic smoothing spline
LAMBDAS = 10.0 ** np.arange(-2.0, 9.01, 0.125)
WINDOW = 480                                # longest track solved at once; longer ones in windows
OVERLAP = 96                                # frames two windows share (cross-faded)
DIFF3_GAIN = 20.0                           # variance of white noise's third differences (÷ σ²)
TOL = 2.0                                   # standard deviations of the risk a smoother λ may cost
HUBER = 2.0                                 # residuals beyond this many standard deviations (of the group) are cut
TRIM = 0.9                                  # share of the smallest squared differences the noise is measured on
TRIM_GAIN = 0.6230                          # E[z² | z² in its smallest 90 %] of a standard normal z
ROBUST_ROUNDS = 3
QUAT_PER_RAD = 0.5                          # a small rotation of θ rad moves its unit quaternion by θ / 2


@lru_cache(maxsize=16)
def _basis(F: int) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and eigenvectors of ``D₂ᵀD₂`` for ``F`` frames."""
    D = np.diff(np.eye(F), n=ORDER, axis=0)
    e, U = np.linalg.eigh(D.T @ D)
    return np.maximum(e, 0.0), U


@dataclass(frozen=True)
class Fit:
    """A smoothed track and how it was made."""

    values: np.ndarray        # the smoothed numbers, shaped as the input
    sigma: np.ndarray         # (G,) each group's estimated noise (the data's unit; rotations: radians per axis)
    lam: np.ndarray           # (G,) the chosen strength


def _choose(Z: np.ndarray, e: np.ndarray, groups: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Per group, the ``λ`` of the grid with the lowest SURE ``Σ_c RSS_c + 2 tr(H) Σ_c σ_c²`` (the
    constant ``−F Σ σ²`` left out); ``var`` ``(C,)`` each column's noise variance."""
    h = 1.0 / (1.0 + LAMBDAS[:, None] * e[None])             # (L, F) shrink factors
    risk_col = ((1.0 - h) ** 2) @ (Z * Z) + 2.0 * h.sum(axis=1)[:, None] * var[None]   # (L, C)
    G = int(groups.max()) + 1
    onehot = np.zeros((Z.shape[1], G))
    onehot[np.arange(Z.shape[1]), groups] = 1.0
    risk = risk_col @ onehot                                 # (L, G)
    var_g = var @ onehot                                     # (G,)
    tr = h.sum(axis=1)
    best = np.argmin(risk, axis=0)
    # the smoothest λ whose risk is within TOL standard deviations of the least (the risk of a noisy
    # clip is itself noisy, and an estimated noise a little low makes a rougher λ look better)
    slack = TOL * var_g[None] * np.sqrt(2.0 * np.maximum(tr[best][None] - tr[:, None], 0.0))
    ok = risk <= risk[best, np.arange(G)][None] + slack
    pick = np.where(ok, np.arange(len(LAMBDAS))[:, None], -1).max(axis=0)
    return LAMBDAS[pick]


def _solve(y: np.ndarray, groups: np.ndarray, var: np.ndarray,
           lam: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """One window: the fit of every column ``(F, C)`` and each group's ``λ`` (chosen unless given)."""
    F = y.shape[0]
    e, U = _basis(F)
    Z = U.T @ y
    if lam is None:
        lam = _choose(Z, e, groups, var)
    h = 1.0 / (1.0 + lam[groups][None] * e[:, None])         # (F, C)
    fit = U @ (h * Z)
    # Huber's M-estimate by pseudo-observations (y' = fit + ψ(y − fit), refitted with the same λ): a
    # sample far from the fit, where the outlier tests cannot look (the ends) or below their threshold,
    # pulls the fit with a bounded weight
    G = len(lam)
    limit = HUBER * np.sqrt(np.bincount(groups, weights=var, minlength=G))[groups]   # (C,)
    for _ in range(ROBUST_ROUNDS):
        r = y - fit
        size = np.sqrt(np.stack([np.bincount(groups, weights=row, minlength=G) for row in r * r]))[:, groups]
        k = np.where(size > limit[None], limit[None] / np.maximum(size, 1e-300), 1.0)
        fit = U @ (h * (U.T @ (fit + k * r)))
    return fit, lam


def penalised_fit(y: np.ndarray, groups: np.ndarray, sigma: np.ndarray,
                  lam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smoothing-spline fits of the columns of ``y`` ``(F, C)`` with noise ``sigma`` ``(C,)``; the columns
    of one group (``groups[c]``, 0..G-1) share their ``λ``, chosen by SURE (unless ``lam`` ``(G,)`` is
    given). Returns the fits and ``λ`` per group (a long track: one ``λ`` from its middle window)."""
    y = np.asarray(y, np.float64)
    F = y.shape[0]
    if F <= ORDER + 1:
        return y.copy(), np.zeros(int(groups.max()) + 1 if len(groups) else 0)
    if F <= WINDOW:
        var = np.asarray(sigma, np.float64) ** 2
        return _solve(y, groups, var, lam)
    var = np.asarray(sigma, np.float64) ** 2
    step = WINDOW - OVERLAP
    starts = list(range(0, F - WINDOW, step)) + [F - WINDOW]
    if lam is None:   # one λ per group for the whole track: the window of the clip's middle decides
        mid = starts[len(starts) // 2]
        _, lam = _solve(y[mid:mid + WINDOW], groups, var, None)
    out = np.zeros_like(y)
    weight = np.zeros(F)
    ramp = np.ones(WINDOW)
    ramp[:OVERLAP] = (np.arange(OVERLAP) + 0.5) / OVERLAP
    ramp[-OVERLAP:] = ramp[:OVERLAP][::-1]
    for k, a in enumerate(starts):
        w = ramp.copy()
        if k == 0:
            w[:OVERLAP] = 1.0
        if k == len(starts) - 1:
            w[-OVERLAP:] = 1.0
        fit, _ = _solve(y[a:a + WINDOW], groups, var, lam)
        out[a:a + WINDOW] += w[:, None] * fit
        weight[a:a + WINDOW] += w
    return out / weight[:, None], lam


def _trimmed_scale(d: np.ndarray) -> np.ndarray:
    """Standard deviation per column of zero-mean normal samples ``(N, C)`` (NaN: missing) from the
    smallest ``TRIM`` share of their squares (robust to the rest being outliers, and far more efficient
    than the median)."""
    d2 = np.where(np.isfinite(d), d * d, np.inf)
    n = np.sum(np.isfinite(d), axis=0)
    keep = np.maximum(1, np.floor(TRIM * n)).astype(np.int64)
    s = np.sort(d2, axis=0)
    rows = np.arange(s.shape[0])[:, None]
    kept = np.where(rows < keep[None], s, 0.0).sum(axis=0) / keep
    return np.where(n > 0, np.sqrt(kept / TRIM_GAIN), 0.0)


def vector_noise(x: np.ndarray, good: np.ndarray | None = None) -> np.ndarray:
    """Each column's noise (its unit) of ``x`` ``(F, C)``: the robust scale of its third differences ÷ √20,
    over the differences whose four samples are all measurements (``good`` ``(F,)`` or ``(F, C)``: an
    interpolated sample would look like no noise)."""
    F, C = x.shape
    if F < 4:
        return np.zeros(C)
    d = np.diff(x, n=3, axis=0)
    if good is not None:
        g = np.broadcast_to(np.asarray(good, bool).reshape((F, -1)), (F, C))
        d = np.where(g[3:] & g[2:-1] & g[1:-2] & g[:-3], d, np.nan)
    return _trimmed_scale(d) / np.sqrt(DIFF3_GAIN)


def rotation_noise(q: np.ndarray, good: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Noise of rotation tracks ``(F, J, 4)`` (hemisphere-continuous quaternions): per quaternion number
    ``(J, 4)`` (its unit), and per joint ``(J,)`` as the RMS angle of the deviations (radians)."""
    F, J = q.shape[:2]
    g = None if good is None else np.repeat(np.broadcast_to(np.asarray(good, bool).reshape(
        (F, -1)), (F, J)), 4, axis=1)
    comp = vector_noise(q.reshape(F, J * 4), g).reshape(J, 4)
    return comp, np.sqrt(np.sum(comp ** 2, axis=1)) / QUAT_PER_RAD


def smooth_rotations(q: np.ndarray, good: np.ndarray | None = None) -> Fit:
    """Smoothing-spline fit of rotation tracks ``(F, J, 4)`` (hemisphere-continuous unit quaternions),
    one ``λ`` per joint from its estimated noise; ``Fit.sigma`` is each joint's RMS noise angle (rad)."""
    F, J = q.shape[:2]
    comp, angle = rotation_noise(q, good)
    fit, lam = penalised_fit(q.reshape(F, J * 4), np.repeat(np.arange(J), 4), comp.reshape(-1))
    out = fit.reshape(F, J, 4)
    out /= np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
    return Fit(out, angle, lam)


def smooth_vectors(x: np.ndarray, good: np.ndarray | None = None) -> Fit:
    """Smoothing-spline fit of tracks ``(F, ...)``, one ``λ`` per column from its estimated noise."""
    x = np.asarray(x, np.float64)
    F = x.shape[0]
    flat = x.reshape(F, -1)
    C = flat.shape[1]
    g = None if good is None else np.broadcast_to(np.asarray(good, bool).reshape(F, -1), (F, C))
    sig = vector_noise(flat, g)
    fit, lam = penalised_fit(flat, np.arange(C), sig)
    return Fit(fit.reshape(x.shape), sig, lam)


__all__ = ["Fit", "penalised_fit", "rotation_noise", "smooth_rotations", "smooth_vectors", "vector_noise"]
