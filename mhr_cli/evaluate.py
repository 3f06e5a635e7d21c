"""``mhr eval``: evaluate a parameter file and write the result."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli.io_utils import npz_bytes, write_bytes_atomic
from mhr_cli.model import Posed, load_model
from mhr_cli.params import load_params


def posed_arrays(posed: Posed, faces: np.ndarray) -> dict[str, np.ndarray]:
    """The arrays ``mhr eval`` writes (float32, centimetres, model frame)."""
    return {"vertices": posed.vertices.astype(np.float32), "joints": posed.joints,
            "joint_rotations": posed.joint_rotations, "faces": faces.astype(np.int32)}


def evaluate_to_file(params_path: str | Path | None, output: str | Path, assets: str | Path | None = None,
                     lod: int = 1, correctives: bool = True, clamp: bool = False, fmt: str = "npz") -> dict[str, Any]:
    """Load, evaluate and write ``output`` atomically; returns a small summary."""
    model = load_model(assets, lod)
    params = load_params(params_path, model, clamp=clamp)
    posed = model.evaluate(params.identity, params.pose, params.expression, correctives=correctives)
    arrays = posed_arrays(posed, model.faces)
    if fmt == "json":
        doc = {k: v.tolist() for k, v in arrays.items()}
        doc["units"] = "cm"
        data = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()
    else:
        data = npz_bytes(arrays)
    write_bytes_atomic(output, data)
    return {"frames": posed.vertices.shape[0], "vertices": posed.vertices.shape[1],
            "joints": posed.joints.shape[1], "correctives": bool(correctives and model.correctives is not None)}
