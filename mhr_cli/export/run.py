"""Running an export: evaluate once per writer call, encode, move the files into place.

Each job writes into a private staging folder beside its outputs and moves the files into
place only when all of them were written, so a failed or interrupted job leaves nothing.
One failing job never stops the others; a batch runs serially or in worker processes.
"""
from __future__ import annotations

import dataclasses
import itertools
import os
import shutil
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from mhr_cli.assets import load_model
from mhr_cli.cache import source_records
from mhr_cli.constants import GENERATOR
from mhr_cli.errors import InvalidOutput, MhrError
from mhr_cli.evaluate import DEFAULT_FPS, RigOptions, posed_frames, pose_rig
from mhr_cli.export.plan import STEPS, Plan, PlannedJob, Unit
from mhr_cli.files import sha256_file
from mhr_cli.formats import RIG, Format, Progress, format_for
from mhr_cli.model import Model
from mhr_cli.params import Params, load_params
from mhr_cli.retarget import retarget
from mhr_cli.rigpose import PosedFrames, RigPose


@dataclass
class JobResult:
    index: int
    status: str                       # "ok" | "failed"
    outputs: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    exit_code: int = 0
    traceback: str | None = None
    params_sha256: str | None = None
    model: dict[str, Any] = field(default_factory=dict)  # model files used, by LOD: name and SHA-256

    @property
    def ok(self) -> bool:
        return self.status == "ok"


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
                 progress: Progress | None = None) -> list[Path]:
    """Evaluate and write one file (and its side files) of ``fmt`` (default: from the extension)."""
    if isinstance(models, Model):
        models = {models.lod: models}
    fmt = fmt or format_for(path)
    data = writer_input(fmt, models, params, options, provenance)
    extra = {k: getattr(options, k) for k in fmt.options if getattr(options, k) is not None}
    return [Path(p) for p in fmt.load("writer")(Path(path), data, progress, **extra)]


# -- jobs ---------------------------------------------------------------------------------

_MODELS: dict[tuple[str, int], Model] = {}
_STAGING = itertools.count()


def _model(assets: Path, lod: int) -> Model:
    """Models are loaded once per process (a batch reuses them across jobs)."""
    key = (str(assets), lod)
    if key not in _MODELS:
        _MODELS[key] = load_model(assets, lod)
    return _MODELS[key]


def model_records(models: dict[int, Model]) -> dict[str, Any]:
    """The model files used, by LOD: names and SHA-256 (no absolute paths)."""
    return {f"lod{n}": {k: v for k, v in source_records(m.sources).items() if k != "assets"}
            for n, m in sorted(models.items())}


def provenance(job: PlannedJob, models: dict[int, Model], params_sha: str | None) -> dict[str, Any]:
    """What the file's metadata records about its inputs (names and digests, no absolute paths)."""
    return {"generator": GENERATOR, "model": model_records(models),
            "params": ({"file": job.params.name, "sha256": params_sha} if job.params else None),
            "options": {"bake_identity": job.bake_identity, "bake_correctives": job.bake_correctives,
                        "correctives": job.correctives, "clamp": job.clamp, "skeleton": job.skeleton,
                        "rest": job.rest}}


def run_job(job: PlannedJob, assets: Path, tick: Callable[[int], None] | None = None) -> JobResult:
    """Run one job; never raises for a job's own failure (it is in the result).

    ``tick(n)`` advances a progress bar by ``n`` steps, :data:`STEPS` per writer call in all.
    """
    t0 = time.perf_counter()
    result = JobResult(job.index, "ok")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result.outputs, result.params_sha256, result.model = _run(job, assets, tick or (lambda n: None))
        except MhrError as e:
            result.status, result.error, result.exit_code = "failed", str(e), e.exit_code
        except OSError as e:  # disk full, permissions, a vanished folder: the output could not be written
            result.status, result.exit_code = "failed", InvalidOutput.exit_code
            result.error = f"{job.output}: cannot write ({e.strerror or e})"
        except Exception as e:  # a bug in one job must not stop the batch; keep its traceback
            result.status, result.exit_code = "failed", 1
            result.error = f"internal error: {type(e).__name__}: {e}"
            result.traceback = traceback.format_exc()
    seen: list[str] = []
    for w in caught:
        text = str(w.message)
        if text not in seen:
            seen.append(text)
    result.warnings = seen
    result.seconds = time.perf_counter() - t0
    return result


