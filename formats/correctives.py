"""The pose-corrective files of an MHR assets folder: reader (both layouts) and the compact writer.

``corrective_activation.npz`` (first layer): ``posedirs_sparse_mask`` (H, 6·(J-2)) bool,
``0.sparse_indices`` (2, K), ``0.sparse_weight`` (K,).

``corrective_blendshapes_lod{N}.npz`` (second layer), either MHR's dense
``corrective_blendshapes`` (H, V, 3), or the compact sparse layout of the embedded default
model: per hidden unit ``h`` the vertices ``sparse_vertices[sparse_indptr[h]:sparse_indptr[h+1]]``
with offsets ``sparse_values`` (n, 3) int16 × ``sparse_scale`` cm, and ``sparse_shape`` = (H, V, 3).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp

from mhr_cli.errors import InvalidAsset
from mhr_cli.files import read_npz

FIRST_LAYER_KEYS = ("posedirs_sparse_mask", "0.sparse_indices", "0.sparse_weight")
# MHR's dense LOD0 layer is (H, 73k, 3) float32, 2.6 GB: the cap for that member (sizes are still
# checked against the bytes present).
DENSE_MAX_BYTES = 4 << 30
SPARSE_KEYS = ("sparse_shape", "sparse_indptr", "sparse_vertices", "sparse_values", "sparse_scale")


MAX_VALUE = 1e6   # a weight or a delta (cm) beyond it is a corrupt file: evaluation would overflow


def _bounded(x: np.ndarray) -> bool:
    with np.errstate(invalid="ignore"):
        return bool((np.abs(x) <= MAX_VALUE).all())


def _numeric(path: Path, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Refuse string arrays: every corrective array holds numbers or booleans."""
    for k, v in arrays.items():
        if v.dtype.kind not in "biuf":
            raise InvalidAsset(f"{path}: {k} holds {v.dtype} values, not numbers")
    return arrays


def read_first_layer(path: Path, num_features: int) -> sp.csr_matrix:
    """The first corrective layer as a sparse (H, num_features) float32 matrix."""
    a = _numeric(path, read_npz(path, InvalidAsset, FIRST_LAYER_KEYS))
    mask, idx, w = a["posedirs_sparse_mask"], a["0.sparse_indices"], a["0.sparse_weight"]
    if mask.ndim != 2 or mask.shape[1] != num_features:
        raise InvalidAsset(f"{path}: posedirs_sparse_mask has shape {mask.shape}, expected (H, {num_features}): "
                           f"6 features per joint of the rig's {num_features // 6 + 2} joints (its 2 root joints "
                           "excepted); the correctives are not for this FBX's skeleton")
    H = mask.shape[0]
    if idx.ndim != 2 or idx.shape[0] != 2 or w.shape != (idx.shape[1],):
        raise InvalidAsset(f"{path}: 0.sparse_indices {idx.shape} and 0.sparse_weight {w.shape} disagree")
    if idx.size and (idx.min() < 0 or idx[0].max() >= H or idx[1].max() >= num_features):
        raise InvalidAsset(f"{path}: 0.sparse_indices out of range for a ({H}, {num_features}) layer")
    if not _bounded(w):
        raise InvalidAsset(f"{path}: 0.sparse_weight has values that are not finite or beyond ±{MAX_VALUE:g}")
    return sp.csr_matrix((w.astype(np.float32), (idx[0].astype(np.int64), idx[1].astype(np.int64))),
                         shape=(H, num_features))


