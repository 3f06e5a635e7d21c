"""Evaluate once, for every writer: parameters → a :class:`~mhr_cli.rigpose.RigPose` or posed frames.

``pose_rig`` takes every decision a rigged file needs (which blendshapes stay live, what is
baked into the base shape, how the pose correctives are carried) in one place, so the glTF,
USD, FBX and BVH writers only encode. ``posed_frames`` is the posed-mesh path (OBJ, PLY, STL).
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mhr_cli.blocks import check_finite_result
from mhr_cli.cache import source_records
from mhr_cli.constants import LENGTH_UNITS
from mhr_cli.correctives import pose_features
from mhr_cli.constants import MAX_FPS, MIN_FPS, fps_ok
from mhr_cli.errors import InvalidParameters, MhrWarning
from mhr_cli.kinematics import compose_world, local_transforms
from mhr_cli.model import Model, Skeleton
from mhr_cli.params import Params
from mhr_cli.rigpose import (CORRECTIVES_BAKED, CORRECTIVES_DROPPED, CORRECTIVES_MORPHS, CORRECTIVES_NONE,
                             JointTracks, Morph, PosedFrames, RigMesh, RigPose)
from mhr_cli.rotations import continuous_quaternions, matrix_to_quaternion

DEFAULT_FPS = 30.0
MORPH_RANGE_UNIT, MORPH_RANGE_SIGNED = "unit", "signed"


@dataclass(frozen=True)
class RigOptions:
    """How a rigged export is made (the options shared by every rigged format)."""

    fps: float | None = DEFAULT_FPS  # None only in a plan: the parameter file's fps, resolved before evaluating
    bake_identity: bool = False     # identity + skeleton scale baked in; expressions stay live
    bake_correctives: bool = False  # animations: the pose correctives as morphs driven per frame
    correctives: bool = True        # apply the pose correctives at all
    morph_range: str = MORPH_RANGE_UNIT  # "unit": every morph weight in [0, 1]; "signed": MHR's coefficients
    max_influences: int | None = None    # prune the skin to this many influences per vertex (None: as the model)
    skeleton: str = "mhr"           # the joints written: mhr | mixamo | unity | smpl (mhr_cli.retarget)
    rest: str = "model"             # the rest the joints' default transforms hold: model | tpose
    units: str | None = None        # the file's length unit where the format lets one choose (FBX, USD, BVH: cm | m);
                                    # None: the format's default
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
    world = compose_world(np.asarray(skeleton.parents), trs)
    return JointTracks(trs.translation, trs.rotation, q, trs.scale, np.array(joint_params[..., 3:6], np.float64),
                       world.rotation, world.translation, world.scale)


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


def _shape_morphs(names: list[str], shapes: np.ndarray, kind: str, sources: list[str] | None = None) -> list[Morph]:
    out = []
    for k, (name, shape) in enumerate(zip(names, shapes)):
        shape = np.asarray(shape, dtype=np.float32)
        idx = np.flatnonzero(np.any(shape != 0, axis=1))
        out.append(Morph(name, kind, idx, shape[idx], sources[k] if sources and k < len(sources) else name))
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
        points += model.block_offsets("identity", ident[0])
    else:
        morphs += _shape_morphs(names["identity"], m.identity_shapes, "identity")
        weights.append(ident)
    morphs += _shape_morphs(names["expression"], m.expression_shapes, "expression", m.expression_sources)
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


def unit_range(mesh: RigMesh) -> RigMesh:
    """Every morph's weights in [0, 1]: a morph whose weights leave that range becomes a positive
    and a negative morph (``name_pos``/``name_neg``), each scaled by the largest weight it takes.

    Exact by construction (``w·δ = (w/h)·(h·δ)``); engines that clamp or drop weights outside
    [0, 1] then show the same surface. The scale is kept on the morph (``Morph.scale``).
    """
    morphs: list[Morph] = []
    columns: list[np.ndarray] = []
    for k, m in enumerate(mesh.morphs):
        w = mesh.weights[:, k]
        hi, lo = float(max(w.max(), 0.0)), float(max((-w).max(), 0.0))
        if lo == 0.0 and hi <= 1.0:
            morphs.append(m)
            columns.append(w)
            continue
        for part, peak, sign in (("pos", hi, 1.0), ("neg", lo, -1.0)):
            if peak > 0.0:
                morphs.append(replace(m, name=f"{m.name}_{part}", deltas=(m.deltas * (sign * peak)).astype(np.float32),
                                      scale=m.scale * sign * peak))
                columns.append(np.maximum(sign * w, 0.0) / peak)
    W = np.stack(columns, axis=1) if columns else np.zeros((mesh.weights.shape[0], 0))
    return replace(mesh, morphs=tuple(morphs), weights=W)


def prune_influences(indices: np.ndarray, weights: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's ``k`` heaviest influences, renormalised to sum 1 (``(V, k)`` int32 and float32)."""
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    idx = np.take_along_axis(indices, order, axis=1).astype(np.int32)
    w = np.take_along_axis(weights, order, axis=1).astype(np.float64)
    w /= w.sum(axis=1, keepdims=True)
    return idx, w.astype(np.float32)


