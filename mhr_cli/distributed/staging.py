"""Outputs written atomically by whichever worker runs a job: a private staging folder beside
the outputs, moved into place with ``os.replace`` only when every file is complete.

A staging folder is named ``.NAME.mhr-HOST-PID-N-RANDOM``: the output's name, the writing
process's host and pid, a counter over its jobs and a random token, so no two jobs, runs or
workers ever share one. A job removes only its own staging folder (by its full prefix). A worker
killed mid-job (SIGKILL, a lost node) cannot clean up; its folder is removed by
:func:`clean_staging` at the start and the end of a later run in the same folder, but only when
its owner is provably gone: a process of this host whose pid no longer runs (or runs a process
started after the folder was last written: the pid was reused), or, for another host's worker,
a folder nothing was written into for :data:`STALE_AFTER_S` (24 hours). A concurrent run in the
same folder, with the same output names, never loses its live staging.

In the local worker processes of ``--jobs N`` and on a Dask cluster the worker does not publish:
inside :func:`deferred` a job's :func:`publish` only records the moves (and the files' records,
hashed in staging), its staging folders stay, and the client (:class:`RunStaging`) makes the
moves with :func:`commit` when the result arrives, unless the run was interrupted (then
:func:`discard` removes them). A deferred staging folder's name holds the run's token
(``.NAME.mhr-HOST-PID-N-TOKEN-RANDOM``), so an interrupted client also finds and removes the
staging of jobs whose results never reached it (:func:`remove_run_staging`). A job that a
cluster's worker still runs when its client gave up is told by ``abandoned`` (see
:func:`deferred_job`) and removes its own staging.
"""
from __future__ import annotations

import contextlib
import contextvars
import itertools
import os
import re
import secrets
import shutil
import socket
import tempfile
import time
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

from mhr_cli.distributed.job import Job, JobResult, call_job
from mhr_cli.errors import InvalidOutput
from mhr_cli.files import sha256_file
from mhr_cli.outputs import remove_prefixed, short_name

_COUNTER = itertools.count()
MARK = ".mhr-"


def _host() -> str:
    return short_name(socket.gethostname().split(".")[0].replace("-", "_") or "host", 32)


def name_prefix(name: str) -> str:
    """The hidden prefix of every staging folder for the output ``name`` (short: the whole
    staging name stays under 255 bytes, whatever the output's length)."""
    return f".{short_name(name)}{MARK}"


def staging_prefix(name: str) -> str:
    """The hidden prefix of a staging folder for the output ``name`` (host and pid make it unique
    across a cluster's workers, and let a later run tell a dead process's folder; the counter
    across a process's jobs)."""
    pending = _PENDING.get()
    token = f"{pending.token}-" if pending is not None else ""
    return f"{name_prefix(name)}{_host()}-{os.getpid()}-{next(_COUNTER)}-{token}"


@dataclass
class Pending:
    """What a deferred job left for the client: the moves (staged file → final path, in order),
    the staging folders to remove after them, and each final path's record."""

    token: str
    moves: list[tuple[str, str]] = field(default_factory=list)
    stagings: list[str] = field(default_factory=list)
    records: dict[str, dict] = field(default_factory=dict)


_PENDING: contextvars.ContextVar[Pending | None] = contextvars.ContextVar("mhr_pending_publish", default=None)


def deferred(token: str, fn: Callable[..., Any], *args: Any) -> tuple[Any, Pending]:
    """Run ``fn(*args)`` with its :func:`publish` calls deferred (see the module); its return value
    and what the client must :func:`commit` (or :func:`discard`)."""
    pending = Pending(token)
    mark = _PENDING.set(pending)
    try:
        return fn(*args), pending
    except BaseException:
        discard(pending)
        raise
    finally:
        _PENDING.reset(mark)


INTERRUPTED = "not published: the run was interrupted"


