"""FBX export: read back by our own reader and by an independent one, against ``Model.evaluate``.

``tests/fbx_reference.py`` was written from the FBX documentation without looking at our
reader or writer; it evaluates the file the way the FBX SDK does (local transform chain,
clusters' Transform/TransformLink, blendshape channels, linear curves).
"""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.assets import load_model
from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.formats.fbx.reader import euler_xyz_degrees, read_fbx_animation, read_fbx_asset
from mhr_cli.kinematics import LocalTRS, compose_world
from mhr_cli.model import Model
from mhr_cli.params import Params
from mhr_cli.rotations import euler_xyz_to_matrix, matrix_to_euler_xyz
from tests.export_helpers import random_params
from tests.fbx_reference import parse_fbx, read_fbx
from tests.reference import linear_blend_skinning

TOL_CM = 0.01  # 1e-4 m


def _arr(x):  # noqa: ANN001, ANN202
    return next(iter(x.values())) if isinstance(x, dict) else x


def export(model: Model, params: Params, path: Path, **options) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_export(path, model, params, options=RigOptions(fps=params.fps or 30.0, **options))
    return path


def want(model: Model, params: Params) -> np.ndarray:
    """What the file must show: correctives baked for one pose, not in an animation (no --bake-correctives)."""
    return model.evaluate(params.identity, params.pose, params.expression,
                          correctives=params.num_frames == 1).vertices.astype(np.float64)


def own_reader_vertices(path: Path) -> np.ndarray:
    """Every frame's posed vertices from our reader: the rig, its take, MHR's LBS (morph then skin)."""
    rig = read_fbx_asset(path)
    anim = read_fbx_animation(path)
    R = np.matmul(anim.pre_rotation[None], euler_xyz_degrees(anim.rotation))
    state = compose_world(rig.parents, LocalTRS(anim.translation, R, anim.scaling[..., 0]))
    link = rig.bind_world
    A = np.matmul(state.matrices(), np.linalg.inv(np.where(np.isnan(link), np.eye(4), link))[None])
    weights = anim.deform_percent / 100.0
    rest = rig.vertices[None] + np.einsum("fs,svc->fvc", weights, rig.blendshapes)
    return np.concatenate([linear_blend_skinning(rest[f], rig.skin_indices, rig.skin_weights, A[f:f + 1])
                           for f in range(len(anim.times))])


@pytest.fixture(scope="module")
def models(reference_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Model]:
    """The default model at LOD1, the real LOD6, and the real LOD3 and LOD5 (from extra_lods/)."""
    folder = tmp_path_factory.mktemp("real-lods")
    for name in ("compact_v6_1.model", "corrective_activation.npz", "lod6.fbx", "face_expression_names.tsv"):
        (folder / name).symlink_to(reference_dir / name)
    for lod in (3, 5):
        (folder / f"lod{lod}.fbx").symlink_to(reference_dir / "extra_lods" / f"lod{lod}.fbx")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {"default": load_model(None, 1), "real6": load_model(folder, 6), "real3": load_model(folder, 3),
                "real5": load_model(folder, 5)}


@pytest.mark.parametrize("name", ["default", "real6", "real3", "real5"])
@pytest.mark.parametrize("frames", [1, 4])
def test_round_trip_through_both_readers(models, name, frames, tmp_path) -> None:  # noqa: ANN001
    model = models[name]
    params = random_params(model, frames, seed=frames, fps=24.0 if frames > 1 else None)
    path = export(model, params, tmp_path / f"{name}.fbx")
    expected = want(model, params)
    ours = own_reader_vertices(path)
    if frames == 1:  # a single pose's take holds it for one frame: keys at 0 and 1/fps, the same pose
        assert len(ours) == 2
        np.testing.assert_array_equal(ours[0], ours[1])
        ours = ours[:1]
    assert ours.shape == expected.shape
    assert np.abs(ours - expected).max() < TOL_CM
    scene = read_fbx(path)
    for f in range(frames):
        got = _arr(scene.skinned_vertices(f / (params.fps or 30.0)))
        assert np.abs(got - expected[f]).max() < TOL_CM, f


