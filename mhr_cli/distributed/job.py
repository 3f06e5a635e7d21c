"""The unit of a batch: a job is inputs, outputs, options and a function run on a worker.

Every batch command (``mhr export``, ``mhr fit``, ``mhr convert``, ``mhr animate``) turns its
work into :class:`Job` objects and hands them to :func:`mhr_cli.distributed.engine.run_jobs`,
which runs them serially, in local worker processes or on a Dask cluster, journals them,
skips finished ones (``--resume``) and keeps a shard of them (``--shard I/N``).

A job's *key* is its identity: the main output's path relative to the batch's output root,
so the same batch planned on two machines (other mount points, other ordering of a folder
listing) gives the same keys, the same shards and the same journal records.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from mhr_cli.cache import file_digest
from mhr_cli.constants import GENERATOR
from mhr_cli.errors import InvalidOutput, MhrError, one_line, short_value, user_facing

Tick = Callable[[int], None]


@dataclass(frozen=True)
class FileGroup:
    """Several files that are one input, e.g. a clip's per-frame files: one SHA-256 over their names and
    SHA-256s in order, so a job's fingerprint stays one line however many frames a clip has."""

    name: str
    files: tuple[Path, ...]


@dataclass
class JobResult:
    """What one job did; ``details`` holds the job kind's own report fields (JSON-able)."""

    index: int
    status: str                       # "ok" | "failed"
    outputs: list[dict[str, Any]] = field(default_factory=list)   # {"path", "bytes", "sha256", …}
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    exit_code: int = 0
    traceback: str | None = None
    details: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)      # what the job measured and reports (e.g. a pruned skin's error)
    skipped: bool = False             # not run: finished by an earlier run (--resume)
    stages: dict[str, float] = field(default_factory=dict)  # seconds per stage, for the one-line summary (no record)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class Job:
    """One task of a batch.

    ``fn(payload, tick)`` runs on the worker and returns a :class:`JobResult` (it must not raise
    for the job's own failure); it must be a module-level function and ``payload`` picklable,
    since both travel to worker processes. ``inputs`` are the files whose SHA-256 identify what
    the job reads and ``options`` (JSON-able) what else changes its bytes: with the tool version
    they decide whether ``--resume`` may skip it. ``after`` lists keys of jobs that must succeed
    first (e.g. a stitch after the chunks of a long fit).
    """

    key: str
    index: int
    label: str
    fn: Callable[[Any, Tick], JobResult]
    payload: Any
    inputs: tuple[Path | FileGroup, ...] = ()
    options: dict[str, Any] = field(default_factory=dict)
    steps: int = 1
    after: tuple[str, ...] = ()
    kind: str = "job"
    folders: tuple[Path, ...] = ()    # where the job writes (its staging folders are cleaned there)
    stage_names: tuple[str, ...] = () # names of its outputs whose staging folders it may leave
    modules: tuple[str, ...] = ()     # modules it imports lazily (a Dask worker imports them first)

    def failed(self, error: str, exit_code: int = 1) -> JobResult:
        """A failed result for this job (e.g. its worker died too often)."""
        return JobResult(self.index, "failed", error=error, exit_code=exit_code)


def job_keys(outputs: Sequence[Path]) -> tuple[Path, list[str]]:
    """The output root (the deepest folder holding every output) and each output's key under it."""
    absolute = [Path(os.path.abspath(p)) for p in outputs]
    if not absolute:
        return Path("."), []
    root = Path(os.path.commonpath([str(p.parent) for p in absolute]))
    return root, [p.relative_to(root).as_posix() for p in absolute]


def input_digests(paths: Sequence[Path | FileGroup]) -> dict[str, str]:
    """SHA-256 of each input file by its name relative to nothing (the file's name; duplicates get
    their parent folder's name too), so records compare across machines; a :class:`FileGroup` by its
    name, the SHA-256 of its files' names and SHA-256s."""
    out: dict[str, str] = {}
    for p in paths:
        if isinstance(p, FileGroup):
            out[p.name if p.name not in out else f"{p.name}#{len(out)}"] = group_digest(p)
            continue
        name = p.name if p.name not in out else f"{p.parent.name}/{p.name}"
        try:
            out[name] = file_digest(p)
        except OSError:
            out[name] = "missing"
    return out


def group_digest(group: FileGroup) -> str:
    """SHA-256 of ``name<TAB>sha256<LF>`` for each file of the group, in order ("missing" if one is)."""
    h = hashlib.sha256()
    for f in group.files:
        try:
            d = file_digest(f)
        except OSError:
            return "missing"
        h.update(f"{Path(f).name}\t{d}\n".encode("utf-8"))
    return h.hexdigest()


