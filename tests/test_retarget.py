"""Standard skeletons and the T-pose rest: kept joints exact, folded skin measured, files that reproduce MHR."""
from __future__ import annotations

import json
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.cli import shared
from mhr_cli.errors import InvalidOutput
from mhr_cli.evaluate import RigOptions, pose_rig
from mhr_cli.export import write_export
from mhr_cli.formats import bvh as bvh_format
from tests.motion_synthetic import procedural_walk
from mhr_cli.params import Params, write_params
from mhr_cli.kinematics import LocalTRS, compose_world
from mhr_cli.retarget import MAPS, RESTS, SKELETONS, SMPL_JOINTS, TPOSE_BONES, World, fold_error, retarget, world_of
from tests.gltf_reader import GltfFile as GltfReader
from tests.test_bvh_reader import read_bvh

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
MIXAMO_NAMED = ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm",
                "LeftHand", "LeftHandThumb1", "LeftHandIndex1", "LeftHandMiddle1", "LeftHandRing1", "LeftHandPinky1",
                "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightHand", "RightToeBase")


@pytest.fixture(scope="module")
def walk(lod6_model) -> Params:  # noqa: ANN001
    p = procedural_walk(lod6_model, 24).params
    rng = np.random.default_rng(0)
    pose = p.pose.copy()
    # move the joints the standard skeletons fold, so folding has something to do
    names = lod6_model.parameter_names
    for n in ("l_lowarm_twist", "r_uparm_twist", "l_upleg_twist", "spine_bend0", "l_foot_lean0", "l_thumb0_rz",
              "r_pinky1_rz", "neck_twist"):
        pose[:, names.index(n)] += rng.uniform(-0.4, 0.4)
    return Params(p.identity, pose, p.expression + 0.2, 30.0, "walk")


@pytest.fixture(scope="module")
def rig(lod6_model, walk):  # noqa: ANN001, ANN201
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pose_rig(lod6_model, walk, RigOptions(correctives=False))


def test_maps() -> None:
    mix = MAPS["mixamo"]
    assert len(mix.joints) == 65 and all(n.startswith("mixamorig:") for n in mix.target_names)
    assert {f"mixamorig:{n}" for n in MIXAMO_NAMED} <= set(mix.target_names)
    assert len(MAPS["unity"].joints) == 55 and {"Hips", "Chest", "UpperChest", "LeftUpperArm", "LeftLittleDistal",
                                                "Jaw", "LeftToes"} <= set(MAPS["unity"].target_names)
    assert MAPS["smpl"].target_names == list(SMPL_JOINTS)
    for m in MAPS.values():
        assert len(set(m.target_names)) == len(m.target_names) and len(set(m.mhr_names)) == len(m.mhr_names)
    assert shared.SKELETON_CHOICES == SKELETONS and shared.REST_CHOICES == RESTS
    assert shared.UNIT_CHOICES == tuple(bvh_format.UNITS) and set(shared.ORDER_CHOICES) == set(bvh_format.ORDERS)


