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
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / (staging_prefix("a.glb").replace(f"-{os.getpid()}-", f"-{dead}-") + "x1")
    stale.mkdir()
    (stale / "a.glb").write_bytes(b"partial")
    live = tmp_path / (staging_prefix("a.glb") + "x2")   # this live process's: not the clean-up's to touch
    live.mkdir()
    assert clean_staging([(tmp_path, "a.glb")]) == 1
    assert not stale.exists() and live.exists()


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


INTERRUPTIBLE = """
import signal, sys
# as in a terminal's foreground job (a test runner started in the background inherits SIGINT ignored)
signal.signal(signal.SIGINT, signal.default_int_handler)
from mhr_cli.cli import main
main(sys.argv[1:], prog_name="mhr")
"""


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux's /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                if int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry))
            except (OSError, IndexError, ValueError):
                continue
    return out


def test_a_ctrl_c_while_pool_workers_start_prints_one_line(tmp_path: Path, reference_dir: Path) -> None:
    """Ctrl-C (SIGINT to the whole process group) the moment ``--jobs 2`` spawns its first worker,
    before that worker has set up its signals: one line on the terminal (the workers start with
    SIGINT ignored, no traceback of theirs), exit 130, nothing written. Tries from the spawn to the
    worker's imports: the window is its interpreter's start-up."""
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"defaults": {"lod": 6}, "jobs": [
        {"params": None, "output": f"n{i:02d}.glb"} for i in range(8)]}))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for trial, delay in enumerate((0.0, 0.01, 0.02, 0.04, 0.08, 0.16)):
        out = tmp_path / f"out{trial}"
        p = subprocess.Popen([sys.executable, "-c", INTERRUPTIBLE, "export", "--assets", str(reference_dir), "--params",
                              str(manifest), "-o", str(out), "--jobs", "2"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
        try:
            deadline = time.monotonic() + 60
            while len(_children(p.pid)) < 2 and time.monotonic() < deadline:   # the resource tracker, a worker
                time.sleep(0.002)
            assert len(_children(p.pid)) >= 2, "no pool worker started"
            time.sleep(delay)
            os.killpg(p.pid, signal.SIGINT)
            _, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        lines = [ln for ln in err.splitlines() if not ln.startswith("warning: ")]
        assert p.returncode == 130 and len(lines) == 1, f"{delay} s after the spawn: {err}"
        assert lines[0].startswith("error: interrupted (SIGINT): "), lines
        assert not out.exists() or [q for q in out.rglob("*")] == []


# -- hostile journals and reports: bound to their batch, records checked, one line for what is not a journal --

def _error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("error:")]


@pytest.fixture()
def journaled(tmp_path: Path, default_model):  # noqa: ANN001, ANN201
    """A finished 3-job export batch with its journal (no report: the journal alone is what --resume reads)."""
    manifest = export_manifest(default_model, tmp_path, 3)
    out = tmp_path / "out"
    out.mkdir()
    journal = tmp_path / "batch.journal"
    r = _cli("export", "--params", manifest, "-o", out, "--journal", journal)
    assert r.exit_code == 0, r.output
    return manifest, out, journal


def _resume(manifest: Path, out: Path, journal: Path):  # noqa: ANN202
    return _cli("export", "--params", manifest, "-o", out, "--journal", journal, "--resume")


def _finished_earlier(output: str) -> int:
    for line in output.splitlines():
        if "finished earlier (--resume)" in line:
            return int(line.split(" ok, ")[1].split(" failed, ")[1].split(" finished")[0])
    return 0


def test_a_journal_of_another_output_folder_is_refused(journaled, tmp_path: Path) -> None:  # noqa: ANN001
    manifest, out, journal = journaled
    before = journal.read_bytes()
    other = tmp_path / "other"
    other.mkdir()
    r = _resume(manifest, other, journal)
    lines = _error_lines(r.output)
    assert r.exit_code == 5 and len(lines) == 1, r.output
    assert lines[0].startswith(f"error: {journal}: line 1: the journal of another output folder (")
    assert list(other.iterdir()) == [] and journal.read_bytes() == before     # nothing done, nothing written
    assert "Traceback" not in r.output
    # the same batch in its own folder resumes, from another working directory and spelling of -o
    r = _resume(manifest, out / ".." / "out", journal)
    assert r.exit_code == 0 and _finished_earlier(r.output) == 3, r.output


def test_a_journal_of_another_batch_or_not_a_journal_is_refused(journaled, tmp_path: Path) -> None:  # noqa: ANN001
    manifest, out, journal = journaled
    lines = journal.read_text().splitlines()
    header = json.loads(lines[0])
    cases = {
        "garbage": (b"hello\n" + journal.read_bytes(), "line 1: not an mhr journal (invalid JSON"),
        "a record first": (("\n".join(lines[1:]) + "\n").encode(), "line 1: not an mhr journal (no mhr-journal/1"),
        "binary": (b"\xff\xfe\x00\x01" * 10, "line 1: not an mhr journal (not UTF-8 at byte 0)"),
        "another format": ((json.dumps({**header, "journal": "mhr-journal/9"}) + "\n").encode(),
                           "line 1: journal format 'mhr-journal/9', not mhr-journal/1"),
        "another command": ((json.dumps({**header, "batch": {**header["batch"], "command": "fit"}}) + "\n").encode(),
                            "line 1: the journal of another batch (command 'fit', this run's is 'export')"),
        "another batch": ((json.dumps({**header, "batch": {**header["batch"], "id": "0" * 32}}) + "\n").encode(),
                          "line 1: the journal of another batch (batch id"),
        "a later header of another folder": (
            journal.read_bytes() + (json.dumps({**header, "batch": {**header["batch"], "output": "/x"}}) +
                                    "\n").encode(), "line 5: the journal of another output folder ('/x'"),
        "a batch that is not an object": ((json.dumps({**header, "batch": [1]}) + "\n").encode(),
                                          "line 1: not an mhr journal (no batch section)"),
        "deep nesting": (b"[" * 100_000 + b"]" * 100_000 + b"\n", "line 1: not an mhr journal (nested more than"),
    }
    for name, (data, message) in cases.items():
        journal.write_bytes(data)
        r = _resume(manifest, out, journal)
        errors = _error_lines(r.output)
        assert r.exit_code == 5 and len(errors) == 1 and message in errors[0], (name, r.output)
        assert errors[0].startswith(f"error: {journal}: ") and "Traceback" not in r.output, name
        assert journal.read_bytes() == data, name                  # refused before any work
    # a journal that is a folder, a FIFO: one line too
    journal.unlink()
    os.mkfifo(journal)
    r = _resume(manifest, out, journal)
    assert r.exit_code == 5 and len(_error_lines(r.output)) == 1 and "FIFO" in r.output, r.output


def test_journal_size_caps(journaled, tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    import mhr_cli.distributed.journal as jm

    manifest, out, journal = journaled
    good = journal.read_bytes()
    big = tmp_path / "big.journal"
    with open(big, "wb") as f:              # 2.5 GB, sparse: refused by its size, never read
        f.write(good)
        f.truncate(2_500_000_000)
    r = _resume(manifest, out, big)
    errors = _error_lines(r.output)
    assert r.exit_code == 5 and len(errors) == 1, r.output
    assert f"{big}: the journal is 2,500,000,000 bytes, over the 256 MiB limit" in errors[0]
    # a line over the per-line cap: a record over it is no record (its job reruns), a header over it is refused
    lines = good.decode().splitlines(keepends=True)
    longest = max(len(x.encode()) for x in lines[1:])
    monkeypatch.setattr(jm, "MAX_LINE_BYTES", longest - 1)
    journal.write_bytes(good)
    r = _resume(manifest, out, journal)
    assert r.exit_code == 0 and _finished_earlier(r.output) < 3, r.output
    monkeypatch.setattr(jm, "MAX_LINE_BYTES", 20)
    r = _resume(manifest, out, journal)
    assert r.exit_code == 5 and "line 1: not an mhr journal (a line over the" in r.output, r.output


def _records(journal: Path) -> tuple[list[str], list[dict]]:
    lines = journal.read_text().splitlines()
    return lines[:1], [json.loads(x) for x in lines[1:] if '"key"' in x and '"journal"' not in x]


def test_records_that_do_not_prove_a_finished_job_rerun_it(journaled, tmp_path: Path) -> None:  # noqa: ANN001
    manifest, out, journal = journaled
    head, recs = _records(journal)
    assert len(recs) == 3
    victim = recs[0]
    out_file = Path(victim["result"]["outputs"][0]["path"])
    outside = tmp_path / "outside" / out_file.name
    outside.parent.mkdir()
    outside.write_bytes(out_file.read_bytes())
    same_size = bytearray(out_file.read_bytes())
    same_size[-1] ^= 1
    o = victim["result"]["outputs"][0]

    def with_outputs(outputs: list) -> dict:
        return {**victim, "result": {**victim["result"], "outputs": outputs}}

    variants = {
        "no outputs": with_outputs([]),
        "the folder itself": with_outputs([{**o, "path": str(out)}]),
        "dot": with_outputs([{**o, "path": "."}]),
        "a file outside the output folder": with_outputs([{**o, "path": str(outside)}]),
        "a relative escape": with_outputs([{**o, "path": str(out / ".." / "outside" / out_file.name)}]),
        "a wrong size": with_outputs([{**o, "bytes": o["bytes"] + 1}]),
        "a wrong SHA-256": with_outputs([{**o, "sha256": "0" * 64}]),
        "no SHA-256": with_outputs([{k: v for k, v in o.items() if k != "sha256"}]),
        "a NUL in the path": with_outputs([{**o, "path": str(out_file) + "\x00x"}]),
        "bytes as text": with_outputs([{**o, "bytes": str(o["bytes"])}]),
        "a 5000-digit size": None,
        "an unhashable key": {**victim, "key": [victim["key"]]},
        "a dict key": {**victim, "key": {"a": 1}},
        "a failed job": {**victim, "result": {**victim["result"], "status": "failed"}},
        "status of another type": {**victim, "result": {**victim["result"], "status": ["ok"]}},
        "outputs not a list": {**victim, "result": {**victim["result"], "outputs": {"path": str(out_file)}}},
        "a result that is a list": {**victim, "result": [1, 2]},
        "a fingerprint of another option": {**victim, "fingerprint": {**victim["fingerprint"], "options": {}}},
        "deep nesting": None,
        "warnings not text": {**victim, "result": {**victim["result"], "warnings": [1, {"a": []}]}},
        "an index of 1e30": {**victim, "result": {**victim["result"], "index": 10 ** 30}},
    }
    for name, rec in variants.items():
        if name == "a 5000-digit size":
            line = json.dumps(with_outputs([{**o, "bytes": 0}])).replace('"bytes": 0', '"bytes": ' + "9" * 5000)
        elif name == "deep nesting":
            line = json.dumps({**victim, "result": {**victim["result"], "details": 1}}).replace(
                '"details": 1', '"details": ' + "[" * 5000 + "]" * 5000)
        else:
            line = json.dumps(rec)
        journal.write_text("\n".join(head + [line] + [json.dumps(r) for r in recs[1:]]) + "\n")
        out_file.write_bytes(same_size if name == "a wrong SHA-256" else out_file.read_bytes())
        r = _resume(manifest, out, journal)
        assert r.exit_code == 0, (name, r.output)
        assert _finished_earlier(r.output) == 2, (name, r.output)   # the victim ran again
        assert "Traceback" not in r.output, name
    # a record whose output was edited in place (same size, other bytes) is not finished either
    journal.write_text("\n".join(head + [json.dumps(r) for r in recs]) + "\n")
    out_file.write_bytes(same_size)
    r = _resume(manifest, out, journal)
    assert r.exit_code == 0 and _finished_earlier(r.output) == 2, r.output
    assert out_file.read_bytes() != bytes(same_size)              # rewritten by the rerun


def test_a_report_of_another_folder_is_refused_and_a_torn_line_gets_its_own_header(batch, tmp_path: Path) -> None:  # noqa: ANN001
    manifest, out = batch
    report = tmp_path / "r.json"
    assert _cli("export", "--params", manifest, "-o", out, "--report", report).exit_code == 0
    Path(str(report) + ".journal").unlink()
    other = tmp_path / "other"
    r = _cli("export", "--params", manifest, "-o", other, "--report", report, "--resume")
    assert r.exit_code == 5 and len(_error_lines(r.output)) == 1, r.output
    assert f"{report}: batch: the report of another output folder" in r.output and not other.exists()
    report.write_text("[1, 2]")
    r = _cli("export", "--params", manifest, "-o", out, "--report", report, "--resume")
    assert r.exit_code == 5 and f"{report}: not an mhr batch report (no jobs list)" in r.output, r.output
    # a torn last line, then a resume: the new header is a line of its own, and the next resume reads it
    report.unlink()
    journal = Path(str(report) + ".journal")
    assert _cli("export", "--params", manifest, "-o", out, "--report", report).exit_code == 0
    with open(journal, "a") as f:
        f.write('{"key": "e00_lod4.obj", "fingerprint": {"kind"')
    for _ in range(2):
        r = _cli("export", "--params", manifest, "-o", out, "--report", report, "--resume")
        assert r.exit_code == 0 and "6 finished earlier" in r.output, r.output
    headers = [json.loads(x) for x in journal.read_text().splitlines() if x.startswith('{"batch"')]
    assert len(headers) == 3 and all(h["journal"] == "mhr-journal/1" for h in headers)