def fingerprint(job: Job) -> dict[str, Any]:
    """What a finished job's record must match for ``--resume`` to skip it."""
    return {"kind": job.kind, "inputs": input_digests(job.inputs),
            "options": json.loads(json.dumps(job.options, sort_keys=True, default=str)),
            "generator": GENERATOR}


def guarded(index: int, body: Callable[[], tuple[list[dict], dict]], output: Path | None = None,
            notes: list[str] | None = None) -> JobResult:
    """Run ``body`` (→ outputs, details) as job ``index``: errors and warnings go into the result.

    The one job guard of every job kind: an ``MhrError`` is the job's failure with its exit code,
    an ``OSError`` a write failure (exit code 5, naming ``output`` or the file), anything else an
    internal error with its traceback. ``notes`` (filled by ``body``) become the result's notes.
    """
    t0 = time.perf_counter()
    result = JobResult(index, "ok")
    if notes is not None:
        result.notes = notes
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result.outputs, result.details = body()
        except MhrError as e:
            result.status, result.error, result.exit_code = "failed", str(e), e.exit_code
        except OSError as e:
            result.status, result.exit_code = "failed", InvalidOutput.exit_code
            result.error = f"{output or e.filename or 'output'}: cannot write ({e.strerror or e})"
        except Exception as e:  # a bug in one job must not stop the batch; keep its traceback
            result.status, result.exit_code = "failed", 1
            result.error = f"internal error: {type(e).__name__}: {e}"
            result.traceback = traceback.format_exc()
    result.warnings = list(dict.fromkeys(one_line(str(w.message)) for w in caught
                                         if user_facing(w.category, w.filename)))
    result.seconds = time.perf_counter() - t0
    return result


# -- shards ---------------------------------------------------------------------------------

MAX_SHARDS = 100_000   # N of --shard I/N (and of the reports mhr report merge joins)


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"I/N"`` (1 ≤ I ≤ N ≤ ``MAX_SHARDS``) → (I, N); None stays None."""
    if text is None:
        return None
    i, sep, n = str(text).partition("/")
    try:
        a, b = (int(i), int(n)) if len(i) <= 12 and len(n) <= 12 else (0, 0)
    except ValueError:
        a = b = 0
    if not sep or b < 1 or not 1 <= a <= b:
        raise InvalidOutput(f"--shard must be I/N with 1 <= I <= N (e.g. 2/8), got {short_value(text)}")
    if b > MAX_SHARDS:
        raise InvalidOutput(f"--shard {a}/{b}: at most {MAX_SHARDS:,} shards")
    return a, b


def shard_of(key: str, count: int) -> int:
    """The shard (1..count) a job key belongs to: a stable hash of the key, independent of the
    batch's ordering and of the machine."""
    h = int.from_bytes(hashlib.sha256(key.encode("utf-8", "surrogatepass")).digest()[:8], "big")
    return h % count + 1


def shard_groups(jobs: Sequence[tuple[str, Sequence[str]]]) -> dict[str, str]:
    """For each job (key, keys it runs after), in batch order: the key whose shard it goes to. A job's
    dependencies land in its shard (by the key of the job at the end of its chain, so a long fit's
    chunks and stitch stay together)."""
    keys = {k for k, _ in jobs}
    group: dict[str, str] = {}
    for key, after in reversed(list(jobs)):   # a job takes the group of the job that waits for it
        g = group.setdefault(key, key)
        for k in after:
            if k in keys:
                group.setdefault(k, g)
    return group


def select_shard(jobs: Sequence[Job], shard: tuple[int, int] | None) -> list[Job]:
    """The jobs of shard ``(I, N)`` (see :func:`shard_groups`)."""
    if shard is None:
        return list(jobs)
    i, n = shard
    group = shard_groups([(j.key, j.after) for j in jobs])
    return [j for j in jobs if shard_of(group[j.key], n) == i]


def batch_id(command: str, jobs: Sequence[Job]) -> str:
    """Identity of a whole (unsharded) batch: its command and job keys."""
    h = hashlib.sha256(command.encode())
    for k in sorted(j.key for j in jobs):
        h.update(b"\0" + k.encode("utf-8"))
    return h.hexdigest()[:32]


def call_job(fn: Callable[[Any, Tick], JobResult], payload: Any, tick: Tick | None = None) -> JobResult:
    """Run a job function on a worker (top level, so it pickles by reference)."""
    return fn(payload, tick or (lambda n: None))