@pytest.mark.parametrize("option", ["bake_identity", "bake_correctives"])
def test_shared_rig_options(models, option, tmp_path) -> None:  # noqa: ANN001
    """``--bake-identity`` (identity in the rest shape and skeleton) and ``--bake-correctives`` (pose
    correctives as channels driven per frame), every frame through the independent reader."""
    model = models["default"]
    assert model.correctives is not None
    params = random_params(model, 4, seed=11, fps=24.0)
    if option == "bake_identity":
        params = Params(params.identity[:1], params.pose, params.expression, params.fps)
        mask = model.definition.scale_mask()
        params.pose[:, mask] = params.pose[:1, mask]
    path = export(model, params, tmp_path / f"{option}.fbx", **{option: True})
    expected = model.evaluate(params.identity, params.pose, params.expression,
                              correctives=option == "bake_correctives").vertices
    scene = read_fbx(path)
    errors = [np.abs(_arr(scene.skinned_vertices(f / 24.0)) - expected[f]).max() for f in range(4)]
    assert max(errors) < TOL_CM, errors
    assert np.abs(own_reader_vertices(path) - expected).max() < TOL_CM
    channels = read_fbx_animation(path).channel_names
    if option == "bake_identity":
        assert not any(c.startswith("id_") for c in channels)
    else:
        assert any(c.startswith("corrective_") for c in channels)


def test_pruned_influences(models, tmp_path) -> None:  # noqa: ANN001
    """``--max-influences 4`` on an 8-influence skin: at most 4 clusters per vertex, and the file
    is the pruned skin exactly."""
    from dataclasses import replace

    from mhr_cli.evaluate import prune_influences
    from tests.export_helpers import with_eight_influences

    model = with_eight_influences(models["real6"])
    params = random_params(model, 2, seed=12, fps=24.0)
    path = export(model, params, tmp_path / "four.fbx", max_influences=4)
    rig = read_fbx_asset(path)
    assert int((rig.skin_weights > 0).sum(1).max()) == 4
    idx, w = prune_influences(model.mesh.skin_indices, model.mesh.skin_weights, 4)
    pruned = Model(model.definition, model.skeleton, replace(model.mesh, skin_indices=idx, skin_weights=w),
                   model.bind_world, model.correctives, model.sources)
    expected = pruned.evaluate(params.identity, params.pose, params.expression, correctives=False).vertices
    scene = read_fbx(path)
    for f in range(2):
        assert np.abs(_arr(scene.skinned_vertices(f / 24.0)) - expected[f]).max() < TOL_CM


def test_metres_keep_the_numbers(models, tmp_path) -> None:  # noqa: ANN001
    model = models["real6"]
    params = random_params(model, 3, seed=5, fps=30.0)
    cm = read_fbx(export(model, params, tmp_path / "cm.fbx"))
    m = read_fbx(export(model, params, tmp_path / "m.fbx", units="m"))
    assert cm.unit_scale_factor == 1.0 and m.unit_scale_factor == 100.0
    expected = want(model, params)
    for f in range(3):
        # the reference reader returns file units: metres here
        assert np.abs(_arr(m.skinned_vertices(f / 30.0)) * 100.0 - expected[f]).max() < TOL_CM
    assert np.abs(own_reader_vertices(tmp_path / "m.fbx") - expected).max() < TOL_CM


def test_structure_ids_names_and_settings(models, tmp_path) -> None:  # noqa: ANN001
    model = models["real6"]
    params = random_params(model, 5, seed=6, fps=29.97)
    path = export(model, params, tmp_path / "s.fbx", morph_range="signed")
    scene = read_fbx(path)
    assert scene.id_types == {"L"}, scene.id_types            # 64-bit ids, as Blender and assimp require
    assert scene.connection_types <= {"SLL", "SLLS"}, scene.connection_types
    assert scene.count("Model", "LimbNode") + scene.count("Model", "Root") == 127
    assert scene.count("Deformer", "BlendShapeChannel") == 117
    assert scene.count("AnimationStack") == 1 and scene.frame_rate == pytest.approx(29.97)
    rig = read_fbx_asset(path)
    # the official expression names name the channels; the FBX's own shape name stays in mhr_shape
    assert rig.blendshape_names[45] == "browLowerer_L" and rig.blendshape_names[:45] == model.mesh.identity_names
    channel = next(o for o in scene.objects_of("Deformer", "BlendShapeChannel") if o.name == "browLowerer_L")
    assert channel.prop("mhr_shape") == "shape_c_45"
    meta = json.loads(next(o for o in scene.objects_of("Model", "Mesh")).prop("mhr"))
    assert meta["format"] == "mhr-fbx/1" and meta["frames"] == 5 and len(meta["jointNames"]) == 127
    # joints keep MHR's pre-rotation and rest offsets exactly
    for j in (5, 40, 100):
        np.testing.assert_allclose(rig.offsets[j], model.skeleton.offsets[j], atol=1e-12)
        np.testing.assert_allclose(rig.pre_rotations[j], model.skeleton.pre_rotations[j], atol=1e-12)


