"""mhr: load the MHR body model and turn its parameters into assets.

    from mhr_cli import load_model, load_params
    model = load_model(lod=1)            # embedded default, or load_model("path/to/assets", lod=1)
    posed = model.evaluate(identity, pose, expression)

The names below are imported on first use, so ``import mhr_cli`` (and ``mhr --help``)
loads neither numpy nor scipy.
"""
from __future__ import annotations

import importlib
from typing import Any

from mhr_cli.constants import __version__

_EXPORTS = {
    "load_model": "mhr_cli.assets", "resolve_assets": "mhr_cli.assets",
    "Model": "mhr_cli.model", "Posed": "mhr_cli.model", "Skeleton": "mhr_cli.model", "LodMesh": "mhr_cli.model",
    "Params": "mhr_cli.params", "load_params": "mhr_cli.params", "write_params": "mhr_cli.params",
    "RigOptions": "mhr_cli.evaluate", "pose_rig": "mhr_cli.evaluate", "posed_frames": "mhr_cli.evaluate",
    "RigPose": "mhr_cli.rigpose", "PosedFrames": "mhr_cli.rigpose",
    "MhrError": "mhr_cli.errors", "InvalidAsset": "mhr_cli.errors", "InvalidParameters": "mhr_cli.errors",
    "InvalidOutput": "mhr_cli.errors", "FitError": "mhr_cli.errors", "MhrWarning": "mhr_cli.errors",
}
__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'mhr_cli' has no attribute {name!r}")
