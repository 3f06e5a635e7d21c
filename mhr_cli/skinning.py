"""Linear blend skinning with blendshapes and pose correctives, evaluated fast.

``SkinningPlan`` evaluates ``v = Σ_k w_k A_k (x0 + d)`` (the plain form is in the tests'
``tests/reference.py``) fast: vertices are grouped by their main joint, so each group depends on a
handful of joints and skinning becomes a few small dense matrix products
(BLAS) per group instead of per-vertex gathers; the per-frame rest offsets
(varying blendshapes, correctives) enter through the blended rotation only,
since LBS is linear in the rest position:

    v' = Σ_k w_k A_k (x0 + d) = LBS(x0) + (Σ_k w_k R_k) d
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp


@dataclass
class Chunk:
    """Vertices sharing a main joint, and the few joints that influence any of them."""

    vertices: np.ndarray  # (Vc,) int64
    joints: np.ndarray    # (m,) int64
    weights: np.ndarray   # (m, Vc) float32, dense weights of those joints
    offsets: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    # offsets[name] = (columns of that block's coefficient matrix, dense (n, 3·Vc) matrix)


def build_chunks(skin_indices: np.ndarray, skin_weights: np.ndarray, max_vertices: int = 4096) -> list[Chunk]:
    """Group vertices by their heaviest joint, splitting groups larger than ``max_vertices``."""
    V, K = skin_indices.shape
    main = skin_indices[np.arange(V), np.argmax(skin_weights, axis=1)]
    order = np.argsort(main, kind="stable")
    bounds = np.flatnonzero(np.diff(main[order])) + 1
    chunks = []
    for group in np.split(order, bounds):
        for start in range(0, len(group), max_vertices):
            vid = group[start:start + max_vertices]
            ji = skin_indices[vid]
            wi = skin_weights[vid]
            joints = np.unique(ji[wi > 0])
            local = np.minimum(np.searchsorted(joints, ji), len(joints) - 1)  # padded slots have weight 0
            dense = np.zeros((len(joints), len(vid)), np.float32)
            rows = np.repeat(np.arange(len(vid)), K)
            np.add.at(dense, (local.ravel(), rows), np.where(wi > 0, wi, 0).ravel())
            chunks.append(Chunk(vid.astype(np.int64), joints.astype(np.int64), dense))
    return chunks


def _block_columns(chunk: Chunk, matrix: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray] | None:
    """The rows of a (n, 3V) offset matrix that touch a chunk, as a dense (n_c, 3·Vc) block laid out (xyz, vertex)."""
    cols = (3 * chunk.vertices[None, :] + np.arange(3)[:, None]).ravel()  # (xyz, vertex) order
    sub = matrix[:, cols]
    sub.eliminate_zeros()
    used = np.flatnonzero(np.diff(sub.tocsr().indptr))
    if used.size == 0:
        return None
    return used, np.asarray(sub[used].todense(), dtype=np.float32)


class SkinningPlan:
    """Fast batched evaluation of rest offsets + LBS over vertex chunks (see module docstring)."""

    def __init__(self, skin_indices: np.ndarray, skin_weights: np.ndarray,
                 offset_blocks: dict[str, sp.spmatrix], max_vertices: int = 4096):
        self.num_vertices = skin_indices.shape[0]
        self.chunks = build_chunks(skin_indices, skin_weights, max_vertices)
        # Chunks are computed into contiguous ranges of a permuted vertex order (slice writes),
        # then put back in mesh order with one gather per frame block: cheaper than scattering.
        sizes = [len(c.vertices) for c in self.chunks]
        self._starts = np.concatenate([[0], np.cumsum(sizes)])
        self._inverse = np.argsort(np.concatenate([c.vertices for c in self.chunks]))
        self.block_names = list(offset_blocks)
        for name, m in offset_blocks.items():
            csc = sp.csc_matrix(m, dtype=np.float32)
            for c in self.chunks:
                blk = _block_columns(c, csc)
                if blk is not None:
                    c.offsets[name] = blk

    def evaluate(self, x0: np.ndarray, transforms: np.ndarray, coeffs: dict[str, np.ndarray],
                 frame_block: int = 256) -> np.ndarray:
        """Posed vertices ``(F, V, 3)`` float32.

        ``x0`` (V, 3) is the rest shape shared by all frames; ``transforms`` (F, J, 3|4, 4)
        the skinning matrices world·bind⁻¹; ``coeffs[name]`` (F, n) the per-frame
        coefficients of each offset block given at construction (absent = zero).
        """
        F = transforms.shape[0]
        out = np.empty((F, self.num_vertices, 3), np.float32)
        block = np.empty((min(F, frame_block), self.num_vertices, 3), np.float32)
        xh = np.concatenate([x0, np.ones((len(x0), 1))], axis=1).astype(np.float32).T  # (4, V)
        A_all = np.ascontiguousarray(transforms[:, :, :3, :], dtype=np.float32)
        for f0 in range(0, F, frame_block):
            f1 = min(F, f0 + frame_block)
            A = A_all[f0:f1]
            Fb = f1 - f0
            blocks = {k: v[f0:f1].astype(np.float32) for k, v in coeffs.items() if v is not None}
            for i, c in enumerate(self.chunks):
                m, Vc = c.weights.shape
                Ac = A[:, c.joints]  # (Fb, m, 3, 4)
                B = (c.weights[:, None, :] * xh[None, :, c.vertices]).reshape(4 * m, Vc)
                res = (Ac.transpose(0, 2, 1, 3).reshape(Fb * 3, 4 * m) @ B).reshape(Fb, 3, Vc)
                d = None
                for name, (cols, D) in c.offsets.items():
                    X = blocks.get(name)
                    if X is None:
                        continue
                    part = X[:, cols] @ D
                    d = part if d is None else d + part
                if d is not None:
                    d = d.reshape(Fb, 3, Vc)
                    Rb = (Ac[..., :3].transpose(0, 2, 3, 1).reshape(Fb * 9, m) @ c.weights).reshape(Fb, 3, 3, Vc)
                    res += np.einsum("fiav,fav->fiv", Rb, d)
                block[:Fb, self._starts[i]:self._starts[i + 1]] = res.transpose(0, 2, 1)
            np.take(block[:Fb], self._inverse, axis=1, out=out[f0:f1])
        return out
