"""The MHR model: skeleton, parameter transform, one LOD's mesh, skin, blendshapes, correctives.

``load_model(assets, lod)`` reads an MHR assets folder (the official release's
layout, which the embedded default in ``sample_assets/`` shares) and
``Model.evaluate(identity, pose, expression)`` is MHR's forward pass:

    rest   = base + B_id · identity + B_expr · expression (+ correctives(pose))
    joints = FK(parameter_transform · pose)
    posed  = LBS(rest, world · bind⁻¹)
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from mhr_cli.definition import ModelDefinition, load_model_definition
from mhr_cli.errors import InvalidAsset
from mhr_cli.kinematics import (SkeletonState, apply_parameter_transform, depth_levels,
                                forward_kinematics)
from mhr_cli.skinning import Correctives, SkinningPlan, pose_features

NUM_IDENTITY = 45
NUM_EXPRESSION = 72
LOD_VERTEX_COUNTS = {0: 73639, 1: 18439, 2: 10661, 3: 4899, 4: 2461, 5: 971, 6: 595}
CACHE_VERSION = 1


class MhrWarning(UserWarning):
    """A non-fatal issue with inputs or assets (shown once by the CLI)."""


@dataclass
class Skeleton:
    """Joint hierarchy in Momentum form (parents precede children)."""

    names: list[str]
    parents: np.ndarray        # (J,) int32, -1 = root
    offsets: np.ndarray        # (J, 3) float64, cm
    pre_rotations: np.ndarray  # (J, 3, 3) float64
    rest_scales: np.ndarray    # (J,) float64

    def __post_init__(self) -> None:
        self.levels = depth_levels(self.parents)
        self._index = {n: i for i, n in enumerate(self.names)}

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self._index[name]


@dataclass
class LodMesh:
    """One level of detail: rest mesh, skin and blendshapes."""

    lod: int
    vertices: np.ndarray           # (V, 3) float64, cm
    faces: np.ndarray              # (T, 3) int32
    skin_indices: np.ndarray       # (V, K) int32
    skin_weights: np.ndarray       # (V, K) float32
    identity_shapes: np.ndarray    # (45, V, 3) float32
    expression_shapes: np.ndarray  # (72, V, 3) float32
    identity_names: list[str] = field(default_factory=list)
    expression_names: list[str] = field(default_factory=list)
    uvs: np.ndarray | None = None      # (U, 2) float32, v up (FBX/OpenGL convention)
    uv_faces: np.ndarray | None = None  # (T, 3) int32

    @property
    def num_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def max_influences(self) -> int:
        return int((self.skin_weights > 0).sum(1).max())


@dataclass
class Posed:
    """Result of an evaluation, batched over F frames; centimetres, model frame."""

    vertices: np.ndarray         # (F, V, 3) float32
    state: SkeletonState         # float64 world transforms
    joint_parameters: np.ndarray  # (F, J, 7) float64

    @property
    def joints(self) -> np.ndarray:
        """World joint positions ``(F, J, 3)`` float32."""
        return self.state.translation.astype(np.float32)

    @property
    def joint_rotations(self) -> np.ndarray:
        """World joint rotations ``(F, J, 3, 3)`` float32."""
        return self.state.rotation.astype(np.float32)


class Model:
    """An MHR model at one LOD. Pure data plus the forward pass."""

    def __init__(self, definition: ModelDefinition, skeleton: Skeleton, mesh: LodMesh,
                 bind_world: np.ndarray, correctives: Correctives | None = None,
                 sources: dict[str, str] | None = None, notes: list[str] | None = None):
        self.definition = definition
        self.skeleton = skeleton
        self.mesh = mesh
        self.bind_world = bind_world  # (J, 4, 4) world transforms at zero parameters
        self.inverse_bind = np.linalg.inv(bind_world)
        self.correctives = correctives
        self.sources = dict(sources or {})
        self.notes = list(notes or [])

    @property
    def lod(self) -> int:
        return self.mesh.lod

    @property
    def parameter_names(self) -> list[str]:
        return self.definition.parameter_names

    @property
    def num_parameters(self) -> int:
        return self.definition.num_parameters

    @property
    def faces(self) -> np.ndarray:
        return self.mesh.faces

    # -- pieces of the forward pass -------------------------------------------------
    def joint_parameters(self, pose: np.ndarray) -> np.ndarray:
        """Model parameters ``(F, P)`` → joint parameters ``(F, J, 7)``."""
        return apply_parameter_transform(self.definition.transform, self.definition.offsets,
                                         np.asarray(pose, dtype=np.float64))

    def skeleton_state(self, joint_params: np.ndarray) -> SkeletonState:
        """Joint parameters → world transforms."""
        s = self.skeleton
        return forward_kinematics(s.parents, s.offsets, s.pre_rotations, joint_params, s.rest_scales, s.levels)

    def skinning_transforms(self, state: SkeletonState) -> np.ndarray:
        """``world · bind⁻¹`` per frame and joint, ``(F, J, 4, 4)``."""
        return np.matmul(state.matrices(), self.inverse_bind[None])

    def rest_shape(self, identity: np.ndarray | None = None, expression: np.ndarray | None = None) -> np.ndarray:
        """Un-posed surface for one identity/expression, ``(V, 3)`` float64 (no correctives)."""
        m = self.mesh
        x = m.vertices.copy()
        if identity is not None and np.any(identity):
            x += np.tensordot(np.asarray(identity, np.float64), m.identity_shapes, axes=(0, 0))
        if expression is not None and np.any(expression):
            x += np.tensordot(np.asarray(expression, np.float64), m.expression_shapes, axes=(0, 0))
        return x

    def _shared_rest(self, identity: np.ndarray | None, expression: np.ndarray | None) -> np.ndarray:
        """``rest_shape`` memoised for the last (identity, expression): sequences reuse one identity."""
        key = (None if identity is None else identity.tobytes(), None if expression is None else expression.tobytes())
        cached = getattr(self, "_rest_memo", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        x0 = self.rest_shape(identity, expression)
        self._rest_memo = (key, x0)
        return x0

    @functools.cached_property
    def _plan(self) -> SkinningPlan:
        m = self.mesh
        V = m.num_vertices
        blocks: dict[str, sp.spmatrix] = {
            "identity": sp.csr_matrix(m.identity_shapes.reshape(len(m.identity_shapes), 3 * V)),
            "expression": sp.csr_matrix(m.expression_shapes.reshape(len(m.expression_shapes), 3 * V)),
        }
        if self.correctives is not None:
            blocks["correctives"] = self.correctives.second
        return SkinningPlan(m.skin_indices, m.skin_weights, blocks)

    def evaluate(self, identity: np.ndarray | None = None, pose: np.ndarray | None = None,
                 expression: np.ndarray | None = None, correctives: bool = True) -> Posed:
        """MHR forward pass, batched. Any argument may be omitted (zeros) or given for one frame.

        identity (45,)|(F,45), pose (204,)|(F,204) model parameters, expression (72,)|(F,72).
        """
        from mhr_cli.params import broadcast_inputs

        ident, pose_, expr = broadcast_inputs(self, identity, pose, expression)
        jp = self.joint_parameters(pose_)
        state = self.skeleton_state(jp)
        A = self.skinning_transforms(state)
        # Shared identity/expression go into the common rest shape; varying ones are per-frame offsets.
        coeffs: dict[str, np.ndarray] = {}
        shared_id = ident[0] if np.all(ident == ident[:1]) else None
        shared_ex = expr[0] if np.all(expr == expr[:1]) else None
        x0 = self._shared_rest(shared_id, shared_ex)
        if shared_id is None:
            coeffs["identity"] = ident
        if shared_ex is None:
            coeffs["expression"] = expr
        if correctives and self.correctives is not None:
            coeffs["correctives"] = self.correctives.hidden(pose_features(jp))
        verts = self._plan.evaluate(x0, A, coeffs)
        return Posed(verts, state, jp)


# -- loading ------------------------------------------------------------------------

def default_assets_dir() -> Path:
    """Folder of the embedded default model (``sample_assets`` shipped with the package)."""
    import importlib.util

    spec = importlib.util.find_spec("sample_assets")
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return Path(__file__).resolve().parents[1] / "sample_assets"


def resolve_assets(assets: str | Path | None) -> Path:
    """``--assets`` / ``MHR_ASSETS`` / the embedded default, checked to be a folder with LODs."""
    import os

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
        raise InvalidAsset(f"{folder}: no lod{{N}}.fbx files in the assets folder ({origin})")
    return folder


def available_lods(folder: str | Path) -> list[int]:
    """LODs with an ``lod{N}.fbx`` in the folder."""
    folder = Path(folder)
    return sorted(n for n in range(7) if (folder / f"lod{n}.fbx").is_file())


def find_definition(folder: Path) -> Path:
    """The folder's Momentum ``.model`` (``compact_v6_1.model`` preferred)."""
    preferred = folder / "compact_v6_1.model"
    if preferred.is_file():
        return preferred
    found = sorted(folder.glob("*.model"))
    if len(found) == 1:
        return found[0]
    if not found:
        raise InvalidAsset(f"{folder}: no model definition (.model) in the assets folder")
    raise InvalidAsset(f"{folder}: several .model files ({', '.join(p.name for p in found)}); keep one")


