"""assimp (Debian's libassimp 5.2.5, through tests/interop/assimp_probe.cpp) reads our files as an
engine pipeline would: what loads, what it refuses and with which message, and whether what it
draws (``AssimpScene.pose``) is what ``mhr eval`` says.

Every GLB and FBX the product exports loads with the right counts and poses within 0.01 mm;
the assimp quirks the exporters work around are pinned by tests of their own (negative animated
morph weights read as 0, accessors without bufferView or sparse refused, PreRotation helper
nodes double-applied by animations unless ``AI_CONFIG_IMPORT_FBX_PRESERVE_PIVOTS`` is off).
"""
from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.model import Model
from tests.export_helpers import random_params, with_eight_influences
from tests.fbx_reference import read_fbx
from tests.gltf_reader import GltfFile
from tests.interop.assimp_scene import AssimpImportError, AssimpUnavailable, assimp_scene, build_probe
from tests.interop.gltf_cases import GlbCase, animation, fill_null_accessors, null_accessors, rest, sam3d

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parent / "data"
TOL_CM = 1e-3  # 0.01 mm
NULL_ACCESSOR = r"GLTF2: data is null when extracting data from accessors\[(\d+)\]"
ID_REFUSAL = r"FBX-DOM \(TOK_KEY, offset 0x[0-9a-f]+\) failed to parse ID, unexpected data type, expected L\(ong\) \(binary\)"


@pytest.fixture(scope="module")
def probe() -> Path:
    """The compiled probe; a missing compiler or libassimp-dev fails the tests (never skips)."""
    try:
        return build_probe()
    except AssimpUnavailable as e:
        pytest.fail(str(e))


def compare_glb(case: GlbCase, probe: Path) -> list[float]:  # noqa: ARG001
    """Max error (cm) of assimp's pose vs mhr eval at every frame, vertices mapped by _MHR_VERTEX
    (assimp keeps glTF's vertex order under aiProcess_Triangulate)."""
    scene = assimp_scene(case.path)
    assert scene.num_meshes == 1 and scene.num_bones == 127
    (mesh,) = scene.meshes
    vid = case.mhr_vertex()
    assert len(mesh.vertices) == len(vid)
    np.testing.assert_allclose(mesh.vertices, GltfFile(case.path).accessor(
        GltfFile(case.path).gltf.meshes[0].primitives[0].attributes.POSITION), atol=0)
    want = case.expected_cm()
    errors = []
    for f, t in enumerate(case.times()):
        got = scene.pose(t)[mesh.name] * 100.0
        errors.append(float(np.linalg.norm(got - want[f][vid], axis=1).max()))
    return errors


@pytest.fixture(scope="module")
def glb_cases(default_model: Model, lod6_model: Model, sam3d_outputs: dict, tmp_path_factory) -> dict[str, GlbCase]:  # noqa: ANN001
    folder = tmp_path_factory.mktemp("assimp")
    cases = [
        GlbCase("default-rest", default_model, rest(default_model)),
        GlbCase("default-sam3d-pose", default_model, sam3d(sam3d_outputs)),
        GlbCase("default-bake-identity-animation", default_model,
                animation(default_model, sam3d(sam3d_outputs, "img_subj01"), 4), {"bake_identity": True}),
        GlbCase("default-animation", default_model, animation(default_model, sam3d(sam3d_outputs, "img_subj01"), 4)),
        GlbCase("default-animation-signed", default_model,
                animation(default_model, sam3d(sam3d_outputs, "img_subj01"), 4), {"morph_range": "signed"}),
        GlbCase("lod6-sam3d-pose", lod6_model, sam3d(sam3d_outputs)),
        GlbCase("lod6-animation", lod6_model, animation(lod6_model, sam3d(sam3d_outputs), 3)),
        GlbCase("lod6-bake-identity-animation", lod6_model, animation(lod6_model, sam3d(sam3d_outputs), 3),
                {"bake_identity": True}),
    ]
    for c in cases:
        c.write(folder)
    return {c.name: c for c in cases}


# -- our GLB exports -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["default-rest", "default-sam3d-pose", "default-bake-identity-animation",
                                  "default-animation", "lod6-sam3d-pose", "lod6-animation",
                                  "lod6-bake-identity-animation"])
