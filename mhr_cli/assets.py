"""Finding and loading an MHR assets folder: the official release's layout, or the embedded default.

``load_model(assets, lod)`` resolves the folder (``--assets``, ``MHR_ASSETS`` or the embedded
default model), reads the LOD's FBX through the formats registry (cached by content), the
``.model`` definition and the pose correctives, and returns a :class:`~mhr_cli.model.Model`.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from mhr_cli.cache import cached_arrays, file_digest
from mhr_cli.constants import LODS, NUM_IDENTITY
from mhr_cli.correctives import Correctives
from mhr_cli.definition import load_model_definition
from mhr_cli.errors import InvalidAsset, note_once
from mhr_cli.formats import format_for
from mhr_cli.formats.correctives import read_first_layer, read_second_layer
from mhr_cli.model import LodMesh, Model, Skeleton
from mhr_cli.safeload import clip, not_a_file, read_text

CACHE_VERSION = 2
MODEL_FILE = "compact_v6_1.model"
EXPRESSION_NAMES_FILE = "face_expression_names.tsv"   # MHR's official expression names (release layout)
OFFICIAL_ASSETS_FOLDER = "assets"   # what the official release's assets.zip unzips into


def default_assets_dir() -> Path:
    """Folder of the embedded default model (``sample_assets`` shipped with the package)."""
    import importlib.util

    spec = importlib.util.find_spec("mhr_cli.sample_assets")
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return Path(__file__).resolve().parents[1] / "sample_assets"


def present(path: Path, what: str) -> bool:
    """Whether an asset file is there: True for a regular file, False when nothing is; a FIFO, device
    node or socket in its place is an error (it would block or never end), not a missing file."""
    if path.is_file():
        return True
    if path.exists() and not path.is_dir():   # (a dangling symlink counts as nothing)
        raise InvalidAsset(f"{path}: {what} {not_a_file(path)}")
    return False


def available_lods(folder: str | Path) -> list[int]:
    """LODs with an ``lod{N}.fbx`` in the folder."""
    folder = Path(folder)
    return [n for n in LODS if present(folder / f"lod{n}.fbx", f"LOD{n} rig")]


def resolve_assets(assets: str | Path | None) -> Path:
    """``--assets`` / ``MHR_ASSETS`` / the embedded default, checked to be a folder with LODs."""
    if assets is None:
        env = os.environ.get("MHR_ASSETS")
        assets = Path(env).expanduser() if env else None
        origin = "MHR_ASSETS"
    else:
        origin = "--assets"
    if assets is None:
        folder = default_assets_dir()
        if not available_lods(folder):
            raise InvalidAsset("no embedded default model is available in this installation "
                               f"({folder} has no lod*.fbx); pass --assets DIR or set MHR_ASSETS")
        return folder
    folder = Path(assets)
    if not folder.is_dir():
        raise InvalidAsset(f"{folder}: assets folder ({origin}) does not exist or is not a folder")
    if not available_lods(folder):
        # the official release unzips into an ``assets/`` folder (facebookresearch/MHR's README:
        # ``unzip assets.zip``; its ``mhr.io.get_default_asset_folder`` is ``<checkout>/assets``):
        # the folder it was unzipped in works too
        inner = folder / OFFICIAL_ASSETS_FOLDER
        if inner.is_dir() and available_lods(inner):
            return inner
        raise InvalidAsset(f"{folder}: no lod{{N}}.fbx files in the assets folder ({origin}), nor in "
                           f"its {OFFICIAL_ASSETS_FOLDER}/ folder")
    return folder


def find_definition(folder: Path) -> Path:
    """The folder's Momentum ``.model`` (``compact_v6_1.model`` preferred)."""
    preferred = folder / MODEL_FILE
    if present(preferred, "model definition"):
        return preferred
    found = sorted(folder.glob("*.model"))
    if len(found) == 1:
        return found[0]
    if not found:
        raise InvalidAsset(f"{folder}: no model definition (.model) in the assets folder")
    raise InvalidAsset(f"{folder}: several .model files ({', '.join(p.name for p in found)}); keep one")


