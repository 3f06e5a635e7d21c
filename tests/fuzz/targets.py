"""The fuzzed readers: for each, its seeds, an input generator and the call that reads a file.

A reader passes an input when it returns or raises an ``MhrError``; any other exception, a
hang or a memory blow-up is a failure. Seeds are small files made here (the tiny FBX rig, the
embedded ``.model``, synthetic SMPL files, parameter files); with ``MHR_REFERENCE`` (or
``../shared``) present, the real SAM 3D Body outputs and ``lod6.fbx`` are mutated too, read in
place (never copied into the repository).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import random
import re
import struct
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tests.fuzz import asset_targets, batch_targets
from tests.fuzz.mutate import mutate_bytes, mutate_text

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Reader:
    """One fuzzed reader: ``make(rng)`` → (bytes, suffix); ``read(path)`` reads such a file."""

    name: str
    seeds: Callable[[], Any]
    make: Callable[[random.Random, Any], tuple[bytes, str]]
    read: Callable[[Path, Any], Any]
    context: Callable[[], Any] = lambda: None


def reference_dir() -> Path | None:
    env = os.environ.get("MHR_REFERENCE")
    for cand in ([Path(env)] if env else []) + [REPO.parent / "shared" / "reference" / "mhr",
                                                 Path("/work/shared/reference/mhr")]:
        if cand.is_dir():
            return cand
    return None


# -- building blocks ------------------------------------------------------------------------------

def npy_bytes(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array(b, np.asarray(a), allow_pickle=True)
    return b.getvalue()


def npy_raw(descr: str, shape: Any, payload: bytes, fortran: bool = False, version: int = 1) -> bytes:
    """A ``.npy`` with any header text (hostile shapes and dtypes)."""
    header = repr({"descr": descr, "fortran_order": fortran, "shape": shape}).encode("latin1")
    header += b" " * ((64 - (len(header) + 11) % 64) % 64) + b"\n"
    if version == 1:
        return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + payload
    return b"\x93NUMPY\x02\x00" + struct.pack("<I", len(header)) + header + payload


def zip_bytes(members: list[tuple[str, bytes, int]]) -> bytes:
    b = io.BytesIO()
    with zipfile.ZipFile(b, "w") as z:
        for name, data, method in members:
            z.writestr(zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0)), data, compress_type=method)
    return b.getvalue()


def _bomb_zip(members: list[tuple[str, bytes, int]]) -> bytes:
    """The members plus an unused deflated member declaring 256 MiB of zeros (about 260 KB
    compressed), written in chunks so the harness itself never holds it inflated."""
    cache = globals().setdefault("_BOMB_ZIPS", {})
    if "bomb" not in cache:
        b = io.BytesIO()
        n = (256 << 20) // 8
        header = npy_raw("<f8", (n,), b"")
        with zipfile.ZipFile(b, "w", compresslevel=1) as z:
            info = zipfile.ZipInfo("unused_bomb.npy", (1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with z.open(info, "w", force_zip64=True) as f:
                f.write(header)
                chunk = bytes(1 << 20)
                for _ in range(256):
                    f.write(chunk)
        cache["bomb"] = b.getvalue()
    b = io.BytesIO(cache["bomb"])
    with zipfile.ZipFile(b, "a") as z:
        for name, data, method in members:
            z.writestr(zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0)), data, compress_type=method)
    return b.getvalue()


_DTYPES = ("<f8", "<f4", "<i8", "<i4", "|u1", "|b1", "<U6", "|S6", "<c16", "|O", "|V8", "<f2", ">f8", "<m8", "<M8[s]")


def hostile_array(rng: random.Random, shape: tuple[int, ...]) -> bytes:
    """A ``.npy`` member: usually well-formed with a random dtype/shape, sometimes a lying header."""
    r = rng.random()
    if r < 0.55:
        descr = rng.choice(_DTYPES[:6]) if rng.random() < 0.8 else rng.choice(_DTYPES)
        if descr == "|O":
            return npy_bytes(np.array([{"x": 1}, None], dtype=object))
        try:
            a = np.zeros(shape, dtype=np.dtype(descr))
            if a.dtype.kind == "f":
                a[...] = np.asarray(rng.choice((0.0, 1.0, float("nan"), float("inf"), 1e300, -3.5)))
        except (TypeError, ValueError):
            a = np.zeros(shape)
        return npy_bytes(a)
    if r < 0.8:  # declared shape disagrees with the bytes present
        lie = rng.choice([(1 << 40,), (10 ** 9, 10 ** 9), (3, 0), (), (-1,), shape + (1 << 20,), (2 ** 62, 4)])
        return npy_raw(rng.choice(_DTYPES), lie, bytes(rng.randrange(256) for _ in range(rng.randint(0, 64))))
    if r < 0.9:  # a corrupt header
        return npy_raw(rng.choice(["<f8", "[('a', '<f8')]", "('<f8', (3,))", "<f8\x00", "object", "x" * 300]),
                       rng.choice([shape, "garbage", [1, 2], (1.5,), (True,)]), b"\x00" * 24,
                       version=rng.choice((1, 2)))
    return mutate_bytes(npy_bytes(np.zeros(shape)), rng)


def small(shape: tuple[int, ...], limit: int = 20_000) -> tuple[int, ...]:
    """``shape`` shrunk to at most ``limit`` elements (large well-formed inputs only slow the run)."""
    shape = tuple(shape)
    while shape and int(np.prod(shape)) > limit:
        shape = shape[:-1]
    return shape


def npz_from(rng: random.Random, fields: dict[str, tuple[int, ...]], extra: tuple[str, ...] = ()) -> bytes:
    """A structure-aware ``.npz``: each wanted field present or not, well-formed or hostile."""
    members = []
    for name, shape in fields.items():
        shape = small(shape)
        if rng.random() < 0.85:
            data = npy_bytes(np.zeros(shape) + rng.random()) if rng.random() < 0.6 else hostile_array(rng, shape)
            members.append((name + rng.choice((".npy",) * 9 + ("",)), data,
                            rng.choice((zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED))))
    for name in extra:
        members.append((name + ".npy", hostile_array(rng, (2,)), zipfile.ZIP_STORED))
    rng.shuffle(members)
    roll = rng.random()
    if roll < 0.04:
        return _bomb_zip(members)
    if roll < 0.08:  # an unsupported compression method
        data = bytearray(zip_bytes(members))
        for i in range(len(data) - 4):
            if data[i:i + 4] in (b"PK\x03\x04", b"PK\x01\x02"):
                off = 8 if data[i:i + 4] == b"PK\x03\x04" else 10
                data[i + off] = rng.choice((14, 12, 99, 1))
        return bytes(data)
    if roll < 0.10:  # the encrypted flag
        data = bytearray(zip_bytes(members))
        for i in range(len(data) - 4):
            if data[i:i + 4] == b"PK\x01\x02":
                data[i + 8] |= 1
        return bytes(data)
    z = zip_bytes(members)
    if roll < 0.30:
        return mutate_bytes(z, rng)
    if roll < 0.33:
        return npy_bytes(np.zeros(3))  # a .npy named .npz
    return z


def json_value(rng: random.Random, depth: int = 0) -> Any:
    r = rng.random()
    if depth > 3 or r < 0.4:
        return rng.choice([0, 1, -1, 2.5, 1e300, True, None, "x", "", [], {}, 10 ** 30, "\u00e9", [1.0, 2.0]])
    if r < 0.7:
        return [json_value(rng, depth + 1) for _ in range(rng.randint(0, 5))]
    return {rng.choice(["pose", "identity", "x", "jobs", "fps", "output", "params"]): json_value(rng, depth + 1)
            for _ in range(rng.randint(0, 4))}


def hostile_json(rng: random.Random, base: str) -> bytes:
    r = rng.random()
    if r < 0.08:
        n = rng.choice((100, 5000, 200_000))
        return ("[" * n + "]" * n).encode() if rng.random() < 0.5 else ('{"a":' * n + "1" + "}" * n).encode()
    if r < 0.14:
        return b'{"pose": [' + b"9" * rng.choice((25, 5000, 100_000)) + b"]}"
    if r < 0.20:
        return rng.choice([b'{"pose": [NaN, Infinity]}', b'{"pose": [1e999]}', b'{"fps": -Infinity}',
                           b'{"pose": "\\ud800"}', b'\xff\xfe{"pose": 1}', b'{"pose": [1, 2]}\xc3\x28',
                           b'\xef\xbb\xbf{"pose": []}', b'{"pose": {"' + b"a" * 100_000 + b'": 1}}'])
    if r < 0.45:
        return mutate_bytes(base.encode(), rng)
    if r < 0.7:
        return mutate_text(base, rng).encode("utf-8", "surrogatepass")
    return json.dumps(json_value(rng)).encode()


def hostile_yaml(rng: random.Random, base: str) -> bytes:
    r = rng.random()
    if r < 0.1:  # billion laughs
        levels = rng.randint(3, 12)
        lines = ['a0: &a0 ["x", "x", "x", "x", "x", "x", "x", "x", "x"]']
        for k in range(1, levels):
            lines.append(f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]")
        lines.append(f"jobs: *a{levels - 1}")
        return "\n".join(lines).encode()
    if r < 0.15:
        n = rng.choice((100, 3000, 50_000))
        return ("[" * n + "]" * n).encode() if rng.random() < 0.5 else ("- " * n + "x").encode()
    if r < 0.2:
        return rng.choice([b"&a [*a]", b"a: &a\n  b: *a\n", b"!!python/object/apply:os.system ['echo hi']",
                           b"jobs: !!binary aGVsbG8=", b"x: " + b"9" * 100_000, b"jobs: [.inf, .nan]",
                           b"\xff\xfe\x00j", b"jobs: !!timestamp 2001-12-14", b"? [a, b]\n: 1"])
    if r < 0.5:
        return mutate_text(base, rng).encode("utf-8", "surrogatepass")
    return mutate_bytes(base.encode(), rng)


# -- FBX ------------------------------------------------------------------------------------------

def _fbx_seeds() -> dict[str, Any]:
    import tempfile

    from mhr_cli.formats.fbx.binary import parse_fbx_bytes
    from tests.fbx_factory import TinyRig

    out = []
    with tempfile.TemporaryDirectory() as d:
        rig = TinyRig()
        for version in (7400, 7500):
            out.append(rig.write(Path(d) / f"r{version}.fbx", version=version).read_bytes())
    ref = reference_dir()
    big = [(ref / "lod6.fbx").read_bytes()] if ref and (ref / "lod6.fbx").is_file() and os.environ.get("MHR_FUZZ_LONG") else []
    return {"bytes": out, "trees": [parse_fbx_bytes(b)[1] for b in out], "big": big}


def _copy_tree(node: Any) -> Any:
    """A copy of the node tree sharing the (never modified in place) property values."""
    from mhr_cli.formats.fbx.binary import FbxNode

    return FbxNode(node.name, list(node.props), [_copy_tree(c) for c in node.children])


def _write_fbx(nodes: list[Any], version: int, level: int, arrays: dict[int, bytes] | None = None) -> bytes:
    """``write_fbx_bytes`` without its thread pool (faster for many tiny documents), with optional
    hand-made array encodings."""
    from mhr_cli.formats.fbx import binary as fb

    enc: dict[int, bytes] = {}
    stack = list(nodes)
    while stack:
        n = stack.pop()
        enc.update((id(p), fb._encode_array(p, level)) for p in n.props if isinstance(p, np.ndarray))
        stack.extend(n.children)
    enc.update(arrays or {})
    wide = version >= 7500
    out = bytearray(fb.MAGIC + b"\x1a\x00" + struct.pack("<I", version))
    for n in nodes:
        out += fb._encode_node(n, len(out), wide, enc)
    out += b"\x00" * (25 if wide else 13) + b"\x00" * 160
    return bytes(out)


def _mutate_tree(root: Any, rng: random.Random) -> list[Any]:

    from mhr_cli.formats.fbx.binary import FbxNode

    root = _copy_tree(root)
    nodes = []
    stack = [root]
    while stack:
        n = stack.pop()
        nodes.append(n)
        stack.extend(n.children)
    for _ in range(rng.randint(1, 6)):
        n = rng.choice(nodes)
        op = rng.randrange(7)
        if op <= 2 and n.props:
            k = rng.randrange(len(n.props))
            n.props[k] = rng.choice([0, 1, -1, 7, 2 ** 40, 1.5, float("nan"), float("inf"), -1e308, "", "Mesh",
                                     "LimbNode", "x" * 300, b"\x00\xff", np.zeros(0), np.zeros(16),
                                     np.arange(5, dtype=np.int32), np.array([-1, 2 ** 31 - 1], np.int32),
                                     np.full(3, np.nan), np.array([True, False]), np.arange(7, dtype=np.int64),
                                     "IndexToDirect", "ByPolygonVertex", np.ones(1)])
        elif op == 3 and n.children:
            del n.children[rng.randrange(len(n.children))]
        elif op == 4 and n.children:
            n.children.append(_copy_tree(rng.choice(n.children)))
        elif op == 5:
            n.props = n.props[:rng.randrange(len(n.props) + 1)]
        else:
            n.children.insert(0, FbxNode(rng.choice(["P", "Properties70", "Vertices", "C", "Model"]),
                                         [rng.choice(["UpAxis", "RotationOrder", "Lcl Scaling", 3])] +
                                         [rng.choice([0, 1.0, "", np.ones(2)]) for _ in range(rng.randint(0, 6))]))
    return root.children


def _crafted_fbx(rng: random.Random, tree: Any) -> bytes:
    """The tree with some arrays re-encoded by hand: empty or lying lengths, zlib bombs."""
    nodes = _copy_tree(tree).children
    arrays: dict[int, bytes] = {}
    stack = list(nodes)
    found = []
    while stack:
        n = stack.pop()
        found.extend(p for p in n.props if isinstance(p, np.ndarray))
        stack.extend(n.children)
    for a in rng.sample(found, min(len(found), rng.randint(1, 3))):
        k = id(a)
        arrays[k] = {"f": b"f", "d": b"d"}.get(a.dtype.kind, b"i")
        payload = zlib.compress(b"\x00" * rng.choice((16, 4096, 1 << 20)))
        length = rng.choice((0, 1, 2, 1 << 20, 0xFFFFFFFF, 1 << 28))
        code = arrays[k][:1]
        arrays[k] = code + struct.pack("<III", length, rng.choice((1, 1, 0, 2)), len(payload)) + payload
    return _write_fbx(nodes, 7400, 1, arrays)


def _make_fbx(rng: random.Random, s: dict[str, Any]) -> tuple[bytes, str]:
    r = rng.random()
    if s["big"] and r < 0.02:
        return mutate_bytes(s["big"][0], rng), ".fbx"
    i = rng.randrange(len(s["bytes"]))
    if r < 0.35:
        return mutate_bytes(s["bytes"][i], rng, other=s["bytes"][1 - i]), ".fbx"
    if r < 0.45:
        return _crafted_fbx(rng, s["trees"][i]), ".fbx"
    try:
        data = _write_fbx(_mutate_tree(s["trees"][i], rng), rng.choice((7400, 7500)), rng.choice((0, 0, 1)))
    except (TypeError, ValueError, UnicodeEncodeError, OverflowError, struct.error):
        data = s["bytes"][i]
    return data, ".fbx"


def _read_fbx(path: Path, ctx: Any) -> None:
    from mhr_cli.formats.fbx.reader import read_fbx_animation, read_fbx_asset

    data = path.read_bytes()
    try:
        read_fbx_asset(path, data)
    finally:
        # the animation reader shares the node layer and the scene: run it on a quarter of the inputs
        if hashlib.sha1(data).digest()[0] < 64:
            read_fbx_animation(path, data)


# -- .model ---------------------------------------------------------------------------------------

def _model_seeds() -> dict[str, Any]:
    from tests.fbx_factory import TinyRig, model_text

    big = (REPO / "sample_assets" / "compact_v6_1.model").read_text()
    small = model_text(TinyRig().names)
    joints = set(TinyRig().names)
    for line in big.splitlines():
        if "=" in line and "." in line.split("=")[0]:
            joints.add(line.split("=")[0].strip().split(".")[0])
    return {"texts": [small, big], "joints": sorted(joints)}


def _make_model(rng: random.Random, s: dict[str, Any]) -> tuple[bytes, str]:
    r = rng.random()
    text = s["texts"][0] if rng.random() < 0.7 else s["texts"][1]
    head = "Momentum Model Definition V1.0\n"
    if r < 0.05:  # the backtracking case: an unclosed minmax with long runs of spaces
        return (head + "[Limits]\nlimit a_twist minmax [" + " " * rng.choice((100, 2600, 20000)) + "1" +
                " " * rng.randint(0, 3000)).encode(), ".model"
    if r < 0.10:  # self-referencing terms
        n = rng.choice((30, 200, 2000))
        return (head + "[ParameterTransform]\nroot.rx = 1.0 * p\n" + "root.rx = 1.0 * root.rx + 1.0 * root.rx\n" * n
                ).encode(), ".model"
    if r < 0.13:
        return (head + "[ParameterTransform]\nroot.rx = 1e999 * p\nroot.ry = 1e999\n[Limits]\nlimit p minmax [-1e999, 1e999]"
                ).encode(), ".model"
    if r < 0.18:
        return (head + "[ParameterTransform]\n" + "".join(f"root.rx = 1.0 * p{k}\n" for k in range(rng.choice((10, 5000))))
                ).encode(), ".model"
    if r < 0.6:
        return mutate_text(text, rng).encode("utf-8", "surrogatepass"), ".model"
    return mutate_bytes(text.encode(), rng), ".model"


def _read_model(path: Path, ctx: Any) -> None:
    from mhr_cli.definition import load_model_definition

    load_model_definition(path, ctx)


# -- parameter files ------------------------------------------------------------------------------

_PARAM_FIELDS = {"identity": (45,), "pose": (204,), "expression": (72,), "fps": (), "mhr_model_params": (1, 204),
                 "shape_params": (45,), "expr_params": (72,), "mocap_framerate": ()}


def _make_params(rng: random.Random, s: Any) -> tuple[bytes, str]:
    if rng.random() < 0.6:
        fields = {k: v for k, v in _PARAM_FIELDS.items() if rng.random() < 0.5}
        if rng.random() < 0.5:
            fields = {k: tuple(rng.choice((0, 1, 2, 45, 204, 72, 3)) for _ in range(rng.randint(0, 3))) for k in fields}
        return npz_from(rng, fields, extra=("junk",) if rng.random() < 0.2 else ()), ".npz"
    base = json.dumps({"pose": [0.1] * 6 + [{"a": 1}] * 0, "identity": [0.0] * 45, "fps": 30,
                       "expression": {"jaw_open": 0.5}})
    return hostile_json(rng, base), ".json"


def _read_params(path: Path, ctx: Any) -> None:
    from mhr_cli.blocks import as_block
    from mhr_cli.params import _fps, read_params_file

    raw = read_params_file(path)
    for name, n in (("identity", 45), ("pose", 204), ("expression", 72)):
        if name in raw:
            as_block(raw[name], name, n, str(path), [f"{name}_{i}" for i in range(n)])
    _fps(raw.get("fps"), str(path))


# -- manifests ------------------------------------------------------------------------------------

def _make_manifest(rng: random.Random, s: Any) -> tuple[bytes, str]:
    base_json = json.dumps({"defaults": {"format": "glb", "lod": 1}, "jobs": [{"params": "a.json", "output": "a.glb"},
                                                                              "b.json"]})
    base_yaml = "defaults: &d\n  format: glb\n  lod: 1\njobs:\n  - params: a.json\n    output: a.glb\n    <<: *d\n  - b.json\n"
    if rng.random() < 0.5:
        return hostile_json(rng, base_json), ".json"
    return hostile_yaml(rng, base_yaml), rng.choice((".yaml", ".yml"))


def _read_manifest(path: Path, ctx: Any) -> None:
    from mhr_cli.export.manifest import is_manifest, read_manifest

    is_manifest(path)
    read_manifest(path)


# -- SMPL model files (pickle and npz) --------------------------------------------------------------

def _smpl_seeds() -> dict[str, Any]:
    import scipy.sparse as sp

    from tests.smpl_synth import _fake_chumpy, synthetic_arrays

    out = []
    for kind, proto in (("smpl", 2), ("smplh", 4), ("smpl", 5)):
        arrays = synthetic_arrays(kind, num_vertices=10, num_betas=4)
        with _fake_chumpy() as Ch:
            data = dict(arrays)
            ch = Ch()
            ch.__dict__.update({"x": arrays["v_template"], "_dirty_vars": set()})
            data["v_template"] = ch
            data["J_regressor"] = sp.csc_matrix(arrays["J_regressor"])
            out.append(pickle.dumps(data, protocol=proto))
    return {"pickles": out, "arrays": synthetic_arrays("smpl", num_vertices=10, num_betas=4)}


def _hostile_pickle(rng: random.Random, s: dict[str, Any]) -> bytes:
    import scipy.sparse as sp

    r = rng.randrange(9)
    if r == 0:  # bytearray(3e9)
        return b"\x80\x02c__builtin__\nbytearray\n\x8a\x05\x00^\xd0\xb2\x00\x85R."
    if r == 1:
        return b"\x80\x02cos\nsystem\nX\x07\x00\x00\x00echo hi\x85R."
    if r == 2:  # inflate through a codec
        return b"\x80\x02c_codecs\nencode\nX\x04\x00\x00\x00abcdX\x04\x00\x00\x00zlib\x86R."
    if r == 3:  # numpy.ndarray called with a huge shape
        return b"\x80\x02cnumpy\nndarray\n\x8a\x05\x00\x00\x00\x00\x01\x85\x85R."
    if r == 4:  # _reconstruct with a huge shape
        return b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n\x8a\x05\x00\x00\x00\x00\x01\x85C\x01b\x87R."
    m = sp.csc_matrix(np.eye(4)) if r < 7 else sp.csr_matrix(np.eye(4))
    if r in (5, 7):
        m.indices[rng.randrange(4)] = rng.choice((-7, 10 ** 6, 4, -1))
    else:
        m.indptr[rng.randrange(5)] = rng.choice((-3, 100, 2))
    data = dict(s["arrays"])
    data["J_regressor"] = m
    return pickle.dumps(data, protocol=2)


def _make_smpl(rng: random.Random, s: dict[str, Any]) -> tuple[bytes, str]:
    r = rng.random()
    if r < 0.2:
        return _hostile_pickle(rng, s), ".pkl"
    if r < 0.65:
        return mutate_bytes(rng.choice(s["pickles"]), rng, rounds=rng.randint(1, 4)), ".pkl"
    fields = {k: np.shape(v) for k, v in s["arrays"].items()}
    if rng.random() < 0.5:
        fields = {k: tuple(rng.choice((0, 1, 3, 10, 24)) for _ in range(len(v))) for k, v in fields.items()}
    return npz_from(rng, fields, extra=("joint2num",)), ".npz"


def _read_smpl(path: Path, ctx: Any) -> None:
    from mhr_cli.smpl.model_file import load_smpl_model

    load_smpl_model(path)


# -- motion files ---------------------------------------------------------------------------------

def _motion_model() -> Any:
    from mhr_cli.smpl.model_file import model_from_arrays
    from tests.smpl_synth import synthetic_arrays

    return model_from_arrays(synthetic_arrays("smplh", num_vertices=10, num_betas=4), "<synthetic smplh>")


_MOTION_FIELDS = {"poses": (4, 156), "trans": (4, 3), "betas": (16,), "gender": (), "mocap_framerate": (),
                  "global_orient": (4, 3), "body_pose": (4, 63), "transl": (4, 3), "left_hand_pose": (4, 45),
                  "right_hand_pose": (4, 6), "flat_hand_mean": (), "expression": (4, 10)}


def _make_motion(rng: random.Random, s: Any) -> tuple[bytes, str]:
    r = rng.random()
    keys = [k for k in _MOTION_FIELDS if rng.random() < 0.5]
    fields = {k: _MOTION_FIELDS[k] for k in keys}
    if rng.random() < 0.5:
        fields = {k: tuple(rng.choice((0, 1, 2, 3, 4, 45, 63, 156)) for _ in range(rng.randint(0, 3))) for k in fields}
    if r < 0.6:
        return npz_from(rng, fields), ".npz"
    doc: Any = {k: (np.zeros(small(v, 2000)) + 0.1).tolist() if v else rng.choice((30, "male", [], [[1]], None, "x"))
                for k, v in fields.items()}
    if rng.random() < 0.3:
        doc = [doc, dict(doc)] if rng.random() < 0.7 else [doc, {"poses": 1}]
    return hostile_json(rng, json.dumps(doc)) if rng.random() < 0.4 else json.dumps(doc).encode(), ".json"


def _read_motion(path: Path, ctx: Any) -> None:
    from mhr_cli.smpl.motion import load_motion

    load_motion(path, ctx)


# -- SAM 3D Body frames ---------------------------------------------------------------------------

_FRAME_FIELDS = {"mhr_model_params": (204,), "shape_params": (45,), "expr_params": (72,), "pred_cam_t": (3,),
                 "bbox": (4,), "frame": (), "fps": ()}


def _frames_seeds() -> list[bytes]:
    ref = reference_dir()
    folder = ref / "sam3d_body_outputs" if ref else None
    return [p.read_bytes() for p in sorted(folder.glob("*.npz"))] if folder and folder.is_dir() else []


def _make_frames(rng: random.Random, s: list[bytes]) -> tuple[bytes, str]:
    if s and rng.random() < 0.15:
        return mutate_bytes(rng.choice(s), rng), ".npz"
    lead = rng.choice(((), (), (3,), (3, 2), (0,), (2, 1)))
    fields = {k: (lead + v if k not in ("frame", "fps") else (lead[:1] if rng.random() < 0.5 else ()))
              for k, v in _FRAME_FIELDS.items() if rng.random() < 0.8}
    if rng.random() < 0.3:
        fields = {k: tuple(rng.choice((0, 1, 2, 3, 204, 45)) for _ in range(rng.randint(0, 3))) for k in fields}
    return npz_from(rng, fields, extra=("pred_vertices",) if rng.random() < 0.2 else ()), ".npz"


def _read_frames(path: Path, ctx: Any) -> None:
    from mhr_cli.motion.frames import read_observations

    read_observations(path, 204)


# -- mhr animate clips: per-frame files (a folder) and stacked files, through read_observations ----------

_SAM_SIZES = {"mhr_model_params": 204, "shape_params": 45, "expr_params": 72, "pred_cam_t": 3, "bbox": 4}
_HOSTILE_NUMBERS = (np.inf, -np.inf, np.nan, 1e300, -1e300, 1e308, 1e6, 1e6 + 1, 5e4, -0.0, 1e-320)
_HOSTILE_FRAMES = (0, 1, 2, 3, 10 ** 6, 10 ** 9, 10 ** 11, 10 ** 12, 10 ** 12 - 1, -1, -10 ** 11, 2 ** 62, 2 ** 63 - 1)
_FRAME_FOLDER = ".frames.zip"     # a folder of per-frame files, carried as a zip of them


def _sam_frame(rng: np.random.Generator, lead: tuple[int, ...] = ()) -> dict[str, np.ndarray]:
    """A valid SAM 3D Body output (float32, keys and sizes as tests/motion_synthetic.write_frames)."""
    out = {k: rng.normal(0, 0.1 if k != "shape_params" else 1.0, lead + (n,)).astype(np.float32)
           for k, n in _SAM_SIZES.items()}
    out["pred_cam_t"] = (np.array([0.1, 0.9, 5.0]) + rng.normal(0, 0.02, lead + (3,))).astype(np.float32)
    return out


def _animate_seeds() -> dict[str, Any]:
    from mhr_cli.files import npz_bytes

    rng = np.random.default_rng(18)
    frames = [_sam_frame(rng) for _ in range(4)]
    two = _sam_frame(rng, (2,))                                  # two people in one file
    stacked = _sam_frame(rng, (6,))
    stacked.update(frame=np.array([3, 4, 5, 7, 8, 9]), fps=np.array(30.0))
    people = _sam_frame(rng, (5, 2))
    people.update(frame=np.arange(5), fps=np.array(25.0))
    return {"frames": frames, "two": two, "stacked": stacked, "people": people,
            "bytes": [npz_bytes(frames[0]), npz_bytes(stacked)]}


def _hostile_value(rng: random.Random, arrays: dict[str, np.ndarray]) -> None:
    """One edit of a well-formed file's arrays: a value, a dtype, a shape, a key, the frame numbers or fps."""
    op = rng.randrange(9)
    keys = sorted(arrays)
    key = rng.choice(keys) if keys else "mhr_model_params"
    a = arrays.get(key)
    if op <= 2 and a is not None and a.size and a.dtype.kind == "f":   # hostile numbers at random places
        a = a.astype(np.float64 if rng.random() < 0.5 else a.dtype)
        flat = a.reshape(-1)
        with np.errstate(over="ignore"):   # 1e300 into float32 is inf: hostile too
            for _ in range(rng.choice((1, 1, 3, flat.size))):
                flat[rng.randrange(flat.size)] = rng.choice(_HOSTILE_NUMBERS)
        arrays[key] = a
    elif op == 3 and a is not None:                                        # another dtype
        kind = rng.choice(("<U8", "|S8", "|b1", "<c16", "<f2", "|i1", "<u8", ">f8", "<i8", "<m8"))
        try:
            arrays[key] = a.astype(kind)
        except (TypeError, ValueError, OverflowError):
            arrays[key] = np.zeros(a.shape, kind)
    elif op == 4 and a is not None:                                        # another shape
        shapes = [a.shape[:-1], a.shape + (1,), a.shape[::-1], (0,) + a.shape[1:], (1,) * (a.ndim + 2),
                  a.shape[:-1] + (a.shape[-1] + 1,) if a.ndim else (2,), ()]
        arrays[key] = np.zeros(rng.choice(shapes), a.dtype)
    elif op == 5:                                                          # a key gone, or one more
        if rng.random() < 0.5 and keys:
            del arrays[key]
        else:
            arrays[rng.choice(("pred_vertices", "frame", "fps", "person", "images"))] = np.zeros((2, 3))
    elif op in (6, 7):                                                     # the frame numbers
        F = next((v.shape[0] for v in arrays.values() if v.ndim >= 2), 1)
        pick = rng.randrange(6)
        if pick == 0:
            arrays["frame"] = np.array([rng.choice(_HOSTILE_FRAMES) for _ in range(F)], np.int64)
        elif pick == 1:
            arrays["frame"] = np.full(F, rng.choice(_HOSTILE_FRAMES), np.int64)            # duplicates
        elif pick == 2:
            arrays["frame"] = np.array([rng.choice((0.5, np.inf, np.nan, 1e300, 2.0)) for _ in range(F)])
        elif pick == 3:
            arrays["frame"] = np.array([str(i) for i in range(F)])
        elif pick == 4:
            arrays["frame"] = np.array([2 ** 64 - 1] * F, np.uint64)
        else:
            arrays["frame"] = np.arange(rng.choice((0, 1, F + 1, 3 * F))) * rng.choice((1, 10 ** 5, 10 ** 9))
    else:                                                                  # the frame rate
        arrays["fps"] = rng.choice((np.array(1e308), np.array(1e-300), np.array(0.0), np.array(-30.0),
                                    np.array(np.nan), np.array(np.inf), np.array("30"), np.array([30.0, 60.0]),
                                    np.zeros(0), np.array(True), np.array(1000.0), np.array(1e-3), np.array(2 ** 63)))


