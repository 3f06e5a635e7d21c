"""Binary FBX 7.x node-tree parser (no scene semantics: see ``formats.fbx``).

Layout (Autodesk's binary FBX, as documented by Blender's importer and the
open FBX SDK notes): a 27-byte header ``Kaydara FBX Binary  \\0\\x1a\\0`` +
uint32 version, then node records. A record is ``end_offset, n_props,
props_len`` (uint32 before 7.5, uint64 from 7.5 on), a uint8 name length, the
name, the properties, nested records and, when nested records exist, a null
record. Array properties may be zlib-compressed.

Every read is bounds-checked so a truncated or corrupted file raises
``InvalidAsset`` naming the byte offset instead of a traceback or a hang.
"""
from __future__ import annotations

import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mhr_cli.errors import InvalidAsset
from mhr_cli.safeload import open_regular

MAGIC = b"Kaydara FBX Binary  \x00"
_ARRAY_DTYPES = {"f": "<f4", "d": "<f8", "l": "<i8", "i": "<i4", "b": "?"}
_SCALAR = {"Y": ("<h", 2), "C": ("?", 1), "I": ("<i", 4), "F": ("<f", 4), "D": ("<d", 8), "L": ("<q", 8)}
_MAX_DEPTH = 64
# Caps (MHR's lod0.fbx, 10 MB, has 4,940 nodes and arrays of at most 3 MB): one array inflates to at
# most 256 MiB, all arrays of a file to at most 512 MiB, and a file holds at most 1 M nodes (~0.5 GB).
MAX_ARRAY_BYTES = 256 << 20
MAX_TOTAL_ARRAY_BYTES = 512 << 20
MAX_NODES = 1_000_000
MAX_FILE_BYTES = 1 << 30   # a whole FBX file (the official LOD0 is far below), checked before reading


@dataclass
class FbxNode:
    """One FBX record: a name, its properties and its nested records."""

    name: str
    props: list[Any] = field(default_factory=list)
    children: list["FbxNode"] = field(default_factory=list)

    def find(self, name: str) -> "FbxNode | None":
        """First direct child called ``name`` (or None)."""
        for c in self.children:
            if c.name == name:
                return c
        return None

    def find_all(self, name: str) -> Iterator["FbxNode"]:
        """All direct children called ``name``."""
        return (c for c in self.children if c.name == name)


def _clip(name: str) -> str:
    """A node name as shown in a message: printable, at most 40 characters."""
    s = "".join(c if c.isprintable() else "?" for c in name[:40])
    return s + ("…" if len(name) > 40 else "")


