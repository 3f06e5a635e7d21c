"""The installed tool, not the source tree: every package is listed in pyproject.toml, and a wheel
built from the repository runs ``mhr export`` on the embedded default model from an empty folder.

The wheel is installed with ``pip install --no-deps --target`` and run with ``python -S`` (no site
initialisation, so the editable install of the test environment cannot answer the imports); the
dependencies come from this environment's site-packages, given explicitly.
"""
from __future__ import annotations

import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _source_packages() -> set[str]:
    """Every folder holding Python modules, as the package name it installs under."""
    tool = _pyproject()["tool"]["setuptools"]
    out = set()
    for name, folder in tool["package-dir"].items():
        base = ROOT / folder
        for init in base.rglob("*.py"):
            rel = init.parent.relative_to(base)
            if "__pycache__" in rel.parts:
                continue
            out.add(".".join([name, *rel.parts]) if rel.parts else name)
    return out


def test_every_package_is_listed() -> None:
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    missing = _source_packages() - listed
    assert not missing, f"pyproject.toml [tool.setuptools] packages misses {sorted(missing)}"
    stale = {p for p in listed if p != "mhr_cli.sample_assets"} - _source_packages()
    assert not stale, f"pyproject.toml lists packages that do not exist: {sorted(stale)}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:  # noqa: ANN001
    wheels = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                           "-q", "-w", str(wheels)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    (wheel,) = wheels.glob("mhr-*.whl")
    target = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q",
                           "--target", str(target), str(wheel)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return target


def _run_installed(target: Path, cwd: Path, code: str) -> subprocess.CompletedProcess:
    deps = sysconfig.get_paths()["purelib"]
    env = {"PYTHONPATH": f"{target}:{deps}", "PATH": "/usr/bin:/bin", "HOME": str(cwd)}
    return subprocess.run([sys.executable, "-S", "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


def test_the_wheel_holds_the_model_and_every_format(installed: Path) -> None:
    assert (installed / "mhr_cli" / "sample_assets" / "lod1.fbx").is_file()
    assert (installed / "mhr_cli" / "formats" / "fbx" / "writer.py").is_file()
    assert not (installed / "formats").exists() and not (installed / "sample_assets").exists()
    assert not (installed / "tests").exists()


def test_installed_mhr_exports_from_an_empty_folder(installed: Path, tmp_path: Path) -> None:
    code = ("import sys, mhr_cli; print(mhr_cli.__file__); from mhr_cli.cli import run; "
            "sys.argv = ['mhr', 'export', '-o', 'avatar.glb']; run()")
    done = _run_installed(installed, tmp_path, code)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert done.stdout.splitlines()[0].startswith(str(installed)), done.stdout  # not the source tree
    assert (tmp_path / "avatar.glb").stat().st_size > 1_000_000
    assert "wrote avatar.glb" in done.stdout


def test_installed_formats_are_registered(installed: Path, tmp_path: Path) -> None:
    code = ("from mhr_cli.formats import writable; import importlib; "
            "[importlib.import_module(f.writer.partition(':')[0]) for f in writable()]; "
            "print(' '.join(f.name for f in writable()))")
    done = _run_installed(installed, tmp_path, code)
    assert done.returncode == 0, done.stderr[-3000:]
    assert {"glb", "gltf", "usd", "fbx", "obj"} <= set(done.stdout.split())