def _frame_name(rng: random.Random, k: int, hostile: bool) -> str:
    if not hostile:
        return rng.choice(("frame_{:04d}.npz", "img{:06d}.npz", "shot3_{:05d}.npz")).format(k)
    number = rng.choice((k, k, 0, 10 ** 6 + k, 10 ** 9 + k, 10 ** 11, 10 ** 12 + k))
    digits = str(number).zfill(4) if rng.random() < 0.8 else rng.choice(("9" * 30, "0" * 40 + "1", "1" * 13))
    name = rng.choice(("frame_{}", "img{}", "{}", "shot3_{}", "frame_{}_subj01", "frame_{}_person2",
                       "track{}", "cover", "frame_{}_id" + "9" * 20)).format(digits)
    return name + rng.choice((".npz",) * 8 + (".NPZ", ".npz.bak"))


def _make_animate(rng: random.Random, s: dict[str, Any]) -> tuple[bytes, str]:
    from mhr_cli.files import npz_bytes

    r = rng.random()
    if r < 0.1:                                     # byte-level: the zip and its members
        return mutate_bytes(rng.choice(s["bytes"]), rng, other=rng.choice(s["bytes"])), ".npz"
    if r < 0.45:                                    # one stacked file, edited
        arrays = {k: np.array(v) for k, v in s["stacked" if rng.random() < 0.7 else "people"].items()}
        for _ in range(rng.randint(1, 3)):
            _hostile_value(rng, arrays)
        return npz_bytes(arrays), ".npz"
    members = []                                    # a folder of per-frame files, some edited, hostile names
    hostile_names = rng.random() < 0.25
    for k in range(rng.randint(1, 6)):
        base = s["two"] if rng.random() < 0.1 else s["frames"][k % len(s["frames"])]
        arrays = {key: np.array(v) for key, v in base.items()}
        if rng.random() < 0.3:
            for _ in range(rng.randint(1, 2)):
                _hostile_value(rng, arrays)
        data = npz_bytes(arrays)
        if rng.random() < 0.05:
            data = mutate_bytes(data, rng)
        name = _frame_name(rng, k, hostile_names and rng.random() < 0.5)
        if all(name != m[0] for m in members):
            members.append((name, data, zipfile.ZIP_STORED))
    return zip_bytes(members), _FRAME_FOLDER


