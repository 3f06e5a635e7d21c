"""Issue 18's reliability round, outside the batch engine: outputs only ever regular files inside
the output folder, never an input or another role's file; path arguments the file system can hold;
FIFOs and devices refused as inputs."""
from __future__ import annotations

import json
import os
import re
import socket
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.cli import main


def mhr(*args: str, cwd: Path | None = None) -> "object":
    """Run the CLI in-process (stderr apart), from ``cwd``."""
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        return CliRunner().invoke(main, list(args), catch_exceptions=False)
    finally:
        os.chdir(old)


def error_lines(result) -> list[str]:  # noqa: ANN001
    return [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]


def one_error(result, code: int, text: str) -> None:  # noqa: ANN001
    assert result.exit_code == code, (result.exit_code, result.stdout, result.stderr)
    lines = error_lines(result)
    assert len(lines) == 1 and text in lines[0], result.stderr


def pose_file(path: Path) -> Path:
    path.write_text(json.dumps({"pose": {"l_elbow_bend": 0.3}}))
    return path


def special_files(tmp_path: Path) -> dict[str, Path]:
    """A FIFO, a socket, a character device (/dev/null's numbers; made as root) and a symlink."""
    out: dict[str, Path] = {}
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    out["FIFO"] = fifo
    sock_path = tmp_path / "sock.npz"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(sock_path))
    s.close()
    out["socket"] = sock_path
    dev = tmp_path / "null.npz"
    os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    out["device node"] = dev
    target = tmp_path / "elsewhere.npz"
    target.write_bytes(b"keep me")
    link = tmp_path / "link.npz"
    link.symlink_to(target)
    out["symbolic link"] = link
    return out


def _unchanged(paths: dict[str, Path]) -> None:
    for kind, p in paths.items():
        mode = os.lstat(p).st_mode
        assert {"FIFO": stat.S_ISFIFO, "socket": stat.S_ISSOCK, "device node": stat.S_ISCHR,
                "symbolic link": stat.S_ISLNK}[kind](mode), f"{p} was replaced"


# -- outputs are regular files: devices, FIFOs, sockets, symlinks refused before work, every option --

def test_every_output_option_refuses_devices_fifos_sockets_and_symlinks(tmp_path: Path, reference_dir: Path) -> None:
    specials = special_files(tmp_path)
    pose_file(tmp_path / "p.json")
    (tmp_path / "frames").mkdir()
    for k, name in enumerate(("img_subj00", "img_subj01")):
        (tmp_path / "frames" / f"frame_{k:04d}.npz").symlink_to(reference_dir / "sam3d_body_outputs" / f"{name}.npz")
    np.save(tmp_path / "t.npy", np.zeros((595, 3), np.float32))
    for kind, p in specials.items():
        name = p.name
        runs = [
            ("eval", "-o", name),
            ("export", "--params", "p.json", "--format", "obj", "--report", name, "-o", "x.obj"),
            ("export", "--params", "p.json", "--format", "obj", "--journal", name, "--report", "r.json",
             "-o", "y.obj"),
            ("fit", "--lod", "6", "--vertices", "t.npy", "-o", name),
            ("fit", "--lod", "6", "--vertices", "t.npy", "--report", name, "-o", "f.npz"),
            ("report", "merge", "p.json", "-o", name),
            ("animate", "frames", "--lod", "6", "--report", name, "-o", "a.npz"),
        ]
        for args in runs:
            r = mhr(*args, cwd=tmp_path)
            one_error(r, 5, f"{name}: is a {kind}, not a regular file")
    _unchanged(specials)
    assert (tmp_path / "elsewhere.npz").read_bytes() == b"keep me"
    assert not [p for p in tmp_path.iterdir() if p.suffix in (".obj", ".glb") or p.name == "r.json"]