def import_rig(path: Path) -> dict[str, np.ndarray]:
    """A rig file (FBX) → arrays, read by its format's reader through the content-keyed import cache."""
    reader = format_for(path, role="reader").load("reader")

    def build() -> dict[str, np.ndarray]:
        rig = reader(path)
        S = 0 if rig.blendshapes is None else len(rig.blendshapes)
        V = rig.vertices.shape[0]
        return {
            "joint_names": np.array(rig.joint_names),
            "parents": rig.parents, "offsets": rig.offsets, "pre_rotations": rig.pre_rotations,
            "rest_scales": rig.rest_scales, "vertices": rig.vertices, "faces": rig.faces,
            "uvs": rig.uvs if rig.uvs is not None else np.zeros((0, 2), np.float32),
            "uv_faces": rig.uv_faces if rig.uv_faces is not None else np.zeros((0, 3), np.int32),
            "skin_indices": rig.skin_indices, "skin_weights": rig.skin_weights, "bind_world": rig.bind_world,
            "blendshape_names": np.array(rig.blendshape_names, dtype="U64").reshape(S),
            "blendshapes": rig.blendshapes if S else np.zeros((0, V, 3), np.float32),
        }

    try:
        key = f"fbx-{file_digest(path)}-v{CACHE_VERSION}"
    except OSError as e:
        raise InvalidAsset(f"{path}: cannot read ({e.strerror})") from None
    return cached_arrays(key, build, rig_entry_problem)


MAX_COORDINATE = 1e6   # cm, as the FBX reader's bound
MIN_JOINT_SCALE = 1e-6


def _shape(a: dict[str, np.ndarray], key: str, shape: tuple[int, ...], kinds: str) -> str | None:
    x = a[key]
    if x.shape != shape:
        return f"has {key} of shape {x.shape}, not {shape}"
    if x.dtype.kind not in kinds or (x.dtype.kind == "f" and x.dtype.itemsize < 4):   # float16: 1e6 is inf
        return f"has {key} of type {x.dtype}"
    return None


def _within(x: np.ndarray, low: float, high: float, closed: bool = False) -> bool:
    """Whether every value is in [low, high) (``closed``: [low, high]); NaN is not."""
    with np.errstate(invalid="ignore"):
        return bool(((x >= low) & ((x <= high) if closed else (x < high))).all())


def rig_entry_problem(a: dict[str, np.ndarray]) -> str | None:
    """What is wrong with a stored rig (an FBX's import cache entry), or None: every array the FBX
    reader makes, of its shape and type, indices in range, values finite and bounded as the reader
    leaves them."""
    keys = ("joint_names", "parents", "offsets", "pre_rotations", "rest_scales", "vertices", "faces", "uvs",
            "uv_faces", "skin_indices", "skin_weights", "bind_world", "blendshape_names", "blendshapes")
    missing = [k for k in keys if k not in a]
    if missing:
        return f"lacks {missing}"
    names, v, f, uv, si, bs = a["joint_names"], a["vertices"], a["faces"], a["uvs"], a["skin_indices"], a["blendshapes"]
    if names.ndim != 1 or not len(names) or names.dtype.kind != "U" or len(set(names.tolist())) != len(names):
        return "has no distinct joint names"
    if v.ndim != 2 or not len(v) or f.ndim != 2 or not len(f) or si.ndim != 2 or uv.ndim != 2 or bs.ndim != 3:
        return "has no mesh"
    J, V, T, U, K, S = len(names), len(v), len(f), len(uv), si.shape[1], len(bs)
    for key, shape, kinds in (("parents", (J,), "iu"), ("offsets", (J, 3), "f"), ("pre_rotations", (J, 3, 3), "f"),
                              ("rest_scales", (J,), "f"), ("vertices", (V, 3), "f"), ("faces", (T, 3), "iu"),
                              ("uvs", (U, 2), "f"), ("uv_faces", (T if U else 0, 3), "iu"),
                              ("skin_indices", (V, K), "iu"), ("skin_weights", (V, K), "f"),
                              ("bind_world", (J, 4, 4), "f"), ("blendshape_names", (S,), "U"),
                              ("blendshapes", (S, V, 3), "f")):
        problem = _shape(a, key, shape, kinds)
        if problem:
            return problem
    parents = a["parents"].astype(np.int64)
    if not ((parents >= -1) & (parents < np.arange(J))).all():
        return "has joint parents out of range (each must come before its joint)"
    if not _within(f, 0, V):
        return f"has faces out of range (the mesh has {V} vertices)"
    if not _within(a["uv_faces"], 0, U):
        return f"has UV faces out of range ({U} UVs)"
    if not _within(si, 0, J):
        return f"has skin indices out of range ({J} joints)"
    checks = (("offsets", -MAX_COORDINATE, MAX_COORDINATE), ("vertices", -MAX_COORDINATE, MAX_COORDINATE),
              ("pre_rotations", -1.0 - 1e-6, 1.0 + 1e-6), ("rest_scales", MIN_JOINT_SCALE, 1 / MIN_JOINT_SCALE),
              ("uvs", -MAX_COORDINATE, MAX_COORDINATE), ("skin_weights", 0.0, 1.0 + 1e-3),
              ("blendshapes", -MAX_COORDINATE, MAX_COORDINATE))
    for key, low, high in checks:
        if not _within(a[key], low, high, closed=True):
            return f"has {key} out of range or not finite"
    if np.isinf(a["bind_world"]).any():   # NaN marks a joint without a skin cluster
        return "has infinite bind transforms"
    return None