def influence_error(model: Model, idx: np.ndarray, w: np.ndarray, ident: np.ndarray, pose: np.ndarray,
                    expr: np.ndarray, correctives: bool) -> tuple[float, int, int]:
    """Largest distance (cm) between the model's skinning and the pruned one over the frames:
    (distance, frame, vertex)."""
    pruned = Model(model.definition, model.skeleton, replace(model.mesh, skin_indices=idx, skin_weights=w),
                   model.bind_world, model.correctives, model.sources)
    params = Params(ident, pose, expr)
    worst = (0.0, 0, 0)
    f0 = 0
    for a, b in zip(posed_frames(model, params, correctives).blocks(),
                    posed_frames(pruned, params, correctives).blocks()):
        d = np.linalg.norm(a.astype(np.float64) - b, axis=-1)
        f, v = np.unravel_index(int(np.argmax(d)), d.shape)
        if d[f, v] > worst[0]:
            worst = (float(d[f, v]), f0 + int(f), int(v))
        f0 += len(a)
    return worst


def _limit_influences(model: Model, mesh: RigMesh, k: int, ident: np.ndarray, pose: np.ndarray,
                      expr: np.ndarray, correctives: bool) -> tuple[RigMesh, str | None]:
    """The mesh with at most ``k`` influences per vertex, and a note of what it costs."""
    K = int((mesh.skin_weights > 0).sum(axis=1).max())
    if k >= K:
        return mesh, None
    idx, w = prune_influences(mesh.skin_indices, mesh.skin_weights, k)
    err, f, v = influence_error(model, idx, w, ident, pose, expr, correctives)
    note = (f"LOD{mesh.lod}: skin pruned to {k} of {K} influences per vertex; largest vertex error against "
            f"{K}-influence skinning {err * 10:.3f} mm (frame {f}, vertex {v})")
    return replace(mesh, skin_indices=idx, skin_weights=w), note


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
    if not fps_ok(options.fps):
        raise InvalidParameters(f"{src}: fps must be a number in [{MIN_FPS:g}, {MAX_FPS:g}], got {options.fps:.6g}")
    ident, pose, expr = (np.array(a, dtype=np.float64) for a in
                         first.broadcast(params.identity, params.pose, params.expression, params.source))
    if options.bake_identity:
        _check_bake_identity(first, ident, pose, src)
    jp = first.joint_parameters(pose)
    state = first.skeleton_state(jp)
    F = pose.shape[0]
    check_finite_result("joints", np.concatenate([state.translation.reshape(F, -1), state.scale.reshape(F, -1)], 1),
                        pose, src, first.parameter_names, first.definition.scale_mask())
    mode, hidden = corrective_plan([models[n] for n in lods], jp, options, src)
    rest_pose = scale_only(first, pose[:1]) if options.bake_identity else np.zeros((1, first.num_parameters))
    s = first.skeleton
    meshes = {n: rig_mesh(models[n], ident, expr, mode, hidden, options.bake_identity) for n in lods}
    notes: list[str] = []
    if options.max_influences is not None:
        for n in lods:
            meshes[n], note = _limit_influences(models[n], meshes[n], options.max_influences, ident, pose, expr,
                                                mode in (CORRECTIVES_BAKED, CORRECTIVES_MORPHS))
            notes += [note] if note else []
    if options.morph_range == MORPH_RANGE_UNIT:
        meshes = {n: unit_range(m) for n, m in meshes.items()}
    elif options.morph_range != MORPH_RANGE_SIGNED:
        raise InvalidParameters(f"morph range must be '{MORPH_RANGE_UNIT}' or '{MORPH_RANGE_SIGNED}', "
                                f"got {options.morph_range!r}")
    if options.units is not None and options.units not in LENGTH_UNITS:
        raise InvalidParameters(f"units must be one of {', '.join(LENGTH_UNITS)}, got {options.units!r}")
    return RigPose(
        name=Path(params.source).stem if params.source else "mhr", source=src, fps=float(options.fps),
        joint_names=list(s.names), parents=s.parents, pre_rotations=s.pre_rotations, bind_world=first.bind_world,
        inverse_bind=first.inverse_bind, rest=joint_tracks(s, first.joint_parameters(rest_pose)),
        pose=joint_tracks(s, jp),
        meshes=meshes, correctives=mode, bake_identity=bool(options.bake_identity), identity=ident, parameters=pose,
        expression=expr, parameter_names=list(first.parameter_names), identity_names=list(first.mesh.identity_names),
        expression_names=list(first.mesh.expression_names), scale_mask=first.definition.scale_mask(),
        sources=source_records(first.sources), provenance=dict(provenance or {}), units=options.units or "cm",
        notes=notes)


def _shift_frame(message: str, offset: int) -> str:
    return re.sub(r"frame (\d+):", lambda m: f"frame {int(m.group(1)) + offset}:", message, count=1)


def posed_frames(model: Model, params: Params, correctives: bool = True, block: int = 64) -> PosedFrames:
    """The posed mesh of every frame, evaluated ``block`` frames at a time when iterated."""
    p = params
    pick = lambda a, f0, f1: a if a.shape[0] == 1 else a[f0:f1]  # noqa: E731  (1|F rows)

    def blocks() -> Iterator[np.ndarray]:
        for f0 in range(0, p.num_frames, block):
            f1 = min(p.num_frames, f0 + block)
            try:
                yield model.evaluate(pick(p.identity, f0, f1), pick(p.pose, f0, f1), pick(p.expression, f0, f1),
                                     correctives=correctives, source=p.source).vertices
            except InvalidParameters as e:   # frame numbers of the whole sequence, not of the block
                raise InvalidParameters(_shift_frame(str(e), f0)) from None

    m = model.mesh
    return PosedFrames(model.lod, m.num_vertices, m.faces, m.uvs, m.uv_faces, p.num_frames,
                       bool(correctives and model.correctives is not None), blocks)
