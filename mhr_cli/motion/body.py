"""One body for a whole clip: a shared identity and skeleton, estimated robustly from every frame.

A per-frame estimator gives each frame its own identity (45 blendshape coefficients) and its
own skeleton proportions (the parameters that move joints apart: the ``scale`` set and
MHR's ``*_flexible`` lengths). Averaged robustly in parameter space (a trimmed mean or the
median, per parameter) they give the clip one body; every frame's pose is then re-expressed
with it (its joint angles kept), so bone lengths are constant over the clip.

Frames whose body is far from the clip's (a detection of someone else, a failed frame) are
found by their distance to the first estimate: the identity's effect on the mesh (RMS over
vertices, cm) and the skeleton's on the joints at rest (RMS, cm). They are left out of the
estimate and reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mhr_cli.model import Model

FK_CHUNK = 512   # frames per forward-kinematics block: the world transforms of a long clip are never all held


def joint_positions(model: Model, pose: np.ndarray, joints: np.ndarray | list[int] | None = None) -> np.ndarray:
    """World joint positions ``(F, J, 3)`` of model parameters ``(F, P)`` (only the ``joints`` given, if any),
    evaluated :data:`FK_CHUNK` frames at a time (each frame is its own, so the values are those of one call
    over every frame)."""
    pose = np.asarray(pose, np.float64)
    F = pose.shape[0]
    pick = slice(None) if joints is None else np.asarray(joints, np.int64)
    if F <= FK_CHUNK:
        return model.skeleton_state(model.joint_parameters(pose)).translation[:, pick]
    J = model.skeleton.num_joints if joints is None else len(pick)
    out = np.empty((F, J, 3))
    for f0 in range(0, F, FK_CHUNK):
        out[f0:f0 + FK_CHUNK] = model.skeleton_state(model.joint_parameters(pose[f0:f0 + FK_CHUNK])).translation[:, pick]
    return out


METHODS = ("trimmed-mean", "median")


def skeleton_mask(model: Model) -> np.ndarray:
    """Parameters ``(P,)`` that set the skeleton's proportions: the ``scale`` set and every other one
    that drives a joint translation or scale channel, except the root translation (``translation``)."""
    d = model.definition
    T = d.transform.reshape(model.skeleton.num_joints, 7, -1)
    moves = (np.abs(T[:, :3]).sum(axis=(0, 1)) > 0) | (np.abs(T[:, 6]).sum(axis=0) > 0) | d.scale_mask()
    translation = set(d.parameter_sets.get("translation", ())) or {"root_tx", "root_ty", "root_tz"}
    return moves & ~np.array([n in translation for n in d.parameter_names], bool)


@dataclass(frozen=True)
class Body:
    """The clip's body and how far each frame's estimate was from it."""

    identity: np.ndarray       # (45,)
    skeleton: np.ndarray       # (P,) values of the skeleton parameters (others zero)
    mask: np.ndarray           # (P,) bool, which parameters are the skeleton
    distance_cm: np.ndarray    # (N,) each frame's body from the shared one (NaN: frame not used)
    outliers: np.ndarray       # (N,) bool, frames left out as a different body
    used: int                  # frames the estimate is made of


def trimmed_mean(x: np.ndarray, proportion: float) -> np.ndarray:
    """Mean over axis 0 after cutting ``int(proportion · n)`` values from each end (scipy's ``trim_mean``)."""
    n = x.shape[0]
    k = int(proportion * n)
    if 2 * k >= n:
        return np.median(x, axis=0)
    return np.sort(x, axis=0)[k:n - k].mean(axis=0)


def _average(x: np.ndarray, method: str, trim: float) -> np.ndarray:
    if method == "median":
        return np.median(x, axis=0)
    return trimmed_mean(x, trim)


class BodyDistance:
    """Distance (cm) between bodies: identity on the mesh and skeleton on the joints, both RMS."""

    def __init__(self, model: Model, mask: np.ndarray):
        shapes = model.mesh.identity_shapes.astype(np.float64)
        V = shapes.shape[1]
        self.gram = np.einsum("svc,tvc->st", shapes, shapes) / max(V, 1)
        self.model = model
        self.mask = mask

    def rest_joints(self, pose: np.ndarray) -> np.ndarray:
        """Joint positions ``(N, J, 3)`` of the skeletons of ``pose`` ``(N, P)`` at rest."""
        p = np.where(self.mask, pose, 0.0)
        return joint_positions(self.model, p)

    def __call__(self, identity: np.ndarray, pose: np.ndarray, ref_identity: np.ndarray,
                 ref_joints: np.ndarray) -> np.ndarray:
        d = identity - ref_identity
        shape2 = np.einsum("ns,st,nt->n", d, self.gram, d)
        joints2 = np.empty(len(pose))
        for f0 in range(0, len(pose), FK_CHUNK):   # each frame's distance is its own: in blocks
            rest = self.rest_joints(pose[f0:f0 + FK_CHUNK])
            joints2[f0:f0 + FK_CHUNK] = np.mean(np.sum((rest - ref_joints) ** 2, axis=-1), axis=-1)
        return np.sqrt(np.maximum(shape2, 0.0) + joints2)


def estimate_body(model: Model, identity: np.ndarray, pose: np.ndarray, valid: np.ndarray,
                  method: str = "trimmed-mean", trim: float = 0.2, outlier_factor: float = 4.0,
                  outlier_floor_cm: float = 1.0) -> Body:
    """The shared body of frames ``identity`` ``(N, 45)``, ``pose`` ``(N, P)`` (rows where ``valid``).

    A frame is a different body when its distance to the first estimate is above both
    ``outlier_factor`` × the median distance and ``outlier_floor_cm``; the estimate is then made
    again without those frames.
    """
    if method not in METHODS:
        raise ValueError(f"unknown identity estimate '{method}' (use {', '.join(METHODS)})")
    mask = skeleton_mask(model)
    valid = np.asarray(valid, bool)
    rows = np.flatnonzero(valid)
    if not len(rows):
        raise ValueError("no valid frame to estimate the body from")
    dist = BodyDistance(model, mask)

    def fit(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ident = _average(identity[sel], method, trim)
        skel = np.where(mask, _average(pose[sel], method, trim), 0.0)
        return ident, skel

    ident, skel = fit(rows)
    d = dist(identity[rows], pose[rows], ident, dist.rest_joints(skel[None])[0])
    typical = float(np.median(d))
    far = d > max(outlier_factor * typical, outlier_floor_cm)
    keep = rows[~far]
    if far.any() and len(keep):
        ident, skel = fit(keep)
        d = dist(identity[rows], pose[rows], ident, dist.rest_joints(skel[None])[0])
    distance = np.full(len(valid), np.nan)
    distance[rows] = d
    outliers = np.zeros(len(valid), bool)
    outliers[rows[far]] = True
    return Body(ident, skel, mask, distance, outliers, int(len(keep)))