def test_preview_and_mapping_refuse_a_fifo_output(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "o.png")
    one_error(mhr("preview", "--lod", "6", "-o", "o.png", cwd=tmp_path), 5, "o.png: is a FIFO")
    r = mhr("export", "--lod", "6", "--format", "obj", "-o", "m.obj", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    os.mkfifo(tmp_path / "map.npz")
    one_error(mhr("mapping", "build", "m_0000.obj" if (tmp_path / "m_0000.obj").exists() else "m.obj",
                  "m.obj", "-o", "map.npz", cwd=tmp_path), 5, "map.npz: is a FIFO")
    assert stat.S_ISFIFO(os.lstat(tmp_path / "map.npz").st_mode)


def test_a_manifest_output_dot_is_refused_not_written_beside_the_folder(tmp_path: Path) -> None:
    pose_file(tmp_path / "p.json")
    (tmp_path / "m.yaml").write_text('jobs:\n  - {params: p.json, output: ".", format: glb}\n')
    one_error(mhr("export", "--params", "m.yaml", "-o", "out", cwd=tmp_path), 5,
              "output '.' is the output folder itself")
    (tmp_path / "m.yaml").write_text('jobs:\n  - {params: p.json, output: "sub/..", format: glb}\n')
    one_error(mhr("export", "--params", "m.yaml", "-o", "out", "--allow-outside", cwd=tmp_path), 5,
              "is the output folder itself")
    assert not (tmp_path / "out.glb").exists() and not (tmp_path / "out").exists()


def test_a_symlinked_subfolder_cannot_lead_outputs_out_of_the_folder(tmp_path: Path) -> None:
    pose_file(tmp_path / "p.json")
    (tmp_path / "out").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "out" / "sub").symlink_to(tmp_path / "elsewhere")
    (tmp_path / "m.yaml").write_text("jobs:\n  - {params: p.json, output: sub/a.glb}\n")
    one_error(mhr("export", "--params", "m.yaml", "-o", "out", cwd=tmp_path), 5,
              "leaves the output folder 'out' through a symbolic link")
    assert not list((tmp_path / "elsewhere").iterdir())
    # a symlink that stays inside the folder is fine
    (tmp_path / "out" / "real").mkdir()
    (tmp_path / "out" / "alias").symlink_to(tmp_path / "out" / "real")
    (tmp_path / "m.yaml").write_text("jobs:\n  - {params: p.json, output: alias/a.glb, lod: 6}\n")
    r = mhr("export", "--params", "m.yaml", "-o", "out", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "out" / "real" / "a.glb").is_file()


# -- outputs never overwrite inputs, each other, reports or journals ---------------------------------

def test_an_output_equal_to_an_input_is_an_error_before_work(tmp_path: Path) -> None:
    r = mhr("eval", "--lod", "6", "-o", "e.npz", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    before = (tmp_path / "e.npz").read_bytes()
    pose = pose_file(tmp_path / "p.json").read_bytes()
    one_error(mhr("eval", "--lod", "6", "--params", "p.json", "-o", "p.json", cwd=tmp_path), 5,
              "p.json: the output would overwrite the input 'p.json'")
    os.link(tmp_path / "p.json", tmp_path / "hard.json")   # the same file under another name
    one_error(mhr("eval", "--lod", "6", "--params", "p.json", "-o", "hard.json", cwd=tmp_path), 5,
              "would overwrite the input")
    (tmp_path / "sub").mkdir()
    one_error(mhr("eval", "--lod", "6", "--params", "sub/../p.json", "-o", "p.json", cwd=tmp_path), 5,
              "would overwrite the input")
    np.save(tmp_path / "t.npy", np.zeros((595, 3), np.float32))
    one_error(mhr("fit", "--lod", "6", "--vertices", "t.npy", "--weights", "e.npz", "-o", "e.npz",
                  cwd=tmp_path), 5, "would overwrite the input 'e.npz'")
    one_error(mhr("export", "--lod", "6", "--params", "e.npz", "--format", "mesh-glb", "-o", "e.npz",
                  cwd=tmp_path), 5, "")
    one_error(mhr("mapping", "build", "e.npz", "e.npz", "-o", "e.npz", cwd=tmp_path), 5,
              "would overwrite the input")
    assert (tmp_path / "e.npz").read_bytes() == before and (tmp_path / "p.json").read_bytes() == pose


def test_fit_report_equal_to_the_output_or_an_input_is_an_error(tmp_path: Path) -> None:
    np.save(tmp_path / "t.npy", np.zeros((595, 3), np.float32))
    one_error(mhr("fit", "--lod", "6", "--vertices", "t.npy", "--report", "f.npz", "-o", "f.npz", cwd=tmp_path),
              5, "f.npz: is both the output and the report")
    one_error(mhr("fit", "--lod", "6", "--vertices", "t.npy", "--report", "t.npy", "-o", "f.npz", cwd=tmp_path),
              5, "the report would overwrite the input 't.npy'")
    one_error(mhr("fit", "--lod", "6", "--vertices", "t.npy", "--report", "r.json", "--journal", "f.npz",
                  "-o", "f.npz", cwd=tmp_path), 5, "is both the output and the journal")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npy"]


def test_a_batch_output_named_like_a_file_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "poses").mkdir()
    pose_file(tmp_path / "poses" / "a.json")
    one_error(mhr("export", "--params", "poses", "-o", "a.glb", cwd=tmp_path), 5,
              "a.glb: -o names a file ('.glb'), but --params poses is a folder: give an output folder")
    (tmp_path / "targets").mkdir()
    np.save(tmp_path / "targets" / "t.npy", np.zeros((595, 3), np.float32))
    one_error(mhr("fit", "--lod", "6", "--vertices", "targets", "-o", "fits.npz", cwd=tmp_path), 5,
              "-o names a file ('.npz')")
    assert not (tmp_path / "a.glb").exists() and not (tmp_path / "fits.npz").exists()
    (tmp_path / "a.glb").mkdir()   # an existing folder of that name is the user's choice
    r = mhr("export", "--params", "poses", "--lod", "6", "-o", "a.glb", cwd=tmp_path)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "a.glb" / "a.glb").is_file()


