"""The independent FBX reader (tests/fbx_reference.py): format parsing, SDK transform and curve
semantics, the real MHR LOD6 file, a Blender-made animated rig, and what it finds in ours.

``tests/interop/data/blender_rig.fbx`` and ``blender_rig.npz`` were made by Blender 4.2 with
``tests/interop/blender_fbx_rig.py`` (the blender-group test ``test_blender_fbx.py`` remakes them and
checks Blender still agrees); the npz holds Blender's own depsgraph-evaluated vertices and bone
heads at frames 1, 5, 10, 15, 20.

Blender → FBX mapping (exporter defaults: forward -Z, up Y, "All Local" scaling, all actions):
an FBX world point (x, y, z) in FBX units (cm, ``UnitScaleFactor`` 1) is the Blender point
(x, -z, y) / 100 in metres; the action's first frame (1) is FBX time 0, so frame f ↔ (f - 1) / 24 s.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.fbx_reference import (
    TICKS_PER_SECOND, FbxDocument, FbxNode, FbxScene, parse_fbx, read_fbx, write_fbx_document,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "interop" / "data"
BLENDER_FBX, BLENDER_NPZ = DATA / "blender_rig.fbx", DATA / "blender_rig.npz"
SAMPLE_LODS = [ROOT / "sample_assets" / f"lod{n}.fbx" for n in range(7)]


def fbx_to_blender(points: np.ndarray) -> np.ndarray:
    """FBX world (cm, Y up) → Blender world (m, Z up), for files Blender exported with defaults."""
    p = np.asarray(points, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1) / 100.0


# -- building small files ------------------------------------------------------------------------

def N(name: str, *props, types: str = "", children: list[FbxNode] | None = None) -> FbxNode:  # noqa: N802
    """A node; ``types`` defaults from the Python types (int → L, float → D, str → S)."""
    if not types:
        types = "".join("S" if isinstance(p, str) else "D" if isinstance(p, float) else "L" for p in props)
    return FbxNode(name, list(props), types, children or [])


def P(name: str, ptype: str, *values, flags: str = "") -> FbxNode:  # noqa: N802
    codes = "".join("S" if isinstance(v, str) else "D" if isinstance(v, float) else "I" for v in values)
    return FbxNode("P", [name, ptype, "", flags, *values], "SSSS" + codes)


def props70(*ps: FbxNode) -> FbxNode:
    return FbxNode("Properties70", [], "", list(ps))


def curve(cid: int, times_s: list[float], values: list[float], flags: list[int], slopes=None) -> FbxNode:  # noqa: ANN001
    data = np.zeros(4 * len(flags), np.float32) if slopes is None else np.asarray(slopes, np.float32)
    return N("AnimationCurve", cid, "\x00\x01AnimCurve", "", children=[
        N("Default", 0.0),
        FbxNode("KeyTime", [np.round(np.array(times_s) * TICKS_PER_SECOND).astype(np.int64)], "l"),
        FbxNode("KeyValueFloat", [np.array(values, np.float32)], "f"),
        FbxNode("KeyAttrFlags", [np.array(flags, np.int32)], "i"),
        FbxNode("KeyAttrDataFloat", [data], "f"),
        FbxNode("KeyAttrRefCount", [np.ones(len(flags), np.int32)], "i"),
    ])


def small_scene(template_rotation_active: int = 1) -> FbxDocument:
    """Two models and an animated translation: X constant, Y linear, Z cubic keys."""
    a = N("Model", 10, "a\x00\x01Model", "Null", children=[props70(
        P("Lcl Translation", "Lcl Translation", 1.0, 2.0, 3.0, flags="A"),
        P("PreRotation", "Vector3D", 0.0, 0.0, 90.0),
        P("Lcl Rotation", "Lcl Rotation", 0.0, 30.0, 0.0, flags="A"))])
    b = N("Model", 11, "b\x00\x01Model", "LimbNode", children=[props70(
        P("Lcl Translation", "Lcl Translation", 0.0, 1.0, 0.0, flags="A"),
        P("RotationActive", "bool", 0))])
    cn = N("AnimationCurveNode", 30, "T\x00\x01AnimCurveNode", "", children=[props70(
        P("d|X", "Number", 1.0, flags="A"), P("d|Y", "Number", 2.0, flags="A"), P("d|Z", "Number", 3.0, flags="A"))])
    objects = FbxNode("Objects", [], "", [
        a, b, N("AnimationStack", 20, "Take\x00\x01AnimStack", ""), N("AnimationLayer", 21, "L\x00\x01AnimLayer", ""), cn,
        curve(40, [0.0, 1.0, 2.0], [5.0, 7.0, 9.0], [0x2, 0x2 | 0x100, 0x2]),  # constant, then constant-next
        curve(41, [0.0, 2.0], [0.0, 10.0], [0x4, 0x4]),
        curve(42, [0.0, 1.0], [0.0, 1.0], [0x8, 0x8], slopes=[0, 0, 0, 0, 0, 0, 0, 0]),
    ])
    conns = FbxNode("Connections", [], "", [
        N("C", "OO", 10, 0), N("C", "OO", 11, 10), N("C", "OO", 21, 20), N("C", "OO", 30, 21),
        N("C", "OP", 30, 10, "Lcl Translation"), N("C", "OP", 40, 30, "d|X"), N("C", "OP", 41, 30, "d|Y"),
        N("C", "OP", 42, 30, "d|Z"),
    ])
    settings = FbxNode("GlobalSettings", [], "", [props70(
        P("UpAxis", "int", 2), P("UnitScaleFactor", "double", 2.54), P("TimeMode", "enum", 14),
        P("CustomFrameRate", "double", 50.0))])
    defs = FbxNode("Definitions", [], "", [N("ObjectType", "Model", children=[
        N("PropertyTemplate", "FbxNode", children=[props70(P("RotationActive", "bool", template_rotation_active))])])])
    return FbxDocument(7400, FbxNode("", [], "", [settings, defs, objects, conns]), False, 0)


# -- the format ----------------------------------------------------------------------------------

@pytest.mark.parametrize("version,compress", [(7400, False), (7400, True), (7500, False), (7700, True)])
def test_parser_reads_every_property_type(tmp_path: Path, version: int, compress: bool) -> None:
    """All 13 property types, nested children, 32- and 64-bit record headers, raw and zlib arrays."""
    arrays = {"f": np.array([1.5, -2.25], np.float32), "d": np.array([np.pi, -1e300]),
              "l": np.array([-(2**62), 7], np.int64), "i": np.array([-5, 2**31 - 1], np.int32),
              "b": np.array([True, False, True])}
    leaf = FbxNode("Leaf", [-12345, True, -7, 0.5, 2.5e-300, -(2**40), "naïve\x00\x01Class", b"\x00\xffraw",
                            *arrays.values()], "YCIFDLSRfdlib")
    doc = FbxDocument(version, FbxNode("", [], "", [FbxNode("Outer", [1], "I", [leaf, FbxNode("Empty", [], "")])]),
                      version >= 7500, 0)
    path = tmp_path / "all.fbx"
    write_fbx_document(doc, path, compress=compress)
    back = parse_fbx(path)
    assert back.version == version and back.wide_headers == (version >= 7500)
    assert back.compressed_arrays == (5 if compress else 0)
    (outer,) = back.root.children
    got = outer.find("Leaf")
    assert got.types == "YCIFDLSRfdlib"
    assert got.props[:8] == [-12345, True, -7, 0.5, 2.5e-300, -(2**40), "naïve\x00\x01Class", b"\x00\xffraw"]
    for value, want in zip(got.props[8:], arrays.values()):
        assert value.dtype == want.dtype
        np.testing.assert_array_equal(value, want)
    assert outer.find("Empty") is not None and outer.find("Empty").props == []


def test_parser_refuses_ascii_and_truncated_files(tmp_path: Path) -> None:
    from tests.fbx_reference import FbxFormatError

    (tmp_path / "a.fbx").write_text("; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n}\n")
    with pytest.raises(FbxFormatError, match="not a binary FBX"):
        parse_fbx(tmp_path / "a.fbx")
    data = BLENDER_FBX.read_bytes()
    (tmp_path / "t.fbx").write_bytes(data[: len(data) // 2])
    with pytest.raises(FbxFormatError):
        parse_fbx(tmp_path / "t.fbx")


def test_round_trip_keeps_a_real_file(tmp_path: Path) -> None:
    """Re-serialising Blender's file changes nothing the reader sees (a check on the writer used below)."""
    write_fbx_document(parse_fbx(BLENDER_FBX), tmp_path / "rt.fbx")
    a, b = read_fbx(BLENDER_FBX), read_fbx(tmp_path / "rt.fbx")
    for t in (0.0, 0.3, 0.7):
        np.testing.assert_array_equal(a.skinned_vertices(t), b.skinned_vertices(t))


