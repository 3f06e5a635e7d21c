"""Synthetic SMPL / SMPL+H / SMPL-X model files in the distributed layouts (for tests only).

The licensed model files are never available; these are random but
well-formed arrays with the real kinematic trees, written as ``.npz`` (as
SMPL-X and AMASS's SMPL+H are distributed) or as a chumpy-era ``.pkl``
(``v_template``/``shapedirs`` as chumpy ``Ch`` objects, ``J_regressor`` as a
scipy sparse matrix) produced without chumpy.
"""
from __future__ import annotations

import contextlib
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse as sp

NUM_JOINTS = {"smpl": 24, "smplh": 52, "smplx": 55}
SMPL_BODY_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]  # joints 0..21


def parents_for(kind: str) -> np.ndarray:
    """The real kinematic tree of each model kind."""
    par = list(SMPL_BODY_PARENTS)
    if kind == "smpl":
        return np.array(par + [20, 21])

    def hand(wrist: int, base: int) -> list[int]:
        out = []
        for k in range(5):
            out += [wrist, base + 3 * k, base + 3 * k + 1]
        return out

    if kind == "smplh":
        return np.array(par + hand(20, 22) + hand(21, 37))
    return np.array(par + [15, 15, 15] + hand(20, 25) + hand(21, 40))


def synthetic_arrays(kind: str, num_vertices: int = 300, num_betas: int = 10, num_expression: int = 10,
                     seed: int = 0, template: np.ndarray | None = None, faces: np.ndarray | None = None,
                     ) -> dict[str, np.ndarray]:
    """Random, well-formed model arrays in the distributed layout."""
    rng = np.random.default_rng(seed)
    J = NUM_JOINTS[kind]
    V = num_vertices if template is None else len(template)
    v = rng.normal(0, 0.3, (V, 3)) if template is None else np.asarray(template, np.float64)
    B = num_betas + (num_expression if kind == "smplx" else 0)
    shapedirs = rng.normal(0, 0.01, (V, 3, B))
    posedirs = rng.normal(0, 0.002, (V, 3, 9 * (J - 1)))
    # sparse, non-negative skin weights (up to 4 joints per vertex), rows sum to 1
    weights = np.zeros((V, J))
    for i in range(V):
        js = rng.choice(J, size=4, replace=False)
        weights[i, js] = rng.random(4) + 0.05
    weights /= weights.sum(1, keepdims=True)
    # each joint regressed from a few vertices
    jreg = np.zeros((J, V))
    for j in range(J):
        vs = rng.choice(V, size=6, replace=False)
        jreg[j, vs] = rng.random(6) + 0.1
    jreg /= jreg.sum(1, keepdims=True)
    parents = parents_for(kind)
    kt = np.zeros((2, J), np.int64)
    kt[0] = parents
    kt[0, 0] = 4294967295  # as in the distributed files (uint32 -1)
    kt[1] = np.arange(J)
    f = rng.integers(0, V, (2 * V, 3)) if faces is None else np.asarray(faces)
    out = {"v_template": v, "shapedirs": shapedirs, "posedirs": posedirs, "J_regressor": jreg,
           "weights": weights, "kintree_table": kt.astype(np.int64), "f": f.astype(np.uint32)}
    if kind != "smpl":
        for side in "lr":
            out[f"hands_components{side}"] = np.linalg.qr(rng.normal(size=(45, 45)))[0]
            out[f"hands_mean{side}"] = rng.normal(0, 0.2, 45)
            out[f"hands_coeffs{side}"] = rng.normal(size=(10, 45))
    if kind == "smplx":
        out["lmk_faces_idx"] = rng.integers(0, len(f), 51).astype(np.int64)
        bc = rng.random((51, 3))
        out["lmk_bary_coords"] = bc / bc.sum(1, keepdims=True)
    return out


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    np.savez(path, **arrays)
    return path


@contextlib.contextmanager
def _fake_chumpy():
    """A stand-in ``chumpy.ch.Ch`` class so that pickles name it exactly as the real files do."""
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    pkg = types.ModuleType("chumpy")
    mod = types.ModuleType("chumpy.ch")

    class Ch:  # the pickled state of a plain chumpy array is its __dict__ with 'x'
        pass

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    mod.Ch = Ch
    pkg.ch = mod
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, mod
    try:
        yield Ch
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def write_chumpy_pkl(path: Path, arrays: dict[str, np.ndarray], protocol: int = 2) -> Path:
    """A ``.pkl`` as the chumpy-era SMPL files: Ch objects and a scipy sparse ``J_regressor``."""
    with _fake_chumpy() as Ch:
        data = dict(arrays)
        for key in ("v_template", "shapedirs"):
            ch = Ch()
            ch.__dict__.update({"x": np.asarray(arrays[key]), "_dirty_vars": set(), "_itr": None,
                                "_depends_on_deps": {}, "_make_dense": False, "_make_sparse": False})
            data[key] = ch
        data["J_regressor"] = sp.csc_matrix(arrays["J_regressor"])
        data["bs_style"] = "lbs"
        data["bs_type"] = "lrotmin"
        path.write_bytes(pickle.dumps(data, protocol=protocol))
    return path


def random_pose(kind: str, frames: int, seed: int = 1, scale: float = 0.4) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, scale, (frames, NUM_JOINTS[kind], 3))


