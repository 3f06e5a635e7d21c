"""Bounded readers for untrusted files: ``.npz``/``.npy`` arrays, JSON, YAML and text.

Every reader here checks each declared size against the bytes present and a documented cap
*before* allocating, parses with bounded depth, and turns every low-level failure into the
caller's :class:`~mhr_cli.errors.MhrError` subclass with the file (and member or field) named,
in one line. Caps (all per file):

* arrays: ``MAX_ARRAY_BYTES`` (256 MiB) per array and ``MAX_NPZ_BYTES`` (1 GiB) per ``.npz``,
  unless the caller passes a larger documented cap (MHR's dense corrective layers);
* an ``.npz`` member is read only when the caller uses it, and only if its ``.npy`` header
  declares exactly the bytes the member holds, so a zip bomb in another member is never
  inflated; dtypes are plain numbers, booleans and strings (no objects, records, complex);
* JSON/YAML text: ``MAX_TEXT_BYTES`` (32 MiB), nesting depth ``MAX_DEPTH`` (64), integers of at
  most ``MAX_INT_DIGITS`` (20) digits, finite floats only, UTF-8; YAML aliases may expand to at
  most ``MAX_YAML_NODES`` (100,000) nodes and may not refer to themselves;
* only regular files are read: a FIFO, device node or socket given as an input is refused at
  once (:func:`open_regular` opens without blocking and checks what it opened).
"""
from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import re
import stat
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

MAX_ARRAY_BYTES = 256 << 20
MAX_NPZ_BYTES = 1 << 30
MAX_TEXT_BYTES = 32 << 20
MAX_DEPTH = 64
MAX_INT_DIGITS = 20
MAX_YAML_NODES = 100_000
MAX_VALUES = 10_000_000  # scalars in one JSON/YAML document
MAX_MESSAGE = 200  # characters of a value echoed in a message

# dtype kinds a project file may hold: bool, signed/unsigned ints, floats, bytes and unicode strings
_KINDS = "biufSU"


def open_regular(path: str | Path, error: type[Exception], what: str = "file") -> io.BufferedReader:
    """``open(path, "rb")`` for a regular file only: a FIFO (which would block until a writer comes),
    a device node or a socket raises ``error``; a folder raises ``IsADirectoryError`` and a missing
    file ``FileNotFoundError``, as ``open`` does, for the caller's own message."""
    p = Path(path)
    fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError(errno.EISDIR, "Is a directory", str(p))
        if not stat.S_ISREG(mode):
            kind = ("FIFO" if stat.S_ISFIFO(mode) else "socket" if stat.S_ISSOCK(mode) else "device node")
            if issubclass(error, OSError):
                raise error(errno.EINVAL, f"is a {kind}, not a regular file", str(p))
            raise error(f"{p}: is a {kind}, not a regular file ({what})")
    except BaseException:
        os.close(fd)
        raise
    return os.fdopen(fd, "rb")


def open_bounded(path: str | Path, error: type[Exception], what: str, max_bytes: int | None = None,
                 limit: str = "") -> io.BufferedReader:
    """:func:`open_regular` of a file of at most ``max_bytes`` (None: any size), every failure one
    ``error`` naming the file: missing, a folder, unreadable, or over the limit (``limit``: what the
    limit is for)."""
    p = Path(path)
    try:
        f = open_regular(p, error, what)
    except FileNotFoundError:
        raise error(f"{p}: cannot read the {what} (file not found)") from None
    except IsADirectoryError:
        raise error(f"{p}: the {what} is a folder, not a file") from None
    except OSError as e:
        raise error(f"{p}: cannot read the {what} ({e.strerror or e})") from None
    size = os.fstat(f.fileno()).st_size
    if max_bytes is not None and size > max_bytes:
        f.close()
        cap = f"{max_bytes >> 20} MiB" if max_bytes and not max_bytes % (1 << 20) else f"{max_bytes:,}-byte"
        raise error(f"{p}: the {what} is {size:,} bytes, over the {cap} limit{limit}")
    return f


