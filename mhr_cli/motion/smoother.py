"""The offline smoother: a penalised (smoothing-spline) fit per track, its form and strength from the data.

Every track — each axis of a joint's rotation, each axis of the root translation, each expression
coefficient — is fitted by a discrete smoothing spline (the Whittaker–Henderson smoother):
``x̂ = argmin |y − x|² + λ Σᵢ wᵢ (Dₖ x)ᵢ²``, ``Dₖ`` the ``k``-th differences: ``k = 2`` the cubic
smoothing spline (at its strongest a straight line), ``k = 3`` the quintic (a parabola: a turning walk's
curve is no bias at the ends), ``k = 1`` a level one (at its strongest a constant: a joint held still
has, at the ends, the error of the mean, not the four-fold variance of a line's end). It is zero phase.

A joint's rotation is written as rotation vectors about the joint's mean rotation, in the mean's own
axes, and each of the three axes is a track of its own (:func:`smooth_rotations`): a body turning about
the vertical needs a parabola's freedom on one axis only, and its other axes, nearly still, then have
the ends of a mean rather than of a parabola — the ends' error was the quaternion fit's, whose four
numbers had to share one order and ``λ``. A joint straying far from its mean (a spin) is fitted as its
quaternion's four numbers, which share one order and ``λ``; either way rotating the whole track rotates
the result.

The order and strength are chosen per track by Stein's unbiased risk estimate (SURE, Mallows' C_p)
from that track's **noise**, estimated from the data: the robust scale (a trimmed RMS, 90 % kept) of
the third differences of its track, which white noise inflates 20-fold in variance while a smooth
motion hardly moves them; for a track alone in its group also the residual of that first fit,
``RSS / (F − tr H)``, the larger kept (on a still track the third differences of 150 frames can read the
noise 20 % low, and too rough a fit is jitter). Of every order and ``λ`` of the grid, the smoothest
(least trace) whose risk is within two standard deviations of the least (the risk of a short clip is
itself noisy, and a noise estimate a little low makes a rougher fit look best; the position error is
flat around its minimum, the acceleration error — jitter — is not). The risk comes from one
eigendecomposition of ``DₖᵀDₖ`` per order and track length (long tracks in overlapping windows).

At the ends a fit has neighbours on one side only, so the penalty pulls it towards its null space
(a line, a parabola) harder there: the weights ``wᵢ`` ease it by ``END_RELIEF`` at the very ends,
back to 1 over ``END_SPAN`` bandwidths (``λ^¼`` frames); the fit is solved banded. Samples far from
the fit (more than 2 σ) pull it with a bounded weight (Huber's M-estimate by pseudo-observations),
which matters at the ends, where the outlier tests cannot look.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import scipy.sparse as sparse
from scipy.linalg import cho_solve_banded, cholesky_banded

from mhr_cli.motion.so3 import qconj, qexp, qlog, qmul, qnormalize

ORDERS = (1, 2, 3)                          # penalised differences: level, cubic and quintic smoothing splines
LAMBDAS = 10.0 ** np.arange(-2.0, 12.01, 0.125)
WINDOW = 480                                # longest track solved at once; longer ones in windows
OVERLAP = 96                                # frames two windows share (cross-faded)
DIFF3_GAIN = 20.0                           # variance of white noise's third differences (÷ σ²)
TOL = 2.0                                   # standard deviations of the risk a smoother λ may cost
HUBER = 2.0                                 # residuals beyond this many standard deviations (of the group) are cut
TRIM = 0.9                                  # share of the smallest squared differences the noise is measured on
TRIM_GAIN = 0.6230                          # E[z² | z² in its smallest 90 %] of a standard normal z
ROBUST_ROUNDS = 3
QUAT_PER_RAD = 0.5                          # a small rotation of θ rad moves its unit quaternion by θ / 2
END_RELIEF = 0.8                            # the penalty eased by this share at the very ends ...
END_SPAN = 9.0                              # ... back to full over this many bandwidths (λ^¼ frames)
LOG_SPREAD = 0.6 * np.pi                    # a joint further than this from its mean is fitted as a quaternion
NOISE_COLUMNS = 64                          # columns whose noise is measured at once


@lru_cache(maxsize=32)
def _basis(F: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and eigenvectors of ``DₖᵀDₖ`` (``k = order``) for ``F`` frames."""
    D = np.diff(np.eye(F), n=order, axis=0)
    e, U = np.linalg.eigh(D.T @ D)
    return np.maximum(e, 0.0), U