# -- path arguments: a component over 255 bytes or a NUL byte is a usage error, for every command ----

@pytest.mark.parametrize("args", [
    ("eval", "--params", "{long}.json", "-o", "e.npz"),
    ("eval", "-o", "{long}.npz"),
    ("info", "--assets", "{long}"),
    ("export", "--params", "{long}/p.json", "-o", "x.glb"),
    ("export", "--report", "{long}.json", "-o", "x.glb"),
    ("export", "--journal", "{long}.journal", "--report", "r.json", "-o", "x.glb"),
    ("fit", "--vertices", "{long}.npy", "-o", "f.npz"),
    ("fit", "--vertices", "t.npy", "--weights", "{long}.npy", "-o", "f.npz"),
    ("preview", "-o", "{long}.png"),
    ("mapping", "build", "{long}.obj", "b.obj", "-o", "m.npz"),
    ("convert", "smpl2mhr", "--smpl-model", "{long}.npz", "--motion", "m.npz", "-o", "o.npz"),
    ("convert", "mhr2smpl", "--params", "p.json", "--smpl-model", "s.npz", "--mapping", "{long}.npz",
     "-o", "o.npz"),
    ("animate", "{long}", "-o", "a.npz"),
    ("report", "merge", "{long}.json", "-o", "m.json"),
    ("sample", "-o", "{long}"),
])
def test_path_components_over_255_bytes_are_usage_errors(tmp_path: Path, args: tuple[str, ...]) -> None:
    long = "é" * 130   # 260 bytes in UTF-8, 130 characters
    r = mhr(*[a.format(long=long) for a in args], cwd=tmp_path)
    assert r.exit_code == 2, (r.exit_code, r.stderr)
    assert "bytes long, over the file system's 255" in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir())


# -- FIFOs and devices as inputs: refused at once, never a blocked read ------------------------------

def test_fifos_as_model_or_parameter_files_are_refused_not_waited_for(tmp_path: Path, reference_dir: Path) -> None:
    assets = tmp_path / "assets"
    assets.mkdir()
    (assets / "lod6.fbx").symlink_to(reference_dir / "lod6.fbx")
    os.mkfifo(assets / "compact_v6_1.model")
    one_error(mhr("info", "--assets", str(assets), cwd=tmp_path), 3,
              "compact_v6_1.model: model definition is a FIFO, not a regular file")
    os.mkfifo(tmp_path / "p.npz")
    one_error(mhr("eval", "--lod", "6", "--params", "p.npz", "-o", "e.npz", cwd=tmp_path), 4,
              "p.npz: parameter file is a FIFO, not a regular file")
    from mhr_cli import safeload
    from mhr_cli.errors import InvalidAsset
    from mhr_cli.files import sha256_file
    from mhr_cli.formats.fbx.binary import parse_fbx

    fifo = tmp_path / "p.npz"
    for read in (lambda p: safeload.read_npz_arrays(p, InvalidAsset), lambda p: safeload.read_npy(p, InvalidAsset),
                 lambda p: safeload.read_text(p, InvalidAsset), parse_fbx):
        with pytest.raises(InvalidAsset, match="is a FIFO, not a regular file"):
            read(fifo)
    with pytest.raises(OSError, match="is a FIFO"):
        sha256_file(fifo)
    with pytest.raises(InvalidAsset, match="is a device node"):
        safeload.read_text("/dev/zero", InvalidAsset)


