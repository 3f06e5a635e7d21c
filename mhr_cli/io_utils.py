"""Atomic writes, content hashing and the import cache."""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from mhr_cli.errors import InvalidOutput


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it over ``target`` only if the block succeeds.

    An error or interruption inside the block leaves no partial file behind.
    """
    target = Path(target)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidOutput(f"{target}: output folder '{folder}' does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or target.suffix or ".tmp", dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def write_bytes_atomic(target: str | Path, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically."""
    try:
        with atomic_path(target) as tmp:
            tmp.write_bytes(data)
    except PermissionError as e:
        raise InvalidOutput(f"{target}: cannot write ({e.strerror})") from None


def npz_bytes(arrays: dict[str, np.ndarray], compress: bool = False) -> bytes:
    """Deterministic .npz bytes (fixed key order, fixed zip timestamps)."""
    import zipfile

    buf = io.BytesIO()
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=mode) as zf:
        for key in arrays:
            arr = np.asanyarray(arrays[key])
            b = io.BytesIO()
            np.lib.format.write_array(b, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = mode
            info.external_attr = 0o644 << 16
            zf.writestr(info, b.getvalue())
    return buf.getvalue()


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
    with contextlib.suppress(OSError, ValueError, KeyError):
        rec = json.loads(memo.read_text())
        if rec["stamp"] == stamp:
            return rec["sha256"]
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    digest = h.hexdigest()
    with contextlib.suppress(OSError):
        memo.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(memo, json.dumps({"path": str(p), "stamp": stamp, "sha256": digest}).encode())
    return digest


def cached_arrays(key: str, build: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Load arrays cached under ``key``, or build, store (atomically) and return them.

    The cache is an optimisation only: an unreadable or unwritable cache falls back to building.
    """
    path = cache_dir() / f"{key}.npz"
    with contextlib.suppress(OSError, ValueError, EOFError, KeyError):
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    arrays = build()
    with contextlib.suppress(OSError, InvalidOutput):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, npz_bytes(arrays))
    return arrays


def read_npz(path: str | Path, error: type[Exception], keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (``keys`` only, all required; or every non-object array).

    Any unreadable, truncated or corrupted file raises ``error`` naming the file.
    """
    import zipfile

    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            if keys is not None:
                missing = [k for k in keys if k not in z.files]
                if missing:
                    raise error(f"{p}: missing arrays {missing} (has {z.files})")
                return {k: z[k] for k in keys}
            out = {}
            for k in z.files:
                try:
                    out[k] = z[k]
                except ValueError:
                    continue  # object arrays (pickled) are never needed
            return out
    except FileNotFoundError:
        raise error(f"{p}: file not found") from None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise error(f"{p}: not a readable .npz ({e})") from None
