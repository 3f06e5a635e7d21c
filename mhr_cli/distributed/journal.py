"""The journal of a batch: one JSON line per finished job, appended and fsynced as each job ends.

A killed client writes no report, but every job it saw finish is in its journal; ``--resume``
reads the journal (and the previous report, if there is one) and skips a job whose record
says it succeeded with the same inputs (SHA-256), options and tool version, and whose output
files are all still there, inside the job's output folder, with their recorded sizes and
SHA-256. Anything else is run again. A torn last line (the client died while writing it) is
ignored.

A journal is bound to its batch: every run writes a header line (``{"journal":
"mhr-journal/1", "batch": {"command", "id", "output", …}}``) and a journal whose headers are of
another batch (command and job keys) or another output folder, or a file that is not a
journal, is refused before any work (exit code 5), naming the file and the line. Records are
checked against a schema (types, sizes): a record that does not match it is simply not a
finished job. The file is read streaming, at most ``MAX_JOURNAL_BYTES`` in all and
``MAX_LINE_BYTES`` per line.

The journal sits beside the report (``REPORT.journal``) unless ``--journal`` names it.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import stat
from dataclasses import asdict
from pathlib import Path
from typing import Any, Collection, Iterator

from mhr_cli import safeload
from mhr_cli.constants import GENERATOR
from mhr_cli.distributed.job import Job, JobResult, fingerprint
from mhr_cli.errors import InvalidOutput, short_value
from mhr_cli.files import sha256_file

FORMAT = "mhr-journal/1"
MAX_JOURNAL_BYTES = 256 << 20     # a journal (or a previous report) read by --resume
MAX_LINE_BYTES = 16 << 20         # one record
MAX_PATH_CHARS = 4096             # a key or an output path
MAX_OUTPUTS = 100_000             # outputs of one job
MAX_MESSAGES = 10_000             # warnings or notes of one job
_SHA256 = re.compile(r"[0-9a-f]{64}")


def journal_path(report: Path | None, journal: Path | None) -> Path | None:
    """``--journal``, else ``REPORT.journal`` beside ``--report``, else None (no journal)."""
    if journal is not None:
        return Path(journal)
    if report is not None:
        return Path(str(report) + ".journal")
    return None


class Journal:
    """An append-only JSON-lines file of job records (see the module docstring).

    ``batch`` is the run's batch section (:func:`mhr_cli.distributed.report.batch_section`); with
    ``resume``, ``previous`` holds the records :func:`read_previous` found (read here when None).
    """

    def __init__(self, path: Path, batch: dict[str, Any], resume: bool = False, report: Path | None = None,
                 previous: dict[str, bytes] | None = None):
        self.path = Path(path)
        folder = self.path.parent if str(self.path.parent) else Path(".")
        if not folder.is_dir():
            raise InvalidOutput(f"{self.path}: journal folder '{folder}' does not exist")
        if self.path.is_dir():
            raise InvalidOutput(f"{self.path}: the journal is a folder, not a file")
        self.previous: dict[str, bytes] = {}
        if resume:
            self.previous = previous if previous is not None else read_previous(self.path, report, batch)
        mode = "a" if resume and self.path.is_file() else "w"
        try:
            torn = mode == "a" and _ends_torn(self.path)
            self._file = open(self.path, mode, encoding="utf-8")
        except OSError as e:
            raise InvalidOutput(f"{self.path}: cannot write the journal ({e.strerror or e})") from None
        try:
            if torn:   # a killed client's last line: end it, so the header below is a line of its own
                self._file.write("\n")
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
        """The previous run's checked record of ``job`` (see :func:`valid_record`), or None."""
        raw = self.previous.get(job.key)
        return parse_record(raw) if raw is not None else None

    def close(self) -> None:
        self._file.close()