# -- transform and curve semantics -----------------------------------------------------------------

def test_curves_constant_linear_cubic_and_settings(tmp_path: Path) -> None:
    path = tmp_path / "small.fbx"
    write_fbx_document(small_scene(), path)
    sc = read_fbx(path)
    assert sc.frame_rate == 50.0 and sc.unit_scale_factor == 2.54 and sc.up_axis == (2, 1)
    a = sc.by_name["a"]
    tx = lambda t: sc.prop_at(a, "Lcl Translation", t)  # noqa: E731
    assert tx(None) == (1.0, 2.0, 3.0)  # static value when not asked for a time
    assert tx(-1.0) == (5.0, 0.0, 0.0)  # before the first key: the first values
    assert tx(0.5)[0] == 5.0 and tx(1.5)[0] == 9.0  # constant, then constant-next (the next key's value)
    assert tx(0.5)[1] == pytest.approx(2.5, abs=1e-12) and tx(1.9)[1] == pytest.approx(9.5, abs=1e-12)
    assert tx(0.25)[2] == pytest.approx(3 * 0.25**2 - 2 * 0.25**3, abs=1e-7)  # zero slopes: smoothstep
    assert tx(5.0) == (9.0, 10.0, 1.0)  # after the last key: the last values


def test_rotation_active_order_and_pivots(tmp_path: Path) -> None:
    path = tmp_path / "small.fbx"
    write_fbx_document(small_scene(template_rotation_active=1), path)
    sc = read_fbx(path)
    a, b = sc.by_name["a"], sc.by_name["b"]
    want = Rotation.from_euler("xyz", [0, 0, 90], degrees=True) * Rotation.from_euler("xyz", [0, 30, 0], degrees=True)
    np.testing.assert_allclose(sc.local_matrix(a)[:3, :3], want.as_matrix(), atol=1e-12)
    # b's own RotationActive 0 beats the template; a's comes from the template (1)
    write_fbx_document(small_scene(template_rotation_active=0), path)
    off = read_fbx(path)
    np.testing.assert_allclose(off.local_matrix(a)[:3, :3],
                               Rotation.from_euler("y", 30, degrees=True).as_matrix(), atol=1e-12)
    assert read_fbx(path, honour_rotation_active=False).local_matrix(a)[0, 1] == pytest.approx(-1.0, abs=1e-12)
    np.testing.assert_allclose(sc.global_matrices()[b][:3, 3], (sc.local_matrix(a) @ [0, 1, 0, 1])[:3], atol=1e-12)
    # orders, pivots, offsets on one object
    obj = sc.objects[a]
    obj.properties.update({"RotationOrder": ("enum", 5), "PreRotation": ("Vector3D", (0.0, 0.0, 0.0)),
                           "Lcl Rotation": ("Lcl Rotation", (30.0, 40.0, 50.0)),
                           "Lcl Translation": ("Lcl Translation", (0.0, 0.0, 0.0))})
    np.testing.assert_allclose(sc.local_matrix(a)[:3, :3],
                               Rotation.from_euler("zyx", [50, 40, 30], degrees=True).as_matrix(), atol=1e-12)
    pivot = np.array([1.0, 2.0, 3.0, 1.0])
    obj.properties.update({"RotationPivot": ("Vector3D", tuple(pivot[:3])), "ScalingPivot": ("Vector3D", tuple(pivot[:3])),
                           "Lcl Scaling": ("Lcl Scaling", (2.0, 3.0, 4.0))})
    np.testing.assert_allclose(sc.local_matrix(a) @ pivot, pivot, atol=1e-12)  # both pivots stay put
    obj.properties["RotationOffset"] = ("Vector3D", (0.5, 0.0, 0.0))
    obj.properties["ScalingOffset"] = ("Vector3D", (0.0, 0.25, 0.0))
    # Soff acts inside the rotation, Roff outside it: the pivot moves by Roff + R · Soff
    R = Rotation.from_euler("zyx", [50, 40, 30], degrees=True).as_matrix()
    np.testing.assert_allclose(sc.local_matrix(a) @ pivot, pivot + np.r_[[0.5, 0, 0] + R @ [0, 0.25, 0], 0], atol=1e-12)


