"""Regenerate ``sample_assets/`` (the embedded default model) from scratch, deterministically.

    python -m mhr_cli.sample [-o DIR]      or      mhr sample [-o DIR]

Steps: skeleton and ``.model`` → implicit body → dense iso-surface → LOD1
(simplified, relaxed) → LOD0 (Loop subdivision) and LOD2..6 (simplified) →
skin weights, UV layout, identity and expression shapes on LOD1 →
barycentric transfer to every LOD → pose correctives fitted on LOD1 and
transferred → files in MHR's release layout.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

from mhr_cli.definition import parse_model_definition
from mhr_cli.files import npz_bytes, write_bytes_atomic
from mhr_cli.formats.correctives import compact_second_layer
from mhr_cli.evaluate import RigOptions, pose_rig
from mhr_cli.formats.fbx.writer import FbxOptions, write_fbx
from mhr_cli.formats.mapping import build_mapping
from mhr_cli.model import LodMesh, Model, Skeleton
from mhr_cli.params import load_params
from mhr_cli.sample.body import body_primitives
from mhr_cli.sample.correctives import fit_correctives
from mhr_cli.sample.implicit import mesh_field
from mhr_cli.sample.lods import build_lods
from mhr_cli.sample.parameters import model_definition_text
from mhr_cli.sample.shapes import SPARSE_EPS, expression_shapes, identity_shapes
from mhr_cli.sample.skeleton import build_skeleton
from mhr_cli.sample.uvs import subdivided_uvs, transfer_uvs, uv_layout
from mhr_cli.sample.weights import heat_weights, sparsify
from mhr_cli.formats.meshdata import vertex_normals


VOXEL = 0.25           # cm, iso-surface grid (resolves the gaps between fingers)
CORRECTIVE_QUANTUM = 1e-3  # cm, storage step of the corrective offsets (int16)
MAX_INFLUENCES = {0: 8, 1: 4, 2: 4, 3: 4, 4: 4, 5: 4, 6: 4}
MODEL_FILE = "compact_v6_1.model"


@dataclass
class SampleData:
    """Everything generated, in memory (per LOD: mesh, skin, shapes, corrective second layer)."""

    skeleton: object
    model_text: str
    lods: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    identity_names: list[str] = field(default_factory=list)
    expression_names: list[str] = field(default_factory=list)
    first_layer: sp.csr_matrix | None = None
    second_layers: dict[int, sp.csr_matrix] = field(default_factory=dict)
    report: dict[str, float] = field(default_factory=dict)


def _rig_model(skel, definition_text: str, lod: dict[str, np.ndarray], lod_index: int = 1):
    """An in-memory Model of one LOD (no correctives), for fitting and checks."""
    d = parse_model_definition(definition_text, list(skel.names))
    J = len(skel.names)
    sk = Skeleton(list(skel.names), skel.parents, skel.offsets, skel.pre_rotations, np.ones(J))
    mesh = LodMesh(lod_index, lod["vertices"], lod["faces"], lod["skin_indices"], lod["skin_weights"],
                   lod["identity"], lod["expression"])
    return Model(d, sk, mesh, sk.bind())


def _transfer_sparse(X: np.ndarray, M: sp.csr_matrix, eps: float) -> np.ndarray:
    """Per-vertex shapes ``(S, V1, 3)`` through a mapping matrix ``(Vn, V1)``, small values dropped."""
    S, V1, _ = X.shape
    out = (M @ X.transpose(1, 0, 2).reshape(V1, -1)).reshape(-1, S, 3).transpose(1, 0, 2).astype(np.float32)
    out[np.linalg.norm(out, axis=2) < eps] = 0.0
    return out


def _second_layer(W2: sp.csr_matrix, M: sp.csr_matrix) -> sp.csr_matrix:
    """The LOD1 second corrective layer ``W2`` (H, 3·V1) carried to a LOD by its mapping ``M`` (Vn, V1),
    interleaved per vertex and quantised."""
    H = W2.shape[0]
    parts = [(W2[:, k::3] @ M.T).tocsr() for k in range(3)]  # (H, Vn) per axis
    Vn = M.shape[0]
    dense_rows = sp.hstack(parts).tocsr()  # (H, 3·Vn) blocked by axis; re-interleave below
    coo = dense_rows.tocoo()
    axis, vert = coo.col // Vn, coo.col % Vn
    X = sp.csr_matrix((coo.data, (coo.row, 3 * vert + axis)), shape=(H, 3 * Vn))
    X.sum_duplicates()
    q = np.round(X.data / CORRECTIVE_QUANTUM)
    X.data = (q * CORRECTIVE_QUANTUM).astype(np.float32)
    X.eliminate_zeros()
    return X


def generate(log: Callable[[str], None] = print) -> SampleData:
    """Build the whole sample model in memory."""
    t0 = time.perf_counter()
    stamp = lambda what: log(f"[{time.perf_counter() - t0:6.1f} s] {what}")  # noqa: E731
    skel = build_skeleton()
    text = model_definition_text(skel)
    prims = body_primitives(skel)
    stamp(f"skeleton ({len(skel.names)} joints) and model definition; meshing the implicit surface "
          "(the longest stage: minutes)")
    dense_v, dense_f = mesh_field(prims, VOXEL)
    stamp(f"iso-surface: {len(dense_v)} vertices")
    meshes = build_lods(dense_v, dense_f, prims)
    stamp("LODs: " + ", ".join(f"LOD{n} {len(v)}" for n, (v, _) in sorted(meshes.items())))
    v1, f1 = meshes[1]
    W1 = heat_weights(v1, f1, prims, skel)
    n1 = vertex_normals(v1, f1)
    id_names, ident = identity_shapes(v1, n1, W1, skel)
    ex_names, expr = expression_shapes(v1, n1, W1, skel)
    stamp("skin weights, 45 identity and 72 expression shapes on LOD1")
    layout = uv_layout(v1, f1, W1, skel)
    stamp(f"UV layout: {len(layout.chart_names)} charts, {len(layout.uvs)} UV vertices on LOD1")
    data = SampleData(skel, text, identity_names=id_names, expression_names=ex_names)
    maps: dict[int, sp.csr_matrix] = {}
    for n, (v, f) in sorted(meshes.items()):
        if n == 1:
            M = sp.identity(len(v1), format="csr")
        else:
            mapping, _ = build_mapping(v1, f1, v)
            M = mapping.matrix(len(v1), f1)
        maps[n] = M
        W = np.clip(M @ W1, 0.0, None)
        idx, w = sparsify(W / W.sum(1, keepdims=True), MAX_INFLUENCES[n])
        if n == 1:
            uvs, uv_faces = layout.uvs, layout.uv_faces
        elif n == 0:
            uvs, uv_faces = subdivided_uvs(layout)
        else:
            uvs, uv_faces = transfer_uvs(layout, v1, f1, v, f)
        data.lods[n] = {"vertices": v, "faces": f.astype(np.int32), "skin_indices": idx, "skin_weights": w,
                        "uvs": uvs, "uv_faces": uv_faces,
                        "identity": ident if n == 1 else _transfer_sparse(ident, M, SPARSE_EPS),
                        "expression": expr if n == 1 else _transfer_sparse(expr, M, SPARSE_EPS)}
    stamp("barycentric transfer to every LOD")
    model1 = _rig_model(skel, text, data.lods[1])
    W1c, W2, report = fit_correctives(model1)
    data.first_layer = W1c
    data.report.update(report)
    stamp(f"correctives fitted: rms offset {report['rms_offset_lbs_vs_dqs_cm']:.3f} -> "
          f"{report['rms_offset_after_fit_cm']:.3f} cm")
    for n, M in maps.items():
        data.second_layers[n] = _second_layer(W2, M)
    stamp("correctives transferred to every LOD")
    data.report["generation_seconds"] = time.perf_counter() - t0
    return data


def write_sample(data: SampleData, out: str | Path) -> list[Path]:
    """Write the generated model in MHR's release layout (atomic, deterministic files).

    Each ``lod{N}.fbx`` is the export writer's FBX of that LOD at rest, with every shape a
    blendshape channel (float32 geometry and no normals keep the embedded model small).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    skel = data.skeleton
    J = len(skel.names)
    sk = Skeleton(list(skel.names), skel.parents, skel.offsets, skel.pre_rotations, np.ones(J))
    definition = parse_model_definition(data.model_text, list(skel.names))
    # committed files: small (float32, zlib level 6) rather than fast to write
    fbx_options = FbxOptions(creator="mhr sample generator", normals=False, mesh_dtype=np.float32, compress_level=6)
    written = []
    for n, lod in sorted(data.lods.items()):
        mesh = LodMesh(n, lod["vertices"], lod["faces"], lod["skin_indices"], lod["skin_weights"], lod["identity"],
                       lod["expression"], list(data.identity_names), list(data.expression_names), lod["uvs"],
                       lod["uv_faces"])
        model = Model(definition, sk, mesh, sk.bind())
        rig = pose_rig(model, load_params(None, model), RigOptions(morph_range="signed"))
        path = out / f"lod{n}.fbx"
        write_fbx(path, rig, options=fbx_options)
        written.append(path)
        arrays = compact_second_layer(data.second_layers[n], len(lod["vertices"]), CORRECTIVE_QUANTUM)
        path = out / f"corrective_blendshapes_lod{n}.npz"
        write_bytes_atomic(path, npz_bytes(arrays, compress=True))
        written.append(path)
    W1 = data.first_layer.tocoo()
    order = np.lexsort((W1.col, W1.row))
    mask = np.zeros(W1.shape, bool)
    mask[W1.row, W1.col] = True
    path = out / "corrective_activation.npz"
    write_bytes_atomic(path, npz_bytes({"posedirs_sparse_mask": mask,
                                        "0.sparse_indices": np.stack([W1.row[order], W1.col[order]]).astype(np.int64),
                                        "0.sparse_weight": W1.data[order].astype(np.float32)}, compress=True))
    written.append(path)
    path = out / MODEL_FILE
    write_bytes_atomic(path, data.model_text.encode())
    written.append(path)
    return written