def read_second_layer(path: Path, num_hidden: int, num_vertices: int) -> sp.csr_matrix:
    """The second corrective layer as a sparse (H, 3V) float32 matrix, from either layout."""
    a = _numeric(path, read_npz(path, InvalidAsset, optional=("corrective_blendshapes",) + SPARSE_KEYS,
                                max_bytes=DENSE_MAX_BYTES))
    H = num_hidden
    if "corrective_blendshapes" in a or not set(a) & set(SPARSE_KEYS):
        if "corrective_blendshapes" not in a:
            raise InvalidAsset(f"{path}: missing arrays ['corrective_blendshapes'] (has {sorted(a)})")
        b = a["corrective_blendshapes"]
        if b.ndim != 3 or b.shape[0] != H or b.shape[1:] != (num_vertices, 3):
            raise InvalidAsset(f"{path}: corrective_blendshapes has shape {b.shape}, expected ({H}, {num_vertices}, 3)")
        second = sp.csr_matrix(b.reshape(H, -1).astype(np.float32))
    else:
        second = _compact_layer(path, a, H, num_vertices)
    if not _bounded(second.data):
        raise InvalidAsset(f"{path}: corrective_blendshapes has values that are not finite or beyond ±{MAX_VALUE:g}")
    return second


def _compact_layer(path: Path, a: dict[str, np.ndarray], H: int, num_vertices: int) -> sp.csr_matrix:
    missing = [k for k in SPARSE_KEYS if k not in a]
    if missing:
        raise InvalidAsset(f"{path}: missing arrays {missing} of the sparse corrective layout")
    shape, ptr, vert, val = a["sparse_shape"], a["sparse_indptr"], a["sparse_vertices"], a["sparse_values"]
    if shape.shape != (3,) or tuple(shape.tolist()) != (H, num_vertices, 3):
        raise InvalidAsset(f"{path}: sparse_shape is {tuple(shape.tolist())}, expected ({H}, {num_vertices}, 3)")
    if vert.ndim != 1 or a["sparse_scale"].size != 1 or not np.isfinite(a["sparse_scale"]).all():
        raise InvalidAsset(f"{path}: sparse_vertices must be (n,) and sparse_scale one finite number")
    n = len(vert)
    if ptr.shape != (H + 1,) or ptr[0] != 0 or ptr[-1] != n or np.any(np.diff(ptr) < 0):
        raise InvalidAsset(f"{path}: sparse_indptr must be ({H + 1},), non-decreasing, from 0 to {n}")
    if val.shape != (n, 3):
        raise InvalidAsset(f"{path}: sparse_values has shape {val.shape}, expected ({n}, 3)")
    if n and (vert.min() < 0 or vert.max() >= num_vertices):
        raise InvalidAsset(f"{path}: sparse_vertices out of range for {num_vertices} vertices")
    rows = np.repeat(np.arange(H), np.diff(ptr))
    cols = 3 * vert.astype(np.int64)[:, None] + np.arange(3)
    data = val.astype(np.float32) * np.float32(a["sparse_scale"])
    return sp.csr_matrix((data.ravel(), (np.repeat(rows, 3), cols.ravel())), shape=(H, 3 * num_vertices))


def compact_second_layer(X: sp.csr_matrix, num_vertices: int, quantum: float) -> dict[str, np.ndarray]:
    """A second layer (H, 3V) in the compact sparse layout, offsets stored as int16 multiples of ``quantum``."""
    H = X.shape[0]
    coo = X.tocoo()
    vert, axis = coo.col // 3, coo.col % 3
    key = coo.row.astype(np.int64) * num_vertices + vert
    uniq, inv = np.unique(key, return_inverse=True)
    vals = np.zeros((len(uniq), 3), np.int16)
    q = np.round(coo.data / quantum)
    if np.abs(q).max(initial=0) > 32767:
        raise ValueError("corrective offset too large for the int16 layout")
    vals[inv, axis] = q.astype(np.int16)
    rows = (uniq // num_vertices).astype(np.int64)
    indptr = np.searchsorted(rows, np.arange(H + 1)).astype(np.int32)
    return {"sparse_shape": np.array([H, num_vertices, 3], np.int64), "sparse_indptr": indptr,
            "sparse_vertices": (uniq % num_vertices).astype(np.int32), "sparse_values": vals,
            "sparse_scale": np.array(quantum, np.float32)}
