"""SMPL-family model files as distributed: ``.npz`` (SMPL-X, SMPL+H from AMASS) or ``.pkl``.

The ``.pkl`` files were written with chumpy and scipy objects inside; they are read with a
restricted unpickler that turns chumpy ``Ch`` objects into their arrays and scipy sparse
matrices into dense arrays, and refuses every other import, so neither chumpy nor arbitrary
code is ever loaded.
"""
from __future__ import annotations

import io
import math
import pickle
import struct
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli import safeload
from mhr_cli.errors import InvalidAsset
from mhr_cli.files import read_npz
from mhr_cli.smpl.body import KINDS, NUM_HAND_JOINTS, SMPLX_SHAPE_SPACE, SmplModel

REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
# Everything model_from_arrays reads; other members (landmarks, object arrays) are never inflated.
USED = REQUIRED + ("hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr", "gender")
# Caps for a model file (the largest real one, SMPL-X, has 10,475 vertices and 400 shape directions:
# shapedirs ~100 MB as float64): each array, and each sparse matrix made dense.
MAX_PICKLE_BYTES = 1 << 30
MAX_ARRAY_BYTES = 512 << 20
_ALLOWED_CODECS = ("latin1", "latin-1", "iso-8859-1", "iso8859-1", "utf-8", "utf8", "ascii")


class _Refused(pickle.UnpicklingError):
    """The pickle asked for something a model file never contains."""


class _Stand:
    """Placeholder for a chumpy/scipy object: keeps its pickled state, runs none of its code."""

    module = ""
    name = ""

    def __init__(self, *args: Any) -> None:
        self.args = args
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state


def _stand_class(module: str, name: str) -> type:
    return type(f"Stand_{name}", (_Stand,), {"module": module, "name": name})


class _NdarrayToken:
    """Stands for ``numpy.ndarray`` in a pickle: passed to ``_reconstruct``, refuses to be called."""

    def __call__(self, *args: Any) -> Any:
        raise _Refused("refusing to call numpy.ndarray directly")


_NDARRAY = _NdarrayToken()
_CONTAINERS = {"set": set, "frozenset": frozenset, "list": list, "dict": dict, "tuple": tuple}


def _container(name: str) -> Any:
    """A builtin container built only from another container the pickle holds (never from an
    array or a number, which would multiply memory)."""
    kind = _CONTAINERS[name]

    def build(items: Any = ()) -> Any:
        if not isinstance(items, (list, tuple, set, frozenset, dict)):
            raise _Refused(f"refusing {name}() of a {type(items).__name__}")
        return kind(items)

    return build


