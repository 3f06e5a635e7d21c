"""``mhr export``: planning and validation before work, batches, manifests, reports, atomicity."""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import mhr_cli.formats as formats
from mhr_cli.cli import main
from mhr_cli.export import Options, plan_export, run_job, run_plan
from mhr_cli.errors import InvalidOutput
from tests.export_helpers import random_params
from tests.gltf_reader import GltfFile


@pytest.fixture()
def run(reference_dir):  # noqa: ANN001, ANN201
    """Invoke ``mhr export`` on the real reference assets; returns the click result."""

    def invoke(*args: str):  # noqa: ANN202
        runner = CliRunner()
        return runner.invoke(main, ["export", "--assets", str(reference_dir), *args], catch_exceptions=False)

    return invoke


def _params_file(model, path: Path, frames: int = 1, seed: int = 0) -> Path:  # noqa: ANN001
    p = random_params(model, frames=frames, seed=seed)
    path.write_text(json.dumps({"identity": p.identity.tolist(), "pose": p.pose.tolist(),
                                "expression": p.expression.tolist()}))
    return path


def _files(folder: Path) -> list[str]:
    """Everything in the folder, hidden files (temporaries, staging folders) included."""
    return sorted(p.name for p in folder.iterdir())


def test_single_export_and_output_line(run, tmp_path) -> None:  # noqa: ANN001
    r = run("--lod", "6", "-o", str(tmp_path / "rest.glb"))
    assert r.exit_code == 0, r.output
    assert f"wrote {tmp_path / 'rest.glb'}" in r.output
    assert _files(tmp_path) == ["rest.glb"]
    extras = GltfFile(tmp_path / "rest.glb").gltf.asset.extras["mhr"]
    assert extras["source"]["model"]["lod6"]["fbx"]["file"] == "lod6.fbx"
    assert len(extras["source"]["model"]["lod6"]["fbx"]["sha256"]) == 64


def test_cli_output_matches_library_and_is_deterministic(run, tmp_path, lod6_model) -> None:  # noqa: ANN001
    params = _params_file(lod6_model, tmp_path / "p.json", frames=3)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for sub in ("a", "b"):
        assert run("--params", str(params), "--lod", "6", "-o", str(tmp_path / sub / "x.glb")).exit_code == 0
    assert (tmp_path / "a" / "x.glb").read_bytes() == (tmp_path / "b" / "x.glb").read_bytes()


def test_lod_all_names_files_per_lod(run, tmp_path) -> None:  # noqa: ANN001
    r = run("--lod", "all", "-o", str(tmp_path / "body.glb"))
    assert r.exit_code == 0, r.output
    assert _files(tmp_path) == ["body_lod6.glb"]  # the reference folder has LOD6 only


def test_format_option_and_static_glb(run, tmp_path) -> None:  # noqa: ANN001
    r = run("--lod", "6", "--format", "mesh-glb", "-o", str(tmp_path / "static"))
    assert r.exit_code == 0, r.output
    g = GltfFile(tmp_path / "static.glb").gltf
    assert not g.skins and not g.animations


def test_numbered_frames_for_static_formats(run, tmp_path, lod6_model) -> None:  # noqa: ANN001
    params = _params_file(lod6_model, tmp_path / "seq.json", frames=3)
    out = tmp_path / "out"
    out.mkdir()
    r = run("--params", str(params), "--lod", "6", "-o", str(out / "f.stl"))
    assert r.exit_code == 0, r.output
    assert _files(out) == ["f_0000.stl", "f_0001.stl", "f_0002.stl"]