def test_deterministic_bytes(models, tmp_path) -> None:  # noqa: ANN001
    model = models["real6"]
    params = random_params(model, 3, seed=7, fps=30.0)
    a = export(model, params, tmp_path / "a.fbx").read_bytes()
    b = export(model, params, tmp_path / "b.fbx").read_bytes()
    assert a == b


def test_unit_range_keeps_every_weight_in_unit_interval(models, tmp_path) -> None:  # noqa: ANN001
    model = models["real6"]
    params = random_params(model, 4, seed=8, fps=30.0, identity_sigma=2.0)
    path = export(model, params, tmp_path / "u.fbx")
    anim = read_fbx_animation(path)
    assert anim.deform_percent.min() >= 0.0 and anim.deform_percent.max() <= 100.0 + 1e-9
    assert any(n.endswith("_neg") for n in anim.channel_names) and any(n.endswith("_pos") for n in anim.channel_names)
    np.testing.assert_allclose(own_reader_vertices(path), want(model, params), atol=TOL_CM)
    signed = read_fbx_animation(export(model, params, tmp_path / "s.fbx", morph_range="signed"))
    assert signed.deform_percent.min() < 0.0 and len(signed.channel_names) == 117


def test_euler_conversion_handles_gimbal_lock() -> None:
    rng = np.random.default_rng(0)
    mats = [euler_xyz_degrees(a) for a in rng.uniform(-180, 180, (20, 3))]
    mats += [euler_xyz_degrees([a, 90.0, b]) for a, b in ((10, 20), (0, -30))]
    mats += [euler_xyz_degrees([a, -90.0, b]) for a, b in ((10, 20), (45, 0))]
    for R in mats:
        assert np.allclose(euler_xyz_degrees(np.degrees(matrix_to_euler_xyz(R))), R, atol=1e-9)
    assert np.allclose(euler_xyz_to_matrix(np.zeros(3)), np.eye(3))


def test_cli_writes_fbx_per_lod(tmp_path, reference_dir) -> None:  # noqa: ANN001
    from click.testing import CliRunner

    from mhr_cli.cli import main

    folder = tmp_path / "assets"
    folder.mkdir()
    for name in ("compact_v6_1.model", "lod6.fbx"):
        (folder / name).symlink_to(reference_dir / name)
    shutil.copy(reference_dir / "extra_lods" / "lod5.fbx", folder / "lod5.fbx")
    r = CliRunner().invoke(main, ["export", "--assets", str(folder), "--lod", "all", "-o", str(tmp_path / "b.fbx")])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in tmp_path.glob("b_lod*.fbx")) == ["b_lod5.fbx", "b_lod6.fbx"]
    assert read_fbx_asset(tmp_path / "b_lod5.fbx").vertices.shape == (971, 3)


