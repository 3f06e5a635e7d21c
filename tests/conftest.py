"""Shared fixtures: the real MHR reference data (read in place) and an isolated import cache."""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

def _find_reference() -> Path:
    """``$MHR_REFERENCE``, else ``../shared/reference/mhr`` beside the checkout (no machine-specific paths)."""
    if os.environ.get("MHR_REFERENCE"):
        return Path(os.environ["MHR_REFERENCE"]).resolve()
    return (ROOT / ".." / "shared" / "reference" / "mhr").resolve()


REFERENCE = _find_reference()
SAM3D = ("img_subj00", "img_subj01")


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep the tests' FBX import cache out of the user's cache folder."""
    os.environ["MHR_CACHE_DIR"] = str(tmp_path_factory.mktemp("mhr-cache"))


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """``../shared/reference/mhr`` (or ``$MHR_REFERENCE``); tests skip only when it is absent."""
    if not (REFERENCE / "lod6.fbx").is_file():
        pytest.skip(f"MHR reference data not found at {REFERENCE} (../shared is absent)")
    return REFERENCE


@pytest.fixture(scope="session")
def lod6_model(reference_dir: Path):
    """The real MHR LOD6 rig (no corrective second layer in the shared set)."""
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(reference_dir, lod=6)


@pytest.fixture(scope="session")
def sam3d_outputs(reference_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    """The real SAM 3D Body outputs, by name."""
    out = {}
    for name in SAM3D:
        with np.load(reference_dir / "sam3d_body_outputs" / f"{name}.npz") as z:
            out[name] = {k: z[k] for k in z.files}
    return out


def camera_to_model(points_m: np.ndarray) -> np.ndarray:
    """SAM 3D Body camera frame (x, -y, -z, metres) → model frame (cm)."""
    return np.asarray(points_m, dtype=np.float64) * np.array([1.0, -1.0, -1.0]) * 100.0


@pytest.fixture(scope="session")
def default_model():
    """The embedded default model at LOD1 (built by the sample-assets generator)."""
    from mhr_cli.assets import available_lods, default_assets_dir, load_model

    if not available_lods(default_assets_dir()):
        pytest.fail("the embedded default model is missing from sample_assets/ (regenerate it: mhr sample)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(None, lod=1)
