"""A LOD1-sized stand-in model for benchmarks while the embedded default model is absent.

Built in memory (never saved) from the real reference data read in place: the real LOD1
rest mesh (``lod1_rest_face_mask.ply``: 18439 vertices, 36874 triangles) with the real
LOD6 rig, and LOD6's skin weights and 117 blendshapes carried to LOD1 by closest-point
barycentric transfer. Sizes and sparsity are therefore LOD1-like; the values are not
MHR's LOD1 values (and there are no UVs), so use it for timing and file size only.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np


def lod1_proxy(reference_dir: str | Path):  # noqa: ANN201
    """The proxy :class:`mhr_cli.model.Model` (lod field = 1)."""
    import trimesh

    from formats.mapping import build_mapping
    from mhr_cli.model import LodMesh, Model, load_model

    ref = Path(reference_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m6 = load_model(ref, lod=6)
    ply = trimesh.load(ref / "lod1_rest_face_mask.ply", process=False)
    v1 = np.asarray(ply.vertices, np.float64)
    f1 = np.asarray(ply.faces, np.int32)
    mesh6 = m6.mesh
    mapping, _ = build_mapping(mesh6.vertices, mesh6.faces, v1)
    corners = mesh6.faces[mapping.triangle_ids]                      # (V1, 3)
    b = mapping.baryc
    # blendshapes: barycentric transfer keeps the local support of each shape
    shapes6 = np.concatenate([mesh6.identity_shapes, mesh6.expression_shapes])
    shapes1 = np.einsum("nk,snkc->snc", b, shapes6[:, corners]).astype(np.float32)
    # skin: the three corners' influences, merged per joint, top 4 kept
    J = m6.skeleton.num_joints
    dense = np.zeros((len(v1), J))
    for k in range(3):
        for s in range(mesh6.skin_indices.shape[1]):
            np.add.at(dense, (np.arange(len(v1)), mesh6.skin_indices[corners[:, k], s]),
                      b[:, k] * mesh6.skin_weights[corners[:, k], s])
    top = np.argsort(-dense, axis=1, kind="stable")[:, :4]
    w = np.take_along_axis(dense, top, 1)
    w = np.maximum(w, 0)
    w /= w.sum(1, keepdims=True)
    mesh = LodMesh(lod=1, vertices=v1, faces=f1, skin_indices=top.astype(np.int32),
                   skin_weights=w.astype(np.float32), identity_shapes=shapes1[:45],
                   expression_shapes=shapes1[45:], identity_names=mesh6.identity_names,
                   expression_names=mesh6.expression_names)
    return Model(m6.definition, m6.skeleton, mesh, m6.bind_world, None,
                 {"proxy": "LOD1 mesh + LOD6 rig/shapes (reference data)"}, [])


def with_synthetic_correctives(model, reference_dir: str | Path, vertices_per_unit: int = 200,  # noqa: ANN001, ANN201
                               seed: int = 0):
    """``model`` with MHR's real corrective first layer (3000 hidden units, read in place) and a
    synthetic second layer: each unit moves a compact patch of ``vertices_per_unit`` vertices
    (the real second layer is not in the shared data). For measuring the cost of
    ``--bake-correctives`` only."""
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    from mhr_cli.model import Model
    from mhr_cli.skinning import Correctives

    with np.load(Path(reference_dir) / "corrective_activation.npz") as z:
        H, nfeat = z["posedirs_sparse_mask"].shape
        idx, w = z["0.sparse_indices"], z["0.sparse_weight"]
    first = sp.csr_matrix((w.astype(np.float32), (idx[0], idx[1])), shape=(H, nfeat))
    rng = np.random.default_rng(seed)
    verts = model.mesh.vertices
    tree = cKDTree(verts)
    centres = rng.integers(0, len(verts), H)
    _, patch = tree.query(verts[centres], k=vertices_per_unit)
    rows = np.repeat(np.arange(H), 3 * vertices_per_unit)
    cols = (3 * patch[:, :, None] + np.arange(3)).reshape(H, -1).ravel()
    vals = rng.normal(0, 0.2, rows.size).astype(np.float32)
    second = sp.csr_matrix((vals, (rows, cols)), shape=(H, 3 * len(verts)))
    return Model(model.definition, model.skeleton, model.mesh, model.bind_world, Correctives(first, second),
                 dict(model.sources), list(model.notes))
