"""BVH export: an independent reader (tests/test_bvh_reader.py) reproduces ``mhr eval``'s world joint positions."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.errors import InvalidOutput
from mhr_cli.evaluate import RigOptions, pose_rig
from mhr_cli.export import write_export
from mhr_cli.formats import FORMATS, format_for
from mhr_cli.formats.bvh import ORDERS, BvhMotion, write_bvh
from mhr_cli.rotations import euler_to_matrix, matrix_to_euler
from tests.motion_synthetic import procedural_walk
from mhr_cli.params import Params, write_params
from tests.test_bvh_reader import read_bvh

TOL_CM = 1e-3   # 0.01 mm


@pytest.fixture(scope="module")
def walk(lod6_model) -> Params:  # noqa: ANN001
    truth = procedural_walk(lod6_model, 40, turn_degrees=400.0)   # more than a full turn
    p = truth.params
    return Params(p.identity, p.pose, p.expression, 30.0, "walk.npz")


def eval_joints(model, params: Params) -> np.ndarray:  # noqa: ANN001
    return model.evaluate(params.identity, params.pose, params.expression, correctives=False).state.translation


def frames_of(F: int) -> list[int]:
    return [0, F // 3, F - 1]


def worst(bvh, want: np.ndarray, index: list[int]) -> float:  # noqa: ANN001
    return max(float(np.abs(bvh.world(f)[0] - want[f][index]).max()) for f in frames_of(bvh.num_frames))


@pytest.mark.parametrize("order", ORDERS)
def test_every_rotation_order_is_exact(tmp_path: Path, lod6_model, walk: Params, order: str) -> None:  # noqa: ANN001
    path = tmp_path / "walk.bvh"
    write_export(path, lod6_model, walk, options=RigOptions(fps=30.0, rotation_order=order))
    b = read_bvh(path)
    assert b.names == lod6_model.skeleton.names
    assert [j.parent for j in b.joints] == lod6_model.skeleton.parents.tolist()
    assert all(j.channels[-3:] == [f"{a}rotation" for a in order] for j in b.joints)
    assert worst(b, eval_joints(lod6_model, walk), list(range(len(b.names)))) < TOL_CM


def test_default_model_and_metres(tmp_path: Path, default_model) -> None:  # noqa: ANN001
    truth = procedural_walk(default_model, 30)
    params = Params(truth.params.identity, truth.params.pose, truth.params.expression, 24.0, "w")
    cm, m = tmp_path / "cm.bvh", tmp_path / "m.bvh"
    write_export(cm, default_model, params, options=RigOptions(fps=24.0))
    write_export(m, default_model, params, options=RigOptions(fps=24.0, units="m"))
    want = eval_joints(default_model, params)
    index = list(range(default_model.skeleton.num_joints))
    b_cm, b_m = read_bvh(cm), read_bvh(m)
    assert worst(b_cm, want, index) < TOL_CM
    assert worst(b_m, want / 100.0, index) < TOL_CM / 100.0
    assert b_cm.frame_time == pytest.approx(1 / 24.0, abs=1e-8) and b_cm.num_frames == 30
    assert "Frame Time: 0.04166667" in cm.read_text()


def test_position_channels_only_where_the_offset_varies(tmp_path: Path, lod6_model, walk: Params) -> None:  # noqa: ANN001
    path = tmp_path / "a.bvh"
    write_export(path, lod6_model, walk, options=RigOptions(fps=30.0))
    b = read_bvh(path)
    with_position = [j.name for j in b.joints if "Xposition" in j.channels]
    assert with_position == ["body_world", "root"]           # the root moves; the skeleton is one
    assert all(len(j.channels) == 3 for j in b.joints if j.name not in with_position)
    # a skeleton that changes over the frames (legs growing) needs them below, and stays exact
    pose = walk.pose.copy()
    names = lod6_model.parameter_names
    pose[:, names.index("scale_lowlegs")] = np.linspace(-0.2, 0.2, len(pose))
    grow = Params(walk.identity, pose, walk.expression, 30.0, "grow")
    write_export(path, lod6_model, grow, options=RigOptions(fps=30.0))
    b = read_bvh(path)
    moved = {j.name for j in b.joints if "Xposition" in j.channels}
    assert {"l_foot", "r_foot"} <= moved and "l_lowleg" not in moved and "c_head" not in moved
    assert worst(b, eval_joints(lod6_model, grow), list(range(len(b.names)))) < TOL_CM


def test_channels_are_continuous_through_turns(tmp_path: Path, lod6_model, walk: Params) -> None:  # noqa: ANN001
    path = tmp_path / "a.bvh"
    write_export(path, lod6_model, walk, options=RigOptions(fps=30.0))
    b = read_bvh(path)
    rot_cols = [i for j in range(len(b.joints)) for i, c in zip(range(b.columns[j].start, b.columns[j].stop),
                                                                  b.joints[j].channels) if c.endswith("rotation")]
    steps = np.abs(np.diff(b.motion[:, rot_cols], axis=0))
    assert steps.max() < 30.0                               # degrees between frames; no ±360 or solution jumps
    root = b.names.index("root")
    yaw = b.motion[:, b.columns[root]][:, 3:]               # ZXY: the body turns 400° about Y over the clip
    assert np.ptp(yaw[:, 2]) > 380.0


def test_euler_decomposition_every_order() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, (200, 3))
    a[:, 1] = rng.uniform(-1.5, 1.5, 200)
    for order in ORDERS:
        R = euler_to_matrix(a, order)
        np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(R, order), order), R, atol=1e-10)
    # gimbal lock: only the sum (or difference) of the outer angles is defined; the matrix comes back
    lock = np.array([[0.3, np.pi / 2, 0.2], [0.3, -np.pi / 2, -0.4]])
    for order in ORDERS:
        R = euler_to_matrix(lock, order)
        np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(R, order), order), R, atol=1e-8)


def test_deterministic_and_registered(tmp_path: Path, lod6_model, walk: Params) -> None:  # noqa: ANN001
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    write_export(a, lod6_model, walk)
    write_export(b, lod6_model, walk)
    assert a.read_bytes() == b.read_bytes()
    fmt = format_for("x.bvh")
    assert fmt is FORMATS["bvh"] and fmt.options == ("units", "rotation_order") and not fmt.mesh
    assert "-0.000000" not in a.read_text()


def test_bad_rigs_are_refused(tmp_path: Path, lod6_model, walk: Params) -> None:  # noqa: ANN001
    rig = pose_rig(lod6_model, walk, RigOptions(correctives=False))
    from dataclasses import replace

    spaced = replace(rig, joint_names=["my joint"] + rig.joint_names[1:])
    with pytest.raises(InvalidOutput, match="cannot be written to BVH"):
        write_bvh(tmp_path / "x.bvh", spaced)
    twice = replace(rig, joint_names=[rig.joint_names[1]] + rig.joint_names[1:])
    with pytest.raises(InvalidOutput, match="appears twice"):
        write_bvh(tmp_path / "x.bvh", twice)
    with pytest.raises(InvalidOutput, match="rotation order"):
        BvhMotion(rig, order="XYX")
    forest = replace(rig, parents=np.where(np.arange(len(rig.parents)) == 1, -1, rig.parents))
    with pytest.raises(InvalidOutput, match="2 root joints"):
        write_bvh(tmp_path / "x.bvh", forest)
    assert not (tmp_path / "x.bvh").exists()


def mhr(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mhr_cli.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_export_bvh(tmp_path: Path, lod6_model, walk: Params, reference_dir: Path) -> None:  # noqa: ANN001
    write_params(tmp_path / "walk.npz", walk, lod6_model)
    done = mhr("export", "--assets", str(reference_dir), "--lod", "6", "--params", "walk.npz", "--format", "bvh",
               "--units", "m", "--rotation-order", "XYZ", "-o", "walk", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "are not exported" not in done.stderr           # a skeleton-only format: nothing about correctives
    b = read_bvh(tmp_path / "walk.bvh")
    assert b.joints[0].channels[3:] == ["Xrotation", "Yrotation", "Zrotation"]
    assert worst(b, eval_joints(lod6_model, walk) / 100.0, list(range(len(b.names)))) < TOL_CM / 100.0
    for args, message in ((["-o", "x.glb", "--units", "cm"], "--units cm: format 'glb' always writes m"),
                          (["-o", "x.bvh", "--bake-correctives"], "--bake-correctives needs a mesh"),
                          (["-o", "x.obj", "--skeleton", "mixamo"], "--skeleton applies to rigged formats")):
        done = mhr("export", "--assets", str(reference_dir), "--lod", "6", "--params", "walk.npz", *args, cwd=tmp_path)
        assert done.returncode == 5 and message in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
    assert not (tmp_path / "x.glb").exists() and not (tmp_path / "x.bvh").exists()


def test_manifest_options(tmp_path: Path, lod6_model, walk: Params, reference_dir: Path) -> None:  # noqa: ANN001
    write_params(tmp_path / "walk.npz", walk, lod6_model)
    (tmp_path / "jobs.json").write_text(json.dumps({"defaults": {"format": "bvh", "units": "m"}, "jobs": [
        {"params": "walk.npz", "output": "unity.bvh", "skeleton": "unity", "rest": "tpose"},
        {"params": "walk.npz", "output": "mhr.bvh", "rotation_order": "YXZ"}]}))
    done = mhr("export", "--assets", str(reference_dir), "--lod", "6", "--params", "jobs.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    unity, own = read_bvh(tmp_path / "unity.bvh"), read_bvh(tmp_path / "mhr.bvh")
    assert unity.names[0] == "Hips" and own.names[0] == "body_world"
    assert own.joints[1].channels[3:] == ["Yrotation", "Xrotation", "Zrotation"]
    assert worst(own, eval_joints(lod6_model, walk) / 100.0, list(range(len(own.names)))) < TOL_CM / 100.0
    (tmp_path / "bad.json").write_text(json.dumps({"jobs": [{"params": "walk.npz", "output": "x.bvh",
                                                             "skeleton": 3}]}))
    done = mhr("export", "--assets", str(reference_dir), "--lod", "6", "--params", "bad.json", cwd=tmp_path)
    assert done.returncode == 4 and "skeleton must be a name" in done.stderr
