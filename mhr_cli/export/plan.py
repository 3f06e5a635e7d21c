"""Planning an export: every job validated (format, LODs, options, paths, collisions) before any work.

A *job* is one parameter source (a file, or none for the neutral rest pose) written in one
format at one or more LODs; a *unit* is one writer call of a job (one file per LOD, except
for formats that hold every LOD in one file).
"""
from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path

from mhr_cli import safeload
from mhr_cli.assets import available_lods, resolve_assets
from mhr_cli.constants import DEFAULT_LOD, EULER_ORDERS, MAX_FPS, MIN_FPS, fps_ok
from mhr_cli.distributed.job import job_keys, shard_of
from mhr_cli.evaluate import RigOptions
from mhr_cli.errors import InvalidAsset, InvalidOutput, InvalidParameters, MhrError, UsageError
from mhr_cli.outputs import check_outputs, resolved
from mhr_cli.export.manifest import PARAM_SUFFIXES, Entry, Options, job_entries
from mhr_cli.formats import Format, format_for, writable
from mhr_cli.retarget import RESTS, SKELETONS

STEPS = 100  # progress steps per writer call (writers of frame sequences report fractions)


@dataclass(frozen=True)
class Unit:
    """One writer call: the LODs it gets and the path of its main file."""

    lods: tuple[int, ...]
    path: Path


@dataclass
class PlannedJob:
    index: int
    label: str                 # where the job came from, for messages
    params: Path | None
    output: Path
    format: str
    lods: tuple[int, ...]
    units: list[Unit]
    clamp: bool
    rig: RigOptions            # how the file is rigged (fps None: the parameter file's, else 30)
    key: str = ""              # identity in the batch: the output relative to the batch's output root


@dataclass
class Plan:
    assets: Path
    jobs: list[PlannedJob]

    @property
    def num_units(self) -> int:
        return sum(len(j.units) for j in self.jobs)

    @property
    def num_steps(self) -> int:
        """Length of a progress bar: :data:`STEPS` per writer call."""
        return STEPS * self.num_units


def plan_export(params: Path | None, output: Path | None, assets: Path | None = None,
                options: Options = Options(), allow_outside: bool = False) -> Plan:
    """Every job of one ``mhr export`` call, validated; raises listing every problem found.

    ``params``: a parameter file, a folder of them, a manifest (``.yaml``/``.yml``, or a ``.json``
    with ``jobs`` or a list of jobs: :func:`mhr_cli.params.json_kind`), or None (the neutral model).
    ``output``: the file for a single job; the folder for a folder or a manifest (for a manifest,
    optional: outputs are then relative to the manifest's folder). A manifest's outputs stay inside
    that folder unless ``allow_outside``.
    """
    folder = resolve_assets(assets)
    lods_here = available_lods(folder)
    problems: list[MhrError] = []
    jobs: list[PlannedJob] = []
    entries = job_entries(params, output, options, allow_outside)
    for i, entry in enumerate(entries):
        try:
            jobs.append(plan_job(i, entry, lods_here, folder))
        except MhrError as e:
            problems.append(type(e)(in_context(entry.label, str(e))))
    problems += _collisions(jobs)  # also when other jobs failed: every problem is listed at once
    if not problems:
        for j, key in zip(jobs, job_keys([j.output for j in jobs])[1]):
            j.key = key
    if problems:
        first = problems[0]
        msg = str(first) if len(problems) == 1 else \
            f"{len(problems)} problems, nothing was written: " + "; ".join(str(p) for p in problems[:5]) + \
            (f"; and {len(problems) - 5} more" if len(problems) > 5 else "")
        raise type(first)(msg)
    return Plan(folder, jobs)


def in_context(label: str, message: str) -> str:
    """``label: message`` unless the message already starts with where it happened (no repeats)."""
    if not label or label in message:
        return message
    return f"{label}: {message}"


def shard_plan(plan: Plan, shard: tuple[int, int] | None) -> Plan:
    """The jobs of shard ``(I, N)`` of the plan (by a stable hash of each job's key)."""
    if shard is None:
        return plan
    return Plan(plan.assets, [j for j in plan.jobs if shard_of(j.key, shard[1]) == shard[0]])


