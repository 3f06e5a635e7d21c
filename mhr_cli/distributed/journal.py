"""The journal of a batch: one JSON line per finished job, appended and fsynced as each job ends.

A killed client writes no report, but every job it saw finish is in its journal; ``--resume``
reads the journal (and the previous report, if there is one) and skips a job whose record
says it succeeded with the same inputs (SHA-256), options and tool version, and whose output
files are all still there with their recorded sizes. Anything else is run again. A torn last
line (the client died while writing it) is ignored.

The journal sits beside the report (``REPORT.journal``) unless ``--journal`` names it.
"""
from __future__ import annotations

import contextlib
import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterator

from mhr_cli.constants import GENERATOR
from mhr_cli.distributed.job import Job, JobResult, fingerprint
from mhr_cli.errors import InvalidOutput

FORMAT = "mhr-journal/1"


def journal_path(report: Path | None, journal: Path | None) -> Path | None:
    """``--journal``, else ``REPORT.journal`` beside ``--report``, else None (no journal)."""
    if journal is not None:
        return Path(journal)
    if report is not None:
        return Path(str(report) + ".journal")
    return None


class Journal:
    """An append-only JSON-lines file of job records (see the module docstring)."""

    def __init__(self, path: Path, batch: dict[str, Any], resume: bool = False, report: Path | None = None):
        self.path = Path(path)
        folder = self.path.parent if str(self.path.parent) else Path(".")
        if not folder.is_dir():
            raise InvalidOutput(f"{self.path}: journal folder '{folder}' does not exist")
        if self.path.is_dir():
            raise InvalidOutput(f"{self.path}: the journal is a folder, not a file")
        self.previous: dict[str, dict[str, Any]] = {}
        if resume:
            if report is not None and Path(report).is_file():
                self.previous.update(_report_records(Path(report)))
            self.previous.update({r["key"]: r for r in read_journal(self.path)})
        mode = "a" if resume and self.path.is_file() else "w"
        try:
            self._file = open(self.path, mode, encoding="utf-8")
        except OSError as e:
            raise InvalidOutput(f"{self.path}: cannot write the journal ({e.strerror or e})") from None
        try:
            self._write({"journal": FORMAT, "generator": GENERATOR, "batch": batch, "resume": resume})
        except InvalidOutput:
            if mode == "w":   # a journal that could not even hold its header is not left behind
                self.path.unlink(missing_ok=True)
            raise

    def _write(self, record: dict[str, Any]) -> None:
        try:
            self._file.write(json.dumps(record, sort_keys=True) + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as e:   # a full disk: one line naming the journal, exit code 5
            with contextlib.suppress(OSError):   # closing flushes the same bytes again
                self._file.close()
            reason = e.strerror or str(e)
            raise InvalidOutput(f"{self.path}: cannot write the journal ({reason[:1].lower()}{reason[1:]})") from None

    def append(self, job: Job, result: JobResult, finger: dict[str, Any] | None = None) -> None:
        """Record a finished job (durably: the line is on disk when this returns)."""
        record = {k: v for k, v in asdict(result).items() if k != "stages"}   # wall-clock detail, not a record
        self._write({"key": job.key, "fingerprint": finger or fingerprint(job), "result": record})

    def record_for(self, job: Job) -> dict[str, Any] | None:
        return self.previous.get(job.key)

    def close(self) -> None:
        self._file.close()


def read_journal(path: Path) -> Iterator[dict[str, Any]]:
    """The job records of a journal (header lines and a torn last line are skipped)."""
    if not path.is_file():
        return
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict) and "key" in rec and isinstance(rec.get("result"), dict):
                yield rec


# report entry fields that are not a job kind's own details
ENTRY_FIELDS = {"index", "source", "params", "format", "lods", "output", "options", "status", "outputs",
                "seconds", "warnings", "error", "exit_code", "traceback", "key", "fingerprint", "skipped"}


def _report_records(path: Path) -> dict[str, dict[str, Any]]:
    """Job records from a previous report (entries that carry their key and fingerprint)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    out = {}
    for e in doc.get("jobs", []) if isinstance(doc, dict) else []:
        if isinstance(e, dict) and "key" in e and "fingerprint" in e:
            result = {k: e.get(k) for k in ("index", "status", "outputs", "seconds", "warnings", "error")}
            result["exit_code"] = e.get("exit_code", 0)
            result["details"] = {k: v for k, v in e.items() if k not in ENTRY_FIELDS}
            out[e["key"]] = {"key": e["key"], "fingerprint": e["fingerprint"], "result": result}
    return out


def finished(record: dict[str, Any] | None, finger: dict[str, Any]) -> JobResult | None:
    """The recorded result if it lets the job be skipped: it succeeded, with this fingerprint, and
    every output is still there with its recorded size; else None."""
    if not record or record.get("fingerprint") != finger:
        return None
    r = record["result"]
    if r.get("status") != "ok":
        return None
    for o in r.get("outputs", []):
        p = Path(o["path"])
        try:
            if p.stat().st_size != o["bytes"]:
                return None
        except OSError:
            return None
    fields = {k: v for k, v in r.items() if k in JobResult.__dataclass_fields__}
    fields["skipped"] = True
    return JobResult(**fields)
