"""The glTF document builder: alignment, GLB container layout, sparse accessors, index types."""
from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from mhr_cli.formats.gltf.buffers import ARRAY_BUFFER, GltfBuilder, index_dtype


def _chunks(glb: bytes) -> tuple[dict, bytes]:
    magic, version, total = struct.unpack("<III", glb[:12])
    assert (magic, version, total) == (0x46546C67, 2, len(glb))
    jlen, jtype = struct.unpack("<II", glb[12:20])
    assert jtype == 0x4E4F534A and jlen % 4 == 0
    text = glb[20:20 + jlen]
    assert text.endswith(b"}") or text.rstrip(b" ").endswith(b"}")
    blen, btype = struct.unpack("<II", glb[20 + jlen:28 + jlen])
    assert btype == 0x004E4942 and blen % 4 == 0
    return json.loads(text), glb[28 + jlen:28 + jlen + blen]


def test_views_are_4_byte_aligned_and_glb_is_well_formed() -> None:
    b = GltfBuilder("test")
    a = b.accessor(np.arange(3, dtype=np.uint16))                    # 6 bytes → padded to 8
    c = b.accessor(np.ones((2, 3), np.float32), ARRAY_BUFFER, bounds=True)
    doc, binary = _chunks(b.glb())
    views = doc["bufferViews"]
    assert [v["byteOffset"] % 4 for v in views] == [0, 0]
    assert views[1]["byteOffset"] == 8 and views[1]["target"] == ARRAY_BUFFER
    assert doc["buffers"] == [{"byteLength": len(binary)}]
    assert doc["accessors"][c]["min"] == [1.0, 1.0, 1.0] and doc["accessors"][a]["count"] == 3
    assert np.frombuffer(binary[8:32], np.float32).tolist() == [1.0] * 6


def test_vertex_attributes_of_small_types_get_a_stride() -> None:
    b = GltfBuilder("test")
    b.accessor(np.ones((5, 3), np.uint8), ARRAY_BUFFER)  # 3 bytes per vertex: padded rows of 4
    doc, _ = _chunks(b.glb())
    assert doc["bufferViews"][0]["byteStride"] == 4 and doc["bufferViews"][0]["byteLength"] == 20


def test_sparse_accessor_bounds_include_the_implicit_zeros() -> None:
    b = GltfBuilder("test")
    ref = b.sparse_indices(10, np.array([2, 7]))
    i = b.sparse_accessor(10, ref, np.array([[1, 2, 3], [4, 5, 6]], np.float32), bounds=True)
    empty = b.sparse_accessor(10, b.sparse_indices(10, np.zeros(0, int)), np.zeros((0, 3)), bounds=True)
    doc, _ = _chunks(b.glb())
    acc = doc["accessors"][i]
    assert "bufferView" not in acc and acc["sparse"]["count"] == 2
    assert acc["min"] == [0.0, 0.0, 0.0] and acc["max"] == [4.0, 5.0, 6.0]
    assert doc["accessors"][empty] == {"componentType": 5126, "count": 10, "type": "VEC3",
                                       "min": [0.0, 0.0, 0.0], "max": [0.0, 0.0, 0.0]}


@pytest.mark.parametrize("n, dtype", [(255, np.uint8), (256, np.uint16), (65535, np.uint16), (65536, np.uint32)])
def test_index_dtype(n, dtype) -> None:  # noqa: ANN001
    assert index_dtype(n) == dtype


def test_same_document_same_bytes() -> None:
    def build() -> bytes:
        b = GltfBuilder("test")
        b.doc["asset"]["extras"] = {"z": 1, "a": [0.1, 1 / 3]}
        b.accessor(np.linspace(0, 1, 7, dtype=np.float32))
        return b.glb()

    assert build() == build()
