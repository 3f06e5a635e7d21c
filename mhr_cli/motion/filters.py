"""Temporal filters for rotation tracks (on SO(3)) and vector tracks, batched over joints.

Rotations are unit quaternions ``(F, J, 4)`` along a frame axis, filtered as rotations, never
as Euler numbers:

* **One-Euro** (Casiez et al. 2012) on SO(3): each step moves the filtered rotation towards the
  measurement along the geodesic (``q̂ ← q̂ · exp(a · log(q̂⁻¹ q))``), with the smoothing factor
  ``a`` from a cutoff frequency that rises with the filtered angular speed (``min_cutoff + beta ·
  |ω̂|``): strong smoothing when still, little lag when fast. It is time-based (``dt`` from the
  frame times). Offline, the default runs it forwards and then backwards over the result, which
  cancels the lag of the causal filter (``causal=True`` keeps the single forward pass).
* **spline** (the offline default, :mod:`.smoother`): a smoothing spline per joint, its strength from
  the joint's estimated noise;
* **Savitzky-Golay** and **Gaussian** windows on hemisphere-continuous quaternions, then
  renormalised: the chordal mean of nearby rotations, which commutes with rotating the whole
  track (left or right), so the result does not depend on any axis convention.

Vectors ``(F, ..., C)`` (root translation, expression coefficients) get the same filters; the
One-Euro speed of a vector is the norm over its last axis ``C``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhr_cli.motion.smoother import smooth_rotations as spline_rotations
from mhr_cli.motion.smoother import smooth_vectors as spline_vectors
from mhr_cli.motion.so3 import qexp, qlog, qmul, qconj, qnormalize
from mhr_cli.rotations import continuous_quaternions

METHODS = ("auto", "spline", "one-euro", "savgol", "gaussian", "none")


@dataclass(frozen=True)
class SmoothOptions:
    """Which filter and its settings (the same settings serve rotations, translations, expressions)."""

    method: str = "auto"       # auto: the spline smoother offline, One-Euro when causal
    min_cutoff: float = 0.7    # One-Euro: cutoff at rest, Hz
    beta: float = 0.8          # One-Euro: cutoff gained per unit of speed (rad/s, m/s, coefficient/s), Hz
    d_cutoff: float = 1.0      # One-Euro: cutoff of the speed estimate, Hz
    causal: bool = False       # One-Euro: one forward pass only (real-time behaviour, with its lag)
    window: int = 15           # Savitzky-Golay window, frames (odd)
    polyorder: int = 2         # Savitzky-Golay polynomial order
    sigma: float = 1.5         # Gaussian standard deviation, frames

    @property
    def kind(self) -> str:
        """The filter that runs: ``auto`` is ``spline`` offline and ``one-euro`` when causal."""
        if self.method == "auto":
            return "one-euro" if self.causal else "spline"
        return self.method

    def check(self) -> None:
        """Raise ``ValueError`` on settings no filter can use (the CLI validates them first)."""
        if self.method not in METHODS:
            raise ValueError(f"unknown smoothing method '{self.method}' (use {', '.join(METHODS)})")
        if self.causal and self.method != "auto" and self.method != "one-euro":
            raise ValueError(f"--causal is the One-Euro filter's forward pass; the {self.method} filter is offline")
        for name in ("min_cutoff", "d_cutoff", "sigma"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive number, got {v}")
        if not math.isfinite(self.beta) or self.beta < 0:
            raise ValueError(f"beta must be a non-negative number, got {self.beta}")
        if self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"the Savitzky-Golay window must be an odd number ≥ 3, got {self.window}")
        if not 0 <= self.polyorder < self.window:
            raise ValueError(f"the Savitzky-Golay order must be in [0, window), got {self.polyorder}")


def _alpha(dt: np.ndarray | float, cutoff: np.ndarray | float) -> np.ndarray:
    """Exponential smoothing factor of a first-order low-pass at ``cutoff`` Hz over ``dt`` seconds."""
    tau = 1.0 / (2.0 * np.pi * np.asarray(cutoff, np.float64))
    return 1.0 / (1.0 + tau / dt)


def _one_euro_rotations_pass(q: np.ndarray, times: np.ndarray, o: SmoothOptions) -> np.ndarray:
    out = np.empty_like(q)
    qh = q[0].copy()
    wh = np.zeros(q.shape[1:-1] + (3,))
    out[0] = qh
    for f in range(1, q.shape[0]):
        dt = abs(float(times[f] - times[f - 1])) or 1e-6
        rel = qlog(qmul(qconj(qh), q[f]))             # from the filtered rotation to the measurement
        wh += _alpha(dt, o.d_cutoff) * (rel / dt - wh)
        a = _alpha(dt, o.min_cutoff + o.beta * np.linalg.norm(wh, axis=-1))
        qh = qnormalize(qmul(qh, qexp(rel * a[..., None])))
        out[f] = qh
    return out


def _one_euro_vectors_pass(x: np.ndarray, times: np.ndarray, o: SmoothOptions, unit: float) -> np.ndarray:
    out = np.empty_like(x)
    xh = x[0].copy()
    dh = np.zeros_like(xh)
    out[0] = xh
    for f in range(1, x.shape[0]):
        dt = abs(float(times[f] - times[f - 1])) or 1e-6
        dh += _alpha(dt, o.d_cutoff) * ((x[f] - xh) / dt - dh)
        a = _alpha(dt, o.min_cutoff + o.beta * unit * np.linalg.norm(dh, axis=-1))
        xh = xh + a[..., None] * (x[f] - xh)
        out[f] = xh
    return out


def savgol(x: np.ndarray, window: int, order: int) -> np.ndarray:
    """Savitzky-Golay smoothing along axis 0 (``scipy.signal.savgol_filter``'s result with
    ``mode="interp"``: the first and last half-windows from the polynomial fitted to the first and
    last window), without importing scipy.signal (it costs a second at start-up)."""
    x = np.asarray(x, np.float64)
    F, half = x.shape[0], window // 2
    t = np.arange(-half, half + 1, dtype=np.float64)
    A = np.vander(t, order + 1, increasing=True)             # (w, order + 1)
    fit = np.linalg.pinv(A)                                  # polynomial coefficients of a window
    flat = x.reshape(F, -1)
    out = np.empty_like(flat)
    win = np.lib.stride_tricks.sliding_window_view(flat, window, axis=0)   # (F - w + 1, C, w)
    out[half:F - half] = win @ fit[0]
    for rows, block, at in ((slice(0, half), flat[:window], t[:half]), (slice(F - half, F), flat[F - window:],
                                                                         t[half + 1:])):
        out[rows] = np.vander(at, order + 1, increasing=True) @ (fit @ block)
    return out.reshape(x.shape)


def gaussian(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0, edges extended with the end values (``scipy.ndimage``'s
    ``gaussian_filter1d`` with ``mode="nearest"``, truncated at 4 σ)."""
    x = np.asarray(x, np.float64)
    radius = int(4.0 * sigma + 0.5)
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    k /= k.sum()
    flat = x.reshape(x.shape[0], -1)
    padded = np.concatenate([np.repeat(flat[:1], radius, 0), flat, np.repeat(flat[-1:], radius, 0)])
    win = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1, axis=0)
    return (win @ k[::-1]).reshape(x.shape)


