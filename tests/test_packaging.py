"""The installed tool, not the source tree: every package is listed in pyproject.toml, and a wheel
built from the repository runs ``mhr export`` on the embedded default model from an empty folder.

The distribution is ``mhr-cli`` (PyPI's ``mhr`` is Meta's official MHR package): the wheel never
depends on ``mhr``, and it installs and runs beside the official package in one environment. The
official wheel (``mhr==1.0.1`` from the package index) is installed with ``--no-deps``: it needs
torch and pymomentum, too heavy for this check; its pure-Python ``mhr.io`` still imports (torch is a
test dependency here).

The wheel is installed with ``pip install --no-deps --target`` and run with ``python -S`` (no site
initialisation, so the editable install of the test environment cannot answer the imports); the
dependencies come from this environment's site-packages, given explicitly.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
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


OFFICIAL = "mhr==1.0.1"   # facebookresearch/MHR on PyPI


def _normalised(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:  # noqa: ANN001
    wheels = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                           "-q", "-w", str(wheels)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    (built,) = wheels.glob("*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory) -> Path:  # noqa: ANN001
    target = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q",
                           "--target", str(target), str(wheel)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return target


def _metadata(wheel: Path) -> list[tuple[str, str]]:
    with zipfile.ZipFile(wheel) as zf:
        (name,) = [n for n in zf.namelist() if n.endswith(".dist-info/METADATA")]
        text = zf.read(name).decode()
    head = text.split("\n\n", 1)[0]
    return [tuple(line.split(": ", 1)) for line in head.splitlines() if ": " in line]  # type: ignore[misc]


def test_the_distribution_is_mhr_cli_and_never_pulls_the_official_mhr(wheel: Path) -> None:
    assert wheel.name.startswith("mhr_cli-"), wheel.name
    meta = _metadata(wheel)
    assert dict(meta)["Name"] == "mhr-cli"
    requires = [v for k, v in meta if k == "Requires-Dist"]
    assert any(r.startswith("numpy") for r in requires), requires   # the metadata was read
    names = {_normalised(re.split(r"[\s\[<>=!~;(]", r, maxsplit=1)[0]) for r in requires}
    assert "mhr" not in names, requires                              # extras included
    extras = {v for k, v in meta if k == "Provides-Extra"}
    assert "distributed" in extras, extras


def _dependency_paths() -> str:
    """This environment's site-packages folders (a venv's own and any it extends through a .pth),
    given explicitly: ``python -S`` reads no .pth file, so no editable install answers an import."""
    paths = [sysconfig.get_paths()["purelib"]] + [p for p in sys.path if p.endswith("site-packages")]
    return ":".join(dict.fromkeys(paths))


def _run_installed(target: Path, cwd: Path, code: str) -> subprocess.CompletedProcess:
    deps = _dependency_paths()
    env = {"PYTHONPATH": f"{target}:{deps}", "PATH": "/usr/bin:/bin", "HOME": str(cwd)}
    return subprocess.run([sys.executable, "-S", "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


def test_the_wheel_holds_the_model_and_every_format(installed: Path) -> None:
    assert (installed / "mhr_cli" / "sample_assets" / "lod1.fbx").is_file()
    assert (installed / "mhr_cli" / "formats" / "fbx" / "writer.py").is_file()
    assert not (installed / "formats").exists() and not (installed / "sample_assets").exists()
    assert not (installed / "tests").exists()
    if shutil.which("cc") or shutil.which("gcc"):   # the optional compiled kernel is built with the wheel
        assert list((installed / "mhr_cli").glob("_skin_kernel*.so")), sorted(p.name for p in (installed / "mhr_cli").iterdir())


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


@pytest.fixture(scope="module")
def beside_official(wheel: Path, tmp_path_factory) -> Path:  # noqa: ANN001
    """One environment (a ``--target`` folder) holding this tool and the official ``mhr`` package,
    installed by one pip run."""
    target = tmp_path_factory.mktemp("both")
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q",
                           "--target", str(target), str(wheel), OFFICIAL], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return target


def test_the_tool_runs_beside_the_official_package(beside_official: Path, tmp_path: Path) -> None:
    target = beside_official
    code = ("import importlib.metadata as md, sys; "
            "print(sorted((d.metadata['Name'], d.version) for d in md.distributions(path=[sys.argv[1]]))); "
            "import mhr, mhr.io, mhr_cli; print(mhr.__version__, mhr.__file__, mhr_cli.__file__); "
            "print(mhr.io.get_mhr_fbx_path(mhr.io.get_default_asset_folder(), 1))")
    env = {"PYTHONPATH": f"{target}:{_dependency_paths()}", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    done = subprocess.run([sys.executable, "-S", "-c", code, str(target)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    dists, versions, fbx = done.stdout.splitlines()
    assert dists == "[('mhr', '1.0.1'), ('mhr-cli', '0.1.0')]", dists
    official_version, official_file, ours = versions.split()
    assert official_version == "1.0.1" and official_file == str(target / "mhr" / "__init__.py")
    assert ours == str(target / "mhr_cli" / "__init__.py")
    assert fbx.endswith("/assets/lod1.fbx")
    # the `mhr` command is this tool's (the official package installs no command)
    script = target / "bin" / "mhr"
    assert "mhr_cli" in script.read_text()
    done = subprocess.run([sys.executable, "-S", str(script), "--version"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and done.stdout.strip() == "mhr (mhr-cli) 0.1.0", done.stdout + done.stderr
    done = subprocess.run([sys.executable, "-S", str(script), "export", "--format", "obj", "-o", "rest.obj"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert (tmp_path / "rest.obj").stat().st_size > 100_000