def _ends_torn(path: Path) -> bool:
    """Whether a non-empty file does not end with a newline."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return False
        f.seek(-1, os.SEEK_END)
        return f.read(1) != b"\n"


# -- reading ---------------------------------------------------------------------------------

class _Bad(Exception):
    """A line that is not valid bounded JSON (the reason is its message)."""


def _parse_line(raw: bytes) -> Any:
    """One line as bounded JSON (:func:`mhr_cli.safeload.parse_json`), or None."""
    try:
        return _parse(raw)
    except _Bad:
        return None


def parse_record(raw: bytes) -> dict[str, Any] | None:
    """A record line (as :func:`read_journal` keeps them) checked by :func:`valid_record`, or None."""
    doc = _parse_line(raw)
    return valid_record(doc) if doc is not None else None


def _parse(raw: bytes) -> Any:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise _Bad(f"not UTF-8 at byte {e.start}") from None
    try:
        return safeload.parse_json(text, "", _Bad)
    except _Bad as e:
        raise _Bad(str(e).removeprefix(": ")) from None


def _lines(f: Any) -> Iterator[tuple[int, bytes | None]]:
    """(line number, bytes) of each line of a binary file; None for a line over ``MAX_LINE_BYTES``,
    whose bytes are skipped without being held."""
    number = 0
    while True:
        raw = f.readline(MAX_LINE_BYTES + 1)
        if not raw:
            return
        number += 1
        if len(raw) > MAX_LINE_BYTES:
            while raw and not raw.endswith(b"\n"):
                raw = f.readline(1 << 20)
            yield number, None
            continue
        yield number, raw


def _open_bounded(path: Path, what: str) -> Any:
    """``path`` opened for reading: a regular file of at most ``MAX_JOURNAL_BYTES``."""
    return safeload.open_bounded(path, InvalidOutput, what, MAX_JOURNAL_BYTES,
                                 " of --resume; start a new one (another --journal/--report)")


def _check_batch(found: Any, batch: dict[str, Any], where: str, what: str) -> None:
    """Refuse the ``batch`` section of a journal header or a report that is not this run's batch."""
    if not isinstance(found, dict):
        raise InvalidOutput(f"{where}: not an mhr {what} (no batch section)")
    for field, name in (("command", "command"), ("id", "batch id")):
        if found.get(field) != batch.get(field):
            raise InvalidOutput(f"{where}: the {what} of another batch ({name} {short_value(found.get(field), 40)}, "
                                f"this run's is {short_value(batch.get(field), 40)}); --resume needs this batch's "
                                f"{what}: give another --journal/--report or remove it")
    if found.get("output") != batch.get("output"):
        raise InvalidOutput(f"{where}: the {what} of another output folder ({short_value(found.get('output'), 80)}; "
                            f"this run writes {short_value(batch.get('output'), 80)})")


def _check_header(doc: dict[str, Any], batch: dict[str, Any], where: str) -> None:
    if doc.get("journal") != FORMAT:
        raise InvalidOutput(f"{where}: journal format {short_value(doc.get('journal'), 40)}, not {FORMAT}")
    _check_batch(doc.get("batch"), batch, where, "journal")


def read_journal(path: Path, batch: dict[str, Any] | None = None, keys: Collection[str] | None = None
                 ) -> dict[str, bytes]:
    """The last record line of each job key in a journal (only ``keys``, when given), unparsed.

    The first line must be a journal header, and every header (one per run that wrote to it) of
    ``batch`` when given; else ``InvalidOutput`` naming the file and line. Lines that are not
    well-formed records (a torn last line, garbage, a record off the schema) are left out: those
    jobs run again.
    """
    path = Path(path)
    out: dict[str, bytes] = {}
    with _open_bounded(path, "journal") as f:
        for number, raw in _lines(f):
            where = f"{path}: line {number}"
            if raw is None:
                if number == 1:
                    raise InvalidOutput(f"{where}: not an mhr journal (a line over the {MAX_LINE_BYTES >> 20} MiB "
                                        "limit)")
                continue
            try:
                doc = _parse(raw)
            except _Bad as e:
                if number == 1:
                    raise InvalidOutput(f"{where}: not an mhr journal ({e})") from None
                continue   # a torn or damaged line: no record
            if isinstance(doc, dict) and "journal" in doc:
                if batch is not None:
                    _check_header(doc, batch, where)
                elif doc["journal"] != FORMAT:
                    raise InvalidOutput(f"{where}: journal format {short_value(doc['journal'], 40)}, not {FORMAT}")
                continue
            if number == 1:
                raise InvalidOutput(f"{where}: not an mhr journal (no {FORMAT} header line)")
            rec = valid_record(doc)
            if rec is not None and (keys is None or rec["key"] in keys):
                out[rec["key"]] = raw
    return out


def journal_records(path: Path) -> list[dict[str, Any]]:
    """Every well-formed job record of a journal, in file order (none if there is no file yet)."""
    if not Path(path).is_file():
        return []
    with _open_bounded(Path(path), "journal") as f:
        docs = (_parse_line(raw) for _, raw in _lines(f) if raw is not None)
        return [r for r in (valid_record(d) for d in docs if d is not None) if r is not None]


# report entry fields that are not a job kind's own details
ENTRY_FIELDS = {"index", "source", "params", "format", "lods", "output", "options", "status", "outputs",
                "seconds", "warnings", "error", "exit_code", "traceback", "key", "fingerprint", "skipped", "after"}