# -- the real MHR file -----------------------------------------------------------------------------

def test_real_lod6_structure(reference_dir: Path) -> None:
    sc = read_fbx(reference_dir / "lod6.fbx")
    assert sc.version == 7700 and sc.doc.wide_headers
    assert sc.id_types == {"L"} and sc.connection_types == {"SLL"}
    assert sc.count("Model", "LimbNode") == 126 and sc.count("Model", "Root") == 1
    assert sc.count("Model", "Null") == 77 and sc.count("Model", "Mesh") == 1  # Nulls: "Collision N" proxies
    assert len(sc.joints) == 127 and sc.joints[0] == "body_world"
    assert sc.count("Deformer", "Cluster") == 127 and sc.count("Deformer", "BlendShapeChannel") == 117
    assert sc.count("Geometry", "Shape") == 117 and sc.count("Pose") == 0
    assert sc.duplicate_connections == 2  # Skin → Geometry and BlendShape → Geometry are listed twice
    m = sc.mesh()
    assert m.model == "body_mesh" and m.vertices.shape == (595, 3) and len(m.polygons) == 1186
    assert len(m.clusters) == 127 and len(m.channels) == 117
    assert all(ch.deform_percent == 0.0 and list(ch.full_weights) == [100.0] for ch in m.channels)
    assert m.layers["LayerElementNormal"]["mapping"] == "ByVertice"  # per control point
    assert m.layer_per_corner("LayerElementNormal").shape == (3558, 3)
    assert sc.unit_scale_factor == 1.0 and sc.up_axis == (1, 1) and sc.frame_rate == 30.0
    rotation_active = {sc.models[sc.by_name[j]].prop("RotationActive") for j in sc.joints[1:]}
    assert rotation_active == {1}  # PreRotation is only honoured because of this


