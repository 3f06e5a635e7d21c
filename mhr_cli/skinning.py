"""Linear blend skinning with blendshapes and pose correctives, evaluated fast and exactly.

``SkinningPlan`` evaluates ``v = Σ_k w_k A_k (x0 + d)`` (the plain form is in the tests'
``tests/reference.py``) as two sparse products per frame, in float64:

    M_f  = W · A_f           blended 3×4 transform of every vertex (W: the (V, J) skin, 4 non-zeros a row)
    d_f  = Σ_b c_fb · B_b    the frame's rest offsets (varying blendshapes, correctives), sparse rows
    v_f  = M_f · [x0 + d_f; 1]

Everything that does not change between calls (the sparse skin, the offset blocks) is built once
per model. Each output value is a fixed-order sum (scipy's sparse kernels loop in storage order; no
BLAS), so a frame's vertices are the same bytes whatever the batch it is evaluated in and whatever the
thread count, and the float64 arithmetic leaves the float32 result within rounding of the equations.
Frames go through in blocks, so the memory beyond the output is bounded by the block size.

Where ``mhr_cli/_skin_kernel.c`` is built, each block's ``M_f`` and ``v_f`` are computed by it, fused
per vertex, with exactly these operations in this order (the same bytes, ``tests/test_skinning_kernel.py``);
``$MHR_NO_KERNEL`` forces the numpy path.
"""
from __future__ import annotations

import ctypes
import functools
import importlib.util
import os
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

DEFAULT_FRAME_BLOCK = 64  # frames whose rest offsets are computed together (memory: block × 3V floats a block)


NO_KERNEL_VARIABLE = "MHR_NO_KERNEL"  # set (non-empty): the numpy path even where the compiled kernel is built
_P = np.ctypeslib.ndpointer


@functools.lru_cache(maxsize=1)
def _compiled_kernel() -> ctypes._CFuncPtr | None:
    """The compiled ``mhr_skin_frames`` (``mhr_cli/_skin_kernel.c``), or None where it was not built."""
    try:
        spec = importlib.util.find_spec("mhr_cli._skin_kernel")
        fn = ctypes.CDLL(spec.origin).mhr_skin_frames if spec is not None and spec.origin else None
    except (ImportError, OSError, AttributeError):
        fn = None
    if fn is None:
        return None
    i64, f64 = ctypes.c_int64, _P(np.float64, flags="C_CONTIGUOUS")
    i64s = _P(np.int64, flags="C_CONTIGUOUS")
    fn.argtypes = [i64, i64, i64, i64s, i64s, f64, f64, i64, f64, f64, i64, ctypes.c_void_p, i64s, i64s,
                   ctypes.c_double, _P(np.float32, flags="C_CONTIGUOUS")]
    fn.restype = ctypes.c_int64
    return fn


def skinning_kernel() -> ctypes._CFuncPtr | None:
    """The compiled kernel evaluations use now: None where it is not built or ``$MHR_NO_KERNEL`` is set."""
    return None if os.environ.get(NO_KERNEL_VARIABLE) else _compiled_kernel()


@dataclass
class Chunk:
    """Vertices sharing a main joint, and the few joints that influence any of them."""

    vertices: np.ndarray  # (Vc,) int64
    joints: np.ndarray    # (m,) int64
    weights: np.ndarray   # (m, Vc) float32, dense weights of those joints


def build_chunks(skin_indices: np.ndarray, skin_weights: np.ndarray, max_vertices: int = 4096) -> list[Chunk]:
    """Group vertices by their heaviest joint, splitting groups larger than ``max_vertices``.

    The grouping writers use to split a skin per joint region; evaluation itself uses ``skin_matrix``.
    """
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


def skin_matrix(skin_indices: np.ndarray, skin_weights: np.ndarray, num_joints: int | None = None) -> sp.csr_matrix:
    """The skin as a sparse ``(V, J)`` float64 matrix: row v holds vertex v's non-zero weights, in slot order."""
    V, K = skin_indices.shape
    w = np.asarray(skin_weights, np.float64)
    keep = w > 0
    counts = keep.sum(axis=1)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    J = int(skin_indices.max()) + 1 if num_joints is None else int(num_joints)
    return sp.csr_matrix((w[keep], np.asarray(skin_indices)[keep].astype(np.int64), indptr), shape=(V, J))


