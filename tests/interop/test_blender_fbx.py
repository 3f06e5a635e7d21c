"""Blender (bpy 4.2) imports FBX and BVH files with default options — the blender group.

Run: ``python -m pytest -m blender tests/interop`` (first run creates the bpy venv, see conftest).

* ``blender_fbx_rig.py`` remakes the animated rig of tests/interop/data and checks that the
  committed fixture is still what Blender makes, and that the independent FBX evaluator
  (tests/fbx_reference.py) matches Blender's evaluation of the freshly made file;
* ``blender_import.py`` imports that FBX, the real MHR ``lod6.fbx``, our ``sample_assets`` FBX and a hand-written BVH, and dumps evaluated meshes, bone heads/tails, shape
  keys, fps and actions.

Blender's FBX importer turns the file's Y-up cm into Z-up metres on the objects' matrices:
an FBX world point (x, y, z) shows at (x, -z, y) · UnitScaleFactor / 100. Its BVH importer keeps
BVH units as Blender units and turns (x, y, z) into (x, -z, y).
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.fbx_reference import read_fbx
from tests.test_fbx_reference import BLENDER_FBX, BLENDER_NPZ, fbx_to_blender

pytestmark = pytest.mark.blender

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
TOL_M = 1e-6  # 1 µm: Blender evaluates in float32


def run(python: Path, script: str, *args: str) -> subprocess.CompletedProcess:
    done = subprocess.run([str(python), str(HERE / script), *map(str, args)], capture_output=True, text=True,
                          timeout=600)
    return done


def blender_import(python: Path, path: Path, frames: list[int], out: Path) -> tuple[dict[str, np.ndarray], dict]:
    done = run(python, "blender_import.py", path, out, "--frames", ",".join(map(str, frames)))
    assert done.returncode == 0, f"Blender could not import {path.name}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    with np.load(out) as z:
        return {k: z[k] for k in z.files if k != "_meta"}, json.loads(str(z["_meta"]))


@pytest.fixture(scope="module")
def fresh_rig(blender_python: Path, tmp_path_factory) -> tuple[Path, dict, dict]:  # noqa: ANN001
    folder = tmp_path_factory.mktemp("rig")
    fbx, npz = folder / "rig.fbx", folder / "rig.npz"
    done = run(blender_python, "blender_fbx_rig.py", fbx, npz)
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(npz) as z:
        return fbx, {k: z[k] for k in z.files if k != "_meta"}, json.loads(str(z["_meta"]))


def test_fixture_is_what_blender_makes(fresh_rig) -> None:  # noqa: ANN001
    _, arrays, meta = fresh_rig
    with np.load(BLENDER_NPZ) as z:
        committed = {k: z[k] for k in z.files if k != "_meta"}
        assert json.loads(str(z["_meta"])) == meta
    assert committed.keys() == arrays.keys()
    for k in arrays:
        np.testing.assert_allclose(arrays[k], committed[k], atol=1e-7, err_msg=k)


def test_fbx_reference_matches_blender_on_a_fresh_export(fresh_rig) -> None:  # noqa: ANN001
    fbx, arrays, meta = fresh_rig
    sc = read_fbx(fbx)
    errors = []
    for f in meta["frames"]:
        got = fbx_to_blender(sc.skinned_vertices((f - 1) / meta["fps"]))
        errors.append(float(np.linalg.norm(got - arrays[f"mesh@{f}"], axis=1).max()))
    assert max(errors) < TOL_M, errors
    print({"case": "fbx_reference vs Blender (fresh rig)", "max_error_um": round(1e6 * max(errors), 4)})


def test_blender_imports_its_own_fbx(blender_python: Path, tmp_path: Path) -> None:
    """Round trip: Blender's import of its export evaluates as the original scene did, and as
    fbx_reference evaluates the file; fps, shape-key ranges and actions as the importer leaves them."""
    with np.load(BLENDER_NPZ) as z:
        original = {k: z[k] for k in z.files if k != "_meta"}
        meta0 = json.loads(str(z["_meta"]))
    frames = meta0["frames"]
    arrays, meta = blender_import(blender_python, BLENDER_FBX, frames, tmp_path / "rig.npz")
    assert meta["fps"] == 24.0 and meta["units"]["scale_length"] == 1.0
    assert set(meta["meshes"]) == {"Tube"} and set(meta["armatures"]) == {"Rig"}
    assert meta["armatures"]["Rig"]["bones"] == ["root", "mid", "tip", "tip_end", "side", "side_end"]
    keys = {k["name"]: k for k in meta["meshes"]["Tube"]["shape_keys"]}
    # Finding: the importer widens a key's slider range to cover its animated values
    # (Bulge keyed down to -0.5 → [-1, 1]; Twist keyed up to 1.5 → [0, 3]), it never clamps them
    assert (keys["Bulge"]["slider_min"], keys["Bulge"]["slider_max"]) == (-1.0, 1.0)
    assert (keys["Twist"]["slider_min"], keys["Twist"]["slider_max"]) == (0.0, 3.0)
    np.testing.assert_allclose(keys["Twist"]["values"], [meta0["shape_keys"][str(f)]["Twist"] for f in frames],
                               atol=1e-6)
    actions = {a["name"]: a["fcurves"] for a in meta["actions"]}
    assert actions == {"Key|Rig|RigAction": 2, "Rig|Rig|RigAction": 49}
    sc = read_fbx(BLENDER_FBX)
    errors = []
    for f in frames:
        got = arrays[f"mesh:Tube@{f}"]
        errors.append(float(np.linalg.norm(got - original[f"mesh@{f}"], axis=1).max()))
        np.testing.assert_allclose(got, fbx_to_blender(sc.skinned_vertices((f - 1) / 24.0)), atol=1e-5)
    assert max(errors) < 1e-5, errors
    print({"case": "Blender FBX round trip", "max_error_um": round(1e6 * max(errors), 4)})


def test_blender_imports_real_mhr_fbx(blender_python: Path, reference_dir: Path, tmp_path: Path) -> None:
    path = reference_dir / "lod6.fbx"
    arrays, meta = blender_import(blender_python, path, [1], tmp_path / "lod6.npz")
    sc = read_fbx(path)
    m = sc.mesh()
    assert set(meta["meshes"]) == {"body_mesh"} and meta["meshes"]["body_mesh"]["vertices"] == 595
    # the Root joint becomes the armature object, the 126 LimbNodes its bones; the Nulls, empties
    assert list(meta["armatures"]) == ["body_world"] and len(meta["armatures"]["body_world"]["bones"]) == 126
    assert sum(o["type"] == "EMPTY" for o in meta["objects"].values()) == 77
    # TimeMode 0 with CustomFrameRate -1: Blender sets the scene to 25 fps
    assert meta["fps"] == 25.0
    keys = meta["meshes"]["body_mesh"]["shape_keys"]
    # shape keys are named after the Shape geometries ("shape_N"), not the channels ("shape_c_N"),
    # and keep Blender's default slider range [0, 1]: signed identity coefficients get clamped
    assert [k["name"] for k in keys] == [f"shape_{i}" for i in range(117)]
    assert {(k["slider_min"], k["slider_max"]) for k in keys} == {(0.0, 1.0)}
    got = arrays["mesh:body_mesh@1"]
    err = float(np.linalg.norm(got - fbx_to_blender(m.vertices), axis=1).max())
    assert err < TOL_M
    world = sc.world_joints()
    heads = fbx_to_blender(np.array([world[b][:3, 3] for b in meta["armatures"]["body_world"]["bones"]]))
    np.testing.assert_allclose(arrays["head:body_world@1"], heads, atol=TOL_M)
    print({"case": "Blender imports real lod6.fbx", "max_error_um": round(1e6 * err, 4)})


@pytest.mark.parametrize("lod", range(7))
def test_blender_imports_sample_fbx(blender_python: Path, tmp_path: Path, lod: int) -> None:
    """The embedded model's own FBX files (64-bit ids, bone-space cluster Transforms) open in
    Blender with every shape key and joint, the mesh where the file puts it."""
    path = ROOT / "sample_assets" / f"lod{lod}.fbx"
    arrays, meta = blender_import(blender_python, path, [1], tmp_path / "s.npz")
    (name,) = meta["meshes"]
    want = fbx_to_blender(read_fbx(path).mesh().vertices)
    err = float(np.linalg.norm(arrays[f"mesh:{name}@1"] - want, axis=1).max())
    assert err < TOL_M, err
    assert len(meta["meshes"][name]["shape_keys"]) == 117
    (arm,) = meta["armatures"].values()
    assert len(arm["bones"]) in (126, 127)


BVH = """HIERARCHY
ROOT hips
{
\tOFFSET 0.0 90.0 0.0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT spine
\t{
\t\tOFFSET 0.0 20.0 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT head
\t\t{
\t\t\tOFFSET 0.0 30.0 5.0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.0 15.0 0.0
\t\t\t}
\t\t}
\t}
\tJOINT leg
\t{
\t\tOFFSET 10.0 -5.0 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0.0 -40.0 0.0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.04
0.0 90.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0
5.0 92.0 -3.0 10.0 20.0 30.0 0.0 45.0 0.0 -15.0 0.0 25.0 30.0 0.0 0.0
10.0 88.0 2.0 0.0 0.0 90.0 20.0 0.0 10.0 0.0 30.0 0.0 0.0 0.0 -45.0
"""
BVH_JOINTS = {"hips": (None, (0.0, 90.0, 0.0)), "spine": ("hips", (0.0, 20.0, 0.0)),
              "head": ("spine", (0.0, 30.0, 5.0)), "leg": ("hips", (10.0, -5.0, 0.0))}


def bvh_heads(frame: list[float]) -> dict[str, np.ndarray]:
    """Joint world positions of one motion line: root at its position channels, ZXY rotations
    (R = Rz · Rx · Ry), children at parent + R_parent_world · offset."""
    rot = {"hips": frame[3:6], "spine": frame[6:9], "head": frame[9:12], "leg": frame[12:15]}
    world_r, pos = {}, {}
    for name, (parent, offset) in BVH_JOINTS.items():
        local = Rotation.from_euler("ZXY", rot[name], degrees=True)
        if parent is None:
            pos[name], world_r[name] = np.array(frame[:3]), local
        else:
            pos[name] = pos[parent] + world_r[parent].apply(offset)
            world_r[name] = world_r[parent] * local
    return pos


def test_blender_imports_bvh(blender_python: Path, tmp_path: Path) -> None:
    path = tmp_path / "tiny.bvh"
    path.write_text(BVH)
    arrays, meta = blender_import(blender_python, path, [1, 2, 3], tmp_path / "bvh.npz")
    assert list(meta["armatures"]) == ["tiny"] and meta["meshes"] == {}
    bones = meta["armatures"]["tiny"]["bones"]
    assert bones == ["hips", "spine", "head", "leg"]
    assert meta["armatures"]["tiny"]["parents"] == [None, "hips", "spine", "hips"]
    # defaults: the scene keeps its 24 fps (the file's 25 fps is not applied), BVH frame k → frame k + 1
    assert meta["fps"] == 24.0
    assert meta["actions"] == [{"name": "tiny", "fcurves": 15, "frame_range": [1.0, 3.0], "data_paths": [
        'pose.bones["head"].rotation_euler', 'pose.bones["hips"].location', 'pose.bones["hips"].rotation_euler',
        'pose.bones["leg"].rotation_euler', 'pose.bones["spine"].rotation_euler']}]
    motion = [list(map(float, line.split())) for line in BVH.strip().splitlines()[-3:]]
    for k, line in enumerate(motion):
        want = bvh_heads(line)
        got = arrays[f"head:tiny@{k + 1}"]
        for i, b in enumerate(bones):
            x, y, z = want[b]
            np.testing.assert_allclose(got[i], [x, -z, y], atol=1e-4, err_msg=f"{b} frame {k + 1}")
    # a leaf's tail is its End Site
    np.testing.assert_allclose(meta["armatures"]["tiny"]["rest_tails"][2], [0.0, -5.0, 155.0], atol=1e-4)
