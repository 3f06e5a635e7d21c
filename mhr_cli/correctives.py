"""MHR's pose correctives: joint rotations → sparse linear → ReLU → linear vertex offsets.

For joints 2..J-1, the first two columns of each joint's Euler rotation R(rx, ry, rz) minus
identity's (6 features a joint) feed a sparse first layer; its ReLU activations weight the
second layer's per-vertex offsets. The second layer is linear, so a set of activations is
also a set of blendshape weights (which is how the writers bake correctives exactly).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mhr_cli.constants import CORRECTIVE_FIRST_JOINT
from mhr_cli.rotations import euler_xyz_to_matrix


def pose_features(joint_params: np.ndarray) -> np.ndarray:
    """MHR corrective input: per joint 2..J-1, the first two columns of R(rx,ry,rz) minus identity's."""
    R = euler_xyz_to_matrix(joint_params[:, CORRECTIVE_FIRST_JOINT:, 3:6])
    feat = np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)
    feat[..., 0] -= 1.0
    feat[..., 4] -= 1.0
    return feat.reshape(joint_params.shape[0], -1)


@dataclass
class Correctives:
    """MHR's pose-corrective network: sparse linear → ReLU → linear (no biases)."""

    first: sp.csr_matrix   # (H, 6·(J-2)) float32
    second: sp.csr_matrix  # (H, 3·V) float32, rows = hidden units, columns = (vertex, xyz)

    @property
    def num_hidden(self) -> int:
        return self.first.shape[0]

    def hidden(self, features: np.ndarray) -> np.ndarray:
        """Hidden activations ``(F, H)`` = ReLU(W1 · features)."""
        h = np.asarray((self.first @ features.astype(np.float32).T).T)
        return np.maximum(h, 0.0, out=h)


