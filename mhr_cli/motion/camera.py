"""A moving camera's trajectory: per-frame camera poses from SLAM or SfM, and the trajectory's scale.

Files (camera-to-world unless said, OpenCV camera axes: x right, y down, z forward; metres, or the
trajectory's own unit — monocular SLAM is up to scale):

* **TUM** text (what DPVO, DROID-SLAM and ORB-SLAM write): ``timestamp tx ty tz qx qy qz qw`` per line,
  ``#`` comments; a pose belongs to the frame whose time (frame number ÷ fps) is nearest, within half
  a frame;
* **COLMAP** ``images.txt`` (a file name ending in ``images.txt``): per image a line ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``
  (world-to-camera) and a line of 2D points (ignored); the frame is the number in ``NAME``, as for the
  per-frame files (the last group of digits);
* **.npz**: ``poses`` (F, 4, 4) camera-to-world (or the file's only (F, 4, 4) array), with optional
  ``timestamps`` (F,) seconds (matched as TUM) or ``frame`` (F,) frame numbers (else row k is frame k).

A frame without a pose is a gap. In the animation's world (model axes: x, y up, z back, cm) the camera
at frame f has rotation ``D R D`` and centre ``100 · s · D t`` (``D = diag(1, −1, −1)``, ``s`` the scale):
a static camera at the origin is the world of ``--root camera``. The scale that keeps planted feet still
is found by least squares over the contacts (:func:`estimate_scale`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhr_cli import safeload
from mhr_cli.errors import InvalidParameters
from mhr_cli.motion.contacts import ContactOptions, detect_contacts
from mhr_cli.motion.frames import DIGITS, MAX_FRAME_DIGITS
from mhr_cli.motion.gravity import Y, body_up, rotation_between
from mhr_cli.motion.timeline import runs
from mhr_cli.rotations import quaternion_to_matrix

D = np.diag([1.0, -1.0, -1.0])
MAX_POSES = 10_000_000


@dataclass(frozen=True)
class Trajectory:
    """Camera-to-world poses (OpenCV axes, the trajectory's unit), by time or by frame number."""

    R: np.ndarray                   # (N, 3, 3)
    t: np.ndarray                   # (N, 3)
    times: np.ndarray | None        # (N,) seconds, or None: matched by ``frames``
    frames: np.ndarray | None       # (N,) frame numbers
    source: str

    def at(self, frames: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For frame numbers ``(F,)``: which have a pose ``(F,)``, the camera's rotation ``(F, 3, 3)`` and
        centre per unit of scale ``(F, 3)`` cm in the model-axes world (identity and zero where none)."""
        frames = np.asarray(frames, np.int64)
        F = len(frames)
        idx = np.full(F, -1, np.int64)
        if self.times is not None:
            order = np.argsort(self.times, kind="stable")
            ts = self.times[order]
            want = frames / fps
            k = np.clip(np.searchsorted(ts, want), 1, len(ts) - 1) if len(ts) > 1 else np.zeros(F, np.int64)
            if len(ts) > 1:
                k = np.where(np.abs(ts[k - 1] - want) <= np.abs(ts[k] - want), k - 1, k)
            near = np.abs(ts[k] - want) <= 0.5 / fps + 1e-9
            idx = np.where(near, order[k], -1)
        else:
            lookup = {int(f): i for i, f in enumerate(self.frames)}
            idx = np.array([lookup.get(int(f), -1) for f in frames], np.int64)
        has = idx >= 0
        R = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
        c = np.zeros((F, 3))
        R[has] = D @ self.R[idx[has]] @ D
        c[has] = 100.0 * self.t[idx[has]] @ D
        return has, R, c


def _quat_matrix(q_xyzw: np.ndarray, where: str) -> np.ndarray:
    n = float(np.linalg.norm(q_xyzw))
    if not math.isfinite(n) or n < 1e-6:
        raise InvalidParameters(f"{where}: the rotation quaternion has no length ({n:g})")
    return quaternion_to_matrix(q_xyzw / n)


def _numbers(tokens: list[str], where: str, what: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in tokens])
    except ValueError:
        bad = next(x for x in tokens if not _is_float(x))
        raise InvalidParameters(f"{where}: '{safeload.clip(bad, 40)}' is not a number ({what})") from None
    if not np.all(np.isfinite(v)):
        raise InvalidParameters(f"{where}: a value is not a finite number ({what})")
    return v


def _is_float(x: str) -> bool:
    try:
        float(x)
        return True
    except ValueError:
        return False


def _read_tum(path: Path, text: str) -> Trajectory:
    what = "timestamp tx ty tz qx qy qz qw"
    times, R, t = [], [], []
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.replace(",", " ").split()
        where = f"{path}:{no}"
        if len(tok) != 8:
            raise InvalidParameters(f"{where}: expected 8 numbers ({what}), got {len(tok)}")
        v = _numbers(tok, where, what)
        times.append(v[0])
        t.append(v[1:4])
        R.append(_quat_matrix(v[4:8], where))
    if not times:
        raise InvalidParameters(f"{path}: no camera poses (TUM lines: {what})")
    return Trajectory(np.array(R), np.array(t), np.array(times), None, str(path))


def _read_colmap(path: Path, text: str) -> Trajectory:
    what = "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"
    R, t, frames, seen = [], [], [], {}
    points_next = False
    for no, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            continue
        if points_next:            # every image line is followed by its 2D points (possibly none)
            points_next = False
            continue
        s = line.strip()
        if not s:
            continue
        tok = s.split(None, 9)
        where = f"{path}:{no}"
        if len(tok) < 10:
            raise InvalidParameters(f"{where}: expected an image line ({what}), got {len(tok)} fields")
        v = _numbers(tok[1:8], where, what)
        digits = DIGITS.findall(Path(tok[9]).stem)
        if not digits:
            raise InvalidParameters(f"{where}: no frame number in the image name '{safeload.clip(tok[9], 60)}'")
        if len(digits[-1].lstrip("0")) > MAX_FRAME_DIGITS:
            raise InvalidParameters(f"{where}: the frame number in the image name "
                                    f"'{safeload.clip(tok[9], 60)}' has more than {MAX_FRAME_DIGITS} digits")
        frame = int(digits[-1])
        if frame in seen:
            raise InvalidParameters(f"{where}: frame {frame} already has a pose (line {seen[frame]})")
        seen[frame] = no
        R_wc = _quat_matrix(np.array([v[1], v[2], v[3], v[0]]), where)
        R.append(R_wc.T)
        t.append(-R_wc.T @ v[4:7])
        frames.append(frame)
        points_next = True
    if not frames:
        raise InvalidParameters(f"{path}: no images (COLMAP lines: {what})")
    return Trajectory(np.array(R), np.array(t), None, np.array(frames, np.int64), str(path))


def _read_npz(path: Path) -> Trajectory:
    arrays = safeload.read_npz_arrays(path, InvalidParameters)
    key = "poses" if "poses" in arrays else None
    if key is None:
        cands = [k for k, a in arrays.items() if np.ndim(a) == 3 and np.shape(a)[1:] == (4, 4)]
        if len(cands) != 1:
            raise InvalidParameters(f"{path}: expected 'poses' (F, 4, 4) camera-to-world matrices; the file has "
                                    f"{safeload.clip(', '.join(sorted(arrays)) or 'nothing')}")
        key = cands[0]
    P = np.asarray(arrays[key])
    if P.dtype.kind not in "fiu" or P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) == 0:
        raise InvalidParameters(f"{path}: {key} has shape {P.shape} ({P.dtype}), expected (F, 4, 4) numbers")
    P = P.astype(np.float64)
    bad = np.flatnonzero(~np.all(np.isfinite(P), axis=(1, 2)))
    if len(bad):
        raise InvalidParameters(f"{path}: {key}[{int(bad[0])}] holds a value that is not a finite number")
    R = P[:, :3, :3]
    off = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((off > 1e-3) | (det < 0) | (np.abs(P[:, 3] - [0, 0, 0, 1]).max(axis=1) > 1e-6))
    if len(bad):
        raise InvalidParameters(f"{path}: {key}[{int(bad[0])}] is not a rigid camera pose (a rotation and a "
                                "translation, last row 0 0 0 1)")
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    times = frames = None
    for name in ("timestamps", "frame"):
        if name in arrays:
            a = np.asarray(arrays[name]).reshape(-1)
            if a.dtype.kind not in "fiu" or a.shape != (len(P),) or not np.all(np.isfinite(a.astype(np.float64))):
                raise InvalidParameters(f"{path}: {name} must be {len(P)} finite numbers, one per pose")
            if name == "timestamps":
                times = a.astype(np.float64)
            else:
                if np.any(a != np.round(a)):
                    raise InvalidParameters(f"{path}: frame must hold whole frame numbers")
                frames = a.astype(np.int64)
                if len(np.unique(frames)) != len(frames):
                    raise InvalidParameters(f"{path}: frame numbers repeat")
            break
    if times is None and frames is None:
        frames = np.arange(len(P), dtype=np.int64)
    return Trajectory(R, P[:, :3, 3].copy(), times, frames, str(path))


def read_trajectory(path: str | Path) -> Trajectory:
    """Camera poses from a TUM trajectory, a COLMAP ``images.txt`` or an ``.npz`` (see the module)."""
    p = Path(path)
    if not p.is_file():
        raise InvalidParameters(f"{p}: no such camera trajectory file")
    if p.suffix.lower() == ".npz":
        return _read_npz(p)
    text = safeload.read_text(p, InvalidParameters, "camera trajectory")
    if p.name.lower().endswith("images.txt"):
        return _read_colmap(p, text)
    return _read_tum(p, text)


def estimate_scale(points: list[np.ndarray], neck: list[np.ndarray], R: list[np.ndarray], c: list[np.ndarray],
                   sole: np.ndarray, fps: float, options: ContactOptions, rounds: int = 4) -> tuple[float, int]:
    """The trajectory's scale ``s`` that keeps planted feet still, and the contact frames it rests on.

    Per segment: contact points ``(F, n, 3)`` and neck ``(F, 3)`` in the camera frame (cm, model axes),
    camera rotations ``(F, 3, 3)`` and centres per unit of scale ``(F, 3)``. A planted point's world
    position ``R_f p_f + s c_f`` should be one place over its contact: ``s`` minimises the spread, by
    least squares (closed form), with contacts found in the world of the current ``s`` (from 1, a few
    rounds). ``InvalidParameters`` when the camera does not move while a foot is planted."""
    s = 1.0
    used = 0
    for _ in range(rounds):
        num = den = 0.0
        used = 0
        for p, nk, Rf, cf in zip(points, neck, R, c):
            rp = np.einsum("fij,fnj->fni", Rf, p)
            world = rp + s * cf[:, None]
            up = body_up(np.einsum("fij,fj->fi", Rf, nk) + s * cf, world)
            contacts, _ = detect_contacts(world @ rotation_between(up, Y).T, sole, fps, options)
            for i in range(p.shape[1]):
                for r in runs(contacts[:, i]):
                    a = rp[r.start:r.stop, i]
                    b = cf[r.start:r.stop]
                    a, b = a - a.mean(0), b - b.mean(0)
                    num += float(np.sum(a * b))
                    den += float(np.sum(b * b))
                    used += r.length
        if den < 1e-6:
            raise InvalidParameters("--camera-scale auto: the camera does not move while a foot is planted, so "
                                    "the trajectory's scale cannot be found; give --camera-scale S")
        s_new = -num / den
        if not s_new > 0:
            raise InvalidParameters(f"--camera-scale auto: the planted feet give no positive scale ({s_new:.3g}); "
                                    "give --camera-scale S")
        done = abs(s_new - s) < 1e-4 * s
        s = s_new
        if done:
            break
    return s, used


__all__ = ["Trajectory", "estimate_scale", "read_trajectory"]