def quiet(rig, skeleton: str, rest: str = "model"):  # noqa: ANN001, ANN201
    """retarget without its (expected) fold-error warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return retarget(rig, skeleton, rest)


def test_hierarchies(rig) -> None:  # noqa: ANN001
    smpl = quiet(rig, "smpl")
    assert smpl.joint_names == list(SMPL_JOINTS) and smpl.parents.tolist() == SMPL_PARENTS
    mix = quiet(rig, "mixamo")
    parent = {n: (mix.joint_names[p] if p >= 0 else None) for n, p in zip(mix.joint_names, mix.parents)}
    for child, par in (("Hips", None), ("Spine", "Hips"), ("Spine2", "Spine1"), ("LeftShoulder", "Spine2"),
                       ("LeftHand", "LeftForeArm"), ("LeftHandThumb1", "LeftHand"), ("LeftUpLeg", "Hips"),
                       ("LeftToeBase", "LeftFoot"), ("HeadTop_End", "Head")):
        assert parent[f"mixamorig:{child}"] == (f"mixamorig:{par}" if par else None)
    assert retarget(rig, "mhr", "model") is rig


def composed(parents, tracks) -> World:  # noqa: ANN001
    """World transforms composed afresh from the local tracks (what a reader of the file computes)."""
    st = compose_world(np.asarray(parents), LocalTRS(tracks.translation, tracks.rotation, tracks.scale))
    return World(st.rotation, st.translation, st.scale)


def world_error(rig, out, names: list[str]) -> float:  # noqa: ANN001
    a, b = world_of(rig.pose), composed(out.parents, out.pose)
    idx = [rig.joint_names.index(n) for n in names]
    return max(float(np.abs(a.p[:, idx] - b.p).max()), float(np.abs(a.R[:, idx] - b.R).max()) * 100,
               float(np.abs(a.s[:, idx] - b.s).max()) * 100)


@pytest.mark.parametrize("skeleton", SKELETONS)
@pytest.mark.parametrize("rest", RESTS)
def test_kept_joints_keep_their_world_transforms(rig, skeleton: str, rest: str) -> None:  # noqa: ANN001
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = retarget(rig, skeleton, rest)
    names = rig.joint_names if skeleton == "mhr" else MAPS[skeleton].mhr_names
    assert world_error(rig, out, names) < 1e-9
    keep = [rig.joint_names.index(n) for n in names]
    np.testing.assert_array_equal(out.bind_world, rig.bind_world[keep])     # the skin's bind is MHR's
    np.testing.assert_allclose(np.linalg.norm(out.pose.quaternion, axis=-1), 1.0, atol=1e-12)
    # the joints' Euler angles are taken after the rest rotation: zero at rest
    np.testing.assert_allclose(out.rest.euler, 0.0, atol=1e-9)


def test_tpose_rest(rig) -> None:  # noqa: ANN001
    out = retarget(rig, "mhr", "tpose")
    rest, orig = composed(out.parents, out.rest), world_of(rig.rest)
    first = world_of(rig.pose)   # the bones are the animation's (its first frame)
    idx = {n: i for i, n in enumerate(rig.joint_names)}
    for a, b, direction in TPOSE_BONES:
        bone = rest.p[0, idx[b]] - rest.p[0, idx[a]]
        np.testing.assert_allclose(bone / np.linalg.norm(bone), direction, atol=1e-12)
    # every bone has the animation's length, the body stands where the rest does, the skin and the
    # animation are untouched
    par = rig.parents
    bones = np.flatnonzero((par >= 0) & (par[np.maximum(par, 0)] >= 0))
    np.testing.assert_allclose(np.linalg.norm(rest.p[0, bones] - rest.p[0, par[bones]], axis=-1),
                               np.linalg.norm(first.p[0, bones] - first.p[0, par[bones]], axis=-1), atol=1e-10)
    np.testing.assert_allclose(rest.p[0, idx["root"]], orig.p[0, idx["root"]], atol=1e-12)
    np.testing.assert_allclose(rest.R[0, idx["c_spine3"]], orig.R[0, idx["c_spine3"]], atol=1e-12)
    assert world_error(rig, out, rig.joint_names) < 1e-9
    for lod in rig.meshes:
        np.testing.assert_array_equal(out.meshes[lod].skin_indices, rig.meshes[lod].skin_indices)


def test_folded_weights_go_to_the_kept_joint(rig) -> None:  # noqa: ANN001
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = retarget(rig, "mixamo")
    m0, m1 = rig.meshes[6], out.meshes[6]
    np.testing.assert_allclose(m1.skin_weights.sum(axis=1), 1.0, atol=1e-6)
    assert m1.skin_indices.max() < len(out.joint_names)
    twist = rig.joint_names.index("l_uparm_twist2_proc")
    arm = out.joint_names.index("mixamorig:LeftArm")
    v = np.flatnonzero((m0.skin_indices == twist).any(axis=1) & (m0.skin_weights > 0).any(axis=1))
    assert len(v) and np.all((m1.skin_indices[v] == arm).any(axis=1))
    # SMPL: a finger's skin follows the hand joint (at the knuckles)
    smpl = quiet(rig, "smpl")
    index2 = rig.joint_names.index("l_index2")
    hand = smpl.joint_names.index("left_hand")
    v = np.flatnonzero(((rig.meshes[6].skin_indices == index2) & (rig.meshes[6].skin_weights > 0.5)).any(axis=1))
    assert len(v) and np.all(smpl.meshes[6].skin_indices[v, 0] == hand)


def lbs(mesh, world, inverse_bind, indices, weights, shape) -> np.ndarray:  # noqa: ANN001
    """Linear blend skinning of ``shape`` (V, 3), written out plainly, per frame."""
    out = []
    for f in range(world.s.shape[0]):
        M = np.zeros((len(world.s[f]), 4, 4))
        M[:, :3, :3] = world.R[f] * world.s[f][:, None, None]
        M[:, :3, 3] = world.p[f]
        M[:, 3, 3] = 1
        A = M @ inverse_bind
        x = np.concatenate([shape[f], np.ones((len(shape[f]), 1))], axis=1)
        out.append(np.einsum("vk,vkab,vb->va", weights, A[indices], x)[:, :3])
    return np.stack(out)


def test_fold_error_is_the_largest_vertex_difference(rig) -> None:  # noqa: ANN001
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = retarget(rig, "mixamo")
    mesh, new = rig.meshes[6], out.meshes[6]
    shape = mesh.points[None] + np.einsum("fm,mvc->fvc", mesh.weights,
                                          np.stack([m.dense(mesh.num_vertices) for m in mesh.morphs]))
    a = lbs(mesh, world_of(rig.pose), rig.inverse_bind, mesh.skin_indices, mesh.skin_weights, shape)
    b = lbs(new, composed(out.parents, out.pose), out.inverse_bind, new.skin_indices, new.skin_weights, shape)
    diff = np.linalg.norm(a - b, axis=-1)
    reported = out.provenance["skeleton"]["max_vertex_error_mm"]
    assert reported == pytest.approx(10 * diff.max(), abs=2e-3)      # float32 weights
    assert reported > 1.0                                             # twists and leans were moved
    text = " ".join(str(w.message) for w in caught)
    assert f"up to {reported:.2f} mm" in text and "folds 62 MHR joints" in text
    # nothing folded that moves: the error is exactly zero
    still = replace(rig, pose=rig.rest, parameters=rig.parameters[:1])
    mesh1 = replace(mesh, weights=mesh.weights[:1])
    assert fold_error(mesh1, world_of(still.pose), still.inverse_bind,
                      np.arange(len(rig.joint_names)))[0] == 0.0


@pytest.mark.parametrize("skeleton", ["mixamo", "unity", "smpl"])
def test_gltf_on_a_standard_skeleton(tmp_path: Path, lod6_model, walk: Params, skeleton: str) -> None:  # noqa: ANN001
    path = tmp_path / "a.glb"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_export(path, lod6_model, walk, options=RigOptions(fps=30.0, skeleton=skeleton, rest="tpose",
                                                                correctives=False))
    g = GltfReader(path)
    nodes = g.gltf.nodes
    smap = MAPS[skeleton]
    joints = lod6_model.evaluate(walk.identity, walk.pose, walk.expression, correctives=False).state.translation
    for f in (0, 11, 23):
        world = g.world_matrices(f / 30.0)
        for k, (mhr_name, name) in enumerate(smap.joints):
            node = next(i for i, n in enumerate(nodes) if n.name == name)
            np.testing.assert_allclose(world[node][:3, 3] * 100, joints[f, lod6_model.skeleton.index(mhr_name)],
                                       atol=2e-3)
    extras = g.gltf.asset.extras["mhr"]["source"]["skeleton"]
    assert extras["name"] == skeleton and extras["rest"] == "tpose" and extras["joints"] == len(smap.joints)
    # the skinned mesh is MHR's within the fold error the file reports
    posed = g.posed_vertices(11 / 30.0) * 100
    want = lod6_model.evaluate(walk.identity, walk.pose[11:12], walk.expression[11:12], correctives=False).vertices[0]
    err = np.linalg.norm(posed - want[g.attribute("_MHR_VERTEX").astype(int).ravel()], axis=1).max()
    assert err <= extras["max_vertex_error_mm"] / 10 + 2e-3


@pytest.mark.parametrize("skeleton", ["mixamo", "unity", "smpl"])
@pytest.mark.parametrize("rest", RESTS)
def test_bvh_on_a_standard_skeleton(tmp_path: Path, lod6_model, walk: Params, skeleton: str, rest: str) -> None:  # noqa: ANN001
    path = tmp_path / "a.bvh"
    write_export(path, lod6_model, walk, options=RigOptions(fps=30.0, skeleton=skeleton, rest=rest))
    b = read_bvh(path)
    smap = MAPS[skeleton]
    assert sorted(b.names) == sorted(smap.target_names)      # in the file's depth-first order
    mhr_of = dict(zip(smap.target_names, smap.mhr_names))
    joints = lod6_model.evaluate(walk.identity, walk.pose, walk.expression, correctives=False).state.translation
    idx = [lod6_model.skeleton.index(mhr_of[n]) for n in b.names]
    for f in (0, 11, 23):
        assert np.abs(b.world(f)[0] - joints[f, idx]).max() < 1e-3       # 0.01 mm
    if rest == "tpose":
        # zero rotations: the T-pose (arms along ±X)
        target = dict(zip(smap.mhr_names, smap.target_names))
        arm, fore = b.names.index(target["l_uparm"]), b.names.index(target["l_lowarm"])
        off = b.joints[fore].offset
        np.testing.assert_allclose(off / np.linalg.norm(off), [1, 0, 0], atol=1e-9)
        assert b.joints[fore].parent == arm


def test_usd_on_unity(tmp_path: Path, lod6_model, walk: Params) -> None:  # noqa: ANN001
    from pxr import Usd, UsdSkel

    path = tmp_path / "a.usda"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_export(path, lod6_model, walk, options=RigOptions(fps=30.0, skeleton="unity", rest="tpose",
                                                                correctives=False))
    stage = Usd.Stage.Open(str(path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/MHR/Skeleton"))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    assert list(skel.GetJointNamesAttr().Get()) == MAPS["unity"].target_names
    joints = lod6_model.evaluate(walk.identity, walk.pose, walk.expression, correctives=False).state.translation
    idx = [lod6_model.skeleton.index(m) for m in MAPS["unity"].mhr_names]
    for f in (0, 23):
        world = np.array(query.ComputeJointSkelTransforms(Usd.TimeCode(f)))
        np.testing.assert_allclose(world[:, 3, :3], joints[f, idx], atol=2e-3)
    rest = np.array(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))   # the rest: a T-pose
    arm, fore = (MAPS["unity"].mhr_names.index(n) for n in ("l_uparm", "l_lowarm"))
    bone = rest[fore, 3, :3] - rest[arm, 3, :3]
    np.testing.assert_allclose(bone / np.linalg.norm(bone), [1, 0, 0], atol=1e-6)


def test_mixamo_in_usd_keeps_its_names(tmp_path: Path, lod6_model, walk: Params, reference_dir: Path) -> None:  # noqa: ANN001
    """UsdSkel joint paths are identifiers (``mixamorig_Hips``); ``jointNames`` keep ``mixamorig:Hips``,
    and the file is still valid and skins as MHR's kept joints say."""
    from pxr import Usd, UsdSkel, UsdValidation

    write_params(tmp_path / "walk.npz", walk, lod6_model)
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "export", "--assets", str(reference_dir), "--lod", "6",
                           "--params", "walk.npz", "--skeleton", "mixamo", "-o", "w.usdc"], capture_output=True,
                          text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    stage = Usd.Stage.Open(str(tmp_path / "w.usdc"))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/MHR/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    names = list(skel.GetJointNamesAttr().Get())
    assert names == list(MAPS["mixamo"].target_names) and names[0] == "mixamorig:Hips"
    assert joints[0] == "mixamorig_Hips" and all(":" not in j for j in joints)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert list(UsdValidation.ValidationContext(validators).Validate(stage)) == []