def _run(job: PlannedJob, assets: Path,
         tick: Callable[[int], None]) -> tuple[list[dict[str, Any]], str | None, dict[str, Any]]:
    models = {n: _model(assets, n) for n in job.lods}
    params = load_params(job.params, models[job.lods[0]], clamp=job.clamp)
    params_sha = sha256_file(job.params) if job.params else None
    options = RigOptions(fps=job.fps or params.fps or DEFAULT_FPS, bake_identity=job.bake_identity,
                         bake_correctives=job.bake_correctives, correctives=job.correctives, skeleton=job.skeleton,
                         rest=job.rest, units=job.length_units, rotation_order=job.rotation_order)
    fmt = format_for(name=job.format)
    folder = job.output.parent if str(job.output.parent) else Path(".")
    # a prefix unique to this run, so the clean-up finds the folder even if a signal lands
    # between its creation and the ``try``
    prefix = f".{job.output.name}.mhr-{os.getpid()}-{next(_STAGING)}-"
    try:
        staging = Path(tempfile.mkdtemp(prefix=prefix, dir=folder))
        written: list[tuple[Path, Unit]] = []
        for unit in job.units:
            unit_models = {n: models[n] for n in unit.lods}
            advance = _unit_progress(tick)
            for f in write_export(staging / unit.path.name, unit_models, params, fmt, options,
                                  provenance(job, unit_models, params_sha), advance):
                written.append((f, unit))
            advance(1.0)
        # every file of the job exists: move them into place
        outputs = []
        for f, unit in written:
            final = folder / f.relative_to(staging)
            os.replace(f, final)
            outputs.append({"path": str(final), "bytes": final.stat().st_size, "sha256": sha256_file(final),
                            "lods": list(unit.lods)})
        return outputs, params_sha, model_records(models)
    finally:
        for leftover in folder.glob(prefix + "*"):
            shutil.rmtree(leftover, ignore_errors=True)


def _unit_progress(tick: Callable[[int], None]) -> Progress:
    """A writer's fractions 0..1 → at most :data:`STEPS` ticks of the job's bar."""
    done = [0]

    def advance(fraction: float) -> None:
        steps = int(min(1.0, max(0.0, float(fraction))) * STEPS)
        if steps > done[0]:
            tick(steps - done[0])
            done[0] = steps

    return advance


def _exit_on_sigterm(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise SystemExit(128 + signum)


def _worker_init() -> None:
    import signal

    # SIGTERM → SystemExit, so a killed batch still removes its staging folders
    signal.signal(signal.SIGTERM, _exit_on_sigterm)


def run_plan(plan: Plan, jobs: int = 1, progress: Callable[[int], None] | None = None,
             on_result: Callable[[PlannedJob, JobResult], None] | None = None) -> list[JobResult]:
    """Run every job (``jobs`` > 1: in that many worker processes); results in job order.

    ``progress(n)`` advances by ``n`` of :attr:`Plan.num_steps` steps; ``on_result`` sees each job's
    result as it ends.
    """
    tick = progress or (lambda n: None)
    done_cb = on_result or (lambda j, r: None)
    if jobs <= 1 or len(plan.jobs) <= 1:
        results = []
        for j in plan.jobs:
            done = [0]

            def step(n: int) -> None:
                done[0] += n
                tick(n)

            results.append(run_job(j, plan.assets, step))
            if STEPS * len(j.units) > done[0]:
                tick(STEPS * len(j.units) - done[0])  # a failed job's remaining steps
            done_cb(j, results[-1])
        return results
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    by_index: dict[int, JobResult] = {}
    ctx = multiprocessing.get_context("spawn")  # no fork: BLAS threads and caches stay sane
    with ProcessPoolExecutor(max_workers=min(jobs, len(plan.jobs)), mp_context=ctx,
                             initializer=_worker_init) as pool:
        futures = {pool.submit(run_job, j, plan.assets): j for j in plan.jobs}
        try:
            for fut in as_completed(futures):
                j = futures[fut]
                try:
                    by_index[j.index] = fut.result()
                except BrokenProcessPool as e:
                    by_index[j.index] = JobResult(j.index, "failed", error=f"worker process died: {e}",
                                                  exit_code=1)
                tick(STEPS * len(j.units))
                done_cb(j, by_index[j.index])
        except BaseException:
            # interrupted: jobs not started yet are dropped; running ones finish (atomically)
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return [by_index[j.index] for j in plan.jobs]
