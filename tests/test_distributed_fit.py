"""Long fits in chunks with overlapping warm starts: the ranges, and the stitched result against the
one-chain fit on the real LOD6."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from mhr_cli.distributed import Engine, run_jobs
from mhr_cli.fit.jobs import FitSpec, chunk_ranges, plan_fit
from mhr_cli.errors import InvalidParameters
from tests.distributed_helpers import hidden, target_vertices


def test_chunk_ranges() -> None:
    assert chunk_ranges(24, 10, 4) == [((0, 10), (0, 10)), ((6, 20), (10, 20)), ((16, 24), (20, 24))]
    assert chunk_ranges(5, 10, 4) == [((0, 5), (0, 5))]
    assert chunk_ranges(20, 10, 0) == [((0, 10), (0, 10)), ((10, 20), (10, 20))]
    kept = [f for _, (a, b) in chunk_ranges(1003, 100, 8) for f in range(a, b)]
    assert kept == list(range(1003))                      # every frame kept exactly once, in order
    with pytest.raises(InvalidParameters, match="--chunk"):
        chunk_ranges(10, 0, 1)


def test_stitched_fit_matches_the_one_chain_fit(tmp_path, lod6_model, reference_dir) -> None:  # noqa: ANN001
    targets = target_vertices(lod6_model, 24, seed=1)
    np.save(tmp_path / "seq.npy", targets)
    spec = FitSpec(tmp_path / "seq.npy", tmp_path / "one.npz", reference_dir, 6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = plan_fit(tmp_path / "seq.npy", tmp_path / "one.npz", spec)
        chunked = plan_fit(tmp_path / "seq.npy", tmp_path / "chunked.npz", spec, chunk=10, overlap=4)
        assert len(one) == 1 and len(chunked) == 4 and chunked[-1].after == tuple(j.key for j in chunked[:3])
        results = run_jobs(one + chunked, Engine("processes", workers=2))
    assert all(r.ok for r in results), [r.error for r in results]
    assert results[-1].details["chunks"] == 3 and results[-1].details["frames"] == 24
    assert hidden(tmp_path) == []                         # the chunk files are gone
    with np.load(tmp_path / "one.npz") as a, np.load(tmp_path / "chunked.npz") as b:
        va = lod6_model.evaluate(a["identity"], a["pose"], a["expression"]).vertices
        vb = lod6_model.evaluate(b["identity"], b["pose"], b["expression"]).vertices
        diff_mm = np.linalg.norm(vb - va, axis=2).max(1) * 10
        assert b["pose"].shape == a["pose"].shape == (24, lod6_model.num_parameters)
        assert diff_mm.max() < 0.5, diff_mm.round(3)       # every frame, seams included
        assert abs(float(b["vertex_error_mm"].mean()) - float(a["vertex_error_mm"].mean())) < 0.01
        assert float(b["vertex_error_mm"].max()) < 1.0
        # the first chunk is the one chain's beginning: the same computation
        assert np.array_equal(b["pose"][:10], a["pose"][:10])


def test_single_identity_is_not_chunked(tmp_path, reference_dir, lod6_model) -> None:  # noqa: ANN001
    np.save(tmp_path / "seq.npy", target_vertices(lod6_model, 4, seed=1))
    spec = FitSpec(tmp_path / "seq.npy", tmp_path / "o.npz", reference_dir, 6, single_identity=True)
    with pytest.raises(InvalidParameters, match="--single-identity"):
        plan_fit(tmp_path / "seq.npy", tmp_path / "o.npz", spec, chunk=2)