@pytest.mark.parametrize("skeleton,rest", [("mixamo", "tpose"), ("unity", "model"), ("smpl", "tpose")])
def test_standard_skeletons(models, skeleton, rest, tmp_path) -> None:  # noqa: ANN001
    """``--skeleton``/``--rest`` in FBX: every kept joint at MHR's world position in every frame (the
    independent reader), zero Lcl Rotation at the rest (the rest's rotations are the PreRotations),
    and the skin the folded one of :func:`mhr_cli.retarget.retarget`."""
    from mhr_cli.evaluate import pose_rig
    from mhr_cli.retarget import retarget, skeleton_map

    model = models["default"]
    params = random_params(model, 3, seed=13, fps=24.0)
    path = export(model, params, tmp_path / f"{skeleton}.fbx", skeleton=skeleton, rest=rest)
    smap = skeleton_map(skeleton, list(model.skeleton.names))
    posed = model.evaluate(params.identity, params.pose, params.expression, correctives=False)
    scene = read_fbx(path)
    assert sorted(scene.world_joints()) == sorted(smap.target_names)
    index = {n: i for i, n in enumerate(model.skeleton.names)}
    for f in range(3):
        world = scene.world_joints(f / 24.0)
        for mhr_name, target in zip(smap.mhr_names, smap.target_names):
            np.testing.assert_allclose(world[target][:3, 3], posed.joints[f, index[mhr_name]], atol=TOL_CM)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        folded = retarget(pose_rig(model, params, RigOptions(fps=24.0)), skeleton, rest)
    # the folded skin moves vertices by at most what retarget reports, and the file shows exactly that skin
    bound_cm = folded.provenance["skeleton"]["max_vertex_error_mm"] / 10.0
    for f in range(3):
        got = _arr(scene.skinned_vertices(f / 24.0))
        err = np.linalg.norm(got - posed.vertices[f], axis=1).max()
        assert err <= bound_cm + TOL_CM, (f, err, bound_cm)
    assert np.abs(own_reader_vertices(path) - np.stack([_arr(scene.skinned_vertices(f / 24.0))
                                                        for f in range(3)])).max() < TOL_CM
    if rest == "tpose":  # at the T-pose rest every joint's Lcl Rotation is zero: its rotation is its PreRotation
        g = parse_lcl_rotations(path)
        assert max(np.abs(v).max() for v in g.values()) < 1e-6


def parse_lcl_rotations(path: Path) -> dict[str, np.ndarray]:
    """Each joint model's default ``Lcl Rotation`` (degrees), as written."""
    doc = parse_fbx(path)
    out = {}
    for m in doc.root.find("Objects").find_all("Model"):
        if m.props[2] in ("LimbNode", "Root"):
            for p in m.find("Properties70").children:
                if p.props[0] == "Lcl Rotation":
                    out[m.props[1].split("\x00")[0]] = np.array(p.props[4:7], float)
    return out


def test_what_the_sdk_and_every_loader_need(models, tmp_path) -> None:  # noqa: ANN001
    """Issue 15's root causes, pinned: geometry arrays are doubles (the Autodesk FBX SDK crashes on
    float32 ones), the BindPose lists the mesh and exactly the clustered joints at their TransformLink
    (FBXLoader and Blender reset a listed joint without a cluster to its bind matrix: single poses
    1 m off), and a single pose's take spans one frame (0..0 made assimp report -2e10 ticks)."""
    from mhr_cli.formats.fbx.binary import parse_fbx as parse_nodes

    model = models["real6"]
    params = random_params(model, 1, seed=4)
    path = export(model, params, tmp_path / "pose.fbx")
    from mhr_cli.evaluate import pose_rig
    from mhr_cli.formats.fbx.writer import FbxOptions, write_fbx

    small = tmp_path / "float32.fbx"  # the sample assets' options: geometry rounded to float32
    write_fbx(small, pose_rig(model, params, RigOptions()), options=FbxOptions(normals=False, mesh_dtype=np.float32))
    _, root = parse_nodes(small)
    vertices = next(root.find("Objects").find_all("Geometry")).find("Vertices").props[0]
    assert vertices.dtype == np.float64 and np.array_equal(vertices, vertices.astype(np.float32))
    _, root = parse_nodes(path)
    objects = root.find("Objects")
    for geo in objects.find_all("Geometry"):
        for name in ("Vertices", "Normals", "UV"):
            for node in [geo.find(name)] + [c.find(name) for c in geo.children if c.name.startswith("LayerElement")]:
                if node is not None:
                    assert node.props[0].dtype == np.float64, (name, node.props[0].dtype)
    scene = read_fbx(path)
    clustered = {c.link: c.transform_link for c in scene.mesh().clusters}
    bind = scene.bind_pose()
    assert set(bind) == set(clustered) | {"mhr_body"} and len(clustered) < len(scene.world_joints())
    for name, link in clustered.items():
        np.testing.assert_allclose(bind[name], link, atol=1e-9)
    (stack,) = [n for n in objects.children if n.name == "AnimationStack"]
    props = {p.props[0]: p.props[4] for p in stack.find("Properties70").children}
    assert props["LocalStart"] == 0 and props["LocalStop"] == round(46_186_158_000 / 30.0)
