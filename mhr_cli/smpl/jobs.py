"""``mhr convert smpl2mhr`` as batch jobs: one job per motion file, on any engine.

Each job converts one motion file (SMPL mesh → mapped MHR targets → fit) and writes its
parameter file through :func:`mhr_cli.fit.jobs.write_fitted` (staged, then published whole); a
worker loads each MHR model once per process.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from mhr_cli.distributed.cache import cached_model, model_files
from mhr_cli.distributed.job import Job, JobResult, guarded, job_keys
from mhr_cli.errors import MhrError
from mhr_cli.fit.jobs import file_pairs, fit_errors, write_fitted
from mhr_cli.fit.options import FitOptions
from mhr_cli.params import Params
from mhr_cli.smpl.convert import smpl_to_mhr
from mhr_cli.smpl.model_file import load_smpl_model
from mhr_cli.smpl.motion import load_motion

MOTION_SUFFIXES = (".npz", ".pkl", ".json")


@dataclass(frozen=True)
class ConvertSpec:
    smpl_model: Path
    motion: Path
    output: Path
    assets: Path | None
    lod: int
    mapping: Path | None = None
    single_identity: bool | None = None
    flat_hand_mean: bool | None = None
    robust: str = "gm"
    correctives: bool = True
    frames: int = 0               # the motion's frames when planned: the job's progress steps (0: unknown)


def convert_job(spec: ConvertSpec, tick: Callable[[int], None]) -> JobResult:
    """``smpl2mhr`` of one motion file (a progress step per fitted frame when the plan counted them)."""

    def body() -> tuple[list[dict], dict]:
        smpl = load_smpl_model(spec.smpl_model)
        params = load_motion(spec.motion, smpl, spec.flat_hand_mean)
        model = cached_model(spec.assets, spec.lod)
        shared = params.betas.shape[0] == 1 if spec.single_identity is None else spec.single_identity
        progress = (lambda _f: tick(1)) if params.num_frames == spec.frames else None
        res, vmap = smpl_to_mhr(model, smpl, params, spec.mapping, shared,
                                FitOptions(robust=spec.robust, correctives=spec.correctives), progress)
        outputs = write_fitted(spec.output, model, Params(res.identity, res.pose, res.expression, params.fps),
                               {"vertex_error_mm": res.vertex_error_mm, "vertex_error_max_mm": res.vertex_error_max_mm},
                               {"lod": model.lod, "single_identity": shared, "robust": spec.robust,
                                "mapping": vmap.description, "source": smpl.kind, "correctives": res.correctives})
        return outputs, {**fit_errors(res.vertex_error_mm), "mapping": vmap.description, "source_kind": smpl.kind}

    return guarded(-1, body)


def _frame_counts(sources: list[Path], spec: ConvertSpec) -> list[int]:
    """Each motion's frame count (0 where it cannot be read now: its job reports why, and ticks once)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            smpl = load_smpl_model(spec.smpl_model)
    except MhrError:
        return [0] * len(sources)
    counts = []
    for src in sources:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                counts.append(load_motion(src, smpl, spec.flat_hand_mean).num_frames)
        except MhrError:
            counts.append(0)
    return counts


def plan_convert(motion: Path, output: Path, spec: ConvertSpec, out_suffix: str = ".npz") -> list[Job]:
    """The jobs of ``mhr convert smpl2mhr`` over a motion file or a folder of them: one progress step per
    frame (counted now)."""
    pairs = file_pairs(Path(motion), Path(output), MOTION_SUFFIXES, "motion", out_suffix)
    inputs_model = model_files(spec.assets, (spec.lod,))
    _, keys = job_keys([o for _, o in pairs])
    opts = {"lod": spec.lod, "robust": spec.robust, "correctives": spec.correctives,
            "single_identity": spec.single_identity, "flat_hand_mean": spec.flat_hand_mean}
    extra = [spec.smpl_model] + ([spec.mapping] if spec.mapping is not None else [])
    counts = _frame_counts([src for src, _ in pairs], spec)
    return [Job(key, i, str(src), convert_job, replace(spec, motion=src, output=out, frames=n),
                inputs=tuple([src] + extra + inputs_model), options=opts, steps=max(1, n), kind="convert",
                folders=(out.parent,), stage_names=(out.name,))
            for i, ((src, out), key, n) in enumerate(zip(pairs, keys, counts))]
