"""SMPL, SMPL+H and SMPL-X body models in numpy (the ``smplx`` package's forward pass, without torch).

Model files are read by :mod:`mhr_cli.smpl.model_file`.

The forward pass reads like the paper (and ``smplx/lbs.py``), in metres:

    v_shaped = v_template + S · betas (+ E · expression)
    J        = J_regressor · v_shaped
    v_posed  = v_shaped + P · (R(θ)[1:] − I)
    v        = Σ_k w_k · G_k(θ, J) · v_posed + transl
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mhr_cli.errors import InvalidParameters

# Joint count → model kind; the kinematic layout follows from it.
KINDS = {24: "smpl", 52: "smplh", 55: "smplx"}
NUM_BODY_JOINTS = 21          # joints 1..21 (SMPL has 23 = 21 + 2 hand joints)
NUM_HAND_JOINTS = 15
SMPLX_SHAPE_SPACE = 300       # SMPL-X shapedirs: 300 shape + 100 expression (old files: 10 + 10)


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
