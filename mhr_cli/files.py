"""Files in and out: atomic writes, content digests, deterministic ``.npz``, guarded ``.npz`` reads.

Every file the project writes goes through :func:`atomic_path` (a temporary file beside the
target, renamed over it only when complete), so an error or an interruption never leaves a
partial file; and every container is written with fixed ordering and timestamps, so the same
input always gives the same bytes.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mhr_cli import safeload
from mhr_cli.errors import InvalidOutput
from mhr_cli.outputs import check_regular_target, short_name, shown_path


# errors that mean "this output cannot be written here", whatever the writer: a full disk or quota,
# a read-only or permission-denied folder, a file-size limit (RLIMIT_FSIZE), a failing device
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG,
                          errno.EIO, errno.ENXIO, errno.ENODEV, errno.ENOENT, errno.ENOTDIR})


def is_write_error(e: BaseException) -> bool:
    """Whether ``e`` is an operating-system failure to write (see :data:`WRITE_ERRNOS`)."""
    return isinstance(e, OSError) and e.errno in WRITE_ERRNOS


def write_error(target: str | Path, e: OSError) -> InvalidOutput:
    """The one-line error for a failed write of ``target``: its path and the system's reason."""
    reason = e.strerror or (os.strerror(e.errno) if e.errno else str(e)) or type(e).__name__
    return InvalidOutput(f"{shown_path(Path(target))}: cannot write ({reason[:1].lower() + reason[1:]})")


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it over ``target`` only if the block succeeds.

    An error or interruption inside the block leaves no partial file behind; a temporary file that
    cannot be made, a full disk or quota, a read-only folder or a file-size limit while the block
    writes raise :class:`InvalidOutput` naming ``target`` (exit code 5).
    """
    target = Path(target)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidOutput(f"{target}: output folder '{folder}' does not exist")
    check_regular_target(target)   # never replace a device node, FIFO, socket or symlink
    # the temporary name stays well under 255 bytes whatever the target's length
    ext = suffix or target.suffix
    ext = ext if ext and len(ext.encode("utf-8", "surrogateescape")) <= 16 else ".tmp"
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{short_name(target.name)}.", suffix=ext, dir=folder)
        os.close(fd)
    except OSError as e:
        raise write_error(target, e) from None
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, target)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        if is_write_error(e):
            raise write_error(target, e) from None  # type: ignore[arg-type]
        raise


def write_bytes_atomic(target: str | Path, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically (write failures: :class:`InvalidOutput`, see
    :func:`atomic_path`)."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def sha256_file(path: str | Path) -> str:
    """SHA-256 of a file's content (hex), read in blocks."""
    h = hashlib.sha256()
    with safeload.open_regular(path, OSError) as f:   # a FIFO or device raises OSError, never blocks
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def npz_bytes(arrays: dict[str, np.ndarray], compress: bool = False) -> bytes:
    """Deterministic .npz bytes (fixed key order, fixed zip timestamps)."""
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


def json_bytes(document: Any) -> bytes:
    """Compact, key-sorted JSON (the project's result files)."""
    return json.dumps(document, sort_keys=True, separators=(",", ":")).encode()


def write_result(path: str | Path, arrays: dict[str, np.ndarray], document: dict[str, Any] | None = None) -> None:
    """A result file by its suffix: ``.npz`` holds ``arrays``; ``.json`` holds ``document``
    (by default the arrays as nested lists). Written atomically and deterministically."""
    if Path(path).suffix.lower() == ".json":
        if document is None:
            document = {k: (v.item() if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in arrays.items()}
        data = json_bytes(document)
    else:
        data = npz_bytes(arrays)
    write_bytes_atomic(path, data)


def read_npz(path: str | Path, error: type[Exception], keys: tuple[str, ...] | None = None,
             optional: tuple[str, ...] | None = None, max_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz``: ``keys`` (all required) plus those of ``optional`` it has; with
    neither, every array of a supported type (object arrays are skipped).

    Only the named members are ever inflated, each checked against its declared size and the
    caps of :mod:`mhr_cli.safeload`; any unreadable, truncated or corrupted file raises ``error``
    naming the file and the array.
    """
    cap = max_bytes or safeload.MAX_ARRAY_BYTES
    total = max(cap, safeload.MAX_NPZ_BYTES)
    if keys is None and optional is None:
        return safeload.read_npz_arrays(path, error, None, (), cap, total, skip_unreadable=True)
    wanted = tuple(keys or ()) + tuple(optional or ())
    return safeload.read_npz_arrays(path, error, wanted, tuple(keys or ()), cap, total)