class SkinningPlan:
    """Batched evaluation of rest offsets + LBS, precomputed once per model (see module docstring)."""

    def __init__(self, skin_indices: np.ndarray, skin_weights: np.ndarray,
                 offset_blocks: dict[str, sp.spmatrix], max_vertices: int = 4096):
        """``offset_blocks[name]`` is an ``(n, 3V)`` sparse matrix (rows: coefficients; columns: vertex, xyz),
        evaluated in its own dtype (float64 blendshapes; the correctives' float32 as MHR stores them).
        ``max_vertices`` is kept for ``build_chunks`` callers; the sparse path has no chunks."""
        self.num_vertices = skin_indices.shape[0]
        self.skin = skin_matrix(skin_indices, skin_weights)
        # the kernel's copy of the skin's CSR arrays (its width does not enter them)
        self._kernel_skin = (self.skin.indptr.astype(np.int64), self.skin.indices.astype(np.int64),
                             np.ascontiguousarray(self.skin.data, np.float64))
        self.max_vertices = max_vertices
        # CSR, transposed once: ``c @ B`` is then scipy's column-major kernel with a fixed summation order
        self.blocks = {name: sp.csr_matrix(m) for name, m in offset_blocks.items()}
        self._transposed: dict[str, sp.csr_matrix] = {}  # (3V, n) copies for one-frame calls, built on first use
        self.block_names = list(offset_blocks)

    def _skin_for(self, num_joints: int) -> sp.csr_matrix:
        """The skin with ``num_joints`` columns (the transforms' count; unused last joints have no weights)."""
        if self.skin.shape[1] != num_joints:
            self.skin = sp.csr_matrix((self.skin.data, self.skin.indices, self.skin.indptr),
                                      shape=(self.num_vertices, num_joints))
        return self.skin

    def prepare(self, num_joints: int) -> None:
        """Give the skin its width before threads evaluate blocks side by side (they then only read it;
        a one-frame transpose built by two threads at once is the same matrix either way)."""
        self._skin_for(num_joints)

    def _transpose(self, name: str) -> sp.csr_matrix:
        if name not in self._transposed:
            self._transposed[name] = sp.csr_matrix(self.blocks[name].T)  # column indices sorted: the same order
        return self._transposed[name]

    def offsets(self, coeffs: dict[str, np.ndarray]) -> np.ndarray | None:
        """Per-frame rest offsets ``(F, 3V)`` float64 (None when no block has coefficients)."""
        frames = max((np.asarray(c).shape[0] for c in coeffs.values() if c is not None), default=0)
        d = self._offsets_columns(coeffs, {}, frames)
        return None if d is None else d.T

    def _product(self, name: str, c: np.ndarray) -> np.ndarray:
        """``Bᵀ · c`` for coefficients ``c`` (F, n): ``(3V, F)`` in the block's dtype.

        Each output value is summed over the block's rows in storage order (k ascending) starting from
        zero, both by the CSC scatter (``Bᵀ`` as a view of the CSR block, faster for several frames) and
        by the CSR gather of the stored transpose (faster for one frame): the same bytes either way.
        """
        B = self.blocks[name]
        c = np.ascontiguousarray(np.asarray(c, B.dtype).T)  # (n, F)
        if c.shape[1] == 1:
            return self._transpose(name) @ c  # (3V, 1)
        return B.T @ c  # (3V, F)

    def shared_columns(self, shared: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The offsets of blocks whose coefficients ``(n,)`` every frame shares, ``(3V, 1)`` float64 each."""
        return {name: np.asarray(self._product(name, np.asarray(c).reshape(1, -1)), np.float64)
                for name, c in shared.items()}

    def _offset_terms(self, coeffs: dict[str, np.ndarray], shared: dict[str, np.ndarray]) -> list[np.ndarray]:
        """The offset blocks present, in their fixed order (identity, expression, correctives): ``(3V, F)``
        products of per-frame coefficients (``coeffs``, (F, n)) or ``(3V, 1)`` shared columns (``shared``)."""
        terms = []
        for name in self.blocks:
            if name in shared:
                terms.append(shared[name])
            elif coeffs.get(name) is not None:
                terms.append(self._product(name, coeffs[name]))
        return terms

    def _offsets_columns(self, coeffs: dict[str, np.ndarray], shared: dict[str, np.ndarray],
                         frames: int) -> np.ndarray | None:
        """The rest offsets of ``frames`` frames as ``(3V, F)`` float64 columns, the layout scipy's product returns.

        The blocks are added in their fixed order, starting from the first one present, whether a
        block's coefficients vary per frame or are shared: a frame's offsets are the same bytes
        whichever of its blocks happen to be shared by the batch it is evaluated in.
        """
        d = None
        for part in self._offset_terms(coeffs, shared):
            if d is None:
                d = np.array(np.broadcast_to(np.asarray(part, np.float64), (part.shape[0], frames)))
            else:
                d += part
        return d

    def evaluate(self, x0: np.ndarray, transforms: np.ndarray, coeffs: dict[str, np.ndarray],
                 frame_block: int = DEFAULT_FRAME_BLOCK, out: np.ndarray | None = None,
                 shared: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Posed vertices ``(F, V, 3)`` float32.

        ``x0`` (V, 3) is the rest shape shared by all frames; ``transforms`` (F, J, 3|4, 4)
        the skinning matrices world·bind⁻¹; ``coeffs[name]`` (F, n) the per-frame
        coefficients of each offset block given at construction (absent = zero); ``shared[name]``
        the columns (``shared_columns``) of blocks every frame shares instead; ``out`` an
        ``(F, V, 3)`` float32 array to write into.
        """
        return self.evaluate_checked(x0, transforms, coeffs, frame_block, out, shared)[0]

    def evaluate_checked(self, x0: np.ndarray, transforms: np.ndarray, coeffs: dict[str, np.ndarray],
                         frame_block: int = DEFAULT_FRAME_BLOCK, out: np.ndarray | None = None,
                         shared: dict[str, np.ndarray] | None = None,
                         limit: float = np.inf) -> tuple[np.ndarray, bool]:
        """``evaluate``, and whether every vertex coordinate is within ±``limit`` (NaN is not; the
        compiled kernel counts as it writes)."""
        F, J = transforms.shape[:2]
        V = self.num_vertices
        W = self._skin_for(J)
        out = np.empty((F, V, 3), np.float32) if out is None else out
        x0 = np.ascontiguousarray(x0, np.float64)
        kernel = skinning_kernel() if out.flags.c_contiguous else None
        finite = True
        for f0 in range(0, F, frame_block):
            f1 = min(F, f0 + frame_block)
            block = {k: v[f0:f1] for k, v in coeffs.items() if v is not None}
            if kernel is not None:
                terms = [np.ascontiguousarray(t) for t in self._offset_terms(block, shared or {})]
                finite &= self._kernel_block(kernel, x0, transforms[f0:f1], terms, out[f0:f1], limit)
            else:
                self._numpy_block(W, x0, transforms[f0:f1], self._offsets_columns(block, shared or {}, f1 - f0),
                                  out[f0:f1])
                with np.errstate(invalid="ignore"):
                    finite &= bool((np.abs(out[f0:f1]) <= limit).all())
        return out, finite

    def _kernel_block(self, kernel: ctypes._CFuncPtr, x0: np.ndarray, transforms: np.ndarray,
                      terms: list[np.ndarray], out: np.ndarray, limit: float = np.inf) -> bool:
        """One block through the compiled kernel (the numpy path's operations in its order, fused);
        True when every coordinate written is within ±``limit``."""
        F, J = transforms.shape[:2]
        indptr, indices, weights = self._kernel_skin
        T = np.ascontiguousarray(transforms, np.float64)
        scratch = np.empty((F, J, 4, 4))  # the kernel's column-major copy of the transforms
        data = (ctypes.c_void_p * max(1, len(terms)))(*[t.ctypes.data for t in terms])
        columns = np.array([t.shape[1] for t in terms] or [0], np.int64)
        f32 = np.array([t.dtype == np.float32 for t in terms] or [0], np.int64)
        bad = kernel(F, self.num_vertices, J, indptr, indices, weights, T, T.shape[2], scratch, x0,
                     len(terms), data, columns, f32, float(limit), out)
        if bad < 0:
            raise MemoryError("the skinning kernel could not allocate its tile buffer")
        return bad == 0

    def _numpy_block(self, W: sp.csr_matrix, x0: np.ndarray, transforms: np.ndarray, d: np.ndarray | None,
                     out: np.ndarray) -> None:
        """One block in numpy and scipy, a frame at a time: ``M = W · A`` then ``M · [x; 1]`` column by column."""
        F, J = transforms.shape[:2]
        V = self.num_vertices
        x = np.empty((V, 3))
        acc = np.empty((V, 3))
        tmp = np.empty((V, 3))
        A = np.empty((J, 3, 4))
        for f in range(F):
            A[...] = transforms[f, :, :3, :]
            M = (W @ A.reshape(J, 12)).reshape(V, 3, 4)
            if d is None:
                x[...] = x0
            else:
                np.add(x0, d[:, f].reshape(V, 3), out=x)
            np.copyto(acc, M[:, :, 3])
            for b in range(3):  # M · [x; 1], one column at a time (fixed order, no BLAS, no temporaries)
                np.multiply(M[:, :, b], x[:, b:b + 1], out=tmp)
                acc += tmp
            out[f] = acc