def import_fbx(path: Path) -> dict[str, np.ndarray]:
    """FBX rig → arrays, through the content-keyed import cache."""
    from formats.fbx import read_fbx_rig
    from mhr_cli.io_utils import cached_arrays, file_digest

    def build() -> dict[str, np.ndarray]:
        rig = read_fbx_rig(path)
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
    return cached_arrays(key, build)


def load_correctives(folder: Path, lod: int, num_joints: int, num_vertices: int) -> tuple[Correctives | None, str | None]:
    """Read ``corrective_activation.npz`` + ``corrective_blendshapes_lod{N}.npz``; (None, reason) if absent."""
    from mhr_cli.io_utils import cached_arrays, file_digest, read_npz

    act = folder / "corrective_activation.npz"
    blend = folder / f"corrective_blendshapes_lod{lod}.npz"
    if not act.is_file() and not blend.is_file():
        return None, f"{folder}: no pose correctives (corrective_activation.npz, {blend.name}); evaluating without them"
    if not blend.is_file():
        return None, f"{blend}: not found; evaluating LOD{lod} without pose correctives"
    if not act.is_file():
        return None, f"{act}: not found; evaluating LOD{lod} without pose correctives"
    nfeat = 6 * (num_joints - 2)

    def build() -> dict[str, np.ndarray]:
        a = read_npz(act, InvalidAsset, ("posedirs_sparse_mask", "0.sparse_indices", "0.sparse_weight"))
        mask, idx, w = a["posedirs_sparse_mask"], a["0.sparse_indices"], a["0.sparse_weight"]
        if mask.ndim != 2 or mask.shape[1] != nfeat:
            raise InvalidAsset(f"{act}: posedirs_sparse_mask has shape {mask.shape}, expected (H, {nfeat})")
        H = mask.shape[0]
        if idx.ndim != 2 or idx.shape[0] != 2 or w.shape != (idx.shape[1],):
            raise InvalidAsset(f"{act}: 0.sparse_indices {idx.shape} and 0.sparse_weight {w.shape} disagree")
        if idx.size and (idx.min() < 0 or idx[0].max() >= H or idx[1].max() >= nfeat):
            raise InvalidAsset(f"{act}: 0.sparse_indices out of range for a ({H}, {nfeat}) layer")
        if not np.all(np.isfinite(w)):
            raise InvalidAsset(f"{act}: 0.sparse_weight has non-finite values")
        second = _second_layer(blend, H, num_vertices)
        if not np.all(np.isfinite(second.data)):
            raise InvalidAsset(f"{blend}: corrective_blendshapes has non-finite values")
        return {"rows": idx[0].astype(np.int64), "cols": idx[1].astype(np.int64), "w": w.astype(np.float32),
                "shape1": np.array([H, nfeat]), "data": second.data, "indices": second.indices,
                "indptr": second.indptr, "shape2": np.array(second.shape)}

    try:
        key = f"corr-{file_digest(act)[:24]}-{file_digest(blend)[:24]}-v{CACHE_VERSION}"
    except OSError as e:
        raise InvalidAsset(f"{blend}: cannot read ({e.strerror})") from None
    c = cached_arrays(key, build)
    first = sp.csr_matrix((c["w"], (c["rows"], c["cols"])), shape=tuple(c["shape1"]))
    second = sp.csr_matrix((c["data"], c["indices"], c["indptr"]), shape=tuple(c["shape2"]))
    return Correctives(first, second), None