def not_a_file(path: str | Path) -> str:
    """Why ``path`` is not a readable regular file, for a message: 'not found', 'is a folder', 'is a
    FIFO, not a regular file' …"""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return "not found"
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if stat.S_ISREG(mode):
        return "is a file"
    kind = "FIFO" if stat.S_ISFIFO(mode) else "socket" if stat.S_ISSOCK(mode) else "device node"
    return f"is a {kind}, not a regular file"


def regular_file_size(path: str | Path, error: type[Exception], what: str = "file") -> int:
    """The size of a regular file (see :func:`open_regular`), without reading it."""
    with open_regular(path, error, what) as f:
        return os.fstat(f.fileno()).st_size


class _UnsupportedType(Exception):
    """A member whose dtype the project never reads (object arrays of SMPL-X files): skippable."""


def clip(value: Any, limit: int = MAX_MESSAGE) -> str:
    """``repr``-free short printable text of a value for a one-line message."""
    s = str(value)
    s = "".join(c if c.isprintable() else "?" for c in s)
    return s if len(s) <= limit else s[:limit] + "…"


# -- arrays ------------------------------------------------------------------------------------

def existing_file(path: str | Path, error: type[Exception], what: str) -> tuple[Path, str]:
    """``path`` checked to be a regular file (else ``error``: "PATH: WHAT not found", "… is a FIFO,
    not a regular file" …) and its lower-case suffix."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: {what} {not_a_file(p)}")
    return p, p.suffix.lower()


def _npy_header(stream: Any, size: int, where: str, error: type[Exception]) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """(shape, fortran order, dtype, header length) of a ``.npy`` stream, validated."""
    head = stream.read(10)
    if len(head) < 10 or head[:6] != b"\x93NUMPY":
        raise error(f"{where}: not a .npy array (bad magic)")
    major = head[6]
    if major == 1:
        hlen = struct.unpack("<H", head[8:10])[0]
        start = 10
    elif major in (2, 3):
        head += stream.read(2)
        if len(head) < 12:
            raise error(f"{where}: truncated .npy header")
        hlen = struct.unpack("<I", head[8:12])[0]
        start = 12
    else:
        raise error(f"{where}: unsupported .npy version {major}")
    if hlen > 65535 or start + hlen > size:
        raise error(f"{where}: .npy header of {hlen} bytes does not fit the {size}-byte array")
    raw = stream.read(hlen)
    if len(raw) != hlen:
        raise error(f"{where}: truncated .npy header")
    try:
        text = raw.decode("latin1" if major < 3 else "utf-8")
        import ast

        d = ast.literal_eval(text.strip()) if len(text) < 65536 else None
    except (ValueError, SyntaxError, UnicodeDecodeError, MemoryError, RecursionError, TypeError):
        raise error(f"{where}: corrupt .npy header") from None
    if not isinstance(d, dict) or set(d) != {"descr", "fortran_order", "shape"}:
        raise error(f"{where}: corrupt .npy header (needs descr, fortran_order, shape)")
    shape, fortran, descr = d["shape"], d["fortran_order"], d["descr"]
    if not isinstance(shape, tuple) or len(shape) > 32 or not all(type(s) is int and s >= 0 for s in shape):
        raise error(f"{where}: corrupt .npy header (shape {clip(shape)})")
    if not isinstance(fortran, bool) or not isinstance(descr, str):
        raise error(f"{where}: corrupt .npy header")
    try:
        dtype = np.dtype(descr)
    except (TypeError, ValueError, SyntaxError, RecursionError, MemoryError):
        raise error(f"{where}: unsupported array type '{clip(descr, 40)}'") from None
    if dtype.kind not in _KINDS or dtype.fields is not None or dtype.subdtype is not None or dtype.itemsize == 0:
        raise _UnsupportedType(f"{where}: unsupported array type '{clip(descr, 40)}' (numbers, booleans or strings only)")
    return tuple(shape), fortran, dtype, start + hlen


def _read_array(stream: Any, size: int, where: str, error: type[Exception], max_bytes: int,
                skip_types: bool = False) -> np.ndarray:
    try:
        shape, fortran, dtype, hdr = _npy_header(stream, size, where, error)
    except _UnsupportedType as e:
        if skip_types:
            raise
        raise error(str(e)) from None
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    if nbytes > max_bytes:
        raise error(f"{where}: array of shape {shape} ({nbytes} bytes) is over the {max_bytes >> 20} MiB limit")
    if hdr + nbytes != size:
        raise error(f"{where}: array of shape {shape} {dtype} needs {nbytes} bytes, the file holds {size - hdr}")
    out = np.empty(count, dtype)
    view = out.view(np.uint8)
    got = 0
    while got < nbytes:
        n = stream.readinto(memoryview(view[got:]))
        if not n:
            raise error(f"{where}: truncated array ({got} of {nbytes} bytes)")
        got += n
    if fortran:
        return out.reshape(shape[::-1]).T
    return out.reshape(shape)


def read_npy(path: str | Path, error: type[Exception], max_bytes: int = MAX_ARRAY_BYTES) -> np.ndarray:
    """One ``.npy`` array, bounded (see module doc)."""
    p = Path(path)
    try:
        with open_regular(p, error, ".npy array") as f:
            size = f.seek(0, io.SEEK_END)
            f.seek(0)
            return _read_array(f, size, str(p), error, max_bytes)
    except FileNotFoundError:
        raise error(f"{p}: file not found") from None
    except OSError as e:
        raise error(f"{p}: cannot read ({e.strerror or e})") from None


def npz_members(path: str | Path, error: type[Exception]) -> list[str]:
    """Array names in an ``.npz`` (without ``.npy``), from its central directory only."""
    with _open_zip(Path(path), error) as z:
        return [_key(i.filename) for i in z.infolist()]


def _key(name: str) -> str:
    return name[:-4] if name.endswith(".npy") else name


@contextlib.contextmanager
def _open_zip(p: Path, error: type[Exception]) -> Iterator[zipfile.ZipFile]:
    """The archive, read through the one regular file checked (never reopened by name, so a FIFO
    swapped in after the check cannot block the read)."""
    with open_bounded(p, error, ".npz archive") as f:
        try:
            if not zipfile.is_zipfile(f):
                f.seek(0)
                magic = f.read(6)
                what = "a single .npy array, not an .npz archive" if magic == b"\x93NUMPY" else "not a zip archive"
                raise error(f"{p}: not a readable .npz ({what})")
            f.seek(0)
            z = zipfile.ZipFile(f)
        except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, struct.error,
                NotImplementedError, UnicodeDecodeError, OverflowError) as e:
            raise error(f"{p}: not a readable .npz ({clip(e)})") from None
        with z:
            yield z


def read_npz_arrays(path: str | Path, error: type[Exception], keys: Iterable[str] | None = None,
                    required: Iterable[str] = (), max_bytes: int = MAX_ARRAY_BYTES,
                    max_total: int = MAX_NPZ_BYTES, skip_unreadable: bool = False,
                    stored_only: bool = False) -> dict[str, np.ndarray]:
    """Arrays of an ``.npz``: the members in ``keys`` that exist (every member when ``None``).

    ``required`` names members that must exist. With ``skip_unreadable``, a member of an
    unsupported type (object arrays in SMPL-X files) is left out instead of refused. With
    ``stored_only`` (files the project writes itself uncompressed: cache entries), a compressed
    member is an error, so nothing is ever inflated.
    """
    p = Path(path)
    required = list(required)
    with _open_zip(p, error) as z:
        try:
            infos = {}
            for info in z.infolist():
                infos.setdefault(_key(info.filename), info)
        except (ValueError, UnicodeDecodeError) as e:
            raise error(f"{p}: not a readable .npz ({clip(e)})") from None
        missing = [k for k in required if k not in infos]
        if missing:
            raise error(f"{p}: missing arrays {missing} (has {clip(sorted(infos))})")
        wanted = list(infos) if keys is None else [k for k in dict.fromkeys(keys) if k in infos]
        out: dict[str, np.ndarray] = {}
        total = 0
        for k in wanted:
            info = infos[k]
            where = f"{p}: array '{clip(k, 60)}'"
            if stored_only and info.compress_type != zipfile.ZIP_STORED:
                raise error(f"{where}: compressed, but this file is always written uncompressed")
            try:
                a = _read_member(z, info, where, error, min(max_bytes, max_total - total),
                                 skip_unreadable and k not in required)
            except _UnsupportedType:
                continue
            total += a.nbytes
            out[k] = a
        return out


def _read_member(z: zipfile.ZipFile, info: zipfile.ZipInfo, where: str, error: type[Exception],
                 max_bytes: int, skip_types: bool = False) -> np.ndarray:
    if info.flag_bits & 0x1:
        raise error(f"{where}: encrypted zip members are not supported")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise error(f"{where}: unsupported zip compression (method {info.compress_type}; use stored or deflated)")
    if info.file_size > max_bytes + 65536 + 12:
        raise error(f"{where}: {info.file_size} bytes is over the {max_bytes >> 20} MiB limit")
    try:
        with z.open(info) as stream:
            a = _read_array(stream, info.file_size, where, error, max_bytes, skip_types)
            if stream.read(1):
                raise error(f"{where}: member holds more bytes than it declares")
            return a
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, struct.error, NotImplementedError,
            RuntimeError, OverflowError) as e:
        raise error(f"{where}: corrupt zip member ({clip(e)})") from None


# -- text, JSON, YAML ------------------------------------------------------------------------------

def read_text(path: str | Path, error: type[Exception], what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """A UTF-8 text file of at most ``max_bytes``; errors name the byte of bad UTF-8."""
    p = Path(path)
    with open_bounded(p, error, what, max_bytes) as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:   # grew since it was opened
        raise error(f"{p}: the {what} is over the {max_bytes >> 20} MiB limit")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{p}: not a text {what} (not UTF-8 at byte {e.start})") from None
    return text.removeprefix("\ufeff")


class _Reject(ValueError):
    pass


def _int(s: str) -> int:
    if len(s.lstrip("-")) > MAX_INT_DIGITS:
        raise _Reject(f"an integer of {len(s)} digits (at most {MAX_INT_DIGITS})")
    return int(s)


def _float(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise _Reject(f"the number {clip(s, 40)} is not finite")
    return v


def _constant(s: str) -> float:
    raise _Reject(f"{s} is not a number JSON allows")


def check_tree(data: Any, where: str, error: type[Exception]) -> Any:
    """Refuse nesting deeper than ``MAX_DEPTH``, over-long integers, non-finite floats and lone surrogates."""
    stack = [(data, 1)]
    seen = 0
    while stack:
        node, depth = stack.pop()
        seen += 1
        if seen > MAX_VALUES:
            raise error(f"{where}: document has too many values")
        if depth > MAX_DEPTH:
            raise error(f"{where}: nested more than {MAX_DEPTH} levels deep")
        if isinstance(node, dict):
            for k, v in node.items():
                stack.append((k, depth + 1))
                stack.append((v, depth + 1))
        elif isinstance(node, (list, tuple)):
            stack.extend((v, depth + 1) for v in node)
        elif isinstance(node, bool) or node is None:
            continue
        elif isinstance(node, int):
            if abs(node) >= 10 ** MAX_INT_DIGITS:
                raise error(f"{where}: an integer of more than {MAX_INT_DIGITS} digits")
        elif isinstance(node, float):
            if not math.isfinite(node):
                raise error(f"{where}: a number is not finite ({node})")
        elif isinstance(node, str):
            try:
                node.encode("utf-8")
            except UnicodeEncodeError:
                raise error(f"{where}: text holds an invalid character (a lone surrogate)") from None
    return data


def _json_depth_ok(text: str) -> bool:
    """Cheap pre-check that brackets never nest deeper than ``MAX_DEPTH`` (strings skipped), in C
    speed: escapes removed, text between quotes dropped, then a running sum over the brackets."""
    if text.count("[") + text.count("{") <= MAX_DEPTH:
        return True
    outside = "".join(text.replace("\\\\", "").replace('\\"', "").split('"')[::2])
    brackets = outside.encode("utf-8", "surrogatepass").translate(None, _NOT_BRACKET)
    # '[' = 0x5B and ']' = 0x5D, '{' = 0x7B and '}' = 0x7D: the opening ones have bit 1 set
    steps = np.where((np.frombuffer(brackets, np.uint8) & 0x02) != 0, 1, -1)
    return not steps.size or int(np.cumsum(steps).max()) <= MAX_DEPTH


_NOT_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")  # bytes.translate deletes these
_SURROGATE = re.compile(r"\\u[dD][89a-fA-F]")


def parse_json(text: str, where: str, error: type[Exception]) -> Any:
    """JSON text → data, bounded (see module doc); errors name line and column."""
    if not _json_depth_ok(text):
        raise error(f"{where}: nested more than {MAX_DEPTH} levels deep")
    try:
        data = json.loads(text, parse_int=_int, parse_float=_float, parse_constant=_constant)
    except json.JSONDecodeError as e:
        raise error(f"{where}: invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except _Reject as e:
        raise error(f"{where}: invalid JSON: {e}") from None
    except (RecursionError, MemoryError, ValueError) as e:
        raise error(f"{where}: invalid JSON ({clip(e)})") from None
    # the parse hooks and the depth pre-check did the rest; only an escaped lone surrogate is left
    if _SURROGATE.search(text):
        check_tree(data, where, error)
    return data


def load_json(path: str | Path, error: type[Exception], what: str = "JSON file") -> Any:
    """A JSON file, bounded (see module doc)."""
    return parse_json(read_text(path, error, what), str(path), error)


def _yaml_size(root: Any, where: str, error: type[Exception]) -> None:
    """Refuse YAML whose aliases expand past ``MAX_YAML_NODES`` nodes or refer to themselves."""
    import yaml

    sizes: dict[int, int] = {}
    on_path: set[int] = set()
    # iterative post-order walk over the node graph, memoised by node identity (aliases share nodes)
    stack: list[tuple[Any, bool, int]] = [(root, False, 1)]
    while stack:
        node, done, depth = stack.pop()
        nid = id(node)
        if done:
            on_path.discard(nid)
            kids = _yaml_children(node, yaml)
            sizes[nid] = min(1 + sum(sizes[id(k)] for k in kids), MAX_YAML_NODES + 1)
            continue
        if nid in sizes:
            continue
        if nid in on_path:
            raise error(f"{where}: a YAML alias refers to itself")
        if depth > MAX_DEPTH:
            raise error(f"{where}: nested more than {MAX_DEPTH} levels deep")
        on_path.add(nid)
        stack.append((node, True, depth))
        stack.extend((k, False, depth + 1) for k in _yaml_children(node, yaml))
    if sizes[id(root)] > MAX_YAML_NODES:
        raise error(f"{where}: YAML aliases expand to more than {MAX_YAML_NODES} values")


def _yaml_children(node: Any, yaml: Any) -> list[Any]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [x for pair in node.value for x in pair]
    return []


def _yaml_events_ok(text: str, where: str, error: type[Exception], yaml: Any) -> None:
    """Stream the parser's events (lazily scanned) and stop at the first nesting past ``MAX_DEPTH``,
    before the (recursive) composer sees a deep document."""
    # PyYAML's scanner is quadratic in the nesting of flow collections ([[[[…): count brackets first
    # (quotes ignored: this can only over-count, and 64 levels are far beyond any manifest)
    brackets = text.encode("utf-8", "surrogatepass").translate(None, _NOT_BRACKET)
    steps = np.where((np.frombuffer(brackets, np.uint8) & 0x02) != 0, 1, -1)
    if steps.size and int(np.cumsum(steps).max()) > MAX_DEPTH:
        raise error(f"{where}: nested more than {MAX_DEPTH} levels deep")
    depth = events = 0
    for ev in yaml.parse(text, Loader=yaml.SafeLoader):
        events += 1
        if isinstance(ev, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise error(f"{where}: nested more than {MAX_DEPTH} levels deep")
        elif isinstance(ev, yaml.CollectionEndEvent):
            depth -= 1
        if events > MAX_VALUES:
            raise error(f"{where}: document has too many values")


def parse_yaml(text: str, where: str, error: type[Exception]) -> Any:
    """YAML text → data with PyYAML's safe loader, bounded (see module doc)."""
    import yaml

    try:
        _yaml_events_ok(text, where, error, yaml)
        loader = yaml.SafeLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            _yaml_size(node, where, error)
            data = loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise error(f"{where}: invalid YAML{at}: {clip(getattr(e, 'problem', None) or e)}") from None
    except (RecursionError, MemoryError, ValueError, TypeError, OverflowError) as e:
        raise error(f"{where}: invalid YAML ({clip(e)})") from None
    return check_tree(data, where, error)
