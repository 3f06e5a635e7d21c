"""``mhr fit`` as batch jobs: one job per file, or a long sequence in chunks (``mhr convert``'s
jobs, in :mod:`mhr_cli.smpl.jobs`, share the file pairs and the writing).

**Chunks with overlapping warm starts.** ``mhr fit`` warm-starts every frame from the one
before, so a sequence is one chain. ``--chunk C --overlap K`` cuts frames ``[0, F)`` into
chunks ``[c·C, min(F, (c+1)·C))``; chunk ``c > 0`` fits from frame ``c·C − K``: its first frame
starts cold (the staged fit) and the K *lead-in* frames carry the warm-start chain to the
chunk's first kept frame, where it has forgotten the cold start; the lead-in results are
discarded. A stitch job, run when every chunk is done, concatenates the kept frames in order
and writes the output (its ``fit`` record says ``chunks: {size, overlap}``). The stitched fit
matches the one-chain fit to the fitter's convergence (tests/test_distributed_fit.py measures
it frame by frame). A shared identity is refined over the whole sequence at once, so
``--single-identity`` keeps a file in one job.

Each worker loads a model and builds its fitter once per process and keeps them; outputs are
written into a staging folder and moved into place whole (chunk files are intermediate, in a
hidden ``.OUTPUT.chunks`` folder the stitch removes).
"""
from __future__ import annotations

import shutil
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mhr_cli.distributed.cache import cached_model, model_files
from mhr_cli.distributed.job import Job, JobResult, guarded, job_keys
from mhr_cli.distributed.staging import publish, publish_record, staged
from mhr_cli.errors import FitError, InvalidOutput, InvalidParameters
from mhr_cli.files import npz_bytes, read_npz, write_bytes_atomic
from mhr_cli.fit.fitter import Fitter
from mhr_cli.fit.lodmap import lod1_to_model_map
from mhr_cli.fit.options import FitOptions
from mhr_cli.fit.targets import MAX_TARGET, MESH_SUFFIXES, check_mapped_targets, load_targets, load_weights
from mhr_cli.model import Model
from mhr_cli.outputs import PARAM_SUFFIXES, check_output
from mhr_cli.params import Params, write_params
from mhr_cli.safeload import not_a_file

DEFAULT_OVERLAP = 8
TARGET_SUFFIXES = (".npy", ".npz") + MESH_SUFFIXES
ERROR_FIELDS = ("vertex_error_mm", "vertex_error_max_mm")


@dataclass(frozen=True)
class FitSpec:
    """One fit job: the frames ``fit`` of ``vertices`` are fitted, ``keep`` of them kept."""

    vertices: Path
    output: Path
    assets: Path | None
    lod: int
    robust: str = "gm"
    correctives: bool = True
    single_identity: bool = False
    weights: Path | None = None
    weights_key: str = "weights"
    fps: float | None = None
    fit: tuple[int, int] | None = None     # frames fitted (None: all)
    keep: tuple[int, int] | None = None    # frames kept (None: all)
    chunk_file: Path | None = None         # a chunk's intermediate result (None: write ``output``)


@dataclass(frozen=True)
class StitchSpec:
    spec: FitSpec            # the whole file's spec
    chunks: tuple[Path, ...]
    size: int
    overlap: int


# -- per-process fitters (a worker builds each once; models come from the one model cache) ------

_LOCK = threading.Lock()
_FITTERS: dict[tuple, Fitter] = {}


def cached_fitter(spec: FitSpec) -> Fitter:
    """The fitter of ``spec``'s model and options, built once per process."""
    key = (str(spec.assets), spec.lod, spec.robust, spec.correctives, str(spec.weights), spec.weights_key)
    model = cached_model(spec.assets, spec.lod)
    with _LOCK:
        if key not in _FITTERS:
            w = None
            if spec.weights is not None:
                w = load_weights(spec.weights, model.mesh.num_vertices, spec.weights_key, lod1_to_model_map(model))
            _FITTERS[key] = Fitter(model, FitOptions(robust=spec.robust, correctives=spec.correctives), w)
        return _FITTERS[key]


# -- targets ----------------------------------------------------------------------------------

def count_frames(path: Path, num_vertices: int, lod: int) -> int:
    """Frames of a targets file (an ``.npy`` is only mapped, not read)."""
    if path.suffix.lower() == ".npy" and path.is_file():
        try:
            a = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise FitError(f"{path}: not a readable .npy file ({e})") from None
        check_mapped_targets(a, path, num_vertices, lod)
        return 1 if a.ndim == 2 else int(a.shape[0])
    return int(load_targets(path, num_vertices, lod).shape[0])


