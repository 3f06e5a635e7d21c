"""``--resume``: a job is skipped only when its journal (or report) record matches its inputs' SHA-256,
options and the tool version and its outputs are there; a client SIGKILLed mid-batch leaves only
complete files, and the rerun redoes exactly the jobs its journal did not record."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from click.testing import CliRunner

import mhr_cli.distributed.job as jobmod
from mhr_cli.cli import main
from mhr_cli.distributed import Engine, Job, Journal, run_jobs
from mhr_cli.distributed.journal import journal_records
from mhr_cli.distributed.staging import clean_staging, staging_prefix
from mhr_cli.export import plan_export
from mhr_cli.export.run import export_jobs
from tests.distributed_helpers import always_die, die_once, export_manifest, fine, hidden, outputs_of

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: object):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture()
def batch(tmp_path: Path, default_model):  # noqa: ANN001, ANN201
    manifest = export_manifest(default_model, tmp_path, 6)
    out = tmp_path / "out"
    out.mkdir()
    return manifest, out


def _run(manifest: Path, out: Path, report: Path, resume: bool = True) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        jobs = export_jobs(plan_export(manifest, out))
    journal = Journal(Path(str(report) + ".journal"), {"id": "test"}, resume, report)
    try:
        results = run_jobs(jobs, Engine("serial"), journal=journal, resume=resume)
    finally:
        journal.close()
    return {j.key: r for j, r in zip(jobs, results)}


def test_resume_skips_only_matching_finished_jobs(batch, tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    manifest, out = batch
    report = tmp_path / "r.json"
    first = _run(manifest, out, report, resume=False)
    assert all(r.ok and not r.skipped for r in first.values()) and len(first) == 6
    assert len(list(journal_records(Path(str(report) + ".journal")))) == 6
    again = _run(manifest, out, report)
    assert all(r.skipped for r in again.values())
    assert {k: r.outputs for k, r in again.items()} == {k: r.outputs for k, r in first.items()}
    # a changed input, a deleted output, a resized output: exactly those jobs are redone
    keys = sorted(first)
    params = json.loads(manifest.read_text())["jobs"]
    p1 = manifest.parent / params[1]["params"]
    doc = json.loads(p1.read_text())
    doc["pose"][0][6] += 0.01
    p1.write_text(json.dumps(doc))
    Path(first[keys[2]].outputs[0]["path"]).unlink()
    with open(first[keys[3]].outputs[0]["path"], "ab") as f:
        f.write(b"x")
    third = _run(manifest, out, report)
    redone = sorted(k for k, r in third.items() if not r.skipped)
    assert redone == sorted({"e01_lod5.usdc", keys[2], keys[3]}), redone
    assert all(r.ok for r in third.values())
    # another tool version: everything is redone
    monkeypatch.setattr(jobmod, "GENERATOR", "mhr 9.9.9")
    assert not any(r.skipped for r in _run(manifest, out, report).values())


def test_resume_from_the_report_alone_and_a_torn_journal(batch, tmp_path: Path) -> None:  # noqa: ANN001
    manifest, out = batch
    report = tmp_path / "r.json"
    r = _cli("export", "--params", manifest, "-o", out, "--report", report)
    assert r.exit_code == 0, r.output
    journal = Path(str(report) + ".journal")
    journal.unlink()                     # only the report is left
    r = _cli("export", "--params", manifest, "-o", out, "--report", report, "--resume")
    assert r.exit_code == 0, r.output
    assert "6 finished earlier (--resume)" in r.output
    doc = json.loads(report.read_text())
    assert doc["summary"]["skipped"] == 6 and all(j["skipped"] for j in doc["jobs"])
    assert all(len(j["params_sha256"]) == 64 for j in doc["jobs"])      # details survive a resume
    # a torn last line (a client killed while writing it) is ignored
    with open(journal, "a") as f:
        f.write('{"key": "e00_lod4.obj", "fingerprint": {"kind"')
    r = _cli("export", "--params", manifest, "-o", out, "--report", report, "--resume")
    assert r.exit_code == 0 and "6 finished earlier" in r.output


def test_resume_needs_a_report_or_journal(tmp_path: Path) -> None:
    r = _cli("export", "-o", tmp_path / "a.glb", "--resume")
    assert r.exit_code == 5 and "--resume needs the previous run's --report" in r.output
    assert list(tmp_path.iterdir()) == []


def test_stale_staging_folders_are_cleaned(tmp_path: Path) -> None:
    stale = tmp_path / (staging_prefix("a.glb") + "x1")
    stale.mkdir()
    (stale / "a.glb").write_bytes(b"partial")
    other = tmp_path / (staging_prefix("b.glb") + "x2")   # another output's: not ours to touch
    other.mkdir()
    assert clean_staging([(tmp_path, "a.glb")]) == 1
    assert not stale.exists() and other.exists()


def test_client_sigkill_then_resume_redoes_only_unfinished_jobs(tmp_path: Path, default_model) -> None:  # noqa: ANN001
    manifest = export_manifest(default_model, tmp_path, 14)
    out = tmp_path / "out"
    out.mkdir()
    report = tmp_path / "r.json"
    journal = Path(str(report) + ".journal")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "mhr_cli.cli", "export", "--params", str(manifest), "-o", str(out),
           "--report", str(report)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    mid_job = False
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(journal_records(journal))) >= 3 and any(out.glob(".*.mhr-*")):
                os.killpg(proc.pid, signal.SIGKILL)      # the client (serial: it runs the jobs too)
                proc.wait(60)
                mid_job = any(out.glob(".*.mhr-*"))     # a job's staging folder was left behind
                break
            time.sleep(0.002)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(60)
    assert proc.returncode == -signal.SIGKILL, "the batch ended before it could be killed"
    assert mid_job, "the client was killed while a job was writing"
    assert not report.exists()                             # a killed client writes no report
    recorded = {r["key"] for r in journal_records(journal)}
    assert 3 <= len(recorded) < 14
    for p in out.iterdir():                               # only complete files
        if not p.name.startswith("."):
            assert p.stat().st_size > 0
    r = _cli("export", "--params", manifest, "-o", out, "--report", report, "--resume")
    assert r.exit_code == 0, r.output
    doc = json.loads(report.read_text())
    assert doc["summary"]["skipped"] == len(recorded)
    assert sorted(j["key"] for j in doc["jobs"] if not j["skipped"]) == \
        sorted(j["key"] for j in doc["jobs"] if j["key"] not in recorded)
    assert doc["summary"]["jobs"] - doc["summary"]["skipped"] == 14 - len(recorded)
    assert hidden(out) == []                              # the killed job's staging folder is gone
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert _cli("export", "--params", manifest, "-o", fresh).exit_code == 0
    assert outputs_of(out) == outputs_of(fresh)


def test_a_dying_pool_worker_is_replaced_and_bounded(tmp_path: Path) -> None:
    jobs = [Job("once", 0, "dies once", die_once, tmp_path / "once"),
            Job("always", 1, "always dies", always_die, tmp_path / "always")] + \
           [Job(f"fine{i}", i + 2, "fine", fine, i) for i in range(3)]
    results = run_jobs(jobs, Engine("processes", workers=2, retries=2))
    assert [r.status for r in results] == ["ok", "failed", "ok", "ok", "ok"]
    assert "worker process died 3 times" in results[1].error
    # bounded: 3 deaths of its own (1 run + 2 retries, each alone in the pool), plus at most one
    # run whose death it shared with another job (a shared death charges nobody: they rerun alone)
    assert 3 <= len((tmp_path / "always").read_text()) <= 4
    assert [r.details["n"] for r in results[2:]] == [0, 1, 2]
