"""Levels of detail: LOD1 from the dense iso-surface, LOD2..6 by simplification, LOD0 by subdivision.

Per-vertex quantities are defined on LOD1 and carried to the other LODs by
barycentric mappings (closest point on LOD1), as MHR's ``lod1_to_lodN`` files do.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from mhr_cli.constants import LOD_VERTEX_COUNTS as TARGET_VERTICES
from mhr_cli.formats.meshdata import vertex_normals
from mhr_cli.sample.implicit import Primitive, field, field_gradient
from mhr_cli.sample.topology import is_closed_sphere


def simplify_to(vertices: np.ndarray, faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric simplification (fast-simplification) of a closed genus-0 mesh to ~``num_vertices``.

    Edge collapses occasionally pinch a thin part (a non-manifold edge); the target is
    then nudged by a few vertices (deterministically) until the result is a clean sphere.
    """
    import fast_simplification

    for delta in (0, 1, -1, 2, -2, 3, -3, 5, -5, 8, -8, 13, -13, 21, -21):
        target = num_vertices + delta
        v, f = fast_simplification.simplify(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                                            target_count=2 * target - 4, agg=7.0)
        v, f = compact(v, f)
        if is_closed_sphere(f):
            return v, f
    raise RuntimeError(f"could not simplify to a manifold mesh of about {num_vertices} vertices")


def compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices and degenerate (repeated-index) faces."""
    f = np.asarray(faces, np.int64)
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    # Quadric collapses can leave a "fin": the same triangle twice with opposite windings.
    _, inv, cnt = np.unique(np.sort(f, axis=1), axis=0, return_inverse=True, return_counts=True)
    f = f[cnt[inv.ravel()] == 1]
    used = np.unique(f)
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(vertices, np.float64)[used], remap[f]


def edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(E, 2)``, sorted."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


def adjacency(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """Vertex adjacency matrix (1 per edge, symmetric)."""
    e = edges(faces)
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return (A + A.T).tocsr()


def project_to_surface(points: np.ndarray, prims: list[Primitive], steps: int = 3) -> np.ndarray:
    """Newton steps onto the zero level set along the field gradient."""
    x = np.asarray(points, np.float64).copy()
    for _ in range(steps):
        f = field(x, prims)
        g = field_gradient(x, prims)
        x -= (f / np.maximum((g * g).sum(1), 1e-9))[:, None] * g
    return x


def relax(vertices: np.ndarray, faces: np.ndarray, prims: list[Primitive], iterations: int = 4,
          step: float = 0.5) -> np.ndarray:
    """Tangential smoothing towards neighbour centroids, re-projected onto the implicit surface."""
    A = adjacency(faces, len(vertices))
    deg = np.asarray(A.sum(1)).ravel()
    v = vertices.copy()
    for _ in range(iterations):
        n = vertex_normals(v, faces)
        d = A @ v / deg[:, None] - v
        d -= (d * n).sum(1, keepdims=True) * n
        v = project_to_surface(v + step * d, prims, steps=2)
    return v


def loop_subdivide(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of Loop subdivision of a closed triangle mesh."""
    V = len(vertices)
    f = np.asarray(faces, np.int64)
    he = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])    # half-edges (a, b), per face corner
    opp = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])                    # vertex opposite each half-edge
    key = np.sort(he, axis=1)
    e, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    E = len(e)
    # Edge points: 3/8 (a + b) + 1/8 (c + d), c and d the two opposite vertices.
    opp_sum = np.zeros((E, 3))
    np.add.at(opp_sum, inv, vertices[opp])
    edge_pts = 0.375 * (vertices[e[:, 0]] + vertices[e[:, 1]]) + 0.125 * opp_sum
    # Even vertices: (1 - n·β) v + β Σ neighbours (Warren's β).
    A = adjacency(f, V)
    n = np.asarray(A.sum(1)).ravel()
    beta = np.where(n > 3, 3.0 / (8.0 * n), 3.0 / 16.0)
    even = (1 - n * beta)[:, None] * vertices + beta[:, None] * (A @ vertices)
    T = len(f)
    m = V + inv.reshape(3, T).T  # edge-point index of (v0v1, v1v2, v2v0) per face
    return np.concatenate([even, edge_pts]), split_faces(f, m)


