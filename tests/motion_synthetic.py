"""A known motion and SAM 3D Body-like estimates of it: ground truth for ``mhr animate``.

:func:`procedural_walk` makes a walk on any MHR-like model (its parameter names): legs, arms and
spine swing with the gait phase, the body turns, the stance foot is kept flat and the root is
moved so that the stance foot stays where it landed (real contacts, no skating).
:func:`noisy_estimates` turns it into per-frame estimates as a monocular estimator gives them:
a few degrees of noise on every rotation, centimetres on the camera-frame translation (more in
depth), a noisy identity and skeleton per frame, a few single-joint spikes, a 180° flip of the
body and a run of frames without a detection. :func:`write_frames` saves them the way SAM 3D Body
does, one ``.npz`` per frame. The tests and ``benchmarks/bench_animate.py`` measure ``mhr
animate`` against the truth.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mhr_cli.assets import load_model
from mhr_cli.files import write_result
from mhr_cli.model import Model
from mhr_cli.params import Params, write_params
from mhr_cli.rotations import euler_xyz_to_matrix, matrix_to_euler_xyz

CAMERA_FROM_MODEL = np.array([1.0, -1.0, -1.0]) / 100.0   # model cm → SAM 3D Body camera metres


@dataclass
class Truth:
    """The motion that was made: parameters, and where each foot is on the ground."""

    params: Params            # identity (1, 45), pose (F, P) with the root translation, expression (F, 72)
    stance: np.ndarray        # (F, 2) bool: left, right foot in stance
    fps: float


def _set(pose: np.ndarray, names: list[str], name: str, value: np.ndarray | float) -> None:
    if name in names:
        pose[:, names.index(name)] = value


def procedural_walk(model: Model, frames: int = 150, fps: float = 30.0, cycle: float = 1.1,
                    turn_degrees: float = 120.0, seed: int = 0, start: tuple[float, float] = (-150.0, -550.0)) -> Truth:
    """A walk of ``frames`` frames with a gait ``cycle`` (s) turning by ``turn_degrees`` over the clip.

    The body starts at ``start`` (x, z cm, in front of a camera at the origin looking down −z) facing +x.
    """
    rng = np.random.default_rng(seed)
    names = model.parameter_names
    P = model.num_parameters
    F = frames
    t = np.arange(F) / fps
    phi = 2 * np.pi * t / cycle
    pose = np.zeros((F, P))
    # one body: identity and skeleton proportions
    identity = rng.normal(0, 0.6, (1, 45))
    scale = model.definition.scale_mask()
    pose[:, scale] = rng.normal(0, 0.08, scale.sum())
    lo, hi, _ = model.definition.limit_arrays()
    pose[:, scale] = np.clip(pose[:, scale], lo[scale], hi[scale])
    # legs: hip flexion h (forward = negative upleg_rz), knee flexion during swing
    for side, ph in (("l", phi), ("r", phi + np.pi)):
        h = 0.32 * np.sin(ph)
        swing = np.maximum(0.0, np.cos(ph))
        knee = 0.1 + 0.75 * swing ** 2
        _set(pose, names, f"{side}_upleg_rz", -h)
        _set(pose, names, f"{side}_upleg_ry", -0.04)
        _set(pose, names, f"{side}_knee_bend", knee)
        # arms swing against the leg of their side, hanging down a little more than MHR's rest
        _set(pose, names, f"{side}_uparm_rz", 0.45 * h)
        _set(pose, names, f"{side}_uparm_ry", -0.55)
        _set(pose, names, f"{side}_elbow_bend", 0.35 + 0.2 * np.sin(ph))
        _set(pose, names, f"{side}_wrist_rz", 0.1 * np.sin(ph + 0.5))
        for finger in ("index", "middle", "ring", "pinky"):
            _set(pose, names, f"{side}_{finger}1_rz", 0.25)
            _set(pose, names, f"{side}_{finger}2_rz", 0.35 + 0.05 * np.sin(ph))
    _set(pose, names, "spine_twist0", 0.06 * np.sin(phi))
    _set(pose, names, "spine_twist1", 0.04 * np.sin(phi))
    _set(pose, names, "spine_bend0", 0.05)
    _set(pose, names, "neck_twist", -0.05 * np.sin(phi))
    _set(pose, names, "head_bend", 0.05 + 0.03 * np.sin(2 * phi))
    u = t / max(t[-1], 1e-9)
    yaw = np.pi / 2 + np.radians(turn_degrees) * (3 * u ** 2 - 2 * u ** 3)
    _set(pose, names, "root_ry", yaw)
    _set(pose, names, "root_rx", 0.02 * np.sin(2 * phi))
    _flatten_feet(model, pose)
    # a truth inside the model's limits: the body's turn wrapped to (-π, π], the joints clipped
    root = np.array([n in ("root_rx", "root_ry", "root_rz") for n in names])
    pose[:, root] = np.angle(np.exp(1j * pose[:, root]))
    rot = ~scale & ~root & np.isfinite(lo) & np.isfinite(hi)
    pose[:, rot] = np.clip(pose[:, rot], lo[rot], hi[rot])
    stance = np.stack([np.cos(phi) <= 0, np.cos(phi + np.pi) <= 0], axis=1)
    _anchor_root(model, pose, stance, start)
    expression = np.zeros((F, 72))
    expression[:, 0] = 0.3 + 0.2 * np.sin(0.5 * phi)
    expression[:, 5] = np.clip(0.4 * np.sin(0.3 * phi), 0, None)
    return Truth(Params(identity, pose, expression, fps, "procedural walk"), stance, fps)


def _points(model: Model, pose: np.ndarray, joints: list[str]) -> np.ndarray:
    idx = [model.skeleton.index(j) for j in joints]
    return model.skeleton_state(model.joint_parameters(pose)).translation[:, idx]


def _flatten_feet(model: Model, pose: np.ndarray) -> None:
    """Set each ankle's bend so that heel and toe are at one height (a flat foot), by Newton's method."""
    names = model.parameter_names
    for side in ("l", "r"):
        k = names.index(f"{side}_foot_bend")
        joints = [f"{side}_subtalar", f"{side}_ball"]
        for _ in range(6):
            p = _points(model, pose, joints)
            slope = p[:, 1, 1] - p[:, 0, 1]
            pose2 = pose.copy()
            pose2[:, k] += 1e-4
            p2 = _points(model, pose2, joints)
            d = (p2[:, 1, 1] - p2[:, 0, 1] - slope) / 1e-4
            pose[:, k] -= slope / np.where(np.abs(d) > 1e-9, d, 1.0)


def _anchor_root(model: Model, pose: np.ndarray, stance: np.ndarray, start: tuple[float, float]) -> None:
    """Root translation that keeps the stance foot where it is and its sole on y = 0."""
    names = model.parameter_names
    tx, ty, tz = (names.index(n) for n in ("root_tx", "root_ty", "root_tz"))
    joints = ["l_subtalar", "l_ball", "r_subtalar", "r_ball"]
    p = _points(model, pose, joints)                              # root translation still zero
    anchor = np.stack([p[:, 0:2].mean(1), p[:, 2:4].mean(1)], axis=1)   # (F, 2 feet, 3)
    rest = _points(model, np.where(model.definition.scale_mask(), pose[:1], 0.0), joints)[0]
    sole = rest[:, 1].mean()                                      # the anchors' height over the sole at rest
    F = pose.shape[0]
    root = np.zeros((F, 3))
    root[0, [0, 2]] = start
    for f in range(F):
        foot = 0 if stance[f, 0] else 1
        if f:
            root[f, [0, 2]] = root[f - 1, [0, 2]] - (anchor[f, foot, [0, 2]] - anchor[f - 1, foot, [0, 2]])
        root[f, 1] = sole - anchor[f, foot, 1]
    # the translation parameters move the root by 10 cm per unit in MHR; solve generally
    T = model.definition.transform.reshape(model.skeleton.num_joints, 7, -1)
    root_joint = int(np.argmax(np.abs(T[:, 0, tx])))
    A = T[root_joint, :3][:, [tx, ty, tz]]
    pose[:, [tx, ty, tz]] = np.linalg.solve(A, root.T).T


@dataclass
class Estimates:
    """Per-frame estimates of a truth, as SAM 3D Body would give them, and what was done to them."""

    frames: np.ndarray                       # (N,) frame numbers that have a file
    mhr_model_params: np.ndarray             # (N, P), root translation zero
    shape_params: np.ndarray                 # (N, 45)
    expr_params: np.ndarray                  # (N, 72)
    pred_cam_t: np.ndarray                   # (N, 3) metres, camera frame
    spikes: list[tuple[int, str]] = field(default_factory=list)   # (frame, parameter)
    flips: list[int] = field(default_factory=list)
    gap: tuple[int, int] | None = None       # first and last missing frame


def noisy_estimates(model: Model, truth: Truth, seed: int = 1, rotation_deg: float = 3.0,
                    translation_cm: tuple[float, float, float] = (1.5, 1.5, 4.0), identity_sigma: float = 0.05,
                    skeleton_sigma: float = 0.02, expression_sigma: float = 0.03, spikes: int = 4,
                    spike_deg: float = 50.0, flips: int = 1, gap: int = 5) -> Estimates:
    """SAM 3D Body-like per-frame estimates of ``truth`` with the noise and failures described above."""
    rng = np.random.default_rng(seed)
    names = model.parameter_names
    pose = truth.params.pose.copy()
    F, P = pose.shape
    T = model.definition.transform.reshape(model.skeleton.num_joints, 7, P)
    rot = np.flatnonzero((np.abs(T[:, 3:6]).sum(axis=(0, 1)) > 0) & ~model.definition.scale_mask())
    tcols = [names.index(n) for n in ("root_tx", "root_ty", "root_tz")]
    rot = np.setdiff1d(rot, tcols)
    lo, hi, _ = model.definition.limit_arrays()
    locked = rot[lo[rot] == hi[rot]]          # MHR's *_flexible: the estimator moves them a little too
    pose[:, rot] += rng.normal(0, np.radians(rotation_deg), (F, len(rot)))
    pose[:, locked] = truth.params.pose[:, locked] + rng.normal(0, np.radians(0.5), (F, len(locked)))
    scale = model.definition.scale_mask()
    pose[:, scale] += rng.normal(0, skeleton_sigma, (F, scale.sum()))
    root_cm = truth.params.pose[:, tcols] * 10.0
    cam = (root_cm + rng.normal(0, 1, (F, 3)) * np.asarray(translation_cm)) * CAMERA_FROM_MODEL
    pose[:, tcols] = 0.0
    identity = truth.params.identity + rng.normal(0, identity_sigma, (F, 45))
    expression = truth.params.expression + rng.normal(0, expression_sigma, (F, 72))
    est = Estimates(np.arange(F), pose, identity, expression, cam)
    # failures, away from the ends and from each other
    usable = np.arange(10, F - 10)
    picks = rng.choice(usable[::7], size=min(spikes + flips + 1, len(usable[::7])), replace=False)
    big = [names.index(n) for n in ("l_elbow_bend", "r_knee_bend", "l_upleg_rz", "r_uparm_rz", "head_twist",
                                    "l_wrist_rz") if n in names]
    for f in picks[:spikes]:
        k = int(rng.choice(big))
        pose[f, k] += np.radians(spike_deg) * rng.choice([-1, 1])
        est.spikes.append((int(f), names[k]))
    ri = [names.index(n) for n in ("root_rx", "root_ry", "root_rz")]
    for f in picks[spikes:spikes + flips]:
        R = euler_xyz_to_matrix(pose[f, ri])
        turned = euler_xyz_to_matrix(np.array([0.0, np.pi, 0.0])) @ R   # facing the other way
        pose[f, ri] = matrix_to_euler_xyz(turned)
        est.flips.append(int(f))
    if gap and len(picks) > spikes + flips:
        g0 = int(picks[spikes + flips])
        est.gap = (g0, g0 + gap - 1)
        keep = (est.frames < g0) | (est.frames > g0 + gap - 1)
        est.frames, est.mhr_model_params = est.frames[keep], pose[keep]
        est.shape_params, est.expr_params, est.pred_cam_t = identity[keep], expression[keep], cam[keep]
    return est


def write_frames(folder: str | Path, est: Estimates, prefix: str = "frame_") -> list[Path]:
    """One ``.npz`` per frame, keys as SAM 3D Body saves them (float32), named ``frame_0000.npz`` …"""
    folder = Path(folder)
    out = []
    for i, f in enumerate(est.frames):
        cam = est.pred_cam_t[i]
        # a plausible detection box (pixels) around where the body is
        cx, cy = 640 + 900 * cam[0] / cam[2], 360 + 900 * cam[1] / cam[2]
        h = 900 * 1.7 / cam[2]
        arrays = {"mhr_model_params": est.mhr_model_params[i].astype(np.float32),
                  "shape_params": est.shape_params[i].astype(np.float32),
                  "expr_params": est.expr_params[i].astype(np.float32),
                  "pred_cam_t": cam.astype(np.float32),
                  "bbox": np.array([cx - h / 4, cy - h / 2, cx + h / 4, cy + h / 2], np.float32)}
        path = folder / f"{prefix}{int(f):04d}.npz"
        write_result(path, arrays)
        out.append(path)
    return out


def write_stacked(path: str | Path, est: Estimates, fps: float | None = None) -> Path:
    """All frames in one stacked ``.npz`` (float32 arrays ``(N, n)`` and their ``frame`` numbers), the
    other input form of ``mhr animate``: a long clip without one file per frame."""
    arrays = {"mhr_model_params": est.mhr_model_params.astype(np.float32),
              "shape_params": est.shape_params.astype(np.float32),
              "expr_params": est.expr_params.astype(np.float32),
              "pred_cam_t": est.pred_cam_t.astype(np.float32),
              "frame": np.asarray(est.frames, np.int64)}
    if fps is not None:
        arrays["fps"] = np.array(fps)
    write_result(path, arrays)
    return Path(path)


def main(argv: list[str] | None = None) -> None:
    """``python -m tests.motion_synthetic FOLDER``: a demo clip of SAM 3D Body-like per-frame files."""
    ap = argparse.ArgumentParser(prog="python -m tests.motion_synthetic",
                                 description="Write a procedural walk as SAM 3D Body-like per-frame .npz files "
                                             "(noise, spikes, a flipped frame, a gap), to try mhr animate on.")
    ap.add_argument("folder", type=Path, help="where the frame_NNNN.npz files go (created if missing)")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--assets", type=Path, default=None, help="MHR assets folder (default: the embedded model)")
    ap.add_argument("--truth", type=Path, default=None, help="also write the true motion as a parameter file")
    args = ap.parse_args(argv)
    if args.frames < 30:
        ap.error("--frames must be at least 30")
    model = load_model(args.assets, 6)
    truth = procedural_walk(model, args.frames, args.fps, seed=args.seed)
    est = noisy_estimates(model, truth, seed=args.seed + 1)
    args.folder.mkdir(parents=True, exist_ok=True)
    paths = write_frames(args.folder, est)
    if args.truth is not None:
        write_params(args.truth, truth.params, model)
    # a short clip has room for fewer failures (or none): say what it holds
    made = [f"frames {est.gap[0]}-{est.gap[1]} missing" if est.gap else "no gap",
            f"a flip at {', '.join(map(str, est.flips))}" if est.flips else "no flip",
            f"spikes at {', '.join(str(f) for f, _ in est.spikes)}" if est.spikes else "no spikes"]
    print(f"wrote {len(paths)} frames to {args.folder} ({args.frames} frames at {args.fps:g} fps; {', '.join(made)})")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
