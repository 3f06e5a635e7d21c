"""Pose correctives in MHR's architecture, fitted to dual-quaternion skinning of the same rig.

Layer 1 (``corrective_activation.npz``): 125 joints × 6 pose features → 3000
hidden units, 24 per joint, each reading only its own joint:
``ReLU(s·ω_a + c·q)`` with ``ω_a`` the joint's rotation about axis a (from
the 6D features), ``s = ±1``, ``q = (1 - R00) + (1 - R11)`` (grows with the
angle squared) and ``c`` in {0, -0.5, 0.5, 1.5}: a small basis of
piecewise-smooth functions of each rotation.

Layer 2 (``corrective_blendshapes_lod{N}.npz``): for the main joints, a ridge
regression of rest-space offsets so that LBS(rest + offsets) matches DQS on
poses sampled one joint at a time within the limits; each joint's outputs are
confined to the vertices its neighbourhood skins. Other units have no outputs.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from mhr_cli.constants import CORRECTIVE_FIRST_JOINT
from mhr_cli.correctives import pose_features
from mhr_cli.rotations import matrix_to_quaternion

UNITS_PER_JOINT = 24
KEEP_CM = 0.01  # per unit of activation; smaller outputs are dropped (the layer stays sparse)
_C = (0.0, -0.5, 0.5, 1.5)


def first_layer(num_joints: int) -> sp.csr_matrix:
    """The fixed sparse first layer ``(24·(J-2), 6·(J-2))``."""
    J = num_joints - CORRECTIVE_FIRST_JOINT
    # Feature order per joint: (R00-1, R10, R20, R01, R11-1, R21).
    omega = {0: {5: 1.0}, 1: {2: -1.0}, 2: {1: 0.5, 3: -0.5}}
    q = {0: -1.0, 4: -1.0}
    rows, cols, vals = [], [], []
    for j in range(J):
        u = UNITS_PER_JOINT * j
        for axis in range(3):
            for s in (1.0, -1.0):
                for c in _C:
                    coef: dict[int, float] = {k: s * w for k, w in omega[axis].items()}
                    for k, w in q.items():
                        coef[k] = coef.get(k, 0.0) + c * w
                    for k, w in sorted(coef.items()):
                        if w != 0:
                            rows.append(u), cols.append(6 * j + k), vals.append(w)
                    u += 1
    return sp.csr_matrix((np.array(vals, np.float32), (rows, cols)), shape=(UNITS_PER_JOINT * J, 6 * J))


def dual_quaternion_skinning(rest: np.ndarray, idx: np.ndarray, w: np.ndarray, A: np.ndarray) -> np.ndarray:
    """DQS of ``rest (V, 3)`` with rigid skinning transforms ``A (F, J, 4, 4)`` → ``(F, V, 3)``."""
    R = A[..., :3, :3]
    t = A[..., :3, 3]
    q = matrix_to_quaternion(R)  # (F, J, 4) x y z w
    qv, qw = q[..., :3], q[..., 3:]
    # dual part = 0.5 * (t, 0) ⊗ q
    dv = 0.5 * (qw * t + np.cross(t, qv))
    dw = -0.5 * np.sum(t * qv, -1, keepdims=True)
    Q = np.concatenate([qv, qw], -1)[:, idx]   # (F, V, K, 4)
    D = np.concatenate([dv, dw], -1)[:, idx]
    sign = np.sign(np.sum(Q * Q[:, :, :1], -1, keepdims=True))
    sign[sign == 0] = 1.0
    wq = (w[None, :, :, None] * sign)
    b0 = (wq * Q).sum(2)
    be = (wq * D).sum(2)
    norm = np.linalg.norm(b0, axis=-1, keepdims=True)
    b0, be = b0 / norm, be / norm
    r, r0 = b0[..., :3], b0[..., 3:]
    e, e0 = be[..., :3], be[..., 3:]
    p = rest[None]
    rot = p + 2 * np.cross(r, np.cross(r, p) + r0 * p)
    trans = 2 * (r0 * e - e0 * r + np.cross(r, e))
    return rot + trans


def _blend_rotations(idx: np.ndarray, w: np.ndarray, A: np.ndarray) -> np.ndarray:
    return np.einsum("vk,fvkab->fvab", w, A[:, idx, :3, :3])


# Joints that get fitted outputs, with the parameters that move them.
def fitted_joints() -> list[tuple[str, list[str]]]:
    out = [(f"c_spine{k}", [f"spine{k}_rx_flexible", f"spine{k}_ry_flexible", f"spine{k}_rz_flexible"]) for k in range(4)]
    out += [("c_neck", ["neck_twist", "neck_lean", "neck_bend"]), ("c_head", ["head_twist", "head_lean", "head_bend"])]
    for s in ("l", "r"):
        out += [(f"{s}_clavicle", [f"{s}_clavicle_rx", f"{s}_clavicle_ry", f"{s}_clavicle_rz"]),
                (f"{s}_uparm", [f"{s}_uparm_twist", f"{s}_uparm_ry", f"{s}_uparm_rz"]),
                (f"{s}_lowarm", [f"{s}_elbow_bend"]),
                (f"{s}_wrist", [f"{s}_wrist_ry", f"{s}_wrist_rz"]),
                (f"{s}_upleg", [f"{s}_upleg_twist", f"{s}_upleg_ry", f"{s}_upleg_rz"]),
                (f"{s}_lowleg", [f"{s}_knee_bend"]),
                (f"{s}_talocrural", [f"{s}_foot_bend"])]
    return out


def _neighbourhood(names: list[str], parents: np.ndarray, joint: str, radius: int = 2) -> list[int]:
    """Joints within ``radius`` steps of ``joint`` in the skeleton tree."""
    adj: dict[int, set[int]] = {i: set() for i in range(len(names))}
    for i, p in enumerate(parents):
        if p >= 0:
            adj[i].add(int(p))
            adj[int(p)].add(i)
    near = {names.index(joint)}
    for _ in range(radius):
        near |= {k for i in near for k in adj[i]}
    return sorted(near)


MIN_CORRECTION_CM = 0.05  # vertices whose LBS-DQS gap never exceeds this get no corrective
MAX_UNITS = 8             # fitted units per joint (chosen greedily among the 24)


def _greedy_units(H: np.ndarray, D: np.ndarray, k: int, lam: float, ids: np.ndarray) -> np.ndarray:
    """Forward selection of up to ``k`` columns of ``H`` that best explain ``D`` (ridge least squares)."""
    chosen: list[int] = []
    for _ in range(min(k, H.shape[1])):
        best, best_err = None, np.inf
        for c in range(H.shape[1]):
            if c in chosen:
                continue
            Hs = H[:, chosen + [c]]
            X = np.linalg.solve(Hs.T @ Hs + lam * np.eye(Hs.shape[1]), Hs.T @ D)
            err = float(((D - Hs @ X) ** 2).sum())
            if err < best_err - 1e-12:
                best, best_err = c, err
        if best is None:
            break
        chosen.append(best)
    return np.array(sorted(ids[c] for c in chosen), int)


def fit_correctives(model, rng_seed: int = 7, samples: int = 40, ridge: float = 1e-3
                    ) -> tuple[sp.csr_matrix, sp.csr_matrix, dict[str, float]]:
    """Fit the second layer on LOD1 (``model``: a Model without correctives). Returns (W1, W2, report)."""
    rng = np.random.default_rng(rng_seed)
    names = model.skeleton.names
    parents = model.skeleton.parents
    m = model.mesh
    V = m.num_vertices
    W1 = first_layer(len(names))
    lo, hi, _ = model.definition.limit_arrays()
    rest = m.vertices
    W_dense = np.zeros((V, len(names)))
    np.put_along_axis(W_dense, m.skin_indices.astype(np.int64), m.skin_weights.astype(np.float64), 1)
    blocks_r, blocks_c, blocks_v = [], [], []
    err_before, err_after = [], []
    for joint, params in fitted_joints():
        cols = [model.definition.index(p) for p in params]
        P = np.zeros((samples, model.num_parameters))
        for c in cols:
            P[:, c] = rng.uniform(lo[c], hi[c], samples)
        jp = model.joint_parameters(P)
        state = model.skeleton_state(jp)
        A = model.skinning_transforms(state)
        lbs = model.evaluate(pose=P, correctives=False).vertices.astype(np.float64)
        dqs = dual_quaternion_skinning(rest, m.skin_indices, m.skin_weights.astype(np.float64), A)
        region = np.flatnonzero(W_dense[:, _neighbourhood(names, parents, joint)].sum(1) > 0.02)
        Rb = _blend_rotations(m.skin_indices[region], m.skin_weights[region].astype(np.float64), A)
        resid = (dqs - lbs)[:, region]
        D = np.linalg.solve(Rb, resid[..., None])[..., 0]   # rest-space offsets (samples, n, 3)
        # Only where the two skinnings really differ (keeps each joint's outputs local and small).
        err_before.append(float(np.sqrt((D ** 2).sum(2).mean())))
        big = np.linalg.norm(D, axis=2).max(0) > MIN_CORRECTION_CM
        n_region = len(region)
        dropped = float((D[:, ~big] ** 2).sum())
        region, D = region[big], D[:, big].reshape(samples, -1)
        H = np.asarray((W1 @ pose_features(jp).T).T)
        H = np.maximum(H, 0)
        u0 = UNITS_PER_JOINT * (names.index(joint) - CORRECTIVE_FIRST_JOINT)
        Hj = H[:, u0:u0 + UNITS_PER_JOINT]
        # Units that ever fire, without duplicates (for a 1-DOF joint several units see the same q).
        _, first = np.unique(np.round(Hj, 6), axis=1, return_index=True)
        active = np.array(sorted(u for u in first if np.abs(Hj[:, u]).max() > 1e-6), int)
        active = _greedy_units(Hj[:, active], D, MAX_UNITS, ridge * samples, active)
        Ha = Hj[:, active]
        X = np.linalg.solve(Ha.T @ Ha + ridge * samples * np.eye(len(active)), Ha.T @ D)  # (a, 3n)
        fit = Ha @ X
        err_after.append(float(np.sqrt((((D - fit) ** 2).sum() + dropped) / (samples * n_region))))
        X = X.reshape(len(active), len(region), 3)
        for a, unit in enumerate(active):
            keep = np.linalg.norm(X[a], axis=1) > KEEP_CM
            vi = region[keep]
            for k in range(3):
                blocks_r.append(np.full(len(vi), u0 + unit))
                blocks_c.append(3 * vi + k)
                blocks_v.append(X[a][keep, k])
    W2 = sp.csr_matrix((np.concatenate(blocks_v).astype(np.float32),
                        (np.concatenate(blocks_r), np.concatenate(blocks_c))), shape=(W1.shape[0], 3 * V))
    report = {"rms_offset_lbs_vs_dqs_cm": float(np.mean(err_before)),
              "rms_offset_after_fit_cm": float(np.mean(err_after))}
    return W1, W2, report
