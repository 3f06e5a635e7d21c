"""SMPL-family motion files → :class:`SmplParams`.

Supported layouts:

* **AMASS** ``.npz``: ``poses`` (F, 72 | 156 | 165) axis-angle in the model's
  joint order (SMPL, SMPL+H, SMPL-X), ``betas`` (B,), ``trans`` (F, 3),
  ``gender``, ``mocap_framerate`` (or ``mocap_frame_rate``); hands are full
  axis-angle without the PCA mean (``flat_hand_mean``).
* **Per-part** (SMPL-X / smplify-x style) ``.npz``, ``.pkl`` or ``.json``:
  ``global_orient``, ``body_pose``, ``betas``, ``transl``, and optionally
  ``left_hand_pose``/``right_hand_pose`` (45 axis-angle values, or fewer PCA
  coefficients), ``jaw_pose``, ``leye_pose``, ``reye_pose``, ``expression``;
  each (F, n) or (n,) for one frame; a JSON file may also be a list of such
  objects, one per frame.

Every error names the file, the field and the expected shape.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli import safeload
from mhr_cli.constants import MAX_FPS, MIN_FPS, fps_ok
from mhr_cli.errors import InvalidAsset, InvalidParameters
from mhr_cli.files import read_npz
from mhr_cli.smpl.body import NUM_HAND_JOINTS, SmplModel, SmplParams, compose_full_pose
from mhr_cli.smpl.model_file import read_pickle_arrays

AMASS_JOINTS = {72: "smpl", 156: "smplh", 165: "smplx"}
# every field motion_from_arrays reads
USED_KEYS = ("poses", "trans", "gender", "mocap_framerate", "mocap_frame_rate", "fps", "framerate", "expr",
             "flat_hand_mean", "global_orient", "body_pose", "betas", "transl", "left_hand_pose", "right_hand_pose",
             "jaw_pose", "leye_pose", "reye_pose", "expression")
PART_KEYS = ("global_orient", "body_pose", "betas", "transl", "left_hand_pose", "right_hand_pose",
             "jaw_pose", "leye_pose", "reye_pose", "expression")


class MotionWarning(UserWarning):
    """A motion file that is usable but not quite what the model expects."""


def read_motion_file(path: str | Path) -> dict[str, Any]:
    """Raw arrays of a motion file (unvalidated)."""
    p, suffix = safeload.existing_file(path, InvalidParameters, "motion file")
    if suffix == ".npz":
        # only the fields a motion reader uses are inflated
        return read_npz(p, InvalidParameters, optional=USED_KEYS)
    if suffix == ".pkl":
        try:
            return read_pickle_arrays(p)
        except InvalidAsset as e:
            raise InvalidParameters(str(e)) from None
    if suffix == ".json":
        data = safeload.load_json(p, InvalidParameters, "motion file")
        if isinstance(data, list):
            if not data or not all(isinstance(d, dict) for d in data):
                raise InvalidParameters(f"{p}: a JSON list must hold one object per frame")
            keys = sorted(set().union(*data))
            if len(keys) > 64:
                raise InvalidParameters(f"{p}: {len(keys)} different fields in the frames (a motion has at most 64)")
            missing = next(((f, k) for k in keys for f, d in enumerate(data) if k not in d), None)
            if missing:
                f, k = missing
                raise InvalidParameters(f"{p}: frame {f} has no '{safeload.clip(k, 60)}' (every frame needs the same fields)")
            out: dict[str, Any] = {}
            for k in keys:
                if isinstance(data[0][k], str):
                    out[k] = data[0][k]
                    continue
                try:
                    out[k] = [np.asarray(d[k], np.float64).reshape(-1) for d in data]
                    out[k] = np.stack(out[k])
                except (TypeError, ValueError, OverflowError):
                    raise InvalidParameters(f"{p}: {safeload.clip(k, 60)} must be numbers of the same length in every frame") from None
            return out
        if not isinstance(data, dict):
            raise InvalidParameters(f"{p}: expected a JSON object (or a list of per-frame objects)")
        return data
    raise InvalidParameters(f"{p}: unsupported motion file type '{p.suffix}' (use .npz, .pkl or .json)")


def _num(raw: dict[str, Any], key: str, src: str) -> np.ndarray:
    try:
        a = np.asarray(raw[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InvalidParameters(f"{src}: {key} is not numeric") from None
    if a.size == 0:
        raise InvalidParameters(f"{src}: {key} is empty (shape {a.shape})")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InvalidParameters(f"{src}: {key}{list(idx)} is not finite")
    return a


def _frames(a: np.ndarray, key: str, n: int | tuple[int, ...], src: str, F: int | None) -> np.ndarray:
    """``a`` as (F, n): accepts (n,), (F, n), (F, 1, n), (F, n/3, 3); ``n`` may be a tuple of allowed widths."""
    widths = (n,) if isinstance(n, int) else n
    if a.ndim == 0:
        raise InvalidParameters(f"{src}: {key} is a single number, expected (F, {widths[0]})")
    if a.ndim == 1:
        a = a[None]
    elif a.ndim == 3:
        a = a.reshape(a.shape[0], -1)
    if a.ndim != 2 or a.shape[1] not in widths:
        want = " or ".join(f"(F, {w})" for w in widths)
        raise InvalidParameters(f"{src}: {key} has shape {np.shape(a)}, expected {want}")
    if F is not None and a.shape[0] not in (1, F):
        raise InvalidParameters(f"{src}: {key} has {a.shape[0]} frames, other fields have {F}")
    return a


def _gender(raw: dict[str, Any]) -> str | None:
    g = raw.get("gender")
    if g is None:
        return None
    try:
        g = np.asarray(g).reshape(-1)
        if g.size != 1:
            return None
        g = g[0].decode() if isinstance(g[0], bytes) else str(g[0])
    except (IndexError, TypeError, ValueError, UnicodeDecodeError):
        return None
    return safeload.clip(g.lower().strip(), 40) or None


def _fps(raw: dict[str, Any], src: str) -> float | None:
    for key in ("mocap_framerate", "mocap_frame_rate", "fps", "framerate"):
        if key in raw:
            try:
                a = np.asarray(raw[key], dtype=np.float64).reshape(-1)
            except (TypeError, ValueError, OverflowError):
                a = np.zeros(0)
            if a.size != 1:
                raise InvalidParameters(f"{src}: {key} must be one positive number (got {a.size} values)")
            v = float(a[0])
            if not fps_ok(v):
                raise InvalidParameters(f"{src}: {key} must be a number in [{MIN_FPS:g}, {MAX_FPS:g}], got {v:.6g}")
            return v
    return None


def _flag(raw: dict[str, Any], key: str, src: str) -> bool:
    """A boolean field: one value (``True``/``False``/0/1)."""
    a = np.asarray(raw[key]).reshape(-1)
    if a.size != 1 or a.dtype.kind not in "biuf":
        raise InvalidParameters(f"{src}: {key} must be one boolean value")
    return bool(a[0])


def _betas(raw: dict[str, Any], model: SmplModel, src: str, F: int) -> np.ndarray:
    if "betas" not in raw:
        return np.zeros((1, model.num_betas))
    b = _num(raw, "betas", src)
    if b.ndim == 0:
        raise InvalidParameters(f"{src}: betas is a single number, expected (B,) or (F, B)")
    b = b[None] if b.ndim == 1 else b.reshape(b.shape[0], -1)
    if b.shape[0] not in (1, F):
        raise InvalidParameters(f"{src}: betas has {b.shape[0]} rows, expected 1 or {F} (frames)")
    if b.shape[1] > model.num_betas:
        extra = b[:, model.num_betas:]
        if np.any(np.abs(extra) > 1e-8):
            warnings.warn(f"{src}: {b.shape[1]} betas but the model has {model.num_betas}; the rest are ignored",
                          MotionWarning, stacklevel=3)
        b = b[:, :model.num_betas]
    return b


def _from_full(model: SmplModel, full: np.ndarray, kind: str, src: str) -> np.ndarray:
    """An AMASS full pose of layout ``kind`` → this model's full pose (shared parts copied)."""
    F = full.shape[0]
    full = full.reshape(F, -1, 3)
    if kind == model.kind:
        return full
    warnings.warn(f"{src}: {kind.upper()} poses on a {model.kind.upper()} model; the body (and hands where "
                  "both have them) are transferred, the rest is zero", MotionWarning, stacklevel=3)
    parts: dict[str, np.ndarray] = {"global_orient": full[:, 0], "body_pose": full[:, 1:22]}
    if kind in ("smplh", "smplx"):
        h0 = 22 if kind == "smplh" else 25
        parts["left_hand_pose"] = full[:, h0:h0 + 15].reshape(F, -1)
        parts["right_hand_pose"] = full[:, h0 + 15:h0 + 30].reshape(F, -1)
    if kind == "smplx" and model.kind == "smplx":
        parts.update(jaw_pose=full[:, 22], leye_pose=full[:, 23], reye_pose=full[:, 24])
    if model.kind == "smpl":
        parts["body_pose"] = np.concatenate([parts["body_pose"], np.zeros((F, 2, 3))], axis=1)
        parts.pop("left_hand_pose", None)
        parts.pop("right_hand_pose", None)
    return compose_full_pose(model, **parts)