def plan_job(index: int, entry: Entry, lods_here: list[int], assets: Path) -> PlannedJob:
    """One entry checked and resolved: its format, LODs, writer units and options."""
    if entry.output is None:
        raise UsageError(f"{entry.label}: missing option -o/--output (the file to write)")
    opts, label = entry.options, entry.label
    fmt, output = _format(Path(entry.output), opts, label)
    lod = opts.lod if opts.lod is not None else str(DEFAULT_LOD)
    lods = _lods(lod, lods_here, label, assets)
    correctives = _check_options(fmt, output, opts, label)
    _check_paths(entry.params, output)
    if len(lods) > 1 and not fmt.multi_lod:
        units = [Unit((n,), output.with_name(f"{output.stem}_lod{n}{output.suffix}")) for n in lods]
    elif lod == "all" and not fmt.multi_lod:
        units = [Unit(lods, output.with_name(f"{output.stem}_lod{lods[0]}{output.suffix}"))]
    else:
        units = [Unit(lods, output)]
    for u in units:
        for p in [u.path] + fmt.side_paths(u.path):
            if p.is_dir():
                raise InvalidOutput(f"{p}: is a folder, not a file")
    rig = RigOptions(fps=opts.fps, bake_identity=bool(opts.bake_identity), bake_correctives=bool(opts.bake_correctives),
                     correctives=correctives, morph_range=opts.morph_range or "unit",
                     max_influences=opts.max_influences, skeleton=opts.skeleton or "mhr", rest=opts.rest or "model",
                     units=opts.units or fmt.units[0], rotation_order=opts.rotation_order)
    return PlannedJob(index, label, entry.params, output, fmt.name, lods, units, bool(opts.clamp), rig)


def _format(output: Path, opts: Options, label: str) -> tuple[Format, Path]:
    """The named format (filling in a missing extension), or the one of the output's extension."""
    if opts.format is not None:
        fmt = format_for(name=opts.format, where=f"{label}: format")
        if not output.suffix:
            output = output.with_name(output.name + fmt.extensions[0])
        elif output.suffix.lower() not in fmt.extensions:
            raise InvalidOutput(f"{output}: format '{fmt.name}' writes {'/'.join(fmt.extensions)} files, "
                                f"not '{output.suffix}'")
    else:
        fmt = format_for(output)
    module = fmt.writer.partition(":")[0]
    if importlib.util.find_spec(module) is None:
        raise InvalidOutput(f"{output}: the '{fmt.name}' writer ({module}) is not available in this installation")
    return fmt, output


def _lods(lod: str, lods_here: list[int], label: str, assets: Path) -> tuple[int, ...]:
    if lod == "all":
        return tuple(lods_here)
    try:
        n = int(lod)
    except ValueError:
        raise InvalidOutput(f"{label}: lod must be 0..6 or 'all', got {lod!r}") from None
    if n not in lods_here:
        raise InvalidAsset(f"{label}: LOD{n} is not in the assets folder {assets} (available: "
                           f"{', '.join(str(x) for x in lods_here)})")
    return (n,)


def _check_options(fmt: Format, output: Path, opts: Options, label: str) -> bool:
    """Options the format cannot honour are errors; returns whether correctives apply."""
    rigged = ", ".join(sorted(f.name for f in writable() if f.animated))
    for flag, value in (("--bake-identity", opts.bake_identity), ("--bake-correctives", opts.bake_correctives),
                        ("--fps", opts.fps), ("--morph-range", opts.morph_range),
                        ("--max-influences", opts.max_influences)):
        if value and not fmt.animated:
            raise InvalidOutput(f"{output}: {flag} applies to the rigged formats ({rigged}), not '{fmt.name}'")
    if opts.morph_range is not None and opts.morph_range not in ("unit", "signed"):
        raise InvalidOutput(f"{label}: morph_range must be 'unit' or 'signed', got {opts.morph_range!r}")
    if opts.max_influences is not None and opts.max_influences not in (4, 8):
        raise InvalidOutput(f"{label}: max_influences must be 4 or 8, got {opts.max_influences!r}")
    check_rig_options(fmt, output, opts)
    correctives = opts.correctives if opts.correctives is not None else True
    if opts.bake_correctives and not correctives:
        raise InvalidOutput(f"{label}: --bake-correctives contradicts --no-correctives")
    if opts.fps is not None and not fps_ok(opts.fps):
        raise InvalidOutput(f"{label}: fps must be a number in [{MIN_FPS:g}, {MAX_FPS:g}], got {opts.fps:.6g}")
    return correctives


