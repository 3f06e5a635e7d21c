"""SMPL, SMPL+H and SMPL-X body models in numpy (the ``smplx`` package's forward pass, without torch).

Model files are read as distributed: ``.npz`` (SMPL-X, SMPL+H from AMASS) or
``.pkl`` (SMPL, SMPL+H, SMPL-X). The ``.pkl`` files were written with chumpy
and scipy objects inside; they are read with a restricted unpickler that turns
chumpy ``Ch`` objects into their arrays and scipy sparse matrices into dense
arrays, and refuses every other import, so neither chumpy nor arbitrary code
is ever loaded.

The forward pass reads like the paper (and ``smplx/lbs.py``), in metres:

    v_shaped = v_template + S · betas (+ E · expression)
    J        = J_regressor · v_shaped
    v_posed  = v_shaped + P · (R(θ)[1:] − I)
    v        = Σ_k w_k · G_k(θ, J) · v_posed + transl
"""
from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli.io_utils import read_npz
from mhr_cli.errors import InvalidAsset, InvalidParameters

# Joint count → model kind; the kinematic layout follows from it.
KINDS = {24: "smpl", 52: "smplh", 55: "smplx"}
NUM_BODY_JOINTS = 21          # joints 1..21 (SMPL has 23 = 21 + 2 hand joints)
NUM_HAND_JOINTS = 15
SMPLX_SHAPE_SPACE = 300       # SMPL-X shapedirs: 300 shape + 100 expression (old files: 10 + 10)
REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


@dataclass
class SmplModel:
    """An SMPL-family model as plain arrays (metres)."""

    kind: str                      # smpl | smplh | smplx
    v_template: np.ndarray         # (V, 3)
    shapedirs: np.ndarray          # (V, 3, B)
    posedirs: np.ndarray           # (9·(J-1), 3·V)  (smplx's layout: pose features × flattened vertices)
    J_regressor: np.ndarray        # (J, V) dense
    weights: np.ndarray            # (V, J)
    parents: np.ndarray            # (J,) int64, -1 for the root
    faces: np.ndarray              # (T, 3) int64
    exprdirs: np.ndarray | None = None        # (V, 3, E) SMPL-X
    hands_components: tuple[np.ndarray, np.ndarray] | None = None  # left, right (n, 45)
    hands_mean: tuple[np.ndarray, np.ndarray] | None = None        # left, right (45,)
    gender: str = "neutral"
    source: str = ""

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    @property
    def num_vertices(self) -> int:
        return len(self.v_template)

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[2]

    @property
    def num_expression(self) -> int:
        return 0 if self.exprdirs is None else self.exprdirs.shape[2]

    @property
    def has_hands(self) -> bool:
        return self.kind in ("smplh", "smplx")


@dataclass
class SmplParams:
    """SMPL-family parameters of F frames in the model's own full-pose layout (absolute axis-angle)."""

    betas: np.ndarray                    # (1|F, B)
    full_pose: np.ndarray                # (F, J, 3) axis-angle, hand means already included
    transl: np.ndarray                   # (F, 3) metres
    expression: np.ndarray | None = None  # (1|F, E)
    gender: str | None = None
    fps: float | None = None
    source: str = ""

    @property
    def num_frames(self) -> int:
        return self.full_pose.shape[0]


@dataclass
class SmplOutput:
    vertices: np.ndarray  # (F, V, 3) metres
    joints: np.ndarray    # (F, J, 3) metres (the kinematic joints)


# -- safe unpickling ------------------------------------------------------------------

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


def _reconstructor(cls: type, base: type, state: Any) -> Any:
    """``copyreg._reconstructor`` restricted to our stand-ins (old pickle protocols use it)."""
    if not (isinstance(cls, type) and issubclass(cls, _Stand)) or base is not object:
        raise _Refused(f"refusing to reconstruct {cls!r}")
    return cls()


class _SafeUnpickler(pickle.Unpickler):
    """Allows numpy arrays, a few builtins, chumpy ``Ch`` and scipy sparse matrices (as stand-ins)."""

    def find_class(self, module: str, name: str) -> Any:
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
            from numpy._core import multiarray

            return getattr(multiarray, name)
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
            from numpy._core import numeric

            return numeric._frombuffer
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return _reconstructor
        if module in ("__builtin__", "builtins") and name in ("object", "set", "frozenset", "list", "dict",
                                                              "tuple", "bytearray"):
            import builtins

            return getattr(builtins, name)
        if module == "_codecs" and name == "encode":
            import codecs

            return codecs.encode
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
    import scipy.sparse as sp

    try:
        shape = tuple(int(s) for s in st.get("_shape", st.get("shape")))
        fmt = value.name.lstrip("_")[:3]
        if fmt == "coo":
            m = sp.coo_matrix((st["data"], (st["row"], st["col"])), shape=shape)
        else:
            cls = sp.csc_matrix if fmt == "csc" else sp.csr_matrix
            m = cls((np.asarray(st["data"]), np.asarray(st["indices"]), np.asarray(st["indptr"])), shape=shape)
        return np.asarray(m.todense())
    except (KeyError, TypeError, ValueError) as e:
        raise InvalidAsset(f"{path}: {key} is a malformed sparse matrix ({e})") from None


