"""Batch reports: the ``batch`` section every report carries, generic job entries, and merging
the reports of a batch's shards (``mhr report merge``)."""
from __future__ import annotations

import contextlib
import json
import math
import os
import re
from pathlib import Path
from typing import Any, Sequence

from mhr_cli.constants import GENERATOR
from mhr_cli import safeload
from mhr_cli.distributed.job import MAX_SHARDS, Job, JobResult, batch_id, fingerprint, shard_groups, shard_of
from mhr_cli.errors import InvalidOutput, InvalidParameters, short_value
from mhr_cli.files import write_bytes_atomic
from mhr_cli.outputs import check_output


def output_root(jobs: Sequence[Job]) -> str | None:
    """The folder (resolved) holding every folder the jobs write to, or None if they write nowhere."""
    folders = [os.path.realpath(f) for j in jobs for f in j.folders]
    if not folders:
        return None
    return os.fsencode(os.path.commonpath(folders)).decode("utf-8", "backslashreplace")


def batch_section(command: str, all_jobs: Sequence[Job], shard: tuple[int, int] | None,
                  engine: str = "serial") -> dict[str, Any]:
    """Which batch a report (and a journal) belongs to: its id (command + every job key), size,
    shard and output folder (resolved: a journal is bound to it)."""
    return {"command": command, "id": batch_id(command, all_jobs), "jobs": len(all_jobs),
            "shard": list(shard) if shard else None, "engine": engine, "output": output_root(all_jobs)}


def job_record(job: Job, result: JobResult) -> dict[str, Any]:
    """The fields every report entry has: key, fingerprint (for ``--resume``), the raw result, and
    the keys it ran after (they decide its shard: ``mhr report merge`` checks it)."""
    return {"key": job.key, "fingerprint": fingerprint(job), "skipped": result.skipped,
            **({"after": list(job.after)} if job.after else {})}


def summary(results: Sequence[JobResult], seconds: float) -> dict[str, Any]:
    """Counts and sums of a report (intermediate files, e.g. a long fit's chunks, not counted)."""
    failed = sum(not r.ok for r in results)
    finals = [o for r in results for o in r.outputs if not o.get("intermediate")]
    return {"jobs": len(results), "succeeded": len(results) - failed, "failed": failed,
            "skipped": sum(r.skipped for r in results), "files": len(finals),
            "bytes": sum(o["bytes"] for o in finals), "seconds": round(seconds, 4)}


def batch_report(kind: str, batch: dict[str, Any], jobs: Sequence[Job], results: Sequence[JobResult],
                 seconds: float, entry_fields: dict[str, Any] | None = None) -> dict[str, Any]:
    """A report for a batch of any job kind (``mhr fit``, ``mhr convert``, ``mhr animate``)."""
    entries = []
    for j, r in zip(jobs, results):
        e: dict[str, Any] = {"index": j.index, "source": j.label, "status": r.status, "outputs": r.outputs,
                             "seconds": round(r.seconds, 4), "warnings": r.warnings, **r.details}
        if not r.ok:
            e["error"], e["exit_code"] = r.error, r.exit_code
            if r.traceback:
                e["traceback"] = r.traceback
        e.update(job_record(j, r))
        entries.append(e)
    s = summary(results, seconds)
    return {"format": f"mhr-{kind}-report/1", "generator": GENERATOR, "ok": s["failed"] == 0,
            "batch": batch, **(entry_fields or {}), "jobs": entries, "summary": s}


def write_report(path: Path, report: dict[str, Any]) -> None:
    """Write the report as indented JSON, atomically."""
    write_bytes_atomic(path, (json.dumps(report, indent=2) + "\n").encode("utf-8"))


def check_report_path(path: Path | None) -> None:
    """Fail before any work if the report cannot be written (a missing folder is made later)."""
    if path is None:
        return
    if Path(path).is_dir():
        raise InvalidOutput(f"{path}: --report is a folder, not a file")
    check_output(Path(path), "report")


