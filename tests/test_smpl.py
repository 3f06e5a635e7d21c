"""SMPL-family models: loaders (npz, chumpy-era pkl without chumpy) and the numpy forward pass vs ``smplx``."""
from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from mhr_cli.errors import InvalidAsset
from mhr_cli.smpl.body import SmplParams, compose_full_pose, forward, matrix_to_rotvec, rodrigues, split_full_pose
from mhr_cli.smpl.model_file import load_smpl_model
from tests.smpl_synth import parents_for, random_pose, synthetic_arrays, write_chumpy_pkl, write_npz

import torch  # noqa: E402  (test dependency: pip install torch==2.13.0 smplx)
import smplx  # noqa: E402


def _struct(arrays):
    from smplx.utils import Struct

    return Struct(**arrays)


@pytest.fixture
def small_vertex_ids(monkeypatch):
    """smplx picks extra joints at fixed vertex ids of the real meshes; point them into our small meshes."""
    import smplx.body_models as bm

    for kind in ("smplh", "smplx"):
        ids = {k: i for i, k in enumerate(bm.VERTEX_IDS[kind])}
        monkeypatch.setitem(bm.VERTEX_IDS, kind, ids)
    return bm.VERTEX_IDS


def _t(a):
    return torch.tensor(np.asarray(a), dtype=torch.float64)