def test_real_lod6_rest_skinning_reproduces_the_mesh(reference_dir: Path, lod6_model) -> None:  # noqa: ANN001
    sc = read_fbx(reference_dir / "lod6.fbx")
    m = sc.mesh()
    world = sc.world_joints()
    assert max(np.abs(world[c.link] - c.transform_link).max() for c in m.clusters) < 1e-9
    assert max(np.abs(c.transform - np.eye(4)).max() for c in m.clusters) < 1e-9  # the mesh sits at the origin
    np.testing.assert_allclose(sc.skinned_vertices(), m.vertices, atol=1e-9)
    # the product's own loader read the same rest shape and the same blendshape deltas
    np.testing.assert_array_equal(lod6_model.mesh.vertices, m.vertices.astype(lod6_model.mesh.vertices.dtype))
    shapes = np.concatenate([lod6_model.mesh.identity_shapes, lod6_model.mesh.expression_shapes])
    full = np.stack([sc.morphed_vertices(m, weights={c.name: (100.0 if c is ch else 0.0) for c in m.channels})
                     - m.vertices for ch in m.channels])
    np.testing.assert_allclose(full, shapes, atol=1e-6)
    # the file's Transform is bone space (TransformLink⁻¹ here), not the mesh's world matrix
    assert max(np.abs(c.transform_file @ c.transform_link - np.eye(4)).max() for c in m.clusters) < 1e-9
    assert max(np.abs(c.transform_file - np.eye(4)).max() for c in m.clusters) > 100.0


