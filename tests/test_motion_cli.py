"""``mhr animate`` on the command line: outputs that mhr export and the other readers take, segments,
clear errors naming the file and frame, nothing written on error, the same bytes every time."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.params import load_params
from tests.motion_synthetic import noisy_estimates, procedural_walk, write_frames
from tests.gltf_reader import GltfFile
from tests.test_bvh_reader import read_bvh

FRAMES = 60


@pytest.fixture(scope="module")
def frames(default_model, tmp_path_factory) -> Path:  # noqa: ANN001
    folder = tmp_path_factory.mktemp("frames") / "frames"
    folder.mkdir()
    truth = procedural_walk(default_model, FRAMES)
    write_frames(folder, noisy_estimates(default_model, truth, spikes=2, flips=1, gap=3))
    return folder


def animate(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mhr_cli.cli", "animate", *map(str, args), "--lod", "6"],
                          capture_output=True, text=True, cwd=cwd)


def copy_frames(frames: Path, dst: Path, keep=None) -> Path:  # noqa: ANN001
    dst.mkdir()
    for p in sorted(frames.iterdir()):
        if keep is None or keep(int(p.stem.split("_")[-1])):
            shutil.copy(p, dst / p.name)
    return dst


@pytest.mark.parametrize("suffix", [".npz", ".glb"])
def test_a_240_byte_output_name(frames: Path, tmp_path: Path, suffix: str) -> None:
    """A legal long name works: temporary names are derived from a shortened output name."""
    name = "w" * (240 - len(suffix)) + suffix
    done = animate(frames, "-o", name, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_parameter_files(frames: Path, tmp_path: Path, default_model) -> None:  # noqa: ANN001
    done = animate(frames, "-o", "walk.npz", "--report", "report.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "segment 0: frames 0-59 → walk.npz" in done.stdout and "1 flipped" in done.stdout
    assert "wrote walk.npz" in done.stdout and "frames/s" in done.stdout
    p = load_params(tmp_path / "walk.npz", default_model)
    assert p.identity.shape == (1, 45) and p.pose.shape == (FRAMES, 204) and p.expression.shape == (FRAMES, 72)
    assert p.fps == 30.0
    scale = default_model.definition.scale_mask()
    assert np.all(p.pose[:, scale] == p.pose[:1, scale])                     # one skeleton
    with np.load(tmp_path / "walk.npz") as z:
        assert z["frame"].tolist() == list(range(FRAMES)) and z["contacts"].shape == (FRAMES, 4)
        meta = json.loads(str(z["provenance"]))
    assert meta["tool"] == "mhr animate" and meta["segment"] == 0 and set(meta["contacts"]) == {
        "l_heel", "l_toe", "r_heel", "r_toe"}
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["frames"] == {"input": FRAMES - 3, "with_estimate": FRAMES - 3, "output": FRAMES}
    assert report["outputs"][0]["path"] == "walk.npz"
    # JSON: the same parameters, the record under "fit"; mhr export takes both
    done = animate(frames, "-o", "walk.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    pj = load_params(tmp_path / "walk.json", default_model)
    np.testing.assert_allclose(pj.pose, p.pose)
    assert json.loads((tmp_path / "walk.json").read_text())["fit"]["contacts"] == meta["contacts"]
    for src in ("walk.npz", "walk.json"):
        out = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "export", "--params", src, "--lod", "6", "-o",
                              f"{src}.glb"], capture_output=True, text=True, cwd=tmp_path)
        assert out.returncode == 0, out.stderr


def test_animation_files(frames: Path, tmp_path: Path, default_model) -> None:  # noqa: ANN001
    for name, extra in (("walk.glb", ["--root", "grounded"]), ("walk.usdc", []),
                        ("walk.bvh", ["--skeleton", "mixamo", "--rest", "tpose", "--units", "m"])):
        done = animate(frames, "-o", name, *extra, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        assert f"wrote {name}" in done.stdout
    g = GltfFile(tmp_path / "walk.glb")
    record = g.gltf.asset.extras["mhr"]["source"]["animate"]
    assert record["root"] == "grounded" and record["frames"] == [0, FRAMES - 1]
    assert len(g.gltf.animations[0].channels) > 0
    from pxr import Usd

    stage = Usd.Stage.Open(str(tmp_path / "walk.usdc"))
    assert stage.GetEndTimeCode() == FRAMES - 1
    assert stage.GetPrimAtPath("/MHR").GetCustomDataByKey("mhr")["extras"]["animate"]["tool"] == "mhr animate"
    b = read_bvh(tmp_path / "walk.bvh")
    assert b.num_frames == FRAMES and b.names[0] == "mixamorig:Hips"
    side = json.loads((tmp_path / "walk.motion.json").read_text())
    assert side["animate"]["contacts"] and side["export"]["skeleton"] == "mixamo" and side["export"]["rest"] == "tpose"


def test_a_long_gap_gives_segments(frames: Path, tmp_path: Path) -> None:
    cut = copy_frames(frames, tmp_path / "cut", keep=lambda f: not 25 <= f < 45)
    done = animate(cut, "-o", "walk.glb", "--max-gap", "5", "--no-plant", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "more than --max-gap 5); the animation is split there" in done.stderr
    assert "2 segments" in done.stdout
    assert (tmp_path / "walk_seg0.glb").is_file() and (tmp_path / "walk_seg1.glb").is_file()
    assert not (tmp_path / "walk.glb").exists()
    s0 = GltfFile(tmp_path / "walk_seg0.glb").gltf.asset.extras["mhr"]["source"]["animate"]
    s1 = GltfFile(tmp_path / "walk_seg1.glb").gltf.asset.extras["mhr"]["source"]["animate"]
    assert s0["segment"] == 0 and s1["segment"] == 1 and s0["frames"][1] < 25 <= 45 <= s1["frames"][0]


def test_bad_input_names_the_file_and_writes_nothing(frames: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    one = copy_frames(frames, tmp_path / "one", keep=lambda f: f == 0)
    done = animate(one, "-o", "x.npz", cwd=tmp_path)
    assert done.returncode == 4 and "frame_0000.npz (frame 0): a single frame; an animation needs at least 2" in \
        done.stderr
    named = copy_frames(frames, tmp_path / "named", keep=lambda f: f < 10)
    shutil.copy(named / "frame_0003.npz", named / "cover.npz")
    done = animate(named, "-o", "x.npz", cwd=tmp_path)
    assert done.returncode == 4 and "cover.npz: no frame number in the file name" in done.stderr
    keys = copy_frames(frames, tmp_path / "keys", keep=lambda f: f < 10)
    with np.load(keys / "frame_0004.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "shape_params"}
    np.savez(keys / "frame_0004.npz", **arrays)
    done = animate(keys, "-o", "x.npz", cwd=tmp_path)
    assert done.returncode == 4 and "frame_0004.npz: missing shape_params" in done.stderr
    assert "Traceback" not in done.stderr
    assert not list(tmp_path.glob("x.*")) and not list(tmp_path.glob(".x*"))
    # a frame of someone else, and a frame with NaN: warnings naming them, and the animation is made
    odd = copy_frames(frames, tmp_path / "odd", keep=lambda f: f < 30)
    with np.load(odd / "frame_0012.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["shape_params"] = arrays["shape_params"] + rng.normal(0, 4.0, 45).astype(np.float32)   # another person
    np.savez(odd / "frame_0012.npz", **arrays)
    with np.load(odd / "frame_0020.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["pred_cam_t"][2] = np.nan
    np.savez(odd / "frame_0020.npz", **arrays)
    done = animate(odd, "-o", "odd.npz", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "frame_0012.npz (frame 12): a different body" in done.stderr
    assert "frame_0020.npz (frame 20): pred_cam_t[2] is not a finite number; the frame is treated as a gap" in \
        done.stderr
    with np.load(tmp_path / "odd.npz") as z:
        filled = json.loads(str(z["provenance"]))["filled"]
    assert [12, 12] in filled and [20, 20] in filled


def test_options_are_checked_before_any_work(frames: Path, tmp_path: Path) -> None:
    afile = sorted(p for p in frames.iterdir() if p.is_file())[0]
    cases = ((["-o", "x.npz", "--skeleton", "mixamo"], 5, "--skeleton applies to animation files"),
             (["-o", "x.glb", "--units", "cm"], 5, "--units cm: format 'glb' always writes m"),
             (["-o", "x.obj"], 5, "holds posed meshes, not an animation"),
             (["-o", "x.bvh", "--bake-identity"], 5, "--bake-identity needs a mesh"),
             (["-o", f"{afile}/x.glb"], 5, "is a file, not a folder"),
             (["-o", "x.npz", "--person", "0", "--track", "0"], 4, "either --person or --track"),
             (["-o", "x.txt"], 5, "cannot tell the format"))
    for args, code, message in cases:
        done = animate(frames, *args, cwd=tmp_path)
        assert done.returncode == code and message in done.stderr, (args, done.stderr)
        assert "Traceback" not in done.stderr
    assert not [p for p in tmp_path.iterdir()]


def test_a_failing_segment_leaves_nothing(frames: Path, tmp_path: Path) -> None:
    cut = copy_frames(frames, tmp_path / "cut", keep=lambda f: not 25 <= f < 45)
    (tmp_path / "walk_seg1.npz").mkdir()          # the second segment cannot be written
    done = animate(cut, "-o", "walk.npz", "--max-gap", "5", "--no-plant", cwd=tmp_path)
    assert done.returncode == 5 and "walk_seg1.npz: is a folder, not a file" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut", "walk_seg1.npz"]


def test_same_input_same_bytes(frames: Path, tmp_path: Path) -> None:
    for run in ("a", "b"):
        (tmp_path / run).mkdir()
        for name in ("walk.npz", "walk.glb", "walk.bvh"):
            done = animate(frames, "-o", f"{run}/{name}", cwd=tmp_path)
            assert done.returncode == 0, done.stderr
    for name in ("walk.npz", "walk.glb", "walk.bvh", "walk.motion.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_help_lists_the_options() -> None:
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "animate", "--help"], capture_output=True, text=True)
    assert done.returncode == 0
    for opt in ("--root", "--smooth", "--min-cutoff", "--max-gap", "--plant", "--skeleton", "--rest", "--units",
                "--rotation-order", "--person", "--track", "--fps"):
        assert opt in done.stdout


def stack(frames: Path, count: int = 10) -> dict[str, np.ndarray]:
    """The first ``count`` per-frame files as one stacked clip's arrays."""
    files = sorted(frames.iterdir())[:count]
    rows = [dict(np.load(p)) for p in files]
    return {k: np.stack([r[k] for r in rows]).astype(np.float64) for k in ("mhr_model_params", "shape_params",
                                                                            "expr_params", "pred_cam_t", "bbox")}