def test_rodrigues_roundtrip():
    r = np.random.default_rng(0).normal(0, 1.0, (50, 3))
    R = rodrigues(r)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(matrix_to_rotvec(R), r, atol=1e-9)
    assert np.allclose(rodrigues(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("fmt", ["npz", "pkl"])
def test_smpl_matches_smplx(tmp_path, fmt, small_vertex_ids):
    arrays = synthetic_arrays("smpl", num_betas=10, seed=3)
    path = write_npz(tmp_path / "SMPL_NEUTRAL.npz", arrays) if fmt == "npz" else \
        write_chumpy_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays)
    model = load_smpl_model(path)
    assert model.kind == "smpl" and model.num_joints == 24 and model.gender == "neutral"
    F = 4
    rng = np.random.default_rng(5)
    pose = random_pose("smpl", F)
    betas = rng.normal(0, 1, (F, 10))
    transl = rng.normal(0, 0.5, (F, 3))
    ours = forward(model, SmplParams(betas, pose, transl))
    ref_model = smplx.SMPL(model_path="", data_struct=_struct(arrays), dtype=torch.float64, batch_size=F,
                           vertex_ids=small_vertex_ids["smplh"], num_betas=10)
    ref = ref_model(betas=_t(betas), global_orient=_t(pose[:, 0]), body_pose=_t(pose[:, 1:].reshape(F, -1)),
                    transl=_t(transl))
    assert np.abs(ours.vertices - ref.vertices.detach().numpy()).max() < 1e-5
    assert np.abs(ours.joints - ref.joints.detach().numpy()[:, :24]).max() < 1e-5


@pytest.mark.parametrize("use_pca,flat", [(True, False), (False, True), (False, False)])
def test_smplh_matches_smplx(tmp_path, use_pca, flat, small_vertex_ids):
    arrays = synthetic_arrays("smplh", num_betas=300, seed=4)  # smplx uses >10 betas only from full bases
    model = load_smpl_model(write_npz(tmp_path / "model.npz", arrays), gender="male")
    assert model.kind == "smplh" and model.gender == "male"
    F, ncomp = 3, 12
    rng = np.random.default_rng(6)
    go, body = rng.normal(0, 0.5, (F, 3)), rng.normal(0, 0.3, (F, 63))
    lh = rng.normal(0, 0.5, (F, ncomp if use_pca else 45))
    rh = rng.normal(0, 0.5, (F, ncomp if use_pca else 45))
    betas, transl = rng.normal(0, 1, (1, 16)), rng.normal(0, 0.5, (F, 3))
    full = compose_full_pose(model, go, body, lh, rh, use_pca=use_pca, flat_hand_mean=flat)
    ours = forward(model, SmplParams(betas, full, transl))
    ref_model = smplx.SMPLH(model_path="", data_struct=_struct(arrays), dtype=torch.float64, batch_size=F,
                            num_betas=16, use_pca=use_pca, num_pca_comps=ncomp, flat_hand_mean=flat)
    ref = ref_model(betas=_t(np.repeat(betas, F, 0)), global_orient=_t(go), body_pose=_t(body),
                    left_hand_pose=_t(lh), right_hand_pose=_t(rh), transl=_t(transl))
    assert np.abs(ours.vertices - ref.vertices.detach().numpy()).max() < 1e-5


@pytest.mark.parametrize("fmt", ["npz", "pkl"])
def test_smplx_matches_smplx(tmp_path, fmt, small_vertex_ids):
    arrays = synthetic_arrays("smplx", num_betas=10, num_expression=10, seed=7)
    name = f"SMPLX_FEMALE.{fmt}"
    path = write_npz(tmp_path / name, arrays) if fmt == "npz" else write_chumpy_pkl(tmp_path / name, arrays, 0)
    model = load_smpl_model(path)
    assert model.kind == "smplx" and model.gender == "female" and model.num_expression == 10
    F, ncomp = 3, 6
    rng = np.random.default_rng(8)
    go, body = rng.normal(0, 0.5, (F, 3)), rng.normal(0, 0.3, (F, 63))
    jaw, le, re = (rng.normal(0, 0.2, (F, 3)) for _ in range(3))
    lh, rh = rng.normal(0, 0.5, (F, ncomp)), rng.normal(0, 0.5, (F, ncomp))
    betas, expr, transl = rng.normal(0, 1, (F, 10)), rng.normal(0, 1, (F, 10)), rng.normal(0, 0.5, (F, 3))
    full = compose_full_pose(model, go, body, lh, rh, jaw, le, re, use_pca=True, flat_hand_mean=False)
    ours = forward(model, SmplParams(betas, full, transl, expr))
    # smplx reads the same file (npz) or the same arrays (its pkl loader needs chumpy)
    ref_path = path if fmt == "npz" else write_npz(tmp_path / "SMPLX_FEMALE.npz", arrays)
    ref_model = smplx.SMPLX(model_path=str(ref_path), dtype=torch.float64, batch_size=F, num_betas=10,
                            num_expression_coeffs=10, use_pca=True, num_pca_comps=ncomp, flat_hand_mean=False)
    ref = ref_model(betas=_t(betas), global_orient=_t(go), body_pose=_t(body), left_hand_pose=_t(lh),
                    right_hand_pose=_t(rh), jaw_pose=_t(jaw), leye_pose=_t(le), reye_pose=_t(re),
                    expression=_t(expr), transl=_t(transl))
    assert np.abs(ours.vertices - ref.vertices.detach().numpy()).max() < 1e-5
    assert np.abs(ours.joints - ref.joints.detach().numpy()[:, :55]).max() < 1e-5
    parts = split_full_pose(model, full)
    assert np.allclose(compose_full_pose(model, **parts), full)


def test_parents_are_real_trees():
    for kind, J in (("smpl", 24), ("smplh", 52), ("smplx", 55)):
        p = parents_for(kind)
        assert len(p) == J and p[0] == -1 and np.all(p[1:] < np.arange(1, J))


# -- malformed files ------------------------------------------------------------------

def _bad(tmp_path, arrays, name="bad.npz"):
    return write_npz(tmp_path / name, arrays)


@pytest.mark.parametrize("mutate,match", [
    (lambda a: a.pop("posedirs"), "missing 'posedirs'"),
    (lambda a: a.__setitem__("weights", a["weights"][:, :20]), "20 joints"),
    (lambda a: a.__setitem__("posedirs", a["posedirs"][..., :-1]), "'posedirs' has shape"),
    (lambda a: a.__setitem__("J_regressor", a["J_regressor"][:, :-1]), "'J_regressor' has shape"),
    (lambda a: a.__setitem__("shapedirs", a["shapedirs"][:-1]), "'shapedirs' has shape"),
    (lambda a: a.__setitem__("f", a["f"] + 100000), "'f' must be"),
    (lambda a: a.__setitem__("v_template", np.full_like(a["v_template"], np.nan)), "non-finite"),
    (lambda a: a.pop("hands_meanl"), "incomplete hand PCA"),
])
def test_malformed_npz(tmp_path, mutate, match):
    arrays = synthetic_arrays("smplh")
    mutate(arrays)
    with pytest.raises(InvalidAsset, match=match):
        load_smpl_model(_bad(tmp_path, arrays))


def test_truncated_and_corrupted(tmp_path):
    arrays = synthetic_arrays("smpl")
    pkl = write_chumpy_pkl(tmp_path / "m.pkl", arrays)
    data = pkl.read_bytes()
    (tmp_path / "trunc.pkl").write_bytes(data[: len(data) // 2])
    with pytest.raises(InvalidAsset, match="trunc.pkl: truncated or corrupted"):
        load_smpl_model(tmp_path / "trunc.pkl")
    (tmp_path / "junk.pkl").write_bytes(os.urandom(2000))
    with pytest.raises(InvalidAsset, match="junk.pkl"):
        load_smpl_model(tmp_path / "junk.pkl")
    npz = write_npz(tmp_path / "m.npz", arrays)
    (tmp_path / "trunc.npz").write_bytes(npz.read_bytes()[:5000])
    with pytest.raises(InvalidAsset, match="trunc.npz: not a readable .npz"):
        load_smpl_model(tmp_path / "trunc.npz")
    with pytest.raises(InvalidAsset, match="not found"):
        load_smpl_model(tmp_path / "nope.npz")
    (tmp_path / "m.obj").write_text("v 0 0 0\n")
    with pytest.raises(InvalidAsset, match="unsupported SMPL model file type"):
        load_smpl_model(tmp_path / "m.obj")
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(InvalidAsset, match="expected a dict"):
        load_smpl_model(tmp_path / "list.pkl")


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_pickle_with_unexpected_import_is_refused(tmp_path):
    arrays = synthetic_arrays("smpl")
    arrays["payload"] = _Evil()
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps(arrays, protocol=2))
    with pytest.raises(InvalidAsset, match=r"evil.pkl: .*wants to import (posix|os|nt)\.system"):
        load_smpl_model(p)


def test_derived_chumpy_expression_is_refused(tmp_path):
    import sys
    import types

    mod = types.ModuleType("chumpy.reordering")

    class Select:
        pass

    Select.__module__, Select.__qualname__ = "chumpy.reordering", "Select"
    mod.Select = Select
    pkg = types.ModuleType("chumpy")
    pkg.reordering = mod
    saved = sys.modules.get("chumpy")
    sys.modules["chumpy"], sys.modules["chumpy.reordering"] = pkg, mod
    try:
        arrays = synthetic_arrays("smpl")
        s = Select()
        s.__dict__.update({"a": None, "idxs": np.arange(3)})
        arrays["shapedirs"] = s
        p = tmp_path / "derived.pkl"
        p.write_bytes(pickle.dumps(arrays, protocol=2))
    finally:
        sys.modules.pop("chumpy.reordering")
        sys.modules.pop("chumpy")
        if saved is not None:
            sys.modules["chumpy"] = saved
    with pytest.raises(InvalidAsset, match="shapedirs is a derived chumpy expression"):
        load_smpl_model(p)
