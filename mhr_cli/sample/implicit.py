"""Implicit surfaces: primitives with approximate signed distances, smooth CSG, sparse meshing.

A body is an ordered list of primitives, each merged into the field with a
smooth union (or removed with a smooth subtraction) of blend radius ``k``.
``mesh_field`` meshes the zero level set with marching tetrahedra on a grid
evaluated only in blocks near the surface; tetrahedra (Kuhn split of each
cube along its main diagonal) are consistent across cubes, so the result is
closed and manifold by construction, with outward-facing triangles.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Primitive:
    """One shape: ``kind`` in capsule | ellipsoid | roundbox; ``op`` union | subtract."""

    kind: str
    params: tuple            # kind-specific numbers (see ``distance``)
    label: str               # joint that owns this part of the body (for skinning)
    k: float = 0.0           # blend radius (cm)
    op: str = "union"

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box containing the primitive's surface."""
        if self.kind == "capsule":
            a, b, ra, rb = self.params
            r = max(ra, rb)
            return np.minimum(a, b) - r, np.maximum(a, b) + r
        if self.kind == "ellipsoid":
            c, radii, R = self.params
            ext = np.abs(R) @ np.asarray(radii)
            return c - ext, c + ext
        c, half, R, _ = self.params
        ext = np.abs(R) @ np.asarray(half)
        return c - ext, c + ext

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Approximate signed distance (negative inside) at points ``(N, 3)``."""
        if self.kind == "capsule":
            a, b, ra, rb = self.params
            ab = b - a
            t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
            return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - (ra + t * (rb - ra))
        if self.kind == "ellipsoid":
            c, radii, R = self.params
            q = (p - c) @ R / np.asarray(radii)
            k0 = np.linalg.norm(q, axis=1)
            k1 = np.linalg.norm(q / np.asarray(radii), axis=1)
            return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)
        c, half, R, rad = self.params
        q = np.abs((p - c) @ R) - (np.asarray(half) - rad)
        return (np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)) - rad


def capsule(a, b, ra: float, rb: float, label: str, k: float = 0.0, op: str = "union") -> Primitive:
    """Round cone from ``a`` (radius ``ra``) to ``b`` (radius ``rb``)."""
    return Primitive("capsule", (np.asarray(a, float), np.asarray(b, float), float(ra), float(rb)), label, k, op)


def ellipsoid(center, radii, label: str, k: float = 0.0, R: np.ndarray | None = None, op: str = "union") -> Primitive:
    """Ellipsoid with semi-axes ``radii`` along the columns of ``R`` (world axes by default)."""
    R = np.eye(3) if R is None else np.asarray(R, float)
    return Primitive("ellipsoid", (np.asarray(center, float), tuple(float(r) for r in radii), R), label, k, op)


def roundbox(center, half, R: np.ndarray, radius: float, label: str, k: float = 0.0) -> Primitive:
    """Box with rounded edges, half extents ``half`` along the columns of ``R``."""
    return Primitive("roundbox", (np.asarray(center, float), tuple(float(h) for h in half), np.asarray(R, float),
                                  float(radius)), label, k)


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (exactly ``min`` where |a - b| >= k)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def smooth_max(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum."""
    return -smooth_min(-a, -b, k)


FAR = 1e6


def _reach(p: Primitive) -> tuple[np.ndarray, np.ndarray]:
    """The box outside which a primitive cannot change the zero set (bounds + 2k + 1 cm)."""
    lo, hi = p.bounds()
    m = 2.0 * p.k + 1.0
    return lo - m, hi + m


def field(points: np.ndarray, prims: list[Primitive]) -> np.ndarray:
    """The combined field at ``points (N, 3)``.

    Each primitive only acts inside its reach box (elsewhere it is ``FAR`` and a
    no-op), so a point's value depends on the point alone, never on which other
    points are evaluated with it: neighbouring mesh blocks agree exactly.
    """
    f = np.full(len(points), np.inf)
    for pr in prims:
        lo, hi = _reach(pr)
        inside = np.all((points >= lo) & (points <= hi), axis=1)
        if not inside.any():
            continue
        d = np.full(len(points), FAR)
        d[inside] = pr.distance(points[inside])
        f = smooth_min(f, d, pr.k) if pr.op == "union" else smooth_max(f, -d, pr.k)
    return f