def _amass_motion(raw: dict[str, Any], model: SmplModel, src: str, flat_hand_mean: bool | None,
                  gender: str | None, fps: float | None) -> SmplParams:
    """An AMASS-layout motion (``poses`` with every joint, ``trans``, ``betas``)."""
    poses = _num(raw, "poses", src)
    poses = poses.reshape(poses.shape[0], -1) if poses.ndim >= 2 else poses.reshape(1, -1)
    if poses.shape[1] not in AMASS_JOINTS:
        raise InvalidParameters(f"{src}: poses has shape {poses.shape}, expected (F, 72 | 156 | 165) "
                                "(SMPL, SMPL+H or SMPL-X axis-angle)")
    F = poses.shape[0]
    if F == 0:
        raise InvalidParameters(f"{src}: poses has no frames")
    full = _from_full(model, poses, AMASS_JOINTS[poses.shape[1]], src)
    if flat_hand_mean is False and model.hands_mean is not None:
        full = full.copy()
        h0 = 22 if model.kind == "smplh" else 25
        full[:, h0:h0 + 15] += model.hands_mean[0].reshape(15, 3)
        full[:, h0 + 15:h0 + 30] += model.hands_mean[1].reshape(15, 3)
    tkey = "trans" if "trans" in raw else ("transl" if "transl" in raw else None)
    transl = np.zeros((F, 3)) if tkey is None else _frames(_num(raw, tkey, src), tkey, 3, src, F)
    betas = _betas(raw, model, src, F)
    expr = None
    for k in ("expression", "expr"):
        if k in raw and model.num_expression:
            expr = _frames(_num(raw, k, src), k, tuple(range(1, model.num_expression + 1)), src, F)
    return SmplParams(betas, full, np.broadcast_to(transl, (F, 3)).copy(), expr, gender, fps, src)


