"""Blender imports our glTF and USD exports with its default options and poses them as MHR
does (within 0.01 mm), at several frames.

Run: ``python -m pytest -m blender tests/interop`` (first run creates the bpy venv, see conftest).

Each case writes a file with the default ``--morph-range unit`` (every morph weight in [0, 1], the
range of Blender's shape-key sliders), has Blender (``bpy`` 4.2, in a subprocess,
``blender_import.py``: File > Import, nothing widened or overridden) import it and dump the
depsgraph-evaluated meshes in world space, converts them back to MHR's frame and compares with
``Model.evaluate``. Blender's importers turn Y-up files Z-up: a point (x, y, z) of the file lands
at (x, -z, y); the USD importer keeps the stage's units (1 Blender unit = 1 cm here), the glTF
importer keeps metres. The glTF importer places keys by the scene's frame rate (24 fps in a new
scene) and the USD importer by time code (frame k at Blender frame k): the animations here are
24 fps so that both show MHR's frame k at Blender frame k.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.model import Model
from mhr_cli.params import Params
from tests.export_helpers import sub_lod

pytestmark = pytest.mark.blender

SCRIPT = Path(__file__).with_name("blender_import.py")
TOL_CM = 1e-3  # 0.01 mm


def blender_to_mhr(points: np.ndarray, cm_per_unit: float) -> np.ndarray:
    """Undo the importers' Y-up → Z-up turn ((x, y, z) → (x, -z, y)) and their unit."""
    p = np.asarray(points, np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1) * cm_per_unit


def run_blender(python: Path, path: Path, frames: list[int]) -> tuple[dict[str, np.ndarray], dict]:
    """Import ``path`` in Blender (default options) and return ``{"mesh:object@frame": world
    vertices, …}`` and the meta record (see blender_import.py)."""
    out = path.with_suffix(".blender.npz")
    cmd = [str(python), str(SCRIPT), str(path), str(out), "--frames", ",".join(map(str, frames))]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"Blender failed on {path.name}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    with np.load(out) as z:
        arrays = {k: z[k] for k in z.files if k != "_meta"}
        meta = json.loads(str(z["_meta"]))
    return arrays, meta


def compare(got: np.ndarray, want: np.ndarray, what: str, tol_cm: float = TOL_CM) -> float:
    """Max distance (cm); by index when Blender kept the vertex order, else both-way nearest vertex
    (glTF splits vertices at UV seams: every copy must still sit on its MHR vertex)."""
    if got.shape == want.shape:
        err = float(np.linalg.norm(got - want, axis=1).max())
    else:
        from scipy.spatial import cKDTree

        err = max(float(cKDTree(want).query(got)[0].max()), float(cKDTree(got).query(want)[0].max()))
    assert err < tol_cm, f"{what}: Blender's evaluated mesh is {err * 10:.3g} mm from Model.evaluate"
    return err


# -- cases -------------------------------------------------------------------------------------

def sam3d_params(out: dict[str, np.ndarray], expression_seed: int | None = 1) -> Params:
    expr = (np.random.default_rng(expression_seed).uniform(0, 1, (1, 72)) if expression_seed is not None
            else out["expr_params"][None])
    return Params(out["shape_params"][None].astype(np.float64), out["mhr_model_params"][None].astype(np.float64),
                  expr.astype(np.float64))


def animation(model: Model, target: Params, frames: int, fps: float = 24.0, seed: int = 0) -> Params:  # 24: see above
    """Rest → target pose over ``frames`` (the subject's skeleton scale held), expressions changing."""
    s = np.linspace(0.0, 1.0, frames)[:, None]
    pose = target.pose * s
    mask = model.definition.scale_mask()
    pose[:, mask] = target.pose[:, mask]
    expr = np.random.default_rng(seed).uniform(0.0, 0.8, (frames, 72))
    return Params(target.identity, pose, expr, fps=fps)


@dataclass
class Case:
    name: str
    suffix: str
    params: Callable[[dict, Model], Params]
    frames: list[int]
    options: dict = field(default_factory=dict)
    lods: Callable[[Model], dict[int, Model]] = lambda m: {m.lod: m}


USD_CASES = [
    Case("usda-single-pose", ".usda", lambda s, m: sam3d_params(s["img_subj00"]), [0]),
    Case("usdc-animation-metres", ".usdc", lambda s, m: animation(m, sam3d_params(s["img_subj01"]), 4), [0, 1, 2, 3],
         {"units": "m"}),
    Case("usdz-bake-identity", ".usdz", lambda s, m: animation(m, sam3d_params(s["img_subj00"]), 3), [0, 2],
         {"bake_identity": True}),
    Case("usdc-lod-variants", ".usdc", lambda s, m: animation(m, sam3d_params(s["img_subj01"]), 2), [0, 1],
         lods=lambda m: {5: sub_lod(m, 5, 2, uvs=False), m.lod: m}),
]
# UsdSkel stores animated joint scales as half floats (formats/usd.py, quantise_scales): joints stay
# exact, but a vertex r cm from a scaled joint moves by up to r · 2.4e-4 — UsdSkel's own skinning of
# the file is 0.016 mm from mhr eval around img_subj00's wrists. Blender must match UsdSkel within
# TOL_CM; against mhr eval the file's own bound applies.
USD_FORMAT_TOL_CM = 2.5e-3
GLB_CASES = [
    Case("glb-animation", ".glb", lambda s, m: animation(m, sam3d_params(s["img_subj01"]), 4), [0, 1, 2, 3]),
    Case("glb-single-pose", ".glb", lambda s, m: sam3d_params(s["img_subj00"]), [0]),
    Case("gltf-bake-identity", ".gltf", lambda s, m: animation(m, sam3d_params(s["img_subj00"]), 3), [0, 2],
         {"bake_identity": True}),
]


