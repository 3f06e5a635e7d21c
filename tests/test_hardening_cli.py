"""Issue 12's CLI defects, one test (or a few) per item: parameter file vs manifest, manifest
errors, output checks before work and clean-up after failures, messages, interrupts, the output
path policy of batches."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.cli import main
from mhr_cli.errors import InvalidParameters, one_line, user_facing
from mhr_cli.params import json_kind

ROOT = Path(__file__).resolve().parents[1]


def mhr(*args: str, cwd: Path | None = None) -> "object":
    """Run the CLI in-process (stderr apart), from ``cwd``."""
    runner = CliRunner()
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        return runner.invoke(main, list(args), catch_exceptions=False)
    finally:
        os.chdir(old)


def error_lines(result) -> list[str]:  # noqa: ANN001
    return [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]


def frames_json(path: Path, n: int = 3) -> Path:
    path.write_text(json.dumps([{"pose": {"l_elbow_bend": 0.2 * k}} for k in range(n)]))
    return path


# -- 1. per-frame JSON lists are parameter files, for every command ---------------------------------

def test_item01_top_level_list_of_frames_is_a_parameter_file(tmp_path: Path) -> None:
    frames_json(tmp_path / "walk.json")
    r = mhr("export", "--params", "walk.json", "-o", "walk.usdc", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    r = mhr("eval", "--params", "walk.json", "-o", "posed.npz", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    with np.load(tmp_path / "posed.npz") as z:
        assert z["vertices"].shape[0] == 3


def test_item01_one_rule_decides_and_ambiguity_is_named() -> None:
    assert json_kind([{"pose": [0.0] * 3}]) == "params"
    assert json_kind({"pose": {}}) == "params"
    assert json_kind({"jobs": []}) == "manifest"
    assert json_kind(["a.json", {"params": "b.json", "output": "b.glb"}]) == "manifest"
    with pytest.raises(InvalidParameters, match=r"\[0\]: ambiguous: has frame fields \['pose'\] and job fields"):
        json_kind([{"pose": {}, "output": "x.glb"}], "m.json")
    with pytest.raises(InvalidParameters, match="mixes per-frame parameters and jobs"):
        json_kind([{"pose": {}}, "x.json"])
    with pytest.raises(InvalidParameters, match="empty list"):
        json_kind([])


def test_item01_eval_names_a_manifest(tmp_path: Path) -> None:
    (tmp_path / "m.json").write_text(json.dumps([{"params": None, "output": "a.glb"}]))
    r = mhr("eval", "--params", "m.json", "-o", "e.npz", cwd=tmp_path)
    assert r.exit_code == 4 and error_lines(r) == [
        "error: m.json: is an export manifest (a list of jobs), not a parameter file (give it to mhr export --params)"]


# -- 2. a default format does not override an output's own extension; errors name manifest + job -----

def test_item02_docs_manifest_example(tmp_path: Path) -> None:
    (tmp_path / "takes").mkdir()
    frames_json(tmp_path / "takes" / "pose.json", 1)
    (tmp_path / "m.yaml").write_text("defaults: {format: glb}\njobs:\n  - {params: takes/pose.json, output: pose.usdc}\n"
                                     "  - {params: takes/pose.json, output: pose2}\n")
    r = mhr("export", "--params", "m.yaml", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "pose.usdc").is_file() and (tmp_path / "pose2.glb").is_file()


def test_item02_errors_name_the_manifest_and_job(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("jobs:\n  - {params: null, output: a.glb}\n  - {params: null, output: b.usdc, "
                                     "format: glb}\n")
    r = mhr("export", "--params", "m.yaml", cwd=tmp_path)
    assert r.exit_code == 5
    assert error_lines(r) == ["error: m.yaml: jobs[1]: b.usdc: format 'glb' writes .glb files, not '.usdc'"]


# -- 3. YAML manifests work out of the box: PyYAML is a runtime dependency --------------------------

def test_item03_pyyaml_is_a_runtime_dependency() -> None:
    text = (ROOT / "pyproject.toml").read_text()
    deps = text[text.index("dependencies = ["):text.index("]", text.index("dependencies = ["))]
    assert '"pyyaml' in deps


# -- 4. output folders are made (and removed again when the run fails) ------------------------------

def test_item04_missing_output_folders_are_made(tmp_path: Path) -> None:
    r = mhr("export", "--lod", "6", "-o", "out/deep/avatar.glb", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "out" / "deep" / "avatar.glb").is_file()
    r = mhr("eval", "--lod", "6", "-o", "new/posed.npz", cwd=tmp_path)
    assert r.exit_code == 0 and (tmp_path / "new" / "posed.npz").is_file()


def test_item04_a_failed_run_removes_the_folders_it_made(tmp_path: Path) -> None:
    (tmp_path / "bad.json").write_text('{"pose": {"no_such_parameter": 1}}')
    r = mhr("export", "--params", "bad.json", "--lod", "6", "-o", "out/x.glb", cwd=tmp_path)
    assert r.exit_code == 4
    assert not (tmp_path / "out").exists()


# -- 6 and 8. only the library's own warnings; messages once, one line each ----------------------------

def test_item06_other_packages_warnings_are_not_shown() -> None:
    from mhr_cli.errors import MhrWarning

    assert user_facing(MhrWarning, "/anywhere.py")
    assert not user_facing(DeprecationWarning, str(ROOT / "mhr_cli" / "cli" / "fit.py"))
    assert not user_facing(ResourceWarning, str(ROOT / "mhr_cli" / "files.py"))
    assert not user_facing(UserWarning, "/usr/lib/python3/site-packages/click/core.py")
    assert user_facing(UserWarning, str(ROOT / "mhr_cli" / "motion" / "frames.py"))


def test_item08_truncated_npz_is_one_error_line(tmp_path: Path) -> None:
    np.savez(tmp_path / "p.npz", pose=np.zeros((2, 204)))
    data = (tmp_path / "p.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "eval", "--params", "t.npz", "--lod", "6",
                           "-o", "e.npz"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 4
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: t.npz:"), done.stderr
    assert "unclosed" not in done.stderr and "Deprecat" not in done.stderr


def test_item08_batch_error_names_the_file_once(tmp_path: Path) -> None:
    poses = tmp_path / "poses"
    poses.mkdir()
    frames_json(poses / "a.json", 1)
    (poses / "c.json").write_text("{not json")
    r = mhr("export", "--params", "poses", "--lod", "6", "-o", "out", cwd=tmp_path)
    assert r.exit_code == 4
    line = [ln for ln in error_lines(r) if "c.json" in ln][0]
    assert line.count("c.json") == 1, line


def test_item08_messages_are_one_bounded_printable_line() -> None:
    text = one_line("a\nb\x07 \ud800 " + "x" * 5000)
    assert "\n" not in text and len(text) <= 300
    assert "\\x07" in text and "\\ud800" in text
    text.encode("utf-8")  # no lone surrogate left


# -- 7. outputs checked before any work; a failing --report removes the export ------------------------

def test_item07_unwritable_outputs_fail_before_work(tmp_path: Path) -> None:
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o500)
    try:
        if os.access(tmp_path / "ro", os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        for args in (["eval"], ["preview"], ["fit", "--vertices", "nothing.npy"]):
            suffix = ".png" if args[0] == "preview" else ".npz"
            r = mhr(*args, "-o", f"ro/x{suffix}", cwd=tmp_path)
            assert r.exit_code == 5 and "is not writable" in r.stderr, (args, r.stderr)
    finally:
        (tmp_path / "ro").chmod(0o700)


def test_item07_output_is_a_folder_fails_before_work(tmp_path: Path) -> None:
    (tmp_path / "x.npz").mkdir()
    r = mhr("fit", "--vertices", "missing.npy", "-o", "x.npz", cwd=tmp_path)
    assert r.exit_code == 5 and "is a folder" in r.stderr


def test_item07_failing_report_removes_the_export(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mhr_cli.distributed.runner as runner
    from mhr_cli.errors import InvalidOutput

    def fail(path, report):  # noqa: ANN001
        raise InvalidOutput(f"{path}: cannot write (disk full)")

    monkeypatch.setattr(runner, "write_report", fail)
    r = mhr("export", "--lod", "6", "-o", "a.glb", "--report", "rep/report.json", cwd=tmp_path)
    assert r.exit_code == 5
    assert not (tmp_path / "a.glb").exists() and not (tmp_path / "rep").exists()


def test_item07_report_and_output_on_one_path(tmp_path: Path) -> None:
    r = mhr("export", "--lod", "6", "-o", "a.json", "--format", "glb", "--report", "a.json", cwd=tmp_path)
    assert r.exit_code == 5


# -- 9. the format list names only formats that can be written ----------------------------------------

def test_item09_every_listed_format_has_a_writer() -> None:
    import importlib.util

    from mhr_cli.formats import writable

    for f in writable():
        assert importlib.util.find_spec(f.writer.partition(":")[0]) is not None, f.name


# -- 10. a duplicate output is listed with the other problems --------------------------------------

def test_item10_duplicate_listed_with_other_errors(tmp_path: Path) -> None:
    (tmp_path / "m.json").write_text(json.dumps({"jobs": [
        {"params": None, "output": "a.glb"}, {"params": None, "output": "a.glb"},
        {"params": "missing.json", "output": "b.glb"}]}))
    r = mhr("export", "--params", "m.json", "--lod", "6", cwd=tmp_path)
    assert r.exit_code != 0
    (line,) = error_lines(r)
    assert "written by both" in line and "missing.json: parameter file not found" in line


# -- 11. Ctrl-C and SIGTERM: 130 / 143, one line, nothing left -----------------------------------

SLOW_EXPORT = textwrap.dedent("""
    import signal, sys, time
    # as in a terminal's foreground job: a test runner started in the background inherits SIGINT ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import mhr_cli.formats.gltf.writer as w
    def slow(path, *a, **k):
        open(path, "wb").write(b"partial")
        print("ready", flush=True)
        time.sleep(600)
    w.write_glb = slow
    from mhr_cli.cli import main
    main(["export", "--lod", "6", "-o", "out/a.glb"], prog_name="mhr")