def _read_animate(path: Path, ctx: Any) -> None:
    import shutil

    from mhr_cli.motion.frames import read_observations

    data = path.read_bytes()
    choice = hashlib.sha1(data).digest()[0]
    who = {"person": 0} if choice < 40 else {"track": 1} if choice < 80 else {}
    if not path.name.endswith(_FRAME_FOLDER):
        read_observations(path, 204, **who)
        return
    folder = path.with_name(path.name[: -len(_FRAME_FOLDER)] + ".d")
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    with zipfile.ZipFile(path) as z:   # the harness's own container (names kept, paths dropped)
        for info in z.infolist():
            name = os.path.basename(info.filename)
            if name and name not in (".", ".."):
                (folder / name).write_bytes(z.read(info))
    read_observations(folder, 204, **who)


# -- --scheduler addresses (pure parsing: never the network) ----------------------------------------------

_ADDRESSES = ("local:2", "local:1", "LOCAL:04", "tcp://127.0.0.1:8786", "127.0.0.1:8786", "localhost:8786",
              "tls://[::1]:8786", "ws://mhr-scheduler:8787/", "tcp://sched.example.org:8786", "banana", "local2",
              "local:²", "tcp://127.0.0.1", "wss://a-b.c:1")
_ADDRESS_PIECES = ("local", ":", "://", "tcp", "TLS", "ucx", "ftp", "[", "]", "::1", "127.0.0.1", "999.1.1.1",
                   "1.2.3", "-", ".", "/", "//", "0", "65535", "65536", "8786", "9" * 30, "1024", "1025", "0" * 9,
                   "\u00b2", "\uff12", "\u0662", "\u200b", "\u202e", "\x00", "\t", " ", "\n", "\ud800", "é", "%41",
                   "@", "?x=1", "#", "a" * 64, "a." * 130, "localhost", "LOCAL", "x" * 300, "\\", "'", '"')