def usdskel_points(path: Path, lod: str | bool, frame: int) -> np.ndarray:
    """UsdSkel's own blend shapes + skinning of the file's default mesh, in stage units."""
    from pxr import Usd

    from tests.test_usd import skinned_points

    return skinned_points(Usd.Stage.Open(str(path)), f"/MHR/Body/{lod}" if lod else "/MHR/Body", frame)


def check_case(case: Case, model: Model, sam3d: dict, python: Path, tmp_path: Path, tol_cm: float = TOL_CM) -> dict:
    params = case.params(sam3d, model)
    fps = params.fps or 24.0
    models = case.lods(model)
    path = tmp_path / f"{case.name}{case.suffix}"
    write_export(path, models, params, options=RigOptions(fps=fps, **case.options))
    start = time.perf_counter()
    arrays, meta = run_blender(python, path, case.frames)
    seconds = time.perf_counter() - start
    # A multi-LOD USD file shows Blender the default variant only: the first (finest) LOD given.
    shown = models[min(models)]
    assert len(meta["meshes"]) == 1, meta["meshes"]
    (obj,) = meta["meshes"]
    assert meta["armatures"], "no armature was imported"
    keys = meta["meshes"][obj]["shape_keys"]
    assert keys and {(k["slider_min"], k["slider_max"]) for k in keys} == {(0.0, 1.0)}
    want = shown.evaluate(params.identity, params.pose, params.expression,
                          correctives=params.num_frames == 1).vertices
    usd = case.suffix.startswith(".usd")
    cm = 1.0 if usd and case.options.get("units", "cm") == "cm" else 100.0
    errors, file_errors = {}, {}
    for f in case.frames:
        got = blender_to_mhr(arrays[f"mesh:{obj}@{f}"], cm)
        if usd:
            own = usdskel_points(path, len(models) > 1 and f"lod{min(models)}", f) * cm
            file_errors[f] = compare(got, own, f"{case.name} frame {f} (against UsdSkel)", tol_cm)
            errors[f] = compare(got, want[min(f, len(want) - 1)], f"{case.name} frame {f}", USD_FORMAT_TOL_CM)
        else:
            errors[f] = compare(got, want[min(f, len(want) - 1)], f"{case.name} frame {f}", tol_cm)
    if len(case.frames) > 1:  # the frames really move, so matching each one means the animation plays
        assert np.abs(want[case.frames[-1]] - want[case.frames[0]]).max() > 1.0
    result = {"case": case.name, "blender": meta["blender"], "seconds": round(seconds, 2),
              "max_error_mm": round(10 * max(errors.values()), 5)}
    if file_errors:
        result["max_error_vs_usdskel_mm"] = round(10 * max(file_errors.values()), 5)
    print(result)  # shown with -s: the numbers docs/usd.md reports
    return result


@pytest.mark.parametrize("case", USD_CASES, ids=lambda c: c.name)
def test_blender_imports_usd(case: Case, lod6_model: Model, sam3d_outputs: dict, blender_python: Path,
                             tmp_path: Path) -> None:
    check_case(case, lod6_model, sam3d_outputs, blender_python, tmp_path)


@pytest.mark.parametrize("case", USD_CASES[:2], ids=lambda c: c.name)
def test_blender_imports_usd_default_model(case: Case, default_model: Model, sam3d_outputs: dict,
                                           blender_python: Path, tmp_path: Path) -> None:
    check_case(case, default_model, sam3d_outputs, blender_python, tmp_path)


@pytest.mark.parametrize("case", GLB_CASES, ids=lambda c: c.name)
def test_blender_imports_glb(case: Case, lod6_model: Model, sam3d_outputs: dict, blender_python: Path,
                             tmp_path: Path) -> None:
    check_case(case, lod6_model, sam3d_outputs, blender_python, tmp_path)


@pytest.mark.parametrize("case", GLB_CASES[:2], ids=lambda c: c.name)
def test_blender_imports_glb_default_model(case: Case, default_model: Model, sam3d_outputs: dict,
                                           blender_python: Path, tmp_path: Path) -> None:
    check_case(case, default_model, sam3d_outputs, blender_python, tmp_path)


def test_blender_sees_scaled_and_shifted_points_as_errors(lod6_model: Model, sam3d_outputs: dict,
                                                          blender_python: Path, tmp_path: Path) -> None:
    """Negative control: a metre stage whose points are moved by 0.02 mm along each axis (0.035 mm)
    fails the comparison with UsdSkel's own skinning of the unmoved file."""
    from pxr import Usd, UsdGeom, Vt

    params = sam3d_params(sam3d_outputs["img_subj00"])
    path = tmp_path / "shifted.usda"
    write_export(path, lod6_model, params, options=RigOptions(units="m"))
    shutil.copy(path, path.with_name("unshifted.usda"))
    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/MHR/Body")).GetPointsAttr()
    attr.Set(Vt.Vec3fArray.FromNumpy((np.array(attr.Get()) + np.float32(2e-5)).astype(np.float32)))
    stage.GetRootLayer().Save()
    arrays, meta = run_blender(blender_python, path, [0])
    (obj,) = meta["meshes"]
    want = usdskel_points(path.with_name("unshifted.usda"), False, 0) * 100.0
    got = blender_to_mhr(arrays[f"mesh:{obj}@0"], 100.0)
    with pytest.raises(AssertionError, match="mm from Model.evaluate"):
        compare(got, want, "shifted")
    assert compare(got, want, "shifted", tol_cm=5e-3) > TOL_CM