def test_a_fifo_in_the_cache_is_a_miss_not_a_hang(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mhr_cli.cache import cached_arrays, file_digest

    monkeypatch.setenv("MHR_CACHE_DIR", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    os.mkfifo(tmp_path / "cache" / "k.npz")
    got = cached_arrays("k", lambda: {"a": np.arange(3)})
    assert got["a"].tolist() == [0, 1, 2]
    assert stat.S_ISFIFO(os.lstat(tmp_path / "cache" / "k.npz").st_mode)   # not replaced either
    src = tmp_path / "src.bin"
    src.write_bytes(b"x")
    digest = file_digest(src)
    memo = next((tmp_path / "cache" / "digests").iterdir())
    memo.unlink()
    os.mkfifo(memo)
    assert file_digest(src) == digest


# -- non-finite and overflowing numbers ----------------------------------------------------------------

def test_parameters_that_overflow_are_errors_naming_file_and_frame(tmp_path: Path) -> None:
    (tmp_path / "huge.json").write_text(json.dumps({"pose": {"root_tx": 1e38}}))
    for args in (("eval", "-o", "e.npz"), ("export", "-o", "e.glb"), ("export", "--format", "obj", "-o", "e.obj")):
        one_error(mhr(*args[:1], "--lod", "6", "--params", "huge.json", *args[1:], cwd=tmp_path), 4,
                  "huge.json: pose[0, 0] (root_tx) = 1e+38 is outside ±1e+06")
    # within the cap, a skeleton scale still overflows 2^sc: evaluated joints/vertices are checked
    (tmp_path / "scale.json").write_text(json.dumps([{"pose": [0.0] * 204}, {"pose": [1e5] * 204}]))
    for args in (("eval", "-o", "s.npz"), ("export", "-o", "s.glb"), ("export", "-o", "s.usda"),
                 ("export", "--format", "obj", "-o", "s.obj")):
        r = mhr(args[0], "--lod", "6", "--params", "scale.json", *args[1:], cwd=tmp_path)
        one_error(r, 4, "scale.json: frame 1: the parameters give non-finite")
        assert "largest skeleton-scale parameter" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge.json", "scale.json"]


def test_model_definition_numbers_are_bounded(tmp_path: Path, reference_dir: Path) -> None:
    from mhr_cli.definition import load_model_definition
    from mhr_cli.errors import InvalidAsset

    text = (reference_dir / "compact_v6_1.model").read_text()
    first = next(ln for ln in text.splitlines() if "* " in ln and "=" in ln and not ln.startswith("#"))
    lhs, rhs = first.split("=", 1)
    coef, _, name = rhs.strip().partition("*")
    bad = text.replace(first, f"{lhs}= 1e308 *{name}", 1)
    (tmp_path / "bad.model").write_text(bad)
    from mhr_cli.assets import load_model

    names = load_model(reference_dir, 6).skeleton.names
    with pytest.raises(InvalidAsset, match=r"bad\.model:\d+: the coefficient .* 1e308 is outside ±1e\+06"):
        load_model_definition(tmp_path / "bad.model", list(names))


@pytest.mark.parametrize("value", ["nan", "inf", "1e308", "1e-300", "0", "-5"])
def test_fps_is_within_0001_and_1000_everywhere(tmp_path: Path, value: str) -> None:
    r = mhr("export", "--lod", "6", "--fps", value, "-o", "a.glb", cwd=tmp_path)
    assert r.exit_code == 2 and "--fps" in r.stderr
    if value in ("1e308", "1e-300", "0", "-5"):
        (tmp_path / "p.json").write_text(json.dumps({"pose": {}, "fps": float(value)}))
        one_error(mhr("eval", "--lod", "6", "--params", "p.json", "-o", "e.npz", cwd=tmp_path), 4,
                  "fps must be a number in [0.001, 1000]")
    r = mhr("preview", "--lod", "6", "--yaw", "nan", "-o", "p.png", cwd=tmp_path)
    assert r.exit_code == 2 and "'nan' is not a finite number" in r.stderr
    assert not (tmp_path / "a.glb").exists() and not (tmp_path / "p.png").exists()


def test_fit_targets_and_weights_are_bounded(tmp_path: Path) -> None:
    np.save(tmp_path / "big.npy", np.full((595, 3), 1e150))
    np.save(tmp_path / "z.npy", np.zeros((595, 3)))
    np.save(tmp_path / "w.npy", np.full(595, 1e308))
    np.save(tmp_path / "s.npy", np.array([["a"] * 3] * 595))
    one_error(mhr("fit", "--lod", "6", "--vertices", "big.npy", "-o", "f.npz", cwd=tmp_path), 6,
              "big.npy: vertices[0, 0] is beyond ±1e+06 cm")
    one_error(mhr("fit", "--lod", "6", "--vertices", "z.npy", "--weights", "w.npy", "-o", "f.npz", cwd=tmp_path), 6,
              "w.npy: vertex weights must be finite, non-negative and at most 1e+06")
    one_error(mhr("fit", "--lod", "6", "--vertices", "s.npy", "--chunk", "2", "-o", "f.npz", cwd=tmp_path), 6,
              "s.npy: vertices are not numbers")
    assert not (tmp_path / "f.npz").exists()


def test_animate_frame_numbers_are_bounded(tmp_path: Path) -> None:
    from mhr_cli.errors import InvalidParameters
    from mhr_cli.motion.frames import frame_number, read_observations

    with pytest.raises(InvalidParameters, match="more than 12 digits"):
        frame_number(Path("frame_" + "9" * 30 + ".npz"))
    assert frame_number(Path("frame_000000000000012.npz")) == (12, None)

    def stacked(name: str, **extra: np.ndarray) -> Path:
        F = len(extra.get("frame", np.zeros(4)))
        arrays = {"mhr_model_params": np.zeros((F, 204)), "shape_params": np.zeros((F, 45)),
                  "pred_cam_t": np.tile([0.0, 0.0, 3.0], (F, 1)), **extra}
        np.savez(tmp_path / name, **arrays)
        return tmp_path / name

    cases = {
        "apart.npz": (dict(frame=np.array([0, 10**9, 2 * 10**9, 3 * 10**9])), "span 3000000001 frames for 4"),
        "dup.npz": (dict(frame=np.array([0, 0, 10**11, 5])), "frame numbers repeat (frame 0)"),
        "inf.npz": (dict(frame=np.array([0.0, np.inf, 2.0, 3.0])), "frame[1] = inf is not an integer"),
        "text.npz": (dict(frame=np.array(["a", "b", "c", "d"])), "frame must be 4 integer frame numbers"),
        "fps.npz": (dict(frame=np.arange(4), fps=np.array(1e308)), "fps must be a number in [0.001, 1000]"),
    }
    for name, (extra, message) in cases.items():
        with pytest.raises(InvalidParameters, match=re.escape(message)):
            read_observations(stacked(name, **extra), 204)
    path = stacked("huge.npz", frame=np.arange(4), mhr_model_params=np.full((4, 204), 1e300))
    with pytest.warns(Warning, match=r"mhr_model_params\[0\] = 1e\+300 is outside ±1e\+06"):
        obs = read_observations(path, 204)
    assert not obs.valid.any()


# -- mhr mapping build: input meshes bounded before work ------------------------------------------------

def _tri_obj(path: Path, scale: float = 1.0, extra: str = "") -> Path:
    path.write_text(f"v 0 0 0\nv {scale!r} 0 0\nv 0 {scale!r} 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n{extra}")
    return path


def test_mapping_meshes_with_huge_coordinates_or_faces_are_one_line_errors(tmp_path: Path) -> None:
    import time

    _tri_obj(tmp_path / "s.obj")
    for scale, shown in ((1e300, "1e+300"), (1e160, "1e+160"), (2e6, "2000000.0")):
        _tri_obj(tmp_path / "big.obj", scale)
        for args in (("big.obj", "s.obj"), ("s.obj", "big.obj")):
            one_error(mhr("mapping", "build", *args, "-o", "m.npz", cwd=tmp_path), 3,
                      f"big.obj: vertex 1 is beyond ±1e+06 ([{shown}, 0.0, 0.0])")
    # one face of 15M corners: refused from its line's length, at once, never fan-triangulated
    with open(tmp_path / "huge.obj", "w") as f:
        f.write("v 0 0 0\nv 1 0 0\nv 0 1 0\nf " + "1 2 3 " * 5_000_000 + "\n")
    t0 = time.perf_counter()
    one_error(mhr("mapping", "build", "huge.obj", "s.obj", "-o", "m.npz", cwd=tmp_path), 3,
              "huge.obj: line 4 is longer than 65536 characters")
    assert time.perf_counter() - t0 < 5
    (tmp_path / "comment.obj").write_text("# " + "c" * 200_000 + "\n" + (tmp_path / "s.obj").read_text())
    assert mhr("mapping", "build", "comment.obj", "s.obj", "-o", "c.npz", cwd=tmp_path).exit_code == 0
    (tmp_path / "c.npz").unlink()
    _tri_obj(tmp_path / "ngon.obj", extra="f " + " ".join(["1 2 3"] * 100) + "\n")
    one_error(mhr("mapping", "build", "ngon.obj", "s.obj", "-o", "m.npz", cwd=tmp_path), 3,
              "ngon.obj: line 7: a face of 300 corners (at most 256)")
    _tri_obj(tmp_path / "idx.obj", extra="f 1 2 " + "9" * 5000 + "\n")
    one_error(mhr("mapping", "build", "idx.obj", "s.obj", "-o", "m.npz", cwd=tmp_path), 3,
              "idx.obj: line 7: face index '9999999999999999")
    os.mkfifo(tmp_path / "fifo.obj")
    one_error(mhr("mapping", "build", "fifo.obj", "s.obj", "-o", "m.npz", cwd=tmp_path), 3,
              "fifo.obj: mesh file is a FIFO, not a regular file")
    np.savez(tmp_path / "nan.npz", vertices=np.array([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0.0]]),
             faces=np.array([[0, 1, 2]]))
    one_error(mhr("mapping", "build", "s.obj", "nan.npz", "-o", "m.npz", cwd=tmp_path), 3,
              "nan.npz: vertex 1 is not finite")
    assert not (tmp_path / "m.npz").exists()


def test_mapping_mesh_counts_are_capped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mhr_cli.errors import InvalidAsset
    from mhr_cli.formats import mesh

    path = _tri_obj(tmp_path / "s.obj", extra="f 1 2 3 4\n")
    assert mesh.read_mesh(path)[1].shape == (4, 3)
    monkeypatch.setattr(mesh, "MAX_MESH_TRIANGLES", 3)
    with pytest.raises(InvalidAsset, match=r"s\.obj: line 7: more than 3 triangles"):
        mesh.read_mesh(path)
    monkeypatch.setattr(mesh, "MAX_MESH_VERTICES", 3)
    with pytest.raises(InvalidAsset, match=r"s\.obj: line 4: more than 3 vertices"):
        mesh.read_mesh(path)
    np.savez(tmp_path / "m.npz", vertices=np.zeros((4, 3)), faces=np.array([[0, 1, 2]]))
    with pytest.raises(InvalidAsset, match=r"m\.npz: 4 vertices, more than 3"):
        mesh.read_mesh(tmp_path / "m.npz")
    monkeypatch.setattr(mesh, "MAX_MESH_BYTES", 10)
    with pytest.raises(InvalidAsset, match=r"s\.obj: the mesh file is 62 bytes, over the 10-byte limit"):
        mesh.read_mesh(path)


def test_mapping_in_blocks_is_the_mapping_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    from mhr_cli.assets import load_model
    from mhr_cli.formats import mapping

    src, dst = load_model(None, 6), load_model(None, 5)
    whole, d_whole = mapping.build_mapping(src.mesh.vertices, src.faces, dst.mesh.vertices)
    monkeypatch.setattr(mapping, "MAPPING_BLOCK", 1000)
    parts, d_parts = mapping.build_mapping(src.mesh.vertices, src.faces, dst.mesh.vertices)
    assert np.array_equal(whole.triangle_ids, parts.triangle_ids) and np.array_equal(whole.baryc, parts.baryc)
    assert np.array_equal(d_whole, d_parts)


# -- asset files: FIFOs refused, bounded indices, one line per defect ----------------------------------

def _tiny_assets(folder: Path, **kw: object) -> Path:
    from tests.fbx_factory import write_assets

    return write_assets(folder, **kw)


def test_fifos_among_the_asset_files_are_refused_not_skipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MHR_CACHE_DIR", str(tmp_path / "cache"))
    for name, what in (("lod1.fbx", "LOD1 rig"), ("corrective_activation.npz", "corrective file"),
                       ("corrective_blendshapes_lod1.npz", "corrective file"),
                       ("face_expression_names.tsv", "expression names file")):
        assets = _tiny_assets(tmp_path / name)
        (assets / name).unlink(missing_ok=True)
        os.mkfifo(assets / name)
        one_error(mhr("info", "--assets", str(assets), "--lod", "1", cwd=tmp_path), 3,
                  f"{name}: {what} is a FIFO, not a regular file")


def test_expression_names_with_huge_indices_are_one_line_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MHR_CACHE_DIR", str(tmp_path / "cache"))
    assets = _tiny_assets(tmp_path / "a")
    rows = ["index\tname\tfbx_shape"] + [f"{k}\tname_{k}\tshape_c_{45 + k}" for k in range(72)]
    (assets / "face_expression_names.tsv").write_text("\n".join(rows) + "\n")
    assert mhr("info", "--assets", str(assets), cwd=tmp_path).exit_code == 0
    for bad, shown in (("9" * 5000, "99999999999999999999…"), ("-1", "-1"), ("1e3", "1e3"), ("٣", "٣")):
        rows[5] = f"{bad}\tname_4\tshape_c_49"
        (assets / "face_expression_names.tsv").write_text("\n".join(rows) + "\n")
        one_error(mhr("info", "--assets", str(assets), cwd=tmp_path), 3,
                  f"face_expression_names.tsv:6: index '{shown}' is not an expression number (0 to 71)")


def test_fbx_float_indices_tiny_scales_and_foreign_correctives_are_one_line_errors(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mhr_cli.formats.fbx.binary import write_fbx_bytes
    from tests.fbx_factory import P, TinyRig

    monkeypatch.setenv("MHR_CACHE_DIR", str(tmp_path / "cache"))

    def walk(nodes):  # noqa: ANN001, ANN202
        for n in nodes:
            yield n
            yield from walk(n.children)

    nodes = TinyRig().nodes()
    for n in walk(nodes):
        if n.name == "PolygonVertexIndex":
            n.props[0] = n.props[0].astype(np.float64)
            n.props[0][3] = np.nan
    assets = _tiny_assets(tmp_path / "nan")
    (assets / "lod1.fbx").write_bytes(write_fbx_bytes(nodes, 7400))
    one_error(mhr("info", "--assets", str(assets), cwd=tmp_path), 3,
              "lod1.fbx: 'PolygonVertexIndex' of 'mesh'[3] = nan is not an index")
    nodes = TinyRig().nodes()
    joint = next(n for n in walk(nodes) if n.name == "Model" and n.props[2] == "LimbNode")
    joint.children[1].children.append(P("Lcl Scaling", "Lcl Scaling", 1e-300, 1e-300, 1e-300))
    assets = _tiny_assets(tmp_path / "scale")
    (assets / "lod1.fbx").write_bytes(write_fbx_bytes(nodes, 7400))
    one_error(mhr("info", "--assets", str(assets), cwd=tmp_path), 3,
              "lod1.fbx: joint 'root' has Lcl Scaling 1e-300, outside [1e-06, 1e+06]")
    six = TinyRig(names=["body_world", "root", "a", "b", "c", "d"], parents=[-1, 0, 1, 2, 3, 4],
                  offsets=np.array([[0, 0, 0], [0, 90, 0], [10, 5, 0], [20, 0, 1], [15, 0, 0], [5, 0, 0.0]]),
                  prerot_deg=np.zeros((6, 3)))
    foreign = _tiny_assets(tmp_path / "six", rig=six)
    assets = _tiny_assets(tmp_path / "joints")
    (assets / "corrective_activation.npz").write_bytes((foreign / "corrective_activation.npz").read_bytes())
    one_error(mhr("info", "--assets", str(assets), cwd=tmp_path), 3,
              "corrective_activation.npz: posedirs_sparse_mask has shape (24, 24), expected (H, 18): 6 features "
              "per joint of the rig's 5 joints")


# -- the import cache: poisoned entries are rebuilt, never used ------------------------------------------

def test_poisoned_cache_entries_are_rebuilt_with_a_warning(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mhr_cli import files, safeload
    from mhr_cli.assets import load_model
    from mhr_cli.errors import reset_notes

    monkeypatch.setenv("MHR_CACHE_DIR", str(tmp_path / "cache"))
    good = load_model(None, 6)
    entries = sorted((tmp_path / "cache").glob("*.npz"))
    rig = next(p for p in entries if p.name.startswith("fbx-"))
    corr = next(p for p in entries if p.name.startswith("corr-"))
    sound = {p: safeload.read_npz_arrays(p, ValueError, max_bytes=1 << 30) for p in (rig, corr)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reset_notes()
        load_model(None, 6)    # sound entries: no warning

    def poisoned(path: Path, change: dict[str, np.ndarray], message: str) -> None:
        arrays = dict(sound[path], **change)
        path.write_bytes(files.npz_bytes(arrays))
        reset_notes()
        with pytest.warns(Warning, match=re.escape(f"{path.name}: cache entry {message}") + ".*; rebuilt from its source"):
            m = load_model(None, 6)
        assert np.array_equal(m.faces, good.faces) and np.array_equal(m.skeleton.parents, good.skeleton.parents)
        assert m.correctives.first.nnz == good.correctives.first.nnz
        again = safeload.read_npz_arrays(path, ValueError, max_bytes=1 << 30)   # replaced by the rebuilt one
        assert [k for k in sound[path] if not np.array_equal(again[k], sound[path][k], equal_nan=again[k].dtype.kind == "f")] == []

    faces = sound[rig]["faces"].copy()
    faces[7, 1] = 10**6
    poisoned(rig, {"faces": faces}, "has faces out of range (the mesh has")
    parents = sound[rig]["parents"].copy()
    parents[3] = 100
    poisoned(rig, {"parents": parents}, "has joint parents out of range")
    poisoned(rig, {"vertices": sound[rig]["vertices"][:, :2].copy()}, "has vertices of shape")
    bad = sound[rig]["vertices"].copy()
    bad[0, 0] = np.nan
    poisoned(rig, {"vertices": bad}, "has vertices out of range or not finite")
    skin = sound[rig]["skin_indices"].copy()
    skin[0, 0] = -5
    poisoned(rig, {"skin_indices": skin}, "has skin indices out of range")
    poisoned(rig, {"joint_names": np.array([1, 2])}, "has no distinct joint names")
    poisoned(rig, {"blendshapes": sound[rig]["blendshapes"].astype(np.float16)}, "has blendshapes of type float16")
    arrays = dict(sound[rig])
    del arrays["faces"]
    rig.write_bytes(files.npz_bytes(arrays))
    reset_notes()
    with pytest.warns(Warning, match="cache entry lacks \\['faces'\\]"):
        load_model(None, 6)
    idx = sound[corr]["indices2"].copy()
    idx[0] = 10**9
    poisoned(corr, {"indices2": idx}, "has layer 2's column indices out of range")
    poisoned(corr, {"shape1": np.array([3, 4])}, "holds a layer of shape [3, 4]")
    data = sound[corr]["data2"].copy()
    data[0] = 3e38
    poisoned(corr, {"data2": data}, "has layer 2's values not finite or beyond ±1e+06")
    ptr = sound[corr]["indptr1"].copy()
    ptr[1] = ptr[-1] + 5
    poisoned(corr, {"indptr1": ptr}, "has layer 1's row pointers out of order")
    poisoned(corr, {"data1": sound[corr]["data1"].astype("U8")}, "has layer 1's values and indices")


# -- concurrent runs in one folder: a run removes only its own staging, and stale ones provably dead -----

def _staging(folder: Path, output: str, host: str, pid: int, age_s: float = 0.0) -> Path:
    from mhr_cli.distributed.staging import name_prefix

    p = folder / f"{name_prefix(output)}{host}-{pid}-0-tok{len(list(folder.iterdir()))}"
    p.mkdir()
    (p / output).write_bytes(b"being written")
    if age_s:
        t = time.time() - age_s
        for q in (p / output, p):
            os.utime(q, (t, t))
    return p


def test_clean_up_removes_only_staging_whose_owner_is_provably_gone(tmp_path: Path) -> None:
    from mhr_cli.distributed.staging import STALE_AFTER_S, _host, clean_staging

    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.3)
        host = _host()
        keep = {
            "a live run's": _staging(tmp_path, "a.glb", host, other.pid),
            "this process's": _staging(tmp_path, "a.glb", host, os.getpid(), age_s=3 * STALE_AFTER_S),
            "another host's, recent": _staging(tmp_path, "a.glb", "elsewhere", 4242, age_s=STALE_AFTER_S / 2),
        }
        gone = {
            "a dead pid's": _staging(tmp_path, "a.glb", host, dead),
            "a reused pid's (written before the process started)": _staging(tmp_path, "b.glb", host, other.pid,
                                                                            age_s=3600),
            "another host's, a day untouched": _staging(tmp_path, "a.glb", "elsewhere", 4242,
                                                        age_s=STALE_AFTER_S + 60),
        }
        (tmp_path / ".notes.mhr-by-hand").mkdir()   # not a staging name: never touched
        assert clean_staging([(tmp_path, "a.glb")]) == len(gone)
        assert all(p.exists() for p in keep.values()), [k for k, p in keep.items() if not p.exists()]
        assert not any(p.exists() for p in gone.values()), [k for k, p in gone.items() if p.exists()]
        assert (tmp_path / ".notes.mhr-by-hand").is_dir()
    finally:
        other.kill()
        other.wait()


def test_a_run_keeps_a_concurrent_runs_live_staging_in_the_same_folder(tmp_path: Path) -> None:
    from mhr_cli.distributed.staging import _host

    (tmp_path / "m.json").write_text(json.dumps({"defaults": {"lod": 6},
                                                 "jobs": [{"params": None, "output": o} for o in ("a.glb", "b.glb")]}))
    # the other run: a live process of this host writing a.glb (its staging made by hand)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = _staging(tmp_path, "a.glb", _host(), other.pid)
        dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                                  text=True).stdout)
        stale = _staging(tmp_path, "a.glb", _host(), dead)
        r = mhr("export", "--params", "m.json", cwd=tmp_path)
        assert r.exit_code == 0, r.stderr
        assert live.is_dir() and (live / "a.glb").read_bytes() == b"being written"
        assert not stale.exists()
        assert (tmp_path / "a.glb").is_file() and (tmp_path / "b.glb").is_file()
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == [live.name]
    finally:
        other.kill()
        other.wait()