def field_gradient(points: np.ndarray, prims: list[Primitive], eps: float = 1e-3) -> np.ndarray:
    """Central-difference gradient of :func:`field`."""
    g = np.zeros_like(points)
    for a in range(3):
        e = np.zeros(3)
        e[a] = eps
        g[:, a] = (field(points + e, prims) - field(points - e, prims)) / (2 * eps)
    return g


def dominant_labels(points: np.ndarray, prims: list[Primitive]) -> list[str]:
    """For each point, the label of the union primitive nearest to it."""
    unions = [p for p in prims if p.op == "union"]
    D = np.stack([p.distance(points) for p in unions], axis=1)
    return [unions[i].label for i in np.argmin(D, axis=1)]


# Kuhn split of the unit cube into 6 tetrahedra sharing the diagonal (0,0,0)-(1,1,1).
def _kuhn_tets() -> np.ndarray:
    import itertools

    tets = []
    for perm in itertools.permutations(range(3)):
        v = np.zeros(3, int)
        corners = [v.copy()]
        for axis in perm:
            v[axis] += 1
            corners.append(v.copy())
        tets.append(corners)
    return np.array(tets)  # (6, 4, 3)


_TETS = _kuhn_tets()


def _mixed_cubes(values: np.ndarray) -> np.ndarray:
    """Local indices ``(N, 3)`` of the cubes of a block of grid values whose corners change sign."""
    n = np.array(values.shape) - 1
    inside = values < 0
    c = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, 3)
    corner_in = np.stack([inside[c[:, 0] + dx, c[:, 1] + dy, c[:, 2] + dz]
                          for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)], 1)
    mixed = corner_in.any(1) & ~corner_in.all(1)
    return c[mixed]


def _tetrahedra(values: np.ndarray, c: np.ndarray, origin_idx: np.ndarray, dims: np.ndarray, h: float,
                grid_origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tetrahedra of cubes ``c``: their corner values ``(Nt, 4)``, global linear grid indices
    ``(Nt, 4)`` and positions ``(Nt, 4, 3)``."""
    # Tetrahedra of those cubes: (Nc*6, 4, 3) local grid indices.
    tv = (c[:, None, None, :] + _TETS[None]).reshape(-1, 4, 3)
    val = values[tv[..., 0], tv[..., 1], tv[..., 2]]  # (Nt, 4)
    gidx = tv + origin_idx  # global grid indices
    lin = (gidx[..., 0] * dims[1] + gidx[..., 1]) * dims[2] + gidx[..., 2]  # (Nt, 4)
    return val, lin, grid_origin + gidx * h


def _march_block(values: np.ndarray, origin_idx: np.ndarray, dims: np.ndarray, h: float, grid_origin: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marching tetrahedra in one block of grid values ``(n+1, n+1, n+1)``.

    Returns triangles as global edge keys ``(T, 3)`` (int64), the key's position per
    triangle corner ``(T, 3, 3)``, and nothing else: vertices are merged by key later.
    """
    c = _mixed_cubes(values)
    if len(c) == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3, 3))
    val, lin, pos = _tetrahedra(values, c, origin_idx, dims, h, grid_origin)
    ins = val < 0
    cnt = ins.sum(1)
    tris_key, tris_pos = [], []

    def edge(t, i, j):
        a, b = lin[t, i], lin[t, j]
        key = np.minimum(a, b) * (dims.prod()) + np.maximum(a, b)
        fa, fb = val[t, i], val[t, j]
        s = (fa / (fa - fb))[:, None]
        return key, pos[t, i] + s * (pos[t, j] - pos[t, i])

    def emit(t, e_list, pin, pout):
        keys, ps = zip(*[edge(t, i, j) for i, j in e_list])
        K = np.stack(keys, 1)
        X = np.stack(ps, 1)
        nrm = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
        flip = np.einsum("ij,ij->i", nrm, pout - pin) < 0
        K[flip] = K[flip][:, [0, 2, 1]]
        X[flip] = X[flip][:, [0, 2, 1]]
        tris_key.append(K)
        tris_pos.append(X)

    # One vertex isolated (1 inside or 3 inside): one triangle on its three edges.
    for k_in in (1, 3):
        sel = np.flatnonzero(cnt == k_in)
        if len(sel) == 0:
            continue
        lone = np.argmax(ins[sel] if k_in == 1 else ~ins[sel], axis=1)
        for v in range(4):
            t = sel[lone == v]
            if len(t) == 0:
                continue
            others = [o for o in range(4) if o != v]
            pin = pos[t, v] if k_in == 1 else pos[t, others[0]]
            pout = pos[t, others[0]] if k_in == 1 else pos[t, v]
            emit(t, [(v, others[0]), (v, others[1]), (v, others[2])], pin, pout)
    # Two inside: a quad on the four crossing edges, split in two triangles.
    sel = np.flatnonzero(cnt == 2)
    if len(sel):
        order = np.argsort(~ins[sel], axis=1, kind="stable")  # inside vertices first
        for combo in {tuple(r) for r in order.tolist()}:
            t = sel[np.all(order == np.array(combo), axis=1)]
            a, b, cc, d = combo  # a, b inside; cc, d outside
            quad = [(a, cc), (a, d), (b, d), (b, cc)]
            emit(t, [quad[0], quad[1], quad[2]], pos[t, a], pos[t, cc])
            emit(t, [quad[0], quad[2], quad[3]], pos[t, a], pos[t, cc])
    return np.concatenate(tris_key), np.concatenate(tris_pos)