# -- an SMPL-X model built on an MHR model's rest surface (for round trips) -------------------

SMPLX_FROM_MHR = {
    0: "root", 1: "l_upleg", 2: "r_upleg", 3: "c_spine0", 4: "l_lowleg", 5: "r_lowleg", 6: "c_spine1",
    7: "l_foot", 8: "r_foot", 9: "c_spine3", 10: "l_ball", 11: "r_ball", 12: "c_neck", 13: "l_clavicle",
    14: "r_clavicle", 15: "c_head", 16: "l_uparm", 17: "r_uparm", 18: "l_lowarm", 19: "r_lowarm",
    20: "l_wrist", 21: "r_wrist", 22: "c_jaw", 23: "l_eye", 24: "r_eye",
}
for _side, _base in (("l", 25), ("r", 40)):
    for _k, _finger in enumerate(("index", "middle", "pinky", "ring", "thumb")):
        for _i in range(3):
            SMPLX_FROM_MHR[_base + 3 * _k + _i] = f"{_side}_{_finger}{_i + 1}"


def smplx_arrays_from_mhr(model, vertices: np.ndarray, faces: np.ndarray, num_betas: int = 10,  # noqa: ANN001
                          num_expression: int = 10) -> dict[str, np.ndarray]:
    """SMPL-X arrays whose template is ``vertices``/``faces`` (cm, MHR's rest pose) on ``model``'s body.

    Skin weights are MHR's, grouped onto the SMPL-X joints (each MHR joint goes to its nearest
    ancestor that SMPL-X has) and transferred by closest point; the joint regressor reproduces
    MHR's rest joints; shape and expression directions are MHR's first blendshapes; no pose
    correctives. Units are metres, as in the real files.
    """
    from mhr_cli.formats.mapping import build_mapping

    sk, mesh = model.skeleton, model.mesh
    index = {n: i for i, n in enumerate(sk.names)}
    group = np.full(sk.num_joints, -1)
    for s, name in SMPLX_FROM_MHR.items():
        group[index[name]] = s
    for j in range(sk.num_joints):  # parents precede children
        if group[j] < 0:
            group[j] = group[sk.parents[j]] if sk.parents[j] >= 0 else 0
    Vm = mesh.num_vertices
    wm = np.zeros((Vm, 55))
    np.add.at(wm, (np.repeat(np.arange(Vm), mesh.skin_indices.shape[1]), group[mesh.skin_indices].ravel()),
              mesh.skin_weights.ravel())
    mp, _ = build_mapping(mesh.vertices, mesh.faces, vertices)
    weights = mp.apply(mesh.faces, wm)
    weights = np.maximum(weights, 0)
    weights /= weights.sum(1, keepdims=True)
    v = np.asarray(vertices, np.float64)
    jpos = np.stack([model.bind_world[index[SMPLX_FROM_MHR[s]], :3, 3] for s in range(55)])
    # Like SMPL's regressor: non-negative weights on vertices around each joint (those the joint
    # and its parent move, plus the nearest ones), reproducing the rest joint (NNLS). Convex
    # weights keep the joints inside the body when the shape changes.
    from scipy.optimize import nnls

    par = parents_for("smplx")
    jreg = np.zeros((55, len(v)))
    dist = np.linalg.norm(v[None] - jpos[:, None], axis=2)
    for s in range(55):
        ring = weights[:, s] + (weights[:, par[s]] if par[s] >= 0 else 0) > 0.3
        cand = np.union1d(np.flatnonzero(ring & (dist[s] < 2 * np.sort(dist[s])[min(40, len(v) - 1)])),
                          np.argsort(dist[s])[:30])
        A = np.vstack([v[cand].T, 100.0 * np.ones(len(cand))])  # the sum-to-one row weighs heavily
        jreg[s, cand] = nnls(A, np.append(jpos[s], 100.0))[0]
    ids = mp.apply(mesh.faces, np.moveaxis(mesh.identity_shapes[:num_betas], 0, -1).reshape(Vm, -1))
    exs = mp.apply(mesh.faces, np.moveaxis(mesh.expression_shapes[:num_expression], 0, -1).reshape(Vm, -1))
    shapedirs = np.concatenate([ids.reshape(len(v), 3, num_betas), exs.reshape(len(v), 3, num_expression)], 2)
    kt = np.zeros((2, 55), np.int64)
    kt[0] = parents_for("smplx")
    kt[1] = np.arange(55)
    eye = np.eye(45)
    return {"v_template": v / 100, "shapedirs": shapedirs / 100, "posedirs": np.zeros((len(v), 3, 9 * 54)),
            "J_regressor": jreg, "weights": weights, "kintree_table": kt, "f": np.asarray(faces, np.uint32),
            "hands_componentsl": eye, "hands_componentsr": eye, "hands_meanl": np.zeros(45),
            "hands_meanr": np.zeros(45)}


def unrelated_smplx_poses(frames: int, seed: int = 1) -> np.ndarray:
    """SMPL-X poses ``(F, 55, 3)`` unrelated to each other (bent limbs, root at rest): a warm start
    from the previous frame is a poor start, the case a sequence fit must detect."""
    poses = random_pose("smplx", frames, seed=seed, scale=0.6)
    poses[:, 0] = 0.0
    poses[:, 22:] *= 0.2  # jaw, eyes and fingers near rest
    return poses