# -- merging shards ---------------------------------------------------------------------------

MAX_REPORT_BYTES = 256 << 20   # one shard's report
MAX_MERGE_BYTES = 1 << 30      # all the reports of one merge
MAX_BATCH_JOBS = 100_000_000   # jobs of one batch
MAX_KEY_CHARS = 4096


class _Schema:
    """Checks of one shard report's fields; every failure names the file and the field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, field: str, why: str) -> InvalidParameters:
        return InvalidParameters(f"{self.path}: {field}: {why}")

    def get(self, doc: dict[str, Any], key: str, field: str, kinds: tuple[type, ...], what: str,
            optional: bool = False) -> Any:
        if key not in doc:
            if optional:
                return None
            raise self.fail(field, f"missing ({what} expected)")
        v = doc[key]
        if (optional and v is None) or (isinstance(v, kinds) and not (isinstance(v, bool) and bool not in kinds)):
            return v
        raise self.fail(field, f"{what} expected, got {short_value(v, 40)}")

    def integer(self, doc: dict[str, Any], key: str, field: str, lo: int, hi: int, optional: bool = False) -> Any:
        v = self.get(doc, key, field, (int,), "an integer", optional)
        if v is not None and not lo <= v <= hi:
            raise self.fail(field, f"{v} is not in [{lo}, {hi:,}]")
        return v

    def text(self, doc: dict[str, Any], key: str, field: str, limit: int = MAX_KEY_CHARS,
             optional: bool = False) -> Any:
        v = self.get(doc, key, field, (str,), "text", optional)
        if v is not None and (len(v) > limit or "\x00" in v):
            raise self.fail(field, f"text over {limit} characters or with a NUL byte")
        return v


def _read_report(p: Path) -> dict[str, Any]:
    """One shard's report, read bounded (:mod:`mhr_cli.safeload`) and checked against the schema of
    an mhr batch report (what the merge uses; other fields are kept as they are)."""
    p = Path(p)
    if not p.exists():
        raise InvalidParameters(f"{p}: report not found")
    doc = safeload.parse_json(safeload.read_text(p, InvalidParameters, "report", MAX_REPORT_BYTES), str(p),
                              InvalidParameters)
    s = _Schema(p)
    if not isinstance(doc, dict):
        raise InvalidParameters(f"{p}: not an mhr batch report (a JSON object expected)")
    s.text(doc, "format", "format", 100)
    batch = s.get(doc, "batch", "batch", (dict,), "an object (which batch the report is of)")
    s.text(batch, "command", "batch.command", 100)
    if not re.fullmatch(r"[0-9a-f]{32}", s.text(batch, "id", "batch.id", 100)):
        raise s.fail("batch.id", "32 hexadecimal digits expected")
    total = s.integer(batch, "jobs", "batch.jobs", 0, MAX_BATCH_JOBS)
    shard = s.get(batch, "shard", "batch.shard", (list,), "[I, N] or null", optional=True)
    if shard is None:
        shard = [1, 1]
    if len(shard) != 2 or not all(type(x) is int for x in shard):
        raise s.fail("batch.shard", f"[I, N] of two integers expected, got {short_value(shard, 40)}")
    if not 1 <= shard[1] <= MAX_SHARDS or not 1 <= shard[0] <= shard[1]:
        raise s.fail("batch.shard", f"{shard[0]}/{shard[1]} is not a shard I/N with 1 <= I <= N <= {MAX_SHARDS:,}")
    jobs = s.get(doc, "jobs", "jobs", (list,), "a list of job entries")
    if len(jobs) > total:
        raise s.fail("jobs", f"{len(jobs)} entries, but the batch has {total} jobs")
    for i, e in enumerate(jobs):
        _check_entry(s, e, f"jobs[{i}]", total)
    summ = s.get(doc, "summary", "summary", (dict,), "an object", optional=True) or {}
    seconds = s.get(summ, "seconds", "summary.seconds", (int, float), "a number", optional=True) or 0
    if not math.isfinite(seconds) or seconds < 0:
        raise s.fail("summary.seconds", f"{seconds} is not a duration")
    doc["batch"]["shard"] = shard
    return doc


def _check_entry(s: _Schema, e: Any, where: str, total: int) -> None:
    if not isinstance(e, dict):
        raise s.fail(where, f"a job entry (object) expected, got {short_value(e, 40)}")
    s.text(e, "key", f"{where}.key")
    s.integer(e, "index", f"{where}.index", 0, max(0, total - 1))
    if s.get(e, "status", f"{where}.status", (str,), "text") not in ("ok", "failed"):
        raise s.fail(f"{where}.status", f"'ok' or 'failed' expected, got {short_value(e['status'], 40)}")
    s.get(e, "skipped", f"{where}.skipped", (bool,), "true or false", optional=True)
    s.integer(e, "exit_code", f"{where}.exit_code", 0, 255, optional=True)
    sec = s.get(e, "seconds", f"{where}.seconds", (int, float), "a number", optional=True)
    if sec is not None and sec < 0:
        raise s.fail(f"{where}.seconds", f"{sec} is not a duration")
    after = s.get(e, "after", f"{where}.after", (list,), "a list of job keys", optional=True) or []
    if len(after) > total or not all(isinstance(k, str) and len(k) <= MAX_KEY_CHARS for k in after):
        raise s.fail(f"{where}.after", "a list of job keys expected")
    outputs = s.get(e, "outputs", f"{where}.outputs", (list,), "a list of outputs")
    for k, o in enumerate(outputs):
        w = f"{where}.outputs[{k}]"
        if not isinstance(o, dict):
            raise s.fail(w, f"an output (object) expected, got {short_value(o, 40)}")
        s.text(o, "path", f"{w}.path")
        s.integer(o, "bytes", f"{w}.bytes", 0, 2 ** 63 - 1)
        s.get(o, "intermediate", f"{w}.intermediate", (bool,), "true or false", optional=True)


def _check_same_batch(p: Path, doc: dict[str, Any], first_path: Path, first: dict[str, Any]) -> None:
    if doc.get("format") != first.get("format"):
        raise InvalidParameters(f"{p}: format {short_value(doc.get('format'), 40)} differs from {first_path}'s "
                                f"{short_value(first.get('format'), 40)}")
    for field in ("command", "id", "jobs"):
        if doc["batch"].get(field) != first["batch"].get(field):
            raise InvalidParameters(f"{p}: batch.{field} {short_value(doc['batch'].get(field), 40)} differs from "
                                    f"{first_path}'s {short_value(first['batch'].get(field), 40)} (another batch)")


def _shard_jobs(docs: list[tuple[Path, dict[str, Any]]]) -> tuple[list[dict[str, Any]], dict[int, Path], int]:
    """Every shard's jobs in batch order, the shards by number and their count; no shard or job twice,
    every job in the shard its key (or the key of the job that waits for it) belongs to."""
    shards: dict[int, Path] = {}
    count = docs[0][1]["batch"]["shard"][1]
    if len(docs) > count:
        raise InvalidParameters(f"{docs[0][0]}: batch.shard: one of {count} shards, but {len(docs)} reports given")
    keys: dict[str, Path] = {}
    indices: dict[int, Path] = {}
    jobs = []
    for p, doc in docs:
        i, n = doc["batch"]["shard"]
        if n != count:
            raise InvalidParameters(f"{p}: batch.shard: shard {i}/{n}, but {docs[0][0]} is one of {count} shards")
        if i in shards:
            raise InvalidParameters(f"{p}: batch.shard: shard {i}/{n} is also {shards[i]}")
        shards[i] = p
        for k, e in enumerate(doc["jobs"]):
            key, index = e["key"], e["index"]
            if key in keys:
                raise InvalidParameters(f"{p}: jobs[{k}].key: {short_value(key, 80)} is also in {keys[key]}")
            if index in indices:
                raise InvalidParameters(f"{p}: jobs[{k}].index: index {index} is also in {indices[index]}")
            keys[key], indices[index] = p, p
        group = shard_groups([(e["key"], e.get("after") or ()) for e in doc["jobs"]])
        for k, e in enumerate(doc["jobs"]):
            home = shard_of(group[e["key"]], count)
            if home != i:
                raise InvalidParameters(f"{p}: jobs[{k}].key: {short_value(e['key'], 80)} belongs to shard "
                                        f"{home}/{count}, not {i}/{count} (a report of another split)")
            jobs.append(e)
    jobs.sort(key=lambda e: e["index"])
    return jobs, shards, count


def job_summary(jobs: Sequence[dict[str, Any]], seconds: float) -> dict[str, Any]:
    """A report's summary recomputed from its job entries (what :func:`summary` counts)."""
    failed = sum(e["status"] != "ok" for e in jobs)
    finals = [o for e in jobs for o in e["outputs"] if not o.get("intermediate")]
    return {"jobs": len(jobs), "succeeded": len(jobs) - failed, "failed": failed,
            "skipped": sum(bool(e.get("skipped")) for e in jobs), "files": len(finals),
            "bytes": sum(o["bytes"] for o in finals), "seconds": round(seconds, 4)}


