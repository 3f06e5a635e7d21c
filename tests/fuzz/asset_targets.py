"""Fuzzed asset inputs: the meshes ``mhr mapping build`` reads, and import cache entries.

**mapping**: OBJ (mostly), PLY and ``.npz`` meshes, byte and text mutations of a small closed mesh
(the embedded model's LOD6 surface) and structure-aware ones: hostile coordinates (1e300, NaN,
1e-320, hex, 5000 digits), faces of 0 to 300 corners or one line of 100,000 characters, indices
out of range, relative, 30 digits or with ``/`` parts, degenerate meshes (one point, a line,
duplicated faces), CR line ends, NUL bytes. The reader reads the file as ``mhr mapping build``
does, then maps the embedded LOD6 onto it and it onto LOD6; it passes when reading raises the
project's one-line error, or the mappings name triangles in range with finite weights and
distances.

**cache_entry**: hostile variants of the two entries the embedded LOD6 leaves in the import
cache (its rig and its correctives): arrays swapped for other shapes, types, out-of-range
indices, NaN/inf/1e300, missing or extra members, truncated or mutated bytes, lying ``.npy``
headers. The reader looks the entry up through the cache's own loader with the checks
:func:`mhr_cli.assets.load_model` uses and then *uses* the arrays as the model does (the
skeleton's levels and bind pose, faces into vertices, skin indices into joints, blendshapes,
the sparse layers' products); it passes when the lookup never raises and the arrays it returns
are usable and finite (a poisoned entry must come back rebuilt).
"""
from __future__ import annotations

import io
import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tests.fuzz.mutate import mutate_bytes, mutate_text

_MEMO: dict[str, Any] = {}


def _lod6() -> Any:
    if "lod6" not in _MEMO:
        from mhr_cli.assets import load_model

        with tempfile.TemporaryDirectory() as d:
            old = os.environ.get("MHR_CACHE_DIR")
            os.environ["MHR_CACHE_DIR"] = d
            try:
                model = load_model(None, 6)
                from mhr_cli import safeload

                entries = {p.name.split("-")[0]: safeload.read_npz_arrays(p, ValueError, max_bytes=1 << 30)
                           for p in Path(d).glob("*.npz")}
            finally:
                if old is None:
                    os.environ.pop("MHR_CACHE_DIR", None)
                else:
                    os.environ["MHR_CACHE_DIR"] = old
        _MEMO["lod6"] = (model, entries)
    return _MEMO["lod6"]


# -- mapping meshes ---------------------------------------------------------------------------------

def _obj_text(v: np.ndarray, f: np.ndarray) -> str:
    return "".join(f"v {x:.6g} {y:.6g} {z:.6g}\n" for x, y, z in v) + "".join(
        f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)


def mapping_seeds() -> dict[str, Any]:
    model, _ = _lod6()
    v, f = model.mesh.vertices, model.faces
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    return {"lod6": _obj_text(v, f), "tet": _obj_text(tet, np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]])),
            "v": v, "f": f}


_COORDS = ("0", "1", "-1", "1e300", "-1e300", "nan", "inf", "-inf", "1e6", "1000001", "1e-320", "0x10", "1_0",
           "9" * 5000, "", "1,5", "-0", "3.4e38", "1e155", "1e160", "NaN", "+2")
_INDICES = ("1", "2", "3", "-1", "-2", "0", "-999", "4", "5", "9" * 30, "1/1", "1//1", "2/3/4", "/", "x", "1.5",
            "2147483648", "-2147483648", "99999999999", "\x00")


def _structured_obj(rng: random.Random) -> str:
    lines = []
    nv = rng.choice((0, 1, 2, 3, 4, 8, 30, 200))
    degenerate = rng.random() < 0.2
    for _ in range(nv):
        if rng.random() < 0.1:
            xyz = [rng.choice(_COORDS) for _ in range(rng.choice((2, 3, 3, 3, 4, 6)))]
        elif degenerate:
            xyz = ["1", "1", str(rng.choice((1, 1, 2)))]
        else:
            xyz = [repr(rng.uniform(-100, 100)) for _ in range(3)]
        lines.append("v " + " ".join(xyz))
        if rng.random() < 0.05:
            lines.append(rng.choice(("vt 0 0", "vn 0 0 1", "g x", "o y", "usemtl m", "s 1", "# " + "c" * 70_000,
                                     "l 1 2", "vp 1", "\x00", "v", "f")))
    for _ in range(rng.choice((0, 1, 2, 5, 20, 100))):
        r = rng.random()
        if r < 0.02:
            lines.append("f " + "1 2 3 " * rng.choice((20_000, 50)))
        elif r < 0.1:
            lines.append("f " + " ".join(rng.choice(_INDICES) for _ in range(rng.choice((0, 1, 2, 3, 4, 300)))))
        else:
            k = rng.choice((3, 3, 3, 4, 5, 8))
            lines.append("f " + " ".join(str(rng.randint(1, max(1, nv))) for _ in range(k)))
    sep = rng.choice(("\n", "\n", "\r\n", "\r"))
    return sep.join(lines) + sep


