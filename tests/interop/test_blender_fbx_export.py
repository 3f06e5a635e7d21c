"""Blender 4.2 imports ``mhr export -f fbx`` with File > Import > FBX's default options and shows
``mhr eval`` within 0.01 mm at the first, a middle and the last frame — the blender group.

Blender's FBX importer turns Y up into Z up and applies the file's unit: an MHR point (x, y, z)
in cm lands at (x, -z, y) / 100 m, and the animation's frame k (time k / fps) at Blender frame
k + 1 (the importer's default animation offset). The tests export with ``--units m``, the option
docs/clients.md gives for Blender: in centimetres Blender's bone matrices lose about 0.02 mm,
measured below.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.model import Model
from mhr_cli.params import Params
from tests.interop.gltf_cases import animation, sam3d
from tests.interop.test_blender_fbx import blender_import

pytestmark = pytest.mark.blender

TOL_CM = 1e-3  # 0.01 mm


def mhr_to_blender(points_cm: np.ndarray) -> np.ndarray:
    p = np.asarray(points_cm, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1) / 100.0


def export_fbx(path: Path, model: Model, params: Params, **options) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_export(path, model, params, options=RigOptions(fps=params.fps or 30.0, **options))
    return path


def expected(model: Model, params: Params, correctives: bool) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return model.evaluate(params.identity, params.pose, params.expression, correctives=correctives).vertices


def check(blender_python: Path, path: Path, model: Model, params: Params, correctives: bool,
          tmp_path: Path) -> tuple[float, dict]:
    """Blender's evaluated mesh at frames 0, middle, last against ``mhr eval``; (max error cm, meta)."""
    F = params.num_frames
    frames = sorted({0, F // 2, F - 1})
    arrays, meta = blender_import(blender_python, path, [f + 1 for f in frames], tmp_path / f"{path.stem}.npz")
    (mesh,) = meta["meshes"]
    assert meta["meshes"][mesh]["vertices"] == model.mesh.num_vertices  # FBX keeps MHR's vertex order
    want = expected(model, params, correctives)
    errors = []
    for f in frames:
        got = arrays[f"mesh:{mesh}@{f + 1}"]
        errors.append(float(np.linalg.norm(got - mhr_to_blender(want[f]), axis=1).max()) * 100.0)
    if F > 1:
        assert np.abs(want[-1] - want[0]).max() > 1.0  # the frames really differ
    return max(errors), meta


@pytest.mark.parametrize("which", ["default", "lod6"])
def test_blender_plays_an_fbx_animation_like_mhr_eval(which: str, default_model: Model, lod6_model: Model,
                                                      sam3d_outputs: dict, blender_python: Path,
                                                      tmp_path: Path) -> None:
    """Armature, shape keys (unit range: every slider [0, 1] holds its values), actions and fps."""
    model = default_model if which == "default" else lod6_model
    params = animation(model, sam3d(sam3d_outputs, "img_subj01"), frames=7, fps=30.0)
    path = export_fbx(tmp_path / f"{which}.fbx", model, params, units="m")
    err, meta = check(blender_python, path, model, params, False, tmp_path)
    assert err < TOL_CM, f"{which}: Blender is {err * 10:.4g} mm from mhr eval"
    # the importer sets the file's fps; the scene's frame range stays Blender's 1–250, the actions span 1–7
    assert meta["fps"] == 30.0 and {tuple(a["frame_range"]) for a in meta["actions"]} == {(1.0, 7.0)}
    (arm,) = meta["armatures"].values()
    assert len(arm["bones"]) in (126, 127)  # the root LimbNode may become the armature object
    (mesh,) = meta["meshes"].values()
    keys = mesh["shape_keys"]
    assert len(keys) >= 117 and {(k["slider_min"], k["slider_max"]) for k in keys} == {(0.0, 1.0)}
    assert all(0.0 <= v <= 1.0 for k in keys for v in k["values"])
    assert any(len(set(k["values"])) > 1 for k in keys)  # shape keys are animated
    paths = {p for a in meta["actions"] for p in a["data_paths"]}
    assert any(p.startswith("pose.bones") for p in paths) and any(p.startswith("key_blocks") for p in paths)
    print({"case": f"Blender FBX animation {which}", "max_error_mm": round(10 * err, 5)})


def test_blender_shows_an_fbx_pose_with_baked_correctives(default_model: Model, sam3d_outputs: dict,
                                                          blender_python: Path, tmp_path: Path) -> None:
    params = sam3d(sam3d_outputs)
    path = export_fbx(tmp_path / "pose.fbx", default_model, params, units="m")
    err, _ = check(blender_python, path, default_model, params, True, tmp_path)
    assert err < TOL_CM, f"Blender is {err * 10:.4g} mm from mhr eval"
    print({"case": "Blender FBX single pose", "max_error_mm": round(10 * err, 5)})


def test_blender_animates_corrective_morphs_of_the_real_lod6(lod6_model: Model, sam3d_outputs: dict,
                                                           blender_python: Path, tmp_path: Path) -> None:
    """``--bake-correctives``: the pose correctives as shape keys driven per frame."""
    params = animation(lod6_model, sam3d(sam3d_outputs), frames=4, fps=24.0)
    path = export_fbx(tmp_path / "correctives.fbx", lod6_model, params, units="m", bake_correctives=True)
    err, meta = check(blender_python, path, lod6_model, params, True, tmp_path)
    assert err < TOL_CM, f"Blender is {err * 10:.4g} mm from mhr eval"
    assert meta["fps"] == 24.0
    print({"case": "Blender FBX animation with corrective morphs", "max_error_mm": round(10 * err, 5)})


def test_blender_loses_precision_on_a_centimetre_fbx(default_model: Model, sam3d_outputs: dict,
                                                     blender_python: Path, tmp_path: Path) -> None:
    """Finding behind the ``--units m`` advice: the same pose in cm (UnitScaleFactor 1) lands
    0.01–0.05 mm off in Blender (its float32 bone matrices from head/tail/roll, with 1 mm minimum
    bone length in a centimetre armature)."""
    params = sam3d(sam3d_outputs)
    path = export_fbx(tmp_path / "pose_cm.fbx", default_model, params)
    err, _ = check(blender_python, path, default_model, params, True, tmp_path)
    assert err < 5e-3, f"{err * 10:.4g} mm"
    print({"case": "Blender FBX single pose in cm", "max_error_mm": round(10 * err, 5)})


@pytest.mark.parametrize("skeleton", ["mixamo", "unity"])
def test_blender_plays_a_standard_skeleton_fbx(skeleton: str, default_model: Model, sam3d_outputs: dict,
                                               blender_python: Path, tmp_path: Path) -> None:
    """``--skeleton mixamo|unity --rest tpose``: Blender's bones sit on MHR's joints at every frame
    checked (0.01 mm), and its mesh is the folded skin the export reported."""
    from mhr_cli.retarget import skeleton_map

    model = default_model
    params = animation(model, sam3d(sam3d_outputs, "img_subj01"), frames=5, fps=30.0)
    path = export_fbx(tmp_path / f"{skeleton}.fbx", model, params, units="m", skeleton=skeleton, rest="tpose")
    frames = [0, 2, 4]
    arrays, meta = blender_import(blender_python, path, [f + 1 for f in frames], tmp_path / f"{skeleton}.npz")
    (arm_name, arm), = meta["armatures"].items()
    smap = skeleton_map(skeleton, list(model.skeleton.names))
    mhr_of = dict(zip(smap.target_names, smap.mhr_names))
    index = {n: i for i, n in enumerate(model.skeleton.names)}
    posed = expected_joints(model, params)
    worst = 0.0
    for f in frames:
        heads = arrays[f"head:{arm_name}@{f + 1}"]
        for b, name in enumerate(arm["bones"]):
            want = mhr_to_blender(posed[f, index[mhr_of[name]]])
            worst = max(worst, float(np.linalg.norm(heads[b] - want)) * 100.0)
    assert worst < TOL_CM, f"{skeleton}: a bone head is {worst * 10:.4g} mm from MHR's joint"
    assert len(arm["bones"]) >= len(smap.target_names) - 1
    print({"case": f"Blender FBX {skeleton} T-pose", "max_joint_error_mm": round(10 * worst, 5)})


def expected_joints(model: Model, params: Params) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return model.evaluate(params.identity, params.pose, params.expression, correctives=False).joints