class _Reader:
    def __init__(self, data: bytes, path: str):
        self.data = data
        self.view = memoryview(data)
        self.path = path
        self.wide = False
        self.array_bytes = 0
        self.nodes = 0

    def fail(self, pos: int, what: str) -> InvalidAsset:
        return InvalidAsset(f"{self.path}: corrupted FBX at byte {pos}: {what}")

    def need(self, pos: int, n: int, what: str) -> None:
        if n < 0 or pos + n > len(self.data):
            raise self.fail(pos, f"truncated while reading {what} (needs {n} bytes, file has {len(self.data)})")

    def read_node(self, pos: int, limit: int, depth: int) -> tuple[FbxNode | None, int]:
        hdr = 25 if self.wide else 13
        self.need(pos, hdr, "a node header")
        if self.wide:
            end, nprops, plen = struct.unpack_from("<QQQ", self.data, pos)
            nlen = self.data[pos + 24]
        else:
            end, nprops, plen = struct.unpack_from("<III", self.data, pos)
            nlen = self.data[pos + 12]
        if end == 0 and nprops == 0 and plen == 0 and nlen == 0:
            return None, pos + hdr  # null record: end of a child list
        if depth > _MAX_DEPTH:
            raise self.fail(pos, "nodes nested too deeply")
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise self.fail(pos, f"more than {MAX_NODES} nodes")
        if end <= pos or end > limit:
            raise self.fail(pos, f"node end offset {end} outside its parent (which ends at {limit})")
        p = pos + hdr
        self.need(p, nlen, "a node name")
        name = bytes(self.view[p:p + nlen]).decode("latin-1")
        p += nlen
        props_end = p + plen
        if props_end > end:
            raise self.fail(pos, f"property list of '{_clip(name)}' runs past the node end")
        props = []
        for _ in range(nprops):
            value, p = self.read_prop(p, props_end)
            props.append(value)
        if p != props_end:
            raise self.fail(p, f"property list of '{_clip(name)}' has {props_end - p} unexplained bytes")
        node = FbxNode(name, props)
        while p < end:
            child, p = self.read_node(p, end, depth + 1)
            if child is None:
                break
            node.children.append(child)
        if p != end:
            raise self.fail(p, f"children of '{_clip(name)}' do not end at the node end offset {end}")
        return node, end

    def read_prop(self, p: int, limit: int) -> tuple[Any, int]:
        self.need(p, 1, "a property type")
        code = chr(self.data[p])
        p += 1
        if code in _SCALAR:
            fmt, n = _SCALAR[code]
            if p + n > limit:
                raise self.fail(p, f"property '{code}' runs past its node")
            return struct.unpack_from(fmt, self.data, p)[0], p + n
        if code in _ARRAY_DTYPES:
            if p + 12 > limit:
                raise self.fail(p, "array header runs past its node")
            length, encoding, clen = struct.unpack_from("<III", self.data, p)
            p += 12
            if p + clen > limit:
                raise self.fail(p, f"array of {length} '{code}' runs past its node")
            dtype = np.dtype(_ARRAY_DTYPES[code])
            nbytes = length * dtype.itemsize
            if nbytes > MAX_ARRAY_BYTES:
                raise self.fail(p, f"array of {length} elements is over the {MAX_ARRAY_BYTES >> 20} MiB limit")
            self.array_bytes += nbytes
            if self.array_bytes > MAX_TOTAL_ARRAY_BYTES:
                raise self.fail(p, f"arrays inflate to more than {MAX_TOTAL_ARRAY_BYTES >> 20} MiB in all")
            raw = self.view[p:p + clen]
            if encoding == 0:
                if clen != nbytes:
                    raise self.fail(p, f"raw array has {clen} bytes, expected {nbytes}")
                out = np.frombuffer(raw, dtype=dtype).copy()
            elif encoding == 1:
                out = self._inflate(raw, p, clen, length, code, dtype)
            else:
                raise self.fail(p, f"unknown array encoding {encoding}")
            return out, p + clen
        if code in ("S", "R"):
            if p + 4 > limit:
                raise self.fail(p, "string header runs past its node")
            (n,) = struct.unpack_from("<I", self.data, p)
            p += 4
            if p + n > limit:
                raise self.fail(p, f"string of {n} bytes runs past its node")
            raw = bytes(self.view[p:p + n])
            return (raw.decode("utf-8", "replace") if code == "S" else raw), p + n
        raise self.fail(p - 1, f"unknown property type {code!r}")

    def _inflate(self, raw: Any, p: int, clen: int, length: int, code: str, dtype: np.dtype) -> np.ndarray:
        """A zlib-compressed array property: inflated to exactly its declared size, or an error."""
        nbytes = length * dtype.itemsize
        if nbytes == 0:
            # zlib's max_length=0 means "unlimited": an empty array must not inflate at all
            if clen > 64:
                raise self.fail(p, f"compressed array of 0 elements holds {clen} bytes")
            return np.zeros(0, dtype)
        try:
            d = zlib.decompressobj()
            buf = d.decompress(raw, nbytes)  # inflates at most the declared size
            if len(buf) == nbytes and not d.eof and d.unconsumed_tail:
                # the stream's end (and checksum) may still be unread: it must inflate to nothing
                extra = d.decompress(d.unconsumed_tail, 1)
                if extra:
                    buf = b""
            if len(buf) != nbytes or not d.eof:
                raise self.fail(p, f"compressed array inflates to the wrong size (declared {length} "
                                f"'{code}' = {nbytes} bytes)")
        except zlib.error as e:
            raise self.fail(p, f"compressed array is corrupt ({e})") from None
        return np.frombuffer(buf, dtype=dtype).copy()  # writable; buf is freed on return


