"""Outputs written atomically by whichever worker runs a job: a private staging folder beside
the outputs, moved into place with ``os.replace`` only when every file is complete.

A worker killed mid-job (SIGKILL, a lost node) cannot clean up; its staging folder is hidden
(``.NAME.mhr-…``) and removed by :func:`clean_staging` at the start and the end of the next
run that owns NAME (the batch's client knows every job's output names, and no job of its
batch is running at those moments).
"""
from __future__ import annotations

import contextlib
import itertools
import os
import re
import shutil
import socket
import tempfile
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


def clean_stale(folders: Iterable[Path]) -> int:
    """Remove staging folders (``.….mhr-HOST-PID-…``) of processes of this host that no longer run
    (a killed run's leftovers, whatever their output names); how many were removed."""
    removed = 0
    host = _host()
    pattern = re.compile(rf"^\..*{re.escape(MARK)}{re.escape(host)}-(\d+)-\d+-")
    for folder in {Path(f) for f in folders}:
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            m = pattern.match(name)
            if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
                p = folder / name
                if p.is_dir() and not p.is_symlink():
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
    """Remove the staging folders (``.NAME.mhr-*``) of these outputs; how many were removed."""
    removed = 0
    seen: set[tuple[Path, str]] = set()
    for folder, name in folders_and_names:
        if (folder, name) in seen or not folder.is_dir():
            continue
        seen.add((folder, name))
        removed += remove_prefixed(folder, name_prefix(name))
    return removed + clean_stale(f for f, _ in seen)