def read_pickle_arrays(path: str | Path) -> dict[str, Any]:
    """A model ``.pkl`` as a dict of plain numpy arrays (and strings), never importing chumpy."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InvalidAsset(f"{p}: cannot read ({e.strerror})") from None
    try:
        obj = _SafeUnpickler(io.BytesIO(data), encoding="latin1").load()
    except _Refused as e:
        raise InvalidAsset(f"{p}: not a safe SMPL model pickle ({e})") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError, MemoryError,
            UnicodeDecodeError) as e:
        raise InvalidAsset(f"{p}: truncated or corrupted pickle ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise InvalidAsset(f"{p}: the pickle holds a {type(obj).__name__}, expected a dict of model arrays")
    return {str(k): _plain(v, str(k), p) for k, v in obj.items()}


def read_model_arrays(path: str | Path) -> dict[str, Any]:
    """Raw arrays of an SMPL-family model file (``.npz`` or ``.pkl``)."""
    p = Path(path)
    if not p.is_file():
        raise InvalidAsset(f"{p}: SMPL model file not found")
    suffix = p.suffix.lower()
    if suffix == ".pkl":
        return read_pickle_arrays(p)
    if suffix == ".npz":
        return read_npz(p, InvalidAsset)  # object arrays (joint2num, part2num …) are skipped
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
        except (IndexError, TypeError, UnicodeDecodeError):
            pass
    name = path.name.lower()
    for g in ("female", "male", "neutral"):
        if g in name:
            return g
    return "neutral"


def load_smpl_model(path: str | Path, gender: str | None = None) -> SmplModel:
    """Read an SMPL, SMPL+H or SMPL-X model file (``.npz``/``.pkl``, any gender)."""
    return model_from_arrays(read_model_arrays(path), path, gender)


# -- forward pass ---------------------------------------------------------------------

def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle ``(..., 3)`` → rotation matrices ``(..., 3, 3)`` (exact, no epsilon shift)."""
    r = np.asarray(rotvec, np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    k = r / safe
    K = skew(k)
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    eye = np.broadcast_to(np.eye(3), K.shape)
    R = eye + s * K + (1 - c) * (K @ K)
    # first order near zero: I + [r]x
    return np.where(small[..., None], eye + skew(r), R)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]×`` of ``(..., 3)`` vectors."""
    v = np.asarray(v, np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices → axis-angle (robust near 0 and π)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def shaped_vertices(model: SmplModel, betas: np.ndarray, expression: np.ndarray | None = None) -> np.ndarray:
    """``v_template + S·betas (+ E·expression)`` → ``(F, V, 3)``."""
    betas = np.atleast_2d(np.asarray(betas, np.float64))
    B = betas.shape[1]
    if B > model.num_betas:
        raise InvalidParameters(f"{B} betas given but the model {model.source} has {model.num_betas}")
    v = model.v_template[None] + np.einsum("fb,vcb->fvc", betas, model.shapedirs[:, :, :B])
    if expression is not None and model.exprdirs is not None:
        e = np.atleast_2d(np.asarray(expression, np.float64))
        E = e.shape[1]
        if E > model.num_expression:
            raise InvalidParameters(f"{E} expression coefficients given but the model has {model.num_expression}")
        v = v + np.einsum("fe,vce->fvc", e, model.exprdirs[:, :, :E])
    return v


def rigid_transforms(rot: np.ndarray, joints: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chain local rotations about rest joints: world ``G`` (F,J,4,4) and skinning ``A = G·T(-J)``."""
    F, J = rot.shape[:2]
    rel = joints.copy()
    rel[:, 1:] -= joints[:, parents[1:]]
    G = np.zeros((F, J, 4, 4))
    G[..., 3, 3] = 1.0
    G[:, 0, :3, :3] = rot[:, 0]
    G[:, 0, :3, 3] = rel[:, 0]
    for j in range(1, J):
        p = parents[j]
        G[:, j, :3, :3] = G[:, p, :3, :3] @ rot[:, j]
        G[:, j, :3, 3] = G[:, p, :3, 3] + np.einsum("fab,fb->fa", G[:, p, :3, :3], rel[:, j])
    A = G.copy()
    A[..., :3, 3] -= np.einsum("fjab,fjb->fja", G[..., :3, :3], joints)
    return G, A