def parse_fbx_bytes(data: bytes, path: str = "<bytes>") -> tuple[int, FbxNode]:
    """Parse a binary FBX document into (version, root node)."""
    if data[:18] == b"; FBX " or data.lstrip()[:1] == b";" or data[:12] == b"FBXHeaderExt":
        raise InvalidAsset(f"{path}: ASCII FBX is not supported; re-export it as binary FBX 7.x")
    if len(data) < 27 or not data.startswith(MAGIC):
        raise InvalidAsset(f"{path}: not a binary FBX file (missing 'Kaydara FBX Binary' header)")
    (version,) = struct.unpack_from("<I", data, 23)
    if version < 7000 or version >= 8000:
        raise InvalidAsset(f"{path}: FBX version {version} is not supported (7.x only)")
    r = _Reader(data, path)
    r.wide = version >= 7500
    root = FbxNode("")
    pos = 27
    hdr = 25 if r.wide else 13
    while pos + hdr <= len(data):
        node, pos = r.read_node(pos, len(data), 0)
        if node is None:
            break
        root.children.append(node)
    else:
        raise InvalidAsset(f"{path}: truncated FBX (no end-of-file null record)")
    if root.find("Objects") is None:
        raise InvalidAsset(f"{path}: FBX has no 'Objects' section (truncated or not a scene)")
    return version, root


def parse_fbx(path: str | Path) -> tuple[int, FbxNode]:
    """Read and parse a binary FBX file."""
    p = Path(path)
    try:
        with open_regular(p, InvalidAsset, "FBX") as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_FILE_BYTES:
                raise InvalidAsset(f"{p}: FBX file of {size / 2**30:.1f} GiB is over the "
                                   f"{MAX_FILE_BYTES >> 20} MiB limit")
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise InvalidAsset(f"{p}: cannot read FBX ({e.strerror or e})") from None
    if len(data) > MAX_FILE_BYTES:   # grew while being read
        raise InvalidAsset(f"{p}: FBX file is over the {MAX_FILE_BYTES >> 20} MiB limit")
    return parse_fbx_bytes(data, str(p))


# -- writing ---------------------------------------------------------------------------

# Constants every binary FBX carries, fixed so that the same document always gives the same bytes.
# The Autodesk FBX SDK checks the footer code against the header's FileId and CreationTime (the code
# is derived from them) and, when they disagree, opens the file as an empty scene without a warning:
# the three must be a matching set. These are the set Blender's exporter writes.
FILE_ID = bytes.fromhex("28b32aebb624ccc2bfc8b02aa92bfcf1")
CREATION_TIME = "1970-01-01 10:00:00:000"
_FOOT_ID = bytes.fromhex("fabcab09d0c8d466b176fb831cf7267e")
_FOOT_MAGIC = bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")


class Int64(int):
    """An integer written as FBX type ``L`` whatever its size: object ids, ``KTime`` values.

    Readers (Blender's, assimp's, the FBX SDK) require 64-bit ids; plain ints are written as the
    smallest fitting type (``I`` when they fit 32 bits).
    """


_ARRAY_CODES = {np.dtype("<f4"): b"f", np.dtype("<f8"): b"d", np.dtype("<i8"): b"l", np.dtype("<i4"): b"i",
                np.dtype("?"): b"b"}