def test_hostile_frames_give_one_error_line_and_no_output(frames: Path, tmp_path: Path) -> None:
    """The issue's hostile frame inputs through the command: exit 4, one ``error:`` line naming the
    file and field, no traceback, nothing written (no output, no staging folder)."""
    from click.testing import CliRunner

    from mhr_cli.cli import main

    base = stack(frames)
    far = {**base, "pred_cam_t": base["pred_cam_t"].copy(), "mhr_model_params": base["mhr_model_params"].copy()}
    far["mhr_model_params"][:, 0] = 9.999e5      # within the reader's caps; the camera's 900 m push it beyond
    far["pred_cam_t"][:] = [900.0, 0.0, 5.0]
    stacked = {"inf_frame": ({**base, "frame": np.r_[0.0, 1.0, np.inf, np.arange(3.0, 10.0)]},
                             "inf_frame.npz: frame[2] = inf is not an integer frame number"),
               "text_frame": ({**base, "frame": np.array([str(i) for i in range(10)])},
                              "text_frame.npz: frame must be 10 integer frame numbers"),
               "apart": ({**base, "frame": np.arange(10) * 10 ** 8}, "apart.npz: frame numbers 0..900000000 span"),
               "fps_big": ({**base, "fps": np.array(1e308)}, "fps_big.npz: fps must be a number in [0.001, 1000]"),
               "fps_tiny": ({**base, "fps": np.array(1e-300)}, "fps_tiny.npz: fps must be a number in [0.001, 1000]"),
               "huge": ({**base, "mhr_model_params": np.full_like(base["mhr_model_params"], 1e300)},
                        "huge.npz: 0 of 10 frames have a usable estimate"),
               "far": (far, "far.npz: the animation for out.npz: pose[0, 0] (root_tx) = 1.01e+06 is outside ±1e+06")}
    clips = []
    for name, (arrays, words) in stacked.items():
        np.savez(tmp_path / f"{name}.npz", **arrays)
        clips.append((tmp_path / f"{name}.npz", words))
    wide = copy_frames(frames, tmp_path / "wide", keep=lambda f: f < 3)
    shutil.copy(wide / "frame_0002.npz", wide / "frame_1000000000.npz")
    clips.append((wide, "wide: frame numbers 0..1000000000 span 1000000001 frames for 4 given"))
    digits = copy_frames(frames, tmp_path / "digits", keep=lambda f: f < 3)
    shutil.copy(digits / "frame_0002.npz", digits / ("frame_" + "9" * 25 + ".npz"))
    clips.append((digits, "frame_" + "9" * 25 + ".npz: the frame or person number in the file name has more than 12"))
    before = sorted(p.name for p in tmp_path.iterdir())
    for clip, words in clips:
        out = tmp_path / "out.npz"
        r = CliRunner().invoke(main, ["animate", str(clip), "-o", str(out), "--lod", "6"], catch_exceptions=False)
        errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
        assert r.exit_code == 4, (clip, r.stderr)
        assert len(errors) == 1 and words in errors[0], (clip, errors)
        assert "Traceback" not in r.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == before, clip
