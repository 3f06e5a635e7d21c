"""FBX reader: the binary container, the rig semantics, and every way a file can be bad."""
from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from mhr_cli.formats.fbx.reader import MAX_INFLUENCES, _pack_influences, read_fbx_asset as read_fbx_rig
from mhr_cli.formats.fbx.binary import FbxNode, parse_fbx_bytes, write_fbx_bytes
from mhr_cli.errors import InvalidAsset
from mhr_cli.rotations import euler_xyz_to_matrix
from tests.fbx_factory import TinyRig


@pytest.fixture(scope="module")
def rig() -> TinyRig:
    return TinyRig()


@pytest.mark.parametrize("version", [7400, 7500, 7700])
def test_container_round_trip_32_and_64_bit_headers(version: int) -> None:
    arr = np.arange(100, dtype=np.float64)
    nodes = [FbxNode("Objects", [], [FbxNode("A", [1, 2**40, 1.5, "txt", b"raw", True, arr,
                                                    np.arange(5, dtype=np.int32)])])]
    v, root = parse_fbx_bytes(write_fbx_bytes(nodes, version))
    assert v == version
    a = root.find("Objects").find("A")
    assert a.props[:6] == [1, 2**40, 1.5, "txt", b"raw", True]
    np.testing.assert_array_equal(a.props[6], arr)  # 800 bytes: stored zlib-compressed
    np.testing.assert_array_equal(a.props[7], np.arange(5))


def test_reads_the_rig(tmp_path, rig: TinyRig) -> None:
    r = read_fbx_rig(rig.write(tmp_path / "r.fbx"))
    assert r.joint_names == rig.names  # the Null capsule is not a joint
    assert r.parents.tolist() == rig.parents
    np.testing.assert_allclose(r.offsets, rig.offsets)
    np.testing.assert_allclose(r.pre_rotations, euler_xyz_to_matrix(np.deg2rad(rig.prerot_deg)), atol=1e-12)
    assert r.faces.shape == (2 * len(rig.polygons), 3)  # quads fan-triangulated
    assert r.uvs is not None and r.uv_faces.shape == r.faces.shape
    np.testing.assert_allclose(r.bind_world, rig.world_matrices(), atol=1e-9)
    assert r.blendshapes.shape == (117, len(rig.vertices), 3)
    assert r.blendshape_names[:2] == ["shape_c_0", "shape_c_1"]
    np.testing.assert_allclose(r.blendshapes[3], rig.shapes[3][1], atol=1e-6)
    dense = np.zeros_like(rig.weights)
    np.put_along_axis(dense, r.skin_indices.astype(np.int64), r.skin_weights, axis=1)
    np.testing.assert_allclose(dense, rig.weights, atol=1e-6)
    assert np.all(np.diff(r.skin_weights, axis=1) <= 0)  # heaviest first


def test_lcl_rotation_is_folded_into_the_pre_rotation(tmp_path, rig: TinyRig) -> None:
    r = read_fbx_rig(rig.write(tmp_path / "r.fbx", lcl_rotation={3: [0, 30, 0]}))
    want = euler_xyz_to_matrix(np.deg2rad(rig.prerot_deg[3])) @ euler_xyz_to_matrix(np.deg2rad([0, 30, 0]))
    np.testing.assert_allclose(r.pre_rotations[3], want, atol=1e-12)


def test_unit_scale_converts_to_centimetres(tmp_path, rig: TinyRig) -> None:
    r = read_fbx_rig(rig.write(tmp_path / "r.fbx", unit_scale=100.0))  # file in metres
    np.testing.assert_allclose(r.offsets, rig.offsets * 100)
    np.testing.assert_allclose(r.vertices, rig.vertices * 100)


def test_no_skinned_mesh_is_a_clear_error(tmp_path, rig: TinyRig) -> None:
    with pytest.raises(InvalidAsset, match="no skinned mesh"):
        read_fbx_rig(rig.write(tmp_path / "r.fbx", with_skin=False))


def test_ascii_fbx_is_refused(tmp_path) -> None:
    p = tmp_path / "a.fbx"
    p.write_text("; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n}\n")
    with pytest.raises(InvalidAsset, match="ASCII FBX"):
        read_fbx_rig(p)