_CANONICAL = re.compile(r"local:[1-9]\d{0,3}|(tcp|tls|ws|wss|ucx)://(\[[0-9A-Fa-f:.]+(%[!-~]+)?\]|[A-Za-z0-9.-]+):[1-9]\d{0,4}")


# (plausible, hostile) pieces of an address
_PROTOCOL_PARTS = (("", "tcp://", "tls://", "ws://", "wss://", "ucx://", "TCP://"),
                   ("ftp://", "://", "local:", "tcp:/", "tcp:", "tcp:///", "http://"))
_HOST_PARTS = (("127.0.0.1", "localhost", "[::1]", "[fe80::1%eth0]", "sched.example.org", "a-b.c", "mhr-sched",
                "a" * 63, "a." * 126 + "a", "xn--bcher-kva.example", "10.0.0.255", "LOCAL", "local"),
               ("999.1.1.1", "1.2.3", "-a", "a-", "a..b", "a" * 64, "a." * 127 + "a", "[zz]", "", "::1", "1.2.3.4.",
                "_srv", "[::1", "::1]", "[]", "[1.2.3.4]", "a@b", "a/b"))
_PORT_PARTS = (("8786", "1", "65535", "08786", "80"),
               ("0", "65536", "000001", "9" * 30, "", "x", "-1", "+80", "8786 ", "0x50", "1e3", "٢"))