def split_faces(corners: np.ndarray, mids: np.ndarray) -> np.ndarray:
    """The 4 sub-triangles of each face (corners, and midpoints of edges v0v1, v1v2, v2v0), in the
    order ``loop_subdivide`` uses, so per-corner data (UVs) can be split the same way."""
    c, m = corners, mids
    return np.concatenate([np.stack([c[:, 0], m[:, 0], m[:, 2]], 1), np.stack([c[:, 1], m[:, 1], m[:, 0]], 1),
                           np.stack([c[:, 2], m[:, 2], m[:, 1]], 1), m])


def _angle(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    u, w = a - p, b - p
    return float(np.arctan2(np.linalg.norm(np.cross(u, w)), np.dot(u, w)))


def delaunay_flips(vertices: np.ndarray, faces: np.ndarray, passes: int = 6) -> np.ndarray:
    """Flip edges whose opposite angles sum over 180 degrees (intrinsic Delaunay), removing slivers.

    A flip is skipped when the new edge already exists or the two new triangles
    would fold (their normals must stay within 60 degrees of each other and of
    the old ones), so the surface and its topology are unchanged.
    """
    v = np.asarray(vertices, np.float64)
    f = [list(map(int, t)) for t in np.asarray(faces)]
    for _ in range(passes):
        edge_face: dict[tuple[int, int], int] = {}
        for fi, (a, b, c) in enumerate(f):
            edge_face[(a, b)] = fi
            edge_face[(b, c)] = fi
            edge_face[(c, a)] = fi
        undirected = {tuple(sorted(e)) for e in edge_face}
        flipped = 0
        touched: set[int] = set()
        for (a, b), f1 in sorted(edge_face.items()):
            if a > b or (b, a) not in edge_face:
                continue
            f2 = edge_face[(b, a)]
            if f1 in touched or f2 in touched:
                continue
            c = next(x for x in f[f1] if x not in (a, b))
            d = next(x for x in f[f2] if x not in (a, b))
            if c == d or tuple(sorted((c, d))) in undirected:
                continue
            if _angle(v[c], v[a], v[b]) + _angle(v[d], v[a], v[b]) <= np.pi + 1e-9:
                continue
            n_old = np.cross(v[b] - v[a], v[c] - v[a]) + np.cross(v[a] - v[b], v[d] - v[b])
            t1, t2 = (c, a, d), (d, b, c)  # keeps the winding of (a, b, c) and (b, a, d)
            n1 = np.cross(v[t1[1]] - v[t1[0]], v[t1[2]] - v[t1[0]])
            n2 = np.cross(v[t2[1]] - v[t2[0]], v[t2[2]] - v[t2[0]])
            ok = all(np.dot(x, y) > 0.5 * np.linalg.norm(x) * np.linalg.norm(y) + 1e-18
                     for x, y in ((n1, n2), (n1, n_old), (n2, n_old)))
            if not ok:
                continue
            f[f1], f[f2] = list(t1), list(t2)
            undirected.discard((min(a, b), max(a, b)))
            undirected.add((min(c, d), max(c, d)))
            touched.update((f1, f2))
            flipped += 1
        if not flipped:
            break
    return np.array(f, np.int64)


def build_lods(dense_v: np.ndarray, dense_f: np.ndarray, prims: list[Primitive]
               ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """All seven LODs as (vertices, faces)."""
    v1, f1 = simplify_to(dense_v, dense_f, TARGET_VERTICES[1])
    for _ in range(2):
        f1 = delaunay_flips(v1, f1)
        v1 = relax(v1, f1, prims)
    lods = {1: (v1, f1)}
    v0, f0 = loop_subdivide(v1, f1)
    lods[0] = (project_to_surface(v0, prims, steps=2), f0)
    for n in range(2, 7):
        v, f = simplify_to(v1, f1, TARGET_VERTICES[n])
        lods[n] = (v, delaunay_flips(v, f))
    return lods
