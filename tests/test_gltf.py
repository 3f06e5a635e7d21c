"""Rigged glTF export: round trip through an independent glTF reading, Khronos validator, structure."""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.formats.gltf.writer import write_glb, write_gltf
from mhr_cli.params import Params, load_params
from tests.export_helpers import (ExportCase, coefficients, random_params, rig, validate, with_correctives,
                                  with_eight_influences)
from tests.gltf_reader import GltfFile

TOL_M = 1e-4  # the issue's bound: 1e-4 m


@dataclass
class Case(ExportCase):
    expect_correctives: bool = True   # compare with evaluate(correctives=...)
    path: Path | None = None


def _sam3d_params(sam3d_outputs) -> Params:  # noqa: ANN001
    s = sam3d_outputs["img_subj00"]
    return Params(s["shape_params"][None].astype(np.float64), s["mhr_model_params"][None].astype(np.float64),
                  s["expr_params"][None].astype(np.float64), None, "img_subj00")


def _export(case: Case, folder: Path) -> Path:
    path = folder / f"{case.name}{case.suffix}"
    job = rig({case.model.lod: case.model}, case.params, fps=case.params.fps or 30.0, **case.options)
    writer = write_glb if case.suffix == ".glb" else write_gltf
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        writer(path, job)
    case.path = path
    return path


def _cases(lod6, corr, eight, sam3d) -> list[Case]:  # noqa: ANN001
    neutral = load_params(None, lod6)
    anim = random_params(lod6, frames=5, seed=1, fps=24.0)
    return [
        Case("rest", lod6, neutral),
        Case("sam3d_pose", lod6, _sam3d_params(sam3d)),
        Case("random_pose", lod6, random_params(lod6, frames=1, seed=2)),
        Case("animation", lod6, anim),
        Case("animation_gltf", lod6, anim, suffix=".gltf"),
        Case("bake_identity_pose", lod6, _sam3d_params(sam3d), {"bake_identity": True}),
        Case("bake_identity_animation", lod6, anim, {"bake_identity": True}),
        Case("eight_influences_animation", eight, random_params(eight, frames=3, seed=3)),
        Case("correctives_pose", corr, random_params(corr, frames=1, seed=4)),
        Case("correctives_animation_baked", corr, random_params(corr, frames=4, seed=5), {"bake_correctives": True}),
        Case("correctives_animation_dropped", corr, random_params(corr, frames=4, seed=5), {},
             expect_correctives=False),
        Case("no_correctives_pose", corr, random_params(corr, frames=1, seed=4), {"correctives": False},
             expect_correctives=False),
    ]


@pytest.fixture(scope="module")
def exported(tmp_path_factory, lod6_model, reference_dir, sam3d_outputs) -> dict[str, Case]:  # noqa: ANN001
    folder = tmp_path_factory.mktemp("gltf")
    corr = with_correctives(lod6_model, reference_dir)
    eight = with_eight_influences(lod6_model)
    cases = _cases(lod6_model, corr, eight, sam3d_outputs)
    for c in cases:
        _export(c, folder)
    return {c.name: c for c in cases}


CASE_NAMES = ["rest", "sam3d_pose", "random_pose", "animation", "animation_gltf", "bake_identity_pose",
              "bake_identity_animation", "eight_influences_animation", "correctives_pose",
              "correctives_animation_baked", "correctives_animation_dropped", "no_correctives_pose"]


def round_trip_error(case: Case) -> float:
    """Max distance (m) between the file's own morph-then-skin result and ``Model.evaluate``."""
    f = GltfFile(case.path)
    p = case.params
    expected = case.model.evaluate(p.identity, p.pose, p.expression,
                                   correctives=case.expect_correctives).vertices.astype(np.float64) * 0.01
    src = f.attribute("_MHR_VERTEX")[:, 0].astype(np.int64)
    assert np.array_equal(np.unique(src), np.arange(case.model.mesh.num_vertices)), "every MHR vertex is exported"
    F = expected.shape[0]
    if F == 1:
        assert not f.gltf.animations
        return float(np.abs(f.posed_vertices() - expected[0][src]).max())
    anim = f.gltf.animations[0]
    times = f.accessor(anim.samplers[0].input)[:, 0]
    assert len(times) == F
    np.testing.assert_allclose(times, np.arange(F) / (p.fps or 30.0), atol=1e-6)
    return max(float(np.abs(f.posed_vertices(t) - expected[i][src]).max()) for i, t in enumerate(times))


@pytest.mark.parametrize("name", CASE_NAMES)
def test_round_trip_matches_evaluate(exported, name) -> None:  # noqa: ANN001
    assert round_trip_error(exported[name]) < TOL_M