def load_frames(path: Path, num_vertices: int, lod: int, frames: tuple[int, int] | None) -> np.ndarray:
    """Target frames ``[a, b)`` of a file, checked (an ``.npy`` is mapped and only the slice read)."""
    if frames is None or path.suffix.lower() != ".npy":
        t = load_targets(path, num_vertices, lod)
        return t if frames is None else t[frames[0]:frames[1]]
    a = np.load(path, mmap_mode="r", allow_pickle=False)
    check_mapped_targets(a, path, num_vertices, lod)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (num_vertices, 3):
        return load_targets(path, num_vertices, lod)[frames[0]:frames[1]]   # its error message
    t = np.asarray(a[frames[0]:frames[1]], np.float64)
    bad = ~(np.abs(t) <= MAX_TARGET)   # NaN, inf, and beyond ±1e6 cm
    if bad.any():
        f, v, _ = (int(i) for i in np.argwhere(bad)[0])
        raise FitError(f"{path}: vertices[{frames[0] + f}, {v}] is not finite or beyond ±{MAX_TARGET:g} cm")
    return t


# -- job functions (run on the workers) ---------------------------------------------------------

def _fit_meta(spec: FitSpec, res: Any, extra: dict | None = None) -> dict[str, Any]:
    meta = {"lod": spec.lod, "single_identity": spec.single_identity, "robust": spec.robust,
            "correctives": bool(res.correctives)}
    return {**meta, **(extra or {})}


def write_fitted(output: Path, model: Model, params: Params, errors: dict[str, np.ndarray],
                 meta: dict[str, Any]) -> list[dict]:
    """A fitted parameter file (with its per-frame errors and fit record), staged and published."""
    folder = output.parent
    with staged(folder, output.name) as stage:
        tmp = stage / output.name
        write_params(tmp, params, model, errors, meta)
        return publish(stage, folder, [tmp])


def fit_errors(err: np.ndarray) -> dict[str, Any]:
    """A fit job's report fields: frames and the mean and worst vertex error (mm)."""
    e = np.asarray(err, np.float64)
    return {"frames": int(len(e)), "vertex_error_mm": {"mean": round(float(e.mean()), 4),
                                                       "max": round(float(e.max()), 4)}}


def fit_job(spec: FitSpec, tick: Callable[[int], None]) -> JobResult:
    """Fit a file (or a chunk of it); never raises for the job's own failure."""

    def body() -> tuple[list[dict], dict]:
        fitter = cached_fitter(spec)
        model = fitter.full.model
        targets = load_frames(spec.vertices, model.mesh.num_vertices, model.lod, spec.fit)
        res = fitter.fit_sequence(targets, single_identity=spec.single_identity, progress=lambda f: tick(1))
        k0, k1 = (0, len(targets)) if spec.keep is None or spec.fit is None else \
            (spec.keep[0] - spec.fit[0], spec.keep[1] - spec.fit[0])
        arrays = {"identity": res.identity[k0:k1], "pose": res.pose[k0:k1], "expression": res.expression[k0:k1],
                  "vertex_error_mm": res.vertex_error_mm[k0:k1], "vertex_error_max_mm": res.vertex_error_max_mm[k0:k1],
                  "correctives": np.asarray(res.correctives)}
        if spec.chunk_file is not None:
            spec.chunk_file.parent.mkdir(exist_ok=True)
            write_bytes_atomic(spec.chunk_file, npz_bytes(arrays))
            rec = publish_record(spec.chunk_file)
            return [rec], {"chunk": list(spec.keep or (0, len(targets))), **fit_errors(arrays["vertex_error_mm"])}
        outputs = write_fitted(spec.output, model, _params(arrays, spec.fps), _errors_of(arrays),
                               _fit_meta(spec, res))
        return outputs, fit_errors(arrays["vertex_error_mm"])

    return guarded(-1, body)


def _params(arrays: dict[str, np.ndarray], fps: float | None) -> Params:
    return Params(arrays["identity"], arrays["pose"], arrays["expression"], fps)


def _errors_of(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: arrays[k] for k in ERROR_FIELDS}


def stitch_job(stitch: StitchSpec, tick: Callable[[int], None]) -> JobResult:  # noqa: ARG001
    """Concatenate a long fit's chunks (kept frames, in order) into its output."""

    def body() -> tuple[list[dict], dict]:
        spec = stitch.spec
        model = cached_model(spec.assets, spec.lod)
        parts = [read_npz(p, FitError) for p in stitch.chunks]
        cat = {k: np.concatenate([p[k] for p in parts]) for k in
               ("identity", "pose", "expression", "vertex_error_mm", "vertex_error_max_mm")}
        meta = {"lod": spec.lod, "single_identity": False, "robust": spec.robust,
                "correctives": bool(all(bool(p["correctives"]) for p in parts)),
                "chunks": {"size": stitch.size, "overlap": stitch.overlap}}
        outputs = write_fitted(spec.output, model, _params(cat, spec.fps), _errors_of(cat), meta)
        shutil.rmtree(chunk_folder(spec.output), ignore_errors=True)
        return outputs, {**fit_errors(cat["vertex_error_mm"]), "chunks": len(parts)}

    return guarded(-1, body)