def _pick(rng: random.Random, parts: tuple[tuple[str, ...], tuple[str, ...]]) -> str:
    return rng.choice(parts[0] if rng.random() < 0.75 else parts[1])


def _make_scheduler(rng: random.Random, s: Any) -> tuple[bytes, str]:
    r = rng.random()
    base = rng.choice(_ADDRESSES)
    if r < 0.2:
        text = mutate_text(base, rng, rounds=rng.randint(1, 3))
    elif r < 0.3:
        return mutate_bytes(base.encode(), rng, rounds=rng.randint(1, 4)), ".txt"
    elif r < 0.75:   # protocol, host, port: mostly plausible pieces, sometimes a hostile one inside
        text = _pick(rng, _PROTOCOL_PARTS) + _pick(rng, _HOST_PARTS)
        if rng.random() < 0.95:
            text += ":" + _pick(rng, _PORT_PARTS)
        text += rng.choice(("",) * 12 + ("/", "//", "?x=1", "#", "@", ":"))
        if rng.random() < 0.1:
            k = rng.randrange(len(text) + 1)
            text = text[:k] + rng.choice(_ADDRESS_PIECES) + text[k:]
        if rng.random() < 0.1:
            text = rng.choice((" ", "\t", "\n", "\u3000")) + text + rng.choice(("", " ", "\n"))
    elif r < 0.9:
        text = "".join(rng.choice(_ADDRESS_PIECES) for _ in range(rng.randint(1, 8)))
    else:
        text = "".join(chr(rng.choice((rng.randrange(32, 127), rng.randrange(0, 0x110000))))
                       for _ in range(rng.choice((0, 1, 5, 20, 100, 5000))))
    return text.encode("utf-8", "surrogatepass"), ".txt"