def test_round_trip_detects_a_wrong_file(exported, tmp_path) -> None:  # noqa: ANN001
    """The comparison is not vacuous: evaluating other parameters against the file fails."""
    case = exported["random_pose"]
    other = Case("other", case.model, random_params(case.model, frames=1, seed=99), path=case.path)
    assert round_trip_error(other) > 1e-2


def test_khronos_validator_reports_no_errors(exported) -> None:  # noqa: ANN001
    paths = [c.path for c in exported.values()]
    reports = validate(paths)
    assert len(reports) == len(paths)
    for path, rep in reports.items():
        issues = rep["issues"]
        errors = [m for m in issues["messages"] if m["severity"] == 0]
        assert issues["numErrors"] == 0, (path, errors[:5])
        assert issues["numWarnings"] == 0, (path, [m for m in issues["messages"] if m["severity"] == 1][:5])
        assert not issues["truncated"]


def test_structure_skin_and_morph_targets(exported, lod6_model) -> None:  # noqa: ANN001
    f = GltfFile(exported["sam3d_pose"].path)
    g = f.gltf
    J = lod6_model.skeleton.num_joints
    assert g.asset.version == "2.0"
    assert [n.name for n in g.nodes[:J]] == lod6_model.skeleton.names
    skin = g.skins[0]
    assert skin.joints == list(range(J))
    ibm = f.accessor(skin.inverseBindMatrices).reshape(J, 4, 4).transpose(0, 2, 1)
    expected = lod6_model.inverse_bind.copy()
    expected[:, :3, 3] *= 0.01
    np.testing.assert_allclose(ibm, expected, atol=1e-6)
    mesh = g.meshes[0]
    prim = mesh.primitives[0]
    names = mesh.extras["targetNames"]
    morphs = g.asset.extras["mhr"]["morphs"]
    assert len(prim.targets) == len(names) == len(morphs) and names == [m["name"] for m in morphs]
    sources = list(dict.fromkeys(m["source"] for m in morphs))
    assert sources == lod6_model.mesh.identity_names + lod6_model.mesh.expression_sources
    for t in prim.targets:
        for attr in ("POSITION", "NORMAL"):
            acc = g.accessors[t[attr]]
            assert acc.bufferView is None and acc.sparse is not None, "morph targets are stored sparse only"
    s = exported["sam3d_pose"].params
    assert min(mesh.weights) >= 0.0 and max(mesh.weights) <= 1.0  # --morph-range unit (the default)
    got = coefficients(mesh.weights, morphs)
    np.testing.assert_allclose([got[n] for n in sources], np.r_[s.identity[0], s.expression[0]], atol=1e-6)
    # skin weights: normalised, unused slots are zero (index and weight)
    W = f.attribute("WEIGHTS_0")
    Jx = f.attribute("JOINTS_0")
    np.testing.assert_allclose(W.sum(1), 1.0, atol=2e-7)
    assert np.all(Jx[W == 0] == 0)
    assert np.all(np.diff(W, axis=1) <= 0), "heaviest influence first"
    extras = g.asset.extras["mhr"]
    assert extras["jointNames"] == lod6_model.skeleton.names
    assert extras["parameterNames"] == lod6_model.parameter_names
    assert extras["units"] == "m" and extras["lod"] == 6
    np.testing.assert_allclose(extras["parameters"]["pose"], s.pose[0])


def test_eight_influences_use_joints_1(exported) -> None:  # noqa: ANN001
    f = GltfFile(exported["eight_influences_animation"].path)
    W = np.concatenate([f.attribute("WEIGHTS_0"), f.attribute("WEIGHTS_1")], axis=1)
    assert (W > 0).sum(1).max() == 8
    np.testing.assert_allclose(W.sum(1), 1.0, atol=3e-7)
    attrs = GltfFile(exported["animation"].path).gltf.meshes[0].primitives[0].attributes
    assert getattr(attrs, "JOINTS_1", None) is None


