"""Mesh data shared by the writers: smooth normals, normal deltas, UV-seam splitting.

MHR meshes store UVs per face corner (FBX style), while glTF needs one UV per vertex, so its
vertices on UV seams are duplicated (OBJ and PLY keep the corners' UVs and MHR's vertices). Normals are
always computed on the original (unsplit) topology, so a seam never shows in shading.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FALLBACK_NORMAL = np.array([0.0, 1.0, 0.0])  # for vertices that belong to no (non-degenerate) face


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals (length = 2 × area), float64 ``(T, 3)``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    return _cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of ``(N, 3)`` arrays (np.cross is several times slower here)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def scatter_faces(faces: np.ndarray, values: np.ndarray, num_vertices: int) -> np.ndarray:
    """Sum per-face vectors ``(T, 3)`` onto their three corners → ``(V, 3)``."""
    out = np.zeros((num_vertices, 3))
    for c in range(3):
        for k in range(3):
            out[:, k] += np.bincount(faces[:, c], weights=values[:, k], minlength=num_vertices)
    return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted smooth unit vertex normals ``(V, 3)`` float64."""
    return normalize(scatter_faces(np.asarray(faces), face_normals(vertices, faces), len(vertices)))


def ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(start, start + count)`` for every pair, vectorised."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(counts)
    return np.repeat(np.asarray(starts, np.int64) - ends + counts, counts) + np.arange(total)


