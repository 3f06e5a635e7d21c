"""glTF Transform (npm ``@gltf-transform/cli``, pinned in tests/tools) on our GLB: which commands keep
MHR's topology, and what three.js and assimp then show — the recipes of docs/clients.md, run as
written there.

* ``optimize`` with its defaults welds and simplifies: the mesh is no longer MHR's.
* The lossless recipe (``--compress false --simplify false --weld false --resample false --sparse
  false --prune-attributes false``) keeps every vertex, triangle, key and ``_MHR_VERTEX``: three.js
  poses it within 0.01 mm. (``--resample`` alone moves a frame by 0.4 mm.) Its all-zero morph data
  comes out as data-less accessors, which assimp 5.2 refuses: assimp pipelines take the export itself.
* The web recipe (``meshopt`` with 16-bit positions and weights) keeps the topology, is smaller, and
  is lossy by its quantisation; three.js (with its MeshoptDecoder) shows it within the measured bound.
"""
from __future__ import annotations

import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.model import Model
from tests.export_helpers import validate, validator_available
from tests.interop.gltf_cases import animation, sam3d
from tests.threejs import TOOLS, three_pose_batch

TOL_CM = 1e-3  # 0.01 mm
GLTF_TRANSFORM = TOOLS / "node_modules" / ".bin" / "gltf-transform"

# the recipes of docs/clients.md (after the input and output paths)
LOSSLESS = ["optimize", "--compress", "false", "--simplify", "false", "--weld", "false", "--resample", "false",
            "--sparse", "false", "--prune-attributes", "false", "--texture-compress", "false"]
WEB = ["meshopt", "--quantize-position", "16", "--quantize-weight", "16"]


def gltf_transform(command: str, src: Path, dst: Path, *options: str) -> None:
    if not GLTF_TRANSFORM.is_file() or shutil.which("node") is None:
        pytest.fail("glTF Transform missing: run `npm ci --prefix tests/tools` (needs node)")
    done = subprocess.run([str(GLTF_TRANSFORM), command, str(src), str(dst), *options], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, f"gltf-transform {command} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"


def counts(path: Path) -> tuple[int, int]:
    """(vertices, triangles) of the file's skinned primitive."""
    g = pygltflib.GLTF2().load(str(path))
    prim = next(m for m in g.meshes if m.primitives).primitives[0]
    return g.accessors[prim.attributes.POSITION].count, g.accessors[prim.indices].count // 3


@pytest.fixture(scope="module")
def files(default_model: Model, sam3d_outputs: dict, tmp_path_factory) -> dict:  # noqa: ANN001
    folder = tmp_path_factory.mktemp("gltf-transform")
    params = animation(default_model, sam3d(sam3d_outputs, "img_subj01"), frames=4, fps=24.0)
    src = folder / "avatar.glb"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_export(src, default_model, params, options=RigOptions(fps=24.0))
    out = {"source": src}
    for name, recipe in (("defaults", ["optimize"]), ("lossless", LOSSLESS), ("web", WEB)):
        out[name] = folder / f"avatar.{name}.glb"
        gltf_transform(recipe[0], src, out[name], *recipe[1:])
    runs = three_pose_batch([(out[n], [f / 24.0 for f in range(4)]) for n in ("source", "lossless", "web")])
    want = default_model.evaluate(params.identity, params.pose, params.expression, correctives=False).vertices
    return {**out, "three": dict(zip(("source", "lossless", "web"), runs)), "want": want}


def three_error(run, want: np.ndarray) -> float:  # noqa: ANN001
    assert run.error is None, run.error
    vid = run.mhr_vertex()
    assert vid is not None, "_MHR_VERTEX did not survive"
    return max(float(np.linalg.norm(got * 100.0 - want[f][vid], axis=1).max()) for f, got in enumerate(run.frames()))


def test_optimize_defaults_change_the_topology(files: dict) -> None:
    v0, t0 = counts(files["source"])
    v, t = counts(files["defaults"])
    assert (v, t) != (v0, t0)
    ext = pygltflib.GLTF2().load(str(files["defaults"])).extensionsRequired or []
    assert "EXT_meshopt_compression" in ext  # which Blender 4.2 and assimp 5.2 cannot read
    print({"recipe": "optimize (defaults)", "vertices": (v0, v), "triangles": (t0, t)})


def test_lossless_recipe_keeps_mhr_and_three_poses_it_exactly(files: dict) -> None:
    assert counts(files["lossless"]) == counts(files["source"])
    assert not pygltflib.GLTF2().load(str(files["lossless"])).extensionsRequired
    err = three_error(files["three"]["lossless"], files["want"])
    assert err < TOL_CM, f"{err * 10:.4g} mm"
    assert three_error(files["three"]["source"], files["want"]) < TOL_CM
    if validator_available():
        report = validate([files["lossless"]])[str(files["lossless"])]
        assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    size = (files["source"].stat().st_size, files["lossless"].stat().st_size)
    print({"recipe": "lossless", "max_error_mm": round(10 * err, 5), "bytes": size})


def test_lossless_recipe_output_is_refused_by_assimp(files: dict) -> None:
    """Finding (docs/clients.md: feed assimp the export itself): glTF Transform rewrites each all-zero
    morph accessor (ours: sparse with one explicit zero) as an accessor with neither bufferView nor
    sparse — valid glTF, which assimp 5.2 refuses."""
    from tests.interop.assimp_scene import AssimpImportError, assimp_scene
    from tests.interop.gltf_cases import null_accessors

    assert null_accessors(files["source"]) == []
    assert null_accessors(files["lossless"])
    assimp_scene(files["source"])
    with pytest.raises(AssimpImportError, match="data is null"):
        assimp_scene(files["lossless"])


def test_web_recipe_keeps_topology_within_its_quantisation(files: dict) -> None:
    v0, t0 = counts(files["source"])
    v, t = counts(files["web"])
    assert (v, t) == (v0, t0)
    assert "EXT_meshopt_compression" in (pygltflib.GLTF2().load(str(files["web"])).extensionsRequired or [])
    err = three_error(files["three"]["web"], files["want"])
    assert err < 0.05, f"{err * 10:.4g} mm"  # measured 0.30 mm: quantised positions, morph deltas and keys
    size = (files["source"].stat().st_size, files["web"].stat().st_size)
    assert size[1] < size[0]
    print({"recipe": "web (meshopt, 16-bit)", "max_error_mm": round(10 * err, 4), "bytes": size})
