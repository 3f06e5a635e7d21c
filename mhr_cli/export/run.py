"""Running an export: evaluate once per writer call, encode, move the files into place.

Each job writes into a private staging folder beside its outputs and moves the files into
place only when all of them were written, so a failed or interrupted job leaves nothing.
One failing job never stops the others; a batch runs serially or in worker processes.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

from mhr_cli.cache import source_records
from mhr_cli.constants import GENERATOR
from mhr_cli.distributed.cache import cached_model, model_files
from mhr_cli.distributed.engine import Engine, engine_for, run_jobs
from mhr_cli.distributed.job import Job, JobResult, guarded
from mhr_cli.distributed.journal import Journal
from mhr_cli.distributed.staging import publish, staged
from mhr_cli.errors import InvalidOutput
from mhr_cli.evaluate import DEFAULT_FPS, RigOptions, posed_frames, pose_rig
from mhr_cli.export.plan import STEPS, Plan, PlannedJob, Unit
from mhr_cli.files import sha256_file
from mhr_cli.formats import RIG, Format, Progress, format_for
from mhr_cli.model import Model
from mhr_cli.params import Params, load_params
from mhr_cli.retarget import retarget
from mhr_cli.rigpose import PosedFrames, RigPose


# -- one writer call ----------------------------------------------------------------------

def writer_input(fmt: Format, models: dict[int, Model], params: Params, options: RigOptions = RigOptions(),
                 provenance: dict[str, Any] | None = None) -> RigPose | PosedFrames:
    """What ``fmt``'s writer encodes, evaluated once: a RigPose, or the posed frames of one LOD."""
    if fmt.takes == RIG:
        if not fmt.mesh:   # a skeleton-only format: no mesh, so neither correctives nor a skin to fold
            rig = pose_rig(models, params, dataclasses.replace(options, correctives=False), provenance)
            return retarget(dataclasses.replace(rig, meshes={}), options.skeleton, options.rest)
        return retarget(pose_rig(models, params, options, provenance), options.skeleton, options.rest)
    if len(models) != 1:
        raise InvalidOutput(f"format '{fmt.name}' writes one LOD at a time, got LODs {sorted(models)}")
    return posed_frames(next(iter(models.values())), params, options.correctives)


def write_export(path: str | Path, models: Model | dict[int, Model], params: Params, fmt: Format | None = None,
                 options: RigOptions = RigOptions(), provenance: dict[str, Any] | None = None,
                 progress: Progress | None = None, notes: list[str] | None = None) -> list[Path]:
    """Evaluate and write one file (and its side files) of ``fmt`` (default: from the extension).

    ``notes`` (if given) receives what the evaluation reports, e.g. the error of a pruned skin.
    """
    if isinstance(models, Model):
        models = {models.lod: models}
    fmt = fmt or format_for(path)
    data = writer_input(fmt, models, params, options, provenance)
    if notes is not None and isinstance(data, RigPose):
        notes += data.notes
    extra = {k: getattr(options, k) for k in fmt.options if getattr(options, k) is not None}
    return [Path(p) for p in fmt.load("writer")(Path(path), data, progress, **extra)]


# -- jobs ---------------------------------------------------------------------------------

def model_records(models: dict[int, Model]) -> dict[str, Any]:
    """The model files used, by LOD: names and SHA-256 (no absolute paths)."""
    return {f"lod{n}": {k: v for k, v in source_records(m.sources).items() if k != "assets"}
            for n, m in sorted(models.items())}


def provenance(job: PlannedJob, models: dict[int, Model], params_sha: str | None) -> dict[str, Any]:
    """What the file's metadata records about its inputs (names and digests, no absolute paths)."""
    rig = job.rig
    return {"generator": GENERATOR, "model": model_records(models),
            "params": ({"file": job.params.name, "sha256": params_sha} if job.params else None),
            "options": {"bake_identity": rig.bake_identity, "bake_correctives": rig.bake_correctives,
                        "correctives": rig.correctives, "clamp": job.clamp, "morph_range": rig.morph_range,
                        "max_influences": rig.max_influences, "units": rig.units, "skeleton": rig.skeleton,
                        "rest": rig.rest, "rotation_order": rig.rotation_order}}


