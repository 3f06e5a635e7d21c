"""three.js (GLTFLoader + AnimationMixer + SkinnedMesh.getVertexPosition, in Node) shows our GLB
exports as ``mhr eval`` poses them, within 0.01 mm, at every frame.

One Node process poses every file of the module (``three_pose_batch``). three keeps glTF's vertex
split at UV seams and exposes ``_MHR_VERTEX`` as ``geometry.attributes._mhr_vertex``: each of its
vertices is compared with the MHR vertex it names.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pygltflib
import pytest

from mhr_cli.evaluate import influence_error, prune_influences
from mhr_cli.model import Model
from tests.export_helpers import coefficients, random_params, rig, with_eight_influences
from tests.gltf_reader import GltfFile
from tests.interop.gltf_cases import GlbCase, animation, rest, sam3d
from tests.threejs import ThreeUnavailable, node_binary, three_pose, three_pose_batch

TOL_CM = 1e-3  # 0.01 mm


@pytest.fixture(scope="module")
def three_available() -> None:
    try:
        node_binary()
    except ThreeUnavailable as e:
        pytest.fail(str(e))


def _cases(default: Model, lod6: Model, outputs: dict) -> list[GlbCase]:
    return [
        GlbCase("default-rest", default, rest(default)),
        GlbCase("default-sam3d-pose", default, sam3d(outputs)),
        GlbCase("default-animation", default, animation(default, sam3d(outputs, "img_subj01"), 4)),
        GlbCase("default-bake-identity-animation", default, animation(default, sam3d(outputs), 3),
                {"bake_identity": True}),
        GlbCase("lod6-sam3d-pose", lod6, sam3d(outputs)),
        GlbCase("lod6-animation", lod6, random_params(lod6, frames=5, seed=1, fps=24.0)),
        GlbCase("lod6-animation-gltf", lod6, random_params(lod6, frames=3, seed=2, fps=30.0), suffix=".gltf"),
        GlbCase("default-sam3d-signed", default, sam3d(outputs), {"morph_range": "signed"}),
        GlbCase("lod6-eight-pruned-to-four", with_eight_influences(lod6), sam3d(outputs), {"max_influences": 4}),
    ]


@pytest.fixture(scope="module")
def posed(three_available, default_model, lod6_model, sam3d_outputs, tmp_path_factory) -> dict[str, tuple]:  # noqa: ANN001
    folder = tmp_path_factory.mktemp("three")
    cases = _cases(default_model, lod6_model, sam3d_outputs)
    for c in cases:
        c.write(folder)
    runs = three_pose_batch([(c.path, c.times()) for c in cases])
    return {c.name: (c, r) for c, r in zip(cases, runs)}


CASE_NAMES = ["default-rest", "default-sam3d-pose", "default-animation", "default-bake-identity-animation",
              "lod6-sam3d-pose", "lod6-animation", "lod6-animation-gltf", "default-sam3d-signed"]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_three_poses_like_mhr_eval(posed: dict, name: str) -> None:
    case, run = posed[name]
    assert run.error is None, run.error
    assert len(run.meshes) == 1 and run.skinned["skinned"]
    mesh = run.skinned
    vid = run.mhr_vertex()
    assert vid is not None, "three did not expose _MHR_VERTEX"
    np.testing.assert_array_equal(vid, case.mhr_vertex())
    assert mesh["bones"] == 127
    assert mesh["morph_targets"] == len(GltfFile(case.path).gltf.asset.extras["mhr"]["morphs"])
    assert mesh["morph_targets_relative"] is True
    want = case.expected_cm()
    frames = run.frames()
    assert len(frames) == case.frames
    errors = []
    for f, got in enumerate(frames):
        err = float(np.linalg.norm(got * 100.0 - want[f][vid], axis=1).max())
        errors.append(err)
        assert err < TOL_CM, f"{name} frame {f}: three.js is {err * 10:.4g} mm from mhr eval"
    if case.animated:
        assert run.animations[0]["tracks"] > 0
        assert np.abs(want[-1] - want[0]).max() > 1.0  # the frames really differ
    print({"case": name, "vertices": mesh["vertices"], "max_error_mm": round(10 * max(errors), 6)})


@pytest.mark.parametrize("name", ["default-sam3d-pose", "default-sam3d-signed"])
def test_three_reads_the_files_morph_weights(posed: dict, name: str) -> None:
    """three applies mesh.weights as given. The default (unit range) file has every weight in
    [0, 1] and they add back to MHR's coefficients; ``--morph-range signed`` writes MHR's own
    coefficients, negative and > 1, which three also uses unclamped."""
    case, run = posed[name]
    infl = run.morph_influences[0][run.skinned["name"]]
    morphs = GltfFile(case.path).gltf.asset.extras["mhr"]["morphs"]
    got = coefficients(infl, morphs)
    names = list(dict.fromkeys(m["source"] for m in morphs))
    assert len(names) == len(case.params.identity[0]) + len(case.params.expression[0])
    want = np.r_[case.params.identity[0], case.params.expression[0]]
    np.testing.assert_allclose([got[n] for n in names], want, atol=1e-5)
    if name.endswith("signed"):
        assert (infl < 0).sum() > 0 and (infl > 1).sum() > 0
    else:
        assert infl.min() >= 0.0 and infl.max() <= 1.0 and (want < 0).sum() > 0 and (want > 1).sum() > 0


def test_three_draws_a_four_influence_export_like_its_pruned_skin(posed: dict) -> None:
    """``--max-influences 4`` (for three and other 4-influence engines) on an 8-influence skin:
    three draws the file's pruned, renormalised skin within 0.01 mm, and its distance to MHR's
    8-influence pose is the one the export's note reports."""
    case, run = posed["lod6-eight-pruned-to-four"]
    assert run.error is None
    assert "joints_1" not in run.skinned["attributes"]
    vid = run.mhr_vertex()
    got = run.frames()[0] * 100.0
    m = case.model
    idx, w = prune_influences(m.mesh.skin_indices, m.mesh.skin_weights, 4)
    pruned = Model(m.definition, m.skeleton, replace(m.mesh, skin_indices=idx, skin_weights=w), m.bind_world,
                   m.correctives, m.sources)
    p = case.params
    want_pruned = pruned.evaluate(p.identity, p.pose, p.expression).vertices[0][vid]
    assert np.linalg.norm(got - want_pruned, axis=1).max() < TOL_CM
    reported = rig({m.lod: m}, p, max_influences=4).notes[0]
    err, _, _ = influence_error(m, idx, w, p.identity, p.pose, p.expression, True)
    assert f"{err * 10:.3f} mm" in reported
    drawn = np.linalg.norm(got - case.expected_cm()[0][vid], axis=1).max()
    assert abs(drawn - err) < TOL_CM and err > 0.1