def _encode_array(v: np.ndarray, level: int) -> bytes:
    """An array property: type code, count, encoding, byte length, data (zlib above 128 bytes)."""
    dtype = v.dtype.newbyteorder("<") if v.dtype.byteorder == ">" else v.dtype
    code = _ARRAY_CODES.get(dtype)
    if code is None:
        raise TypeError(f"unsupported FBX array dtype {v.dtype}")
    raw = np.ascontiguousarray(v.ravel()).astype(v.dtype.newbyteorder("<")).tobytes()
    if len(raw) > 128 and level > 0:
        # Fixed compression level and no timestamps: deterministic output.
        comp = zlib.compress(raw, level)
        return code + struct.pack("<III", v.size, 1, len(comp)) + comp
    return code + struct.pack("<III", v.size, 0, len(raw)) + raw


def _encode_prop(v: Any, arrays: dict[int, bytes]) -> bytes:
    if isinstance(v, Int64):
        return b"L" + struct.pack("<q", v)
    if isinstance(v, bool):
        return b"C" + struct.pack("?", v)
    if isinstance(v, int):
        if -(1 << 31) <= v < (1 << 31):
            return b"I" + struct.pack("<i", v)
        return b"L" + struct.pack("<q", v)
    if isinstance(v, float):
        return b"D" + struct.pack("<d", v)
    if isinstance(v, str):
        b = v.encode("utf-8")
        return b"S" + struct.pack("<I", len(b)) + b
    if isinstance(v, (bytes, bytearray)):
        return b"R" + struct.pack("<I", len(v)) + bytes(v)
    if isinstance(v, np.ndarray):
        return arrays[id(v)]
    if isinstance(v, (np.floating,)):
        return _encode_prop(float(v), arrays)
    if isinstance(v, (np.integer,)):
        return _encode_prop(int(v), arrays)
    raise TypeError(f"unsupported FBX property type {type(v).__name__}")


def _encode_node(node: FbxNode, offset: int, wide: bool, arrays: dict[int, bytes]) -> bytes:
    hdr = 25 if wide else 13
    name = node.name.encode("latin-1")
    props = b"".join(_encode_prop(p, arrays) for p in node.props)
    body_start = offset + hdr + len(name) + len(props)
    children = b""
    # Like the FBX SDK (and Blender), a node with children or without properties ends with a null record.
    if node.children or not node.props:
        pos = body_start
        parts = []
        for c in node.children:
            enc = _encode_node(c, pos, wide, arrays)
            parts.append(enc)
            pos += len(enc)
        parts.append(b"\x00" * hdr)
        children = b"".join(parts)
    end = body_start + len(children)
    fmt = "<QQQB" if wide else "<IIIB"
    return struct.pack(fmt, end, len(node.props), len(props), len(name)) + name + props + children


def _encode_arrays(nodes: list[FbxNode], level: int) -> dict[int, bytes]:
    """Every array property encoded (and compressed) up front, on all cores: zlib releases the GIL."""
    arrays: dict[int, np.ndarray] = {}
    stack = list(nodes)
    while stack:
        n = stack.pop()
        arrays.update((id(p), p) for p in n.props if isinstance(p, np.ndarray))
        stack.extend(n.children)
    workers = min(8, os.cpu_count() or 1)
    if workers == 1 or len(arrays) < 2:
        return {k: _encode_array(a, level) for k, a in arrays.items()}
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return dict(zip(arrays, pool.map(lambda a: _encode_array(a, level), arrays.values())))


def write_fbx_bytes(nodes: list[FbxNode], version: int = 7400, compress_level: int = 6) -> bytes:
    """Encode top-level FBX nodes as a binary FBX document (with the standard footer); arrays over
    128 bytes are zlib-compressed at ``compress_level`` (1 fastest … 9 smallest; 0 stores them as they are)."""
    wide = version >= 7500
    arrays = _encode_arrays(nodes, compress_level)
    out = bytearray(MAGIC + b"\x1a\x00" + struct.pack("<I", version))
    for n in nodes:
        out += _encode_node(n, len(out), wide, arrays)
    out += b"\x00" * (25 if wide else 13)
    out += _FOOT_ID + b"\x00" * 4
    out += b"\x00" * ((16 - len(out) % 16) % 16 or 16)
    out += struct.pack("<I", version) + b"\x00" * 120 + _FOOT_MAGIC
    return bytes(out)