def merge_reports(paths: Sequence[Path]) -> dict[str, Any]:
    """One report from the reports of a batch's shards.

    Each report is checked against the schema of a batch report (bounded: see
    :func:`_read_report`); they must be of one batch (same format, command, batch id and job
    count), no shard given twice, no job twice (by key and by index), every job in its shard
    (the split of ``--shard I/N``). The merged summary is recomputed from the jobs (a shard's own
    ``summary`` and ``ok`` are not trusted; ``seconds`` is the sum of the shards' wall-clock
    times), and ``ok`` is true only when no job failed and every job of the batch is there. The
    merged ``batch`` says which shards it holds and whether that is all of them.
    """
    if not paths:
        raise InvalidParameters("report merge: no reports given")
    if len(paths) > MAX_SHARDS:
        raise InvalidParameters(f"report merge: {len(paths)} reports, at most {MAX_SHARDS:,} shards")
    total_bytes = 0
    for p in paths:   # sizes first: a merge that would hold too much is refused before reading
        with contextlib.suppress(OSError, ValueError):
            total_bytes += os.stat(p).st_size if Path(p).is_file() else 0
    if total_bytes > MAX_MERGE_BYTES:
        raise InvalidParameters(f"report merge: the reports hold {total_bytes:,} bytes, over the "
                                f"{MAX_MERGE_BYTES >> 20} MiB limit of one merge")
    docs = [(Path(p), _read_report(Path(p))) for p in paths]
    first_path, first = docs[0]
    for p, doc in docs:
        _check_same_batch(p, doc, first_path, first)
    jobs, shards, count = _shard_jobs(docs)
    total = first["batch"]["jobs"]
    seconds = sum((doc.get("summary") or {}).get("seconds") or 0 for _, doc in docs)
    sums = job_summary(jobs, seconds)
    complete = len(jobs) == total and len(shards) == count
    merged = {k: v for k, v in first.items() if k not in ("jobs", "summary", "batch", "ok")}
    merged["generator"] = GENERATOR
    merged["ok"] = sums["failed"] == 0 and complete
    merged["batch"] = {**{k: v for k, v in first["batch"].items() if k != "shard"},
                       "shards": sorted(shards), "of": count, "complete": complete,
                       "missing_jobs": total - len(jobs)}
    merged["jobs"] = jobs
    merged["summary"] = sums
    return merged
