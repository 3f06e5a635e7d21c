"""Where export jobs come from: one parameter file, a folder of them, or a JSON/YAML manifest.

Options come in layers: the command line is the base, a manifest's ``defaults:`` override it,
each job's own fields override those (:meth:`Options.over`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from mhr_cli import safeload
from mhr_cli.errors import InvalidOutput, InvalidParameters, UsageError
from mhr_cli.outputs import check_inside, check_output_folder, check_path_text
from mhr_cli.params import json_kind
from mhr_cli.formats import format_for, writable

PARAM_SUFFIXES = (".json", ".npz")
MANIFEST_SUFFIXES = (".yaml", ".yml")
DEFAULT_FORMAT = "glb"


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
    morph_range: str | None = None    # "unit" | "signed"
    max_influences: int | None = None
    skeleton: str | None = None       # mhr | mixamo | unity | smpl
    rest: str | None = None           # model | tpose
    units: str | None = None          # "cm" | "m", for formats that let one choose (FBX, USD, BVH)
    rotation_order: str | None = None  # BVH: ZXY …

    def over(self, base: "Options") -> "Options":
        """These options where set, else ``base``'s."""
        return Options(**{f.name: getattr(self, f.name) if getattr(self, f.name) is not None
                          else getattr(base, f.name) for f in fields(self)})


OPTION_NAMES = tuple(f.name for f in fields(Options))
ENTRY_KEYS = ("params", "output") + OPTION_NAMES


@dataclass(frozen=True)
class Entry:
    """One job as written by the user, before validation."""

    label: str                 # where the job came from, for messages
    params: Path | None        # None: the neutral rest pose
    output: Path | None
    options: Options


def job_entries(params: Path | None, output: Path | None, options: Options,
                allow_outside: bool = False) -> list[Entry]:
    """The jobs of one ``mhr export`` call, as written (a file, a folder of files, or a manifest)."""
    if params is None:
        return [Entry("neutral rest pose", None, output, options)]
    params = Path(params)
    if params.is_dir():
        files = sorted(p for p in params.iterdir() if p.is_file() and p.suffix.lower() in PARAM_SUFFIXES)
        if not files:
            raise InvalidParameters(f"{params}: no parameter files ({', '.join(PARAM_SUFFIXES)}) in the folder")
        out_dir = output_folder(output, f"--params {params} is a folder")
        ext = format_for(name=options.format or DEFAULT_FORMAT, where="--format").extensions[0]
        return [Entry(str(p), p, out_dir / f"{p.stem}{ext}", options) for p in files]
    if is_manifest(params):
        return manifest_entries(params, output, options, allow_outside)
    return [Entry(str(params), params, output, options)]


def output_folder(output: Path | None, why: str) -> Path:
    """``-o`` as the output folder of a batch (made when missing, see :mod:`mhr_cli.outputs`)."""
    if output is None:
        raise UsageError(f"{why}: give the output folder with -o")
    file_suffixes = {e for f in writable() for e in f.extensions} | {".json", ".npz", ".yaml", ".yml"}
    check_output_folder(output, why, file_suffixes)
    return output


def is_manifest(path: Path) -> bool:
    """A ``.yaml``/``.yml`` file, or a ``.json`` whose content is a manifest
    (:func:`mhr_cli.params.json_kind`: an object with ``jobs``, or a list of jobs)."""
    suffix = path.suffix.lower()
    if suffix in MANIFEST_SUFFIXES:
        return True
    if suffix != ".json" or not path.is_file():
        return False
    try:
        data = safeload.load_json(path, InvalidParameters)
    except InvalidParameters:
        return False  # the parameter reader reports it properly
    return json_kind(data, path) == "manifest"


def read_manifest(path: Path) -> Any:
    """The manifest's data (JSON, or YAML when PyYAML is installed)."""
    if not path.is_file():
        raise InvalidParameters(f"{path}: manifest not found")
    text = safeload.read_text(path, InvalidParameters, "manifest")
    if path.suffix.lower() in MANIFEST_SUFFIXES:
        try:
            import yaml  # noqa: F401 (optional: only YAML manifests need it)
        except ImportError:
            raise InvalidParameters(f"{path}: reading a YAML manifest needs PyYAML (pip install pyyaml), "
                                    "or write the manifest as JSON") from None
        # safe loader, aliases bounded (no alias bombs), depth bounded
        return safeload.parse_yaml(text, str(path), InvalidParameters)
    return safeload.parse_json(text, str(path), InvalidParameters)