def run_job(job: PlannedJob, assets: Path, tick: Callable[[int], None] | None = None) -> JobResult:
    """Run one job; never raises for a job's own failure (it is in the result; :func:`guarded`).

    ``tick(n)`` advances a progress bar by ``n`` steps, :data:`STEPS` per writer call in all.
    """
    notes: list[str] = []
    return guarded(job.index, lambda: _run(job, assets, tick or (lambda n: None), notes), job.output, notes)


def _run(job: PlannedJob, assets: Path, tick: Callable[[int], None],
         notes: list[str]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Evaluate and write every unit of the job into one staging folder, then publish them all."""
    models = {n: cached_model(assets, n) for n in job.lods}
    params = load_params(job.params, models[job.lods[0]], clamp=job.clamp)
    params_sha = sha256_file(job.params) if job.params else None
    options = dataclasses.replace(job.rig, fps=job.rig.fps or params.fps or DEFAULT_FPS)
    fmt = format_for(name=job.format)
    folder = job.output.parent if str(job.output.parent) else Path(".")
    with staged(folder, job.output.name) as staging:
        written: list[tuple[Path, Unit]] = []
        for unit in job.units:
            unit_models = {n: models[n] for n in unit.lods}
            advance = _unit_progress(tick)
            for f in write_export(staging / unit.path.name, unit_models, params, fmt, options,
                                  provenance(job, unit_models, params_sha), advance, notes):
                written.append((f, unit))
            advance(1.0)
        # every file of the job exists: move them into place
        outputs = [{**rec, "lods": list(unit.lods)}
                   for rec, (_, unit) in zip(publish(staging, folder, [f for f, _ in written]), written)]
    return outputs, {"params_sha256": params_sha, "model": model_records(models)}


def _unit_progress(tick: Callable[[int], None]) -> Progress:
    """A writer's fractions 0..1 → at most :data:`STEPS` ticks of the job's bar."""
    done = [0]

    def advance(fraction: float) -> None:
        steps = int(min(1.0, max(0.0, float(fraction))) * STEPS)
        if steps > done[0]:
            tick(steps - done[0])
            done[0] = steps

    return advance


def export_job(payload: tuple[PlannedJob, Path], tick: Callable[[int], None]) -> JobResult:
    """The worker side of an export :class:`~mhr_cli.distributed.Job`."""
    job, assets = payload
    return run_job(job, assets, tick)


def export_jobs(plan: Plan) -> list[Job]:
    """The plan's jobs as engine jobs (key: the output relative to the batch's output root)."""
    out = []
    for j in plan.jobs:
        r = j.rig
        options = {"format": j.format, "lods": list(j.lods), "fps": r.fps, "bake_identity": r.bake_identity,
                   "bake_correctives": r.bake_correctives, "correctives": r.correctives, "clamp": j.clamp,
                   "morph_range": r.morph_range, "max_influences": r.max_influences, "length_unit": r.units,
                   "skeleton": r.skeleton, "rest": r.rest, "rotation_order": r.rotation_order,
                   "units": [u.path.name for u in j.units]}
        inputs = ([j.params] if j.params else []) + model_files(plan.assets, j.lods)
        folder = j.output.parent if str(j.output.parent) else Path(".")
        out.append(Job(j.key or j.output.name, j.index, j.label, export_job, (j, plan.assets), tuple(inputs),
                       options, STEPS * len(j.units), kind="export", folders=(folder,),
                       stage_names=(j.output.name,),
                       modules=(format_for(name=j.format).writer.partition(":")[0],)))
    return out


def run_plan(plan: Plan, jobs: int = 1, progress: Callable[[int], None] | None = None,
             on_result: Callable[[PlannedJob, JobResult], None] | None = None, engine: Engine | None = None,
             journal: Journal | None = None, resume: bool = False) -> list[JobResult]:
    """Run every job on ``engine`` (default: ``jobs`` local worker processes, serial for 1); results
    in job order.

    ``progress(n)`` advances by ``n`` of :attr:`Plan.num_steps` steps; ``on_result`` sees each job's
    result as it ends. ``journal`` records each finished job; with ``resume`` the jobs it shows
    finished (same inputs, options and version, outputs present) are skipped.
    """
    by_index = {j.index: j for j in plan.jobs}
    done_cb = on_result or (lambda j, r: None)
    engine = engine or engine_for(jobs if len(plan.jobs) > 1 else 1)
    return run_jobs(export_jobs(plan), engine, progress, lambda job, r: done_cb(by_index[job.index], r),
                    journal, resume)