@pytest.mark.parametrize("args, code, message", [
    (["-o", "{tmp}/p.txt/x.glb"], 5, "'{tmp}/p.txt' is a file, not a folder"),
    (["-o", "{tmp}/x.abc"], 5, "cannot tell the format from '.abc'"),
    (["--format", "obj", "-o", "{tmp}/x.glb"], 5, "format 'obj' writes .obj files, not '.glb'"),
    (["--format", "nope", "-o", "{tmp}/x.glb"], 5, "unknown format 'nope'"),
    (["--format", "fbx", "-o", "{tmp}/x.glb"], 5, "format 'fbx' writes .fbx files, not '.glb'"),
    (["--units", "cm", "-o", "{tmp}/x.glb"], 5, "format 'glb' always writes m"),
    (["--morph-range", "unit", "-o", "{tmp}/x.obj"], 5, "--morph-range applies to the rigged formats"),
    (["--bake-identity", "-o", "{tmp}/x.obj"], 5, "--bake-identity applies to the rigged formats"),
    (["--fps", "24", "-o", "{tmp}/x.ply"], 5, "--fps applies to the rigged formats"),
    (["--bake-correctives", "--no-correctives", "-o", "{tmp}/x.glb"], 5, "contradicts --no-correctives"),
    (["--params", "{tmp}/none.json", "-o", "{tmp}/x.glb"], 4, "{tmp}/none.json: parameter file not found"),
    (["--params", "{tmp}/p.txt", "-o", "{tmp}/x.glb"], 4, "unsupported parameter file type '.txt'"),
    (["-o", "{tmp}/adir"], 5, "cannot tell the format"),
    (["--format", "glb", "-o", "{tmp}/adir.glb"], 5, "is a folder, not a file"),
    (["--report", "{tmp}/p.txt/r.json", "-o", "{tmp}/x.glb"], 5, "'{tmp}/p.txt' is a file, not a folder (report)"),
    ([], 2, "missing option -o/--output"),
    (["-o", "{tmp}/x.gltf"], 5, "{tmp}/x.bin: is a folder, not a file"),
    (["--params", "{tmp}/adir", "-o", "{tmp}/x.glb"], 4, "no parameter files"),
    (["--params", "{tmp}/pdir", "-o", "{tmp}/x.glb"], 5, "output folder is a file"),
])
def test_bad_inputs_fail_before_any_work(run, tmp_path, args, code, message) -> None:  # noqa: ANN001
    (tmp_path / "adir").mkdir()
    (tmp_path / "adir.glb").mkdir()
    (tmp_path / "x.bin").mkdir()
    (tmp_path / "p.txt").write_text("x")
    (tmp_path / "pdir").mkdir()
    (tmp_path / "pdir" / "a.json").write_text("{}")
    (tmp_path / "x.glb").write_bytes(b"an earlier result")
    before = _files(tmp_path)
    full = ["--lod", "6"] + [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = run(*full)
    assert r.exit_code == code, r.output
    assert message.replace("{tmp}", str(tmp_path)) in r.output
    assert "Traceback" not in r.output
    assert _files(tmp_path) == before
    assert (tmp_path / "x.glb").read_bytes() == b"an earlier result"


def test_missing_lod_is_reported_with_the_available_ones(run, tmp_path) -> None:  # noqa: ANN001
    r = run("--lod", "1", "-o", str(tmp_path / "x.glb"))
    assert r.exit_code == 3
    assert "LOD1 is not in the assets folder" in r.output and "available: 6" in r.output
    assert _files(tmp_path) == []


def test_invalid_parameters_fail_cleanly(run, tmp_path) -> None:  # noqa: ANN001
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"pose": [[0.0] * 10]}))
    r = run("--params", str(bad), "--lod", "6", "-o", str(tmp_path / "x.glb"))
    assert r.exit_code == 4
    assert f"{bad}: pose" in r.output
    assert _files(tmp_path) == ["bad.json"]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_folder_batch_with_one_failure_and_report(run, tmp_path, lod6_model, workers,  # noqa: ANN001
                                                  reference_dir) -> None:
    src = tmp_path / "params"
    src.mkdir()
    _params_file(lod6_model, src / "a.json", seed=1)
    _params_file(lod6_model, src / "b.json", frames=2, seed=2)
    (src / "c.json").write_text("{not json")
    lo, hi, _ = lod6_model.definition.limit_arrays()
    i = int(np.flatnonzero(np.isfinite(hi) & (hi < 10))[0])
    data = json.loads((src / "a.json").read_text())
    data["pose"][0][i] = float(hi[i]) + 1.0  # outside the limits: a warning, not an error
    (src / "a.json").write_text(json.dumps(data))
    out = tmp_path / "out"
    out.mkdir()
    report = tmp_path / "report.json"
    r = run("--params", str(src), "--lod", "6", "-o", str(out), "--report", str(report), "--jobs", workers)
    assert r.exit_code == 4, r.output
    assert "1 of 3 jobs failed" in r.output
    assert f"{src / 'c.json'}: invalid JSON" in r.output
    assert _files(out) == ["a.glb", "b.glb"]  # c left nothing, not even a staging folder
    rep = json.loads(report.read_text())
    assert rep["ok"] is False
    assert rep["summary"] == {**rep["summary"], "jobs": 3, "succeeded": 2, "failed": 1, "files": 2}
    by_name = {Path(j["params"]).name: j for j in rep["jobs"]}
    assert by_name["c.json"]["status"] == "failed" and "invalid JSON" in by_name["c.json"]["error"]
    assert by_name["c.json"]["exit_code"] == 4
    for name in ("a.json", "b.json"):
        j = by_name[name]
        assert j["status"] == "ok" and j["seconds"] >= 0
        (o,) = j["outputs"]
        data = Path(o["path"]).read_bytes()
        assert o["bytes"] == len(data) and o["sha256"] == hashlib.sha256(data).hexdigest()
        assert j["params_sha256"] == hashlib.sha256((src / name).read_bytes()).hexdigest()
        fbx = j["model"]["lod6"]["fbx"]
        assert fbx == {"file": "lod6.fbx", "sha256": hashlib.sha256((reference_dir / "lod6.fbx").read_bytes()).hexdigest()}
    assert any("outside the model's [Limits]" in w for w in by_name["a.json"]["warnings"])
    assert "warning: " in r.output