def make_mapping(rng: random.Random, s: dict[str, Any]) -> tuple[bytes, str]:
    r = rng.random()
    if r < 0.25:
        base = s["lod6"] if rng.random() < 0.3 else s["tet"]
        if rng.random() < 0.6:
            return mutate_text(base, rng).encode("utf-8", "surrogatepass"), ".obj"
        return mutate_bytes(base.encode(), rng), ".obj"
    if r < 0.8:
        return _structured_obj(rng).encode("utf-8", "surrogatepass"), ".obj"
    if r < 0.9:
        from tests.fuzz.targets import npz_from

        return npz_from(rng, {"vertices": (rng.choice((0, 1, 4, 30)), 3), "faces": (rng.choice((0, 1, 4)), 3),
                              "v_template": (4, 3), "f": (2, 3)}), ".npz"
    import trimesh

    n = rng.choice((3, 4, 30))
    v = np.array([[rng.choice((0.0, 1.0, 1e300, np.nan, rng.uniform(-5, 5))) for _ in range(3)] for _ in range(n)])
    f = np.array([[rng.randrange(n) for _ in range(3)] for _ in range(rng.choice((1, 4)))])
    data = trimesh.Trimesh(v, f, process=False, validate=False).export(file_type="ply",
                                                                        encoding=rng.choice(("binary", "ascii")))
    return (mutate_bytes(data, rng) if rng.random() < 0.5 else data), ".ply"


def read_mapping(path: Path, s: dict[str, Any]) -> None:
    """Read ``path`` as ``mhr mapping build`` does (as the source, and as the target) and map."""
    from mhr_cli.formats.mapping import build_mapping
    from mhr_cli.formats.mesh import read_mesh

    v, _ = read_mesh(path, need_faces=False)
    forward, d = build_mapping(s["v"], s["f"], v)      # its vertices onto LOD6
    _usable(forward, d, len(s["f"]), len(v))
    sv, sf = read_mesh(path, need_faces=True)
    back, d = build_mapping(sv, sf, s["v"])            # LOD6 onto it
    _usable(back, d, len(sf), len(s["v"]))


def _usable(mapping: Any, dist: np.ndarray, faces: int, targets: int) -> None:
    t, b = mapping.triangle_ids, mapping.baryc
    if t.shape != (targets,) or b.shape != (targets, 3) or dist.shape != (targets,):
        raise AssertionError(f"mapping of shape {t.shape}/{b.shape} for {targets} targets")
    if targets and (t.min() < 0 or t.max() >= faces):
        raise AssertionError(f"mapping names triangle {int(t.max())} of {faces}")
    if not (np.isfinite(b).all() and np.isfinite(dist).all()):
        raise AssertionError("mapping has non-finite weights or distances")


# -- import cache entries -----------------------------------------------------------------------------

def cache_entry_seeds() -> dict[str, Any]:
    model, entries = _lod6()
    return {"rig": entries["fbx"], "corr": entries["corr"], "joints": model.skeleton.num_joints,
            "vertices": model.mesh.num_vertices}


