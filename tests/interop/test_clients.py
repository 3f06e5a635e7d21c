"""The industry's own readers open our exports as ``mhr eval`` poses them (issue 15), and the measured
table of docs/clients.md is what this run measured.

Readers (all real, installed by ``.ci/run``; none mocked):
* the Autodesk FBX SDK 2019.2 through FBX2glTF 0.9.7 (FBX → glTF, posed by tests/gltf_reader.py);
* three.js ``FBXLoader`` in Node (tests/tools/three_pose.mjs; a single pose's morph weights reach
  three only through the file's one-frame take, which a viewer plays: FBXLoader ignores the static
  ``DeformPercent``);
* ufbx in strict mode, with its own evaluation of the take, blend shapes and skinning;
* Chromium (Debian ``chromium``, driven by ``playwright-core``) drawing GLBs with three.js on the GPU:
  the positions its shaders compute (three's morph texture, skinning), read back from a float target.

Every comparison is at frames 0, k and last, ≤ 0.01 mm, vertices matched by position (the
readers split and reorder them). ``MHR_WRITE_CLIENTS=1`` rewrites the table in docs/clients.md.
"""
from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from mhr_cli.assets import load_model
from mhr_cli.model import Model
from tests.fbx_reference import read_fbx
from tests.gltf_reader import GltfFile
from tests.interop.client_cases import (FPS, ClientCase, committed_table, matched_error_cm, render_table,
                                        write_table)
from tests.interop.browser import BrowserUnavailable, artifact_dir, browser_pose_batch, chromium_binary
from tests.interop.fbx_readers import (ReaderUnavailable, fbx2gltf_binary, fbx_sdk_to_glb, fbx_sdk_version,
                                       ufbx_pose, ufbx_version)
from tests.interop.gltf_cases import animation, rest, sam3d
from tests.threejs import ThreeUnavailable, node_binary, three_pose_batch

pytestmark = pytest.mark.slow
TOL_CM = 1e-3  # 0.01 mm
SDK, FBXLOADER, UFBX, CHROMIUM = "FBX SDK", "three.js FBXLoader", "ufbx", "Chromium + three.js (GPU)"
# console lines a healthy page also shows: SwiftShader's note on reading pixels back, the missing favicon
BENIGN = ("GPU stall due to ReadPixels", "Failed to load resource: the server responded with a status of 404")


def _anim(model: Model, outputs: dict, frames: int = 5) -> object:
    return animation(model, sam3d(outputs, "img_subj01"), frames, fps=FPS)


def fbx_cases(models: dict[int, Model], real6: Model, outputs: dict) -> list[ClientCase]:
    """A compact matrix: every option on LOD6/LOD5, one LOD1 animation and one LOD0 pose."""
    d6, d5 = models[6], models[5]
    pose6, anim6 = sam3d(outputs), _anim(d6, outputs)
    return [
        ClientCase("lod6-rest", d6, rest(d6)),
        ClientCase("lod6-pose", d6, pose6),
        ClientCase("lod6-animation", d6, anim6),
        ClientCase("lod6-pose-m", d6, pose6, {"units": "m"}),
        ClientCase("lod5-animation-m", d5, _anim(d5, outputs), {"units": "m"}),
        ClientCase("lod6-animation-bake-identity", d6, anim6, {"bake_identity": True}),
        ClientCase("lod6-pose-bake-identity", d6, pose6, {"bake_identity": True}),
        ClientCase("lod6-animation-bake-correctives", d6, anim6, {"bake_correctives": True}),
        ClientCase("lod5-pose-signed", d5, sam3d(outputs), {"morph_range": "signed"}),
        ClientCase("lod6-animation-signed", d6, anim6, {"morph_range": "signed"}),
        ClientCase("lod6-animation-tpose", d6, anim6, {"rest": "tpose"}),
        ClientCase("lod6-pose-tpose", d6, pose6, {"rest": "tpose"}),
        ClientCase("lod6-animation-mixamo", d6, anim6, {"skeleton": "mixamo", "rest": "tpose"}),
        ClientCase("lod6-pose-unity", d6, pose6, {"skeleton": "unity"}),
        ClientCase("lod6-animation-smpl", d6, anim6, {"skeleton": "smpl", "rest": "tpose"}),
        ClientCase("lod1-animation", models[1], _anim(models[1], outputs, 4)),
        # FBX2glTF's glTF keeps 4 influences per vertex (as three.js skins): LOD0 pruned to 4
        ClientCase("lod0-pose-4-influences", models[0], sam3d(outputs), {"max_influences": 4}),
        ClientCase("real-lod6-pose", real6, sam3d(outputs)),
        ClientCase("real-lod6-animation-m", real6, _anim(real6, outputs), {"units": "m"}),
    ]


