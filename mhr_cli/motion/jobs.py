"""``mhr animate`` over many clips as batch jobs: one job per clip, on any engine.

Each job reads one clip (:mod:`mhr_cli.motion.clips`), animates it with the batch's options and
writes ``OUT/NAME.EXT`` (``NAME_segK.EXT`` for a clip split by long gaps) through
:func:`mhr_cli.motion.write_animation`, which stages every file beside the outputs and moves them
into place only when all are complete. A worker loads the model once per process and keeps it.

A job's fingerprint (for ``--resume``) holds one SHA-256 over all of the clip's frame files (a
:class:`~mhr_cli.distributed.job.FileGroup`), the model files, every option that changes the
output's bytes and the tool's version.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mhr_cli.distributed.cache import cached_model, model_files
from mhr_cli.distributed.job import FileGroup, Job, JobResult, guarded, job_keys
from mhr_cli.distributed.staging import output_record
from mhr_cli.errors import InvalidOutput
from mhr_cli.evaluate import RigOptions
from mhr_cli.formats import format_for
from mhr_cli.motion.camera import read_trajectory
from mhr_cli.motion.clips import Clip
from mhr_cli.motion.frames import read_observations
from mhr_cli.motion.output import output_kind, write_animation
from mhr_cli.motion.pipeline import AnimateOptions, animate

PARAM_FORMATS = {"npz": ".npz", "params": ".npz", "json": ".json"}
# a clip's job in steps, for the progress of one long clip: reading, the pipeline by its share done
# (:func:`~mhr_cli.motion.pipeline.animate`'s ``progress``), writing
READ_STEPS, ANIMATE_STEPS, WRITE_STEPS = 2, 36, 2
STEPS = READ_STEPS + ANIMATE_STEPS + WRITE_STEPS


class _Steps:
    """The job's ``tick`` advanced to a number of steps done (never back, never past :data:`STEPS`)."""

    def __init__(self, tick: Callable[[int], None]):
        self.tick, self.done = tick, 0

    def to(self, n: int) -> None:
        n = min(STEPS, n)
        if n > self.done:
            self.tick(n - self.done)
            self.done = n

    def animated(self, share: float) -> None:
        self.to(READ_STEPS + int(ANIMATE_STEPS * min(max(share, 0.0), 1.0)))


@dataclass(frozen=True)
class AnimateSpec:
    """One clip's job: the clip, its output and everything that decides the output's bytes."""

    clip: Path
    output: Path
    assets: Path | None
    lod: int
    fmt: str | None = None                 # format name (None: from the output's extension)
    options: AnimateOptions = AnimateOptions()
    person: int | None = None
    track: int | None = None
    bake_identity: bool = False
    bake_correctives: bool = False
    correctives: bool = True
    skeleton: str | None = None
    rest: str | None = None
    units: str | None = None
    rotation_order: str | None = None
    camera: Path | None = None             # the moving camera's trajectory file (one clip only)

    def rig(self, fps: float) -> RigOptions:
        """The rig options of an animation file at ``fps``."""
        return RigOptions(fps=fps, bake_identity=self.bake_identity, bake_correctives=self.bake_correctives,
                          correctives=self.correctives, skeleton=self.skeleton or "mhr", rest=self.rest or "model",
                          units=self.units, rotation_order=self.rotation_order)


def batch_extension(fmt: str | None) -> str:
    """The extension of a batch's outputs: ``.npz`` (MHR parameters) unless ``--format`` names another."""
    if fmt is None:
        return ".npz"
    if fmt in PARAM_FORMATS:
        return PARAM_FORMATS[fmt]
    return format_for(name=fmt, where="--format").extensions[0]