def test_real_lod6_ignoring_rotation_active_changes_nothing_here(reference_dir: Path) -> None:
    """Every joint has RotationActive 1, so SDK and assimp semantics agree on this file."""
    a, b = read_fbx(reference_dir / "lod6.fbx"), read_fbx(reference_dir / "lod6.fbx", honour_rotation_active=False)
    wa, wb = a.world_joints(), b.world_joints()
    assert max(np.abs(wa[j] - wb[j]).max() for j in wa) == 0.0


# -- a Blender-made animated rig -----------------------------------------------------------------

@pytest.fixture(scope="module")
def blender_rig() -> tuple[FbxScene, dict, dict]:
    with np.load(BLENDER_NPZ) as z:
        arrays = {k: z[k] for k in z.files if k != "_meta"}
        meta = json.loads(str(z["_meta"]))
    return read_fbx(BLENDER_FBX), arrays, meta


def test_blender_rig_structure(blender_rig) -> None:  # noqa: ANN001
    sc, _, meta = blender_rig
    assert sc.version == 7400 and not sc.doc.wide_headers
    assert sc.id_types == {"L"} and sc.connection_types == {"SLL", "SLLS"}
    assert sc.frame_rate == 24.0 and int(sc.global_settings["TimeMode"]) == 11
    assert sc.unit_scale_factor == 1.0  # "All Local": the 100× lives in the root objects' Lcl Scaling
    assert sc.prop_at(sc.by_name["Rig"], "Lcl Scaling", None) == (100.0, 100.0, 100.0)
    assert [s.name for s in sc.stacks] == ["Rig|RigAction"]
    assert sc.joints == ["root", "mid", "tip", "side", "tip_end", "side_end"]  # + the exporter's leaf bones
    m = sc.mesh()
    assert m.vertices.shape == (110, 3) and [c.link for c in m.clusters] == ["root", "mid", "tip", "side"]
    assert [ch.name for ch in m.channels] == ["Bulge", "Twist"]
    # Blender writes one FullWeights entry per shape *vertex* (110 here); the SDK reads one per shape
    assert [len(ch.full_weights) for ch in m.channels] == [1, 1]
    assert len(sc.curve_times()) == 20 and sc.curve_times()[-1] == pytest.approx(19 / 24)
    pct = sc.blendshape_weights(m, 13 / 24)  # frame 14: the signed and > 100 % keys
    assert pct == {"Bulge": pytest.approx(-50.0, abs=1e-4), "Twist": pytest.approx(150.0, abs=1e-4)}
    assert meta["shape_keys"]["15"] == {"Bulge": pytest.approx(-0.43333333), "Twist": pytest.approx(1.41111111)}