def describe(case: ClientCase) -> str:
    kind = ("rest" if "rest" in case.name.split("-") else "pose") if case.frames == 1 else f"{case.frames} frames"
    model = "real MHR" if "real" in case.name.split("-") else "default"
    opts = " ".join(f"--{k.replace('_', '-')}" + ("" if v is True else f" {v}") for k, v in case.options.items())
    return f"{case.suffix[1:].upper()}, {model} LOD{case.model.lod}, {kind}" + (f", `{opts}`" if opts else "")


@pytest.fixture(scope="module")
def readers_present() -> None:
    try:
        fbx2gltf_binary()
        node_binary()
        import ufbx  # noqa: F401
    except (ReaderUnavailable, ThreeUnavailable, ImportError) as e:
        pytest.fail(f"an interop reader is missing: {e} (.ci/run installs them)")


@pytest.fixture(scope="module")
def default_lods() -> dict[int, Model]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {lod: load_model(None, lod=lod) for lod in (0, 1, 5, 6)}


@pytest.fixture(scope="module")
def measured(readers_present, default_lods, lod6_model, sam3d_outputs, tmp_path_factory) -> dict:  # noqa: ANN001
    """Every case written once and read by every FBX reader: {case: {reader: max error cm}}, plus facts."""
    folder = tmp_path_factory.mktemp("clients")
    cases = fbx_cases(default_lods, lod6_model, sam3d_outputs)
    for c in cases:
        c.write(folder)
    errors: dict[str, dict[str, float]] = {c.name: {} for c in cases}
    facts: dict[str, dict] = {c.name: {} for c in cases}
    wants = {c.name: c.expected_cm() for c in cases}
    # the FBX SDK: one conversion per file; the take is baked at 30 fps, so glTF time f/30 is frame f
    for c in cases:
        glb, log = fbx_sdk_to_glb(c.path, folder, FPS)
        g = GltfFile(glb)
        prim = g.gltf.meshes[0].primitives[0]
        facts[c.name][SDK] = {"log": log, "vertices": g.accessor(prim.attributes.POSITION).shape[0],
                              "targets": len(prim.targets or []), "meshes": len(g.gltf.meshes),
                              "joints": len(g.gltf.skins[0].joints) if g.gltf.skins else 0,
                              "animations": len(g.gltf.animations)}
        times = c.times() if g.gltf.animations else [None] * len(c.sample_frames())
        errors[c.name][SDK] = max(matched_error_cm(g.posed_vertices(t) * 100.0, w) for t, w in zip(times, wants[c.name]))
    # three.js FBXLoader: every file in one Node process
    three_cases = cases
    # a viewer plays the file's take (a single pose's one-frame take carries its morph weights)
    runs = three_pose_batch([(c.path, c.times() if has_take(c.path) else [None]) for c in three_cases])
    for c, run in zip(three_cases, runs):
        assert run.error is None, (c.name, run.error)
        frames = run.frames()
        frames = frames if len(frames) == len(wants[c.name]) else frames * len(wants[c.name])
        facts[c.name][FBXLOADER] = {"meshes": run.meshes}
        errors[c.name][FBXLOADER] = max(matched_error_cm(f * c.units_cm, w) for f, w in zip(frames, wants[c.name]))
    # ufbx, strict: its own evaluation, FBX control-point order (no matching needed)
    for c in cases:
        frames, info = ufbx_pose(c.path, c.times())
        facts[c.name][UFBX] = info
        errors[c.name][UFBX] = max(float(np.linalg.norm(f * c.units_cm - w, axis=1).max())
                                   for f, w in zip(frames, wants[c.name]))
    versions = {SDK: fbx_sdk_version(), FBXLOADER: f"three.js r{runs[0].three} FBXLoader",
                UFBX: ufbx_version()}
    return {"cases": cases, "errors": errors, "facts": facts, "versions": versions}