@dataclass(frozen=True)
class Fit:
    """A smoothed track and how it was made."""

    values: np.ndarray        # the smoothed numbers, shaped as the input
    sigma: np.ndarray         # (G,) each group's estimated noise (the data's unit; rotations: radians per axis)
    lam: np.ndarray           # (G,) the chosen strength
    order: np.ndarray | None = None   # (G,) the order of the differences it penalises (2 or 3)


def _risk(Z: np.ndarray, e: np.ndarray, onehot: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SURE ``Σ_c RSS_c + 2 tr(H) Σ_c σ_c²`` per grid ``λ`` and group ``(L, G)`` (the constant ``−F Σ σ²``
    left out), and the smoother's trace per ``λ`` ``(L,)``."""
    h = 1.0 / (1.0 + LAMBDAS[:, None] * e[None])             # (L, F) shrink factors
    tr = h.sum(axis=1)
    risk_col = ((1.0 - h) ** 2) @ (Z * Z) + 2.0 * tr[:, None] * var[None]   # (L, C)
    return risk_col @ onehot, tr


def _choose(y: np.ndarray, groups: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per group, the order and ``λ`` with the lowest SURE, or rather the smoothest (least trace) whose
    risk is within ``TOL`` standard deviations of the least (the risk of a noisy clip is itself noisy,
    and an estimated noise a little low makes a rougher fit look better)."""
    F, C = y.shape
    G = int(groups.max()) + 1
    onehot = np.zeros((C, G))
    onehot[np.arange(C), groups] = 1.0
    var_g = var @ onehot
    risks, traces = [], []
    for order in ORDERS:
        e, U = _basis(F, order)
        r, tr = _risk(U.T @ y, e, onehot, var)
        risks.append(r)
        traces.append(np.broadcast_to(tr[:, None], r.shape))
    risk = np.concatenate(risks)                             # (K·L, G)
    tr = np.concatenate(traces)
    cols = np.arange(G)
    best = np.argmin(risk, axis=0)
    slack = TOL * var_g[None] * np.sqrt(2.0 * np.maximum(tr[best, cols][None] - tr, 0.0))
    ok = risk <= risk[best, cols][None] + slack
    pick = np.argmin(np.where(ok, tr, np.inf), axis=0)
    L = len(LAMBDAS)
    return LAMBDAS[pick % L], np.asarray(ORDERS)[pick // L]


def _end_weights(n: int, lam: float) -> np.ndarray:
    """Weights of the ``n`` penalised differences: eased by ``END_RELIEF`` at the ends, back to 1 over
    ``END_SPAN`` times the smoother's bandwidth (``λ^¼`` frames)."""
    d = np.minimum(np.arange(n), np.arange(n)[::-1]).astype(np.float64)
    span = max(END_SPAN * lam ** 0.25, 1.0)
    return 1.0 - END_RELIEF * np.maximum(0.0, 1.0 - d / span)


@lru_cache(maxsize=256)
def _factor(F: int, lam: float, order: int) -> np.ndarray:
    """Banded Cholesky factor of ``I + λ Dᵀ W D`` (``W``: the eased ends)."""
    stencil = np.diff(np.eye(order + 1), n=order, axis=0)[0]          # e.g. (1, −2, 1)
    D = sparse.diags([np.full(F - order, c) for c in stencil], list(range(order + 1)), shape=(F - order, F))
    A = (sparse.identity(F) + lam * (D.T @ sparse.diags(_end_weights(F - order, lam)) @ D)).todia()
    ab = np.zeros((order + 1, F))
    for k in range(order + 1):
        ab[order - k, k:] = A.diagonal(k)
    return cholesky_banded(ab)


def _solve(y: np.ndarray, groups: np.ndarray, var: np.ndarray,
           choice: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """One window: the fit of every column ``(F, C)`` and each group's ``(λ, order)`` (chosen unless given)."""
    F = y.shape[0]
    G = int(groups.max()) + 1
    if choice is None:
        choice = _choose(y, groups, var)
        # a track alone in its group (a translation axis, a coefficient): its noise also from the
        # residual of that fit, ``RSS / (F − tr H)`` — nearly unbiased where the fit is right and far more
        # efficient than the third differences on a still track; the larger of the two is kept (a noise
        # estimated low picks too rough a fit, and the jitter is what shows)
        single = np.bincount(groups, minlength=G)[groups] == 1
        if single.any():
            lam, order = choice
            res = np.empty(len(groups))
            for o in ORDERS:
                cols = order[groups] == o
                if cols.any():
                    e, U = _basis(F, o)
                    h = 1.0 / (1.0 + lam[groups][cols][None] * e[:, None])
                    Z = U.T @ y[:, cols]
                    res[cols] = (((1.0 - h) * Z) ** 2).sum(axis=0) / np.maximum(F - h.sum(axis=0), 1.0)
            var = np.where(single, np.maximum(var, res), var)
            choice = _choose(y, groups, var)
    lam, order = choice
    cols_of = [np.flatnonzero(groups == g) for g in range(G)]

    def smooth(rhs: np.ndarray) -> np.ndarray:
        out = np.empty_like(rhs)
        for g, c in enumerate(cols_of):
            if len(c):
                out[:, c] = cho_solve_banded((_factor(F, float(lam[g]), int(order[g])), False), rhs[:, c])
        return out

    fit = smooth(y)
    # Huber's M-estimate by pseudo-observations (y' = fit + ψ(y − fit), refitted with the same λ): a
    # sample far from the fit, where the outlier tests cannot look (the ends) or below their threshold,
    # pulls the fit with a bounded weight
    limit = HUBER * np.sqrt(np.bincount(groups, weights=var, minlength=G))[groups]   # (C,)
    for _ in range(ROBUST_ROUNDS):
        r = y - fit
        size = np.sqrt(np.stack([np.bincount(groups, weights=row, minlength=G) for row in r * r]))[:, groups]
        k = np.where(size > limit[None], limit[None] / np.maximum(size, 1e-300), 1.0)
        fit = smooth(fit + k * r)
    return fit, choice


def penalised_fit(y: np.ndarray, groups: np.ndarray, sigma: np.ndarray,
                  choice: tuple[np.ndarray, np.ndarray] | None = None,
                  out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothing-spline fits of the columns of ``y`` ``(F, C)`` with noise ``sigma`` ``(C,)``; the columns
    of one group (``groups[c]``, 0..G-1) share their ``λ`` and order, chosen by SURE (unless ``choice``
    ``(λ (G,), order (G,))`` is given). Returns the fits (in ``out`` if given, which may be ``y`` itself),
    ``λ`` and the order per group (a long track: each window chooses its own; its middle window's are
    returned)."""
    y = np.asarray(y, np.float64)
    F = y.shape[0]
    G = int(groups.max()) + 1 if len(groups) else 0
    if F <= max(ORDERS) + 1:
        return _into(out, y), np.zeros(G), np.full(G, ORDERS[0])
    var = np.asarray(sigma, np.float64) ** 2
    if F <= WINDOW:
        fit, (lam, order) = _solve(y, groups, var, choice)
        return (fit if out is None else _into(out, fit)), lam, order
    starts = _window_starts(F)
    mid = starts[len(starts) // 2]
    chosen: list[tuple[np.ndarray, np.ndarray]] = []

    def fit_window(a: int) -> np.ndarray:
        # each window chooses its own (unless given): a track's motion changes along a long clip (a
        # walk's turn is a line in one window and a curve in the next); the middle window's is reported
        fit, ch = _solve(y[a:a + WINDOW], groups, var, choice)
        if a == mid:
            chosen.append(ch)
        return fit

    fitted = _windowed(y, fit_window, starts, np.zeros_like(y) if out is None else out)
    return fitted, chosen[0][0], chosen[0][1]


def _into(out: np.ndarray | None, values: np.ndarray) -> np.ndarray:
    """``values`` copied into ``out`` (a new array if None)."""
    if out is None:
        return values.copy()
    out[...] = values
    return out


def _windowed(y: np.ndarray, fit_window: Callable[[int], np.ndarray], starts: list[int],
              out: np.ndarray) -> np.ndarray:
    """The fit of a long track from overlapping windows starting at ``starts`` (``fit_window(a)``: the fit
    of rows ``a .. a + WINDOW``, read from ``y``), cross-faded: each row the weighted sum of its windows' fits ÷ the sum of the weights.
    A row is written to ``out`` once the last window that covers it is done (before any later window
    reads ``y``), so ``out`` may be ``y``: the fits need only a few windows of rows besides the track."""
    F, C = y.shape
    ramp = np.ones(WINDOW)
    ramp[:OVERLAP] = (np.arange(OVERLAP) + 0.5) / OVERLAP
    ramp[-OVERLAP:] = ramp[:OVERLAP][::-1]
    acc, wacc, done = np.zeros((0, C)), np.zeros(0), 0    # rows done.. of the sums still open
    for k, a in enumerate(starts):
        w = ramp.copy()
        if k == 0:
            w[:OVERLAP] = 1.0
        if k == len(starts) - 1:
            w[-OVERLAP:] = 1.0
        fit = fit_window(a)
        grow = a + WINDOW - done - len(acc)
        if grow > 0:
            acc, wacc = np.concatenate([acc, np.zeros((grow, C))]), np.concatenate([wacc, np.zeros(grow)])
        acc[a - done:a - done + WINDOW] += w[:, None] * fit
        wacc[a - done:a - done + WINDOW] += w
        n = (starts[k + 1] if k + 1 < len(starts) else F) - done
        out[done:done + n] = acc[:n] / wacc[:n, None]
        acc, wacc, done = acc[n:], wacc[n:], done + n
    return out


def _window_starts(F: int) -> list[int]:
    """First frames of the overlapping windows of a track of ``F > WINDOW`` frames."""
    return list(range(0, F - WINDOW, WINDOW - OVERLAP)) + [F - WINDOW]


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
    g = None if good is None else np.broadcast_to(np.asarray(good, bool).reshape((F, -1)), (F, C))
    out = np.empty(C)
    for cols in column_blocks(C):   # a block of columns at a time: each column's scale is its own
        d = np.diff(x[:, cols], n=3, axis=0)
        if g is not None:
            gc = g[:, cols]
            d = np.where(gc[3:] & gc[2:-1] & gc[1:-2] & gc[:-3], d, np.nan)
        out[cols] = _trimmed_scale(d)
    return out / np.sqrt(DIFF3_GAIN)


def column_blocks(C: int, width: int = NOISE_COLUMNS) -> list[slice]:
    """Slices of ``width`` columns covering ``C`` (temporaries of a wide track stay bounded). No block is
    one column wide unless ``C`` is: a sum down one column is pairwise, down several it is row by row,
    so the values are those of one pass over every column."""
    bounds = list(range(0, C, width)) + [C]
    if C > 1 and bounds[-1] - bounds[-2] == 1:
        del bounds[-2]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def rotation_noise(q: np.ndarray, good: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Noise of rotation tracks ``(F, J, 4)`` (hemisphere-continuous quaternions): per quaternion number
    ``(J, 4)`` (its unit), and per joint ``(J,)`` as the RMS angle of the deviations (radians)."""
    F, J = q.shape[:2]
    g = None if good is None else np.repeat(np.broadcast_to(np.asarray(good, bool).reshape(
        (F, -1)), (F, J)), 4, axis=1)
    comp = vector_noise(q.reshape(F, J * 4), g).reshape(J, 4)
    return comp, np.sqrt(np.sum(comp ** 2, axis=1)) / QUAT_PER_RAD


def _about_mean(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each joint's track ``(F, J, 4)`` as rotation vectors ``(F, J, 3)`` about its chordal mean ``(J, 4)``
    (in the mean's own axes), and which joints stay within ``LOG_SPREAD`` of it ``(J,)``."""
    qbar = qnormalize(q.sum(axis=0))
    r = qlog(qmul(qconj(qbar)[None], q))
    near = np.max(np.linalg.norm(r, axis=-1), axis=0) < LOG_SPREAD
    return qbar, r, near


def _rotation_window(q: np.ndarray, good: np.ndarray | None, comp: np.ndarray
                     ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray] | None,
                                np.ndarray]:
    """One window of rotation tracks ``(F, J, 4)``: each joint near its mean fitted axis by axis (its own
    order and ``λ`` per axis), the others as quaternions (``comp``: the noise of their numbers, ``(J, 4)``).
    Returns the fits, the choices per axis ``(λ (3J,), order (3J,))`` and per joint for the quaternion
    fits (``(J,)`` each; None if no joint needed one), and which joints were near their mean ``(J,)``."""
    F, J = q.shape[:2]
    qbar, r, near = _about_mean(q)
    g3 = None if good is None else np.repeat(good, 3, axis=1)
    flat = r.reshape(F, 3 * J)
    fit_r, lam, order = penalised_fit(flat, np.arange(3 * J), vector_noise(flat, g3))
    out = qmul(qbar[None], qexp(fit_r.reshape(F, J, 3)))
    qchoice = None
    if not near.all():
        cols = np.flatnonzero(~near)
        sub, ql, qo = penalised_fit(q[:, cols].reshape(F, -1), np.repeat(np.arange(len(cols)), 4),
                                    comp[cols].reshape(-1))
        qchoice = (np.zeros(J), np.ones(J, np.int64))
        qchoice[0][cols], qchoice[1][cols] = ql, qo
        out[:, cols] = sub.reshape(F, len(cols), 4)
    # the input's hemisphere, frame by frame (the fits are cross-faded in quaternion numbers)
    out *= np.where(np.sum(out * q, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return out, (lam, order), qchoice, near


def smooth_rotations(q: np.ndarray, good: np.ndarray | None = None, inplace: bool = False) -> Fit:
    """Smoothing-spline fit of rotation tracks ``(F, J, 4)`` (hemisphere-continuous unit quaternions).

    A joint's track is written as rotation vectors about its mean rotation, in the mean's axes (for a
    hinge, one axis moves; a body turning about the vertical moves one axis far and tilts the others a
    little), and each axis is fitted with its own order and ``λ`` from its own estimated noise: a joint
    whose turn needs a parabola's ends no longer forces them on its still axes, whose ends then have the
    error of a mean, not of a parabola's end. A joint straying further than ``LOG_SPREAD`` from its mean
    (a spin) is fitted as its quaternion's four numbers (one order and ``λ``). Rotating the whole track
    rotates the result. ``Fit.sigma`` is each joint's RMS noise angle (rad); ``Fit.lam`` and
    ``Fit.order`` are per axis ``(J, 3)``. ``inplace``: the fit is written over ``q`` (float64)."""
    F, J = q.shape[:2]
    comp, angle = rotation_noise(q, good)
    y = np.asarray(q, np.float64).reshape(F, J * 4)
    g = None if good is None else np.broadcast_to(np.asarray(good, bool).reshape((F, -1)), (F, J))
    if F <= max(ORDERS) + 1:
        out = y.reshape(F, J, 4) if inplace else y.reshape(F, J, 4).copy()
        return Fit(out, angle, np.zeros((J, 3)), np.full((J, 3), ORDERS[0]))
    if F <= WINDOW:
        fit, (lam, order), qchoice, near = _rotation_window(y.reshape(F, J, 4), g, comp)
        out = _into(y if inplace else None, fit.reshape(F, J * 4)).reshape(F, J, 4)
    else:   # each window its own choices (see penalised_fit); the middle window's are reported
        starts = _window_starts(F)
        mid = starts[len(starts) // 2]
        chosen: list[tuple] = []

        def window(a: int) -> np.ndarray:
            fit, *choices = _rotation_window(y[a:a + WINDOW].reshape(WINDOW, J, 4),
                                             None if g is None else g[a:a + WINDOW], comp)
            if a == mid:
                chosen.append(choices)
            return fit.reshape(WINDOW, -1)

        out = _windowed(y, window, starts, y if inplace else np.zeros_like(y)).reshape(F, J, 4)
        (lam, order), qchoice, near = chosen[0]
    for f0 in range(0, F, WINDOW):   # normalised in place, in blocks of frames (each frame's own)
        b = out[f0:f0 + WINDOW]
        b /= np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    lam, order = lam.reshape(J, 3).copy(), order.reshape(J, 3).copy()
    if qchoice is not None:   # the joints fitted as quaternions (a long track: in its middle window)
        lam[~near], order[~near] = qchoice[0][~near, None], qchoice[1][~near, None]
    return Fit(out, angle, lam, order)


def smooth_vectors(x: np.ndarray, good: np.ndarray | None = None) -> Fit:
    """Smoothing-spline fit of tracks ``(F, ...)``, one ``λ`` per column from its estimated noise."""
    x = np.asarray(x, np.float64)
    F = x.shape[0]
    flat = x.reshape(F, -1)
    C = flat.shape[1]
    g = None if good is None else np.broadcast_to(np.asarray(good, bool).reshape(F, -1), (F, C))
    sig = vector_noise(flat, g)
    fit, lam, order = penalised_fit(flat, np.arange(C), sig)
    return Fit(fit.reshape(x.shape), sig, lam, order)


__all__ = ["Fit", "penalised_fit", "rotation_noise", "smooth_rotations", "smooth_vectors", "vector_noise"]
