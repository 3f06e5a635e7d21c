"""``mhr export`` as a library: plan jobs, validate all of them before any work, run, report.

A *job* is one parameter source (a file, or none for the neutral rest pose) written in one
format at one or more LODs. ``plan_export`` turns the command line (a single file, a folder
of parameter files, or a JSON/YAML manifest) into jobs and checks every path, format and
LOD combination first; ``run_plan`` runs them (serially or in worker processes), one
failing job never stopping the others; ``build_report`` summarises inputs, outputs (sizes,
SHA-256), timings and warnings.

Each job writes into a private staging folder beside its outputs and moves the files into
place only when all of them were written, so a failed or interrupted job leaves nothing.
"""
from __future__ import annotations

import hashlib
import importlib.util
import itertools
import json
import math
import os
import shutil
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

from formats import FORMATS, ExportJob, Format, format_for
from mhr_cli.errors import InvalidAsset, InvalidOutput, InvalidParameters, MhrError

PARAM_SUFFIXES = (".json", ".npz")
MANIFEST_SUFFIXES = (".yaml", ".yml")
DEFAULT_FORMAT = "glb"
DEFAULT_LOD = 1
DEFAULT_FPS = 30.0
STEPS = 100  # progress steps per writer call (writers of frame sequences report fractions)


@dataclass(frozen=True)
class Options:
    """Per-job options; ``None`` = not set here (a later layer or the built-in default decides)."""

    lod: str | None = None            # "0".."6" or "all"
    format: str | None = None
    fps: float | None = None
    bake_identity: bool | None = None
    bake_correctives: bool | None = None
    correctives: bool | None = None
    clamp: bool | None = None

    def over(self, base: "Options") -> "Options":
        """These options where set, else ``base``'s."""
        return Options(**{f.name: getattr(self, f.name) if getattr(self, f.name) is not None
                          else getattr(base, f.name) for f in fields(self)})


OPTION_NAMES = tuple(f.name for f in fields(Options))
ENTRY_KEYS = ("params", "output") + OPTION_NAMES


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
    fps: float | None
    bake_identity: bool
    bake_correctives: bool
    correctives: bool
    clamp: bool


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


# -- planning ---------------------------------------------------------------------------

def plan_export(params: Path | None, output: Path | None, assets: Path | None = None,
                options: Options = Options()) -> Plan:
    """Every job of one ``mhr export`` call, validated; raises on the first kind of problem found.

    ``params``: a parameter file, a folder of them, a manifest (``.yaml``/``.yml``, or a ``.json``
    with a top-level list or ``jobs``), or None (the neutral model). ``output``: the file for a
    single job; the folder for a folder or a manifest (for a manifest, optional: outputs are then
    relative to the manifest's folder).
    """
    from mhr_cli.model import available_lods, resolve_assets

    folder = resolve_assets(assets)
    lods_here = available_lods(folder)
    entries = _entries(params, output, options)
    problems: list[MhrError] = []
    jobs: list[PlannedJob] = []
    for i, (label, p, out, opts) in enumerate(entries):
        try:
            jobs.append(_plan_job(i, label, p, out, opts, lods_here, folder))
        except MhrError as e:
            problems.append(e)
    if not problems:
        problems += _collisions(jobs)
    if problems:
        first = problems[0]
        msg = str(first) if len(problems) == 1 else \
            f"{len(problems)} problems, nothing was written:\n  " + "\n  ".join(str(p) for p in problems)
        raise type(first)(msg)
    return Plan(folder, jobs)


def _entries(params: Path | None, output: Path | None,
             options: Options) -> list[tuple[str, Path | None, Path | None, Options]]:
    """(label, params, output, options) per job, before validation."""
    if params is None:
        return [("neutral rest pose", None, output, options)]
    params = Path(params)
    if params.is_dir():
        files = sorted(p for p in params.iterdir() if p.is_file() and p.suffix.lower() in PARAM_SUFFIXES)
        if not files:
            raise InvalidParameters(f"{params}: no parameter files ({', '.join(PARAM_SUFFIXES)}) in the folder")
        out_dir = _output_folder(output, f"--params {params} is a folder")
        ext = _format_named(options.format or DEFAULT_FORMAT, "--format").extensions[0]
        return [(str(p), p, out_dir / f"{p.stem}{ext}", options) for p in files]
    if _is_manifest(params):
        return _manifest_entries(params, output, options)
    return [(str(params), params, output, options)]


def _output_folder(output: Path | None, why: str) -> Path:
    if output is None:
        raise InvalidOutput(f"{why}: give the output folder with -o")
    if not output.is_dir():
        what = "is a file" if output.exists() else "does not exist (create it first)"
        raise InvalidOutput(f"{output}: output folder {what} ({why})")
    return output


