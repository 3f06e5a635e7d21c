"""Evaluate once, for every writer: parameters → a :class:`~mhr_cli.rigpose.RigPose` or posed frames.

``pose_rig`` takes every decision a rigged file needs (which blendshapes stay live, what is
baked into the base shape, how the pose correctives are carried) in one place, so the glTF,
USD, FBX and BVH writers only encode. ``posed_frames`` is the posed-mesh path (OBJ, PLY, STL).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mhr_cli.cache import source_records
from mhr_cli.correctives import pose_features
from mhr_cli.errors import InvalidParameters, MhrWarning
from mhr_cli.kinematics import local_transforms
from mhr_cli.model import Model, Skeleton
from mhr_cli.params import Params
from mhr_cli.rigpose import (CORRECTIVES_BAKED, CORRECTIVES_DROPPED, CORRECTIVES_MORPHS, CORRECTIVES_NONE,
                             JointTracks, Morph, PosedFrames, RigMesh, RigPose)
from mhr_cli.rotations import continuous_quaternions, matrix_to_quaternion

DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class RigOptions:
    """How a rigged export is made (the options shared by every rigged format)."""

    fps: float = DEFAULT_FPS
    bake_identity: bool = False     # identity + skeleton scale baked in; expressions stay live
    bake_correctives: bool = False  # animations: the pose correctives as morphs driven per frame
    correctives: bool = True        # apply the pose correctives at all
    skeleton: str = "mhr"           # the joints written: mhr | mixamo | unity | smpl (mhr_cli.retarget)
    rest: str = "model"             # the rest the joints' default transforms hold: model | tpose
    units: str | None = None        # writers with a choice of length unit (BVH: cm | m); None: theirs
    rotation_order: str | None = None  # writers with Euler channels (BVH: ZXY …); None: theirs


def scale_only(model: Model, pose: np.ndarray) -> np.ndarray:
    """The pose with every non-scale parameter zeroed: the personalised skeleton at rest."""
    pose = np.array(pose, dtype=np.float64, copy=True)
    pose[..., ~model.definition.scale_mask()] = 0.0
    return pose


def joint_tracks(skeleton: Skeleton, joint_params: np.ndarray) -> JointTracks:
    """Local TRS of every joint and frame, with continuous quaternions and the joints' own Euler angles."""
    trs = local_transforms(skeleton.offsets, skeleton.pre_rotations, joint_params, skeleton.rest_scales)
    q = continuous_quaternions(matrix_to_quaternion(trs.rotation))
    return JointTracks(trs.translation, trs.rotation, q, trs.scale, np.array(joint_params[..., 3:6], np.float64))


def _check_bake_identity(model: Model, ident: np.ndarray, pose: np.ndarray, src: str) -> None:
    F = pose.shape[0]
    if not np.all(ident == ident[:1]):
        raise InvalidParameters(f"{src}: identity varies over the {F} frames; --bake-identity needs one identity")
    mask = model.definition.scale_mask()
    if not np.all(pose[:, mask] == pose[:1, mask]):
        raise InvalidParameters(f"{src}: the skeleton-scale parameters vary over the {F} frames; "
                                "--bake-identity needs one skeleton scale")


def corrective_plan(models: list[Model], joint_params: np.ndarray, options: RigOptions,
                    src: str) -> tuple[str, np.ndarray | None]:
    """How the pose correctives go into a rigged file, and their activations ``(F, H)`` when they do.

    A single pose bakes them into the base shape; an animation drops them (with a warning)
    unless ``bake_correctives``: then each active hidden unit becomes a morph (exact, since the
    second corrective layer is linear). The first layer reads only the pose, so one
    evaluation serves every LOD.
    """
    corr = next((m.correctives for m in models if m.correctives is not None), None)
    if corr is None or not options.correctives:
        return CORRECTIVES_NONE, None
    F = joint_params.shape[0]
    if F == 1:
        mode = CORRECTIVES_BAKED
    elif options.bake_correctives:
        mode = CORRECTIVES_MORPHS
    else:
        warnings.warn(f"{src}: pose correctives are not exported for a {F}-frame animation "
                      "(use --bake-correctives to add them as morph targets)", MhrWarning, stacklevel=3)
        return CORRECTIVES_DROPPED, None
    return mode, corr.hidden(pose_features(joint_params))


def _shape_morphs(names: list[str], shapes: np.ndarray, kind: str) -> list[Morph]:
    out = []
    for name, shape in zip(names, shapes):
        shape = np.asarray(shape, dtype=np.float32)
        idx = np.flatnonzero(np.any(shape != 0, axis=1))
        out.append(Morph(name, kind, idx, shape[idx]))
    return out