def forward(model: SmplModel, params: SmplParams) -> SmplOutput:
    """The SMPL-family forward pass (smplx's ``lbs``), batched over frames, float64 metres."""
    F = params.num_frames
    pose = np.asarray(params.full_pose, np.float64)
    if pose.shape[1:] != (model.num_joints, 3):
        raise InvalidParameters(f"full pose has shape {pose.shape}, the {model.kind} model needs (F, {model.num_joints}, 3)")
    v_shaped = shaped_vertices(model, params.betas, params.expression)
    if v_shaped.shape[0] == 1 and F > 1:
        v_shaped = np.broadcast_to(v_shaped, (F,) + v_shaped.shape[1:])
    joints = np.einsum("jv,fvc->fjc", model.J_regressor, v_shaped)
    rot = rodrigues(pose)
    feat = (rot[:, 1:] - np.eye(3)).reshape(F, -1)
    v_posed = v_shaped + (feat @ model.posedirs).reshape(F, -1, 3)
    G, A = rigid_transforms(rot, joints, model.parents)
    T = np.einsum("vj,fjab->fvab", model.weights, A[..., :3, :])
    verts = np.einsum("fvab,fvb->fva", T[..., :3], v_posed) + T[..., 3]
    t = np.asarray(params.transl, np.float64).reshape(-1, 1, 3)
    return SmplOutput(verts + t, G[..., :3, 3] + t)


def compose_full_pose(model: SmplModel, global_orient: np.ndarray, body_pose: np.ndarray,
                      left_hand_pose: np.ndarray | None = None, right_hand_pose: np.ndarray | None = None,
                      jaw_pose: np.ndarray | None = None, leye_pose: np.ndarray | None = None,
                      reye_pose: np.ndarray | None = None, use_pca: bool = False,
                      flat_hand_mean: bool = True) -> np.ndarray:
    """Per-part poses → the model's full pose ``(F, J, 3)`` (smplx's order; PCA hands expanded, means added).

    ``body_pose`` has 21 joints (SMPL+H/SMPL-X) or 23 (SMPL). Missing parts are zero.
    """
    go = np.asarray(global_orient, np.float64).reshape(-1, 3)
    F = go.shape[0]
    body = np.asarray(body_pose, np.float64).reshape(F, -1, 3)
    nb = {"smpl": 23}.get(model.kind, NUM_BODY_JOINTS)
    if body.shape[1] != nb:
        raise InvalidParameters(f"body_pose has {body.shape[1]} joints, the {model.kind} model needs {nb}")
    parts = [go[:, None], body]
    if model.kind == "smplx":
        for a in (jaw_pose, leye_pose, reye_pose):
            parts.append(np.zeros((F, 1, 3)) if a is None else np.asarray(a, np.float64).reshape(F, 1, 3))
    if model.has_hands:
        for side, hp in enumerate((left_hand_pose, right_hand_pose)):
            if hp is None:
                h = np.zeros((F, 3 * NUM_HAND_JOINTS))
            else:
                h = np.asarray(hp, np.float64).reshape(F, -1)
                if use_pca:
                    if model.hands_components is None:
                        raise InvalidParameters(f"PCA hand poses given but {model.source} has no hand components")
                    comps = model.hands_components[side]
                    if h.shape[1] > comps.shape[0]:
                        raise InvalidParameters(f"{h.shape[1]} hand PCA coefficients, the model has {comps.shape[0]}")
                    h = h @ comps[: h.shape[1]]
                elif h.shape[1] != 3 * NUM_HAND_JOINTS:
                    raise InvalidParameters(f"hand pose has {h.shape[1]} values, expected 45 (or PCA with use_pca)")
            if not flat_hand_mean and model.hands_mean is not None:
                h = h + model.hands_mean[side]
            parts.append(h.reshape(F, NUM_HAND_JOINTS, 3))
    return np.concatenate(parts, axis=1)


def split_full_pose(model: SmplModel, full_pose: np.ndarray) -> dict[str, np.ndarray]:
    """The inverse of :func:`compose_full_pose` (flat hand mean, no PCA): per-part ``(F, n)`` arrays."""
    fp = np.asarray(full_pose).reshape(full_pose.shape[0], -1, 3)
    F = fp.shape[0]
    out = {"global_orient": fp[:, 0].reshape(F, 3)}
    if model.kind == "smpl":
        out["body_pose"] = fp[:, 1:24].reshape(F, -1)
        return out
    out["body_pose"] = fp[:, 1:22].reshape(F, -1)
    i = 22
    if model.kind == "smplx":
        for k in ("jaw_pose", "leye_pose", "reye_pose"):
            out[k] = fp[:, i].reshape(F, 3)
            i += 1
    out["left_hand_pose"] = fp[:, i:i + 15].reshape(F, -1)
    out["right_hand_pose"] = fp[:, i + 15:i + 30].reshape(F, -1)
    return out
