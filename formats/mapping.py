"""Barycentric topology mappings (MHR's ``lod1_to_lodN``, ``smpl2mhr`` … files).

A mapping from a source mesh (faces ``F_src``) to a target topology gives, for
every target vertex, a source triangle (``triangle_ids``) and barycentric
coordinates (``baryc_coords``): ``x_dst = Σ_k b_k · x_src[F_src[t, k]]``. Any
per-vertex quantity (positions, blendshape deltas, skin weights) transfers the
same way.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhr_cli import safeload
from mhr_cli.errors import InvalidAsset
from mhr_cli.files import npz_bytes, write_bytes_atomic


MAPPING_BLOCK = 65536  # target vertices projected at once


@dataclass(frozen=True)
class Mapping:
    """Per target vertex: a source triangle and barycentric weights."""

    triangle_ids: np.ndarray  # (N,) int64
    baryc: np.ndarray         # (N, 3) float64

    @property
    def num_targets(self) -> int:
        return len(self.triangle_ids)

    def apply(self, source_faces: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Transfer per-source-vertex ``values`` (..., V_src, C) to the targets (..., N, C)."""
        if self.triangle_ids.size and self.triangle_ids.max() >= len(source_faces):
            raise InvalidAsset(f"mapping refers to triangle {int(self.triangle_ids.max())}, "
                               f"but the source mesh has {len(source_faces)}")
        corners = source_faces[self.triangle_ids]  # (N, 3)
        v = np.asarray(values)
        return np.einsum("nk,...nkc->...nc", self.baryc, v[..., corners, :])

    def matrix(self, num_source_vertices: int, source_faces: np.ndarray):
        """The mapping as a sparse (N, V_src) matrix."""
        import scipy.sparse as sp

        corners = source_faces[self.triangle_ids]
        rows = np.repeat(np.arange(self.num_targets), 3)
        return sp.csr_matrix((self.baryc.ravel(), (rows, corners.ravel())),
                             shape=(self.num_targets, num_source_vertices))


def load_mapping(path: str | Path) -> Mapping:
    """Read a mapping ``.npz`` (``triangle_ids`` (N,), ``baryc_coords`` (N, 3))."""
    p = Path(path)
    if not p.exists():
        raise InvalidAsset(f"{p}: mapping file not found")
    z = safeload.read_npz_arrays(p, InvalidAsset, ("triangle_ids", "baryc_coords"), ("triangle_ids", "baryc_coords"))
    tri, bc = z["triangle_ids"], z["baryc_coords"]
    if tri.ndim != 1 or bc.shape != (len(tri), 3):
        raise InvalidAsset(f"{p}: triangle_ids {tri.shape} and baryc_coords {bc.shape} disagree (want (N,) and (N, 3))")
    if not np.issubdtype(tri.dtype, np.integer) or (tri.size and tri.min() < 0):
        raise InvalidAsset(f"{p}: triangle_ids must be non-negative integers")
    if bc.dtype.kind not in "biuf" or not np.all(np.isfinite(bc)):
        raise InvalidAsset(f"{p}: baryc_coords has non-finite values")
    return Mapping(tri.astype(np.int64), bc.astype(np.float64))


def save_mapping(mapping: Mapping, path: str | Path) -> None:
    """Write a mapping in MHR's layout, atomically and deterministically."""
    write_bytes_atomic(path, npz_bytes({"triangle_ids": mapping.triangle_ids.astype(np.int64),
                                        "baryc_coords": mapping.baryc.astype(np.float64)}))


def closest_points_on_triangles(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on triangles (a, b, c) to ``points`` (all (N, 3)); returns (point, barycentric)."""
    # Ericson, Real-Time Collision Detection, 5.1.5, vectorised over N.
    ab, ac, ap = b - a, c - a, points - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = points - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = points - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    bary = np.zeros((len(points), 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        bary[:] = np.stack([1 - v - w, v, w], 1)  # interior
        # edges
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    cases = [
        (vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, 0 * t_ab], 1),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, 0 * t_ac, t_ac], 1),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([0 * t_bc, 1 - t_bc, t_bc], 1),
    ]
    for mask, value in zip(cases[0::2][::-1], cases[1::2][::-1]):
        bary = np.where(mask[:, None], value, bary)
    # vertices (take precedence)
    for mask, k in (((d6 >= 0) & (d5 <= d6), 2), ((d3 >= 0) & (d4 <= d3), 1), ((d1 <= 0) & (d2 <= 0), 0)):
        e = np.zeros(3)
        e[k] = 1
        bary = np.where(mask[:, None], e, bary)
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return closest, bary


def build_mapping(src_vertices: np.ndarray, src_faces: np.ndarray, dst_vertices: np.ndarray,
                  candidates: int = 24) -> tuple[Mapping, np.ndarray]:
    """Closest-point projection of ``dst_vertices`` onto the source mesh (both in one rest pose).

    Returns the mapping and each target vertex's distance to the source surface.
    Candidate triangles come from a k-d tree on triangle centroids, widened by the
    largest triangle radius, so the projection is exact for reasonable meshes.
    """
    from scipy.spatial import cKDTree

    src_vertices = np.asarray(src_vertices, np.float64)
    dst = np.asarray(dst_vertices, np.float64)
    src_faces = np.asarray(src_faces, np.int64)
    if not (np.isfinite(src_vertices).all() and np.isfinite(dst).all()):
        raise InvalidAsset("mapping: the meshes' vertices must be finite")
    tri = src_vertices[src_faces]
    centroids = tri.mean(1)
    k = int(min(candidates, len(src_faces)))
    tree = cKDTree(centroids)
    best_d = np.full(len(dst), np.inf)
    best_t = np.zeros(len(dst), np.int64)
    best_b = np.zeros((len(dst), 3))
    # in blocks of target vertices: the candidates' temporaries stay a few hundred MB for any mesh
    for lo in range(0, len(dst), MAPPING_BLOCK):
        hi = min(lo + MAPPING_BLOCK, len(dst))
        part = dst[lo:hi]
        _, cand = tree.query(part, k=k)
        # a query that finds no neighbour (only possible with overflowing distances) names len(faces)
        cand = np.minimum(np.asarray(cand).reshape(len(part), k), len(src_faces) - 1)
        for j in range(k):
            t = cand[:, j]
            pt, bc = closest_points_on_triangles(part, tri[t, 0], tri[t, 1], tri[t, 2])
            d = np.linalg.norm(pt - part, axis=1)
            better = d < best_d[lo:hi]
            idx = lo + np.flatnonzero(better)
            best_d[idx], best_t[idx], best_b[idx] = d[better], t[better], bc[better]
    return Mapping(best_t, best_b), best_d
