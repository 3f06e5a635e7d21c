"""What every run of ``mhr animate`` measures about itself: the input's noise, the output's jitter and
foot skate (no ground truth needed).

* **noise**, estimated from the input (:mod:`.smoother`): per body part the median over its joints of
  each joint's RMS noise angle (degrees), and the root translation's standard deviation per axis (cm);
* **jitter**: the output's mean joint acceleration ``|p[f+1] − 2 p[f] + p[f−1]|`` (cm/frame²);
* **foot skate**: how far the contact points move from one frame to the next while in contact
  (mm/frame, mean and max).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

# a joint belongs to the part of its nearest ancestor (itself included) named here; else the trunk
PART_ROOTS = (("l_wrist", "left hand"), ("r_wrist", "right hand"), ("l_clavicle", "left arm"),
              ("r_clavicle", "right arm"), ("l_upleg", "left leg"), ("r_upleg", "right leg"), ("c_neck", "head"))


@dataclass(frozen=True)
class Noise:
    """The input's estimated noise: per rotation joint (RMS angle, radians) and per translation axis (cm)."""

    rotation: np.ndarray     # (Jr,) radians
    translation: np.ndarray  # (3,) cm


def body_parts(names: list[str], parents: np.ndarray, joints: np.ndarray, root: int) -> list[str]:
    """The body part of each of ``joints``: ``root`` for the root, else by its nearest named ancestor."""
    roots = {n: part for n, part in PART_ROOTS}
    out = []
    for j in joints:
        if int(j) == root:
            out.append("root")
            continue
        k, part = int(j), "trunk"
        while k >= 0:
            if names[k] in roots:
                part = roots[names[k]]
                break
            k = int(parents[k])
        out.append(part)
    return out


def noise_record(noise: Noise, parts: list[str]) -> dict[str, Any]:
    """JSON-ready noise per body part (degrees) and of the root translation (cm per axis)."""
    deg = np.degrees(noise.rotation)
    order = ["root", "trunk", "head", "left arm", "right arm", "left hand", "right hand", "left leg", "right leg"]
    by_part = {}
    for p in order + sorted(set(parts) - set(order)):
        sel = [d for d, q in zip(deg, parts) if q == p]
        if sel:
            by_part[p] = round(float(np.median(sel)), 3)
    return {"rotation_deg": by_part, "translation_cm": [round(float(v), 3) for v in noise.translation]}


def jitter(positions: np.ndarray) -> float:
    """Mean joint acceleration (cm/frame²) of ``(F, J, 3)``; 0 below 3 frames."""
    if positions.shape[0] < 3:
        return 0.0
    return float(acceleration_norms(positions).mean())


def foot_skate_mm(points: np.ndarray, contacts: np.ndarray) -> tuple[float, float]:
    """Mean and largest step (mm/frame) of contact points ``(F, n, 3)`` cm while in contact at both frames."""
    both = contacts[1:] & contacts[:-1]
    if not both.any():
        return 0.0, 0.0
    step = np.linalg.norm(np.diff(points, axis=0), axis=-1)[both] * 10.0
    return float(step.mean()), float(step.max())


def acceleration_norms(positions: np.ndarray) -> np.ndarray:
    """Each joint's acceleration (cm/frame²) ``(F − 2, J)`` of ``(F, J, 3)``; :func:`jitter` is their mean."""
    return np.linalg.norm(positions[2:] - 2 * positions[1:-1] + positions[:-2], axis=-1)


def quality_record(jitter_cm: float, points: np.ndarray, contacts: np.ndarray) -> dict[str, Any]:
    """The output's jitter (:func:`jitter`) and foot skate, JSON-ready."""
    mean, worst = foot_skate_mm(points, contacts)
    return {"jitter_cm_per_frame2": round(jitter_cm, 4), "foot_skate_mm": {"mean": round(mean, 3),
                                                                                   "max": round(worst, 3)}}


def describe_world(meta: dict[str, Any]) -> list[str]:
    """Printable lines of a segment record's noise, quality and world (camera, scale, floor)."""
    lines = []
    noise = meta.get("noise") or {}
    if noise:
        parts = ", ".join(f"{k} {v:.1f}°" for k, v in noise["rotation_deg"].items())
        t = "/".join(f"{v:.1f}" for v in noise["translation_cm"])
        lines.append(f"noise (estimated): {parts}; root translation {t} cm (x/y/z)")
    q = meta.get("quality") or {}
    if q:
        fs = q["foot_skate_mm"]
        lines.append(f"quality: jitter {q['jitter_cm_per_frame2']:.3f} cm/frame²; foot skate in contacts "
                     f"{fs['mean']:.2f} mm/frame (max {fs['max']:.2f})")
    w = meta.get("world") or {}
    cam = w.get("camera")
    if cam:
        how = (f"auto, from {cam['scale_contact_frames']} contact frames" if cam["scale_from"] == "auto" else "given")
        lines.append(f"camera: {cam['file']}, {cam['frames_with_pose']} frames with a pose; scale {cam['scale']:.4g} "
                     f"({how})")
    if "pitch_deg" in w:
        fl = w.get("floor")
        where = (f"floor {fl['camera_height_cm'] / 100:.2f} m below the camera, normal "
                 f"({', '.join(f'{v:.3f}' for v in fl['normal'])}), {fl['inliers']} of {fl['contact_points']} contact "
                 "points on it" if fl else "no floor found (up from the body)")
        lines.append(f"gravity: camera pitch {w['pitch_deg']:.1f}° (down), roll {w['roll_deg']:.1f}°; {where}")
    return lines


__all__ = ["Noise", "describe_world", "PART_ROOTS", "body_parts", "acceleration_norms", "foot_skate_mm", "jitter", "noise_record", "quality_record"]