def _skin_with(gf: GltfFile, joints: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The file's static pose (metres) skinned with the given per-vertex joints and weights."""
    node_i = gf.skinned_mesh_node()
    node = gf.gltf.nodes[node_i]
    prim = gf.gltf.meshes[node.mesh].primitives[0]
    pos = gf.accessor(prim.attributes.POSITION)
    for lam, target in zip(gf.morph_weights(node_i, None), prim.targets or []):
        if lam != 0:
            pos = pos + lam * gf.accessor(target["POSITION"])
    world = gf.world_matrices(None)
    skin = gf.gltf.skins[node.skin]
    ibm = gf.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world[j] @ ibm[k] for k, j in enumerate(skin.joints)])
    ph = np.c_[pos, np.ones(len(pos))]
    return sum(weights[:, k:k + 1] * np.einsum("vab,vb->va", mats[joints[:, k].astype(np.int64)][:, :3], ph)
               for k in range(joints.shape[1]))


def test_three_skins_with_four_renormalised_influences_only(lod6_model: Model, tmp_path) -> None:  # noqa: ANN001
    """Finding: three maps JOINTS_0/WEIGHTS_0 to skinIndex/skinWeight, ignores JOINTS_1/WEIGHTS_1
    (kept as plain ``joints_1``/``weights_1`` attributes) and GLTFLoader rescales every vertex's four
    weights to sum 1 (``normalizeSkinWeights``). An 8-influence export (MHR's LOD0) is drawn with its
    first four influences renormalised — centimetres off the real pose."""
    eight = with_eight_influences(lod6_model)
    case = GlbCase("eight-influences", eight, random_params(eight, frames=1, seed=3))
    case.write(tmp_path)
    frames, run = three_pose(case.path)
    mesh = run.skinned
    assert {"joints_1", "weights_1", "skinIndex", "skinWeight"} <= set(mesh["attributes"])
    assert "skinIndex1" not in mesh["attributes"]
    assert mesh["influences_histogram"] == [0, 0, 0, 0, mesh["vertices"]]  # 4 of each vertex's 8
    gf = GltfFile(case.path)
    attrs = gf.gltf.meshes[0].primitives[0].attributes
    j0, w0 = gf.accessor(attrs.JOINTS_0), gf.accessor(attrs.WEIGHTS_0)
    j1, w1 = gf.accessor(attrs.JOINTS_1), gf.accessor(attrs.WEIGHTS_1)
    got = frames[0] * 100.0
    first_four = _skin_with(gf, j0, w0 / w0.sum(1, keepdims=True)) * 100.0
    assert np.linalg.norm(got - first_four, axis=1).max() < TOL_CM
    all_eight = _skin_with(gf, np.c_[j0, j1], np.c_[w0, w1]) * 100.0
    np.testing.assert_allclose(all_eight, case.expected_cm()[0][case.mhr_vertex()], atol=TOL_CM)
    assert np.linalg.norm(got - all_eight, axis=1).max() > 1.0  # > 1 cm off the 8-influence pose


def test_three_tool_sees_a_shifted_file(posed: dict, tmp_path) -> None:  # noqa: ANN001
    """Negative control: the same file with its root moved by 0.02 mm fails the tolerance."""
    case, _ = posed["lod6-sam3d-pose"]
    g = pygltflib.GLTF2().load(str(case.path))
    root = g.scenes[g.scene or 0].nodes[0]
    t = g.nodes[root].translation or [0.0, 0.0, 0.0]
    g.nodes[root].translation = [t[0] + 2e-5, t[1], t[2]]
    shifted = tmp_path / "shifted.glb"
    g.save(str(shifted))
    frames, _ = three_pose(shifted)
    err = np.linalg.norm(frames[0] * 100.0 - case.expected_cm()[0][case.mhr_vertex()], axis=1).max()
    assert TOL_CM < err < 3e-3


def test_three_tool_reports_unavailable_install_step(monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(ThreeUnavailable, match="apt-get install -y nodejs npm"):
        node_binary()


