"""Parameter files in and out, and validation of parameter arrays.

Inputs accepted by ``--params``:

* a SAM 3D Body output ``.npz`` as-is: ``mhr_model_params`` (204,)|(F,204),
  ``shape_params`` (45,), ``expr_params`` (72,);
* the project's own ``.npz``/``.json``: ``identity`` (45,)|(F,45),
  ``pose`` (204,)|(F,204), ``expression`` (72,)|(F,72), optional ``fps``;
  in JSON a block may also be given by name (``{"pose": {"l_elbow_bend": 1.2}}``)
  or as a list of such dicts, one per frame.

Missing blocks are zero. Every error names the file, the field and the index.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli import safeload
from mhr_cli.blocks import BLOCKS, as_block, common_frames
from mhr_cli.constants import MAX_FPS, MIN_FPS, fps_ok
from mhr_cli.errors import InvalidParameters, MhrWarning
from mhr_cli.files import write_result
from mhr_cli.model import Model

SAM3D_KEYS = {"mhr_model_params": "pose", "shape_params": "identity", "expr_params": "expression"}
OWN_KEYS = BLOCKS
# Per-frame reports that fitting/conversion write beside the parameters; readers ignore them.
REPORT_KEYS = ("vertex_error_mm", "vertex_error_max_mm", "fit")


@dataclass
class Params:
    """Validated parameters: arrays with a frame axis (identity/expression may have one row)."""

    identity: np.ndarray    # (1|F, 45) float64
    pose: np.ndarray        # (F, P) float64
    expression: np.ndarray  # (1|F, E) float64
    fps: float | None = None
    source: str = ""

    @property
    def num_frames(self) -> int:
        return max(self.identity.shape[0], self.pose.shape[0], self.expression.shape[0])

    def frame(self, f: int) -> "Params":
        """One frame of a sequence as its own ``Params``."""
        pick = lambda a: a[min(f, a.shape[0] - 1)][None]  # noqa: E731
        return Params(pick(self.identity), pick(self.pose), pick(self.expression), self.fps, self.source)


def read_params_file(path: str | Path) -> dict[str, Any]:
    """Raw blocks of a parameter file (``identity``/``pose``/``expression``/``fps``), unvalidated."""
    p, suffix = safeload.existing_file(path, InvalidParameters, "parameter file")
    if suffix == ".json":
        data = safeload.load_json(p, InvalidParameters, "parameter file")
        if json_kind(data, p) == "manifest":
            raise InvalidParameters(f"{p}: is an export manifest (a list of jobs), not a parameter file "
                                    "(give it to mhr export --params)")
        if isinstance(data, list):
            return _frames_to_blocks(data, p)
        unknown = sorted(set(data) - set(OWN_KEYS) - {"fps", "format", "model", "frames", "parameter_names"}
                         - set(REPORT_KEYS))
        if unknown:
            raise InvalidParameters(f"{p}: unknown field(s) {safeload.clip(unknown)} (expected identity, pose, expression, fps)")
        out = {k: data[k] for k in OWN_KEYS if k in data}
        if "fps" in data:
            out["fps"] = data["fps"]
        return out
    if suffix == ".npz":
        # Only the members this reader uses are inflated (a bomb in another member is never touched).
        files = set(safeload.npz_members(p, InvalidParameters))
        if files & set(SAM3D_KEYS):
            keys = {k: v for k, v in SAM3D_KEYS.items() if k in files}
        elif files & set(OWN_KEYS):
            keys = {k: k for k in OWN_KEYS if k in files}
        else:
            raise InvalidParameters(f"{p}: no parameter arrays (expected identity/pose/expression "
                                    f"or SAM 3D Body's mhr_model_params/shape_params/expr_params; has {safeload.clip(sorted(files))})")
        fps_key = "fps" if "fps" in files else ("mocap_framerate" if "mocap_framerate" in files else None)
        arrays = safeload.read_npz_arrays(p, InvalidParameters, list(keys) + ([fps_key] if fps_key else []))
        out = {keys[k]: arrays[k] for k in keys}
        if fps_key:
            out["fps"] = arrays[fps_key]
        return out
    raise InvalidParameters(f"{p}: unsupported parameter file type '{p.suffix}' (use .json or .npz)")


# Fields of a per-frame object, and fields only an export manifest's job has.
FRAME_KEYS = frozenset(OWN_KEYS)
JOB_KEYS = frozenset({"params", "output", "lod", "format", "bake_identity", "bake-identity", "bake_correctives",
                      "bake-correctives", "correctives", "clamp", "morph_range", "morph-range", "max_influences",
                      "max-influences", "skeleton", "rest", "units", "rotation_order", "rotation-order"})


def json_kind(data: Any, path: str | Path = "") -> str:
    """Whether a JSON document is a parameter file (``"params"``) or an export manifest
    (``"manifest"``), from its content; the one rule every command uses.

    An object with ``jobs`` is a manifest, any other object parameters. A list is per-frame
    parameters when its items are objects with identity/pose/expression, a manifest when they are
    paths or objects with job fields (params, output, lod, format, …); anything else is ambiguous
    and an error naming the first item that decides nothing.
    """
    where = f"{path}: " if path else ""
    if isinstance(data, dict):
        return "manifest" if "jobs" in data else "params"
    if not isinstance(data, list):
        raise InvalidParameters(f"{where}expected a JSON object (identity/pose/expression, or jobs) or a list "
                                f"of per-frame objects, got {type(data).__name__}")
    if not data:
        raise InvalidParameters(f"{where}an empty list is neither per-frame parameters nor a list of jobs")
    kinds = set()
    for i, item in enumerate(data):
        if isinstance(item, str) or item is None:
            kinds.add("manifest")
            continue
        if not isinstance(item, dict):
            raise InvalidParameters(f"{where}[{i}]: expected an object (a frame's identity/pose/expression, "
                                    f"or a job), got {type(item).__name__}")
        keys = set(map(str, item))
        frame, job = bool(keys & FRAME_KEYS), bool(keys & JOB_KEYS)
        if frame and job:
            raise InvalidParameters(f"{where}[{i}]: ambiguous: has frame fields {sorted(keys & FRAME_KEYS)} and "
                                    f"job fields {sorted(keys & JOB_KEYS)} (a list holds frames or jobs)")
        if frame:
            kinds.add("params")
        elif job:
            kinds.add("manifest")
        elif keys:
            raise InvalidParameters(f"{where}[{i}]: unknown field(s) {sorted(keys)[:8]} (a frame has identity, "
                                    "pose, expression; a job has params, output, lod, format, …)")
    if len(kinds) > 1:
        raise InvalidParameters(f"{where}ambiguous: the list mixes per-frame parameters and jobs")
    return kinds.pop() if kinds else "params"


def _frames_to_blocks(frames: list, p: Path) -> dict[str, Any]:
    """A top-level list of per-frame objects → blocks with one row per frame (by-name frames
    missing a block are zero there)."""
    out: dict[str, Any] = {}
    for k in OWN_KEYS:
        values = [f.get(k) for f in frames]
        if all(v is None for v in values):
            continue
        if all(v is None or isinstance(v, dict) for v in values):
            out[k] = [v or {} for v in values]
            continue
        for i, v in enumerate(values):
            if v is None:
                raise InvalidParameters(f"{p}: [{i}]: no '{k}' (the other frames give it; give it for every frame)")
            if isinstance(v, dict):
                raise InvalidParameters(f"{p}: [{i}].{k}: by name here but a list in other frames (use one form)")
        out[k] = values
    return out


def _fps(value: Any, src: str) -> float | None:
    if value is None:
        return None
    try:
        fps = float(np.asarray(value).reshape(-1)[0])
    except (TypeError, ValueError, IndexError, OverflowError):
        raise InvalidParameters(f"{src}: fps is not a number") from None
    if not fps_ok(fps):
        raise InvalidParameters(f"{src}: fps must be a number in [{MIN_FPS:g}, {MAX_FPS:g}], got {fps:.6g}")
    return fps


def load_params(path: str | Path | None, model: Model, clamp: bool = False) -> Params:
    """Read and validate a parameter file against a model (``None``: the neutral rest pose)."""
    if path is None:
        ident, pose, expr = model.broadcast()
        return Params(ident[:1].copy(), pose.copy(), expr[:1].copy())
    raw = read_params_file(path)
    src = str(path)
    sizes, names, aliases = model.block_sizes, model.block_names, model.block_aliases
    blocks = {name: (as_block(raw[name], name, sizes[name], src, names[name], aliases.get(name)) if name in raw
                     else np.zeros((1, sizes[name]))) for name in OWN_KEYS}
    F = common_frames(blocks, src)
    pose = np.broadcast_to(blocks["pose"], (F, sizes["pose"])).copy()
    pose = check_limits(model, pose, src, clamp)
    return Params(blocks["identity"], pose, blocks["expression"], _fps(raw.get("fps"), src), src)


LIMIT_TOLERANCE = 1e-4  # parameter units (rad, cm, log2 scale): 0.006°, 1 µm; a fit's soft limits leave ~1e-6


def check_limits(model: Model, pose: np.ndarray, src: str = "", clamp: bool = False) -> np.ndarray:
    """Warn (once, summarised) about values outside the model's ``[Limits]`` by more than
    ``LIMIT_TOLERANCE`` (MHR's limits are soft penalties: a fit ends a rounding error past one);
    clamp every value outside them if asked."""
    lo, hi, _ = model.definition.limit_arrays()
    excess = np.maximum(lo - pose, pose - hi)
    out = excess > LIMIT_TOLERANCE
    if out.any():
        f, i = (int(x) for x in np.argwhere(out)[0])
        name = model.parameter_names[i]
        where = f"{src}: " if src else ""
        action = "clamped" if clamp else "kept (use --clamp to clamp them)"
        warnings.warn(f"{where}{int(out.sum())} pose value(s) outside the model's [Limits] (by more than "
                      f"{LIMIT_TOLERANCE:g}), {action}; first: pose[{f}, {i}] {name} = {pose[f, i]:.6g} not in "
                      f"[{lo[i]:.6g}, {hi[i]:.6g}] ({excess[f, i]:.3g} beyond)", MhrWarning, stacklevel=2)
    if clamp:
        pose = np.clip(pose, lo, hi)
    return pose


def params_to_json(params: Params, model: Model) -> dict[str, Any]:
    """A ``Params`` as the project's JSON layout (arrays as nested lists)."""
    out: dict[str, Any] = {"format": "mhr-params/1", "identity": params.identity.tolist(),
                           "pose": params.pose.tolist(), "expression": params.expression.tolist(),
                           "parameter_names": model.parameter_names}
    if params.fps:
        out["fps"] = params.fps
    return out


def write_params(path: str | Path, params: Params, model: Model, reports: dict[str, np.ndarray] | None = None,
                 meta: dict[str, Any] | None = None) -> None:
    """An MHR parameter file (the layout ``load_params`` reads), with optional per-frame reports
    (e.g. ``vertex_error_mm``) and, in JSON, a ``fit`` record of how the parameters were made."""
    reports = reports or {}
    arrays = {"identity": np.asarray(params.identity, np.float64), "pose": np.asarray(params.pose, np.float64),
              "expression": np.asarray(params.expression, np.float64)}
    for k, v in reports.items():
        arrays[k] = np.asarray(v, np.float32)
    if params.fps:
        arrays["fps"] = np.asarray(params.fps, np.float64)
    doc = params_to_json(params, model)
    for k, v in reports.items():
        doc[k] = [round(float(x), 4) for x in np.asarray(v).reshape(-1)]
    if meta:
        doc["fit"] = meta
    write_result(path, arrays, doc)