def _ndarray_reconstruct(subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
    """numpy's ``_reconstruct`` for plain ndarrays only, refusing a declared shape past the cap
    (the data comes with ``__setstate__``, which numpy checks against the shape)."""
    if subtype is not _NDARRAY:
        raise _Refused(f"refusing to reconstruct {type(subtype).__name__}")
    dims = shape if isinstance(shape, tuple) else (shape,)
    if not all(isinstance(d, int) and 0 <= d for d in dims) or len(dims) > 32:
        raise _Refused(f"invalid array shape {safeload.clip(shape, 60)}")
    from numpy._core import multiarray

    return multiarray._reconstruct(np.ndarray, (0,), dtype)


def _dtype(obj: Any, align: bool = False, copy: bool = False) -> np.dtype:
    """``numpy.dtype`` for plain number, boolean and string types only (no objects or records)."""
    try:
        dt = np.dtype(obj)
    except (TypeError, ValueError):
        raise _Refused(f"invalid dtype {safeload.clip(obj, 40)}") from None
    if dt.kind not in "biufSU" or dt.fields is not None or dt.subdtype is not None:
        raise _Refused(f"refusing dtype {safeload.clip(dt, 40)}")
    return dt


def _encode(obj: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes: text codecs only (no zlib/bz2 bombs)."""
    if not isinstance(obj, str) or str(encoding).lower() not in _ALLOWED_CODECS:
        raise _Refused(f"refusing codec {safeload.clip(encoding, 40)}")
    import codecs

    return codecs.encode(obj, encoding, errors)


def _frombuffer(buf: Any, dtype: Any, shape: Any, order: str) -> np.ndarray:
    """numpy's ``_frombuffer`` (protocol 5 arrays): a plain dtype and a shape matching the buffer."""
    dt = _dtype(dtype)
    if not isinstance(buf, (bytes, bytearray)) or not isinstance(shape, tuple):
        raise _Refused("invalid pickled array buffer")
    if math.prod(shape) * dt.itemsize != len(buf):
        raise _Refused(f"array buffer of {len(buf)} bytes does not fit shape {safeload.clip(shape, 60)}")
    from numpy._core import numeric

    return numeric._frombuffer(buf, dt, shape, order)


def _scalar(dtype: Any, data: Any = None) -> Any:
    """numpy's ``scalar`` for plain dtypes, from exactly ``itemsize`` bytes."""
    dt = _dtype(dtype)
    if isinstance(data, str):
        data = data.encode("latin1")
    if not isinstance(data, bytes) or len(data) != dt.itemsize:
        raise _Refused("invalid pickled numpy scalar")
    return np.frombuffer(data, dt)[0]


def _reconstructor(cls: type, base: type, state: Any) -> Any:
    """``copyreg._reconstructor`` restricted to our stand-ins (old pickle protocols use it)."""
    if not (isinstance(cls, type) and issubclass(cls, _Stand)) or base is not object:
        raise _Refused(f"refusing to reconstruct {cls!r}")
    return cls()


class _SafeUnpickler(pickle._Unpickler):  # noqa: SLF001
    """Allows numpy arrays, a few builtins, chumpy ``Ch`` and scipy sparse matrices (as stand-ins)."""

    # The pure-Python unpickler, not the C one: the C unpickler sizes its memo table by the largest
    # index a PUT opcode names, so 8 bytes (LONG_BINPUT 0x7fffffff) make it allocate and clear 16 GB.
    # This one keeps the memo in a dict; model pickles hold few, large objects, so it is as fast.

    def find_class(self, module: str, name: str) -> Any:
        # Only what the distributed SMPL-family pickles need (numpy arrays and dtypes, chumpy Ch,
        # scipy sparse, copy_reg, codecs for bytes); each callable is a checked wrapper, so a tiny
        # pickle cannot allocate gigabytes (bytearray(3e9)) or inflate data (zlib codecs).
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name == "_reconstruct":
            return _ndarray_reconstruct
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name == "scalar":
            return _scalar
        if module == "numpy" and name == "ndarray":
            return _NDARRAY  # only ever an argument of _reconstruct, never called
        if module == "numpy" and name == "dtype":
            return _dtype
        if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
            return _frombuffer
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return _reconstructor
        if module in ("__builtin__", "builtins") and name == "object":
            return object
        if module in ("__builtin__", "builtins") and name in _CONTAINERS:
            return _container(name)
        if module == "_codecs" and name == "encode":
            return _encode
        if module.split(".")[0] == "chumpy" or (module.startswith("scipy.sparse")
                                                 and name.lstrip("_") in ("csc_matrix", "csr_matrix", "coo_matrix")):
            return _stand_class(module, name)
        raise _Refused(f"the pickle wants to import {module}.{name}, which a model file never needs")


def _plain(value: Any, key: str, path: Path) -> Any:
    """Turn stand-ins into arrays: chumpy ``Ch`` → its ``x``; scipy sparse → dense."""
    if not isinstance(value, _Stand):
        return value
    st = value.state if isinstance(value.state, dict) else {}
    if value.module.split(".")[0] == "chumpy":
        if "x" in st and not isinstance(st["x"], _Stand):
            return np.asarray(st["x"])
        raise InvalidAsset(f"{path}: {key} is a derived chumpy expression ({value.module}.{value.name}); "
                           "only plain chumpy arrays can be read without chumpy")
    try:
        return _dense_sparse(value.name.lstrip("_")[:3], st)
    except (KeyError, TypeError, ValueError, OverflowError) as e:
        raise InvalidAsset(f"{path}: {key} is a malformed sparse matrix ({safeload.clip(e)})") from None


def _index_array(a: Any, what: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1 or a.dtype.kind not in "iu":
        raise ValueError(f"{what} must be a 1-D integer array")
    return a.astype(np.int64)


def _dense_sparse(fmt: str, st: dict) -> np.ndarray:
    """A pickled scipy sparse matrix's state → dense array, every index array validated first
    (scipy trusts them: out-of-range or negative indices make ``todense`` write out of bounds)."""
    shape = st.get("_shape", st.get("shape"))
    if not isinstance(shape, tuple) or len(shape) != 2 or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise ValueError(f"shape {safeload.clip(shape, 60)} is not two non-negative integers")
    rows, cols = shape
    if rows * cols * 8 > MAX_ARRAY_BYTES:
        raise ValueError(f"shape {shape} is over the {MAX_ARRAY_BYTES >> 20} MiB limit when dense")
    data = np.asarray(st["data"])
    if data.ndim != 1 or data.dtype.kind not in "biuf":
        raise ValueError("data must be a 1-D numeric array")
    if fmt == "coo":
        r, c = _index_array(st["row"], "row"), _index_array(st["col"], "col")
        if not (len(r) == len(c) == len(data)):
            raise ValueError("row, col and data differ in length")
        if len(r) and (r.min() < 0 or r.max() >= rows or c.min() < 0 or c.max() >= cols):
            raise ValueError(f"row/col indices out of range for shape {shape}")
        out = np.zeros(shape, np.float64)
        np.add.at(out, (r, c), data.astype(np.float64))
        return out
    if fmt not in ("csc", "csr"):
        raise ValueError(f"unknown sparse format {fmt}")
    major, minor = (cols, rows) if fmt == "csc" else (rows, cols)
    indices, indptr = _index_array(st["indices"], "indices"), _index_array(st["indptr"], "indptr")
    if len(indptr) != major + 1 or indptr[0] != 0 or indptr[-1] != len(indices) or np.any(np.diff(indptr) < 0):
        raise ValueError(f"indptr must be {major + 1} non-decreasing offsets from 0 to {len(indices)}")
    if len(data) != len(indices):
        raise ValueError("indices and data differ in length")
    if len(indices) and (indices.min() < 0 or indices.max() >= minor):
        raise ValueError(f"indices out of range for shape {shape}")
    out = np.zeros((major, minor), np.float64)
    np.add.at(out, (np.repeat(np.arange(major), np.diff(indptr)), indices), data.astype(np.float64))
    return out.T.copy() if fmt == "csc" else out


def read_pickle_arrays(path: str | Path) -> dict[str, Any]:
    """A model ``.pkl`` as a dict of plain numpy arrays (and strings), never importing chumpy."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_PICKLE_BYTES:
            raise InvalidAsset(f"{p}: {p.stat().st_size} bytes is over the {MAX_PICKLE_BYTES >> 20} MiB limit of a model pickle")
        data = p.read_bytes()
    except OSError as e:
        raise InvalidAsset(f"{p}: cannot read ({e.strerror})") from None
    try:
        obj = _SafeUnpickler(io.BytesIO(data), encoding="latin1").load()
    except _Refused as e:
        raise InvalidAsset(f"{p}: not a safe SMPL model pickle ({e})") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError, MemoryError,
            UnicodeError, OverflowError, RecursionError, struct.error, ImportError, LookupError) as e:
        raise InvalidAsset(f"{p}: truncated or corrupted pickle ({type(e).__name__}: {safeload.clip(e)})") from None
    if not isinstance(obj, dict):
        raise InvalidAsset(f"{p}: the pickle holds a {type(obj).__name__}, expected a dict of model arrays")
    bad = next((k for k in obj if not isinstance(k, str)), None)
    if bad is not None:  # a nested key would make even str() recurse without bound
        raise InvalidAsset(f"{p}: the pickle's dict has a {type(bad).__name__} key, expected names")
    return {k: _plain(v, safeload.clip(k, 60), p) for k, v in obj.items()}


def read_model_arrays(path: str | Path) -> dict[str, Any]:
    """Raw arrays of an SMPL-family model file (``.npz`` or ``.pkl``)."""
    p, suffix = safeload.existing_file(path, InvalidAsset, "SMPL model file")
    if suffix == ".pkl":
        return read_pickle_arrays(p)
    if suffix == ".npz":
        return read_npz(p, InvalidAsset, optional=USED, max_bytes=MAX_ARRAY_BYTES)
    raise InvalidAsset(f"{p}: unsupported SMPL model file type '{p.suffix}' (use the .npz or .pkl as distributed)")


def _array(raw: dict[str, Any], key: str, path: Path, ndim: int, dtype: type = np.float64) -> np.ndarray:
    if key not in raw:
        raise InvalidAsset(f"{path}: missing '{key}' (an SMPL-family model needs {', '.join(REQUIRED)})")
    try:
        a = np.asarray(raw[key], dtype=dtype)
    except (TypeError, ValueError):
        raise InvalidAsset(f"{path}: '{key}' is not a numeric array") from None
    if a.ndim != ndim:
        raise InvalidAsset(f"{path}: '{key}' has shape {a.shape}, expected {ndim} dimensions")
    if dtype is np.float64 and not np.all(np.isfinite(a)):
        raise InvalidAsset(f"{path}: '{key}' has non-finite values")
    return a


def model_from_arrays(raw: dict[str, Any], path: str | Path = "<model>", gender: str | None = None) -> SmplModel:
    """Validate raw arrays (as in the distributed files) into an :class:`SmplModel`."""
    p = Path(path)
    v = _array(raw, "v_template", p, 2)
    V = v.shape[0]
    if v.shape[1] != 3 or V == 0:
        raise InvalidAsset(f"{p}: 'v_template' has shape {v.shape}, expected (V, 3)")
    w = _array(raw, "weights", p, 2)
    if w.shape[0] != V:
        raise InvalidAsset(f"{p}: 'weights' has shape {w.shape}, expected ({V}, J)")
    J = w.shape[1]
    if J not in KINDS:
        raise InvalidAsset(f"{p}: {J} joints; supported are SMPL (24), SMPL+H (52) and SMPL-X (55)")
    kind = KINDS[J]
    kt = _array(raw, "kintree_table", p, 2, np.int64)
    if kt.shape != (2, J):
        raise InvalidAsset(f"{p}: 'kintree_table' has shape {kt.shape}, expected (2, {J})")
    parents = kt[0].copy()
    parents[0] = -1
    if np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, J)):
        raise InvalidAsset(f"{p}: 'kintree_table' parents must precede their children")
    sd = _array(raw, "shapedirs", p, 3)
    if sd.shape[:2] != (V, 3):
        raise InvalidAsset(f"{p}: 'shapedirs' has shape {sd.shape}, expected ({V}, 3, B)")
    pd = _array(raw, "posedirs", p, 3)
    if pd.shape != (V, 3, 9 * (J - 1)):
        raise InvalidAsset(f"{p}: 'posedirs' has shape {pd.shape}, expected ({V}, 3, {9 * (J - 1)})")
    jr = _array(raw, "J_regressor", p, 2)
    if jr.shape != (J, V):
        raise InvalidAsset(f"{p}: 'J_regressor' has shape {jr.shape}, expected ({J}, {V})")
    f = _array(raw, "f", p, 2, np.int64)
    if f.shape[1:] != (3,) or f.size == 0 or f.min() < 0 or f.max() >= V:
        raise InvalidAsset(f"{p}: 'f' must be (T, 3) vertex indices below {V}")
    exprdirs = None
    if kind == "smplx":
        split = SMPLX_SHAPE_SPACE if sd.shape[2] > SMPLX_SHAPE_SPACE else min(10, sd.shape[2])
        exprdirs = sd[:, :, split:] if sd.shape[2] > split else None
        sd = sd[:, :, :split]
    hc = hm = None
    if kind != "smpl":
        parts = []
        for key in ("hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr"):
            nd = 2 if "components" in key else 1
            parts.append(_array(raw, key, p, nd) if key in raw else None)
        if all(x is not None for x in parts):
            for key, a in zip(("hands_componentsl", "hands_componentsr"), parts[:2]):
                if a.shape[1] != 3 * NUM_HAND_JOINTS:
                    raise InvalidAsset(f"{p}: '{key}' has shape {a.shape}, expected (n, 45)")
            for key, a in zip(("hands_meanl", "hands_meanr"), parts[2:]):
                if a.shape != (3 * NUM_HAND_JOINTS,):
                    raise InvalidAsset(f"{p}: '{key}' has shape {a.shape}, expected (45,)")
            hc, hm = (parts[0], parts[1]), (parts[2], parts[3])
        elif any(x is not None for x in parts):
            raise InvalidAsset(f"{p}: incomplete hand PCA (needs hands_componentsl/r and hands_meanl/r)")
    g = gender or _gender_from(raw, p)
    return SmplModel(kind, v, sd, pd.reshape(V * 3, -1).T.copy(), jr, w, parents, f, exprdirs, hc, hm, g, str(p))


def _gender_from(raw: dict[str, Any], path: Path) -> str:
    """The file's ``gender`` field, else the gender in its name (SMPLX_FEMALE.npz …), else neutral."""
    if "gender" in raw:
        try:
            g = np.asarray(raw["gender"]).reshape(-1)[0]
            g = (g.decode() if isinstance(g, bytes) else str(g)).lower()
            if g in ("male", "female", "neutral"):
                return g
        except (IndexError, TypeError, ValueError, UnicodeDecodeError):
            pass
    name = path.name.lower()
    for g in ("female", "male", "neutral"):
        if g in name:
            return g
    return "neutral"


def load_smpl_model(path: str | Path, gender: str | None = None) -> SmplModel:
    """Read an SMPL, SMPL+H or SMPL-X model file (``.npz``/``.pkl``, any gender)."""
    return model_from_arrays(read_model_arrays(path), path, gender)