def _manifest(tmp_path: Path, lod6_model, kind: str) -> Path:  # noqa: ANN001
    _params_file(lod6_model, tmp_path / "walk.json", frames=3, seed=3)
    _params_file(lod6_model, tmp_path / "pose.json", seed=4)
    data = {"defaults": {"lod": 6}, "jobs": [
        {"params": "walk.json", "output": "walk.glb", "fps": 24},
        {"params": "pose.json", "output": "pose.obj"},
        {"params": "pose.json", "format": "gltf", "bake-identity": True},
        {"params": None, "output": "neutral.ply"},
    ]}
    path = tmp_path / f"jobs.{kind}"
    if kind == "yaml":
        import yaml

        path.write_text(yaml.safe_dump(data, sort_keys=False))
    else:
        path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("kind", ["json", "yaml"])
def test_manifest(run, tmp_path, lod6_model, kind) -> None:  # noqa: ANN001
    manifest = _manifest(tmp_path, lod6_model, kind)
    out = tmp_path / "out"
    out.mkdir()
    report = tmp_path / "r.json"
    r = run("--params", str(manifest), "-o", str(out), "--report", str(report))
    assert r.exit_code == 0, r.output
    assert _files(out) == ["neutral.ply", "pose.bin", "pose.gltf", "pose.mtl", "pose.obj", "walk.glb"]
    walk = GltfFile(out / "walk.glb").gltf
    times = walk.accessors[walk.animations[0].samplers[0].input]
    assert times.max[0] == pytest.approx(2 / 24)
    assert GltfFile(out / "pose.gltf").gltf.asset.extras["mhr"]["bakeIdentity"] is True
    rep = json.loads(report.read_text())
    assert [j["format"] for j in rep["jobs"]] == ["glb", "obj", "gltf", "ply"]
    assert rep["summary"]["files"] == 6


