"""Full disks and unwritable temporary files (issue 18): every command and writer gives one
``error:`` line naming the output, exit code 5, and leaves nothing behind.

The full disk is a real one: a tmpfs of 256 KiB mounted for this module and filled to the last
byte (the tests run as root in CI; where mounting is not permitted they are skipped, saying so).
Unwritable temporary files are ``-o /proc/…`` (no file can be made there) and a file-size limit
(``RLIMIT_FSIZE``) in a subprocess.
"""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.cli import main

FILLER = "filler.bin"


def mhr(*args: object, cwd: Path) -> "object":
    old = os.getcwd()
    try:
        os.chdir(cwd)
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    finally:
        os.chdir(old)


@pytest.fixture(scope="module")
def full_disk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A mounted tmpfs with no free byte left (a filler file takes it all)."""
    where = tmp_path_factory.mktemp("fulldisk")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs to fill (needs root): {r.stderr.strip()}")
    try:
        with open(where / FILLER, "wb", buffering=0) as f:
            try:
                while True:
                    f.write(b"\0" * 4096)
            except OSError as e:
                assert e.errno == errno.ENOSPC
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory, reference_dir: Path) -> Path:
    """Every command's inputs, on an ordinary disk."""
    d = tmp_path_factory.mktemp("inputs")
    (d / "p.json").write_text(json.dumps({"pose": {"l_elbow_bend": 0.3}}))
    (d / "frames").mkdir()
    for k, name in enumerate(("img_subj00", "img_subj01")):
        (d / "frames" / f"frame_{k:04d}.npz").symlink_to(reference_dir / "sam3d_body_outputs" / f"{name}.npz")
    r = mhr("export", "--lod", "6", "--format", "obj", "-o", d / "m.obj", cwd=d)
    assert r.exit_code == 0, r.stderr
    r = mhr("eval", "--lod", "6", "-o", d / "e.npz", cwd=d)
    assert r.exit_code == 0, r.stderr
    with np.load(d / "e.npz") as z:
        np.save(d / "t.npy", z["vertices"][0])
    jobs = [{"params": "p.json", "output": f"j{i}.glb", "lod": 6} for i in range(2)]
    (d / "jobs.json").write_text(json.dumps({"jobs": jobs}))
    (d / "out").mkdir()
    for i in (1, 2):
        r = mhr("export", "--params", "jobs.json", "-o", "out", "--shard", f"{i}/2", "--report", f"s{i}.json", cwd=d)
        assert r.exit_code == 0, r.stderr
    return d


def commands(out: Path) -> list[tuple[object, ...]]:
    """Each command and writer with every output under ``out``."""
    runs: list[tuple[object, ...]] = [("eval", "--lod", "6", "--params", "p.json", "-o", out / "e.npz"),
                                      ("eval", "--lod", "6", "--params", "p.json", "-o", out / "e.json")]
    for ext in ("obj", "ply", "stl", "mesh-glb", "glb", "gltf", "fbx", "usda", "usdc", "usdz", "bvh"):
        fmt = ("--format", "mesh-glb") if ext == "mesh-glb" else ()
        runs.append(("export", "--lod", "1", "--params", "p.json", *fmt, "-o", out / f"x.{ext.replace('mesh-', '')}"))
    runs += [
        ("export", "--params", "jobs.json", "-o", out / "batch"),
        ("export", "--params", "jobs.json", "-o", "out2", "--report", out / "r.json"),
        ("animate", "frames", "--lod", "6", "-o", out / "a.npz"),
        ("animate", "frames", "--lod", "1", "-o", out / "a.glb"),
        ("animate", "frames", "--lod", "6", "-o", "anim.npz", "--report", out / "a.json"),
        ("preview", "--lod", "1", "-o", out / "p.png"),
        ("fit", "--lod", "6", "--vertices", "t.npy", "-o", out / "f.npz"),
        ("fit", "--lod", "6", "--vertices", "t.npy", "-o", "fit.npz", "--report", out / "f.json"),
        ("mapping", "build", "m.obj", "m.obj", "-o", out / "map.npz"),
        ("report", "merge", "s1.json", "s2.json", "-o", out / "merged.json"),
    ]
    return runs


def _clean_inputs(d: Path) -> None:
    for name in ("anim.npz", "fit.npz", "out2"):
        p = d / name
        if p.is_dir():
            import shutil

            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


@pytest.mark.parametrize("index", range(len(commands(Path("x")))))
def test_a_full_disk_is_one_line_exit_5_and_leaves_nothing(full_disk: Path, inputs: Path, index: int) -> None:
    args = commands(full_disk)[index]
    r = mhr(*args, cwd=inputs)
    _clean_inputs(inputs)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.exit_code == 5, (args, r.exit_code, r.stderr[-2000:])
    if "jobs.json" in args and "--report" not in args:   # a batch: a line per failed job and the summary
        assert errors[-1] == "error: 2 of 2 jobs failed", errors
        errors = errors[:-1]
    assert errors and all("no space left on device" in e and str(full_disk) in e for e in errors), r.stderr[-2000:]
    assert len(errors) in (1, 2) and ".mhr-" not in r.stderr, errors
    assert "Traceback" not in r.stderr and len(r.stderr.splitlines()) <= 4, r.stderr[-2000:]
    assert os.listdir(full_disk) == [FILLER], os.listdir(full_disk)


@pytest.mark.parametrize("index", range(len(commands(Path("x")))))
def test_an_uncreatable_temporary_file_is_exit_5(inputs: Path, index: int) -> None:
    """``/proc`` accepts no new file (and root passes every permission check there)."""
    args = commands(Path("/proc"))[index]
    r = mhr(*args, cwd=inputs)
    _clean_inputs(inputs)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.exit_code == 5, (args, r.exit_code, r.stderr[-2000:])
    # the output, or the folder a staging folder could not be made in
    assert len(errors) == 1 and "/proc" in errors[0] and "Traceback" not in r.stderr, r.stderr[-2000:]


def test_a_file_size_limit_is_exit_5(inputs: Path, tmp_path: Path) -> None:
    """RLIMIT_FSIZE (Python ignores SIGXFSZ, so the write fails with EFBIG)."""
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000)); "
            "from mhr_cli.cli import run; sys.argv = ['mhr'] + sys.argv[1:]; run()")
    for args in (("export", "--lod", "1", "--params", "p.json", "-o", tmp_path / "x.usdc"),
                 ("eval", "--lod", "1", "--params", "p.json", "-o", tmp_path / "e.npz")):
        r = subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=inputs, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 5, (args, r.returncode, r.stderr[-2000:])
        assert r.stderr.count("error:") == 1 and "file too large" in r.stderr, r.stderr[-2000:]
        assert list(tmp_path.iterdir()) == []


def test_pxr_diagnostics_become_one_reason() -> None:
    from formats.usd import pxr_summary

    flush = ("\n\tError in 'Ar::Write' at line 78 in file a.cpp : 'Error occurred writing file: No space left on "
             "device'\n\tError in 'Sdf::_FlushBuffer' at line 204 in file b.h : 'Failed to write bytes'") * 300
    assert pxr_summary(flush) == "no space left on device"
    other = "\n\tError in 'X' at line 1 in file c.cpp : 'Could not open layer'\n\tError in 'Y' at line 2 in file d : 'z'"
    assert pxr_summary(other) == "Could not open layer (and 1 more USD diagnostics)"
