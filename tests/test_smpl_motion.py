"""SMPL-family motion files: AMASS and per-part layouts, clear errors."""
from __future__ import annotations

import json
import pickle
import warnings

import numpy as np
import pytest

from mhr_cli.errors import InvalidParameters
from mhr_cli.smpl.motion import MotionWarning, load_motion
from mhr_cli.smpl.body import compose_full_pose
from mhr_cli.smpl.model_file import model_from_arrays
from tests.smpl_synth import synthetic_arrays


@pytest.fixture(scope="module")
def models():
    return {k: model_from_arrays(synthetic_arrays(k, num_vertices=200, seed=2), f"<{k}>") for k in ("smpl", "smplh", "smplx")}


def test_amass_smplh(tmp_path, models):
    m = models["smplh"]
    rng = np.random.default_rng(0)
    poses, trans = rng.normal(0, 0.3, (5, 156)), rng.normal(0, 1, (5, 3))
    np.savez(tmp_path / "a.npz", poses=poses, betas=np.r_[rng.normal(0, 1, 10), np.zeros(6)], trans=trans,
             gender=np.array("neutral"), mocap_framerate=np.array(120.0))
    p = load_motion(tmp_path / "a.npz", m)
    assert p.full_pose.shape == (5, 52, 3) and np.allclose(p.full_pose.reshape(5, -1), poses)
    assert p.betas.shape == (1, 10) and np.allclose(p.transl, trans) and p.fps == 120.0


def test_amass_extra_betas_and_other_gender_warn(tmp_path, models):
    m = models["smplh"]
    np.savez(tmp_path / "a.npz", poses=np.zeros((2, 156)), betas=np.ones(16), trans=np.zeros((2, 3)),
             gender=np.array("female"))
    with pytest.warns(MotionWarning) as rec:
        load_motion(tmp_path / "a.npz", m)
    text = " ".join(str(r.message) for r in rec)
    assert "16 betas" in text and "female" in text


def test_amass_smplx_and_cross_kind(tmp_path, models):
    rng = np.random.default_rng(1)
    poses = rng.normal(0, 0.3, (3, 165))
    np.savez(tmp_path / "x.npz", poses=poses, trans=np.zeros((3, 3)), mocap_frame_rate=np.array(30.0))
    p = load_motion(tmp_path / "x.npz", models["smplx"])
    assert np.allclose(p.full_pose.reshape(3, -1), poses) and p.fps == 30.0
    with pytest.warns(MotionWarning, match="SMPLX poses on a SMPLH model"):
        q = load_motion(tmp_path / "x.npz", models["smplh"])
    full = poses.reshape(3, 55, 3)
    assert np.allclose(q.full_pose[:, :22], full[:, :22])          # body
    assert np.allclose(q.full_pose[:, 22:], full[:, 25:])          # hands
    with pytest.warns(MotionWarning):
        s = load_motion(tmp_path / "x.npz", models["smpl"])
    assert s.full_pose.shape == (3, 24, 3) and np.allclose(s.full_pose[:, 22:], 0)


@pytest.mark.parametrize("fmt", ["npz", "pkl", "json", "json-frames"])
def test_per_part_smplx(tmp_path, models, fmt):
    m = models["smplx"]
    rng = np.random.default_rng(2)
    F = 3
    fields = {"global_orient": rng.normal(0, 0.3, (F, 3)), "body_pose": rng.normal(0, 0.3, (F, 63)),
              "left_hand_pose": rng.normal(0, 0.3, (F, 12)), "right_hand_pose": rng.normal(0, 0.3, (F, 12)),
              "jaw_pose": rng.normal(0, 0.1, (F, 3)), "expression": rng.normal(0, 1, (F, 10)),
              "betas": rng.normal(0, 1, (1, 10)), "transl": rng.normal(0, 1, (F, 3))}
    path = tmp_path / f"m.{fmt.split('-')[0]}"
    if fmt == "npz":
        np.savez(path, **fields)
    elif fmt == "pkl":
        path.write_bytes(pickle.dumps(fields, protocol=2))
    elif fmt == "json":
        path.write_text(json.dumps({k: v.tolist() for k, v in fields.items()}))
    else:
        path.write_text(json.dumps([{k: (v[0] if k == "betas" else v[f]).tolist() for k, v in fields.items()}
                                    for f in range(F)]))
    p = load_motion(path, m)
    want = compose_full_pose(m, fields["global_orient"], fields["body_pose"], fields["left_hand_pose"],
                             fields["right_hand_pose"], fields["jaw_pose"], use_pca=True, flat_hand_mean=False)
    assert np.allclose(p.full_pose, want)
    assert np.allclose(p.expression, fields["expression"]) and np.allclose(p.transl, fields["transl"])
    assert np.allclose(p.betas[0], fields["betas"][0])


def test_single_frame_shapes(tmp_path, models):
    np.savez(tmp_path / "one.npz", global_orient=np.zeros((1, 1, 3)), body_pose=np.zeros((1, 21, 3)),
             betas=np.zeros(10))
    p = load_motion(tmp_path / "one.npz", models["smplh"])
    assert p.full_pose.shape == (1, 52, 3) and p.transl.shape == (1, 3)


@pytest.mark.parametrize("fields,match", [
    ({"foo": np.zeros(3)}, "not a motion file"),
    ({"poses": np.zeros((4, 100))}, r"poses has shape \(4, 100\)"),
    ({"global_orient": np.zeros((2, 3))}, "missing 'body_pose'"),
    ({"global_orient": np.zeros((2, 3)), "body_pose": np.zeros((2, 60))}, r"body_pose has shape \(2, 60\)"),
    ({"global_orient": np.zeros((3, 3)), "body_pose": np.zeros((2, 63))}, "global_orient has 3 frames"),
    ({"poses": np.full((2, 156), np.nan)}, r"poses\[0, 0\] is not finite"),
    ({"poses": np.zeros((2, 156)), "trans": np.zeros((3, 3))}, "trans has 3 frames"),
    ({"poses": np.zeros((2, 156)), "betas": np.zeros((3, 10))}, "betas has 3 rows"),
    ({"global_orient": np.zeros((2, 3)), "body_pose": np.zeros((2, 63)), "left_hand_pose": np.zeros((2, 12)),
      "right_hand_pose": np.zeros((2, 45))}, "different widths"),
])
def test_bad_motion(tmp_path, models, fields, match):
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(InvalidParameters, match=match), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load_motion(tmp_path / "bad.npz", models["smplh"])


def test_bad_files(tmp_path, models):
    m = models["smplx"]
    with pytest.raises(InvalidParameters, match="not found"):
        load_motion(tmp_path / "none.npz", m)
    (tmp_path / "x.txt").write_text("1")
    with pytest.raises(InvalidParameters, match="unsupported motion file type"):
        load_motion(tmp_path / "x.txt", m)
    (tmp_path / "b.json").write_text("{nope")
    with pytest.raises(InvalidParameters, match="invalid JSON at line 1"):
        load_motion(tmp_path / "b.json", m)
    (tmp_path / "c.json").write_text(json.dumps([{"global_orient": [0, 0, 0]}, {}]))
    with pytest.raises(InvalidParameters, match="frame 1 has no 'global_orient'"):
        load_motion(tmp_path / "c.json", m)
    (tmp_path / "t.npz").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(InvalidParameters, match="not a readable .npz"):
        load_motion(tmp_path / "t.npz", m)