class _NoNetwork:
    """Any socket use while parsing an address is a failure (AssertionError, not an MhrError)."""

    NAMES = ("getaddrinfo", "gethostbyname", "gethostbyname_ex", "create_connection")

    def __enter__(self) -> None:
        import socket

        def refuse(*a: Any, **k: Any) -> None:
            raise AssertionError("parsing a scheduler address touched the network")

        self.saved = [(socket, n, getattr(socket, n)) for n in self.NAMES] + \
            [(socket.socket, n, getattr(socket.socket, n)) for n in ("connect", "connect_ex")]
        for owner, name, _ in self.saved:
            setattr(owner, name, refuse)

    def __exit__(self, *exc: Any) -> None:
        for owner, name, value in self.saved:
            setattr(owner, name, value)


def _read_scheduler(path: Path, ctx: Any) -> None:
    """``parse_scheduler`` returns a canonical address (parsed again to itself; ``engine_for`` takes
    it) or raises ValueError with one printable line; anything else, or a socket call, fails."""
    from mhr_cli.distributed.address import parse_scheduler
    from mhr_cli.distributed.engine import engine_for
    from mhr_cli.errors import UsageError

    text = path.read_bytes().decode("utf-8", "surrogateescape")
    with _NoNetwork():
        try:
            canonical = parse_scheduler(text)
        except ValueError as e:
            message = str(e)
            if not message.isprintable() or len(message) > 300:
                raise AssertionError(f"message not one printable line: {message[:200]!r}") from None
            try:
                engine_for(scheduler=text)
            except UsageError:
                pass
            else:
                raise AssertionError(f"engine_for took {text[:80]!r}, which parse_scheduler refuses") from None
            raise UsageError(message) from None
        if not _CANONICAL.fullmatch(canonical) or parse_scheduler(canonical) != canonical:
            raise AssertionError(f"{text[:80]!r} → {canonical!r} is not a canonical address")
        if engine_for(scheduler=text).address != canonical:
            raise AssertionError(f"engine_for({text[:80]!r}) is not {canonical!r}")