def test_not_an_fbx(tmp_path) -> None:
    p = tmp_path / "x.fbx"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(InvalidAsset, match="not a binary FBX"):
        read_fbx_rig(p)
    with pytest.raises(InvalidAsset, match="cannot read"):
        read_fbx_rig(tmp_path / "missing.fbx")


def test_every_truncation_is_a_clean_error(tmp_path, rig: TinyRig) -> None:
    data = write_fbx_bytes(rig.nodes(), 7400)
    # Every cut inside the node data (the footer after the last null record is optional).
    end_of_nodes = data.index(bytes.fromhex("fabcab09d0c8d466b176fb831cf7267e"))
    for cut in list(range(0, 400, 7)) + list(range(400, end_of_nodes - 13, 97)):
        with pytest.raises(InvalidAsset):
            read_fbx_rig(tmp_path / "t.fbx", data=data[:cut])


def test_corrupted_bytes_never_crash_or_hang(tmp_path, rig: TinyRig) -> None:
    data = bytearray(write_fbx_bytes(rig.nodes(), 7700))
    rng = np.random.default_rng(0)
    outcomes = set()
    for trial in range(300):
        bad = bytearray(data)
        for pos in rng.integers(27, len(data), size=rng.integers(1, 4)):
            bad[pos] = int(rng.integers(0, 256))
        try:
            read_fbx_rig("c.fbx", data=bytes(bad))
            outcomes.add("ok")
        except InvalidAsset as e:
            assert "c.fbx" in str(e)
            outcomes.add("error")
    assert "error" in outcomes


def test_corrupt_zlib_array_names_the_offset() -> None:
    good = write_fbx_bytes([FbxNode("Objects", [], [FbxNode("A", [np.arange(200.0)])])], 7400)
    i = good.index(b"d" + struct.pack("<II", 200, 1))  # the compressed double array
    bad = bytearray(good)
    bad[i + 13: i + 20] = b"\xff" * 7
    with pytest.raises(InvalidAsset, match="corrupted FBX at byte"):
        parse_fbx_bytes(bytes(bad), "z.fbx")
    # A decompression bomb that claims a huge size is refused without allocating it.
    bomb = zlib.compress(bytes(1 << 20))
    raw = bytearray(good[:i]) + b"d" + struct.pack("<III", 1 << 31, 1, len(bomb)) + bomb
    with pytest.raises(InvalidAsset):
        parse_fbx_bytes(bytes(raw), "z.fbx")


def test_pack_influences_truncates_to_eight_and_normalizes() -> None:
    V = 2
    vi = np.array([0] * 10 + [1])
    ji = np.array(list(range(10)) + [3])
    w = np.array([0.01, 0.2, 0.05, 0.3, 0.1, 0.02, 0.12, 0.08, 0.07, 0.05, 1.0])
    idx, wts = _pack_influences(vi, ji, w, V, "p", "m")
    assert idx.shape == (2, MAX_INFLUENCES)
    assert idx[0, 0] == 3 and idx[0, 1] == 1  # heaviest first
    assert 0 not in idx[0, :8].tolist()  # the two lightest (0.01 and 0.02) are dropped
    np.testing.assert_allclose(wts.sum(1), 1.0, atol=1e-6)
    with pytest.raises(InvalidAsset, match="vertex 1 .* no skin weights"):
        _pack_influences(vi[:10], ji[:10], w[:10], V, "p", "m")


def test_reference_lod6(reference_dir) -> None:
    r = read_fbx_rig(reference_dir / "lod6.fbx")
    assert len(r.joint_names) == 127 and r.joint_names[0] == "body_world" and r.joint_names[-1] == "c_head_null"
    assert r.vertices.shape == (595, 3) and r.faces.shape == (1186, 3)
    assert r.skin_indices.shape == (595, 4)
    assert r.blendshapes.shape == (117, 595, 3)
    assert r.blendshape_names == [f"shape_c_{i}" for i in range(117)]
    assert r.up_axis == 1 and r.unit_scale == 1.0 and r.version == 7700
