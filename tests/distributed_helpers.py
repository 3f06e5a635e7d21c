"""Inputs of the batch-engine tests: smooth motions on the real LOD6, parameter files, a mixed batch."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mhr_cli.model import Model


def smooth_motion(model: Model, frames: int, seed: int = 0, amplitude: float = 0.35) -> np.ndarray:
    """(F, 204) pose parameters moving smoothly (sines on the body's joint angles, one skeleton scale)."""
    rng = np.random.default_rng(seed)
    P = model.num_parameters
    scale = model.definition.scale_mask()
    names = model.definition.parameter_names
    body = np.array([i for i, n in enumerate(names) if not scale[i] and not n.startswith("root_")
                     and n.endswith(("_rx", "_ry", "_rz", "rx_flexible", "ry_flexible", "rz_flexible"))])
    t = np.arange(frames)[:, None] / 30.0
    freq = rng.uniform(0.3, 1.2, (1, len(body)))
    phase = rng.uniform(0, 2 * np.pi, (1, len(body)))
    amp = rng.uniform(0.0, amplitude, (1, len(body)))
    pose = np.zeros((frames, P))
    pose[:, body] = amp * np.sin(2 * np.pi * freq * t + phase)
    pose[:, scale] = rng.normal(0, 0.05, (1, int(scale.sum())))
    lo, hi, _ = model.definition.limit_arrays()
    return np.clip(pose, lo, hi)


def target_vertices(model: Model, frames: int, seed: int = 0) -> np.ndarray:
    """Posed vertices (F, V, 3) cm of a smooth motion with a random identity: fitting targets."""
    rng = np.random.default_rng(seed + 100)
    ident = rng.normal(0, 0.8, (1, model.mesh.identity_shapes.shape[0]))
    expr = np.zeros((1, model.mesh.expression_shapes.shape[0]))
    return model.evaluate(ident, smooth_motion(model, frames, seed), expr).vertices.astype(np.float64)


def write_params_json(model: Model, path: Path, frames: int = 1, seed: int = 0) -> Path:
    """A parameter file of a few frames of smooth motion."""
    rng = np.random.default_rng(seed)
    ident = rng.normal(0, 0.8, (1, model.mesh.identity_shapes.shape[0]))
    expr = np.abs(rng.normal(0, 0.3, (frames, model.mesh.expression_shapes.shape[0])))
    path.write_text(json.dumps({"identity": ident.tolist(), "pose": smooth_motion(model, frames, seed).tolist(),
                                "expression": expr.tolist()}))
    return path


# -- a mixed batch: exports at several LODs, a conversion, fits ------------------------------------

def smpl_inputs(lod6_model: Model, folder: Path) -> tuple[Path, Path, Path]:
    """A synthetic SMPL-X model on MHR's rest surface, its SMPL-X→MHR LOD6 mapping, a 3-frame motion."""
    import trimesh

    from mhr_cli.formats.mapping import build_mapping, save_mapping
    from mhr_cli.smpl.model_file import model_from_arrays
    from tests.smpl_synth import smplx_arrays_from_mhr, write_npz

    v, f = trimesh.remesh.subdivide(lod6_model.mesh.vertices, lod6_model.mesh.faces)
    arrays = smplx_arrays_from_mhr(lod6_model, v, f)
    smpl_path = write_npz(folder / "SMPLX_NEUTRAL.npz", arrays)
    smplx = model_from_arrays(arrays)
    s2m, _ = build_mapping(smplx.v_template * 100, smplx.faces, lod6_model.mesh.vertices)
    save_mapping(s2m, folder / "smplx2mhr.npz")
    rng = np.random.default_rng(3)
    F = 3
    motion = folder / "motions" / "take.npz"
    motion.parent.mkdir()
    np.savez(motion, betas=np.zeros(10), global_orient=rng.normal(0, 0.1, (F, 3)),
             body_pose=rng.normal(0, 0.1, (F, 63)), transl=np.zeros((F, 3)))
    return smpl_path, folder / "smplx2mhr.npz", motion


def export_manifest(default_model: Model, folder: Path, count: int = 16) -> Path:
    """A manifest of ``count`` exports of the default model at LODs 4..6 (glb, usdc, ply, an OBJ sequence)."""
    (folder / "params").mkdir()
    jobs = []
    formats = ["glb", "usdc", "ply", "glb"]
    for i in range(count):
        lod = 4 + i % 3
        frames = 12 if i == 0 else 1 + i % 2
        p = write_params_json(default_model, folder / "params" / f"p{i:02d}.json", frames, seed=i)
        ext = "obj" if i == 0 else formats[i % len(formats)]
        jobs.append({"params": f"params/{p.name}", "output": f"e{i:02d}_lod{lod}.{ext}", "lod": lod})
    path = folder / "jobs.json"
    path.write_text(json.dumps({"jobs": jobs}))
    return path


def outputs_of(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path → bytes), hidden ones included."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def hidden(folder: Path) -> list[str]:
    """Hidden files and folders under ``folder`` (staging folders, temporaries, chunk folders)."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob(".*"))


# -- job functions for the failure tests (module level: they run in worker processes) --------------

def die_once(marker: Path, tick) -> "object":  # noqa: ANN001
    """Kills its own process the first time (no marker yet), succeeds the second time."""
    import os

    from mhr_cli.distributed import JobResult

    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(9)
    return JobResult(-1, "ok", details={"pid": os.getpid()})


def always_die(marker: Path, tick) -> "object":  # noqa: ANN001
    """Kills its own process every time (counting the attempts in ``marker``)."""
    import os

    with open(marker, "a") as f:
        f.write("x")
    os._exit(9)


def fine(n: int, tick) -> "object":  # noqa: ANN001
    from mhr_cli.distributed import JobResult

    return JobResult(-1, "ok", details={"n": n})


def combine(*groups: tuple[str, list]) -> list:  # noqa: ANN001
    """Jobs of several commands as one batch: keys prefixed by their group, indices renumbered."""
    from dataclasses import replace

    out = []
    for prefix, jobs in groups:
        for j in jobs:
            out.append(replace(j, key=f"{prefix}/{j.key}", index=len(out),
                               after=tuple(f"{prefix}/{k}" for k in j.after)))
    return out


def stage_one(target: Path, tick) -> "object":  # noqa: ANN001
    """Writes ``target`` through a staging folder and publishes it (on a Dask worker: deferred)."""
    from mhr_cli.distributed import JobResult
    from mhr_cli.distributed.staging import publish, staged

    with staged(target.parent, target.name) as stage:
        (stage / target.name).write_text("done")
        outputs = publish(stage, target.parent, [stage / target.name])
    return JobResult(-1, "ok", outputs=outputs)


def stage_when_told(paths: tuple[Path, Path], tick) -> "object":  # noqa: ANN001
    """Waits for ``SIGNALS/go`` (after writing ``SIGNALS/started``), then writes ``target`` through a
    staging folder and publishes it (deferred on a worker), noting the staging folder in
    ``SIGNALS/staged`` and its end in ``SIGNALS/finished``: a job still running when its client stops."""
    import time

    from mhr_cli.distributed import JobResult
    from mhr_cli.distributed.staging import publish, staged

    target, signals = paths
    (signals / "started").write_text("")
    deadline = time.monotonic() + 120
    while not (signals / "go").exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    with staged(target.parent, target.name) as stage:
        (stage / target.name).write_text("done")
        outputs = publish(stage, target.parent, [stage / target.name])
        (signals / "staged").write_text(str(stage))
    (signals / "finished").write_text("")
    return JobResult(-1, "ok", outputs=outputs)