def _is_manifest(path: Path) -> bool:
    suffix = path.suffix.lower()
    if suffix in MANIFEST_SUFFIXES:
        return True
    if suffix != ".json" or not path.is_file():
        return False
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, OSError):
        return False  # the parameter reader reports it properly
    return isinstance(data, list) or (isinstance(data, dict) and "jobs" in data)


def read_manifest(path: Path) -> Any:
    """The manifest's data (JSON, or YAML when PyYAML is installed)."""
    if not path.is_file():
        raise InvalidParameters(f"{path}: manifest not found")
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() in MANIFEST_SUFFIXES:
        try:
            import yaml  # optional: only YAML manifests need it
        except ImportError:
            raise InvalidParameters(f"{path}: reading a YAML manifest needs PyYAML (pip install pyyaml), "
                                    "or write the manifest as JSON") from None
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            raise InvalidParameters(f"{path}: invalid YAML{where}: {getattr(e, 'problem', e)}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InvalidParameters(f"{path}: invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None


def _manifest_entries(path: Path, output: Path | None,
                      options: Options) -> list[tuple[str, Path | None, Path | None, Options]]:
    data = read_manifest(path)
    defaults: dict[str, Any] = {}
    if isinstance(data, dict):
        unknown = sorted(set(data) - {"jobs", "defaults", "format_version"})
        if unknown:
            raise InvalidParameters(f"{path}: unknown top-level field(s) {unknown} (expected jobs, defaults)")
        defaults = data.get("defaults") or {}
        if not isinstance(defaults, dict):
            raise InvalidParameters(f"{path}: defaults must be a mapping of options")
        data = data.get("jobs")
    if not isinstance(data, list) or not data:
        raise InvalidParameters(f"{path}: jobs must be a non-empty list")
    base_dir = path.parent
    out_dir = _output_folder(output, f"manifest {path}") if output is not None else base_dir
    default_opts = _entry_options(defaults, f"{path}: defaults", allow_paths=False).over(options)
    entries = []
    for i, item in enumerate(data):
        where = f"{path}: jobs[{i}]"
        if isinstance(item, str):
            item = {"params": item}
        if not isinstance(item, dict):
            raise InvalidParameters(f"{where}: expected a mapping (params, output, lod, format, …)")
        opts = _entry_options(item, where, allow_paths=True).over(default_opts)
        p = item.get("params")
        if p is not None and not isinstance(p, str):
            raise InvalidParameters(f"{where}: params must be a path (string) or null")
        params = (base_dir / p) if p else None
        out = item.get("output")
        if out is not None and not isinstance(out, str):
            raise InvalidParameters(f"{where}: output must be a path (string)")
        if out is None:
            stem = params.stem if params else "neutral"
            out = f"{stem}{_format_named(opts.format or DEFAULT_FORMAT, where + ': format').extensions[0]}"
        entries.append((where, params, out_dir / out, opts))
    return entries


def _entry_options(item: dict[str, Any], where: str, allow_paths: bool) -> Options:
    """A manifest mapping's options, type-checked (dashes or underscores in keys)."""
    norm = {str(k).replace("-", "_"): v for k, v in item.items()}
    allowed = ENTRY_KEYS if allow_paths else OPTION_NAMES
    unknown = sorted(set(norm) - set(allowed))
    if unknown:
        raise InvalidParameters(f"{where}: unknown field(s) {unknown} (allowed: {', '.join(allowed)})")
    kw: dict[str, Any] = {}
    for name in OPTION_NAMES:
        if name not in norm or norm[name] is None:
            continue
        v = norm[name]
        if name == "lod":
            if isinstance(v, bool) or not isinstance(v, (int, str)):
                raise InvalidParameters(f"{where}: lod must be 0..6 or 'all', got {v!r}")
            v = str(v)
        elif name == "format":
            if not isinstance(v, str):
                raise InvalidParameters(f"{where}: format must be a name, got {v!r}")
        elif name == "fps":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InvalidParameters(f"{where}: fps must be a number, got {v!r}")
            v = float(v)
        elif not isinstance(v, bool):
            raise InvalidParameters(f"{where}: {name} must be true or false, got {v!r}")
        kw[name] = v
    return Options(**kw)


def _format_named(name: str, where: str) -> Format:
    if name not in FORMATS:
        raise InvalidOutput(f"{where}: unknown format '{name}' (known: {', '.join(sorted(FORMATS))})")
    return FORMATS[name]


def _plan_job(index: int, label: str, params: Path | None, output: Path | None, opts: Options,
              lods_here: list[int], assets: Path) -> PlannedJob:
    if output is None:
        raise InvalidOutput(f"{label}: no output path (-o)")
    output = Path(output)
    # format: named, or from the extension; a named format fills in a missing extension
    if opts.format is not None:
        fmt = _format_named(opts.format, f"{label}: format")
        if not output.suffix:
            output = output.with_name(output.name + fmt.extensions[0])
        elif output.suffix.lower() not in fmt.extensions:
            raise InvalidOutput(f"{output}: format '{fmt.name}' writes {'/'.join(fmt.extensions)} files, "
                                f"not '{output.suffix}'")
    else:
        fmt = format_for(output)
    if fmt.writer is None:
        raise InvalidOutput(f"{output}: format '{fmt.name}' can be read but not written")
    module = fmt.writer.partition(":")[0]
    if importlib.util.find_spec(module) is None:
        raise InvalidOutput(f"{output}: the '{fmt.name}' writer ({module}) is not available in this installation")
    # LODs
    lod = opts.lod if opts.lod is not None else str(DEFAULT_LOD)
    if lod == "all":
        lods = tuple(lods_here)
    else:
        try:
            n = int(lod)
        except ValueError:
            raise InvalidOutput(f"{label}: lod must be 0..6 or 'all', got {lod!r}") from None
        if n not in lods_here:
            raise InvalidAsset(f"{label}: LOD{n} is not in the assets folder {assets} (available: "
                               f"{', '.join(str(x) for x in lods_here)})")
        lods = (n,)
    # options that the format cannot honour
    rigged = ", ".join(sorted(f.name for f in FORMATS.values() if f.writer and f.animated))
    for flag, value in (("--bake-identity", opts.bake_identity), ("--bake-correctives", opts.bake_correctives),
                        ("--fps", opts.fps)):
        if value and not fmt.animated:
            raise InvalidOutput(f"{output}: {flag} applies to the rigged formats ({rigged}), not '{fmt.name}'")
    correctives = opts.correctives if opts.correctives is not None else True
    if opts.bake_correctives and not correctives:
        raise InvalidOutput(f"{label}: --bake-correctives contradicts --no-correctives")
    if opts.fps is not None and (not math.isfinite(opts.fps) or opts.fps <= 0):
        raise InvalidOutput(f"{label}: fps must be a positive number, got {opts.fps}")
    # paths
    if params is not None:
        if not params.is_file():
            raise InvalidParameters(f"{params}: parameter file not found" if not params.exists()
                                    else f"{params}: is not a file")
        if params.suffix.lower() not in PARAM_SUFFIXES:
            raise InvalidParameters(f"{params}: unsupported parameter file type '{params.suffix}' "
                                    f"(use {', '.join(PARAM_SUFFIXES)})")
    folder = output.parent if str(output.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidOutput(f"{output}: output folder '{folder}' does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InvalidOutput(f"{output}: output folder '{folder}' is not writable")
    if len(lods) > 1 and not fmt.multi_lod:
        units = [Unit((n,), output.with_name(f"{output.stem}_lod{n}{output.suffix}")) for n in lods]
    elif lod == "all" and not fmt.multi_lod:
        units = [Unit(lods, output.with_name(f"{output.stem}_lod{lods[0]}{output.suffix}"))]
    else:
        units = [Unit(lods, output)]
    for u in units:
        for p in [u.path] + _side_paths(fmt.name, u.path):
            if p.is_dir():
                raise InvalidOutput(f"{p}: is a folder, not a file")
    return PlannedJob(index, label, params, output, fmt.name, lods, units, opts.fps, bool(opts.bake_identity),
                      bool(opts.bake_correctives), correctives, bool(opts.clamp))


def _side_paths(format_name: str, path: Path) -> list[Path]:
    """Files a writer puts beside its main file (known in advance)."""
    if format_name == "gltf":
        return [path.with_suffix(".bin")]
    if format_name == "obj":
        return [path.with_suffix(".mtl")]
    return []


def _collisions(jobs: list[PlannedJob]) -> list[MhrError]:
    seen: dict[Path, str] = {}
    problems: list[MhrError] = []
    for j in jobs:
        for u in j.units:
            for p in [u.path] + _side_paths(j.format, u.path):
                key = Path(os.path.abspath(p))
                if key in seen:
                    problems.append(InvalidOutput(f"{p}: written by both {seen[key]} and {j.label}"))
                seen[key] = j.label
    return problems


# -- running ------------------------------------------------------------------------------

_MODELS: dict[tuple[str, int], Any] = {}
_STAGING = itertools.count()


def _model(assets: Path, lod: int):  # noqa: ANN202
    """Models are loaded once per process (a batch reuses them across jobs)."""
    from mhr_cli.model import load_model

    key = (str(assets), lod)
    if key not in _MODELS:
        _MODELS[key] = load_model(assets, lod)
    return _MODELS[key]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _provenance(job: PlannedJob, models: dict[int, Any], params_sha: str | None) -> dict[str, Any]:
    """What the file's metadata records about its inputs (names and digests, no absolute paths)."""
    from mhr_cli import __version__
    from mhr_cli.io_utils import file_digest

    def src(path: str) -> dict[str, str]:
        p = Path(path)
        try:
            return {"file": p.name, "sha256": file_digest(p)}
        except OSError:
            return {"file": p.name}

    model = {f"lod{n}": {k: src(v) for k, v in sorted(m.sources.items()) if k != "assets"}
             for n, m in sorted(models.items())}
    out: dict[str, Any] = {"generator": f"mhr {__version__}", "model": model,
                           "params": ({"file": job.params.name, "sha256": params_sha} if job.params else None),
                           "options": {"bake_identity": job.bake_identity, "bake_correctives": job.bake_correctives,
                                       "correctives": job.correctives, "clamp": job.clamp}}
    return out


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
    from mhr_cli.params import load_params

    models = {n: _model(assets, n) for n in job.lods}
    params = load_params(job.params, models[job.lods[0]], clamp=job.clamp)
    params_sha = _sha256(job.params) if job.params else None
    fps = job.fps or params.fps or DEFAULT_FPS
    writer = FORMATS[job.format].load("writer")
    folder = job.output.parent if str(job.output.parent) else Path(".")
    # a prefix unique to this run, so the clean-up finds the folder even if a signal lands
    # between its creation and the ``try``
    prefix = f".{job.output.name}.mhr-{os.getpid()}-{next(_STAGING)}-"
    try:
        staging = Path(tempfile.mkdtemp(prefix=prefix, dir=folder))
        written: list[tuple[Path, Unit]] = []
        for unit in job.units:
            unit_models = {n: models[n] for n in unit.lods}
            done = [0]

            def advance(fraction: float) -> None:
                steps = int(fraction * STEPS)
                if steps > done[0]:
                    tick(steps - done[0])
                    done[0] = steps

            ej = ExportJob(unit_models, params, fps=fps, bake_identity=job.bake_identity,
                           bake_correctives=job.bake_correctives, correctives=job.correctives,
                           extras=_provenance(job, unit_models, params_sha), progress=advance)
            for f in writer(staging / unit.path.name, ej):
                written.append((Path(f), unit))
            advance(1.0)
        # every file of the job exists: move them into place
        outputs = []
        for f, unit in written:
            final = folder / f.relative_to(staging)
            os.replace(f, final)
            outputs.append({"path": str(final), "bytes": final.stat().st_size, "sha256": _sha256(final),
                            "lods": list(unit.lods)})
        return outputs, params_sha, _provenance(job, models, params_sha)["model"]
    finally:
        for leftover in folder.glob(prefix + "*"):
            shutil.rmtree(leftover, ignore_errors=True)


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


# -- reporting ------------------------------------------------------------------------------

def build_report(plan: Plan, results: list[JobResult], seconds: float) -> dict[str, Any]:
    """The ``--report`` JSON: inputs, outputs (size, SHA-256), timings, warnings, errors."""
    from mhr_cli import __version__

    jobs = []
    for j, r in zip(plan.jobs, results):
        entry: dict[str, Any] = {
            "index": j.index, "source": j.label, "params": str(j.params) if j.params else None,
            "params_sha256": r.params_sha256, "model": r.model, "format": j.format, "lods": list(j.lods),
            "output": str(j.output),
            "options": {"fps": j.fps, "bake_identity": j.bake_identity, "bake_correctives": j.bake_correctives,
                        "correctives": j.correctives, "clamp": j.clamp},
            "status": r.status, "outputs": r.outputs, "seconds": round(r.seconds, 4), "warnings": r.warnings,
        }
        if not r.ok:
            entry["error"] = r.error
            entry["exit_code"] = r.exit_code
            if r.traceback:
                entry["traceback"] = r.traceback
        jobs.append(entry)
    failed = sum(not r.ok for r in results)
    return {"format": "mhr-export-report/1", "generator": f"mhr {__version__}", "ok": failed == 0,
            "assets": str(plan.assets), "jobs": jobs,
            "summary": {"jobs": len(results), "succeeded": len(results) - failed, "failed": failed,
                        "files": sum(len(r.outputs) for r in results),
                        "bytes": sum(o["bytes"] for r in results for o in r.outputs),
                        "seconds": round(seconds, 4)}}


def write_report(path: Path, report: dict[str, Any]) -> None:
    from mhr_cli.io_utils import write_bytes_atomic

    write_bytes_atomic(path, (json.dumps(report, indent=2) + "\n").encode("utf-8"))


def check_report_path(path: Path | None) -> None:
    """Fail before any work if the report cannot be written."""
    if path is None:
        return
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise InvalidOutput(f"{path}: --report is a folder, not a file")
    if not folder.is_dir():
        raise InvalidOutput(f"{path}: report folder '{folder}' does not exist")
