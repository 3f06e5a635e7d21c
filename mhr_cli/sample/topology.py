"""Topology checks for closed triangle meshes (used by the generator and its tests)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def half_edges(faces: np.ndarray) -> np.ndarray:
    """Directed edges ``(3T, 2)`` in face order."""
    f = np.asarray(faces, np.int64)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def is_edge_manifold_oriented(faces: np.ndarray) -> bool:
    """Every directed edge appears once and its reverse once: closed, edge-manifold, consistently wound."""
    he = half_edges(faces)
    n = int(he.max()) + 1
    fwd = he[:, 0] * n + he[:, 1]
    rev = he[:, 1] * n + he[:, 0]
    if len(np.unique(fwd)) != len(fwd):
        return False
    return bool(np.all(np.isin(rev, fwd)))


def vertex_manifold(faces: np.ndarray) -> bool:
    """Every vertex's faces form a single fan (no pinched vertices)."""
    f = np.asarray(faces, np.int64)
    T = len(f)
    he = half_edges(f)
    face_of = np.tile(np.arange(T), 3)
    n = int(f.max()) + 1
    key = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
    order = np.argsort(key, kind="stable")
    k = key[order]
    pairs = order[:-1][k[1:] == k[:-1]], order[1:][k[1:] == k[:-1]]
    # corner id = vertex * T + face; connect the two faces of each edge at both of its vertices
    fa, fb = face_of[pairs[0]], face_of[pairs[1]]
    va, vb = he[pairs[0], 0], he[pairs[0], 1]
    corners = np.unique(np.concatenate([f[:, 0] * T + np.arange(T), f[:, 1] * T + np.arange(T),
                                        f[:, 2] * T + np.arange(T)]))
    idx = lambda c: np.searchsorted(corners, c)  # noqa: E731
    rows = np.concatenate([idx(va * T + fa), idx(vb * T + fa)])
    cols = np.concatenate([idx(va * T + fb), idx(vb * T + fb)])
    G = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(corners), len(corners)))
    ncomp, _ = connected_components(G, directed=False)
    return ncomp == len(np.unique(f))


def euler_characteristic(faces: np.ndarray) -> int:
    """V - E + F."""
    f = np.asarray(faces, np.int64)
    e = np.unique(np.sort(half_edges(f), axis=1), axis=0)
    return len(np.unique(f)) - len(e) + len(f)


def is_closed_sphere(faces: np.ndarray) -> bool:
    """Closed, oriented, edge- and vertex-manifold, genus 0 and connected."""
    f = np.asarray(faces, np.int64)
    if not is_edge_manifold_oriented(f) or euler_characteristic(f) != 2:
        return False
    n = int(f.max()) + 1
    he = half_edges(f)
    ncomp, _ = connected_components(sp.coo_matrix((np.ones(len(he)), (he[:, 0], he[:, 1])), shape=(n, n)),
                                    directed=False)
    return ncomp == 1 and vertex_manifold(f)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas."""
    v = np.asarray(vertices, np.float64)[np.asarray(faces)]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
