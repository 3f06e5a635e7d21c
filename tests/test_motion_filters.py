"""Rotations over time and their filters: quaternion maths, One-Euro on SO(3), Savitzky-Golay, Gaussian."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mhr_cli.motion.filters import METHODS, SmoothOptions, smooth_rotations, smooth_vectors
from mhr_cli.motion.so3 import qangle, qconj, qexp, qlog, qmul, qslerp


def rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q)   # scipy is (x, y, z, w) too


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    return Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_quat()


def test_products_and_logs_match_scipy() -> None:
    rng = np.random.default_rng(0)
    a, b = random_quats(rng, 50), random_quats(rng, 50)
    np.testing.assert_allclose(rot(qmul(a, b)).as_matrix(), (rot(a) * rot(b)).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot(qconj(a)).as_matrix(), rot(a).inv().as_matrix(), atol=1e-12)
    np.testing.assert_allclose(qlog(a), rot(a).as_rotvec(), atol=1e-10)
    r = rng.normal(0, 1.0, (50, 3))
    r *= np.minimum(1.0, 3.0 / np.linalg.norm(r, axis=1, keepdims=True))   # angles below π: one rotation vector
    np.testing.assert_allclose(rot(qexp(r)).as_rotvec(), r, atol=1e-10)
    np.testing.assert_allclose(qlog(qexp(r)), r, atol=1e-10)
    np.testing.assert_allclose(qexp(np.zeros((1, 3))), [[0, 0, 0, 1]])


def test_distance_and_slerp_ignore_the_sign() -> None:
    rng = np.random.default_rng(1)
    a, b = random_quats(rng, 20), random_quats(rng, 20)
    want = (rot(a).inv() * rot(b)).magnitude()
    np.testing.assert_allclose(qangle(a, b), want, atol=1e-10)
    np.testing.assert_allclose(qangle(a, -b), want, atol=1e-10)
    mid = qslerp(a, -b, 0.5)
    np.testing.assert_allclose(qangle(a, mid), want / 2, atol=1e-9)
    np.testing.assert_allclose(qangle(mid, b), want / 2, atol=1e-9)
    np.testing.assert_allclose(qangle(qslerp(a, b, 0.0), a), 0, atol=1e-7)
    np.testing.assert_allclose(qangle(qslerp(a, b, 1.0), b), 0, atol=1e-7)


def noisy_track(rng: np.random.Generator, F: int = 240, J: int = 6, noise_deg: float = 4.0,
                speed: float = 1.0, fps: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth motion per joint (rotation about a fixed axis by a sine) and noisy measurements of it."""
    t = np.arange(F) / fps
    axes = rng.normal(size=(J, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angle = speed * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(J)
    truth = qexp(axes[None] * angle[..., None])
    noise = qexp(rng.normal(0, np.radians(noise_deg) / np.sqrt(3), (F, J, 3)))
    return t, truth, qmul(truth, noise)


@pytest.mark.parametrize("method", ["one-euro", "savgol", "gaussian"])
def test_filters_remove_most_of_the_noise(method: str) -> None:
    rng = np.random.default_rng(2)
    t, truth, meas = noisy_track(rng, speed=0.5)
    out = smooth_rotations(meas, t, SmoothOptions(method=method, sigma=2.0))
    raw_err = np.degrees(qangle(meas, truth)).mean()
    err = np.degrees(qangle(out, truth)).mean()
    assert err < raw_err / 2, (method, raw_err, err)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)


def test_none_keeps_the_rotations() -> None:
    rng = np.random.default_rng(3)
    t, _, meas = noisy_track(rng, F=20)
    out = smooth_rotations(meas, t, SmoothOptions(method="none"))
    np.testing.assert_allclose(qangle(out, meas), 0.0, atol=1e-7)


@pytest.mark.parametrize("method", ["one-euro", "savgol", "gaussian"])
def test_rotating_the_whole_track_rotates_the_result(method: str) -> None:
    """Filtering does not depend on the frame the rotations are written in (left and right invariance)."""
    rng = np.random.default_rng(4)
    t, _, meas = noisy_track(rng, F=60, J=3)
    C, D = random_quats(rng, 1)[0], random_quats(rng, 1)[0]
    o = SmoothOptions(method=method)
    a = smooth_rotations(qmul(C, qmul(meas, D)), t, o)
    b = qmul(C, qmul(smooth_rotations(meas, t, o), D))
    np.testing.assert_allclose(qangle(a, b), 0.0, atol=1e-6)


@pytest.mark.parametrize("method", ["one-euro", "savgol", "gaussian"])
def test_sign_flips_of_the_input_change_nothing(method: str) -> None:
    rng = np.random.default_rng(5)
    t, _, meas = noisy_track(rng, F=50, J=4)
    flipped = meas * np.where(rng.random((50, 4, 1)) < 0.5, -1.0, 1.0)
    o = SmoothOptions(method=method)
    np.testing.assert_allclose(qangle(smooth_rotations(flipped, t, o), smooth_rotations(meas, t, o)), 0, atol=1e-9)


@pytest.mark.parametrize("method", ["one-euro", "savgol", "gaussian"])
def test_a_single_axis_stays_a_single_axis(method: str) -> None:
    """A hinge (knee) rotates about one axis; its filtered rotation does too (the parameters map back exactly)."""
    rng = np.random.default_rng(6)
    t = np.arange(90) / 30.0
    angle = 0.8 * np.sin(t * 3) + rng.normal(0, 0.05, 90)
    q = qexp(np.stack([0 * angle, 0 * angle, angle], -1))[:, None]
    out = smooth_rotations(q, t, SmoothOptions(method=method))
    np.testing.assert_allclose(out[..., :2], 0.0, atol=1e-12)


def test_one_euro_is_time_based() -> None:
    """Its cutoff is in Hz, not in frames: on a steady turn the causal filter lags by τ = 1 / (2π f_c)
    seconds, whatever the frame rate."""
    for fps in (24.0, 30.0, 120.0):
        t = np.arange(int(6 * fps)) / fps
        truth = qexp(np.stack([0 * t, 0.5 * t, 0 * t], -1))[:, None]   # 0.5 rad/s about y
        out = smooth_rotations(truth, t, SmoothOptions(beta=0.0, min_cutoff=1.0, causal=True))
        lag = qangle(out, truth)[-1, 0] / 0.5
        assert abs(lag - 1.0 / (2 * np.pi)) < 2e-3, (fps, lag)


def test_one_euro_two_passes_cancel_the_lag() -> None:
    """On a steady turn the causal filter lags behind; forwards then backwards it does not."""
    t = np.arange(120) / 30.0
    truth = qexp(np.stack([0 * t, 1.5 * t, 0 * t], -1))[:, None]      # 1.5 rad/s about y
    o = SmoothOptions(beta=0.0, min_cutoff=1.0)
    causal = smooth_rotations(truth, t, SmoothOptions(beta=0.0, min_cutoff=1.0, causal=True))
    twice = smooth_rotations(truth, t, o)
    mid = slice(30, 90)
    assert np.degrees(qangle(causal, truth))[mid].mean() > 5.0
    assert np.degrees(qangle(twice, truth))[mid].mean() < 0.05


def test_one_euro_follows_fast_motion_more_with_beta() -> None:
    rng = np.random.default_rng(8)
    t, truth, meas = noisy_track(rng, speed=2.5, noise_deg=1.0)
    slow = smooth_rotations(meas, t, SmoothOptions(beta=0.0, causal=True))
    fast = smooth_rotations(meas, t, SmoothOptions(beta=2.0, causal=True))
    assert np.degrees(qangle(fast, truth)).mean() < 0.7 * np.degrees(qangle(slow, truth)).mean()


@pytest.mark.parametrize("method", METHODS)
def test_vectors(method: str) -> None:
    rng = np.random.default_rng(9)
    t = np.arange(150) / 30.0
    truth = np.stack([100 * t, 5 * np.sin(3 * t), -300 + 0 * t], -1)
    meas = truth + rng.normal(0, 2.0, truth.shape)
    out = smooth_vectors(meas, t, SmoothOptions(method=method), unit=0.01)
    err, raw = np.abs(out - truth)[5:-5].mean(), np.abs(meas - truth)[5:-5].mean()
    if method == "none":
        np.testing.assert_array_equal(out, meas)
    else:
        assert err < raw / 2, (method, raw, err)


def test_short_tracks_and_bad_settings() -> None:
    t = np.arange(2) / 30.0
    q = np.array([[[0, 0, 0, 1.0]], [[0, 0, 0.1, 0.995]]])
    np.testing.assert_allclose(smooth_rotations(q, t, SmoothOptions(method="savgol")), q / np.linalg.norm(q, axis=-1,
                                                                                                             keepdims=True))
    t5 = np.arange(5) / 30.0   # a window longer than the track shrinks to fit
    x = np.arange(5.0)[:, None]
    np.testing.assert_allclose(smooth_vectors(x, t5, SmoothOptions(method="savgol", window=9, polyorder=2)), x,
                               atol=1e-12)
    for bad in (dict(method="kalman"), dict(min_cutoff=0.0), dict(beta=-1.0), dict(window=4), dict(polyorder=15),
                dict(sigma=float("nan"))):
        with pytest.raises(ValueError):
            SmoothOptions(**bad).check()


def test_own_savgol_gaussian_and_trimmed_mean_match_scipy() -> None:
    """The filters are written out so that ``mhr animate`` does not import scipy.signal (a second of start-up)."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.signal import savgol_filter
    from scipy.stats import trim_mean

    from mhr_cli.motion.body import trimmed_mean
    from mhr_cli.motion.filters import gaussian, savgol

    x = np.random.default_rng(10).normal(size=(40, 3, 4))
    for w, o in ((5, 2), (9, 2), (15, 3), (7, 0)):
        np.testing.assert_allclose(savgol(x, w, o), savgol_filter(x, w, o, axis=0, mode="interp"), atol=1e-12)
    for sigma in (0.7, 1.5, 4.0):
        np.testing.assert_allclose(gaussian(x, sigma), gaussian_filter1d(x, sigma, axis=0, mode="nearest"), atol=1e-12)
    for p in (0.0, 0.1, 0.2, 0.3):
        np.testing.assert_allclose(trimmed_mean(x, p), trim_mean(x, p, axis=0), atol=1e-12)