def deferred_job(token: str, fn: Callable[..., JobResult], payload: Any, abandoned: Callable[[], bool] | None = None
                 ) -> tuple[JobResult, Pending]:
    """A job run on a worker with its publishing deferred: its result and the moves the client makes.

    ``abandoned()`` says whether the client gave the run up (interrupted, or gone): asked before the
    job starts (then it does not run) and once its files are staged (then its staging is removed
    here, as no client will commit or remove it)."""
    if abandoned is not None and abandoned():
        return JobResult(-1, "failed", error=INTERRUPTED, exit_code=1), Pending(token)
    result, pending = deferred(token, call_job, fn, payload)
    if abandoned is not None and abandoned():
        discard(pending)
        return JobResult(-1, "failed", error=INTERRUPTED, exit_code=1), pending
    return result, pending


class RunStaging:
    """The client's side of one run's deferred publishing (the local pool and Dask engines): the
    run's token, what each arrived job left to :func:`commit`, the outputs of every job sent."""

    def __init__(self) -> None:
        self.token = secrets.token_hex(6)          # this run's staging folders carry it
        self.pending: dict[str, Pending] = {}
        self.targets: set[tuple[Path, str]] = set()  # (folder, output name) of every job sent
        self.cancelled = False

    def sent(self, job: Job) -> None:
        self.targets.update((Path(f), n) for f in job.folders for n in job.stage_names)

    def arrived(self, job: Job, pending: Pending) -> None:
        self.pending[job.key] = pending

    def publish(self, job: Job, result: JobResult) -> JobResult:
        """Move the job's files into place (the engine calls this with SIGINT and SIGTERM held);
        after :meth:`cancel`, never: its staging is removed instead."""
        pending = self.pending.pop(job.key, None)
        if pending is None:
            return result
        if self.cancelled:
            discard(pending)
            return job.failed(INTERRUPTED)
        try:
            commit(pending)
        except OSError as e:
            result.status, result.exit_code, result.outputs = "failed", InvalidOutput.exit_code, []
            result.error = f"{e.filename or 'output'}: cannot move into place ({e.strerror or e})"
        return result

    def cancel(self) -> None:
        """Nothing is published from now on."""
        self.cancelled = True

    def remove(self) -> None:
        """After the workers stopped (or were told): remove every staging folder of this run."""
        for pending in self.pending.values():
            discard(pending)
        self.pending.clear()
        remove_run_staging(self.targets, self.token)


def commit(pending: Pending) -> None:
    """Move a deferred job's files into place and remove its staging folders (an ``OSError`` of a
    move propagates after the staging folders are gone)."""
    try:
        for src, dst in pending.moves:
            os.replace(src, dst)
    finally:
        discard(pending)


def discard(pending: Pending) -> None:
    """Remove a deferred job's staging folders and whatever is still in them."""
    for folder in pending.stagings:
        shutil.rmtree(folder, ignore_errors=True)
    pending.moves, pending.stagings = [], []


def remove_run_staging(folders_and_names: Iterable[tuple[Path, str]], token: str) -> int:
    """Remove every staging folder of the run ``token`` for these outputs (an interrupted client:
    the staging of jobs whose results never came back); how many."""
    removed = 0
    for folder, name in set(folders_and_names):
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        prefix = name_prefix(name)
        for entry in names:
            if entry.startswith(prefix) and f"-{token}-" in entry[len(prefix):]:
                p = Path(folder) / entry
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                    removed += 1
    return removed


def output_record(path: Path) -> dict:
    """The record (path, bytes, sha256) of a published output: in a deferred job, of its staged file."""
    pending = _PENDING.get()
    if pending is not None and str(path) in pending.records:
        return dict(pending.records[str(path)])
    return {"path": str(path), "bytes": Path(path).stat().st_size, "sha256": sha256_file(path)}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


STALE_AFTER_S = 24 * 3600   # another host's staging folder untouched this long: its worker is gone
# a staging folder's name: .NAME.mhr-HOST-PID-N-RANDOM (host without '-', see _host)
_STAGING = re.compile(rf"^\..*{re.escape(MARK)}([^-/]+)-(\d+)-\d+-")


def _last_written(path: Path) -> float:
    """The newest modification time of a staging folder and of everything in it."""
    newest = os.lstat(path).st_mtime
    for root, dirs, files in os.walk(path):
        for n in dirs + files:
            with contextlib.suppress(OSError):
                newest = max(newest, os.lstat(os.path.join(root, n)).st_mtime)
    return newest