def test_errors(rig) -> None:  # noqa: ANN001
    with pytest.raises(InvalidOutput, match="unknown skeleton 'bip01'"):
        retarget(rig, "bip01")
    with pytest.raises(InvalidOutput, match="unknown rest"):
        retarget(rig, "mhr", "apose")
    renamed = replace(rig, joint_names=[n.replace("l_uparm", "left_arm") for n in rig.joint_names])
    with pytest.raises(InvalidOutput, match="needs the MHR joint 'l_uparm'"):
        retarget(renamed, "mixamo")
    with pytest.raises(InvalidOutput, match="--rest tpose needs the MHR joint 'l_uparm'"):
        retarget(renamed, "mhr", "tpose")


def test_cli_reports_the_fold_error(tmp_path: Path, lod6_model, walk: Params, reference_dir: Path) -> None:  # noqa: ANN001
    write_params(tmp_path / "walk.npz", walk, lod6_model)
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "export", "--assets", str(reference_dir), "--lod", "6",
                           "--params", "walk.npz", "--skeleton", "smpl", "--rest", "tpose", "--no-correctives",
                           "--report", "r.json", "-o", "w.glb"], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "the smpl skeleton folds 103 MHR joints into their neighbours; the skin moves by up to" in done.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert any("skin moves by up to" in w for w in report["jobs"][0]["warnings"])
    g = GltfReader(tmp_path / "w.glb")
    assert [n.name for n in g.gltf.nodes[:24]] == list(SMPL_JOINTS)
