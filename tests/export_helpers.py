"""Shared helpers of the export tests: model variants, parameters, the Khronos validator."""
from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from mhr_cli.correctives import Correctives
from mhr_cli.evaluate import RigOptions, pose_rig, posed_frames
from mhr_cli.model import LodMesh, Model
from mhr_cli.params import Params
from mhr_cli.rigpose import PosedFrames, RigPose


@dataclass
class ExportCase:
    """One file to export and check: a model, its parameters, the writer's options, the extension."""

    name: str
    model: Model
    params: Params
    options: dict = field(default_factory=dict)
    suffix: str = ".glb"

TOOLS = Path(__file__).resolve().parent / "tools"
VALIDATOR = TOOLS / "validate_gltf.mjs"


def with_correctives(model: Model, reference_dir: Path, seed: int = 0, units: int = 300) -> Model:
    """``model`` with (the first ``units`` hidden units of) MHR's real corrective first layer
    and a synthetic second layer.

    The shared data has no ``corrective_blendshapes_lod{N}.npz``; the second layer here is
    random but shaped like MHR's (H × 3V, each hidden unit moving a few local vertices),
    which is all the exporters need to prove they reproduce ``evaluate``. Fewer units than
    MHR's 3000 keep the tests fast (about half of them are active in any pose).
    """
    with np.load(reference_dir / "corrective_activation.npz") as z:
        H, nfeat = z["posedirs_sparse_mask"].shape
        idx, w = z["0.sparse_indices"], z["0.sparse_weight"]
    first = sp.csr_matrix((w.astype(np.float32), (idx[0], idx[1])), shape=(H, nfeat))[:units]
    H = first.shape[0]
    rng = np.random.default_rng(seed)
    V = model.mesh.num_vertices
    rows, cols, vals = [], [], []
    for h in range(H):
        verts = rng.choice(V, size=8, replace=False)
        c = (3 * verts[:, None] + np.arange(3)).ravel()
        rows.append(np.full(c.size, h))
        cols.append(c)
        vals.append(rng.normal(0, 0.3, c.size))
    second = sp.csr_matrix((np.concatenate(vals).astype(np.float32), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(H, 3 * V))
    second.sort_indices()
    return Model(model.definition, model.skeleton, model.mesh, model.bind_world, Correctives(first, second),
                 dict(model.sources), list(model.notes))


def with_eight_influences(model: Model, seed: int = 0) -> Model:
    """``model`` whose vertices have up to 8 skin influences (like MHR's LOD0)."""
    m = model.mesh
    rng = np.random.default_rng(seed)
    V, K = m.skin_indices.shape
    J = model.skeleton.num_joints
    extra_i = np.zeros((V, 4), np.int32)
    for v in range(V):
        extra_i[v] = rng.choice(np.setdiff1d(np.arange(J), m.skin_indices[v]), size=4, replace=False)
    extra_w = rng.uniform(0.01, 0.08, (V, 4)).astype(np.float32)
    idx = np.concatenate([m.skin_indices, extra_i], axis=1)
    w = np.concatenate([m.skin_weights, extra_w], axis=1)
    w = (w / w.sum(1, keepdims=True)).astype(np.float32)
    mesh = LodMesh(m.lod, m.vertices, m.faces, idx, w, m.identity_shapes, m.expression_shapes, m.identity_names,
                   m.expression_names, m.uvs, m.uv_faces)
    return Model(model.definition, model.skeleton, mesh, model.bind_world, model.correctives,
                 dict(model.sources), list(model.notes))


def random_params(model: Model, frames: int, seed: int = 0, identity_sigma: float = 1.0,
                  pose_sigma: float = 0.25, expression_sigma: float = 0.5, fps: float | None = None) -> Params:
    """Plausible random parameters: identity shared, pose and expression per frame, scales small."""
    rng = np.random.default_rng(seed)
    P = model.num_parameters
    scale = model.definition.scale_mask()
    pose = rng.normal(0, pose_sigma, (frames, P))
    pose[:, scale] = rng.normal(0, 0.1, (1, int(scale.sum())))  # one skeleton scale for the sequence
    ident = rng.normal(0, identity_sigma, (1, model.mesh.identity_shapes.shape[0]))
    expr = np.abs(rng.normal(0, expression_sigma, (frames, model.mesh.expression_shapes.shape[0])))
    return Params(ident, pose, expr, fps, f"random(seed={seed})")


def rig(models: Model | dict[int, Model], params: Params, fps: float = 30.0, provenance: dict | None = None,
        **options) -> RigPose:
    """The rigged writers' input (``pose_rig``) for ``models`` and ``params`` with RigOptions ``options``."""
    return pose_rig(models, params, RigOptions(fps=fps, **options), provenance)


def frames(model: Model, params: Params, correctives: bool = True) -> PosedFrames:
    """The posed-mesh writers' input for ``model`` and ``params``."""
    return posed_frames(model, params, correctives)


def coefficients(weights: np.ndarray, morphs: list[dict]) -> dict[str, np.ndarray]:
    """MHR's coefficients back from a file's morph weights (``(..., M)``) and its morph records
    (name, source, scale): a unit-range pair ``x_pos``/``x_neg`` adds up to ``x``'s coefficient."""
    weights = np.asarray(weights, np.float64)
    out: dict[str, np.ndarray] = {}
    for k, m in enumerate(morphs):
        out[m["source"]] = out.get(m["source"], 0.0) + weights[..., k] * m["scale"]
    return out


def validator_available() -> bool:
    return shutil.which("node") is not None and (TOOLS / "node_modules" / "gltf-validator").is_dir()


def validate(paths: list[Path]) -> dict[str, dict]:
    """Khronos glTF-Validator reports by file (runs ``node tests/tools/validate_gltf.mjs``)."""
    assert validator_available(), ("the Khronos glTF-Validator is not installed: run "
                                   "`npm ci --prefix tests/tools` (needs node)")
    out = subprocess.run(["node", str(VALIDATOR), *map(str, paths)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return {r["file"]: r["report"] for r in json.loads(out.stdout)}


def sub_lod(model: Model, lod: int, step: int, uvs: bool = True) -> Model:
    """A coarser stand-in LOD cut from ``model`` (every ``step``-th face), sharing its skeleton;
    ``uvs``: keep the UV layout (its faces cut alike)."""
    faces = model.mesh.faces[::step]
    used = np.unique(faces)
    remap = np.full(model.mesh.num_vertices, -1, np.int64)
    remap[used] = np.arange(len(used))
    m = model.mesh
    uv_faces = m.uv_faces[::step] if uvs and m.uv_faces is not None else None
    mesh = LodMesh(lod, m.vertices[used], remap[faces].astype(np.int32), m.skin_indices[used], m.skin_weights[used],
                   m.identity_shapes[:, used], m.expression_shapes[:, used], m.identity_names, m.expression_names,
                   m.uvs if uvs else None, uv_faces)
    return Model(model.definition, model.skeleton, mesh, model.bind_world, None, model.sources,
                 model.notes if uvs else None)