def has_take(path) -> bool:  # noqa: ANN001
    """Whether the FBX holds an AnimationStack."""
    from mhr_cli.formats.fbx.binary import parse_fbx

    _, root = parse_fbx(path)
    return any(n.name == "AnimationStack" for n in root.find("Objects").children)


CASE_NAMES = ["lod6-rest", "lod6-pose", "lod6-animation", "lod6-pose-m", "lod5-animation-m",
              "lod6-animation-bake-identity", "lod6-pose-bake-identity", "lod6-animation-bake-correctives",
              "lod5-pose-signed", "lod6-animation-signed", "lod6-animation-tpose", "lod6-pose-tpose",
              "lod6-animation-mixamo", "lod6-pose-unity", "lod6-animation-smpl", "lod1-animation", "lod0-pose-4-influences",
              "real-lod6-pose", "real-lod6-animation-m"]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_fbx_sdk_opens_every_variant_non_empty_and_exact(measured: dict, name: str) -> None:
    """The SDK's scene (through FBX2glTF) has the mesh, every skin joint, every blendshape channel and
    the take, and poses within 0.01 mm of mhr eval at frames 0, k and last."""
    case = next(c for c in measured["cases"] if c.name == name)
    facts = measured["facts"][name][SDK]
    ref = read_fbx(case.path)
    m = ref.mesh()
    assert facts["meshes"] == 1 and facts["vertices"] >= len(m.vertices), facts
    assert facts["joints"] == ref.count("Deformer", "Cluster")
    assert facts["targets"] == ref.count("Deformer", "BlendShapeChannel")
    assert "Warning" not in facts["log"], facts["log"]
    err = measured["errors"][name][SDK]
    assert err < TOL_CM, f"{name}: the FBX SDK shows it {err * 10:.4g} mm from mhr eval"


@pytest.mark.parametrize("name", CASE_NAMES)
def test_three_fbxloader_poses_every_variant_exactly(measured: dict, name: str) -> None:
    """FBXLoader, single poses included (the BindPose lists only clustered joints, so FBXLoader no
    longer resets posed chain joints such as ``l_lowarm`` to their bind)."""
    err = measured["errors"][name][FBXLOADER]
    assert err < TOL_CM, f"{name}: three.js FBXLoader shows it {err * 10:.4g} mm from mhr eval"


@pytest.mark.parametrize("name", CASE_NAMES)
def test_ufbx_strict_reads_every_variant_exactly_without_warnings(measured: dict, name: str) -> None:
    facts = measured["facts"][name][UFBX]
    case = next(c for c in measured["cases"] if c.name == name)
    assert facts["warnings"] == 0 and facts["meshes"] == 1
    assert facts["unit_meters"] == (1.0 if case.options.get("units") == "m" else 0.01)
    for _, begin, end in facts["takes"]:  # a take spans at least one frame (a single pose: exactly one)
        assert begin == 0.0 and end >= 1.0 / FPS - 1e-9
    err = measured["errors"][name][UFBX]
    assert err < TOL_CM, f"{name}: ufbx shows it {err * 10:.4g} mm from mhr eval"


def test_fbx_sdk_opens_the_sample_assets(readers_present, tmp_path) -> None:  # noqa: ANN001
    """Every committed sample_assets/lod*.fbx opens in the SDK with its mesh, 127 joints and 117 channels."""
    from mhr_cli.assets import default_assets_dir

    for lod in range(7):
        path = default_assets_dir() / f"lod{lod}.fbx"
        glb, log = fbx_sdk_to_glb(path, tmp_path, FPS)
        g = GltfFile(glb)
        prim = g.gltf.meshes[0].primitives[0]
        ref = read_fbx(path)
        assert len(prim.targets or []) == 117 and len(g.gltf.skins[0].joints) == ref.count("Deformer", "Cluster"), lod
        err = matched_error_cm(g.posed_vertices(None) * 100.0, np.asarray(ref.skinned_vertices(None), np.float64))
        assert err < TOL_CM, (lod, err)