def test_blender_rig_matches_blenders_evaluated_mesh(blender_rig) -> None:  # noqa: ANN001
    sc, arrays, meta = blender_rig
    np.testing.assert_allclose(fbx_to_blender(sc.skinned_vertices(None)), arrays["rest"], atol=1e-6)
    errors = {}
    for f in meta["frames"]:
        t = (f - 1) / meta["fps"]
        got = fbx_to_blender(sc.skinned_vertices(t))
        errors[f] = float(np.linalg.norm(got - arrays[f"mesh@{f}"], axis=1).max())
        world = sc.world_joints(t)
        heads = fbx_to_blender(np.array([world[b][:3, 3] for b in meta["bones"]]))
        np.testing.assert_allclose(heads, arrays[f"head@{f}"], atol=1e-6)
    assert max(errors.values()) < 1e-6, errors  # 1 µm (Blender evaluates in float32)
    assert np.abs(arrays["mesh@15"] - arrays["mesh@1"]).max() > 0.2  # it really moves
    # negative control: one frame off (t = f / fps) is centimetres away
    assert np.abs(fbx_to_blender(sc.skinned_vertices(10 / 24)) - arrays["mesh@10"]).max() > 0.01


# -- our files -----------------------------------------------------------------------------------

@pytest.mark.parametrize("path", SAMPLE_LODS[5:], ids=lambda p: p.name)
def test_sample_fbx_structure(path: Path) -> None:
    """What third-party readers meet in the product's FBX files (read here without complaint)."""
    sc = read_fbx(path)
    assert sc.version == 7400 and sc.count("Model", "LimbNode") + sc.count("Model", "Root") == 127
    assert sc.count("Deformer", "BlendShapeChannel") == 117
    world = sc.world_joints()
    m = sc.mesh()
    assert max(np.abs(world[c.link] - c.transform_link).max() for c in m.clusters) < 1e-9
    # FBX 7.x object ids, connection ends and KTime values are int64 ("L"): assimp 5.2 and Blender 4.2
    # both refuse "I" (the sample files were written so until the FBX writer was rebuilt)
    assert sc.id_types == {"L"} and sc.connection_types == {"SLL"}
    gs = {p.props[0]: p.types for p in parse_fbx(path).root.find("GlobalSettings").find("Properties70").children}
    assert gs["TimeSpanStart"] == "SSSSL" and gs["TimeSpanStop"] == "SSSSL"


@pytest.mark.parametrize("path", SAMPLE_LODS, ids=lambda p: p.name)
def test_sample_fbx_rest_skinning_reproduces_the_mesh(path: Path) -> None:
    """Each cluster's Transform is in bone space (TransformLink⁻¹ · mesh world, as the FBX SDK
    writes it): SDK-semantics skinning at the bind pose gives back the mesh."""
    sc = read_fbx(path)
    np.testing.assert_allclose(sc.skinned_vertices(), sc.mesh().vertices, atol=1e-4)


def test_blendshape_inbetweens_are_piecewise_linear() -> None:
    """A channel with in-between shapes at 50 % and 100 %: base → first → second, extrapolated past
    the ends (the single-shape rule p / FullWeight · δ, signed, is the one-segment case)."""
    from tests.fbx_reference import BlendShapeChannel, _inbetween

    idx = np.array([0])
    d50, d100 = np.array([[1.0, 0.0, 0.0]]), np.array([[3.0, 0.0, 0.0]])
    ch = BlendShapeChannel(1, "c", 0.0, np.array([50.0, 100.0]), [("a", idx, d50), ("b", idx, d100)])

    def delta(p: float) -> float:
        return sum(f * d[0, 0] for (_, d), f in _inbetween(ch, p))

    assert [delta(p) for p in (0.0, 25.0, 50.0, 75.0, 100.0, 150.0, -50.0)] == [0.0, 0.5, 1.0, 2.0, 3.0, 5.0, -1.0]
    single = BlendShapeChannel(2, "s", 0.0, np.array([100.0]), [("a", idx, d100)])
    assert [sum(f * d[0, 0] for (_, d), f in _inbetween(single, p)) for p in (-50.0, 150.0)] == [-1.5, 4.5]