# -- planning ---------------------------------------------------------------------------------

def chunk_folder(output: Path) -> Path:
    return output.parent / f".{output.name}.chunks"


def chunk_ranges(frames: int, size: int, overlap: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(fitted, kept) frame ranges of each chunk (see the module docstring)."""
    if size < 1:
        raise InvalidParameters(f"--chunk must be at least 1 frame, got {size}")
    if overlap < 0:
        raise InvalidParameters(f"--overlap must be >= 0 frames, got {overlap}")
    out = []
    for a in range(0, frames, size):
        b = min(frames, a + size)
        out.append(((max(0, a - overlap), b), (a, b)))
    return out


def file_pairs(path: Path, output: Path, suffixes: tuple[str, ...], what: str, out_suffix: str,
               missing: type[Exception] = InvalidParameters) -> list[tuple[Path, Path]]:
    """(input, output) pairs: a file → ``output``; a folder → ``output/STEM.npz`` for each file in it.
    Every output is a parameter file (``.npz``/``.json``); a missing input file raises ``missing``."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in suffixes)
        if not files:
            raise InvalidParameters(f"{path}: no {what} files ({', '.join(suffixes)}) in the folder")
        if not output.is_dir():
            raise InvalidOutput(f"{output}: output folder does not exist (the input {path} is a folder)")
        pairs = [(p, output / f"{p.stem}{out_suffix}") for p in files]
    else:
        check_output(output, "output", PARAM_SUFFIXES)   # the output before the input (nothing read yet)
        if not path.is_file():
            raise missing(f"{path}: {what} file {not_a_file(path)}")
        pairs = [(path, output)]
    for _, out in pairs:   # a missing folder of a single output is made by the runner
        check_output(out, "output", PARAM_SUFFIXES)
    return pairs


def plan_fit(vertices: Path, output: Path, spec: FitSpec, chunk: int | None = None,
             overlap: int = DEFAULT_OVERLAP, out_suffix: str = ".npz") -> list[Job]:
    """The jobs of ``mhr fit`` over a file or a folder of target files (optionally chunked)."""
    pairs = file_pairs(Path(vertices), Path(output), TARGET_SUFFIXES, "target vertex", out_suffix, FitError)
    if chunk is not None and spec.single_identity:
        raise InvalidParameters("--chunk splits a sequence into independent chains; --single-identity refines "
                                "one identity over the whole sequence: use one or the other")
    model = cached_model(spec.assets, spec.lod)
    inputs_model = model_files(spec.assets, (spec.lod,))
    _, keys = job_keys([o for _, o in pairs])
    opts = {"lod": spec.lod, "robust": spec.robust, "correctives": spec.correctives,
            "single_identity": spec.single_identity, "fps": spec.fps, "weights_key": spec.weights_key}
    extra = [spec.weights] if spec.weights is not None else []
    jobs: list[Job] = []
    for (src, out), key in zip(pairs, keys):
        s = replace(spec, vertices=src, output=out)
        inputs = tuple([src] + extra + inputs_model)
        frames = count_frames(src, model.mesh.num_vertices, model.lod)
        common = dict(inputs=inputs, kind="fit", folders=(out.parent,), stage_names=(out.name,))
        if chunk is None or frames <= chunk:
            jobs.append(Job(key, len(jobs), str(src), fit_job, s, options=opts, steps=frames, **common))
            continue
        ranges = chunk_ranges(frames, chunk, overlap)
        chunk_keys, chunk_files = [], []
        for c, (fit, keep) in enumerate(ranges):
            cf = chunk_folder(out) / f"{c:05d}.npz"
            ck = f"{key}#chunk{c:05d}"
            jobs.append(Job(ck, len(jobs), f"{src} frames {keep[0]}..{keep[1] - 1}", fit_job,
                            replace(s, fit=fit, keep=keep, chunk_file=cf),
                            options={**opts, "fit": list(fit), "keep": list(keep)}, steps=fit[1] - fit[0], **common))
            chunk_keys.append(ck)
            chunk_files.append(cf)
        jobs.append(Job(key, len(jobs), f"{src} (stitch {len(ranges)} chunks)", stitch_job,
                        StitchSpec(s, tuple(chunk_files), chunk, overlap),
                        options={**opts, "chunk": chunk, "overlap": overlap}, steps=0, after=tuple(chunk_keys),
                        **common))
    return jobs
