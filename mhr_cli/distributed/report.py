"""Batch reports: the ``batch`` section every report carries, generic job entries, and merging
the reports of a batch's shards (``mhr report merge``)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from mhr_cli.constants import GENERATOR
from mhr_cli.distributed.job import Job, JobResult, batch_id, fingerprint
from mhr_cli.errors import InvalidOutput, InvalidParameters
from mhr_cli.files import write_bytes_atomic
from mhr_cli.outputs import check_output


def batch_section(command: str, all_jobs: Sequence[Job], shard: tuple[int, int] | None,
                  engine: str = "serial") -> dict[str, Any]:
    """Which batch a report belongs to: its id (command + every job key), size and shard."""
    return {"command": command, "id": batch_id(command, all_jobs), "jobs": len(all_jobs),
            "shard": list(shard) if shard else None, "engine": engine}


def job_record(job: Job, result: JobResult) -> dict[str, Any]:
    """The fields every report entry has: key, fingerprint (for ``--resume``), the raw result."""
    return {"key": job.key, "fingerprint": fingerprint(job), "skipped": result.skipped}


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

def _read_report(p: Path) -> dict[str, Any]:
    """One shard's report, checked to be an mhr batch report."""
    try:
        doc = json.loads(Path(p).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidParameters(f"{p}: report not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InvalidParameters(f"{p}: not a readable JSON report ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("jobs"), list) or not isinstance(doc.get("batch"), dict):
        raise InvalidParameters(f"{p}: not an mhr batch report (no batch or jobs field)")
    return doc


def _check_same_batch(p: Path, doc: dict[str, Any], first_path: Path, first: dict[str, Any]) -> None:
    if doc.get("format") != first.get("format"):
        raise InvalidParameters(f"{p}: format {doc.get('format')!r} differs from {first_path}'s "
                                f"{first.get('format')!r}")
    for field in ("command", "id", "jobs"):
        if doc["batch"].get(field) != first["batch"].get(field):
            raise InvalidParameters(f"{p}: batch {field} {doc['batch'].get(field)!r} differs from {first_path}'s "
                                    f"{first['batch'].get(field)!r} (another batch)")


def _shard_jobs(docs: list[tuple[Path, dict[str, Any]]]) -> tuple[list[dict[str, Any]], dict[int, Path], int]:
    """Every shard's jobs in batch order, the shards by number and their count; no shard or job twice."""
    shards: dict[int, Path] = {}
    count = None
    keys: dict[str, Path] = {}
    indices: dict[int, Path] = {}
    jobs = []
    for p, doc in docs:
        shard = doc["batch"].get("shard") or [1, 1]
        if count is None:
            count = shard[1]
        elif shard[1] != count:
            raise InvalidParameters(f"{p}: shard {shard[0]}/{shard[1]}, but {docs[0][0]} is one of {count} shards")
        if shard[0] in shards:
            raise InvalidParameters(f"{p}: shard {shard[0]}/{shard[1]} is also {shards[shard[0]]}")
        shards[shard[0]] = p
        for i, e in enumerate(doc["jobs"]):
            key, index = e.get("key"), e.get("index")
            if key is None or index is None:
                raise InvalidParameters(f"{p}: jobs[{i}] has no key or index")
            if key in keys:
                raise InvalidParameters(f"{p}: jobs[{i}] ({key}) is also in {keys[key]}")
            if index in indices:
                raise InvalidParameters(f"{p}: jobs[{i}] (index {index}) is also in {indices[index]}")
            keys[key], indices[index] = p, p
            jobs.append(e)
    jobs.sort(key=lambda e: e["index"])
    return jobs, shards, count or 1


def merge_reports(paths: Sequence[Path]) -> dict[str, Any]:
    """One report from the reports of a batch's shards.

    Checks that they are reports of one batch (same format, command and batch id), that no job
    appears twice (by key and by index) and that no shard is given twice; sums the summaries.
    The merged ``batch`` says which shards it holds and whether that is all of them.
    """
    if not paths:
        raise InvalidParameters("report merge: no reports given")
    docs = [(Path(p), _read_report(Path(p))) for p in paths]
    first_path, first = docs[0]
    for p, doc in docs:
        _check_same_batch(p, doc, first_path, first)
    jobs, shards, count = _shard_jobs(docs)
    total = first["batch"]["jobs"]
    sums: dict[str, Any] = {}
    for field in ("jobs", "succeeded", "failed", "skipped", "files", "bytes", "seconds"):
        sums[field] = sum(doc.get("summary", {}).get(field, 0) for _, doc in docs)
    sums["seconds"] = round(sums["seconds"], 4)
    complete = len(jobs) == total and sorted(shards) == list(range(1, count + 1))
    merged = {k: v for k, v in first.items() if k not in ("jobs", "summary", "batch", "ok")}
    merged["generator"] = GENERATOR
    merged["ok"] = sums["failed"] == 0 and complete
    merged["batch"] = {**{k: v for k, v in first["batch"].items() if k != "shard"},
                       "shards": sorted(shards), "of": count, "complete": complete,
                       "missing_jobs": total - len(jobs)}
    merged["jobs"] = jobs
    merged["summary"] = sums
    return merged
