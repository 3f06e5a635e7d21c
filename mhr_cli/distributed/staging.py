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
"""
from __future__ import annotations

import contextlib
import itertools
import os
import re
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Iterable, Iterator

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
    return f"{name_prefix(name)}{_host()}-{os.getpid()}-{next(_COUNTER)}-"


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
    try:
        yield Path(tempfile.mkdtemp(prefix=prefix, dir=folder))
    finally:
        # by prefix, so the clean-up finds the folder even if a signal lands between its creation
        # and the assignment (no globbing: output names may hold [ ] * ?)
        remove_prefixed(folder, prefix)


def publish(staging: Path, folder: Path, files: Iterable[Path]) -> list[dict]:
    """Move the complete ``files`` (inside ``staging``) into ``folder``; their records."""
    out = []
    for f in files:
        final = folder / Path(f).relative_to(staging)
        os.replace(f, final)
        out.append({"path": str(final), "bytes": final.stat().st_size, "sha256": sha256_file(final)})
    return out


def publish_record(path: Path) -> dict:
    """The record of an intermediate file written in place (not counted among a report's outputs)."""
    return {"path": str(path), "bytes": path.stat().st_size, "sha256": sha256_file(path), "intermediate": True}


def clean_staging(folders_and_names: Iterable[tuple[Path, str]]) -> int:
    """Remove the dead staging folders (see :func:`owner_gone`) in the folders of these outputs; how
    many were removed. A live one, of a concurrent run with the same output names, stays."""
    return clean_stale(folder for folder, _ in folders_and_names if folder.is_dir())
