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


# -- progress without a terminal: a line at least every PROGRESS_INTERVAL, an ETA from measured times --

class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_eta_is_the_measured_rate_times_the_steps_left() -> None:
    from mhr_cli.cli.shared import Eta, duration

    clock = _Clock()
    eta = Eta(100, clock)
    assert eta.left() is None and eta.text() == "0 s elapsed, time left unknown"
    clock.now += 30.0          # a slow first step (a model load) ...
    eta.advance(1)
    clock.now += 9.0           # ... then quick ones: the whole run's rate, 0.4 s per step
    eta.advance(9)
    assert eta.left() == pytest.approx(39.0 / 10 * 90)
    assert eta.text() == "39 s elapsed, about 5 min 51 s left"
    eta.advance(90)
    assert eta.text() == "39 s elapsed"
    assert [duration(s) for s in (0.4, 59.6, 200, 3600 + 5 * 60)] == ["0 s", "1 min 00 s", "3 min 20 s", "1 h 05 min"]


def test_progress_lines_at_each_quarter_and_after_a_silent_interval(capsys) -> None:
    from mhr_cli.cli.shared import ProgressLines

    clock = _Clock()
    lines = ProgressLines(100, "fitting", interval=10.0, clock=clock)   # not entered: no heartbeat thread
    lines._say(force=True)
    for _ in range(30):        # 0.1 s per frame: only the start and the first quarter
        clock.now += 0.1
        lines()
    clock.now += 10.0          # one slow frame: a line, since the log was silent for 10 s
    lines()
    clock.now += 5.0
    lines.heard()              # something else was printed: the interval starts again
    clock.now += 6.0
    lines()
    out = capsys.readouterr().err.splitlines()
    assert out == ["fitting: 0/100 frame(s), 0 s elapsed, time left unknown",
                   "fitting: 25/100 frame(s), 2 s elapsed, about 7 s left",
                   "fitting: 31/100 frame(s), 13 s elapsed, about 29 s left"], out


def test_progress_heartbeat_while_one_long_step_runs(capsys) -> None:
    """No tick for a while (one long job): the heartbeat thread still prints every interval."""
    import time

    from mhr_cli.cli.shared import ProgressLines

    with ProgressLines(3, "export", "step(s)", quarters=False, interval=0.05):
        time.sleep(0.5)
    out = capsys.readouterr().err.splitlines()
    assert len(out) >= 3 and all(ln.startswith("export: 0/3 step(s), ") for ln in out), out


def _slow_job(seconds: float, tick) -> object:  # noqa: ANN001
    import time

    from mhr_cli.distributed.job import JobResult

    time.sleep(seconds)
    tick(1)
    return JobResult(0, "ok")


def test_batch_without_a_terminal_prints_progress_during_a_long_job(monkeypatch, capsys) -> None:
    """``run_batch`` (every command's runner) with stderr not a terminal: progress lines while a job
    runs longer than the interval (here 0.05 s instead of 10 s), with the steps done and the ETA."""
    from mhr_cli.cli import shared
    from mhr_cli.cli.batch import batch_setup, run_batch
    from mhr_cli.distributed.job import Job

    monkeypatch.setenv(shared.PROGRESS_VARIABLE, "0.05")
    jobs = [Job(f"j{i}", i, f"job {i}", _slow_job, 0.3, steps=1) for i in range(2)]
    run_batch("export", jobs, batch_setup(1, None, None, False, None, None))
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    progress = [ln for ln in err if ln.startswith("export: ")]
    assert any(ln.startswith("export: 0/2 step(s), ") for ln in progress), err
    assert any(ln.startswith("export: 1/2 step(s), ") and "left" in ln for ln in progress), err
    assert captured.out.splitlines()[-1].startswith("2 jobs: 2 ok"), captured.out


def test_terminal_bar_shows_the_measured_time_left() -> None:
    """On a terminal the bar's text is :class:`Eta`'s (click's own estimate is off)."""
    from mhr_cli.cli.shared import progress_bar

    clock = _Clock()
    bar, tick = progress_bar(4, "fitting", clock=clock, tty=True)
    with bar:
        clock.now += 20.0
        tick(None)
        assert bar.pos == 1 and bar.current_item == "20 s elapsed, about 1 min 00 s left"
        assert not bar.show_eta


@pytest.mark.parametrize("value, seconds", [(None, 10.0), ("2.5", 2.5), ("abc", 10.0), ("-1", 10.0), ("nan", 10.0),
                                            ("inf", 10.0), ("0", 10.0)])
def test_progress_interval_from_the_environment(monkeypatch, value, seconds) -> None:  # noqa: ANN001
    """``$MHR_PROGRESS_INTERVAL``: seconds > 0; anything else keeps the default 10 s."""
    from mhr_cli.cli.shared import PROGRESS_VARIABLE, progress_interval

    if value is None:
        monkeypatch.delenv(PROGRESS_VARIABLE, raising=False)
    else:
        monkeypatch.setenv(PROGRESS_VARIABLE, value)
    assert progress_interval() == seconds
