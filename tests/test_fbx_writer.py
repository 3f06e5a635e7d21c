"""mhr_cli.formats.fbx.writer.write_fbx_asset: deterministic, and read back exactly by our reader."""
from __future__ import annotations

import numpy as np

from mhr_cli.formats.fbx.reader import euler_xyz_degrees, read_fbx_asset
from mhr_cli.formats.fbx.writer import write_fbx_asset
from mhr_cli.rotations import matrix_to_euler_xyz


def _dense(rig):
    W = np.zeros((rig.vertices.shape[0], len(rig.joint_names)))
    np.put_along_axis(W, rig.skin_indices.astype(np.int64), rig.skin_weights.astype(np.float64), 1)
    return W


def test_round_trip_is_exact(tmp_path, default_model):
    from mhr_cli.assets import default_assets_dir

    rig = read_fbx_asset(default_assets_dir() / "lod6.fbx")
    out = tmp_path / "a.fbx"
    write_fbx_asset(rig, out)
    back = read_fbx_asset(out)
    assert back.joint_names == rig.joint_names and np.array_equal(back.parents, rig.parents)
    for k in ("offsets", "pre_rotations", "vertices", "faces", "bind_world", "blendshapes", "rest_scales"):
        assert np.allclose(getattr(back, k), getattr(rig, k), rtol=0, atol=1e-12), k
    assert np.allclose(_dense(back), _dense(rig), atol=1e-7)
    assert back.blendshape_names == rig.blendshape_names and back.up_axis == 1 and back.unit_scale == 1.0
    # Deterministic bytes.
    write_fbx_asset(rig, tmp_path / "b.fbx")
    assert out.read_bytes() == (tmp_path / "b.fbx").read_bytes()


def test_round_trip_of_the_official_rig(tmp_path, reference_dir):
    rig = read_fbx_asset(reference_dir / "lod6.fbx")
    write_fbx_asset(rig, tmp_path / "r.fbx")
    back = read_fbx_asset(tmp_path / "r.fbx")
    assert np.allclose(back.pre_rotations, rig.pre_rotations, atol=1e-12)
    assert np.allclose(back.vertices, rig.vertices, atol=1e-5)
    assert np.allclose(_dense(back), _dense(rig), atol=1e-6)
    assert np.allclose(back.blendshapes, rig.blendshapes, atol=1e-6)


def test_euler_conversion_handles_gimbal_lock():
    rng = np.random.default_rng(0)
    mats = [euler_xyz_degrees(a) for a in rng.uniform(-180, 180, (20, 3))]
    mats += [euler_xyz_degrees([a, 90.0, b]) for a, b in ((10, 20), (0, -30))]
    mats += [euler_xyz_degrees([a, -90.0, b]) for a, b in ((10, 20), (45, 0))]
    for R in mats:
        assert np.allclose(euler_xyz_degrees(np.degrees(matrix_to_euler_xyz(R))), R, atol=1e-9)
