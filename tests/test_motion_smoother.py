"""The offline smoother's rotation fit (mhr_cli/motion/smoother.py): each axis of a joint's rotation about
its mean fitted on its own, a spinning joint as its quaternion, long tracks in windows."""
from __future__ import annotations

import numpy as np
import pytest

from mhr_cli.motion import smoother
from mhr_cli.motion.so3 import qangle, qexp, qmul, qnormalize
from mhr_cli.rotations import continuous_quaternions


def _turning(F: int, turn_deg: float, noise_deg: float, seed: int, axis: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """One joint turning by ``turn_deg`` (a smoothstep) about ``axis``, its other axes still, and the
    same with ``noise_deg`` per axis: truth and measurement ``(F, 1, 4)``."""
    rng = np.random.default_rng(seed)
    u = np.arange(F) / (F - 1)
    r = np.zeros((F, 3))
    r[:, axis] = np.radians(turn_deg) * (3 * u ** 2 - 2 * u ** 3)
    tilt = qexp(np.array([0.3, -0.2, 0.5]))          # a joint whose rest is not the identity
    truth = qmul(tilt, qexp(r))[:, None]
    meas = qmul(truth, qexp(rng.normal(0.0, np.radians(noise_deg), (F, 1, 3))))
    return truth, continuous_quaternions(meas)


def test_a_turning_joint_fitted_axis_by_axis() -> None:
    """The body turns 120° about one axis over 90 frames: fitted as one quaternion, every number took the
    order the turn needs, and the still axes a parabola's ends; axis by axis, the still axes take a
    level fit. Measured over 16 draws: the first and last 8 frames' error 1.59° → 1.16°, inside 1.06° →
    0.82°."""
    axes, quat = [], []
    for seed in range(16):
        truth, meas = _turning(90, 120.0, 3.0, seed)
        fit = smoother.smooth_rotations(meas.copy())
        assert fit.order[0, 1] == 3 and min(fit.order[0, 0], fit.order[0, 2]) == 1, fit.order
        comp, _ = smoother.rotation_noise(meas)
        q4, _, _ = smoother.penalised_fit(meas.reshape(90, 4), np.zeros(4, np.int64), comp.reshape(-1))
        axes.append(np.degrees(qangle(fit.values, truth))[:, 0])
        quat.append(np.degrees(qangle(qnormalize(q4), truth[:, 0])))
    a, q = np.mean(axes, axis=0), np.mean(quat, axis=0)
    ends = np.r_[0:8, 82:90]
    print("ends", a[ends].mean(), q[ends].mean(), "inside", a[8:-8].mean(), q[8:-8].mean())
    assert a[ends].mean() < 0.8 * q[ends].mean()
    assert a[8:-8].mean() < 0.9 * q[8:-8].mean()


def test_rotating_the_whole_track_rotates_the_result() -> None:
    _, meas = _turning(70, 80.0, 3.0, 3)
    C = qexp(np.array([0.7, -1.1, 0.4]))
    a = smoother.smooth_rotations(qmul(C, meas)).values
    b = qmul(C, smoother.smooth_rotations(meas.copy()).values)
    np.testing.assert_allclose(qangle(a, b), 0.0, atol=1e-9)


def test_a_spin_is_fitted_as_a_quaternion() -> None:
    """Two whole turns: too far from any mean for rotation vectors; the quaternion fit follows it."""
    truth, meas = _turning(120, 720.0, 2.0, 5, axis=2)
    fit = smoother.smooth_rotations(meas.copy())
    err = np.degrees(qangle(fit.values, truth))[:, 0]
    step = np.degrees(qangle(fit.values[1:], fit.values[:-1]))[:, 0]
    true_step = np.degrees(qangle(truth[1:], truth[:-1]))[:, 0]
    assert err.mean() < 1.5 and err.max() < 4.0, (err.mean(), err.max())
    assert np.max(np.abs(step - true_step)) < 3.0
    assert np.all(fit.order[0] == fit.order[0, 0])        # one order for the whole quaternion


@pytest.mark.parametrize("inplace", [False, True])
def test_long_tracks_in_windows(inplace: bool) -> None:
    """1,200 frames (three windows): a joint turning 150° and one spinning, fitted without seams, and
    written over the input when asked, with the same numbers."""
    F = 1200
    t_turn, m_turn = _turning(F, 150.0, 3.0, 7)
    t_spin, m_spin = _turning(F, 1080.0, 3.0, 8, axis=0)
    truth = np.concatenate([t_turn, t_spin], axis=1)
    meas = np.concatenate([m_turn, m_spin], axis=1)
    ref = smoother.smooth_rotations(meas.copy()).values
    q = meas.copy()
    out = smoother.smooth_rotations(q, inplace=inplace).values
    np.testing.assert_array_equal(out, ref)
    if inplace:
        assert np.shares_memory(out, q)
    err = np.degrees(qangle(out, truth))
    assert err.mean() < 1.0 and err.max() < 4.0, (err.mean(axis=0), err.max(axis=0))
    acc = np.degrees(qangle(out[2:], out[1:-1]) - qangle(out[1:-1], out[:-2]))
    assert np.abs(acc).max() < 0.5                       # no jump where the windows meet
