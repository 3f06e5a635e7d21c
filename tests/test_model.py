"""Loading an assets folder and MHR's forward pass on a tiny synthetic rig."""
from __future__ import annotations

import os
from pathlib import Path
import warnings

import numpy as np
import pytest

from mhr_cli.errors import InvalidAsset, InvalidParameters
from mhr_cli.errors import MhrWarning
from mhr_cli.assets import load_model
from tests.reference import corrective_offsets, linear_blend_skinning
from tests.fbx_factory import TinyRig, write_assets


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_assets(tmp_path_factory.mktemp("tiny"), lods=(1, 3))


def test_load_and_evaluate_equals_the_equations(tiny) -> None:
    m = load_model(tiny, lod=1)
    assert m.num_parameters == 14 and m.skeleton.num_joints == 5
    assert m.correctives is not None and m.mesh.identity_shapes.shape[0] == 45
    rng = np.random.default_rng(0)
    F = 4
    ident, pose, expr = rng.normal(0, 1, (F, 45)), rng.normal(0, 0.4, (F, 14)), rng.random((F, 72))
    out = m.evaluate(ident, pose, expr)
    jp = m.joint_parameters(pose)
    rest = (m.mesh.vertices + np.einsum("fs,svc->fvc", ident, m.mesh.identity_shapes)
            + np.einsum("fs,svc->fvc", expr, m.mesh.expression_shapes) + corrective_offsets(m.correctives, jp))
    want = linear_blend_skinning(rest, m.mesh.skin_indices, m.mesh.skin_weights,
                                 m.skinning_transforms(m.skeleton_state(jp)))
    np.testing.assert_allclose(out.vertices, want, atol=1e-3)
    # Identity changes the surface only; the skeleton does not move.
    other = m.evaluate(np.zeros(45), pose, expr)
    np.testing.assert_array_equal(other.joints, out.joints)
    assert out.vertices.dtype == np.float32 and out.joints.shape == (F, 5, 3)


def test_rest_pose_is_the_fbx_mesh(tiny) -> None:
    m = load_model(tiny, lod=1)
    np.testing.assert_allclose(m.evaluate().vertices[0], TinyRig().vertices, atol=1e-4)
    np.testing.assert_allclose(m.bind_world, TinyRig().world_matrices(), atol=1e-9)


def test_second_load_comes_from_the_cache(tiny, monkeypatch) -> None:  # noqa: ANN001
    import mhr_cli.formats.fbx.reader as reader

    first = load_model(tiny, lod=3)
    cached = [p for p in os.listdir(os.environ["MHR_CACHE_DIR"]) if p.startswith("fbx-")]
    assert cached

    def no_parse(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("the FBX was parsed again: the cache was not used")

    monkeypatch.setattr(reader, "read_fbx_asset", no_parse)
    again = load_model(tiny, lod=3)
    assert np.array_equal(again.mesh.vertices, first.mesh.vertices)
    assert np.array_equal(again.mesh.skin_weights, first.mesh.skin_weights)
    # and the patch would have been hit without the cache
    monkeypatch.setenv("MHR_CACHE_DIR", os.environ["MHR_CACHE_DIR"] + "-empty")
    with pytest.raises(AssertionError, match="parsed again"):
        load_model(tiny, lod=3)


def test_missing_correctives_say_so_once(tmp_path) -> None:
    folder = write_assets(tmp_path / "a", correctives=False)
    with pytest.warns(MhrWarning, match="no pose correctives"):
        m = load_model(folder, lod=1)
    assert m.correctives is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(folder, lod=1)  # not again


@pytest.mark.parametrize("setup, message", [
    (lambda f: None, "does not exist"),
    (lambda f: f.mkdir(), "no lod"),
    (lambda f: write_assets(f) and (f / "tiny.model").unlink(), "no model definition"),
    (lambda f: write_assets(f) and (f / "lod1.fbx").write_bytes(b"Kaydara FBX Binary  \x00\x1a\x00" + bytes(10)),
     "lod1.fbx"),
    (lambda f: write_assets(f) and (f / "corrective_blendshapes_lod1.npz").write_bytes(b"garbage"),
     "not a readable .npz"),
])
def test_bad_assets_folders(tmp_path, setup, message) -> None:
    folder = tmp_path / "assets"
    setup(folder)
    with pytest.raises(InvalidAsset, match=message):
        load_model(folder, lod=1)


def test_missing_lod_lists_the_available_ones(tiny) -> None:
    with pytest.raises(InvalidAsset, match="available: LOD1, LOD3"):
        load_model(tiny, lod=2)


def test_evaluate_validates_inputs(tiny) -> None:
    m = load_model(tiny, lod=1)
    with pytest.raises(InvalidParameters, match=r"pose\[0, 3\] \(root_rx\) is NaN"):
        m.evaluate(pose=np.where(np.arange(14) == 3, np.nan, 0))
    with pytest.raises(InvalidParameters, match=r"identity: shape \(44,\)"):
        m.evaluate(identity=np.zeros(44))
    with pytest.raises(InvalidParameters, match="expression has 2 frames but another block has 3"):
        m.evaluate(pose=np.zeros((3, 14)), expression=np.zeros((2, 72)))


def test_parallel_first_loads_share_the_cache_safely(tmp_path) -> None:
    """Several processes importing the same FBX into an empty cache all succeed and agree."""
    import subprocess
    import sys

    folder = write_assets(tmp_path / "a", correctives=False)
    cache = tmp_path / "cache"
    code = ("import sys, warnings, numpy as np; warnings.simplefilter('ignore'); sys.path.insert(0, sys.argv[2]);"
            "from mhr_cli.assets import load_model; m = load_model(sys.argv[1], 1);"
            "print(float(np.abs(m.evaluate(pose=np.full(14, 0.1)).vertices).sum()))")
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, MHR_CACHE_DIR=str(cache))
    procs = [subprocess.Popen([sys.executable, "-c", code, str(folder), root], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(4)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e for _, e in outs]
    assert len({o.strip() for o, _ in outs}) == 1
    entries = [p for p in cache.iterdir() if p.name.startswith("fbx-")]
    assert len(entries) == 1 and not list(cache.glob(".*tmp*"))
