"""The model's equations written plainly: the tests' reference for the fast paths.

``linear_blend_skinning`` and ``blend_shapes`` read like the MHR paper (and smplx's ``lbs``);
``Model.evaluate`` must agree with them. They are not used at run time.
"""
from __future__ import annotations

import numpy as np

from mhr_cli.correctives import Correctives, pose_features


def blend_shapes(base: np.ndarray, shapes: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """``base (V,3) + Σ_s coeffs[f,s] · shapes[s]`` → ``(F, V, 3)``."""
    S, V, _ = shapes.shape
    return base[None] + (coeffs @ shapes.reshape(S, V * 3)).reshape(-1, V, 3)


def linear_blend_skinning(rest: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray,
                          transforms: np.ndarray) -> np.ndarray:
    """Reference LBS: ``v' = Σ_k w_k · T[j_k] · v`` with ``transforms (F, J, 4, 4)``, rest ``(F|1, V, 3)``."""
    rest = np.asarray(rest, dtype=np.float64)
    if rest.ndim == 2:
        rest = rest[None]
    F = transforms.shape[0]
    out = np.zeros((F, rest.shape[1], 3))
    for k in range(skin_indices.shape[1]):
        T = transforms[:, skin_indices[:, k]]  # (F, V, 4, 4)
        moved = np.einsum("fvab,fvb->fva", T[..., :3, :3], rest) + T[..., :3, 3]
        out += skin_weights[None, :, k, None] * moved
    return out


def corrective_offsets(correctives: Correctives, joint_params: np.ndarray) -> np.ndarray:
    """Reference corrective vertex offsets ``(F, V, 3)`` for joint parameters ``(F, J, 7)``."""
    h = correctives.hidden(pose_features(joint_params))
    out = np.asarray((correctives.second.T @ h.T).T)
    return out.reshape(joint_params.shape[0], -1, 3)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume (positive when the faces wind outwards)."""
    v = np.asarray(vertices, np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)