def test_manifest_outputs_default_to_its_folder(run, tmp_path, lod6_model) -> None:  # noqa: ANN001
    manifest = _manifest(tmp_path, lod6_model, "json")
    r = run("--params", str(manifest))
    assert r.exit_code == 0, r.output
    assert (tmp_path / "walk.glb").is_file() and (tmp_path / "neutral.ply").is_file()


@pytest.mark.parametrize("jobs, message", [
    ([{"params": "a.json", "colour": "red"}], "jobs[0]: unknown field(s) ['colour']"),
    ([{"params": "a.json", "lod": 9}], "jobs[0]: LOD9 is not in the assets folder"),
    ([{"params": "a.json", "fps": "fast"}], "jobs[0]: fps must be a number"),
    ([{"params": "a.json", "output": "x.glb"}, {"params": "a.json", "output": "x.glb"}], "written by both"),
    ([], "jobs must be a non-empty list"),
])
def test_manifest_errors_name_the_entry(run, tmp_path, lod6_model, jobs, message) -> None:  # noqa: ANN001
    _params_file(lod6_model, tmp_path / "a.json")
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"defaults": {"lod": 6}, "jobs": jobs}))
    before = _files(tmp_path)
    r = run("--params", str(manifest))
    assert r.exit_code != 0
    assert message in r.output, r.output
    assert _files(tmp_path) == before


def test_yaml_manifest_without_pyyaml_says_so(run, tmp_path, monkeypatch) -> None:  # noqa: ANN001
    manifest = tmp_path / "m.yaml"
    manifest.write_text("jobs: [{params: null, output: a.glb}]\n")
    monkeypatch.setitem(sys.modules, "yaml", None)  # import yaml → ImportError
    r = run("--params", str(manifest))
    assert r.exit_code == 4
    assert "needs PyYAML" in r.output


def test_parallel_jobs_match_serial(run, tmp_path, lod6_model) -> None:  # noqa: ANN001
    src = tmp_path / "params"
    src.mkdir()
    for i in range(3):
        _params_file(lod6_model, src / f"p{i}.json", frames=2, seed=10 + i)
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    serial.mkdir()
    parallel.mkdir()
    assert run("--params", str(src), "--lod", "6", "-o", str(serial)).exit_code == 0
    r = run("--params", str(src), "--lod", "6", "-o", str(parallel), "--jobs", "2")
    assert r.exit_code == 0, r.output
    assert _files(serial) == _files(parallel) == ["p0.glb", "p1.glb", "p2.glb"]
    for name in _files(serial):
        assert (serial / name).read_bytes() == (parallel / name).read_bytes()


# -- atomicity: failing and interrupted writers ---------------------------------------------

def _partial_writer(path: Path, data, progress=None) -> list[Path]:  # noqa: ANN001
    Path(path).write_bytes(b"half a file")  # a careless writer: writes in place, then fails
    raise OSError("disk full")


def _buggy_writer(path: Path, data, progress=None) -> list[Path]:  # noqa: ANN001
    Path(path).write_bytes(b"half a file")
    raise ZeroDivisionError("a bug")


def _interrupted_writer(path: Path, data, progress=None) -> list[Path]:  # noqa: ANN001
    Path(path).write_bytes(b"half a file")
    raise KeyboardInterrupt


@pytest.fixture()
def test_formats():  # noqa: ANN201
    formats.register_format("test-partial", (".tpart",), writer="tests.test_export:_partial_writer")
    formats.register_format("test-interrupt", (".tint",), writer="tests.test_export:_interrupted_writer")
    formats.register_format("test-bug", (".tbug",), writer="tests.test_export:_buggy_writer")
    yield
    formats.FORMATS.pop("test-bug")
    formats.FORMATS.pop("test-partial")
    formats.FORMATS.pop("test-interrupt")


