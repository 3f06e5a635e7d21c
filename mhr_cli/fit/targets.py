"""The inputs of a fit: target vertices and per-vertex weights (masks), checked against the model."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from mhr_cli import safeload
from mhr_cli.constants import LOD1_VERTICES
from mhr_cli.errors import FitError, InvalidAsset
from mhr_cli.formats import FORMATS
from mhr_cli.formats.mesh import read_mesh

MAX_TARGET = 1e6    # cm: target coordinates (10 km); squared residuals stay far from overflow
MAX_WEIGHT = 1e6    # per-vertex weights (masks are 0..1; only their relative scale matters)
# one posed mesh in MHR's vertex order, as `mhr export` writes it
MESH_SUFFIXES = FORMATS["obj"].extensions + FORMATS["ply"].extensions
MAX_MESH_BYTES = 256 << 20   # an LOD0 OBJ is about 15 MB


def _load_array_file(path: Path, key: str, what: str, kinds: str = ".npy or .npz") -> np.ndarray:
    """``.npy`` as-is, or one array of an ``.npz`` (``key``, or its only array)."""
    if not path.is_file():
        raise FitError(f"{path}: {what} file not found")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        return safeload.read_npy(path, FitError)
    if suffix == ".npz":
        files = safeload.npz_members(path, FitError)
        if key not in files and len(files) != 1:
            raise FitError(f"{path}: no '{key}' array (has {safeload.clip(files)})")
        name = key if key in files else files[0]
        return safeload.read_npz_arrays(path, FitError, [name], [name])[name]
    raise FitError(f"{path}: unsupported {what} file type '{safeload.clip(path.suffix, 40)}' (use {kinds})")


def _load_mesh_file(path: Path) -> np.ndarray:
    """An OBJ's ``v`` positions or a PLY's vertex element, in file order: ``(1, V, 3)``."""
    if not path.is_file():
        raise FitError(f"{path}: target vertices file {safeload.not_a_file(path)}")
    size = safeload.regular_file_size(path, FitError, "target mesh")
    if size > MAX_MESH_BYTES:
        raise FitError(f"{path}: target mesh of {size} bytes is over the {MAX_MESH_BYTES >> 20} MB limit")
    try:
        v, _ = read_mesh(path, need_faces=False)
    except InvalidAsset as e:
        raise FitError(str(e)) from None
    return v[None]


def load_targets(path: str | Path, num_vertices: int, lod: int) -> np.ndarray:
    """Target vertices ``(F, V, 3)`` float64 cm from ``.npy`` or ``.npz`` (key ``vertices``), or one
    frame from an ``.obj``/``.ply`` in MHR's vertex order (as ``mhr export`` writes them)."""
    p = Path(path)
    mesh = p.suffix.lower() in MESH_SUFFIXES
    a = _load_mesh_file(p) if mesh else _load_array_file(p, "vertices", "target vertices", ".npy, .npz, .obj or .ply")
    if not np.issubdtype(a.dtype, np.number):
        raise FitError(f"{p}: vertices are not numbers (dtype {a.dtype})")
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0:
        raise FitError(f"{p}: vertices have shape {a.shape}, expected (F, V, 3) or (V, 3)")
    if a.shape[1] != num_vertices:
        hint = ("; an OBJ/PLY target needs one vertex per model vertex in MHR's order, as `mhr export` writes "
                "them (a mesh split on UV seams has more)" if mesh else "")
        raise FitError(f"{p}: vertices have {a.shape[1]} vertices per frame, the LOD{lod} model has "
                       f"{num_vertices} (map them to this LOD first, or pick the matching --lod){hint}")
    return checked_targets(a.astype(np.float64), p)


def checked_targets(a: np.ndarray, p: Path | str) -> np.ndarray:
    """Target vertices must be finite and within ±``MAX_TARGET`` cm (1e150 squares to inf)."""
    bad = ~np.isfinite(a)
    if bad.any():
        f, v, _ = (int(i) for i in np.argwhere(bad)[0])
        raise FitError(f"{p}: vertices[{f}, {v}] is not finite ({int(bad.any(2).sum())} vertex value(s) in all)")
    big = np.abs(a) > MAX_TARGET
    if big.any():
        f, v, _ = (int(i) for i in np.argwhere(big)[0])
        raise FitError(f"{p}: vertices[{f}, {v}] is beyond ±{MAX_TARGET:g} cm ({int(big.any(2).sum())} vertex "
                       "value(s) in all)")
    return a


def check_mapped_targets(a: np.ndarray, p: Path | str, num_vertices: int, lod: int) -> None:
    """The header of a memory-mapped targets ``.npy`` (dtype, shape), before counting or slicing it."""
    if not np.issubdtype(a.dtype, np.number):
        raise FitError(f"{p}: vertices are not numbers (dtype {safeload.clip(a.dtype, 40)})")
    if a.ndim not in (2, 3) or a.shape[-1] != 3 or a.shape[0] == 0:
        raise FitError(f"{p}: vertices have shape {a.shape}, expected (F, V, 3) or (V, 3)")
    if a.shape[-2] != num_vertices:
        raise FitError(f"{p}: vertices have {a.shape[-2]} vertices per frame, the LOD{lod} model has {num_vertices}")


def load_weights(path: str | Path, num_vertices: int, key: str = "weights",
                 from_lod1: "Callable[[np.ndarray], np.ndarray] | None" = None) -> np.ndarray:
    """Per-vertex weights ``(V,)`` (e.g. a head/hand mask) from ``.npy``/``.npz``.

    ``from_lod1`` maps LOD1 values to the model's LOD: MHR's masks (``head_hand_mask.npz``)
    are given for LOD1 and are transferred when fitting another LOD.
    """
    p = Path(path)
    a = _load_array_file(p, key, "vertex weights")
    if a.dtype.kind not in "biuf":
        raise FitError(f"{p}: vertex weights hold {a.dtype} values, not numbers")
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if a.shape != (num_vertices,) and from_lod1 is not None and a.size == LOD1_VERTICES:
        a = from_lod1(a[:, None])[:, 0]
    # float32 masks carry rounding noise around 0 (MHR's body_mask has -1.2e-7): not an error
    a = np.where((a < 0) & (a > -1e-5), 0.0, a)
    if a.shape != (num_vertices,):
        raise FitError(f"{p}: {a.size} vertex weights, the model has {num_vertices} vertices")
    if not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > MAX_WEIGHT):
        raise FitError(f"{p}: vertex weights must be finite, non-negative and at most {MAX_WEIGHT:g}")
    if a.sum() <= 0:
        raise FitError(f"{p}: vertex weights are all zero")
    return a