def _per_part_motion(raw: dict[str, Any], model: SmplModel, src: str, flat_hand_mean: bool | None,
                     gender: str | None, fps: float | None) -> SmplParams:
    """A per-part motion (``global_orient``, ``body_pose``, hands, face, as smplx's forward takes them)."""
    for k in ("global_orient", "body_pose"):
        if k not in raw:
            raise InvalidParameters(f"{src}: missing '{k}'")
    nb = 23 if model.kind == "smpl" else 21
    body = _num(raw, "body_pose", src)
    if model.kind != "smpl" and body.reshape(body.shape[0] if body.ndim > 1 else 1, -1).shape[1] == 69:
        body = body.reshape(-1, 69)[:, :63]  # a SMPL body pose on a model with hands: drop the hand joints
    body = _frames(body, "body_pose", 3 * nb, src, None)
    F = body.shape[0]
    go = _frames(_num(raw, "global_orient", src), "global_orient", 3, src, F)
    F = max(F, go.shape[0])
    parts: dict[str, Any] = {"global_orient": np.broadcast_to(go, (F, 3)), "body_pose": np.broadcast_to(body, (F, 3 * nb))}
    use_pca = False
    if model.has_hands:
        widths = set()
        for k in ("left_hand_pose", "right_hand_pose"):
            if k in raw:
                ncomp = model.hands_components[0].shape[0] if model.hands_components is not None else 0
                allowed = tuple(sorted({3 * NUM_HAND_JOINTS} | set(range(1, min(ncomp, 3 * NUM_HAND_JOINTS - 1) + 1))))
                a = _frames(_num(raw, k, src), k, allowed, src, F)
                parts[k] = np.broadcast_to(a, (F, a.shape[1]))
                widths.add(a.shape[1])
        if len(widths) > 1:
            raise InvalidParameters(f"{src}: left_hand_pose and right_hand_pose have different widths {sorted(widths)}")
        use_pca = bool(widths) and widths.pop() < 3 * NUM_HAND_JOINTS
    if model.kind == "smplx":
        for k in ("jaw_pose", "leye_pose", "reye_pose"):
            if k in raw:
                parts[k] = np.broadcast_to(_frames(_num(raw, k, src), k, 3, src, F), (F, 3))
    if flat_hand_mean is None:
        flat = _flag(raw, "flat_hand_mean", src) if "flat_hand_mean" in raw else not use_pca
    else:
        flat = flat_hand_mean
    full = compose_full_pose(model, use_pca=use_pca, flat_hand_mean=flat, **parts)
    transl = np.zeros((F, 3))
    if "transl" in raw:
        transl = np.broadcast_to(_frames(_num(raw, "transl", src), "transl", 3, src, F), (F, 3)).copy()
    expr = None
    if "expression" in raw and model.num_expression:
        expr = _frames(_num(raw, "expression", src), "expression", tuple(range(1, model.num_expression + 1)), src, F)
    return SmplParams(_betas(raw, model, src, F), full, transl, expr, gender, fps, src)