""")


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_item11_interrupt_exit_codes(tmp_path: Path, sig: int, code: int) -> None:
    p = subprocess.Popen([sys.executable, "-c", SLOW_EXPORT], cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.stdout.readline().strip() == "ready"
    p.send_signal(sig)
    out, err = p.communicate(timeout=120)
    assert p.returncode == code, err
    name = "SIGINT" if sig == signal.SIGINT else "SIGTERM"
    assert err.strip().splitlines() == [f"error: interrupted ({name}); nothing left behind"]
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


# -- 12. mapping build reads an OBJ's vertices in file order, seams or not ---------------------------

def test_item12_obj_with_uv_seams_keeps_its_vertices(tmp_path: Path) -> None:
    from tests.doc_examples import _write_obj

    from mhr_cli.assets import load_model
    from mhr_cli.formats.mesh import read_mesh

    m = load_model(None, 6)
    _write_obj(tmp_path / "m.obj", m.mesh.vertices, m.faces)
    v, f = read_mesh(tmp_path / "m.obj")
    assert v.shape == m.mesh.vertices.shape and np.allclose(v, m.mesh.vertices, atol=1e-5)
    assert np.array_equal(f, m.faces)
    np.savez(tmp_path / "rest.npz", vertices=m.mesh.vertices, faces=m.faces)
    r = mhr("mapping", "build", "m.obj", "rest.npz", "-o", "map.npz", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    with np.load(tmp_path / "map.npz") as z:
        assert len(z["triangle_ids"]) == len(m.mesh.vertices)


# -- 13. without a terminal, long steps print a line per stage ---------------------------------------

def test_item13_fit_prints_stage_lines_without_a_terminal(tmp_path: Path) -> None:
    from mhr_cli.assets import load_model

    m = load_model(None, 6)
    v = m.evaluate(np.zeros((1, 45)), np.zeros((2, m.num_parameters)), np.zeros((1, 72))).vertices
    np.save(tmp_path / "t.npy", v)
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "fit", "--vertices", "t.npy", "--lod", "6", "-o",
                           "f.npz"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    stages = [ln for ln in done.stderr.splitlines() if ln.startswith("fitting")]
    assert stages[0].startswith("fitting: 0/2 frame(s), ") and stages[-1].startswith("fitting: 2/2 frame(s), ")
    assert "fitting\n" not in done.stderr
    assert "warning" not in done.stderr and "deprecated" not in done.stderr  # item 6: no click deprecation


# -- 14. a missing -o is a usage error -----------------------------------------------------------

def test_item14_missing_output_is_a_usage_error(tmp_path: Path) -> None:
    frames_json(tmp_path / "p.json", 1)
    r = mhr("export", "--params", "p.json", cwd=tmp_path)
    assert r.exit_code == 2 and error_lines(r) == ["error: p.json: missing option -o/--output (the file to write)"]


# -- 15 and 16: the test data location; the SAM 3D Body camera frame in the docs ------------------------

def test_item15_conftest_has_no_machine_path() -> None:
    assert "/work/" not in (ROOT / "tests" / "conftest.py").read_text()


def test_item16_docs_say_sam3d_outputs_are_camera_frame() -> None:
    text = (ROOT / "docs" / "motion.md").read_text()
    assert "pred_vertices" in text and "(x, −y, −z)" in text


# -- C. the output path policy of manifests ----------------------------------------------------------

def manifest(tmp_path: Path, *outputs: str, name: str = "m.json") -> Path:
    (tmp_path / name).write_text(json.dumps({"defaults": {"lod": 6},
                                             "jobs": [{"params": None, "output": o} for o in outputs]}))
    return tmp_path / name


def test_paths_outside_the_output_folder_are_refused(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    manifest(tmp_path, "../escape.glb")
    r = mhr("export", "--params", "m.json", "-o", "out", cwd=tmp_path)
    assert r.exit_code == 5 and "leaves the output folder" in r.stderr and "--allow-outside" in r.stderr
    manifest(tmp_path, str(tmp_path / "abs.glb"))
    r = mhr("export", "--params", "m.json", "-o", "out", cwd=tmp_path)
    assert r.exit_code == 5 and "is an absolute path" in r.stderr
    assert not (tmp_path / "escape.glb").exists() and not (tmp_path / "abs.glb").exists()
    r = mhr("export", "--params", "m.json", "-o", "out", "--allow-outside", cwd=tmp_path)
    assert r.exit_code == 0 and (tmp_path / "abs.glb").is_file()


def test_collisions_through_a_symlinked_folder(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    manifest(tmp_path, "real/a.glb", "link/a.glb")
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 5 and "written by both" in r.stderr
    assert not (tmp_path / "real" / "a.glb").exists()


def test_collision_with_another_job_s_frame_file(tmp_path: Path) -> None:
    np.savez(tmp_path / "frames.npz", pose=np.zeros((2, 204)))
    (tmp_path / "m.json").write_text(json.dumps({"defaults": {"lod": 6}, "jobs": [
        {"params": "frames.npz", "output": "f.obj"}, {"params": None, "output": "f_0000.obj"}]}))
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 5 and "as a frame file of" in r.stderr


def test_glob_special_names_leave_no_staging_folder(tmp_path: Path) -> None:
    manifest(tmp_path, "a[1].glb", "b*?.glb")
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a[1].glb", "b*?.glb", "m.json"]


def test_stale_staging_of_a_dead_process_is_removed(tmp_path: Path) -> None:
    from mhr_cli.distributed.staging import _host, name_prefix

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f"{name_prefix('other.glb')}{_host()}-{dead}-0-abcd"
    stale.mkdir()
    (stale / "other.glb").write_bytes(b"complete but never moved")
    live = tmp_path / f"{name_prefix('mine.glb')}{_host()}-{os.getpid()}-0-abcd"  # a running process's
    live.mkdir()
    manifest(tmp_path, "a.glb", "b.glb")
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert not stale.exists() and live.exists()
    assert socket.gethostname()


def test_long_legal_names_work(tmp_path: Path) -> None:
    name = "n" * 246 + ".npz"  # 250 bytes: legal, and the temporary names must stay legal too
    r = mhr("eval", "--lod", "6", "-o", name, cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    glb = "g" * 246 + ".glb"
    manifest(tmp_path, glb, "b.glb")
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / glb).is_file() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_names_over_255_bytes_and_nul_bytes_are_clear_errors(tmp_path: Path) -> None:
    manifest(tmp_path, "x" * 300 + ".glb")
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 5 and "longer than 255 bytes" in r.stderr and len(error_lines(r)[0]) <= 320
    manifest(tmp_path, "a\x00b.glb")
    r = mhr("export", "--params", "m.json", cwd=tmp_path)
    assert r.exit_code == 5 and "contains a NUL byte" in r.stderr
    assert re.fullmatch(r"error: .*", r.stderr.strip())


def test_item08_info_says_a_missing_corrective_once(reference_dir: Path) -> None:
    r = CliRunner().invoke(main, ["info", "--assets", str(reference_dir), "--lod", "6"])
    assert r.exit_code == 0, r.output
    assert r.output.count("corrective_blendshapes_lod6.npz") == 1, r.output


def test_item08_sample_says_its_first_stage_before_the_long_one(monkeypatch: pytest.MonkeyPatch) -> None:
    import mhr_cli.sample.generate as gen

    class Stop(Exception):
        pass

    def stop(*a, **k):  # noqa: ANN002, ANN003
        raise Stop

    said: list[str] = []
    monkeypatch.setattr(gen, "mesh_field", stop)
    with pytest.raises(Stop):
        gen.generate(said.append)
    assert said and "meshing the implicit surface" in said[0]