def corrective_entry_problem(c: dict[str, np.ndarray], num_joints: int, num_vertices: int) -> str | None:
    """What is wrong with a stored corrective entry (two sparse layers, (H, 6(J-2)) and (H, 3V)), or None."""
    missing = [k for n in (1, 2) for k in (f"data{n}", f"indices{n}", f"indptr{n}", f"shape{n}") if k not in c]
    if missing:
        return f"lacks {missing}"
    H = int(c["shape1"][0]) if c["shape1"].shape == (2,) and c["shape1"].dtype.kind in "iu" else -1
    if not 0 < H <= 1 << 20:
        return f"holds a first layer of shape {clip(c['shape1'].tolist())}"
    return (csr_entry_problem(c, 1, (H, 6 * (num_joints - 2))) or
            csr_entry_problem(c, 2, (H, 3 * num_vertices)))


def csr_entry_problem(c: dict[str, np.ndarray], n: int, shape: tuple[int, int]) -> str | None:
    """What is wrong with the stored sparse matrix ``data{n}``/``indices{n}``/``indptr{n}``/``shape{n}``
    of a corrective cache entry expected to be of ``shape``, or None."""
    data, indices, indptr, stored = c[f"data{n}"], c[f"indices{n}"], c[f"indptr{n}"], c[f"shape{n}"]
    if stored.shape != (2,) or stored.dtype.kind not in "iu" or tuple(int(x) for x in stored) != shape:
        return f"holds a layer of shape {clip(stored.ravel()[:4].tolist(), 60)}, not {list(shape)}"
    rows, cols = shape
    if data.ndim != 1 or data.dtype.kind != "f" or data.dtype.itemsize < 4 or indices.shape != data.shape or indices.dtype.kind not in "iu":
        return f"has layer {n}'s values and indices of shapes {data.shape} and {indices.shape}"
    if indptr.shape != (rows + 1,) or indptr.dtype.kind not in "iu":
        return f"has layer {n}'s row pointers of shape {indptr.shape}, not ({rows + 1},)"
    ptr = indptr.astype(np.int64)
    if ptr[0] != 0 or ptr[-1] != len(data) or (np.diff(ptr) < 0).any():
        return f"has layer {n}'s row pointers out of order"
    if not _within(indices, 0, cols):
        return f"has layer {n}'s column indices out of range ({cols} columns)"
    if not _within(data, -MAX_COORDINATE, MAX_COORDINATE, closed=True):
        return f"has layer {n}'s values not finite or beyond ±{MAX_COORDINATE:g}"
    return None