def manifest_entries(path: Path, output: Path | None, options: Options, allow_outside: bool = False) -> list[Entry]:
    """A manifest's jobs: ``jobs:`` (a list of mappings or parameter paths) and optional ``defaults:``."""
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
    out_dir = output_folder(output, f"manifest {path}") if output is not None else base_dir
    default_opts = entry_options(defaults, f"{path}: defaults", allow_paths=False).over(options)
    return [_manifest_entry(item, f"{path}: jobs[{i}]", base_dir, out_dir, default_opts, allow_outside)
            for i, item in enumerate(data)]


def _manifest_entry(item: Any, where: str, base_dir: Path, out_dir: Path, defaults: Options,
                    allow_outside: bool = False) -> Entry:
    if isinstance(item, str):
        item = {"params": item}
    if not isinstance(item, dict):
        raise InvalidParameters(f"{where}: expected a mapping (params, output, lod, format, …)")
    own = entry_options(item, where, allow_paths=True)
    p = item.get("params")
    if p is not None and not isinstance(p, str):
        raise InvalidParameters(f"{where}: params must be a path (string) or null")
    params = (base_dir / p) if p else None
    out = item.get("output")
    if out is not None and not isinstance(out, str):
        raise InvalidParameters(f"{where}: output must be a path (string)")
    if out is not None and own.format is None and defaults.format is not None:
        # a default format applies to the jobs whose output it can write; an output named with
        # another format's extension (pose.usdc among glb jobs) keeps that format
        suffix = Path(out).suffix.lower()
        fmt = format_for(name=defaults.format, where=f"{where}: format")
        if suffix and suffix not in fmt.extensions:
            defaults = Options(**{**defaults.__dict__, "format": None})
    opts = own.over(defaults)
    if out is None:
        stem = params.stem if params else "neutral"
        out = f"{stem}{format_for(name=opts.format or DEFAULT_FORMAT, where=where + ': format').extensions[0]}"
    return Entry(where, params, _inside(out_dir, out, where, allow_outside), opts)


def _inside(root: Path, output: str, where: str, allow_outside: bool) -> Path:
    """``output`` relative to the output root; outside it (``..``, absolute) only when allowed."""
    check_path_text(Path(output), "output")
    rel = Path(output)
    if not allow_outside:
        if rel.is_absolute():
            raise InvalidOutput(f"{where}: output '{short_text(output)}' is an absolute path; outputs stay inside "
                                f"the output folder '{root}' (or pass --allow-outside)")
        if ".." in rel.parts:
            raise InvalidOutput(f"{where}: output '{short_text(output)}' leaves the output folder '{root}' "
                                "(or pass --allow-outside)")
    if os.path.normpath(output) in (".", "", os.sep):
        raise InvalidOutput(f"{where}: output '{short_text(output)}' is the output folder itself; name a file "
                            "in it")
    if not allow_outside:
        check_inside(root, root / rel, where)
    return root / rel


def short_text(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def entry_options(item: dict[str, Any], where: str, allow_paths: bool) -> Options:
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
        elif name in ("format", "skeleton", "rest", "units", "rotation_order"):
            if not isinstance(v, str):
                raise InvalidParameters(f"{where}: {name} must be a name, got {v!r}")
        elif name == "fps":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InvalidParameters(f"{where}: fps must be a number, got {v!r}")
            v = float(v)
        elif name in ("morph_range", "units"):
            if not isinstance(v, str):
                raise InvalidParameters(f"{where}: {name} must be a name, got {v!r}")
        elif name == "max_influences":
            if isinstance(v, bool) or not isinstance(v, int):
                raise InvalidParameters(f"{where}: max_influences must be 4 or 8, got {v!r}")
        elif not isinstance(v, bool):
            raise InvalidParameters(f"{where}: {name} must be true or false, got {v!r}")
        kw[name] = v
    return Options(**kw)