# The generator must give the same bytes on every machine. numpy's SIMD kernels above the x86-64-v2
# baseline and OpenBLAS's CPU-specific kernels (and its threads) change the last bits of sin, exp
# and dot products from one CPU to the next, and simplification and relaxation amplify such bits
# into a different mesh. So it runs with those kernels pinned (read when numpy starts).
PINNED_ENVIRONMENT = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENBLAS_NUM_THREADS": "1",
    "MHR_SAMPLE_PINNED": "1",
}


def pinned_environment() -> dict[str, str]:
    """The current environment with the numeric kernels pinned (x86-64 only; elsewhere unchanged)."""
    env = dict(os.environ)
    if platform.machine().lower() in ("x86_64", "amd64"):
        env.update(PINNED_ENVIRONMENT)
    return env


def is_pinned() -> bool:
    """Whether this process runs with :data:`PINNED_ENVIRONMENT` (or is not on x86-64)."""
    return os.environ.get("MHR_SAMPLE_PINNED") == "1" or platform.machine().lower() not in ("x86_64", "amd64")


def run_pinned(out: str | Path, quiet: bool = False) -> int:
    """Generate into ``out`` in a child process with the pinned environment; its exit code."""
    cmd = [sys.executable, "-m", "mhr_cli.sample", "-o", str(out)] + (["-q"] if quiet else [])
    return subprocess.run(cmd, env=pinned_environment()).returncode


def main(out: str | Path = "sample_assets", log: Callable[[str], None] = print) -> list[Path]:
    """Generate and write; returns the files written (reproducible only when :func:`is_pinned`)."""
    data = generate(log)
    files = write_sample(data, out)
    log(f"wrote {len(files)} files to {out} in {data.report['generation_seconds']:.0f} s")
    return files