def test_bake_identity_drops_identity_targets_and_keeps_zero_bind(exported, lod6_model) -> None:  # noqa: ANN001
    f = GltfFile(exported["bake_identity_animation"].path)
    morphs = f.gltf.asset.extras["mhr"]["morphs"]
    assert list(dict.fromkeys(m["source"] for m in morphs)) == lod6_model.mesh.expression_sources
    assert {m["kind"] for m in morphs} == {"expression"}
    ibm = f.accessor(f.gltf.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    expected = lod6_model.inverse_bind.copy()
    expected[:, :3, 3] *= 0.01
    np.testing.assert_allclose(ibm, expected, atol=1e-6)
    # the rest TRS holds the skeleton scale: it differs from the zero-parameter skeleton
    plain = GltfFile(exported["animation"].path)
    t_baked = np.array([n.translation for n in f.gltf.nodes[:-1]])
    t_plain = np.array([n.translation for n in plain.gltf.nodes[:-1]])
    assert np.abs(t_baked - t_plain).max() > 1e-4


def test_animation_channels_and_weights(exported) -> None:  # noqa: ANN001
    case = exported["animation"]
    g = GltfFile(case.path).gltf
    anim = g.animations[0]
    paths = {ch.target.path for ch in anim.channels}
    assert {"rotation", "weights"} <= paths
    mesh_node = len(g.nodes) - 1
    assert any(ch.target.path == "weights" and ch.target.node == mesh_node for ch in anim.channels)
    for s in anim.samplers:
        assert s.interpolation == "LINEAR"
        assert s.input == anim.samplers[0].input  # one shared time accessor


def test_correctives_as_morph_targets(exported) -> None:  # noqa: ANN001
    case = exported["correctives_animation_baked"]
    g = GltfFile(case.path).gltf
    names = g.meshes[0].extras["targetNames"]
    extra = [n for n in names if n.startswith("corrective_")]
    from mhr_cli.correctives import pose_features

    jp = case.model.joint_parameters(case.params.pose)
    active = np.flatnonzero(case.model.correctives.hidden(pose_features(jp)).max(0) > 0)
    assert [int(n.split("_")[1]) for n in extra] == active.tolist()
    assert g.asset.extras["mhr"]["correctives"] == "morph targets"
    assert GltfFile(exported["correctives_animation_dropped"].path).gltf.asset.extras["mhr"]["correctives"] == "dropped"
    # and the comparison needs them: without correctives the baked file would not match
    no_corr = Case("x", case.model, case.params, path=case.path, expect_correctives=False)
    assert round_trip_error(no_corr) > TOL_M


def test_dropped_correctives_warn(lod6_model, reference_dir, tmp_path) -> None:  # noqa: ANN001
    corr = with_correctives(lod6_model, reference_dir)
    with pytest.warns(UserWarning, match="correctives are not exported"):
        write_glb(tmp_path / "a.glb", rig({6: corr}, random_params(corr, frames=3)))


def test_bake_identity_rejects_varying_identity(lod6_model, tmp_path) -> None:  # noqa: ANN001
    from mhr_cli.errors import InvalidParameters

    p = random_params(lod6_model, frames=3)
    p = Params(np.random.default_rng(0).normal(size=(3, 45)), p.pose, p.expression, None, "varying")
    with pytest.raises(InvalidParameters, match="identity varies"):
        write_glb(tmp_path / "a.glb", rig({6: lod6_model}, p, bake_identity=True))
    assert list(tmp_path.iterdir()) == []


def test_deterministic_bytes(exported, tmp_path) -> None:  # noqa: ANN001
    for name in ("sam3d_pose", "animation_gltf", "correctives_animation_baked"):
        case = exported[name]
        again = Case(name, case.model, case.params, case.options, case.suffix)
        _export(again, tmp_path)
        assert again.path.read_bytes() == case.path.read_bytes(), name
        if case.suffix == ".gltf":
            assert again.path.with_suffix(".bin").read_bytes() == case.path.with_suffix(".bin").read_bytes()


def test_gltf_json_points_at_its_bin(exported) -> None:  # noqa: ANN001
    case = exported["animation_gltf"]
    doc = json.loads(case.path.read_text())
    assert doc["buffers"][0]["uri"] == case.path.with_suffix(".bin").name
    assert doc["buffers"][0]["byteLength"] == case.path.with_suffix(".bin").stat().st_size


def test_failing_write_leaves_nothing(lod6_model, tmp_path, monkeypatch) -> None:  # noqa: ANN001
    import mhr_cli.formats.gltf.buffers as gb

    def boom(self):  # noqa: ANN001, ANN202
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(gb.GltfBuilder, "binary", boom)
    with pytest.raises(RuntimeError):
        write_gltf(tmp_path / "a.gltf", rig({6: lod6_model}, load_params(None, lod6_model)))
    assert list(tmp_path.iterdir()) == []


# -- the default (embedded) model --------------------------------------------------------

@pytest.mark.parametrize("kind", ["rest", "pose", "animation", "animation_bake_correctives"])
def test_default_model_round_trip(default_model, tmp_path, kind) -> None:  # noqa: ANN001
    params = {"rest": load_params(None, default_model), "pose": random_params(default_model, frames=1, seed=7),
              "animation": random_params(default_model, frames=3, seed=8),
              "animation_bake_correctives": random_params(default_model, frames=2, seed=9)}[kind]
    baked = kind == "animation_bake_correctives"
    case = Case(kind, default_model, params, {"bake_correctives": True} if baked else {},
                expect_correctives=(kind != "animation"))
    _export(case, tmp_path)
    assert round_trip_error(case) < TOL_M
    rep = validate([case.path])[str(case.path)]
    assert rep["issues"]["numErrors"] == 0



def test_skin_merges_duplicate_joints_and_pads_with_zeros() -> None:
    from mhr_cli.formats.gltf.writer import _skin

    idx = np.array([[3, 3, 5, 9], [1, 2, 7, 7], [4, 0, 0, 0]])
    w = np.array([[0.3, 0.2, 0.5, 0.0], [0.6, 0.3, 0.05, 0.05], [1.0, 0, 0, 0]], np.float32)
    joints, weights = _skin(idx, w, 127)
    assert joints.dtype == np.uint8 and joints.shape == (3, 4)
    for row, (j, ww) in enumerate(zip(joints, weights)):
        got = {int(a): float(b) for a, b in zip(j, ww) if b > 0}
        want: dict[int, float] = {}
        for a, b in zip(idx[row], w[row]):
            if b > 0:
                want[int(a)] = want.get(int(a), 0.0) + float(b)
        assert got.keys() == want.keys()
        np.testing.assert_allclose([got[k] for k in want], [want[k] for k in want], atol=1e-6)
        assert np.all(j[ww == 0] == 0)
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-7)


