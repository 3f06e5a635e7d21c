"""The compiled skinning kernel and the evaluation threads (issue 19): faster, never different bytes.

The kernel (mhr_cli/_skin_kernel.c) repeats the numpy path's floating-point operations in their order;
frames spread over threads are computed by the same code whichever thread runs them. Both are checked
bit for bit against the numpy path in one thread, on every kind of offsets a batch can have.
"""
from __future__ import annotations

import multiprocessing
import shutil
import warnings

import numpy as np
import pytest

from mhr_cli.assets import load_model
from mhr_cli.errors import InvalidParameters
from mhr_cli.model import MIN_THREAD_BLOCK, frame_spans
from mhr_cli.skinning import NO_KERNEL_VARIABLE, _compiled_kernel, skinning_kernel
from mhr_cli.threads import EVAL_THREADS_VARIABLE, evaluation_threads


@pytest.fixture(scope="module", params=[1, 2, 6])
def model(request):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(None, lod=request.param)


def _cases(m, F=37, seed=0):
    rng = np.random.default_rng(seed)
    ident, pose, expr = rng.normal(0, 1, (F, 45)), rng.normal(0, 0.4, (F, m.num_parameters)), rng.random((F, 72))
    return {
        "shared identity, correctives": (ident[0], pose, None, True),
        "per-frame identity and expression": (ident, pose, expr, True),
        "no offsets at all": (None, pose, None, False),
        "one frame": (ident[1], pose[:1], expr[1], True),
        "rest pose": (None, None, None, False),
        "shared expression only": (None, pose[:5], expr[2], False),
    }


def _bits(posed) -> bytes:
    return np.ascontiguousarray(posed.vertices).tobytes()


def test_the_kernel_is_built_where_a_compiler_is() -> None:
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here: the install falls back to the numpy path (same bytes)")
    assert _compiled_kernel() is not None, "pip install -e . should have built mhr_cli/_skin_kernel"


def test_kernel_and_numpy_paths_give_the_same_bytes(model, monkeypatch) -> None:
    if _compiled_kernel() is None:
        pytest.skip("the compiled kernel is not built in this environment")
    monkeypatch.setenv(EVAL_THREADS_VARIABLE, "1")
    for name, (ident, pose, expr, corr) in _cases(model).items():
        monkeypatch.setenv(NO_KERNEL_VARIABLE, "1")
        assert skinning_kernel() is None
        plain = model.evaluate(ident, pose, expr, correctives=corr)
        monkeypatch.delenv(NO_KERNEL_VARIABLE)
        fast = model.evaluate(ident, pose, expr, correctives=corr)
        assert _bits(plain) == _bits(fast), name


@pytest.mark.parametrize("threads", ["2", "3", "4"])
def test_thread_counts_give_the_same_bytes(model, monkeypatch, threads) -> None:
    ident, pose, expr, _ = _cases(model, F=70, seed=1)["per-frame identity and expression"]
    monkeypatch.setenv(EVAL_THREADS_VARIABLE, "1")
    one = model.evaluate(ident, pose, expr)
    monkeypatch.setenv(EVAL_THREADS_VARIABLE, threads)
    assert evaluation_threads() == int(threads)
    many = model.evaluate(ident, pose, expr)
    assert _bits(one) == _bits(many)
    assert np.array_equal(one.state.translation, many.state.translation)
    assert np.array_equal(one.state.rotation, many.state.rotation)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow is the point
def test_the_first_bad_frame_is_named_whatever_thread_meets_it(monkeypatch) -> None:
    m = load_model(None, lod=6)
    pose = np.zeros((40, m.num_parameters))
    pose[[25, 33]] = 1e5   # within the parameter cap, but 2^1e5 scales overflow frames 25 and 33 only
    for threads in ("1", "2"):
        monkeypatch.setenv(EVAL_THREADS_VARIABLE, threads)
        with pytest.raises(InvalidParameters, match="poses.npz: frame 25: the parameters give non-finite"):
            m.evaluate(None, pose, source="poses.npz")


@pytest.mark.parametrize("kernel", ["compiled", "numpy"])
def test_vertices_beyond_the_limit_are_reported_by_either_path(model, monkeypatch, kernel) -> None:
    if kernel == "compiled" and _compiled_kernel() is None:
        pytest.skip("the compiled kernel is not built in this environment")
    if kernel == "numpy":
        monkeypatch.setenv(NO_KERNEL_VARIABLE, "1")
    plan, J = model._plan, model.skeleton.num_joints
    T = np.tile(np.eye(4), (6, J, 1, 1))
    x0 = model.mesh.vertices.astype(np.float64)
    assert plan.evaluate_checked(x0, T, {}, limit=1e30)[1]
    for bad in (1e31, np.inf, np.nan):
        T2 = T.copy()
        T2[4, :, 0, 3] = bad   # frame 4's translation
        out, ok = plan.evaluate_checked(x0, T2, {}, limit=1e30)
        assert not ok, bad
        assert np.array_equal(out[:4], plan.evaluate(x0, T[:4], {}))


def test_frame_spans_cover_the_batch_in_order() -> None:
    for frames in (0, 1, 15, 16, 64, 65, 1000):
        for threads in (1, 2, 4):
            spans = frame_spans(frames, 64, threads)
            assert [f for a, b in spans for f in range(a, b)] == list(range(frames))
            assert all(b - a <= 64 for a, b in spans)
            if threads > 1 and frames >= 2 * MIN_THREAD_BLOCK:
                assert len(spans) >= min(threads, frames // MIN_THREAD_BLOCK)   # every thread gets a block
    assert frame_spans(64, 64, 2) == [(0, 32), (32, 64)]


def test_a_malformed_thread_count_falls_back_to_the_cores(monkeypatch) -> None:
    for text in ("banana", "", "  "):
        monkeypatch.setenv(EVAL_THREADS_VARIABLE, text)
        assert 1 <= evaluation_threads() <= 8
    monkeypatch.setenv(EVAL_THREADS_VARIABLE, "0")
    assert evaluation_threads() == 1
    monkeypatch.setenv(EVAL_THREADS_VARIABLE, "999")
    assert evaluation_threads() == 8


def test_a_forked_child_evaluates_with_threads_of_its_own(monkeypatch) -> None:
    monkeypatch.setenv(EVAL_THREADS_VARIABLE, "2")
    m = load_model(None, lod=6)
    pose = np.random.default_rng(0).normal(0, 0.3, (40, m.num_parameters))
    here = _bits(m.evaluate(None, pose))   # the parent's pool now has live threads
    with multiprocessing.get_context("fork").Pool(1) as pool:
        there = pool.apply_async(_evaluate_in_child, (pose,)).get(timeout=60)
    assert there == here


def _evaluate_in_child(pose: np.ndarray) -> bytes:
    return _bits(load_model(None, lod=6).evaluate(None, pose))