def test_failing_writer_leaves_nothing(reference_dir, tmp_path, test_formats) -> None:  # noqa: ANN001
    (tmp_path / "keep.tpart").write_bytes(b"previous result")
    plan = plan_export(None, tmp_path / "keep.tpart", reference_dir, Options(lod="6"))
    (result,) = run_plan(plan)
    assert not result.ok and result.error == f"{tmp_path / 'keep.tpart'}: cannot write (disk full)"
    assert result.exit_code == 5
    assert _files(tmp_path) == ["keep.tpart"]
    assert (tmp_path / "keep.tpart").read_bytes() == b"previous result"  # the old file is untouched


def test_a_bug_in_one_job_is_reported_with_its_traceback(run, reference_dir, tmp_path, test_formats) -> None:  # noqa: ANN001
    r = run("--lod", "6", "-o", str(tmp_path / "x.tbug"))
    assert r.exit_code == 1
    assert "internal error: ZeroDivisionError: a bug" in r.output and "Traceback" in r.output
    assert _files(tmp_path) == []


def test_interrupted_job_leaves_nothing(reference_dir, tmp_path, test_formats) -> None:  # noqa: ANN001
    plan = plan_export(None, tmp_path / "x.tint", reference_dir, Options(lod="6"))
    with pytest.raises(KeyboardInterrupt):
        run_job(plan.jobs[0], plan.assets)
    assert _files(tmp_path) == []


def test_plan_checks_every_job_before_running(reference_dir, tmp_path) -> None:  # noqa: ANN001
    src = tmp_path / "params"
    src.mkdir()
    (src / "a.json").write_text("{}")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InvalidOutput, match="output folder is a file"):
        plan_export(src, tmp_path / "file", reference_dir, Options(lod="6"))
    plan = plan_export(src, tmp_path, reference_dir, Options(lod="all", format="obj"))
    assert [u.path.name for u in plan.jobs[0].units] == ["a_lod6.obj"]


def test_neutral_rest_pose_without_params(run, tmp_path, lod6_model) -> None:  # noqa: ANN001
    assert run("--lod", "6", "-o", str(tmp_path / "n.obj")).exit_code == 0
    from trimesh.exchange.obj import load_obj

    with open(tmp_path / "n.obj") as fh:
        loaded = load_obj(fh)
    v = np.asarray(loaded["geometry"][next(iter(loaded["geometry"]))]["vertices"] if "geometry" in loaded
                   else loaded["vertices"])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(lod6_model.mesh.vertices).query(v)
    assert d.max() < 1e-4


def test_progress_counts_every_writer_call(reference_dir, tmp_path, lod6_model) -> None:  # noqa: ANN001
    src = tmp_path / "params"
    src.mkdir()
    for i in range(2):
        _params_file(lod6_model, src / f"p{i}.json", seed=i)
    (src / "bad.json").write_text("[1]")
    plan = plan_export(src, tmp_path, reference_dir, Options(lod="all"))
    ticks: list[int] = []
    run_plan(plan, progress=ticks.append)
    assert plan.num_units == 3
    assert sum(ticks) == plan.num_steps


