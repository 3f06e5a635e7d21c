"""The per-process model cache of every job kind: a worker loads each model once and keeps it.

Jobs of any pipeline (export, fit, convert, animate) run many to a process; loading a model is
the slow part of a small job, so a worker keeps every model it loaded, by assets folder and LOD
(a Dask worker with several threads loads each once). :func:`model_files` names the files a
job at some LODs reads, for its ``--resume`` fingerprint.
"""
from __future__ import annotations

import threading
from pathlib import Path

from mhr_cli.assets import find_definition, load_model, resolve_assets
from mhr_cli.errors import MhrError
from mhr_cli.model import Model

_LOCK = threading.Lock()
_MODELS: dict[tuple[str, int], Model] = {}


def cached_model(assets: Path | None, lod: int) -> Model:
    """The model of ``assets`` (None: the embedded one) at ``lod``, loaded once per process."""
    key = (str(assets), lod)
    with _LOCK:
        if key not in _MODELS:
            _MODELS[key] = load_model(assets, lod)
        return _MODELS[key]


def model_files(assets: Path | None, lods: tuple[int, ...] | list[int]) -> list[Path]:
    """The files of ``assets`` a job at ``lods`` reads: the FBX of each LOD, the definition, and the
    corrective files present (a missing definition is left to the job to report)."""
    folder = resolve_assets(assets)
    files = [folder / f"lod{n}.fbx" for n in lods]
    try:
        files.append(find_definition(folder))
    except MhrError:
        pass  # the job reports it
    return files + [p for n in lods if (p := folder / f"corrective_blendshapes_lod{n}.npz").is_file()]