def test_assimp_poses_glb_like_mhr_eval(glb_cases: dict, probe: Path, name: str) -> None:
    case = glb_cases[name]
    assert null_accessors(case.path) == []  # every morph target accessor holds data
    errors = compare_glb(case, probe)
    assert max(errors) < TOL_CM, f"{name}: assimp is {10 * max(errors):.4g} mm from mhr eval"
    scene = assimp_scene(case.path)
    g = pygltflib.GLTF2().load(str(case.path))
    assert scene.num_morph_targets == len(g.meshes[0].primitives[0].targets)
    if case.animated:
        trs = {c.target.node for c in g.animations[0].channels if c.target.path != "weights"}
        assert scene.num_channels == len(trs) and scene.num_morph_channels == 1
        assert scene.animations[0].ticks_per_second == 1000.0  # assimp's glTF keys are in milliseconds
    print({"case": name, "max_error_mm": round(10 * max(errors), 6)})


def test_assimp_clamps_negative_animated_morph_weights_to_zero(glb_cases: dict, probe: Path) -> None:
    """Why ``--morph-range unit`` is the default: with signed weights (``--morph-range signed``)
    assimp's morph channel is max(file weight, 0) (weights above 1 are kept), so signed identity
    animations come out wrong."""
    case = glb_cases["default-animation-signed"]
    scene = assimp_scene(case.path)
    gf = GltfFile(case.path)
    node = gf.skinned_mesh_node()
    seen_negative = seen_large = False
    for t in case.times():
        file_w = gf.morph_weights(node, t)
        np.testing.assert_allclose(scene.morph_weights(0, t), np.maximum(file_w, 0.0), atol=1e-6)
        seen_negative |= bool((file_w < 0).any())
        seen_large |= bool((file_w > 1).any())
    assert seen_negative and seen_large
    assert max(compare_glb(case, probe)) > 1.0  # centimetres off


def test_assimp_refuses_an_accessor_without_data(glb_cases: dict, probe: Path, tmp_path: Path) -> None:
    """Why every morph target accessor holds data: legal glTF that leaves an accessor without
    bufferView and sparse (all zeros) makes assimp 5.2 refuse the whole file, naming it."""
    case = glb_cases["lod6-sam3d-pose"]
    g = pygltflib.GLTF2().load(str(case.path))
    index = g.meshes[0].primitives[0].targets[0]["NORMAL"]
    g.accessors[index].sparse = None
    broken = tmp_path / "no-data.glb"
    g.save(str(broken))
    assert null_accessors(broken) == [index]
    with pytest.raises(AssimpImportError) as err:
        assimp_scene(broken)
    match = re.fullmatch(NULL_ACCESSOR, err.value.message)
    assert match and int(match.group(1)) == index, err.value.message
    fixed = GlbCase(case.name, case.model, case.params, case.options, tmp_path / "filled.glb")
    assert fill_null_accessors(broken, fixed.path) == 1
    assert max(compare_glb(fixed, probe)) < TOL_CM


def test_assimp_reads_second_influence_set(lod6_model: Model, probe: Path, tmp_path: Path) -> None:
    """Unlike three.js, assimp reads JOINTS_1/WEIGHTS_1: an 8-influence skin poses exactly."""
    eight = with_eight_influences(lod6_model)
    p = random_params(eight, frames=1, seed=3)
    case = GlbCase("eight", eight, type(p)(np.zeros_like(p.identity), p.pose, p.expression, None), {"bake_identity": True})
    case.write(tmp_path)
    scene = assimp_scene(case.path)
    assert scene.meshes[0].influences().max() == 8
    assert max(compare_glb(case, probe)) < TOL_CM


def test_assimp_tool_sees_a_shifted_file(glb_cases: dict, probe: Path, tmp_path: Path) -> None:
    """Negative control: the root joint moved by 0.02 mm must fail the tolerance."""
    case = glb_cases["default-rest"]
    g = pygltflib.GLTF2().load(str(case.path))
    root = g.scenes[g.scene or 0].nodes[0]
    t = g.nodes[root].translation or [0.0, 0.0, 0.0]
    g.nodes[root].translation = [t[0], t[1] + 2e-5, t[2]]
    shifted = GlbCase(case.name, case.model, case.params, case.options, tmp_path / "shifted.glb")
    g.save(str(shifted.path))
    assert TOL_CM < max(compare_glb(shifted, probe)) < 3e-3


def test_probe_build_fails_loudly_naming_the_package(monkeypatch, tmp_path: Path) -> None:  # noqa: ANN001
    monkeypatch.setenv("MHR_TOOL_CACHE", str(tmp_path))
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(AssimpUnavailable, match="apt-get install -y g\\+\\+ libassimp-dev"):
        build_probe()


