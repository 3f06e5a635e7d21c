"""Gravity and the floor from the clip itself: a robust plane through the feet's contact points.

A monocular estimate lives in the camera's frame; a pitched or rolled camera makes its floor tilted
there. The soles of the feet while in contact lie on the floor, so the plane through them — fitted by
RANSAC (random triples of points, the plane most points lie within ``threshold`` of, refitted by least
squares to those) over the whole clip — gives the floor's normal, which is the direction of gravity,
and so the camera's pitch and roll. Levelling rotates the scene so that this normal is +Y.

Before there is a floor there is the body: the mean direction from the feet to the neck is the first
guess of up (a person stands and walks upright, leaning a few degrees at most), in which the contacts
are found whose soles the plane is fitted to.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhr_cli.motion.contacts import ContactOptions, detect_contacts
from mhr_cli.motion.space import PoseSpace
from mhr_cli.motion.world import RootFrame

Y = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Floor:
    """A plane ``n · x = offset`` (cm) with its upward unit normal ``n``, and how it was found."""

    normal: np.ndarray
    offset: float
    inliers: int          # contact points within the threshold of the plane
    points: int           # contact points it was fitted to


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation ``R`` with ``R a = b`` (unit vectors)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:   # opposite: half a turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 0.0, 1.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def body_up(neck: np.ndarray, feet: np.ndarray) -> np.ndarray:
    """The mean direction from the feet ``(F, n, 3)`` to the neck ``(F, 3)``, a unit vector."""
    d = neck - feet.mean(axis=1)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    up = d.mean(axis=0)
    return up / max(float(np.linalg.norm(up)), 1e-9)


def _plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points ``(N, 3)``: unit normal and offset."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def fit_floor(points: np.ndarray, up: np.ndarray, threshold: float = 2.0, iterations: int = 256,
              max_tilt: float = 45.0, seed: int = 0) -> Floor | None:
    """The floor through sole points ``(N, 3)`` (cm) by RANSAC: planes within ``max_tilt`` degrees of ``up``
    through random triples, the one with most points within ``threshold`` cm, refitted by least squares
    to them (twice). None when the points do not span a plane (fewer than 3, or all on a line)."""
    points = np.asarray(points, np.float64)
    N = len(points)
    if N < 3:
        return None
    rng = np.random.default_rng(seed)      # fixed: the same clip gives the same floor
    cos_tilt = math.cos(math.radians(max_tilt))
    triples = rng.integers(0, N, size=(iterations, 3))
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    n = np.cross(b - a, c - a)
    size = np.linalg.norm(n, axis=1)
    ok = size > 1.0                        # cm²: a triple spread over more than a point or a line
    n = n / np.maximum(size, 1e-12)[:, None]
    n *= np.where(n @ up < 0, -1.0, 1.0)[:, None]
    ok &= n @ up >= cos_tilt
    if not ok.any():
        return None
    n, a = n[ok], a[ok]
    d = np.abs(points @ n.T - np.sum(n * a, axis=1)[None])          # (N, candidates)
    counts = (d < threshold).sum(axis=0)
    k = int(np.argmax(counts))
    normal, offset = n[k], float(n[k] @ a[k])
    inside = np.abs(points @ normal - offset) < threshold
    for _ in range(2):
        if inside.sum() < 3:
            break
        normal, offset = _plane(points[inside])
        if normal @ up < 0:
            normal, offset = -normal, -offset
        inside = np.abs(points @ normal - offset) < threshold
    return Floor(normal, offset, int(inside.sum()), N)


def camera_tilt(up_in_camera: np.ndarray) -> tuple[float, float]:
    """(pitch, roll) in degrees of a camera in whose frame (x right, y up, z back) up is ``up_in_camera``:
    pitch positive looking down, roll positive turned clockwise as seen from behind the camera."""
    u = up_in_camera / np.linalg.norm(up_in_camera)
    return math.degrees(math.asin(float(np.clip(u[2], -1.0, 1.0)))), math.degrees(math.atan2(-u[0], u[1]))


def floor_of(points: np.ndarray, neck: np.ndarray, sole: np.ndarray, fps: float,
             options: ContactOptions) -> tuple[np.ndarray, Floor | None]:
    """Up and the floor of a motion: contact points ``(F, n, 3)`` and neck ``(F, 3)`` (cm), each point's
    height above its sole ``(n,)``. Contacts are found with the body's up as vertical; the floor is
    fitted to their soles. Returns the floor's normal (the body's up when no floor is found) and the floor."""
    up = body_up(neck, points)
    level = rotation_between(up, Y)
    contacts, _ = detect_contacts(points @ level.T, sole, fps, options)
    soles = points - sole[None, :, None] * up[None, None, :]
    floor = fit_floor(soles[contacts], up)
    return (floor.normal if floor is not None else up), floor


def level_pose(space: PoseSpace, frame: RootFrame, pose: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Parameters ``(F, P)`` of the body rotated as a whole by ``R`` about the origin."""
    q = space.quaternions(pose)
    q[:, space.root_row], t = frame.move(q[:, space.root_row], space.root_translation(pose), R, np.zeros(3))
    out = pose.copy()
    out[:, space.rotation] = space.rotation_parameters(q, pose)
    out[:, space.translation] = space.translation_parameters(t)
    return out


__all__ = ["Floor", "body_up", "camera_tilt", "fit_floor", "floor_of", "level_pose", "rotation_between"]