# -- long clips: the per-frame temporaries are built in blocks of frames -------------------------------

def test_blocked_medians_and_joints_equal_one_block(monkeypatch, default_model) -> None:  # noqa: ANN001
    """The rolling medians and the forward kinematics in blocks of frames give exactly (bit for bit) the
    values of one block over the whole clip (so outputs keep their bytes)."""
    from mhr_cli.motion import body, outliers

    rng = np.random.default_rng(0)
    F = 1100
    d = rng.normal(size=(F, 9))
    d[rng.random(d.shape) < 0.2] = np.nan
    q = rng.normal(size=(F, 5, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    valid = rng.random(F) > 0.1
    pose = rng.normal(0, 0.2, (F, default_model.num_parameters))
    whole = (outliers._rolling_nanmedian(d, 12), outliers.neighbour_distance(q, valid, 3),
             body.joint_positions(default_model, pose))
    monkeypatch.setattr(outliers, "CHUNK", 97)
    monkeypatch.setattr(body, "FK_CHUNK", 97)
    blocks = (outliers._rolling_nanmedian(d, 12), outliers.neighbour_distance(q, valid, 3),
              body.joint_positions(default_model, pose))
    for a, b in zip(whole, blocks):
        assert a.shape == b.shape and a.tobytes() == b.tobytes()


def test_outlier_medians_memory_does_not_grow_with_the_window_times_the_clip() -> None:
    """The rolling median of a long clip holds one block of its (2·window + 1)-deep stack at a time:
    its peak is a few times the input, not the window times it (it was 110 × at window 12)."""
    import tracemalloc

    from mhr_cli.motion import outliers

    d = np.random.default_rng(1).normal(size=(20_000, 40))
    tracemalloc.start()
    try:
        outliers._rolling_nanmedian(d, 12)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 6 * d.nbytes, peak / d.nbytes