# -- environment variables with numbers ($MHR_SCHEDULER_TIMEOUT, $MHR_PROGRESS_INTERVAL, $MHR_EVAL_THREADS) --

_SECONDS = ("10", "2.5", "0", "-1", "3600", "3600.0001", "1e308", "1e-320", "nan", "NaN", "inf", "-inf", "", " ",
            "0x10", "1_0", "٢", "1e", "10s", "\x00", "9" * 400, "+5", " 5 ", "1,5")


def _make_seconds(rng: random.Random, s: Any) -> tuple[bytes, str]:
    if rng.random() < 0.5:
        text = rng.choice(_SECONDS)
    elif rng.random() < 0.7:
        text = mutate_text(rng.choice(_SECONDS[:3]), rng, rounds=rng.randint(1, 3))
    else:
        text = "".join(rng.choice(_SECONDS) for _ in range(rng.randint(1, 4)))
    return text.encode("utf-8", "surrogatepass"), ".txt"


def _with_variable(name: str, text: str, read: Any) -> Any:
    """``read()`` with the environment variable ``name`` set to ``text`` (restored afterwards)."""
    saved = os.environ.get(name)
    try:
        os.environ[name] = text.replace("\x00", "")   # the environment holds no NUL
        return read()
    finally:
        if saved is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = saved


def _read_seconds(path: Path, ctx: Any) -> None:
    """``parse_timeout`` gives seconds in (0, 3600] or ValueError with one printable line;
    ``progress_interval`` gives finite seconds > 0 and ``evaluation_threads`` a count in 1..8 whatever
    the variable holds."""
    import math

    from mhr_cli.cli.shared import PROGRESS_VARIABLE, progress_interval
    from mhr_cli.distributed.address import parse_timeout
    from mhr_cli.errors import UsageError
    from mhr_cli.threads import EVAL_THREADS_VARIABLE, MAX_EVAL_THREADS, evaluation_threads

    text = path.read_bytes().decode("utf-8", "surrogateescape")
    interval = _with_variable(PROGRESS_VARIABLE, text, progress_interval)
    if not (math.isfinite(interval) and interval > 0):
        raise AssertionError(f"progress interval {interval!r} from {text[:40]!r}")
    threads = _with_variable(EVAL_THREADS_VARIABLE, text, evaluation_threads)
    if not (isinstance(threads, int) and 1 <= threads <= MAX_EVAL_THREADS):
        raise AssertionError(f"evaluation threads {threads!r} from {text[:40]!r}")
    try:
        seconds = parse_timeout(text)
    except ValueError as e:
        if not str(e).isprintable() or len(str(e)) > 300:
            raise AssertionError(f"message not one printable line: {str(e)[:200]!r}") from None
        raise UsageError(str(e)) from None
    if not (0 < seconds <= 3600):
        raise AssertionError(f"timeout {seconds!r} from {text[:40]!r}")


# -- camera trajectories (mhr animate --camera) ------------------------------------------------------

_TUM = ("# timestamp tx ty tz qx qy qz qw\n0.000000 0.1 -0.2 0.3 0 0 0 1\n0.033333 0.12 -0.2 0.31 0.01 0 0 0.99995\n"
        "0.066667 0.14 -0.21 0.32 0.02 0.01 0 0.9997\n")
_COLMAP = ("# Image list with two lines of data per image:\n1 1 0 0 0 0.1 0.2 0.3 1 frame_0000.jpg\n1.5 2.5 -1 3 4 7\n"
           "2 0.99995 0.01 0 0 0.1 0.2 0.31 1 frame_0001.jpg\n\n")


def _make_camera(rng: random.Random, s: Any) -> tuple[bytes, str]:
    r = rng.random()
    if r < 0.3:
        base = _TUM if rng.random() < 0.5 else _COLMAP
        name = ".tum.txt" if base is _TUM else ".images.txt"
        data = mutate_text(base, rng).encode("utf-8", "surrogatepass") if rng.random() < 0.6 else \
            mutate_bytes(base.encode(), rng)
        return data, name
    if r < 0.45:  # well-formed lines with hostile numbers and counts
        vals = ("0", "1", "-1", "nan", "inf", "1e308", "-0", "1e-320", "0x10", "", "1,2", "9" * 400)
        lines = [" ".join(rng.choice(vals) for _ in range(rng.choice((7, 8, 9, 10, 11)))) +
                 (" frame_%d.jpg" % rng.randrange(5) if rng.random() < 0.5 else "") for _ in range(rng.randint(0, 6))]
        return "\n".join(lines).encode(), rng.choice((".tum.txt", ".images.txt"))
    if r < 0.5:
        return b"0 " * rng.choice((100, 100_000)) + b"\n", rng.choice((".tum.txt", ".images.txt"))
    F = rng.choice((0, 1, 3))
    return npz_from(rng, {"poses": (F, 4, 4), "timestamps": (F,), "frame": (F,), "other": (F, 4, 4)}), ".npz"