# -- FBX -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("lod", range(7))
def test_assimp_reads_sample_fbx(probe: Path, lod: int) -> None:
    """The embedded model's own FBX files load (64-bit ids, bone-space cluster Transforms) and,
    every weight 0, skin to their mesh."""
    path = ROOT / "sample_assets" / f"lod{lod}.fbx"
    scene = assimp_scene(path)
    ref = read_fbx(path)
    (mesh,) = scene.meshes
    assert scene.num_morph_targets == 117
    rest = scene.pose(None, normalize=True, weights={mesh.name: np.zeros(len(mesh.anim_meshes))})[mesh.name]
    np.testing.assert_allclose(rest, ref.mesh().vertices[ref.mesh().polygon_vertices], atol=TOL_CM)


def fbx_cases(default_model: Model, lod6_model: Model, folder: Path) -> list[tuple[str, Model, object, Path]]:
    out = []
    for name, model in (("default", default_model), ("lod6", lod6_model)):
        for frames in (1, 4):
            params = random_params(model, frames, seed=20 + frames, fps=24.0 if frames > 1 else None)
            path = folder / f"{name}-{frames}.fbx"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                write_export(path, model, params, options=RigOptions(fps=params.fps or 30.0))
            out.append((f"{name}-{frames}", model, params, path))
    return out


def test_assimp_poses_fbx_like_mhr_eval(default_model: Model, lod6_model: Model, probe: Path, tmp_path: Path) -> None:
    """Our FBX exports: counts, and the skinned + morphed mesh within 0.01 mm at every frame (with
    ``AI_CONFIG_IMPORT_FBX_PRESERVE_PIVOTS`` off for animations: see the next test)."""
    from scipy.spatial import cKDTree

    for name, model, params, path in fbx_cases(default_model, lod6_model, tmp_path):
        F = params.num_frames
        scene = assimp_scene(path, preserve_pivots=F == 1)
        (mesh,) = scene.meshes
        ref = read_fbx(path)
        assert scene.num_meshes == 1 and scene.num_bones == ref.count("Deformer", "Cluster")
        assert scene.num_morph_targets == ref.count("Deformer", "BlendShapeChannel")
        assert scene.num_morph_channels == 1  # the take's DeformPercent curves
        joint_nodes = {c.parent for c in ref.connections if c.prop in ("Lcl Translation", "Lcl Rotation",
                                                                         "Lcl Scaling")}
        assert scene.num_channels == (len(joint_nodes) if F > 1 else 0), name
        (anim,) = scene.animations  # a single pose's take holds it for one frame (it spanned 0..0: -2e10 ticks)
        assert anim.duration == (F - 1 if F > 1 else 1.0) and anim.ticks_per_second == (params.fps or 30.0), name
        want = model.evaluate(params.identity, params.pose, params.expression, correctives=F == 1).vertices
        for f in range(F):
            got = scene.pose(f / (params.fps or 30.0), normalize=True)[mesh.name]
            err = max(cKDTree(want[f]).query(got)[0].max(), cKDTree(got).query(want[f])[0].max())
            assert err < TOL_CM, (name, f, err)


def test_assimp_pivot_helpers_break_fbx_animation(default_model: Model, lod6_model: Model, probe: Path,
                                                  tmp_path: Path) -> None:
    """assimp 5.2's default keeps FBX pivots: a joint with a PreRotation gets "$AssimpFbx$_Translation"
    and "_PreRotation" helper nodes, yet its animation channel holds the full local transform, so an
    engine playing it applies the offset and pre-rotation twice (MHR's own FBX files have the same
    PreRotations). Engines built on assimp turn the option off, which the test above does."""
    from scipy.spatial import cKDTree

    (name, model, params, path) = fbx_cases(default_model, lod6_model, tmp_path)[3]  # lod6, 4 frames
    scene = assimp_scene(path)
    assert any(n.name.endswith("$AssimpFbx$_PreRotation") for n in scene.nodes)
    want = model.evaluate(params.identity, params.pose, params.expression, correctives=False).vertices
    got = scene.pose(1 / params.fps, normalize=True)[scene.meshes[0].name]
    assert cKDTree(want[1]).query(got)[0].max() > 10.0


