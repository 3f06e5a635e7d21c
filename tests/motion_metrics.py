"""How good an animation is: rotation error against a reference, jitter, foot slide, bone lengths.

Pure functions of parameters and joint positions, used by the tests and
``benchmarks/bench_animate.py`` to measure ``mhr animate`` against a known motion.
"""
from __future__ import annotations

import numpy as np

from mhr_cli.model import Model
from mhr_cli.motion.so3 import qangle
from mhr_cli.motion.space import PoseSpace


def rotation_error_deg(space: PoseSpace, pose: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Geodesic angle (degrees) between each rotation joint's own rotation in ``pose`` and in
    ``reference`` ``(F, P)``, per frame (mean over joints) ``(F,)``."""
    return np.degrees(qangle(space.quaternions(pose), space.quaternions(reference))).mean(axis=1)


def joint_positions(model: Model, pose: np.ndarray) -> np.ndarray:
    """World joint positions ``(F, J, 3)`` cm."""
    return model.skeleton_state(model.joint_parameters(pose)).translation


def jitter(positions: np.ndarray) -> float:
    """Mean joint acceleration, ``|p[f+1] − 2 p[f] + p[f−1]|`` (cm per frame²) over joints and frames."""
    acc = positions[2:] - 2 * positions[1:-1] + positions[:-2]
    return float(np.linalg.norm(acc, axis=-1).mean())


def foot_slide_mm(points: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Displacement (mm) of each contact point from one frame to the next while in contact at both."""
    both = contacts[1:] & contacts[:-1]
    step = np.linalg.norm(np.diff(points, axis=0), axis=-1) * 10.0
    return step[both]


def bone_lengths(model: Model, pose: np.ndarray) -> np.ndarray:
    """Distance (cm) of every joint from its parent, per frame ``(F, B)``: every bone below the root
    joints' children (a root's child is placed by the root translation, not by a bone)."""
    p = joint_positions(model, pose)
    parents = model.skeleton.parents
    child = np.flatnonzero((parents >= 0) & (parents[np.maximum(parents, 0)] >= 0))
    return np.linalg.norm(p[:, child] - p[:, parents[child]], axis=-1)