def check_rig_options(fmt: Format, output: Path, opts: Options) -> None:
    """``--skeleton``/``--rest`` for rigged formats, ``--units`` among the format's units,
    ``--rotation-order`` for the writers that take it, baking only where there is a mesh; the choices
    checked before any work."""
    from_ext = "/".join(fmt.extensions)
    if opts.skeleton is not None and opts.skeleton not in SKELETONS:
        raise InvalidOutput(f"{output}: unknown skeleton '{opts.skeleton}' (use {', '.join(SKELETONS)})")
    if opts.rest is not None and opts.rest not in RESTS:
        raise InvalidOutput(f"{output}: unknown rest '{opts.rest}' (use {', '.join(RESTS)})")
    for flag, value in (("--skeleton", opts.skeleton not in (None, "mhr")), ("--rest", opts.rest not in (None, "model"))):
        if value and not fmt.animated:
            raise InvalidOutput(f"{output}: {flag} applies to rigged formats, not '{fmt.name}' ({from_ext})")
    if opts.units is not None and opts.units not in fmt.units:
        fixed = f"always writes {fmt.units[0]}" if len(fmt.units) == 1 else f"writes {'/'.join(fmt.units)}"
        raise InvalidOutput(f"{output}: --units {opts.units}: format '{fmt.name}' {fixed}")
    if opts.rotation_order is not None:
        if "rotation_order" not in fmt.options:
            takers = ", ".join(f.name for f in writable() if "rotation_order" in f.options) or "none"
            raise InvalidOutput(f"{output}: --rotation-order applies to {takers}, not '{fmt.name}'")
        if opts.rotation_order not in EULER_ORDERS:
            raise InvalidOutput(f"{output}: --rotation-order must be one of {', '.join(EULER_ORDERS)}, "
                                f"got '{opts.rotation_order}'")
    if not fmt.mesh:
        for flag, value in (("--bake-identity", opts.bake_identity), ("--bake-correctives", opts.bake_correctives)):
            if value:
                raise InvalidOutput(f"{output}: {flag} needs a mesh; '{fmt.name}' holds the skeleton and motion only")


def _check_paths(params: Path | None, output: Path) -> None:
    if params is not None:
        if not params.is_file():
            raise InvalidParameters(f"{params}: parameter file {safeload.not_a_file(params)}")
        if params.suffix.lower() not in PARAM_SUFFIXES:
            raise InvalidParameters(f"{params}: unsupported parameter file type '{params.suffix}' "
                                    f"(use {', '.join(PARAM_SUFFIXES)})")
    check_outputs([(output, "output")], inputs=[params])


def planned_paths(job: PlannedJob) -> list[Path]:
    """Every file a job will write that is known before any work (units and side files)."""
    fmt = format_for(name=job.format)
    return [p for u in job.units for p in [u.path] + fmt.side_paths(u.path)]


def _frame_pattern(job: PlannedJob) -> list[re.Pattern]:
    """For per-frame formats, the resolved names of the numbered frame files (NAME_0000.ext …)."""
    if format_for(name=job.format).animated:
        return []
    out = []
    for u in job.units:
        r = Path(resolved(u.path))
        out.append(re.compile(re.escape(str(r.parent / r.stem)) + r"_\d{4,}" + re.escape(r.suffix) + "$"))
    return out


def _collisions(jobs: list[PlannedJob]) -> list[MhrError]:
    """Two jobs writing one file, on resolved paths (symlinked folders followed), including the
    numbered frame files of the per-frame formats."""
    seen: dict[str, tuple[str, Path]] = {}
    problems: list[MhrError] = []
    for j in jobs:
        for p in planned_paths(j):
            key = resolved(p)
            if key in seen and seen[key][0] != j.label:
                problems.append(InvalidOutput(f"{p}: written by both {seen[key][0]} and {j.label}"))
            seen.setdefault(key, (j.label, p))
    for j in jobs:
        for pattern in _frame_pattern(j):
            for key, (label, p) in seen.items():
                if label != j.label and pattern.match(key):
                    problems.append(InvalidOutput(f"{p}: written by {label} and as a frame file of {j.label}"))
    return problems