def motion_from_arrays(raw: dict[str, Any], model: SmplModel, src: str = "<motion>",
                       flat_hand_mean: bool | None = None) -> SmplParams:
    """Validate a motion file's arrays against a model into :class:`SmplParams`."""
    gender = _gender(raw)
    if gender and model.gender and gender != model.gender and gender in ("male", "female", "neutral"):
        warnings.warn(f"{src}: motion is for a {gender} model but {model.source} is {model.gender}",
                      MotionWarning, stacklevel=2)
    fps = _fps(raw, src)
    if "poses" in raw:
        return _amass_motion(raw, model, src, flat_hand_mean, gender, fps)
    if "global_orient" not in raw and "body_pose" not in raw:
        raise InvalidParameters(f"{src}: not a motion file: expected AMASS 'poses' (+ betas, trans) or "
                                f"per-part fields ({', '.join(PART_KEYS)}); has {safeload.clip(sorted(map(str, raw)))}")
    return _per_part_motion(raw, model, src, flat_hand_mean, gender, fps)


def load_motion(path: str | Path, model: SmplModel, flat_hand_mean: bool | None = None) -> SmplParams:
    """Read an SMPL-family motion file for ``model`` (see the module docstring for the layouts)."""
    return motion_from_arrays(read_motion_file(path), model, str(path), flat_hand_mean)
