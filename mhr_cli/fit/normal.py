"""Block-sparse normal equations: ``JᵀWJ`` and ``JᵀWr`` without the dense Jacobian.

The rows of ``J = ∂v/∂x[free]`` belonging to vertex i are nonzero only in the
columns of the parameters that drive the joints i is skinned to and their
ancestors, and of the identity and expression blendshapes that move i (they are
local): on MHR's LOD6 a vertex sees about a sixth of the columns. Vertices are clustered into groups
g whose column sets C_g are the unions of their members' patterns; each group's
block J_g (3 n_g × |C_g|) is filled directly from the joint-channel Jacobian,
and with S_g selecting the group's columns

    H = Σ_g S_gᵀ (J_gᵀ W_g J_g) S_g,      g = Σ_g S_gᵀ J_gᵀ W_g r_g.

This is exact (only structural zeros are left out). The clustering minimises
an estimate of the work, Σ_g (3 n_g |C_g|² + overhead): patterns are taken
largest first, each joining the group it enlarges least when that is cheaper
than starting a new group.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

# Cost of one more group (slicing, products, scattering) in multiply-adds of the products: the
# Python and BLAS call overhead, measured on the real LOD6 and the default LOD1 (10-60 groups).
GROUP_OVERHEAD = 1e5


def _unique_rows(pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of a boolean matrix (in order of first appearance) and each row's index among them."""
    packed = np.packbits(pattern, axis=1)
    keys = packed.view(np.dtype((np.void, packed.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")          # deterministic, independent of byte order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return pattern[first[order]], rank[inverse.ravel()]


def cluster_patterns(patterns: np.ndarray, counts: np.ndarray,
                     overhead: float = GROUP_OVERHEAD) -> tuple[np.ndarray, np.ndarray]:
    """Group column patterns ``(G, n)`` (with ``counts`` vertices each) to make Σ 3·n_g·|C_g|² + overhead small.

    Returns the groups' column masks ``(K, n)`` and each pattern's group ``(G,)``.
    """
    sizes = patterns.sum(1).astype(np.float64)
    P = patterns.astype(np.float64)
    masks = np.zeros_like(P)                  # 0/1, so |C_g ∪ p| = |C_g| + |p| − C_g·p
    width = np.zeros(len(patterns))           # |C_g| and n_g of the groups so far
    members = np.zeros(len(patterns))
    group = np.empty(len(patterns), np.int64)
    K = 0
    for i in np.argsort(-sizes, kind="stable"):
        p, m = P[i], float(counts[i])
        union = width[:K] + sizes[i] - masks[:K] @ p
        extra = 3.0 * (members[:K] + m) * union ** 2 - 3.0 * members[:K] * width[:K] ** 2
        k = int(np.argmin(extra)) if K else -1
        if k < 0 or extra[k] >= 3.0 * m * sizes[i] ** 2 + overhead:   # cheaper on its own
            k, K = K, K + 1
        np.maximum(masks[k], p, out=masks[k])
        members[k] += m
        width[k] = masks[k].sum()
        group[i] = k
    return masks[:K] > 0, group


@dataclass(frozen=True)
class _Group:
    start: int            # the group's block in the packed buffer: [start, start + 3·n·width)
    width: int            # |C_g|
    rows3: np.ndarray     # the group's rows of J (vertex-major, xyz), (3 n,)
    cols: np.ndarray      # C_g, positions among the free variables (ascending)
    h_flat: np.ndarray    # where J_gᵀJ_g lands in H, raveled: cols[a]·n + cols[b]


class BlockLayout:
    """Where each nonzero of ``∂v/∂x[free]`` lives in the packed per-group blocks, for one rig and free set.

    ``fill`` writes the weighted blocks √W·J_g from one evaluation; ``products`` forms H and g.
    """

    def __init__(self, rig, free: np.ndarray) -> None:  # noqa: ANN001  (a FitForward)
        free = np.asarray(free, np.int64)
        n = self.n = len(free)
        col = np.full(rig.N, -1)
        col[free] = np.arange(n)
        tp, tc, tcoef, tvert, tcol = rig.pose_terms(col)
        id_cols, ex_cols = col[rig.identity_indices], col[rig.expression_indices]
        self.id_shapes, self.ex_shapes = np.flatnonzero(id_cols >= 0), np.flatnonzero(ex_cols >= 0)
        id_cols, ex_cols = id_cols[self.id_shapes], ex_cols[self.ex_shapes]
        # structural pattern of each vertex's rows: its pose terms and the shapes that move it (each identity
        # and expression blendshape is local: on MHR's LOD6 a vertex has a third of the identity shapes)
        self.expr_rows = rig.expr_rows
        id_nz = (np.abs(rig.id_shapes3[self.id_shapes]).sum(2) > 0).T                   # (V, free identity)
        ex_nz = (np.abs(rig.ex_shapes3[self.ex_shapes][:, self.expr_rows]).sum(2) > 0).T  # (face, free expr.)
        pattern = np.zeros((rig.V, n), bool)
        pattern[tvert, tcol] = True
        pattern[:, id_cols] = id_nz
        pattern[np.ix_(self.expr_rows, ex_cols)] = ex_nz
        where, width = self._pack(pattern)
        # pose terms: coef · ∂v/∂(channel of the pair)[xyz] lands at where[vertex, column] + xyz · width; as
        # one sparse (packed, channel values) matrix applied to the derivatives the terms use
        base = where[tvert, tcol]
        combos, which = np.unique(tp * 7 + tc, return_inverse=True)
        self.channels, rows = rig.channel_set(combos // 7, combos % 7)
        self.pose_fill = sp.csr_matrix(
            (np.tile(tcoef, 3), (np.concatenate([base + a * width[tvert] for a in range(3)]),
                                 np.concatenate([3 * rows[which] + a for a in range(3)]))),
            shape=(self.size, 3 * len(combos))) if len(tp) else None
        # identity and expression: the per-vertex products L_i · B_i (shapes laid out (vertex, xyz, shape)),
        # of which the nonzeros go to their packed positions
        self.id_b = np.ascontiguousarray(rig.id_shapes3[self.id_shapes].transpose(1, 2, 0))
        self.ex_b = np.ascontiguousarray(rig.ex_shapes3[self.ex_shapes][:, self.expr_rows].transpose(1, 2, 0))
        self.id_dst, self.id_src = self._shape_positions(where, width, np.arange(rig.V), id_cols, id_nz)
        self.ex_dst, self.ex_src = self._shape_positions(where, width, self.expr_rows, ex_cols, ex_nz)

    def _pack(self, pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cluster the vertices and lay their blocks out one after another, each (vertices × 3, columns).

        Sets ``groups`` and ``size``; returns the packed position of (vertex, column, x) for every
        structural nonzero (−1 elsewhere; y and z follow at + width, + 2·width) and each vertex's width.
        """
        V, n = pattern.shape
        unique, which = _unique_rows(pattern)
        masks, of_pattern = cluster_patterns(unique, np.bincount(which, minlength=len(unique)))
        vgroup = of_pattern[which]
        where, width = np.full((V, n), -1, np.int64), np.zeros(V, np.int64)
        self.groups, start = [], 0
        for k, mask in enumerate(masks):
            verts, cols = np.flatnonzero(vgroup == k), np.flatnonzero(mask)
            w = len(cols)
            if w == 0:  # vertices no free variable moves
                continue
            where[np.ix_(verts, cols)] = start + np.arange(len(verts))[:, None] * 3 * w + np.arange(w)[None]
            width[verts] = w
            self.groups.append(_Group(start, w, (3 * verts[:, None] + np.arange(3)).ravel(), cols,
                                      (cols[:, None] * n + cols[None]).ravel()))
            start += 3 * len(verts) * w
        self.size = start
        return where, width

    @staticmethod
    def _shape_positions(where: np.ndarray, width: np.ndarray, verts: np.ndarray, cols: np.ndarray,
                         nonzero: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For the nonzero (vertex, shape) entries of a (len(verts), 3, len(cols)) product: their packed
        positions and their indices in the raveled product."""
        v, k = np.nonzero(nonzero)
        base = where[verts[v], cols[k]]
        xyz = np.arange(3)[:, None]
        dst = base[None] + xyz * width[verts[v]][None]
        src = (v[None] * 3 + xyz) * len(cols) + k[None]
        return dst.ravel(), src.ravel()

    @property
    def flops(self) -> float:
        """Multiply-adds of the products (for the benchmark; the dense equivalent is 3·V·n²)."""
        return float(sum(len(g.rows3) * g.width ** 2 for g in self.groups))

    def fill(self, rig, c: dict, sw: np.ndarray) -> np.ndarray:  # noqa: ANN001
        """The packed blocks of ``√W·J`` at evaluation ``c`` (``sw``: √weight per vertex)."""
        if self.pose_fill is not None:
            packed = self.pose_fill @ rig.channel_values(c, self.channels, sw).ravel()
        else:
            packed = np.zeros(self.size)
        if len(self.id_shapes) or len(self.ex_shapes):
            L = rig.blended_linear(c) * sw[:, None, None]               # √w_i Σ_k w_ik A_k[:3,:3]
            if len(self.id_shapes):
                packed[self.id_dst] = np.take(np.matmul(L, self.id_b), self.id_src)
            if len(self.ex_shapes):
                packed[self.ex_dst] = np.take(np.matmul(L[self.expr_rows], self.ex_b), self.ex_src)
        return packed

    def products(self, packed: np.ndarray, rw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H = Σ_g J_gᵀJ_g`` and ``g = Σ_g J_gᵀ r_g`` from the (weighted) blocks and residuals ``rw`` (3V,)."""
        n = self.n
        H, g = np.zeros(n * n), np.zeros(n)
        for grp in self.groups:  # a group's columns are distinct, so fancy += accumulates correctly
            B = packed[grp.start:grp.start + len(grp.rows3) * grp.width].reshape(-1, grp.width)
            H[grp.h_flat] += (B.T @ B).ravel()
            g[grp.cols] += B.T @ rw[grp.rows3]
        return H.reshape(n, n), g