SPARSE_CORRECTIVE_KEYS = ("sparse_shape", "sparse_indptr", "sparse_vertices", "sparse_values", "sparse_scale")


def _second_layer(blend: Path, H: int, num_vertices: int) -> sp.csr_matrix:
    """The corrective second layer as a sparse (H, 3V) matrix, from either layout.

    Official (dense): ``corrective_blendshapes`` (H, V, 3) float. Compact (the embedded
    default): per hidden unit ``h`` the vertices ``sparse_vertices[sparse_indptr[h]:
    sparse_indptr[h+1]]`` with offsets ``sparse_values`` (n, 3) int × ``sparse_scale`` cm,
    and ``sparse_shape`` = (H, V, 3).
    """
    from mhr_cli.io_utils import read_npz

    a = read_npz(blend, InvalidAsset)
    if "corrective_blendshapes" in a or not set(a) & set(SPARSE_CORRECTIVE_KEYS):
        if "corrective_blendshapes" not in a:
            raise InvalidAsset(f"{blend}: missing arrays ['corrective_blendshapes'] (has {sorted(a)})")
        b = a["corrective_blendshapes"]
        if b.ndim != 3 or b.shape[0] != H or b.shape[1:] != (num_vertices, 3):
            raise InvalidAsset(f"{blend}: corrective_blendshapes has shape {b.shape}, expected ({H}, {num_vertices}, 3)")
        return sp.csr_matrix(b.reshape(H, -1).astype(np.float32))
    missing = [k for k in SPARSE_CORRECTIVE_KEYS if k not in a]
    if missing:
        raise InvalidAsset(f"{blend}: missing arrays {missing} of the sparse corrective layout")
    shape, ptr, vert, val = a["sparse_shape"], a["sparse_indptr"], a["sparse_vertices"], a["sparse_values"]
    if tuple(shape.tolist()) != (H, num_vertices, 3):
        raise InvalidAsset(f"{blend}: sparse_shape is {tuple(shape.tolist())}, expected ({H}, {num_vertices}, 3)")
    n = len(vert)
    if ptr.shape != (H + 1,) or ptr[0] != 0 or ptr[-1] != n or np.any(np.diff(ptr) < 0):
        raise InvalidAsset(f"{blend}: sparse_indptr must be ({H + 1},), non-decreasing, from 0 to {n}")
    if val.shape != (n, 3):
        raise InvalidAsset(f"{blend}: sparse_values has shape {val.shape}, expected ({n}, 3)")
    if n and (vert.min() < 0 or vert.max() >= num_vertices):
        raise InvalidAsset(f"{blend}: sparse_vertices out of range for {num_vertices} vertices")
    rows = np.repeat(np.arange(H), np.diff(ptr))
    cols = 3 * vert.astype(np.int64)[:, None] + np.arange(3)
    data = val.astype(np.float32) * np.float32(a["sparse_scale"])
    return sp.csr_matrix((data.ravel(), (np.repeat(rows, 3), cols.ravel())), shape=(H, 3 * num_vertices))