def animate_job(spec: AnimateSpec, tick: Callable[[int], None]) -> JobResult:
    """Animate one clip and write its file(s), ticking its :data:`STEPS` as it goes; never raises for
    the clip's own failure."""
    stages: dict[str, float] = {}
    steps = _Steps(tick)

    def body() -> tuple[list[dict], dict]:
        t0 = time.perf_counter()
        model = cached_model(spec.assets, spec.lod)
        obs = read_observations(spec.clip, model.num_parameters, person=spec.person, track=spec.track)
        trajectory = None if spec.camera is None else read_trajectory(spec.camera)
        steps.to(READ_STEPS)
        t1 = time.perf_counter()
        anim = animate(obs, model, spec.options, trajectory, steps.animated)
        steps.to(READ_STEPS + ANIMATE_STEPS)
        t2 = time.perf_counter()
        files = write_animation(anim, spec.output, {model.lod: model}, output_kind(spec.output, spec.fmt),
                                spec.rig(anim.fps))
        steps.to(STEPS)
        stages.update(read=t1 - t0, animate=t2 - t1, write=time.perf_counter() - t2)
        outputs = [output_record(f) for f in files]   # (a Dask worker's: still in staging)
        n_out = sum(s.num_frames for s in anim.segments)
        return outputs, {"frames": {"input": obs.num_frames, "with_estimate": int(np.sum(obs.valid)),
                                    "output": n_out},
                         "fps": anim.fps, "segments": len(anim.segments), "animate": anim.metadata()}

    result = guarded(-1, body)
    result.stages = stages
    return result


def clip_report(result: JobResult, total: float) -> dict[str, Any]:
    """The ``--report`` of a single clip: how it was animated, its files, the time of each stage."""
    d, s = result.details, result.stages
    return {**d.get("animate", {}), "outputs": [{"path": o["path"], "bytes": o["bytes"]} for o in result.outputs],
            "seconds": {"read": round(s.get("read", 0.0), 4), "animate": round(s.get("animate", 0.0), 4),
                        "write": round(s.get("write", 0.0), 4), "total": round(total, 4)},
            "frames": d.get("frames", {})}


def job_options(spec: AnimateSpec, ext: str) -> dict[str, Any]:
    """What changes a clip's output besides its frames and the model (JSON-able, for ``--resume``)."""
    return {"lod": spec.lod, "format": spec.fmt, "extension": ext, "animate": asdict(spec.options),
            "person": spec.person, "track": spec.track, "bake_identity": spec.bake_identity,
            "bake_correctives": spec.bake_correctives, "correctives": spec.correctives, "skeleton": spec.skeleton,
            "rest": spec.rest, "units": spec.units, "rotation_order": spec.rotation_order}


def plan_animate(clips: list[Clip], outputs: list[Path], spec: AnimateSpec) -> list[Job]:
    """One job per clip (``outputs[i]`` for ``clips[i]``), keyed by the output under the output root.

    The model is loaded here once (a bad assets folder or LOD fails before any work, and the serial
    engine reuses it)."""
    if len(clips) != len(outputs):
        raise ValueError("plan_animate: one output per clip")
    for out in outputs:
        folder = out.parent if str(out.parent) else Path(".")
        if not folder.is_dir():
            raise InvalidOutput(f"{out}: output folder '{folder}' does not exist")
        output_kind(out, spec.fmt)
    cached_model(spec.assets, spec.lod)
    if spec.camera is not None:   # a bad trajectory fails before any work
        read_trajectory(spec.camera)
    inputs_model = model_files(spec.assets, (spec.lod,))
    if spec.camera is not None:
        inputs_model = [*inputs_model, spec.camera]
    _, keys = job_keys(outputs)
    jobs = []
    for i, (clip, out, key) in enumerate(zip(clips, outputs, keys)):
        s = replace(spec, clip=clip.path, output=out)
        jobs.append(Job(key, i, str(clip.path), animate_job, s,
                        inputs=(FileGroup(f"{clip.name} ({len(clip.files)} files)", clip.files), *inputs_model),
                        options=job_options(s, out.suffix.lower()), steps=STEPS, kind="animate",
                        folders=(out.parent if str(out.parent) else Path("."),), stage_names=(out.name,)))
    return jobs