class NormalDeltas:
    """How adding a blendshape to ``base`` changes the smooth unit normals (for morph targets)."""

    def __init__(self, base: np.ndarray, faces: np.ndarray):
        self.base = np.asarray(base, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.num_vertices = len(self.base)
        self.base_face = face_normals(self.base, self.faces)
        self.base_summed = scatter_faces(self.faces, self.base_face, self.num_vertices)
        self.base_unit = normalize(self.base_summed)
        self._v2f: np.ndarray | None = None  # vertex → incident faces (CSR), built on first use
        self._ptr: np.ndarray | None = None

    def _faces_of(self, verts: np.ndarray) -> np.ndarray:
        """Sorted faces incident to ``verts``, so a local shape only visits its own faces."""
        if self._v2f is None:
            corner_vertex = self.faces.ravel()
            self._v2f = np.argsort(corner_vertex, kind="stable") // 3
            self._ptr = np.concatenate([[0], np.cumsum(np.bincount(corner_vertex, minlength=self.num_vertices))])
        starts = self._ptr[verts]
        return np.unique(self._v2f[ranges(starts, self._ptr[verts + 1] - starts)])

    def __call__(self, shape: np.ndarray, support: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normal deltas of ``base + shape`` on the vertices it can affect.

        ``shape`` is ``(V, 3)``; ``support`` the sorted indices of the vertices it moves. Only faces
        touching them change, so only those faces' corners are recomputed.
        Returns (sorted vertex indices, ``(n, 3)`` deltas of the unit normals).
        """
        support = np.asarray(support, dtype=np.int64)
        if support.size == 0:
            return np.zeros(0, np.int64), np.zeros((0, 3))
        V = self.num_vertices
        if 8 * support.size < V:  # a local shape: visit its own faces only
            hit = self._faces_of(support)
        else:  # a wide one: one pass over all faces is cheaper than sorting face lists
            mask = np.zeros(V, bool)
            mask[support] = True
            hit = np.flatnonzero(mask[self.faces].any(axis=1))
        if hit.size == 0:
            return np.zeros(0, np.int64), np.zeros((0, 3))
        f = self.faces[hit]
        moved = self.base[f] + np.asarray(shape, dtype=np.float64)[f]  # (n, 3 corners, 3)
        change = _cross(moved[:, 1] - moved[:, 0], moved[:, 2] - moved[:, 0]) - self.base_face[hit]
        touched = np.zeros(V, bool)
        touched[f.ravel()] = True
        verts = np.flatnonzero(touched)
        lookup = np.zeros(V, np.int64)
        lookup[verts] = np.arange(len(verts))
        local = lookup[f.ravel()]
        summed = self.base_summed[verts].copy()
        for k in range(3):  # each face's change lands on its three corners
            summed[:, k] += np.bincount(local, weights=np.repeat(change[:, k], 3), minlength=len(verts))
        return verts, normalize(summed) - self.base_unit[verts]


def normalize(n: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows become :data:`FALLBACK_NORMAL`."""
    n = np.asarray(n, dtype=np.float64)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = length[..., 0] > 1e-20
    out = np.where(ok[..., None], n / np.where(length > 1e-20, length, 1.0), FALLBACK_NORMAL)
    return out


@dataclass(frozen=True)
class SplitTopology:
    """Vertices duplicated along UV seams: new vertex ``i`` is original vertex ``source[i]``."""

    source: np.ndarray      # (V',) int64, non-decreasing
    faces: np.ndarray       # (T, 3) int32 into the new vertices
    uvs: np.ndarray | None  # (V', 2) float32, v up (FBX/OBJ convention), or None

    @property
    def num_vertices(self) -> int:
        return len(self.source)

    def copies(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sorted original vertices ``rows`` → (their new vertices, which row each one copies)."""
        rows = np.asarray(rows, dtype=np.int64)
        first = np.searchsorted(self.source, rows, side="left")
        counts = np.searchsorted(self.source, rows, side="right") - first
        return ranges(first, counts), np.repeat(np.arange(len(rows)), counts)

    def expand(self, values: np.ndarray) -> np.ndarray:
        """Per-original-vertex values → per-new-vertex values."""
        return values[..., self.source, :] if values.ndim > 1 else values[self.source]


def split_uv_seams(faces: np.ndarray, num_vertices: int, uvs: np.ndarray | None,
                   uv_faces: np.ndarray | None) -> SplitTopology:
    """One vertex per distinct (vertex, uv) corner pair; vertices used by no face are kept once.

    New vertices are ordered by original vertex, then uv index, so the result is deterministic
    and ``source`` is sorted (sparse per-vertex data stays sorted after expansion).
    """
    faces = np.asarray(faces, dtype=np.int64)
    if uvs is None or uv_faces is None:
        return SplitTopology(np.arange(num_vertices, dtype=np.int64), faces.astype(np.int32), None)
    uv_faces = np.asarray(uv_faces, dtype=np.int64)
    used = np.zeros(num_vertices, bool)
    used[faces.ravel()] = True
    unused = np.flatnonzero(~used)
    owner = np.full(len(uvs), -1, np.int64)
    owner[uv_faces.ravel()] = faces.ravel()
    if np.array_equal(owner[uv_faces], faces):
        # Usual case: every UV vertex belongs to one mesh vertex, so the pairs are the used UV vertices.
        uv_used = np.flatnonzero(owner >= 0)
        pair_vertex = np.concatenate([owner[uv_used], unused])
        pair_uv = np.concatenate([uv_used, np.full(len(unused), len(uvs))])
        order = np.lexsort((pair_uv, pair_vertex))
        source, uv_index = pair_vertex[order], pair_uv[order]
        rank = np.empty(len(uvs) + 1, np.int64)
        rank[uv_index] = np.arange(len(order))
        new_faces = rank[uv_faces].astype(np.int32)
    else:
        U = len(uvs) + 1  # slot U-1 stands for "no uv" (unused vertices)
        keys = np.concatenate([faces.ravel() * U + uv_faces.ravel(), unused * U + (U - 1)])
        uniq, inverse = np.unique(keys, return_inverse=True)
        source, uv_index = uniq // U, uniq % U
        new_faces = inverse[: faces.size].reshape(faces.shape).astype(np.int32)
    table = np.vstack([np.asarray(uvs, np.float32), np.zeros((1, 2), np.float32)])
    new_uvs = table[uv_index]
    return SplitTopology(source.astype(np.int64), new_faces, new_uvs)
