"""Skinning, blendshapes and correctives: the fast plan against the reference equations."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from mhr_cli.rotations import euler_xyz_to_matrix
from mhr_cli.correctives import Correctives, pose_features
from mhr_cli.skinning import SkinningPlan, build_chunks
from tests.reference import blend_shapes, corrective_offsets, linear_blend_skinning


def random_rig(V=300, J=12, K=4, seed=0):
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.choice(J, K, replace=False) for _ in range(V)]).astype(np.int32)
    w = rng.random((V, K)) ** 3
    w[:, K // 2:] *= rng.random((V, 1)) < 0.5  # some vertices with fewer influences
    w = (w / w.sum(1, keepdims=True)).astype(np.float32)
    order = np.argsort(-w, axis=1)
    return rng, np.take_along_axis(idx, order, 1), np.take_along_axis(w, order, 1)


def random_transforms(rng, F, J):
    T = np.zeros((F, J, 4, 4))
    T[..., :3, :3] = euler_xyz_to_matrix(rng.uniform(-2, 2, (F, J, 3))) * rng.uniform(0.7, 1.3, (F, J, 1, 1))
    T[..., :3, 3] = rng.normal(0, 20, (F, J, 3))
    T[..., 3, 3] = 1
    return T


@pytest.mark.parametrize("K", [4, 8])
def test_plan_equals_reference(K: int) -> None:
    rng, idx, w = random_rig(K=K)
    V, J, F = len(idx), 12, 5
    base = rng.normal(0, 30, (V, 3))
    shapes = rng.normal(0, 1, (7, V, 3)).astype(np.float32)
    shapes[:, rng.random(V) < 0.6] = 0  # local
    coeffs = rng.normal(0, 1, (F, 7))
    T = random_transforms(rng, F, J)
    plan = SkinningPlan(idx, w, {"s": sp.csr_matrix(shapes.reshape(7, -1))}, max_vertices=64)
    got = plan.evaluate(base, T, {"s": coeffs})
    want = linear_blend_skinning(blend_shapes(base, shapes, coeffs), idx, w, T)
    np.testing.assert_allclose(got, want, atol=1e-3)  # float32 BLAS on values of ~100
    shared = plan.evaluate(base, T, {})
    np.testing.assert_allclose(shared, linear_blend_skinning(base, idx, w, T), atol=1e-3)


def test_chunks_cover_every_vertex_once() -> None:
    _, idx, w = random_rig(V=1000)
    chunks = build_chunks(idx, w, max_vertices=100)
    allv = np.concatenate([c.vertices for c in chunks])
    assert sorted(allv.tolist()) == list(range(1000))
    for c in chunks:
        assert len(c.vertices) <= 100
        np.testing.assert_allclose(c.weights.sum(0), 1.0, atol=1e-6)


def test_pose_features_zero_at_rest_and_match_mhr_6d() -> None:
    jp = np.zeros((2, 10, 7))
    assert np.all(pose_features(jp) == 0) and pose_features(jp).shape == (2, 8 * 6)
    jp[1, 4, 3:6] = [0.3, -0.2, 0.9]
    R = euler_xyz_to_matrix(jp[1, 4, 3:6])
    f = pose_features(jp)[1].reshape(8, 6)[2]
    np.testing.assert_allclose(f, np.concatenate([R[:, 0], R[:, 1]]) - [1, 0, 0, 0, 1, 0])


def test_correctives_are_the_mlp() -> None:
    rng = np.random.default_rng(2)
    H, J, V = 30, 6, 40
    W1 = rng.normal(0, 1, (H, 6 * (J - 2))) * (rng.random((H, 6 * (J - 2))) < 0.3)
    W2 = rng.normal(0, 1, (H, V, 3))
    c = Correctives(sp.csr_matrix(W1.astype(np.float32)), sp.csr_matrix(W2.reshape(H, -1).astype(np.float32)))
    jp = rng.normal(0, 0.7, (3, J, 7))
    h = np.maximum(pose_features(jp) @ W1.T, 0)
    want = (h @ W2.reshape(H, -1)).reshape(3, V, 3)
    np.testing.assert_allclose(corrective_offsets(c, jp), want, rtol=1e-4, atol=1e-4)
    assert np.all(corrective_offsets(c, np.zeros((1, J, 7))) == 0)  # no bias: zero at rest