def report_records(path: Path, batch: dict[str, Any] | None = None, keys: Collection[str] | None = None
                   ) -> dict[str, bytes]:
    """Job records from a previous report (entries that carry their key and fingerprint), as record
    lines; the report must be of ``batch`` (when given), else ``InvalidOutput``."""
    path = Path(path)
    with _open_bounded(path, "report") as f:
        raw = f.read()
    try:
        doc = _parse(raw)
    except _Bad as e:
        raise InvalidOutput(f"{path}: not a readable report for --resume ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("jobs"), list):
        raise InvalidOutput(f"{path}: not an mhr batch report (no jobs list); --resume reads it")
    if batch is not None:
        _check_batch(doc.get("batch"), batch, f"{path}: batch", "report")
    out = {}
    for e in doc["jobs"]:
        if not (isinstance(e, dict) and isinstance(e.get("key"), str) and "fingerprint" in e):
            continue
        result = {k: e.get(k) for k in ("index", "status", "outputs", "seconds", "warnings", "error")}
        result["exit_code"] = e.get("exit_code", 0)
        result["details"] = {k: v for k, v in e.items() if k not in ENTRY_FIELDS}
        record = {"key": e["key"], "fingerprint": e["fingerprint"], "result": result}
        if valid_record(record) is not None and (keys is None or e["key"] in keys):
            out[e["key"]] = json.dumps(record, sort_keys=True).encode("utf-8")
    return out


def read_previous(journal: Path | None, report: Path | None, batch: dict[str, Any] | None = None,
                  keys: Collection[str] | None = None) -> dict[str, bytes]:
    """What ``--resume`` may skip: the records of the previous report (if the file is there), then
    of the journal (later records win). Checked before any work (see :func:`read_journal`)."""
    out: dict[str, bytes] = {}
    if report is not None and Path(report).exists():
        out.update(report_records(Path(report), batch, keys))
    if journal is not None and Path(journal).exists():
        out.update(read_journal(Path(journal), batch, keys))
    return out


# -- the record schema -----------------------------------------------------------------------

def _text(v: Any, limit: int = MAX_PATH_CHARS) -> bool:
    return isinstance(v, str) and 0 < len(v) <= limit and "\x00" not in v


def _int(v: Any, lo: int, hi: int) -> bool:
    return type(v) is int and lo <= v <= hi


def _messages(v: Any) -> bool:
    return isinstance(v, list) and len(v) <= MAX_MESSAGES and all(isinstance(m, str) for m in v)


def _output(o: Any) -> dict[str, Any] | None:
    if not isinstance(o, dict) or not _text(o.get("path")) or not _int(o.get("bytes"), 0, 2 ** 63 - 1):
        return None
    sha = o.get("sha256")
    if not isinstance(sha, str) or not _SHA256.fullmatch(sha):
        return None
    if "intermediate" in o and not isinstance(o["intermediate"], bool):
        return None
    return dict(o)   # with the job kind's own fields (e.g. an export's ``lods``)


def valid_record(doc: Any) -> dict[str, Any] | None:
    """``doc`` as a job record (``key``, ``fingerprint``, ``result`` with :class:`JobResult`'s fields,
    each of its type and within its caps; unknown result fields dropped), or None if it is not one."""
    if not isinstance(doc, dict) or not _text(doc.get("key")):
        return None
    finger, r = doc.get("fingerprint"), doc.get("result")
    if not isinstance(finger, dict) or not isinstance(r, dict):
        return None
    outputs = r.get("outputs", [])
    if not isinstance(outputs, list) or len(outputs) > MAX_OUTPUTS:
        return None
    checked = [_output(o) for o in outputs]
    if any(o is None for o in checked):
        return None
    seconds = r.get("seconds", 0.0)
    fields = {"index": r.get("index", 0), "status": r.get("status"), "outputs": checked,
              "seconds": float(seconds) if type(seconds) in (int, float) else -1.0,
              "warnings": r.get("warnings", []) or [], "error": r.get("error"), "exit_code": r.get("exit_code", 0),
              "traceback": r.get("traceback"), "details": r.get("details", {}) or {},
              "notes": r.get("notes", []) or []}
    ok = (_int(fields["index"], 0, 10 ** 12) and fields["status"] in ("ok", "failed") and fields["seconds"] >= 0
          and _messages(fields["warnings"]) and _messages(fields["notes"])
          and (fields["error"] is None or isinstance(fields["error"], str))
          and (fields["traceback"] is None or isinstance(fields["traceback"], str))
          and _int(fields["exit_code"], 0, 255) and isinstance(fields["details"], dict))
    if not ok:
        return None
    return {"key": doc["key"], "fingerprint": finger, "result": fields}


def _inside(path: Path, folders: Collection[Path]) -> bool:
    """Whether ``path`` (resolved) is strictly inside one of ``folders`` (resolved)."""
    try:
        real = os.path.realpath(path)
        for folder in folders:
            root = os.path.realpath(folder)
            if real != root and os.path.commonpath([real, root]) == root:
                return True
    except (OSError, ValueError):
        return False
    return False


def _present(o: dict[str, Any]) -> bool:
    """Whether the output ``o`` is a regular file with its recorded size and SHA-256."""
    p = Path(o["path"])
    try:
        st = os.lstat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_size != o["bytes"]:
            return False
        return sha256_file(p) == o["sha256"]
    except (OSError, ValueError):
        return False


def finished(record: dict[str, Any] | None, finger: dict[str, Any], folders: Collection[Path] = ()
             ) -> JobResult | None:
    """The recorded result if it lets the job be skipped: it succeeded, with this fingerprint, with
    at least one output, every output inside one of the job's ``folders`` and still there with its
    recorded size and SHA-256; else None."""
    if not record or record.get("fingerprint") != finger:
        return None
    r = record["result"]
    if r.get("status") != "ok" or not r.get("outputs"):
        return None
    for o in r["outputs"]:
        if not _inside(Path(o["path"]), folders) or not _present(o):
            return None
    fields = {k: v for k, v in r.items() if k in JobResult.__dataclass_fields__}
    fields["skipped"] = True
    return JobResult(**fields)