def _started_after(pid: int, when: float) -> bool:
    """Whether the process ``pid`` provably started after ``when`` (Linux's /proc; False when unknown)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        ticks = int(fields[19])   # field 22, starttime, in clock ticks after boot
        boot = next(int(ln.split()[1]) for ln in Path("/proc/stat").read_text().splitlines()
                    if ln.startswith("btime "))
        return boot + ticks / os.sysconf("SC_CLK_TCK") > when + 2.0   # whole-second boot time: 2 s of slack
    except (OSError, ValueError, IndexError, StopIteration):
        return False


def owner_gone(path: Path) -> bool:
    """Whether the staging folder ``path`` provably belongs to no running job (see the module)."""
    m = _STAGING.match(path.name)
    if m is None:
        return False   # not a staging folder of this tool's making: never touched
    try:
        written = _last_written(path)
    except OSError:
        return False
    host, pid = m.group(1), int(m.group(2))
    if host == _host():
        if pid == os.getpid():
            return False   # this process's: its own job removes it
        return not _alive(pid) or _started_after(pid, written)
    return time.time() - written > STALE_AFTER_S


def clean_stale(folders: Iterable[Path]) -> int:
    """Remove the staging folders in ``folders`` whose owners are provably gone (see
    :func:`owner_gone`; a killed run's leftovers, whatever their output names); how many."""
    removed = 0
    for folder in {Path(f) for f in folders}:
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            p = folder / name
            if name.startswith(".") and MARK in name and p.is_dir() and not p.is_symlink() and owner_gone(p):
                shutil.rmtree(p, ignore_errors=True)
                removed += 1
    return removed


@contextlib.contextmanager
def staged(folder: Path, name: str) -> Iterator[Path]:
    """A fresh staging folder in ``folder`` for the output ``name``; removed when the block ends
    (whatever it did not move into place goes with it)."""
    prefix = staging_prefix(name)
    pending = _PENDING.get()
    keep = False
    try:
        path = Path(tempfile.mkdtemp(prefix=prefix, dir=folder))
        moves = len(pending.moves) if pending is not None else 0
        try:
            yield path
        except BaseException:
            if pending is not None:   # the block failed: none of its files is to be moved
                del pending.moves[moves:]
            raise
        if pending is not None and len(pending.moves) > moves:
            pending.stagings.append(str(path))   # the client moves its files, then removes it
            keep = True
    finally:
        # by prefix, so the clean-up finds the folder even if a signal lands between its creation
        # and the assignment (no globbing: output names may hold [ ] * ?)
        if not keep:
            remove_prefixed(folder, prefix)


def publish(staging: Path, folder: Path, files: Iterable[Path]) -> list[dict]:
    """Move the complete ``files`` (inside ``staging``) into ``folder``; their records. Inside
    :func:`deferred` the moves are only recorded, for the client's :func:`commit`."""
    out = []
    pending = _PENDING.get()
    for f in files:
        final = folder / Path(f).relative_to(staging)
        if pending is not None:   # deferred: the client moves it (see the module)
            rec = {"path": str(final), "bytes": Path(f).stat().st_size, "sha256": sha256_file(f)}
            pending.moves.append((str(f), str(final)))
            pending.records[str(final)] = rec
        else:
            os.replace(f, final)
            rec = {"path": str(final), "bytes": final.stat().st_size, "sha256": sha256_file(final)}
        out.append(rec)
    return out


def publish_record(path: Path) -> dict:
    """The record of an intermediate file written in place (not counted among a report's outputs)."""
    return {"path": str(path), "bytes": path.stat().st_size, "sha256": sha256_file(path), "intermediate": True}


def clean_staging(folders_and_names: Iterable[tuple[Path, str]]) -> int:
    """Remove the dead staging folders (see :func:`owner_gone`) in the folders of these outputs; how
    many were removed. A live one, of a concurrent run with the same output names, stays."""
    return clean_stale(folder for folder, _ in folders_and_names if folder.is_dir())