def glb_cases(models: dict[int, Model], real6: Model, outputs: dict) -> list[ClientCase]:
    """GLBs for the browser, the --bake-correctives one on LOD1 over a texture a browser cannot allocate
    with NORMAL targets (1.1 GiB: the writer leaves them out, with a warning)."""
    from tests.export_helpers import random_params

    d6 = models[6]
    lively = random_params(models[1], 6, seed=1, fps=FPS, pose_sigma=0.4)
    return [
        ClientCase("glb-lod6-pose", d6, sam3d(outputs), suffix=".glb"),
        ClientCase("glb-lod6-animation", d6, _anim(d6, outputs), suffix=".glb"),
        ClientCase("glb-lod6-animation-signed", d6, _anim(d6, outputs), {"morph_range": "signed"}, suffix=".glb"),
        ClientCase("glb-lod1-animation-bake-correctives", models[1], lively, {"bake_correctives": True}, suffix=".glb"),
        ClientCase("glb-real-lod6-pose", real6, sam3d(outputs), suffix=".glb"),
    ]


@pytest.fixture(scope="module")
def browser_measured(default_lods, lod6_model, sam3d_outputs, tmp_path_factory) -> dict:  # noqa: ANN001
    """Every GLB drawn by Chromium: {errors: {case: cm}, runs, cases, version}; screenshots kept."""
    try:
        chromium_binary()
    except BrowserUnavailable as e:
        pytest.fail(str(e))
    folder = tmp_path_factory.mktemp("browser")
    cases = glb_cases(default_lods, lod6_model, sam3d_outputs)
    for c in cases:
        c.write(folder)
    runs = browser_pose_batch([(c.path, c.times() if c.frames > 1 else [None]) for c in cases], artifact_dir())
    errors = {}
    for c, run in zip(cases, runs):
        assert run.error is None, (c.name, run.error)
        vid = run.mhr_vertex()
        errors[c.name] = max(float(np.linalg.norm(f * 100.0 - w[vid], axis=1).max())
                             for f, w in zip(run.frames, c.expected_cm()))
    return {"cases": cases, "runs": dict(zip([c.name for c in cases], runs)), "errors": errors,
            "version": runs[0].record["browser"] + f" (SwiftShader WebGL2), three.js r{runs[0].record['three']}"}


@pytest.mark.parametrize("name", ["glb-lod6-pose", "glb-lod6-animation", "glb-lod6-animation-signed",
                                  "glb-lod1-animation-bake-correctives", "glb-real-lod6-pose"])
def test_chromium_draws_every_morph_target_exactly(browser_measured: dict, name: str) -> None:
    """What the GPU computes (three's morph texture and skinning shaders) within 0.01 mm of mhr eval,
    every morph target in the texture (no WebGL error in the console), a screenshot kept."""
    run = browser_measured["runs"][name]
    case = next(c for c in browser_measured["cases"] if c.name == name)
    import pygltflib

    g = pygltflib.GLTF2().load(str(case.path))
    assert run.record["morph_targets"] == len(g.meshes[0].primitives[0].targets)
    assert all(p["drawn"] == run.record["vertices"] for p in run.record["poses"])
    noisy = [m for m in run.console if not any(b in m for b in BENIGN)]
    assert noisy == [], noisy
    assert run.record["morph_targets"] <= run.record["limits"]["MAX_ARRAY_TEXTURE_LAYERS"]
    assert artifact_dir().joinpath(case.path.stem + ".png").stat().st_size > 1000
    err = browser_measured["errors"][name]
    assert err < TOL_CM, f"{name}: Chromium draws it {err * 10:.4g} mm from mhr eval"


def test_clients_table_is_what_this_run_measured(measured: dict, browser_measured: dict) -> None:
    """docs/clients.md's measured table is rendered from this run (``MHR_WRITE_CLIENTS=1`` writes it)."""
    errors = {k: dict(v) for k, v in measured["errors"].items()}
    for name, err in browser_measured["errors"].items():
        errors.setdefault(name, {})[CHROMIUM] = err
    versions = {**measured["versions"], CHROMIUM: browser_measured["version"]}
    variants = {c.name: describe(c) for c in measured["cases"] + browser_measured["cases"]}
    table = render_table(errors, versions, variants)
    if os.environ.get("MHR_WRITE_CLIENTS") == "1":
        write_table(table)
    assert committed_table() == table, ("docs/clients.md's measured table is not what this run measured: "
                                        "rerun with MHR_WRITE_CLIENTS=1 and commit it")