def load_correctives(folder: Path, lod: int, num_joints: int, num_vertices: int) -> tuple[Correctives | None, str | None]:
    """Read ``corrective_activation.npz`` + ``corrective_blendshapes_lod{N}.npz``; (None, reason) if absent."""
    act = folder / "corrective_activation.npz"
    blend = folder / f"corrective_blendshapes_lod{lod}.npz"
    have_act, have_blend = present(act, "corrective file"), present(blend, "corrective file")
    if not have_act and not have_blend:
        return None, f"{folder}: no pose correctives (corrective_activation.npz, {blend.name}); evaluating without them"
    if not have_blend:
        return None, f"{blend}: not found; evaluating LOD{lod} without pose correctives"
    if not have_act:
        return None, f"{act}: not found; evaluating LOD{lod} without pose correctives"

    def build() -> dict[str, np.ndarray]:
        first = read_first_layer(act, 6 * (num_joints - 2))
        second = read_second_layer(blend, first.shape[0], num_vertices)
        return {"data1": first.data, "indices1": first.indices, "indptr1": first.indptr,
                "shape1": np.array(first.shape), "data2": second.data, "indices2": second.indices,
                "indptr2": second.indptr, "shape2": np.array(second.shape)}

    try:
        key = f"corr-{file_digest(act)[:24]}-{file_digest(blend)[:24]}-v{CACHE_VERSION}"
    except OSError as e:
        raise InvalidAsset(f"{blend}: cannot read ({e.strerror})") from None
    c = cached_arrays(key, build, lambda c: corrective_entry_problem(c, num_joints, num_vertices))
    first = sp.csr_matrix((c["data1"], c["indices1"], c["indptr1"]), shape=tuple(c["shape1"]))
    second = sp.csr_matrix((c["data2"], c["indices2"], c["indptr2"]), shape=tuple(c["shape2"]))
    return Correctives(first, second), None


def read_expression_names(path: Path, fbx_names: list[str]) -> list[str]:
    """The official names of the expressions from ``face_expression_names.tsv``.

    Columns ``index`` (the expression's column), ``name`` and ``fbx_shape`` (its FBX channel);
    every row must name the FBX channel at its index, so a file for another release is refused.
    """
    lines = read_text(path, InvalidAsset, "expression names file", 1 << 20).splitlines()
    header = lines[0].split("\t") if lines else []
    if header[:3] != ["index", "name", "fbx_shape"]:
        raise InvalidAsset(f"{path}:1: expected the columns index, name, fbx_shape")
    names = [""] * len(fbx_names)
    for n, line in enumerate(lines[1:], 2):
        if not line.strip():
            continue
        cols = line.split("\t")
        index = cols[0].strip()
        if len(cols) < 3 or not cols[1].strip():
            raise InvalidAsset(f"{path}:{n}: expected 'index<TAB>name<TAB>fbx_shape'")
        if not (index.isascii() and index.isdigit() and len(index) <= 6):
            raise InvalidAsset(f"{path}:{n}: index '{clip(index, 20)}' is not an expression number (0 to "
                               f"{len(fbx_names) - 1})")
        k, name, shape = int(index), cols[1].strip(), cols[2].strip()
        if k >= len(fbx_names) or fbx_names[k] != shape or names[k]:
            raise InvalidAsset(f"{path}:{n}: expression {k} ({clip(shape, 60)}) does not match the FBX's channel "
                               f"{clip(fbx_names[k], 60) if k < len(fbx_names) else '(none)'}")
        names[k] = name
    if not all(names) or len(set(names)) != len(names):
        raise InvalidAsset(f"{path}: needs one distinct name for each of the {len(fbx_names)} expressions")
    return names


def _bind_note(fbx: Path, names: list[str], links: np.ndarray, bind: np.ndarray) -> str | None:
    """A note when the file's skin TransformLinks disagree with the rest skeleton."""
    have = ~np.isnan(links[:, 0, 0])
    if not have.any():
        return None
    diff = np.abs(links[have] - bind[have]).reshape(int(have.sum()), -1).max(1)
    if diff.max() <= 1e-3:
        return None
    worst = names[int(np.flatnonzero(have)[np.argmax(diff)])]
    return f"{fbx}: skin cluster TransformLink differs from the rest skeleton by {diff.max():.3g} (joint '{worst}')"