def _window(o: SmoothOptions, F: int) -> int | None:
    """The Savitzky-Golay window that fits F frames (None: too few frames to filter)."""
    w = min(o.window, F if F % 2 else F - 1)
    return w if w > o.polyorder and w >= 3 else None


def smooth_rotations(q: np.ndarray, times: np.ndarray, options: SmoothOptions) -> np.ndarray:
    """Filter rotation tracks ``(F, J, 4)`` sampled at ``times`` (seconds); returns unit quaternions."""
    q = continuous_quaternions(qnormalize(q))
    F = q.shape[0]
    kind = options.kind
    if kind == "none" or F < 3:
        return q
    if kind == "spline":
        return continuous_quaternions(spline_rotations(q).values)
    if kind == "one-euro":
        out = _one_euro_rotations_pass(q, times, options)
        if not options.causal:
            out = _one_euro_rotations_pass(out[::-1], times[::-1], options)[::-1]
        return continuous_quaternions(out)
    if kind == "savgol":
        w = _window(options, F)
        out = q if w is None else savgol(q, w, options.polyorder)
    else:
        out = gaussian(q, options.sigma)
    return continuous_quaternions(qnormalize(out))


def smooth_vectors(x: np.ndarray, times: np.ndarray, options: SmoothOptions, unit: float = 1.0) -> np.ndarray:
    """Filter vector tracks ``(F, ..., C)``; ``unit`` converts their speed to the unit ``beta`` is in."""
    x = np.asarray(x, np.float64)
    F = x.shape[0]
    kind = options.kind
    if kind == "none" or F < 3:
        return x.copy()
    if kind == "spline":
        return spline_vectors(x).values
    if kind == "one-euro":
        out = _one_euro_vectors_pass(x, times, options, unit)
        if not options.causal:
            out = _one_euro_vectors_pass(out[::-1], times[::-1], options, unit)[::-1]
        return np.ascontiguousarray(out)
    if kind == "savgol":
        w = _window(options, F)
        return x.copy() if w is None else savgol(x, w, options.polyorder)
    return gaussian(x, options.sigma)