_warned: set[str] = set()


def reset_notes() -> None:
    """Forget which asset notes were shown, so the next load says them again (one CLI run = once)."""
    _warned.clear()


def _note(msg: str) -> None:
    if msg not in _warned:
        _warned.add(msg)
        warnings.warn(msg, MhrWarning, stacklevel=3)


def load_model(assets: str | Path | None = None, lod: int = 1, correctives: bool = True) -> Model:
    """Load one LOD of an MHR assets folder (``None``: ``MHR_ASSETS`` or the embedded default)."""
    folder = resolve_assets(assets)
    if not isinstance(lod, (int, np.integer)) or not 0 <= lod <= 6:
        raise InvalidAsset(f"LOD must be 0..6, got {lod!r}")
    fbx = folder / f"lod{lod}.fbx"
    if not fbx.is_file():
        raise InvalidAsset(f"{fbx}: LOD{lod} is not in the assets folder (available: "
                           f"{', '.join(f'LOD{n}' for n in available_lods(folder))})")
    a = import_fbx(fbx)
    names = [str(n) for n in a["joint_names"]]
    skel = Skeleton(names, a["parents"].astype(np.int32), a["offsets"], a["pre_rotations"], a["rest_scales"])
    model_path = find_definition(folder)
    definition = load_model_definition(model_path, names)
    S = a["blendshapes"].shape[0]
    if S < NUM_IDENTITY:
        raise InvalidAsset(f"{fbx}: {S} blendshape channels; MHR needs {NUM_IDENTITY} identity (+ expression) channels")
    bs_names = [str(n) for n in a["blendshape_names"]]
    mesh = LodMesh(lod=lod, vertices=a["vertices"], faces=a["faces"], skin_indices=a["skin_indices"],
                   skin_weights=a["skin_weights"], identity_shapes=a["blendshapes"][:NUM_IDENTITY],
                   expression_shapes=a["blendshapes"][NUM_IDENTITY:], identity_names=bs_names[:NUM_IDENTITY],
                   expression_names=bs_names[NUM_IDENTITY:],
                   uvs=a["uvs"] if len(a["uvs"]) else None, uv_faces=a["uv_faces"] if len(a["uv_faces"]) else None)
    # Bind = world transforms at zero parameters; the FBX TransformLink must agree with it.
    zero = forward_kinematics(skel.parents, skel.offsets, skel.pre_rotations,
                              np.zeros((1, skel.num_joints, 7)), skel.rest_scales, skel.levels)
    bind = zero.matrices()[0]
    tl = a["bind_world"]
    have = ~np.isnan(tl[:, 0, 0])
    notes = []
    if have.any():
        err = np.abs(tl[have] - bind[have]).max()
        if err > 1e-3:
            worst = names[int(np.flatnonzero(have)[np.argmax(np.abs(tl[have] - bind[have]).reshape(int(have.sum()), -1).max(1))])]
            notes.append(f"{fbx}: skin cluster TransformLink differs from the rest skeleton by {err:.3g} (joint '{worst}')")
    corr = None
    if correctives:
        corr, why = load_correctives(folder, lod, skel.num_joints, mesh.num_vertices)
        if why:
            notes.append(why)
    sources = {"assets": str(folder), "fbx": str(fbx), "model": str(model_path)}
    if corr is not None:
        sources["correctives"] = str(folder / f"corrective_blendshapes_lod{lod}.npz")
    for n in notes:
        _note(n)
    return Model(definition, skel, mesh, bind, corr, sources, notes)

