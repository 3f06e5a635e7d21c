"""The fast evaluation path: exact to float32 rounding, the same bytes in any batch, bounded memory in blocks."""
from __future__ import annotations

import tracemalloc
import warnings

import numpy as np
import pytest

from mhr_cli.assets import load_model
from mhr_cli.correctives import pose_features
from tests.reference import corrective_offsets, linear_blend_skinning


@pytest.fixture(scope="module")
def lod2():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(None, lod=2)


def _inputs(m, F, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1, (F, 45)), rng.normal(0, 0.4, (F, m.num_parameters)), rng.random((F, 72))


def _reference(m, ident, pose, expr):
    jp = m.joint_parameters(pose)
    rest = (m.mesh.vertices + np.einsum("fs,svc->fvc", ident, m.mesh.identity_shapes)
            + np.einsum("fs,svc->fvc", expr, m.mesh.expression_shapes) + corrective_offsets(m.correctives, jp))
    return linear_blend_skinning(rest, m.mesh.skin_indices, m.mesh.skin_weights,
                                 m.skinning_transforms(m.skeleton_state(jp)))


def test_vertices_are_the_float64_equations_rounded_to_float32(lod2) -> None:
    ident, pose, expr = _inputs(lod2, 3)
    got = lod2.evaluate(ident, pose, expr).vertices
    want = _reference(lod2, ident, pose, expr)
    spacing = np.spacing(np.abs(want).astype(np.float32))
    assert np.all(np.abs(got - want) <= spacing)  # within one float32 step of the exact value
    assert np.mean(got == want.astype(np.float32)) > 0.999


def test_a_frame_is_the_same_bytes_in_any_batch(lod2) -> None:
    ident, pose, expr = _inputs(lod2, 5, seed=1)
    together = lod2.evaluate(ident, pose, expr)
    for f in range(5):
        alone = lod2.evaluate(ident[f], pose[f], expr[f])
        assert np.array_equal(alone.vertices[0], together.vertices[f])
        assert np.array_equal(alone.joints[0], together.joints[f])
    shared = lod2.evaluate(ident[0], pose)  # one identity: folded into the rest shape, still the same bytes
    assert np.array_equal(shared.vertices[2], lod2.evaluate(ident[0], pose[2]).vertices[0])


def test_shared_and_varying_blocks_add_up_in_one_order(lod2) -> None:
    """The float64 rest offsets (before float32 rounding could hide a difference): a block shared by
    the batch (one column) or given per frame, a frame alone or in a batch, are the same bytes."""
    plan = lod2._plan
    ident, pose, expr = _inputs(lod2, 3, seed=5)
    coeffs = {"expression": expr}
    if "correctives" in plan.blocks:
        coeffs["correctives"] = lod2.correctives.hidden(pose_features(lod2.joint_parameters(pose)))
    assert len(coeffs) == 2, "the case exercises the correctives"
    per_frame = plan._offsets_columns({"identity": np.repeat(ident[:1], 3, axis=0), **coeffs}, {}, 3)
    shared = plan._offsets_columns(coeffs, plan.shared_columns({"identity": ident[0]}), 3)
    assert np.array_equal(per_frame, shared)
    alone = plan._offsets_columns({"identity": ident[:1], **{k: v[1:2] for k, v in coeffs.items()}}, {}, 1)
    assert np.array_equal(alone[:, 0], per_frame[:, 1])
    only_shared = plan._offsets_columns({}, plan.shared_columns({"identity": ident[0], "expression": expr[0]}), 2)
    together = plan._offsets_columns({"identity": np.repeat(ident[:1], 2, 0), "expression": expr[[0, 0]]}, {}, 2)
    assert np.array_equal(only_shared, together)


def test_a_big_batch_goes_through_blocks_with_identical_results(lod2, monkeypatch) -> None:
    ident, pose, expr = _inputs(lod2, 11, seed=2)
    whole = lod2.evaluate(ident, pose, expr)
    calls = []
    original = type(lod2._plan).evaluate_checked

    def counted(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls.append(args[1].shape[0])
        return original(self, *args, **kwargs)

    monkeypatch.setattr(type(lod2._plan), "evaluate_checked", counted)
    monkeypatch.setattr(lod2, "frame_block", 4)
    blocked = lod2.evaluate(ident, pose, expr)
    assert calls == [4, 4, 3]
    assert np.array_equal(blocked.vertices, whole.vertices)
    assert np.array_equal(blocked.state.translation, whole.state.translation)
    assert np.array_equal(blocked.state.rotation, whole.state.rotation)


def test_memory_beyond_the_result_does_not_grow_with_the_batch(lod2, monkeypatch) -> None:
    monkeypatch.setattr(lod2, "frame_block", 8)
    ident = np.zeros(45)
    lod2.evaluate(ident, np.zeros(lod2.num_parameters))  # plan and rest shape built

    def beyond(F: int) -> float:
        pose = np.random.default_rng(F).normal(0, 0.4, (F, lod2.num_parameters))
        tracemalloc.start()
        posed = lod2.evaluate(ident, pose)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        result = (posed.vertices.nbytes + posed.state.rotation.nbytes + posed.state.translation.nbytes
                  + posed.state.scale.nbytes + posed.joint_parameters.nbytes)
        per_frame_inputs = F * lod2.num_parameters * 8 * 2  # the pose and its broadcast copy
        return peak - result - per_frame_inputs

    small, big = beyond(16), beyond(128)
    assert big < small * 1.25 + 2**20, (small, big)
