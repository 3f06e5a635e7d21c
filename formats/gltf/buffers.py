"""A small deterministic glTF 2.0 document builder: one binary buffer, accessors, GLB packing.

Only what the MHR writer needs: plain and sparse accessors, bufferViews aligned to 4 bytes,
and the two containers (``.glb``; ``.gltf`` + ``.bin``). The JSON is written with fixed key
order and Python's shortest round-trip float repr, so equal inputs give equal bytes.
"""
from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT, UNSIGNED_INT, FLOAT = 5120, 5121, 5122, 5123, 5125, 5126
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
COMPONENT = {np.dtype(np.int8): BYTE, np.dtype(np.uint8): UNSIGNED_BYTE, np.dtype(np.int16): SHORT,
             np.dtype(np.uint16): UNSIGNED_SHORT, np.dtype(np.uint32): UNSIGNED_INT,
             np.dtype(np.float32): FLOAT}
TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
GLB_MAGIC, GLB_JSON, GLB_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


def index_dtype(max_index: int) -> np.dtype:
    """Smallest unsigned integer type glTF allows for indices up to ``max_index``."""
    if max_index < 256:
        return np.dtype(np.uint8)
    return np.dtype(np.uint16) if max_index < 65536 else np.dtype(np.uint32)


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float32).ravel()]


class GltfBuilder:
    """Collects JSON objects and binary data; ``glb()`` / ``gltf()`` serialise them."""

    def __init__(self, generator: str):
        self.doc: dict[str, Any] = {"asset": {"version": "2.0", "generator": generator}}
        self._chunks: list[bytes] = []
        self._length = 0

    def add(self, kind: str, obj: dict[str, Any]) -> int:
        """Append ``obj`` to the top-level array ``kind``; returns its index."""
        items = self.doc.setdefault(kind, [])
        items.append(obj)
        return len(items) - 1

    # -- binary data --------------------------------------------------------------
    def view(self, data: np.ndarray, target: int | None = None, stride: int | None = None) -> int:
        """A bufferView over ``data``'s bytes (little endian), 4-byte aligned."""
        raw = np.ascontiguousarray(data).astype(data.dtype.newbyteorder("<"), copy=False).tobytes()
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self._length, "byteLength": len(raw)}
        if stride is not None:
            view["byteStride"] = stride
        if target is not None:
            view["target"] = target
        pad = (-len(raw)) % 4
        self._chunks.append(raw + b"\0" * pad)
        self._length += len(raw) + pad
        return self.add("bufferViews", view)

    def accessor(self, data: np.ndarray, target: int | None = None, bounds: bool = False,
                 normalized: bool = False) -> int:
        """An accessor over a new bufferView holding ``data`` ((N,) or (N, C) or (N, 4, 4))."""
        data = np.asarray(data)
        count = data.shape[0]
        width = int(np.prod(data.shape[1:])) if data.ndim > 1 else 1
        stride = None
        if target == ARRAY_BUFFER and data.dtype.itemsize * width % 4:
            # vertex attributes must be 4-byte aligned per element: pad each row
            cols = -(-data.dtype.itemsize * width // 4) * 4 // data.dtype.itemsize
            padded = np.zeros((count, cols), data.dtype)
            padded[:, :width] = data.reshape(count, width)
            stride = cols * data.dtype.itemsize
            view = self.view(padded, target, stride)
        else:
            view = self.view(data.reshape(count, width), target)
        acc: dict[str, Any] = {"bufferView": view, "componentType": COMPONENT[data.dtype], "count": count,
                               "type": TYPE[width]}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = data.reshape(count, width)
            acc["min"] = _bound(flat.min(axis=0), data.dtype)
            acc["max"] = _bound(flat.max(axis=0), data.dtype)
        return self.add("accessors", acc)

    def sparse_indices(self, count: int, indices: np.ndarray) -> tuple[int, int] | None:
        """A bufferView of sorted sparse row ``indices`` for accessors of ``count`` rows.

        Returns (bufferView, componentType), or None when there are no indices. Several sparse
        accessors may share it (a morph target's POSITION and NORMAL deltas).
        """
        if len(indices) == 0:
            return None
        dtype = index_dtype(count - 1)
        return self.view(np.asarray(indices, dtype=dtype)), COMPONENT[dtype]

    def sparse_accessor(self, count: int, indices: tuple[int, int] | None, values: np.ndarray,
                        bounds: bool = False) -> int:
        """A FLOAT accessor of ``count`` zero rows where the rows named by ``indices`` are ``values``.

        Without indices (no non-zero row) the accessor has neither bufferView nor sparse part:
        the spec defines it as all zeros.
        """
        values = np.asarray(values, dtype=np.float32)
        n, width = values.shape
        acc: dict[str, Any] = {"componentType": FLOAT, "count": count, "type": TYPE[width]}
        if indices is not None and n:
            acc["sparse"] = {"count": n,
                             "indices": {"bufferView": indices[0], "componentType": indices[1]},
                             "values": {"bufferView": self.view(values)}}
        else:
            n = 0
        if bounds:
            lo = values.min(axis=0) if n else np.zeros(width, np.float32)
            hi = values.max(axis=0) if n else np.zeros(width, np.float32)
            if n < count:  # rows not listed are zero
                lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
            acc["min"], acc["max"] = _floats(lo), _floats(hi)
        return self.add("accessors", acc)

    # -- containers ----------------------------------------------------------------
    def _json(self, uri: str | None) -> bytes:
        doc = dict(self.doc)
        if self._length:
            buf: dict[str, Any] = {"byteLength": self._length}
            if uri is not None:
                buf["uri"] = uri
            doc["buffers"] = [buf]
        return json.dumps(doc, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")

    def binary(self) -> bytes:
        return b"".join(self._chunks)

    def glb(self) -> bytes:
        """The GLB container: header, JSON chunk (space padded), BIN chunk (zero padded)."""
        js = self._json(None)
        js += b" " * ((-len(js)) % 4)
        bin_ = self.binary()
        total = 12 + 8 + len(js) + (8 + len(bin_) if bin_ else 0)
        parts = [struct.pack("<III", GLB_MAGIC, 2, total), struct.pack("<II", len(js), GLB_JSON), js]
        if bin_:
            parts += [struct.pack("<II", len(bin_), GLB_BIN), bin_]
        return b"".join(parts)

    def gltf(self, bin_uri: str) -> tuple[bytes, bytes]:
        """The ``.gltf`` JSON (buffer at ``bin_uri``) and the ``.bin`` bytes."""
        return self._json(bin_uri if self._length else None), self.binary()


def _bound(v: np.ndarray, dtype: np.dtype) -> list:
    if dtype == np.float32:
        return _floats(v)
    return [int(x) for x in v]