def _corrective_morphs(second, units: np.ndarray) -> list[Morph]:  # noqa: ANN001 (CSR, hidden × 3V)
    """One morph per hidden unit: its row of the second corrective layer, without densifying it."""
    second = second.tocsr()
    out = []
    for u in units:
        lo, hi = second.indptr[u], second.indptr[u + 1]
        cols, vals = second.indices[lo:hi], second.data[lo:hi]
        keep = vals != 0
        cols, vals = cols[keep], vals[keep]
        verts, inverse = np.unique(cols // 3, return_inverse=True)
        deltas = np.zeros((len(verts), 3), np.float32)
        deltas[inverse, cols % 3] = vals
        out.append(Morph(f"corrective_{int(u):04d}", "corrective", verts.astype(np.int64), deltas))
    return out


def rig_mesh(model: Model, ident: np.ndarray, expr: np.ndarray, corrective_mode: str,
             hidden: np.ndarray | None, bake_identity: bool) -> RigMesh:
    """One LOD's base shape (+ baked identity, + baked single-pose correctives) and its live morphs."""
    m = model.mesh
    names = model.block_names
    points = m.vertices.astype(np.float64).copy()
    morphs: list[Morph] = []
    weights: list[np.ndarray] = []
    if bake_identity:
        points += np.tensordot(ident[0], m.identity_shapes.astype(np.float64), axes=(0, 0))
    else:
        morphs += _shape_morphs(names["identity"], m.identity_shapes, "identity")
        weights.append(ident)
    morphs += _shape_morphs(names["expression"], m.expression_shapes, "expression")
    weights.append(expr)
    if hidden is not None and model.correctives is not None:
        second = model.correctives.second
        if corrective_mode == CORRECTIVES_BAKED:
            points += np.asarray(second.T @ hidden[0].astype(np.float64)).reshape(-1, 3)
        elif corrective_mode == CORRECTIVES_MORPHS:
            active = np.flatnonzero(hidden.max(axis=0) > 0)  # units that never fire add nothing
            morphs += _corrective_morphs(second, active)
            weights.append(hidden[:, active])
    W = np.concatenate(weights, axis=1)
    return RigMesh(model.lod, points, m.faces, m.uvs, m.uv_faces, m.skin_indices, m.skin_weights,
                   tuple(morphs), W)


def pose_rig(models: Model | dict[int, Model], params: Params, options: RigOptions = RigOptions(),
             provenance: dict[str, Any] | None = None) -> RigPose:
    """Everything a rigged, animated file holds, for every frame and LOD (see :class:`RigPose`).

    ``models`` share one skeleton and definition (LODs of one assets folder); the first one
    (lowest LOD number) provides the skeleton and validates the parameters.
    """
    if isinstance(models, Model):
        models = {models.lod: models}
    if not models:
        raise InvalidParameters("pose_rig: no model to evaluate")
    lods = sorted(models)
    first = models[lods[0]]
    src = params.source or "parameters"
    if not math.isfinite(options.fps) or options.fps <= 0:
        raise InvalidParameters(f"{src}: fps must be a positive number, got {options.fps}")
    ident, pose, expr = (np.array(a, dtype=np.float64) for a in
                         first.broadcast(params.identity, params.pose, params.expression, params.source))
    if options.bake_identity:
        _check_bake_identity(first, ident, pose, src)
    jp = first.joint_parameters(pose)
    mode, hidden = corrective_plan([models[n] for n in lods], jp, options, src)
    rest_pose = scale_only(first, pose[:1]) if options.bake_identity else np.zeros((1, first.num_parameters))
    s = first.skeleton
    return RigPose(
        name=Path(params.source).stem if params.source else "mhr", source=src, fps=float(options.fps),
        joint_names=list(s.names), parents=s.parents, bind_world=first.bind_world,
        inverse_bind=first.inverse_bind, rest=joint_tracks(s, first.joint_parameters(rest_pose)),
        pose=joint_tracks(s, jp),
        meshes={n: rig_mesh(models[n], ident, expr, mode, hidden, options.bake_identity) for n in lods},
        correctives=mode, bake_identity=bool(options.bake_identity), identity=ident, parameters=pose,
        expression=expr, parameter_names=list(first.parameter_names), identity_names=list(first.mesh.identity_names),
        expression_names=list(first.mesh.expression_names), scale_mask=first.definition.scale_mask(),
        sources=source_records(first.sources), provenance=dict(provenance or {}))


def posed_frames(model: Model, params: Params, correctives: bool = True, block: int = 64) -> PosedFrames:
    """The posed mesh of every frame, evaluated ``block`` frames at a time when iterated."""
    p = params
    pick = lambda a, f0, f1: a if a.shape[0] == 1 else a[f0:f1]  # noqa: E731  (1|F rows)

    def blocks() -> Iterator[np.ndarray]:
        for f0 in range(0, p.num_frames, block):
            f1 = min(p.num_frames, f0 + block)
            yield model.evaluate(pick(p.identity, f0, f1), pick(p.pose, f0, f1), pick(p.expression, f0, f1),
                                 correctives=correctives).vertices

    m = model.mesh
    return PosedFrames(model.lod, m.num_vertices, m.faces, m.uvs, m.uv_faces, p.num_frames,
                       bool(correctives and model.correctives is not None), blocks)