def mesh_field(prims: list[Primitive], h: float, block: int = 16
               ) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the zero level set of the primitives' field; returns (vertices, faces) of the largest component."""
    lo = np.min([p.bounds()[0] for p in prims if p.op == "union"], axis=0) - 2.0
    hi = np.max([p.bounds()[1] for p in prims if p.op == "union"], axis=0) + 2.0
    nblocks = np.ceil((hi - lo) / (h * block)).astype(int)
    dims = nblocks * block + 1
    bounds = [_reach(p) for p in prims]
    # Blocks near the surface: a sign change among the block's corners, or a corner closer
    # than the block diagonal (the approximate distances are not exact, so be generous).
    cg = np.stack(np.meshgrid(*[np.arange(m + 1) for m in nblocks], indexing="ij"), -1).reshape(-1, 3)
    fc = field(lo + cg * block * h, prims).reshape(tuple(nblocks + 1))
    near = np.abs(fc) < 1.5 * np.sqrt(3) * block * h
    neg = fc < 0
    act = np.zeros(tuple(nblocks), bool)
    anyneg = np.zeros(tuple(nblocks), bool)
    allneg = np.ones(tuple(nblocks), bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                sl = (slice(dx, dx + nblocks[0]), slice(dy, dy + nblocks[1]), slice(dz, dz + nblocks[2]))
                act |= near[sl]
                anyneg |= neg[sl]
                allneg &= neg[sl]
    act |= anyneg & ~allneg
    active = np.argwhere(act)
    keys_all, pos_all = [], []
    g = np.arange(block + 1) * h
    for b in active:
        o = lo + b * block * h
        blo, bhi = o - 1e-9, o + block * h
        sub = [p for p, (l, u) in zip(prims, bounds) if np.all(l <= bhi) and np.all(u >= blo)]
        if not any(p.op == "union" for p in sub):
            continue
        pts = np.stack(np.meshgrid(o[0] + g, o[1] + g, o[2] + g, indexing="ij"), -1).reshape(-1, 3)
        vals = field(pts, sub).reshape(block + 1, block + 1, block + 1)
        vals[vals == 0] = 1e-9  # no vertex exactly on a grid point
        K, X = _march_block(vals, b * block, dims, h, lo)
        if len(K):
            keys_all.append(K)
            pos_all.append(X)
    K = np.concatenate(keys_all)
    X = np.concatenate(pos_all)
    _, first, inv = np.unique(K.ravel(), return_index=True, return_inverse=True)
    verts = X.reshape(-1, 3)[first]
    faces = inv.reshape(-1, 3)
    return largest_component(verts, faces)


def largest_component(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected component with the most faces; drop unused vertices."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    V = len(verts)
    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    adj = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(V, V))
    _, lab = connected_components(adj, directed=False)
    main = np.bincount(lab[faces[:, 0]]).argmax()
    keep = lab[faces[:, 0]] == main
    faces = faces[keep]
    used = np.unique(faces)
    remap = np.full(V, -1, np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]
