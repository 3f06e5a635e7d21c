"""Clips with known truth for ``mhr animate`` in the world, the textbook peers, and the standard metrics.

* clips: short noisy walks with one spike, a walk with turns (spikes, a flip, a gap), a person
  standing still; seen by a static camera that may be pitched and rolled, or by a moving camera
  whose trajectory (camera-to-world, OpenCV axes, metres, possibly scaled) is written as TUM text;
* peers on the raw numbers: the textbook offline smoother (a cubic smoothing spline per parameter,
  its strength chosen by GCV — ``scipy.interpolate.make_smoothing_spline(lam=None)`` —, spikes
  dropped by a median test, angles unwrapped) and the ComfyUI SAM 3D Body nodes' Savitzky-Golay;
* metrics against the truth: MPJPE, W-MPJPE (first two frames aligned), WA-MPJPE (whole clip
  aligned by a similarity), PA-MPJPE (per frame), acceleration error, foot sliding.

World frame of the truth: model axes (x, y up, z), centimetres, the floor at y = 0. A camera pose is
``(R, c)``: camera-to-world rotation in the model's camera axes (x right, y up, z back) and centre (cm).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mhr_cli.model import Model
from mhr_cli.motion.contacts import FeetModel
from mhr_cli.motion.so3 import qmul
from mhr_cli.motion.space import PoseSpace
from tests.motion_synthetic import Estimates, Truth, _set, noisy_estimates, procedural_walk, write_frames
from mhr_cli.motion.world import RootFrame
from mhr_cli.params import Params
from mhr_cli.rotations import matrix_to_quaternion

D = np.diag([1.0, -1.0, -1.0])          # model axes ↔ OpenCV axes

__all__ = ["Clip", "D", "Estimates", "Truth", "camera_pose", "clip", "gcv_spline_peer", "metrics", "noisy_estimates",
           "procedural_walk", "raw_pose", "savgol_peer", "standing", "view", "write_frames", "write_tum"]


# -- motions ----------------------------------------------------------------------------------------

def standing(model: Model, frames: int = 90, fps: float = 30.0, seed: int = 0,
             at: tuple[float, float] = (0.0, 0.0)) -> Truth:
    """A person standing still on the floor (y = 0) at ``at`` (x, z cm), arms and head moving a little."""
    rng = np.random.default_rng(seed)
    names = model.parameter_names
    P = model.num_parameters
    t = np.arange(frames) / fps
    pose = np.zeros((frames, P))
    scale = model.definition.scale_mask()
    lo, hi, _ = model.definition.limit_arrays()
    pose[:, scale] = np.clip(rng.normal(0, 0.08, scale.sum()), lo[scale], hi[scale])
    for side, ph in (("l", 0.0), ("r", 1.3)):
        _set(pose, names, f"{side}_uparm_ry", -0.9)
        _set(pose, names, f"{side}_elbow_bend", 0.4 + 0.25 * np.sin(2 * np.pi * 0.4 * t + ph))
        _set(pose, names, f"{side}_upleg_ry", -0.04)
        _set(pose, names, f"{side}_knee_bend", 0.05)
    _set(pose, names, "head_twist", 0.2 * np.sin(2 * np.pi * 0.25 * t))
    _set(pose, names, "root_ry", 0.3)
    identity = rng.normal(0, 0.6, (1, 45))
    sole = FeetModel(model, np.ones(P, bool)).sole_offsets(identity[0], np.where(scale, pose[0], 0.0))
    _flat_soles(model, pose, sole)
    # the root: the feet's soles on y = 0, the body at ``at``
    space = PoseSpace(model)
    p = joints(model, pose)[:, [model.skeleton.index(j) - 1 for j in ("l_subtalar", "l_ball", "r_subtalar",
                                                                      "r_ball")]]
    t = np.zeros((frames, 3))
    t[:, 1] = -(p[..., 1] - sole).mean(axis=1)
    t[:, 0] = at[0] - p[:, :, 0].mean(axis=1)
    t[:, 2] = at[1] - p[:, :, 2].mean(axis=1)
    pose[:, space.translation] = space.translation_parameters(space.root_translation(pose) + t)
    stance = np.ones((frames, 2), bool)
    return Truth(Params(identity, pose, np.zeros((frames, 72)), fps, "standing"), stance, fps)


def _flat_soles(model: Model, pose: np.ndarray, sole: np.ndarray) -> None:
    """Each ankle bent so that the heel's and the toe's soles are at one height (a foot flat on the floor)."""
    names = model.parameter_names
    for side, (h, b) in (("l", (0, 1)), ("r", (2, 3))):
        k = names.index(f"{side}_foot_bend")
        idx = [model.skeleton.index(f"{side}_subtalar") - 1, model.skeleton.index(f"{side}_ball") - 1]
        want = sole[b] - sole[h]
        for _ in range(8):
            p = joints(model, pose)[:, idx, 1]
            slope = p[:, 1] - p[:, 0] - want
            pose2 = pose.copy()
            pose2[:, k] += 1e-4
            p2 = joints(model, pose2)[:, idx, 1]
            d = (p2[:, 1] - p2[:, 0] - want - slope) / 1e-4
            pose[:, k] -= slope / np.where(np.abs(d) > 1e-9, d, 1.0)


# -- cameras ----------------------------------------------------------------------------------------

def _rot(axis: int, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def camera_pose(pitch: float = 0.0, roll: float = 0.0, yaw: float = 0.0,
                centre: tuple[float, float, float] = (0.0, 150.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world ``(R, c)``: looking down −z, turned by ``yaw`` (°, about +y, to the left), pitched
    down by ``pitch`` (°) and rolled clockwise by ``roll`` (°, as seen from behind the camera)."""
    R = _rot(1, yaw) @ _rot(0, -pitch) @ _rot(2, -roll)
    return R, np.asarray(centre, np.float64)


