"""Files around fitting: target vertices, vertex weights, meshes, and the parameter files written."""
from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mhr_cli.errors import FitError, InvalidAsset, InvalidOutput

LOD1_VERTICES = 18439


def _load_array_file(path: Path, key: str, what: str) -> np.ndarray:
    """``.npy`` as-is, or one array of an ``.npz`` (``key``, or its only array)."""
    if not path.is_file():
        raise FitError(f"{path}: {what} file not found")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if key in z.files:
                    return z[key]
                if len(z.files) == 1:
                    return z[z.files[0]]
                raise FitError(f"{path}: no '{key}' array (has {z.files})")
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise FitError(f"{path}: not a readable {suffix} file ({e})") from None
    except ValueError as e:
        raise FitError(f"{path}: cannot read arrays ({e})") from None
    raise FitError(f"{path}: unsupported {what} file type '{path.suffix}' (use .npy or .npz)")


def load_targets(path: str | Path, num_vertices: int, lod: int) -> np.ndarray:
    """Target vertices ``(F, V, 3)`` float64 cm from ``.npy`` or ``.npz`` (key ``vertices``)."""
    p = Path(path)
    a = _load_array_file(p, "vertices", "target vertices")
    if not np.issubdtype(a.dtype, np.number):
        raise FitError(f"{p}: vertices are not numbers (dtype {a.dtype})")
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0:
        raise FitError(f"{p}: vertices have shape {a.shape}, expected (F, V, 3) or (V, 3)")
    if a.shape[1] != num_vertices:
        raise FitError(f"{p}: vertices have {a.shape[1]} vertices per frame, the LOD{lod} model has "
                       f"{num_vertices} (map them to this LOD first, or pick the matching --lod)")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        f, v, _ = (int(i) for i in np.argwhere(bad)[0])
        raise FitError(f"{p}: vertices[{f}, {v}] is not finite ({int(bad.any(2).sum())} vertex value(s) in all)")
    return a


def load_weights(path: str | Path, num_vertices: int, key: str = "weights",
                 from_lod1: "Callable[[np.ndarray], np.ndarray] | None" = None) -> np.ndarray:
    """Per-vertex weights ``(V,)`` (e.g. a head/hand mask) from ``.npy``/``.npz``.

    ``from_lod1`` maps LOD1 values to the model's LOD: MHR's masks (``head_hand_mask.npz``)
    are given for LOD1 and are transferred when fitting another LOD.
    """
    p = Path(path)
    a = _load_array_file(p, key, "vertex weights")
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if a.shape != (num_vertices,) and from_lod1 is not None and a.size == LOD1_VERTICES:
        a = from_lod1(a[:, None])[:, 0]
    # float32 masks carry rounding noise around 0 (MHR's body_mask has -1.2e-7): not an error
    a = np.where((a < 0) & (a > -1e-5), 0.0, a)
    if a.shape != (num_vertices,):
        raise FitError(f"{p}: {a.size} vertex weights, the model has {num_vertices} vertices")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise FitError(f"{p}: vertex weights must be finite and non-negative")
    if a.sum() <= 0:
        raise FitError(f"{p}: vertex weights are all zero")
    return a


def load_mesh(path: str | Path, need_faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (and faces) of ``.obj``/``.ply`` (trimesh, unprocessed) or ``.npz``.

    An ``.npz`` may hold ``vertices``/``faces`` or an SMPL-family model's ``v_template``/``f``.
    """
    p = Path(path)
    if not p.is_file():
        raise InvalidAsset(f"{p}: mesh file not found")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                vk = "vertices" if "vertices" in z.files else ("v_template" if "v_template" in z.files else None)
                fk = "faces" if "faces" in z.files else ("f" if "f" in z.files else None)
                if vk is None:
                    raise InvalidAsset(f"{p}: no 'vertices' (or 'v_template') array (has {z.files})")
                v = np.asarray(z[vk], np.float64)
                f = None if fk is None else np.asarray(z[fk], np.int64)
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
            raise InvalidAsset(f"{p}: not a readable .npz ({e})") from None
        if v.ndim == 3 and v.shape[0] == 1:
            v = v[0]
    elif suffix in (".obj", ".ply", ".off", ".stl", ".glb"):
        import trimesh

        try:
            mesh = trimesh.load(p, process=False, force="mesh")
        except Exception as e:  # noqa: BLE001 (trimesh raises many kinds)
            raise InvalidAsset(f"{p}: cannot read mesh ({e})") from None
        v = np.asarray(mesh.vertices, np.float64)
        f = np.asarray(mesh.faces, np.int64) if len(mesh.faces) else None
    else:
        raise InvalidAsset(f"{p}: unsupported mesh type '{p.suffix}' (use .obj, .ply or .npz)")
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
        raise InvalidAsset(f"{p}: vertices have shape {v.shape} (or non-finite values); expected (V, 3)")
    if need_faces:
        if f is None or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InvalidAsset(f"{p}: needs triangle faces (T, 3)")
        if f.min() < 0 or f.max() >= len(v):
            raise InvalidAsset(f"{p}: faces refer to vertex {int(f.max())} but there are {len(v)}")
    return v, f


def check_output(path: Path, allowed: tuple[str, ...] = (".npz", ".json")) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise InvalidOutput(f"{path}: unsupported output type '{path.suffix}' (use {', '.join(allowed)})")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidOutput(f"{path}: output folder '{folder}' does not exist")
    return suffix


def write_mhr_params(path: str | Path, model, identity: np.ndarray, pose: np.ndarray,  # noqa: ANN001
                     expression: np.ndarray, reports: dict[str, np.ndarray], fps: float | None = None,
                     meta: dict[str, Any] | None = None) -> None:
    """An MHR parameter file (the layout ``mhr eval``/``mhr export`` read) plus per-frame reports."""
    from mhr_cli.io_utils import npz_bytes, write_bytes_atomic
    from mhr_cli.params import Params, params_to_json

    p = Path(path)
    suffix = check_output(p)
    if suffix == ".npz":
        arrays = {"identity": np.asarray(identity, np.float64), "pose": np.asarray(pose, np.float64),
                  "expression": np.asarray(expression, np.float64)}
        for k, v in reports.items():
            arrays[k] = np.asarray(v, np.float32)
        if fps:
            arrays["fps"] = np.asarray(fps, np.float64)
        data = npz_bytes(arrays)
    else:
        doc = params_to_json(Params(np.asarray(identity, np.float64), np.asarray(pose, np.float64),
                                    np.asarray(expression, np.float64), fps), model)
        for k, v in reports.items():
            doc[k] = [round(float(x), 4) for x in np.asarray(v).reshape(-1)]
        if meta:
            doc["fit"] = meta
        data = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()
    write_bytes_atomic(p, data)