def test_assimp_reads_real_mhr_fbx(reference_dir: Path, probe: Path) -> None:
    path = reference_dir / "lod6.fbx"
    scene = assimp_scene(path)
    ref = read_fbx(path)
    m = ref.mesh()
    assert scene.version == "5.2.4"  # Debian's 5.2.5 reports 5.2.4 (the version header was not bumped)
    assert scene.metadata["UnitScaleFactor"] == 1 and scene.metadata["UpAxis"] == 1
    assert scene.metadata["SourceAsset_FormatVersion"] == "7700"
    assert scene.num_meshes == 1 and scene.num_bones == 127 and scene.animations == []
    (mesh,) = scene.meshes
    assert (mesh.face_sizes == 3).all() and len(mesh.face_sizes) == 1186
    # one assimp vertex per polygon corner, in PolygonVertexIndex order
    np.testing.assert_array_equal(mesh.vertices, m.vertices[m.polygon_vertices].astype(np.float32))
    # 82 joints have a PreRotation: assimp keeps 60 of them as "$AssimpFbx$_PreRotation" helper nodes
    # and folds the rest into the joint's own matrix; the world transforms agree either way
    assert sum(any(ref.prop_at(ref.by_name[j], "PreRotation", None)) for j in ref.joints) == 82
    assert sum("$AssimpFbx$_PreRotation" in n.name for n in scene.nodes) == 60
    world = scene.world_transforms()
    joints = ref.world_joints()
    assert max(np.abs(world[j] - joints[j]).max() for j in joints) < 1e-4
    # Findings: the file lists Skin and BlendShape → Geometry twice and assimp does not deduplicate:
    # every blendshape comes twice (234 anim meshes); each gets mWeight 1.0 although DeformPercent is 0
    # (assimp 5.2 sets 1.0 for single-shape channels): an engine drawing mWeight shows all 117 shapes.
    assert scene.num_morph_targets == 2 * 117
    names = [a.name for a in mesh.anim_meshes]
    assert names[:117] == names[117:] == [c.name for c in m.channels]
    assert {a.weight for a in mesh.anim_meshes} == {1.0}
    drawn = scene.pose(None)[mesh.name]
    assert np.linalg.norm(drawn - mesh.vertices, axis=1).max() > 1.0
    # the rest pose (all weights 0) skinned at bind reproduces the mesh, and shape k at 100 % = FBX's
    zero = np.zeros(len(mesh.anim_meshes))
    rest = scene.pose(None, weights={mesh.name: zero})[mesh.name]
    err = float(np.linalg.norm(rest - mesh.vertices, axis=1).max())
    assert err < TOL_CM
    k = 45  # the first expression
    one = zero.copy()
    one[k] = 1.0
    want = ref.skinned_vertices(weights={c.name: (100.0 if i == k else 0.0) for i, c in enumerate(m.channels)})
    np.testing.assert_allclose(scene.pose(None, weights={mesh.name: one})[mesh.name], want[m.polygon_vertices],
                               atol=TOL_CM)
    print({"case": "real lod6.fbx rest", "max_error_mm": round(10 * err, 6)})


def test_assimp_reads_blender_fbx_animation(probe: Path) -> None:
    """Blender's animated rig: assimp turns DeformPercent curves into one morph channel ("Tube*0",
    weights = percent / 100, signed and > 1 kept), keeps cluster weights unnormalised, and — weights
    normalised as Blender does — draws Blender's own evaluated mesh within 1 µm."""
    from tests.test_fbx_reference import fbx_to_blender

    scene = assimp_scene(DATA / "blender_rig.fbx")
    ref = read_fbx(DATA / "blender_rig.fbx")
    with np.load(DATA / "blender_rig.npz") as z:
        blender = {k: z[k] for k in z.files}
    meta = json.loads(str(blender["_meta"]))
    m = ref.mesh()
    (mesh,) = scene.meshes
    (anim,) = scene.animations
    assert anim.ticks_per_second == 24.0 and anim.duration == 19.0  # FBX keys in frames
    assert scene.metadata["FrameRate"] == 11 and scene.metadata["CustomFrameRate"] == 24
    assert [c.node for c in anim.channels] == ["Rig", "mid", "root", "side", "tip"]
    assert [c.name for c in anim.morph_channels] == ["Tube*0"]
    assert [a.name for a in mesh.anim_meshes] == ["Bulge", "Twist"] and {a.weight for a in mesh.anim_meshes} == {1.0}
    np.testing.assert_allclose(scene.morph_weights(0, 13 / 24), [-0.5, 1.5], atol=1e-6)
    errors = []
    for f in meta["frames"]:
        t = (f - 1) / meta["fps"]
        got = fbx_to_blender(scene.pose(t, normalize=True)[mesh.name])
        errors.append(float(np.linalg.norm(got - blender[f"mesh@{f}"][m.polygon_vertices], axis=1).max()))
    assert max(errors) < 1e-6, errors
    # unnormalised (as assimp hands the weights over) the vertices whose weights sum to 0.8 shrink
    raw = fbx_to_blender(scene.pose(0.0)[mesh.name])
    off = np.linalg.norm(raw - blender["mesh@1"][m.polygon_vertices], axis=1)
    total = np.zeros(len(m.vertices))
    for c in m.clusters:
        np.add.at(total, c.indexes, c.weights)
    short = np.abs(total[m.polygon_vertices] - 1.0) > 1e-3
    assert off[~short].max() < 1e-6 and off[short].min() > 0.01
