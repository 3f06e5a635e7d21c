"""Skin weights by heat diffusion from the body parts (Baran & Popović's "bone heat").

Each vertex belongs to the body part (primitive) nearest to it; each part
belongs to a bone segment. For every segment we solve
``(L + A·H) w = A·H·p`` on the LOD1 surface (cotangent Laplacian ``L``, vertex
areas ``A``, ``H = 1/d²`` with ``d`` the distance to the vertex's own segment,
``p`` = 1 on that segment's vertices), which gives smooth, local weights that
sum to one. Limb segments are then shared by their twist joints with hat
functions along the bone, so twisting spreads along the limb instead of
collapsing one ring of vertices.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from mhr_cli.sample.implicit import Primitive, dominant_labels
from mhr_cli.sample.skeleton import SkeletonDesign


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """(L, vertex areas): L is the positive semi-definite cotangent Laplacian with weights clipped at 0."""
    V = len(vertices)
    f = np.asarray(faces, np.int64)
    p = vertices[f]
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = f[:, (k + 1) % 3], f[:, (k + 2) % 3], k
        u = p[:, (k + 1) % 3] - p[:, o]
        w = p[:, (k + 2) % 3] - p[:, o]
        cot = np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(np.cross(u, w), axis=1), 1e-12)
        c = 0.5 * np.clip(cot, 0.0, 20.0)
        rows += [i, j]
        cols += [j, i]
        vals += [c, c]
    W = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(V, V)).tocsr()
    L = sp.diags(np.asarray(W.sum(1)).ravel()) - W
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    A = np.zeros(V)
    for k in range(3):
        np.add.at(A, f[:, k], area / 3.0)
    return L.tocsc(), A


def segments(S: SkeletonDesign) -> dict[str, tuple[np.ndarray, np.ndarray, list[tuple[str, float]]]]:
    """Per body-part label: bone segment (a, b) and the joints sharing it, with their position along it."""
    P = S.position
    out: dict[str, tuple[np.ndarray, np.ndarray, list[tuple[str, float]]]] = {}

    def add(label: str, a: np.ndarray, b: np.ndarray, joints: list[tuple[str, float]] | None = None) -> None:
        out[label] = (a, b, joints or [(label, 0.0)])

    # The torso is one part shared by the pelvis and the vertebrae in horizontal bands
    # (knots at the middle of each vertebra's bone), which keeps bends and twists smooth.
    spine = ["root", "c_spine0", "c_spine1", "c_spine2", "c_spine3", "c_neck"]
    knots = [P("root")[1]] + [0.5 * (P(a)[1] + P(b)[1]) for a, b in zip(spine[1:-1], spine[2:])]
    out["torso"] = (P("root"), P("c_neck"), [(j, float(y)) for j, y in zip(spine[:-1], knots)])
    add("c_neck", P("c_neck"), P("c_head"), [("c_neck_twist0_proc", 0.0), ("c_neck_twist1_proc", 0.5), ("c_neck", 1.0)])
    add("c_head", P("c_head"), P("c_head_null"))
    add("c_jaw", P("c_jaw"), P("c_jaw_null"))
    for s in ("l", "r"):
        add(f"{s}_clavicle", P(f"{s}_clavicle"), P(f"{s}_uparm"))
        add(f"{s}_uparm", P(f"{s}_uparm"), P(f"{s}_lowarm"), [(f"{s}_uparm_twist{k}_proc", k / 4) for k in range(5)])
        add(f"{s}_lowarm", P(f"{s}_lowarm"), P(f"{s}_wrist"),
            [(f"{s}_lowarm", 0.0)] + [(f"{s}_lowarm_twist{k}_proc", k / 5) for k in range(1, 5)]
            + [(f"{s}_wrist_twist", 1.0)])
        add(f"{s}_wrist", P(f"{s}_wrist"), P(f"{s}_middle1"))
        for f in ("index", "middle", "ring", "pinky"):
            add(f"{s}_{f}1", P(f"{s}_{f}1"), P(f"{s}_{f}2"))
            add(f"{s}_{f}2", P(f"{s}_{f}2"), P(f"{s}_{f}3"))
            add(f"{s}_{f}3", P(f"{s}_{f}3"), P(f"{s}_{f}_null"))
        for k in range(4):
            add(f"{s}_thumb{k}", P(f"{s}_thumb{k}"), P(f"{s}_thumb{k + 1}" if k < 3 else f"{s}_thumb_null"))
        add(f"{s}_upleg", P(f"{s}_upleg"), P(f"{s}_lowleg"), [(f"{s}_upleg_twist{k}_proc", k / 4) for k in range(5)])
        add(f"{s}_lowleg", P(f"{s}_lowleg"), P(f"{s}_foot"),
            [(f"{s}_lowleg", 0.0)] + [(f"{s}_lowleg_twist{k}_proc", k / 5) for k in range(1, 5)]
            + [(f"{s}_foot", 1.0)])
        add(f"{s}_talocrural", P(f"{s}_talocrural"), P(f"{s}_subtalar"))
        add(f"{s}_transversetarsal", P(f"{s}_subtalar"), P(f"{s}_ball"))
        add(f"{s}_ball", P(f"{s}_ball"), P(f"{s}_ball") + 4.0 * (P(f"{s}_ball") - P(f"{s}_transversetarsal"))
            / np.linalg.norm(P(f"{s}_ball") - P(f"{s}_transversetarsal")))
        add(f"{s}_eye", P(f"{s}_eye"), P(f"{s}_eye_null"))
    return out


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1), t


def heat_weights(vertices: np.ndarray, faces: np.ndarray, prims: list[Primitive], S: SkeletonDesign
                 ) -> np.ndarray:
    """Dense skin weights ``(V, J)`` (rows sum to 1) on the LOD1 surface."""
    segs = segments(S)
    torso = {"root", "c_spine0", "c_spine1", "c_spine2", "c_spine3"}
    labels = ["torso" if x in torso else x for x in dominant_labels(vertices, prims)]
    names = sorted(segs)
    col = {n: i for i, n in enumerate(names)}
    lab = np.array([col[x] for x in labels])
    V = len(vertices)
    d = np.empty(V)
    for n, i in col.items():
        sel = lab == i
        if sel.any():
            a, b, _ = segs[n]
            d[sel] = _segment_distance(vertices[sel], a, b)[0]
    L, A = cotangent_laplacian(vertices, faces)
    H = A / np.maximum(d, 0.3) ** 2
    lu = splu((L + sp.diags(H)).tocsc())
    rhs = np.zeros((V, len(names)))
    rhs[np.arange(V), lab] = H
    seg_w = np.clip(lu.solve(rhs), 0.0, None)
    # Share limb segments among their twist joints (hat functions along the bone).
    W = np.zeros((V, S.positions.shape[0]))
    for n, i in col.items():
        a, b, joints = segs[n]
        if len(joints) == 1:
            W[:, S.index(joints[0][0])] += seg_w[:, i]
            continue
        t = vertices[:, 1] if n == "torso" else _segment_distance(vertices, a, b)[1]
        knots = np.array([tk for _, tk in joints])
        for k, (jn, _) in enumerate(joints):
            hat = np.interp(t, knots, np.eye(len(knots))[k])
            W[:, S.index(jn)] += seg_w[:, i] * hat
    return W / W.sum(1, keepdims=True)


def sparsify(W: np.ndarray, max_influences: int, min_weight: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Dense weights → (indices, weights) ``(V, K)``, at most ``K`` influences, rows summing to 1.

    Instead of cutting at the K-th weight (which jumps where the K-th and (K+1)-th
    joints swap rank and folds the skin there), every weight is lowered by the
    (K+1)-th largest one (and by ``min_weight``): the result is continuous over
    the surface.
    """
    K = max_influences
    order = np.argsort(-W, axis=1, kind="stable")
    srt = np.take_along_axis(W, order, 1)
    thr = np.maximum(srt[:, K] if W.shape[1] > K else 0.0, min_weight)
    w = np.maximum(srt[:, :K] - thr[:, None], 0.0)
    w[:, 0] = np.maximum(w[:, 0], 1e-6)
    w /= w.sum(1, keepdims=True)
    idx = order[:, :K]
    # Unused slots point at the vertex's main joint with weight 0 (heaviest first).
    idx = np.where(w > 0, idx, idx[:, :1])
    return idx.astype(np.int32), w.astype(np.float32)