def test_large_mesh_uses_32_bit_indices(lod6_model, tmp_path) -> None:  # noqa: ANN001
    """Past 65535 vertices (MHR's LOD0 has 73639) indices and sparse indices are 32-bit."""
    from mhr_cli.model import LodMesh, Model

    m = lod6_model.mesh
    copies = 111  # 595 × 111 = 66045 vertices
    V = m.num_vertices
    offsets = np.arange(copies)[:, None] * V
    shift = np.repeat(np.arange(copies) * 0.5, V)[:, None] * np.array([1.0, 0, 0])
    shapes = lambda s: np.tile(s, (1, copies, 1))  # noqa: E731
    mesh = LodMesh(0, np.tile(m.vertices, (copies, 1)) + shift,
                   (m.faces[None] + offsets[:, :, None]).reshape(-1, 3).astype(np.int32),
                   np.tile(m.skin_indices, (copies, 1)), np.tile(m.skin_weights, (copies, 1)),
                   shapes(m.identity_shapes[:2]), shapes(m.expression_shapes[:2]),
                   m.identity_names[:2], m.expression_names[:2])
    big = Model(lod6_model.definition, lod6_model.skeleton, mesh, lod6_model.bind_world, None, {}, [])
    p = random_params(lod6_model, frames=1, seed=21)
    params = Params(p.identity[:, :2], p.pose, p.expression[:, :2], None, "big")
    case = Case("big", big, params)
    _export(case, tmp_path)
    g = GltfFile(case.path).gltf
    prim = g.meshes[0].primitives[0]
    assert g.accessors[prim.indices].componentType == 5125  # UNSIGNED_INT
    assert g.accessors[prim.targets[0]["POSITION"]].sparse.indices.componentType == 5125
    assert round_trip_error(case) < TOL_M
    assert validate([case.path])[str(case.path)]["issues"]["numErrors"] == 0


def test_all_zero_blendshape_is_a_valid_empty_target(lod6_model, tmp_path) -> None:  # noqa: ANN001
    from mhr_cli.model import LodMesh, Model

    m = lod6_model.mesh
    ident = m.identity_shapes.copy()
    ident[0] = 0.0
    mesh = LodMesh(m.lod, m.vertices, m.faces, m.skin_indices, m.skin_weights, ident, m.expression_shapes,
                   m.identity_names, m.expression_names, m.uvs, m.uv_faces)
    model = Model(lod6_model.definition, lod6_model.skeleton, mesh, lod6_model.bind_world, None, {}, [])
    case = Case("zero_target", model, random_params(model, frames=1, seed=31))
    _export(case, tmp_path)
    g = GltfFile(case.path).gltf
    acc = g.accessors[g.meshes[0].primitives[0].targets[0]["POSITION"]]
    # one explicit zero entry: assimp 5.2 refuses accessors that have neither bufferView nor sparse
    assert acc.bufferView is None and acc.sparse.count == 1 and acc.min == [0, 0, 0] == acc.max
    assert np.all(GltfFile(case.path).accessor(g.meshes[0].primitives[0].targets[0]["POSITION"]) == 0)
    assert round_trip_error(case) < TOL_M
    issues = validate([case.path])[str(case.path)]["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