def view(model: Model, truth: Truth, R: np.ndarray, c: np.ndarray) -> Truth:
    """The truth as a camera at ``(R, c)`` (one pose, or per frame ``(F, 3, 3)``, ``(F, 3)``) sees it: the
    body in the camera's model-axes frame (what ``noisy_estimates`` turns into SAM 3D Body outputs)."""
    F = truth.params.pose.shape[0]
    R = np.broadcast_to(R, (F, 3, 3))
    c = np.broadcast_to(c, (F, 3))
    Rt = np.transpose(R, (0, 2, 1))
    pose = pose_moved(model, truth.params.pose, Rt, -np.einsum("fij,fj->fi", Rt, c))
    return replace(truth, params=replace(truth.params, pose=pose))


def pose_moved(model: Model, pose: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Parameters ``(F, P)`` of the body moved rigidly by ``x → R x + t`` (per frame)."""
    space = PoseSpace(model)
    frame = RootFrame.of(space, pose[0])
    q = space.quaternions(pose)
    trans = space.root_translation(pose)
    q_root, trans = frame.move(q[:, space.root_row], trans, R, t)
    q[:, space.root_row] = q_root
    out = pose.copy()
    out[:, space.rotation] = space.rotation_parameters(q, pose)
    out[:, space.translation] = space.translation_parameters(trans)
    return out


def write_tum(path: Path, R: np.ndarray, c: np.ndarray, fps: float, scale: float = 1.0,
              frames: np.ndarray | None = None) -> None:
    """A TUM trajectory (``timestamp tx ty tz qx qy qz qw``, camera-to-world, OpenCV axes, metres ÷
    ``scale``) of camera poses in the model-axes world (cm)."""
    F = len(R)
    frames = np.arange(F) if frames is None else frames
    R_cv = D @ R @ D
    t_cv = (c @ D) / 100.0 / scale
    q = matrix_to_quaternion(R_cv)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for f, t, qq in zip(frames, t_cv, q):
        lines.append(f"{f / fps:.6f} " + " ".join(f"{v:.9f}" for v in (*t, *qq)))
    Path(path).write_text("\n".join(lines) + "\n")


# -- clips --------------------------------------------------------------------------------------------

@dataclass
class Clip:
    """A named clip: the truth in the world, what the estimator saw, and the camera."""

    name: str
    truth: Truth                    # world frame
    est: Estimates                  # per-frame estimates (camera frame)
    R: np.ndarray                   # (F, 3, 3) camera-to-world (model axes)
    c: np.ndarray                   # (F, 3) cm


def clip(model: Model, name: str) -> Clip:
    """The test clips by name: ``short60``, ``short120`` (noise and one spike), ``walk150`` (turns,
    spikes, a flip, a gap), ``pitched`` (standing, static camera 20° down), ``rolled`` (walking, 10°
    pitch and 8° roll), ``moving`` (standing, the camera slides 2 m sideways and pans 30°)."""
    if name in ("short60", "short120"):
        F = int(name[5:])
        truth = procedural_walk(model, F, seed=3 if F == 60 else 4)
        R, c = camera_pose()
        c = np.array([0.0, 0.0, 0.0])
        kw = dict(spikes=1, flips=0, gap=0, seed=5 if F == 60 else 6)
    elif name == "walk150":
        truth = procedural_walk(model, 150)
        R, c = np.eye(3), np.zeros(3)
        kw = dict(seed=1)
    elif name == "pitched":
        truth = standing(model, 150, at=(0.0, -400.0))
        R, c = camera_pose(pitch=20.0)
        kw = dict(spikes=1, flips=0, gap=0, seed=7)
    elif name == "rolled":
        truth = procedural_walk(model, 150, seed=2, start=(-150.0, -550.0))
        R, c = camera_pose(pitch=10.0, roll=8.0, centre=(0.0, 120.0, 0.0))
        kw = dict(spikes=2, flips=0, gap=0, seed=8)
    elif name in ("moving", "scaled"):
        F = 150
        truth = standing(model, F, at=(0.0, -400.0))
        u = np.arange(F) / (F - 1)
        s = 3 * u ** 2 - 2 * u ** 3
        R = np.stack([camera_pose(pitch=15.0, yaw=-30.0 * si)[0] for si in s])
        c = np.stack([np.array([200.0 * si, 150.0, 0.0]) for si in s])
        kw = dict(spikes=1, flips=0, gap=0, seed=9)
    else:
        raise KeyError(name)
    F = truth.params.pose.shape[0]
    R = np.broadcast_to(R, (F, 3, 3)).copy()
    c = np.broadcast_to(c, (F, 3)).copy()
    seen = view(model, truth, R, c)
    est = noisy_estimates(model, seen, **kw)
    return Clip(name, truth, est, R, c)


# -- peers on the raw numbers -----------------------------------------------------------------------------

def raw_pose(model: Model, est: Estimates, F: int) -> tuple[np.ndarray, np.ndarray]:
    """The estimates as they are on frames 0..F-1 (NaN rows where missing), root from ``pred_cam_t``,
    and which frames have an estimate."""
    space = PoseSpace(model)
    raw = np.full((F, model.num_parameters), np.nan)
    raw[est.frames] = est.mhr_model_params
    raw[np.ix_(est.frames, space.translation)] = space.translation_parameters(est.pred_cam_t *
                                                                             np.array([1.0, -1.0, -1.0]) * 100.0)
    seen = np.zeros(F, bool)
    seen[est.frames] = True
    return raw, seen


def in_world(model: Model, pose: np.ndarray, R: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Camera-frame parameters moved into the world by the camera poses (rows with NaN stay NaN)."""
    ok = np.all(np.isfinite(pose), axis=1)
    out = pose.copy()
    out[ok] = pose_moved(model, pose[ok], R[ok], c[ok])
    return out


def _median_spikes(y: np.ndarray, k: float = 4.0, half: int = 3) -> np.ndarray:
    """Samples further than ``k`` robust standard deviations from their running median (``2·half+1``)."""
    F = len(y)
    pad = np.concatenate([np.full(half, np.nan), y, np.full(half, np.nan)])
    med = np.nanmedian(np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1), axis=1)
    r = y - med
    mad = 1.4826 * np.median(np.abs(r - np.median(r)))
    return np.abs(r) > k * max(mad, 1e-12) if F > 2 * half else np.zeros(F, bool)


