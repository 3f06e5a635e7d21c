"""The import cache: converted assets stored by the SHA-256 of their source files.

Importing an FBX or sparsifying a corrective layer takes a while; the result is kept in
``$MHR_CACHE_DIR`` (else ``$XDG_CACHE_HOME/mhr``, else ``~/.cache/mhr``), keyed by content,
written atomically (parallel processes are safe). The cache is an optimisation only: an
unreadable or unwritable cache falls back to building.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path
from typing import Callable

import numpy as np

from mhr_cli import safeload
from mhr_cli.errors import InvalidOutput, MhrError, note_once
from mhr_cli.files import npz_bytes, sha256_file, write_bytes_atomic

# An imported LOD0 with dense correctives is a few GB; sizes are still checked against the bytes present.
CACHE_MAX_BYTES = 8 << 30


def cache_dir() -> Path:
    """The user's cache folder for imported assets (``MHR_CACHE_DIR`` overrides)."""
    env = os.environ.get("MHR_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mhr"


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content, memoised by (path, size, mtime, inode) in the cache folder."""
    p = Path(path).resolve()
    st = p.stat()
    stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
    memo = cache_dir() / "digests" / (hashlib.sha1(str(p).encode()).hexdigest() + ".json")
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError, RecursionError):
        rec = json.loads(safeload.read_text(memo, ValueError, "digest record", 1 << 16))
        if rec["stamp"] == stamp and isinstance(rec["sha256"], str):
            return rec["sha256"]
    digest = sha256_file(p)
    with contextlib.suppress(OSError, InvalidOutput):
        memo.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(memo, json.dumps({"path": str(p), "stamp": stamp, "sha256": digest}).encode())
    return digest


def cached_arrays(key: str, build: Callable[[], dict[str, np.ndarray]],
                  check: Callable[[dict[str, np.ndarray]], str | None] | None = None) -> dict[str, np.ndarray]:
    """Load arrays cached under ``key``, or build, store (atomically) and return them.

    ``check(arrays)`` validates a stored entry (shapes, index ranges, finite values): it returns
    None for a sound entry, else what is wrong with it; a poisoned entry is rebuilt, with a
    warning naming it, and replaced."""
    path = cache_dir() / f"{key}.npz"
    if path.is_file():
        # Any defect of an entry (truncated by a full disk, corrupted) makes it a miss, never an error.
        arrays = None
        with contextlib.suppress(MhrError, OSError):
            arrays = safeload.read_npz_arrays(path, MhrError, None, (), CACHE_MAX_BYTES, CACHE_MAX_BYTES,
                                              stored_only=True)
        if arrays is not None:
            problem = _problem(check, arrays)
            if problem is None:
                return arrays
            note_once(f"{path}: cache entry {problem}; rebuilt from its source")
    arrays = build()
    with contextlib.suppress(OSError, InvalidOutput):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, npz_bytes(arrays))
    return arrays


def _problem(check: Callable[[dict[str, np.ndarray]], str | None] | None, arrays: dict[str, np.ndarray]
             ) -> str | None:
    """What ``check`` finds wrong with a stored entry (a check that trips over the entry counts too)."""
    if check is None:
        return None
    try:
        return check(arrays)
    except (KeyError, IndexError, TypeError, ValueError, OverflowError) as e:
        return f"is malformed ({safeload.clip(e, 80)})"


def source_records(sources: dict[str, str]) -> dict[str, dict[str, str]]:
    """Provenance of input files: ``{key: {"file": name, "sha256": digest}}`` (no digest for folders
    or unreadable files), in key order. Files record names, never absolute paths."""
    out: dict[str, dict[str, str]] = {}
    for key, value in sorted(sources.items()):
        p = Path(value)
        entry = {"file": p.name}
        if p.is_file():
            with contextlib.suppress(OSError):
                entry["sha256"] = file_digest(p)
        out[key] = entry
    return out