def _hostile_like(rng: random.Random, a: np.ndarray) -> np.ndarray:
    """An array in place of ``a``: another shape, type or hostile values."""
    op = rng.randrange(9)
    if op == 0:   # another shape
        shape = rng.choice([a.shape[:-1], a.shape + (1,), (0,) + a.shape[1:], tuple(s + 1 for s in a.shape), (2,), ()])
        return np.zeros(shape, a.dtype) if all(s < 10**6 for s in shape) else np.zeros(2, a.dtype)
    if op == 1:   # another type
        return a.astype(rng.choice(("U3", "S3", "?", "f2", "i1", "u8", "f4", "c8"))[:3]) \
            if a.dtype.kind != "U" else np.arange(a.size).reshape(a.shape)
    if op == 2:
        return np.array([])
    b = np.array(a, copy=True)
    if not b.size:
        return np.zeros((3, 3))
    flat = b.reshape(-1)
    k = rng.randrange(flat.size)
    if b.dtype.kind in "iu":
        info = np.iinfo(b.dtype)
        flat[k] = min(info.max, rng.choice((-1 if info.min < 0 else 0, -2 if info.min < 0 else 0, 10**6, info.max,
                                            info.min, int(flat.max()) + 1)))
        if rng.random() < 0.2:
            flat[:] = flat[::-1].copy()
    elif b.dtype.kind == "f":
        flat[k] = rng.choice((np.nan, np.inf, -np.inf, 1e300 if b.dtype.itemsize == 8 else 3e38, -1e7, 0.0, 1e-300))
        if rng.random() < 0.1:
            flat[:] = np.nan
    elif b.dtype.kind == "U":
        flat[k] = flat[(k + 1) % flat.size] if rng.random() < 0.5 else ""
    return b


def make_cache_entry(rng: random.Random, s: dict[str, Any]) -> tuple[bytes, str]:
    from mhr_cli.files import npz_bytes
    from tests.fuzz.targets import hostile_array, zip_bytes

    kind = "rig" if rng.random() < 0.6 else "corr"
    arrays = dict(s[kind])
    r = rng.random()
    if r < 0.65:
        for _ in range(rng.randint(1, 3)):
            key = rng.choice(sorted(arrays))
            op = rng.random()
            if op < 0.1:
                del arrays[key]
            elif op < 0.15:
                arrays[key + "_extra"] = arrays[key]
            else:
                arrays[key] = _hostile_like(rng, arrays[key])
        data = npz_bytes(arrays)
    elif r < 0.8:   # a lying .npy header in one member
        key = rng.choice(sorted(arrays))
        members = [(f"{k}.npy", hostile_array(rng, arrays[k].shape) if k == key else _npy(arrays[k]), 0)
                   for k in sorted(arrays)]
        data = zip_bytes(members)
    elif r < 0.95:
        data = mutate_bytes(npz_bytes(arrays), rng)
    else:
        data = npz_bytes(arrays)
        data = data[:rng.randrange(len(data))]
    return data, f".{kind}.npz"


def _npy(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array(b, a, allow_pickle=False)
    return b.getvalue()


def read_cache_entry(path: Path, s: dict[str, Any]) -> None:
    """Look the entry up as :func:`mhr_cli.assets.load_model` does, then use what comes back."""
    import scipy.sparse as sp

    from mhr_cli import cache
    from mhr_cli.assets import corrective_entry_problem, rig_entry_problem
    from mhr_cli.model import Skeleton

    os.environ["MHR_CACHE_DIR"] = str(path.parent)
    key = path.name[:-len(".npz")]
    rig = key.endswith(".rig")
    sound = s["rig"] if rig else s["corr"]
    check = rig_entry_problem if rig else (lambda c: corrective_entry_problem(c, s["joints"], s["vertices"]))
    try:
        a = cache.cached_arrays(key, lambda: dict(sound), check)
    except Exception as e:  # noqa: BLE001 - the lookup must never raise, even an MhrError
        raise AssertionError(f"cache lookup raised {type(e).__name__}: {e}") from None
    if rig:
        skel = Skeleton([str(n) for n in a["joint_names"]], a["parents"].astype(np.int32), a["offsets"],
                        a["pre_rotations"], a["rest_scales"])
        bind = skel.bind()
        v = a["vertices"]
        corners = v[a["faces"]]
        skinned = np.einsum("vk,vkc->vc", a["skin_weights"], bind[a["skin_indices"], :3, 3])
        shapes = a["blendshapes"][:, a["faces"][:, 0]]
        uv = a["uvs"][a["uv_faces"]] if len(a["uvs"]) else np.zeros(0)
        values = (bind, corners, skinned, shapes, uv)
    else:
        first = sp.csr_matrix((a["data1"], a["indices1"], a["indptr1"]), shape=tuple(a["shape1"]))
        second = sp.csr_matrix((a["data2"], a["indices2"], a["indptr2"]), shape=tuple(a["shape2"]))
        hidden = first @ np.ones(first.shape[1], np.float32)
        values = (hidden, second.T @ hidden)
    if not all(np.isfinite(x).all() for x in values):
        raise AssertionError("the cache returned arrays that give non-finite values")