def _read_camera(path: Path, ctx: Any) -> None:
    from mhr_cli.motion.camera import read_trajectory

    traj = read_trajectory(path)      # a name ending in images.txt is COLMAP's, any other text TUM
    traj.at(np.arange(4), 30.0)


# -- the import cache -------------------------------------------------------------------------------

def _make_cache(rng: random.Random, s: Any) -> tuple[bytes, str]:
    from mhr_cli.files import npz_bytes

    good = npz_bytes({"vertices": np.arange(12.0).reshape(4, 3), "names": np.array(["a", "b"])})
    r = rng.random()
    if r < 0.3:
        return good[:rng.randrange(len(good))], ".npz"  # a truncated entry (full disk, killed writer)
    if r < 0.7:
        return mutate_bytes(good, rng), ".npz"
    return npz_from(rng, {"vertices": (4, 3), "names": (2,)}), ".npz"


def _read_cache(path: Path, ctx: Any) -> None:
    """A cache entry is only an optimisation: whatever its bytes, the lookup returns (never raises)."""
    from mhr_cli import cache

    os.environ["MHR_CACHE_DIR"] = str(path.parent)
    key = path.stem
    built = {"vertices": np.zeros((4, 3))}
    try:
        out = cache.cached_arrays(key, lambda: built)
    except Exception as e:  # noqa: BLE001 - even an MhrError is a failure here
        raise AssertionError(f"cache lookup raised {type(e).__name__}: {e}") from None
    if not isinstance(out, dict):
        raise AssertionError("cache lookup returned no arrays")


# -- meshes and mappings ---------------------------------------------------------------------------

_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\nf 1 2 4\nf 2 3 4\n"


_PLY_HEADER = ("ply\nformat {fmt} 1.0\ncomment MHR\nelement vertex 4\nproperty float x\nproperty float y\n"
               "property float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement face 3\n"
               "property list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n")


def _ply_bytes(ascii_: bool) -> bytes:
    """A tetrahedron as `mhr export` writes a PLY (MHR's vertices, per-face texcoord lists)."""
    v = np.hstack([np.eye(4, 3), np.tile([0.0, 1.0, 0.0], (4, 1))]).astype("<f4")
    f = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3]])
    uv = np.linspace(0, 1, 18).reshape(3, 6)
    if ascii_:
        body = "".join(" ".join(f"{x:g}" for x in row) + "\n" for row in v)
        body += "".join(f"3 {a} {b} {c} 6 " + " ".join(f"{x:g}" for x in t) + "\n" for (a, b, c), t in zip(f, uv))
        return (_PLY_HEADER.format(fmt="ascii") + body).encode()
    rec = np.zeros(3, np.dtype([("n", "u1"), ("i", "<i4", (3,)), ("m", "u1"), ("t", "<f4", (6,))]))
    rec["n"], rec["i"], rec["m"], rec["t"] = 3, f, 6, uv
    return _PLY_HEADER.format(fmt="binary_little_endian").encode() + v.tobytes() + rec.tobytes()


def _make_mesh(rng: random.Random, s: Any) -> tuple[bytes, str]:
    r = rng.random()
    target = rng.random() < 0.4   # read as fit targets (load_targets) rather than as a mesh
    if r < 0.35:
        data = mutate_text(_OBJ, rng).encode("utf-8", "surrogatepass") if rng.random() < 0.6 else \
            mutate_bytes(_OBJ.encode(), rng)
        return data, ".targets.obj" if target else ".obj"
    if r < 0.5:
        ascii_ = rng.random() < 0.4
        good = _ply_bytes(ascii_)
        data = (mutate_text(good.decode(), rng).encode("utf-8", "surrogatepass") if ascii_ and rng.random() < 0.6
                else mutate_bytes(good, rng))
        return data, ".targets.ply" if target else ".ply"
    if r < 0.6:
        return npz_from(rng, {"vertices": (4, 3), "faces": (2, 3), "v_template": (4, 3)}), ".npz"
    if r < 0.7:  # fit targets and vertex weights (.npy)
        shape = rng.choice(((4, 3), (2, 4, 3), (4,), (0, 4, 3), (3,), ()))
        return (hostile_array(rng, shape) if rng.random() < 0.7 else mutate_bytes(npy_bytes(np.zeros(shape)), rng)), \
            rng.choice((".targets.npy", ".weights.npy"))
    return npz_from(rng, {"triangle_ids": (5,), "baryc_coords": (5, 3)}), ".mapping.npz"


def _read_mesh(path: Path, ctx: Any) -> None:
    from mhr_cli.formats.mapping import load_mapping
    from mhr_cli.formats.mesh import read_mesh

    from mhr_cli.fit.targets import load_targets, load_weights

    if path.name.endswith(".mapping.npz"):
        load_mapping(path)
    elif path.name.endswith((".targets.npy", ".targets.obj", ".targets.ply")):
        load_targets(path, 4, 1)
    elif path.name.endswith(".weights.npy"):
        load_weights(path, 4)
    else:
        read_mesh(path, need_faces=True)


READERS: dict[str, Reader] = {r.name: r for r in (
    Reader("fbx", _fbx_seeds, _make_fbx, _read_fbx),
    Reader("model", _model_seeds, _make_model, _read_model, context=lambda: _model_seeds()["joints"]),
    Reader("params", lambda: None, _make_params, _read_params),
    Reader("manifest", lambda: None, _make_manifest, _read_manifest),
    Reader("smpl", _smpl_seeds, _make_smpl, _read_smpl),
    Reader("motion", lambda: None, _make_motion, _read_motion, context=_motion_model),
    Reader("frames", _frames_seeds, _make_frames, _read_frames),
    Reader("animate", _animate_seeds, _make_animate, _read_animate),
    Reader("scheduler", lambda: None, _make_scheduler, _read_scheduler),
    Reader("seconds", lambda: None, _make_seconds, _read_seconds),
    Reader("camera", lambda: None, _make_camera, _read_camera),
    Reader("cache", lambda: None, _make_cache, _read_cache),
    Reader("mesh", lambda: None, _make_mesh, _read_mesh),
    Reader("mapping", asset_targets.mapping_seeds, asset_targets.make_mapping, asset_targets.read_mapping,
           context=asset_targets.mapping_seeds),
    Reader("cache_entry", asset_targets.cache_entry_seeds, asset_targets.make_cache_entry,
           asset_targets.read_cache_entry, context=asset_targets.cache_entry_seeds),
    Reader("journal", batch_targets.journal_seeds, batch_targets.make_journal, batch_targets.read_journal_file,
           context=batch_targets.world),
    Reader("shards", batch_targets.shard_seeds, batch_targets.make_shards, batch_targets.read_shards,
           context=batch_targets.world),
)}
