"""Blender interoperability group: ``python -m pytest -m blender tests/interop``.

Blender runs as the ``bpy`` module (``bpy==4.2.0``, Python 3.11) in its own virtual environment
and in a subprocess: Blender bundles its own OpenUSD, which must not meet usd-core's in one
process. The environment is ``$MHR_BLENDER_PYTHON`` if set, else the venv at
``$MHR_BLENDER_VENV`` (default ``/tmp/mhr-bpy``), created with pip on first use.
These tests run only when selected with ``-m blender``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

BPY_REQUIREMENT = "bpy==4.2.0"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if "blender" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="Blender interop group: run with `python -m pytest -m blender tests/interop`")
    for item in items:
        if "blender" in item.keywords:
            item.add_marker(skip)


def _works(python: Path) -> bool:
    if not python.is_file():
        return False
    probe = subprocess.run([str(python), "-c", "import bpy, numpy"], capture_output=True, timeout=300)
    return probe.returncode == 0


def _python311() -> str:
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    found = shutil.which("python3.11")
    if not found:
        pytest.fail("bpy 4.2 needs Python 3.11: none found (set MHR_BLENDER_PYTHON to a Python with bpy)")
    return found


@pytest.fixture(scope="session")
def blender_python() -> Path:
    """An interpreter that can ``import bpy`` (created on first use; fails loudly, never skips)."""
    env = os.environ.get("MHR_BLENDER_PYTHON")
    if env:
        py = Path(env)
        if not _works(py):
            pytest.fail(f"MHR_BLENDER_PYTHON={env} cannot import bpy and numpy")
        return py
    venv = Path(os.environ.get("MHR_BLENDER_VENV", Path(tempfile.gettempdir()) / "mhr-bpy"))
    py = venv / "bin" / "python"
    if not _works(py):
        steps = [[_python311(), "-m", "venv", str(venv)],
                 [str(py), "-m", "pip", "install", "--quiet", BPY_REQUIREMENT]]
        for cmd in steps:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
            if done.returncode != 0:
                pytest.fail(f"setting up Blender failed: {' '.join(cmd)}\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
        if not _works(py):
            pytest.fail(f"{py}: bpy was installed but cannot be imported")
    return py