def _angles(model: Model) -> np.ndarray:
    space = PoseSpace(model)
    return space.rotation


def gcv_spline_peer(model: Model, raw: np.ndarray, seen: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """The textbook offline smoother: per parameter, angles unwrapped, spikes dropped by a median test,
    a cubic smoothing spline with its strength chosen by GCV, evaluated at every frame."""
    from scipy.interpolate import make_smoothing_spline

    F, P = raw.shape
    t = np.arange(F) / fps
    out = np.empty_like(raw)
    angles = set(_angles(model).tolist())
    for k in range(P):
        y = raw[seen, k].copy()
        if k in angles:
            y = np.unwrap(y)
        keep = ~_median_spikes(y)
        x, y = t[seen][keep], y[keep]
        if np.ptp(y) < 1e-12 or len(y) < 5:
            out[:, k] = np.interp(t, x, y)
            continue
        out[:, k] = make_smoothing_spline(x, y, lam=None)(t)
    return out


def savgol_peer(raw: np.ndarray, seen: np.ndarray, window: int = 9, order: int = 2) -> np.ndarray:
    """The ComfyUI SAM 3D Body nodes' smoothing: Savitzky-Golay on the numbers, gaps filled linearly."""
    from scipy.signal import savgol_filter

    F = len(raw)
    filled = np.stack([np.interp(np.arange(F), np.flatnonzero(seen), raw[seen, k]) for k in range(raw.shape[1])], 1)
    return savgol_filter(filled, window, order, axis=0, mode="interp")


# -- metrics -------------------------------------------------------------------------------------------------

def joints(model: Model, pose: np.ndarray) -> np.ndarray:
    """World joint positions ``(F, J, 3)`` cm (every joint but the static ``body_world``)."""
    return model.skeleton_state(model.joint_parameters(pose)).translation[:, 1:]


def _similarity(a: np.ndarray, b: np.ndarray, scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising ``|s R a + t − b|²`` over point sets ``(N, 3)`` (Umeyama)."""
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A)
    d = np.sign(np.linalg.det(U @ Vt))
    E = np.diag([1.0, 1.0, d])
    R = U @ E @ Vt
    s = float((S * np.diag(E)).sum() / (A * A).sum()) if scale else 1.0
    return s, R, mb - s * R @ ma


def _aligned(p: np.ndarray, q: np.ndarray, scale: bool) -> np.ndarray:
    s, R, t = _similarity(p.reshape(-1, 3), q.reshape(-1, 3), scale)
    return s * p @ R.T + t


def ends_and_rest(p: np.ndarray, q: np.ndarray, edge: int = 8) -> tuple[float, float]:
    """The root-relative error of joints ``p`` against ``q`` ``(F, J, 3)``: its mean over the first and
    last ``edge`` frames, and over the rest."""
    rr = np.linalg.norm((p - p[:, :1]) - (q - q[:, :1]), axis=-1).mean(axis=1)
    return float(np.r_[rr[:edge], rr[-edge:]].mean()), float(rr[edge:-edge].mean())


def metrics(model: Model, pose: np.ndarray, truth: np.ndarray, stance: np.ndarray | None = None,
            edge: int = 8) -> dict[str, float]:
    """Joint errors of ``pose`` against ``truth`` ``(F, P)`` (cm unless named mm):

    ``mpjpe`` (as given), ``rr_mpjpe`` (root-relative), ``w_mpjpe`` (first two frames aligned rigidly),
    ``wa_mpjpe`` (the whole clip aligned by a similarity), ``pa_mpjpe`` (each frame by a similarity),
    ``accel`` (acceleration error, cm/frame²), ``edge_ratio`` (root-relative error over the first and
    last ``edge`` frames ÷ the rest), ``edge_ratio_world`` (the same on ``mpjpe``), ``foot_slide_mm``
    (mean step of the contact joints while the truth's foot is in stance)."""
    p, q = joints(model, pose), joints(model, truth)
    err = np.linalg.norm(p - q, axis=-1)                                        # (F, J)
    rr = np.linalg.norm((p - p[:, :1]) - (q - q[:, :1]), axis=-1)
    s2, R2, t2 = _similarity(p[:2].reshape(-1, 3), q[:2].reshape(-1, 3), False)
    w = np.linalg.norm(p @ R2.T + t2 - q, axis=-1)
    wa = np.linalg.norm(_aligned(p, q, True) - q, axis=-1)
    pa = np.array([np.linalg.norm(_aligned(p[f], q[f], True) - q[f], axis=-1).mean() for f in range(len(p))])
    acc = np.linalg.norm((p[2:] - 2 * p[1:-1] + p[:-2]) - (q[2:] - 2 * q[1:-1] + q[:-2]), axis=-1)
    F = len(p)
    ends = np.zeros(F, bool)
    ends[:edge] = ends[-edge:] = True
    out = {"mpjpe": float(err.mean()), "rr_mpjpe": float(rr.mean()), "w_mpjpe": float(w.mean()),
           "wa_mpjpe": float(wa.mean()), "pa_mpjpe": float(pa.mean()), "accel": float(acc.mean()),
           "edge_ratio": float(np.divide(*ends_and_rest(p, q, edge))),
           "edge_ratio_world": float(err[ends].mean() / err[~ends].mean())}
    if stance is not None:
        names = model.skeleton.names
        feet = [names.index(j) - 1 for j in ("l_subtalar", "l_ball", "r_subtalar", "r_ball")]
        st = np.repeat(stance, 2, axis=1)
        both = st[1:] & st[:-1]
        step = np.linalg.norm(np.diff(p[:, feet], axis=0), axis=-1) * 10.0
        out["foot_slide_mm"] = float(step[both].mean())
    return out


def root_quaternion(model: Model, pose: np.ndarray) -> np.ndarray:
    """The root joint's world rotation ``(F, 4)``."""
    space = PoseSpace(model)
    frame = RootFrame.of(space, pose[0])
    return qmul(frame.cq[None], space.quaternions(pose)[:, space.root_row])