def load_model(assets: str | Path | None = None, lod: int = 1, correctives: bool = True) -> Model:
    """Load one LOD of an MHR assets folder (``None``: ``MHR_ASSETS`` or the embedded default)."""
    folder = resolve_assets(assets)
    if not isinstance(lod, (int, np.integer)) or lod not in LODS:
        raise InvalidAsset(f"LOD must be 0..6, got {lod!r}")
    fbx = folder / f"lod{lod}.fbx"
    if not present(fbx, f"LOD{lod} rig"):
        raise InvalidAsset(f"{fbx}: LOD{lod} is not in the assets folder (available: "
                           f"{', '.join(f'LOD{n}' for n in available_lods(folder))})")
    a = import_rig(fbx)
    names = [str(n) for n in a["joint_names"]]
    skel = Skeleton(names, a["parents"].astype(np.int32), a["offsets"], a["pre_rotations"], a["rest_scales"])
    model_path = find_definition(folder)
    definition = load_model_definition(model_path, names)
    S = a["blendshapes"].shape[0]
    if S < NUM_IDENTITY:
        raise InvalidAsset(f"{fbx}: {S} blendshape channels; MHR needs {NUM_IDENTITY} identity (+ expression) channels")
    bs_names = [str(n) for n in a["blendshape_names"]]
    fbx_expressions = bs_names[NUM_IDENTITY:]
    names_file = folder / EXPRESSION_NAMES_FILE
    expressions = (read_expression_names(names_file, fbx_expressions) if present(names_file, "expression names file")
                   else fbx_expressions)
    mesh = LodMesh(lod=lod, vertices=a["vertices"], faces=a["faces"], skin_indices=a["skin_indices"],
                   skin_weights=a["skin_weights"], identity_shapes=a["blendshapes"][:NUM_IDENTITY],
                   expression_shapes=a["blendshapes"][NUM_IDENTITY:], identity_names=bs_names[:NUM_IDENTITY],
                   expression_names=expressions,
                   uvs=a["uvs"] if len(a["uvs"]) else None, uv_faces=a["uv_faces"] if len(a["uv_faces"]) else None,
                   expression_sources=fbx_expressions if expressions != fbx_expressions else [])
    bind = skel.bind()  # MHR's bind: world transforms at zero parameters
    notes = [n for n in [_bind_note(fbx, names, a["bind_world"], bind)] if n]
    corr = None
    if correctives:
        corr, why = load_correctives(folder, lod, skel.num_joints, mesh.num_vertices)
        if why:
            notes.append(why)
    sources = {"assets": str(folder), "fbx": str(fbx), "model": str(model_path)}
    if names_file.is_file():
        sources["expression_names"] = str(names_file)
    if corr is not None:
        sources["correctives"] = str(folder / f"corrective_blendshapes_lod{lod}.npz")
    for n in notes:
        note_once(n)
    return Model(definition, skel, mesh, bind, corr, sources, notes)


def describe_assets(assets: str | Path | None, lod: int | None = None) -> dict[str, Any]:
    """What an assets folder holds (``mhr info``): LODs, skeleton, parameters, shapes, sources; JSON-able."""
    folder = resolve_assets(assets)
    lods = available_lods(folder) if lod is None else [lod]
    out: dict[str, Any] = {"assets": str(folder), "lods": {}}
    model = None
    for n in lods:
        model = load_model(folder, n)
        m = model.mesh
        out["lods"][str(n)] = {
            "vertices": m.num_vertices, "faces": int(m.faces.shape[0]),
            "max_influences": m.max_influences, "uvs": m.uvs is not None,
            "correctives": model.correctives is not None,
            "corrective_hidden_units": model.correctives.num_hidden if model.correctives else 0,
            "fbx": model.sources["fbx"],
        }
    assert model is not None
    d = model.definition
    scale = d.scale_mask()
    s = model.skeleton
    out.update({
        "joints": s.num_joints, "root": s.names[0],
        "parameters": {"total": d.num_parameters, "pose": int((~scale).sum()), "scale": int(scale.sum()),
                       "sets": {k: len(v) for k, v in sorted(d.parameter_sets.items())},
                       "limits": len(d.limits), "pose_constraints": sorted(d.pose_constraints)},
        "identity_blendshapes": int(model.mesh.identity_shapes.shape[0]),
        "expression_blendshapes": int(model.mesh.expression_shapes.shape[0]),
        "model_definition": model.sources["model"],
        "notes": model.notes,
    })
    return out
