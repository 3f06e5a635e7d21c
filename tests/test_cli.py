"""The command line through click's test runner: output files, messages and exit codes."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.cli import main
from tests.fbx_factory import write_assets


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_assets(tmp_path_factory.mktemp("tiny"))


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_info_text_and_json(tiny) -> None:
    r = run("info", "--assets", tiny)
    assert r.exit_code == 0, r.output
    assert "5 joints" in r.output and "14 (11 pose + 3 skeleton scale)" in r.output
    r = run("info", "--assets", tiny, "--json")
    doc = json.loads(r.output)
    assert doc["lods"]["1"]["correctives"] is True and doc["identity_blendshapes"] == 45


def test_eval_npz_and_json(tiny, tmp_path) -> None:
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"pose": [[0.0] * 14, [0.1] * 14]}))
    r = run("eval", "--assets", tiny, "--lod", "1", "--params", params, "-o", tmp_path / "o.npz")
    assert r.exit_code == 0, r.output
    with np.load(tmp_path / "o.npz") as z:
        assert z["vertices"].shape == (2, 54, 3) and z["vertices"].dtype == np.float32
        assert z["joints"].shape == (2, 5, 3) and z["joint_rotations"].shape == (2, 5, 3, 3)
        assert z["faces"].shape[1] == 3
    r = run("eval", "--assets", tiny, "--params", params, "-o", tmp_path / "o.json")
    doc = json.loads((tmp_path / "o.json").read_text())
    assert np.asarray(doc["vertices"]).shape == (2, 54, 3)
    # Same input, same bytes.
    first = (tmp_path / "o.npz").read_bytes()
    run("eval", "--assets", tiny, "--params", params, "-o", tmp_path / "o.npz")
    assert (tmp_path / "o.npz").read_bytes() == first


@pytest.mark.parametrize("args, code, message", [
    (["eval", "--assets", "{tiny}", "-o", "{tmp}/o.txt"], 5, "unsupported output type '.txt'"),
    (["eval", "--assets", "{tiny}", "-o", "{tmp}/bad.json/o.npz"], 5, "is a file, not a folder"),
    (["eval", "--assets", "{tmp}/none", "-o", "{tmp}/o.npz"], 3, "does not exist or is not a folder"),
    (["eval", "--assets", "{tiny}", "--lod", "4", "-o", "{tmp}/o.npz"], 3, "LOD4 is not in the assets folder"),
    (["eval", "--assets", "{tiny}", "--params", "{tmp}/bad.json", "-o", "{tmp}/o.npz"], 4, "pose: shape"),
])
def test_errors_exit_codes_and_no_partial_output(tiny, tmp_path, args, code, message) -> None:
    (tmp_path / "bad.json").write_text(json.dumps({"pose": [1, 2]}))
    r = CliRunner().invoke(main, [a.format(tiny=tiny, tmp=tmp_path) for a in args])
    assert r.exit_code == code, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o.npz").exists() and not list(tmp_path.glob(".o.*"))


def test_default_model_missing_is_explained(monkeypatch, tmp_path) -> None:
    import mhr_cli.assets as model

    monkeypatch.delenv("MHR_ASSETS", raising=False)
    monkeypatch.setattr(model, "default_assets_dir", lambda: tmp_path)
    r = CliRunner().invoke(main, ["info"])
    assert r.exit_code == 3 and "no embedded default model" in r.output


def test_assets_from_environment(tiny, monkeypatch) -> None:
    monkeypatch.setenv("MHR_ASSETS", str(tiny))
    r = run("info", "--json")
    assert json.loads(r.output)["assets"] == str(tiny)