def test_progress_follows_the_frames_of_a_sequence(reference_dir, tmp_path, lod6_model) -> None:  # noqa: ANN001
    from mhr_cli.export.plan import STEPS

    params = _params_file(lod6_model, tmp_path / "seq.json", frames=4)
    plan = plan_export(params, tmp_path / "f.ply", reference_dir, Options(lod="6"))
    ticks: list[int] = []
    run_plan(plan, progress=ticks.append)
    assert ticks == [STEPS // 4] * 4


@pytest.mark.parametrize("suffix", [".usda", ".usdz"])
def test_usd_through_the_driver(run, tmp_path, suffix) -> None:  # noqa: ANN001
    r = run("--lod", "all", "-o", str(tmp_path / f"body{suffix}"))
    assert r.exit_code == 0, r.output
    assert _files(tmp_path) == [f"body{suffix}"]  # multi-LOD format: one file, no _lodN suffix
    from pxr import Usd

    stage = Usd.Stage.Open(str(tmp_path / f"body{suffix}"))
    assert stage.GetDefaultPrim().IsValid()


def test_default_model_every_lod_validates(default_model, tmp_path) -> None:  # noqa: ANN001
    """The embedded model: ``--lod all`` gives one valid GLB per LOD."""
    from mhr_cli.assets import available_lods, default_assets_dir
    from tests.export_helpers import validate

    r = CliRunner().invoke(main, ["export", "--lod", "all", "-o", str(tmp_path / "body.glb")],
                           catch_exceptions=False, env={"MHR_ASSETS": None})
    assert r.exit_code == 0, r.output
    names = [f"body_lod{n}.glb" for n in available_lods(default_assets_dir())]
    assert _files(tmp_path) == sorted(names)
    for path, rep in validate([tmp_path / n for n in names]).items():
        assert rep["issues"]["numErrors"] == 0, (path, rep["issues"]["messages"][:5])


def test_same_bytes_from_separate_processes(reference_dir, tmp_path, lod6_model) -> None:  # noqa: ANN001
    """Hash twice across interpreter runs (different hash seeds): same SHA-256 for every format."""
    import os
    import subprocess

    params = _params_file(lod6_model, tmp_path / "p.json", frames=2, seed=40)
    root = Path(__file__).resolve().parents[1]
    digests = []
    for seed in ("1", "2"):
        out = tmp_path / f"run{seed}"
        out.mkdir()
        manifest = tmp_path / f"m{seed}.json"
        manifest.write_text(json.dumps({"defaults": {"lod": 6}, "jobs": [
            {"params": str(params), "output": name} for name in ("a.glb", "a.gltf", "a.obj", "a.ply", "a.stl")]}))
        env = {**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(root)}
        done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "export", "--assets", str(reference_dir),
                               "--params", str(manifest), "-o", str(out)], env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        digests.append({p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())})
    assert len(digests[0]) == 10  # glb; gltf + bin; 2 obj frames + their mtl; 2 ply; 2 stl
    assert digests[0] == digests[1]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_mid_batch_leaves_only_complete_files(reference_dir, tmp_path, workers) -> None:  # noqa: ANN001
    """A batch killed with SIGTERM keeps the files it finished and leaves no partial or temporary one."""
    import os
    import signal
    import struct
    import subprocess

    out = tmp_path / "out"
    out.mkdir()
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"defaults": {"lod": 6}, "jobs": [
        {"params": None, "output": f"n{i:03d}.glb"} for i in range(300)]}))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "mhr_cli.cli", "export", "--assets", str(reference_dir),
                             "--params", str(manifest), "-o", str(out), "--jobs", workers], env=env,
                            stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    for _ in range(3):  # a few files are done: the batch is running
        assert proc.stdout.readline().startswith("wrote ")
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode != 0, "the batch finished before the signal: the test proved nothing"
    names = _files(out)
    assert 3 <= len(names) < 300
    for name in names:
        assert not name.startswith("."), f"left behind: {name}"
        data = (out / name).read_bytes()
        magic, version, length = struct.unpack("<III", data[:12])
        assert magic == 0x46546C67 and length == len(data), f"{name} is incomplete"


def test_manifest_entries_override_defaults_and_command_line(run, tmp_path, lod6_model) -> None:  # noqa: ANN001
    _params_file(lod6_model, tmp_path / "a.json")
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"defaults": {"format": "ply"}, "jobs": [
        {"params": "a.json", "output": "one"},                    # defaults: ply
        {"params": "a.json", "output": "two", "format": "stl"},   # the entry wins
    ]}))
    r = run("--params", str(manifest), "--lod", "6", "--format", "obj")  # the command line is the base layer
    assert r.exit_code == 0, r.output
    assert {"one.ply", "two.stl"} <= set(_files(tmp_path)) and "one.obj" not in _files(tmp_path)
