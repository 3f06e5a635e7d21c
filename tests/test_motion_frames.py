"""Reading per-frame SAM 3D Body outputs: folders, stacked files, people, and every way they go wrong."""
from __future__ import annotations

import re
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.errors import InvalidParameters, MhrWarning
from mhr_cli.motion.frames import frame_number, read_observations

P = 204


def frame(rng: np.random.Generator, people: int | None = None, cam: tuple[float, float, float] = (0.1, 0.9, 5.0),
          **drop) -> dict[str, np.ndarray]:
    lead = () if people is None else (people,)
    out = {"mhr_model_params": rng.normal(0, 0.1, lead + (P,)).astype(np.float32),
           "shape_params": rng.normal(0, 1, lead + (45,)).astype(np.float32),
           "expr_params": rng.normal(0, 0.1, lead + (72,)).astype(np.float32),
           "pred_cam_t": (np.array(cam) + rng.normal(0, 0.01, lead + (3,))).astype(np.float32),
           "bbox": np.zeros(lead + (4,), np.float32),
           "pred_vertices": np.zeros(lead + (10, 3), np.float32)}
    for k in drop:
        out.pop(k)
    return out


def write(folder: Path, name: str, arrays: dict[str, np.ndarray]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / name, **arrays)
    return folder / name


def test_frame_numbers_from_names() -> None:
    assert frame_number(Path("frame_0012.npz")) == (12, None)
    assert frame_number(Path("cam2_shot3_000107.npz")) == (107, None)
    assert frame_number(Path("video_00042_subj01.npz")) == (42, 1)
    assert frame_number(Path("00042_person3.npz")) == (42, 3)
    with pytest.raises(InvalidParameters, match="no frame number in the file name"):
        frame_number(Path("img_subj01.npz"))


def test_folder_in_numeric_order_with_gaps(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for f in (10, 2, 1, 7):
        write(tmp_path, f"frame_{f}.npz", frame(rng))
    (tmp_path / "notes.txt").write_text("not a frame")
    obs = read_observations(tmp_path, P)
    assert obs.frames.tolist() == [1, 2, 7, 10] and obs.valid.all()
    assert obs.labels[0] == "frame_1.npz" and obs.pose.shape == (4, P) and obs.cam_t.shape == (4, 3)
    with np.load(tmp_path / "frame_7.npz") as z:
        np.testing.assert_array_equal(obs.pose[2], z["mhr_model_params"])
        np.testing.assert_array_equal(obs.cam_t[2], z["pred_cam_t"])


def test_real_sam3d_body_outputs(tmp_path: Path, reference_dir: Path, sam3d_outputs) -> None:  # noqa: ANN001
    for i, name in enumerate(("img_subj00", "img_subj01")):
        shutil.copy(reference_dir / "sam3d_body_outputs" / f"{name}.npz", tmp_path / f"frame_{i:04d}.npz")
    obs = read_observations(tmp_path, P)
    np.testing.assert_array_equal(obs.pose[1], sam3d_outputs["img_subj01"]["mhr_model_params"])
    np.testing.assert_array_equal(obs.identity[0], sam3d_outputs["img_subj00"]["shape_params"])
    np.testing.assert_array_equal(obs.expression[1], sam3d_outputs["img_subj01"]["expr_params"])


def test_stacked_file_with_frames_fps_and_people(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    F, K = 6, 2
    arrays = frame(rng, people=F * K)
    arrays = {k: v.reshape((F, K) + v.shape[1:]) for k, v in arrays.items()}
    arrays["pred_cam_t"][:, 0] = [0.0, 1.0, 4.0]
    arrays["pred_cam_t"][:, 1] = [1.5, 1.0, 6.0]
    arrays["frame"] = np.array([5, 6, 7, 8, 9, 10])
    arrays["fps"] = np.array(25.0)
    path = write(tmp_path, "clip.npz", arrays)
    with pytest.raises(InvalidParameters, match=r"holds 2 people \(0, 1\); choose one with --person N or --track N"):
        read_observations(path, P)
    obs = read_observations(path, P, person=1)
    assert obs.frames.tolist() == [5, 6, 7, 8, 9, 10] and obs.fps == 25.0
    np.testing.assert_array_equal(obs.pose, arrays["mhr_model_params"][:, 1])
    # the people swap places in the arrays from frame 8 on: --track follows the person, --person does not
    swapped = {k: v.copy() for k, v in arrays.items()}
    for k in ("mhr_model_params", "shape_params", "expr_params", "pred_cam_t", "bbox", "pred_vertices"):
        swapped[k][3:] = swapped[k][3:, ::-1]
    path = write(tmp_path, "swapped.npz", swapped)
    tracked = read_observations(path, P, track=1)
    np.testing.assert_array_equal(tracked.pose, arrays["mhr_model_params"][:, 1])
    fixed = read_observations(path, P, person=1)
    np.testing.assert_array_equal(fixed.pose[3:], arrays["mhr_model_params"][3:, 0])
    with pytest.raises(InvalidParameters, match="either --person or --track"):
        read_observations(path, P, person=0, track=0)


def test_per_person_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    for f in range(3):
        write(tmp_path, f"shot_{f:03d}_subj00.npz", frame(rng))
        if f != 1:
            write(tmp_path, f"shot_{f:03d}_subj01.npz", frame(rng))
    with pytest.warns(MhrWarning, match=r"shot_001_subj00.npz \(frame 1\): the person is not in this frame"):
        obs = read_observations(tmp_path, P, person=1)
    assert obs.valid.tolist() == [True, False, True]
    with np.load(tmp_path / "shot_002_subj01.npz") as z:
        np.testing.assert_array_equal(obs.pose[2], z["mhr_model_params"])


def test_missing_keys_and_wrong_sizes_name_the_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    write(tmp_path / "a", "frame_0.npz", frame(rng))
    write(tmp_path / "a", "frame_1.npz", frame(rng, pred_cam_t=None))
    with pytest.raises(InvalidParameters, match=r"frame_1.npz: missing pred_cam_t"):
        read_observations(tmp_path / "a", P)
    bad = frame(rng)
    bad["shape_params"] = bad["shape_params"][:40]
    write(tmp_path / "b", "frame_0.npz", bad)
    with pytest.raises(InvalidParameters, match=r"frame_0.npz: shape_params has shape \(40,\)"):
        read_observations(tmp_path / "b", P)
    write(tmp_path / "c", "frame_3.npz", frame(rng))
    write(tmp_path / "c", "take_3.npz", frame(rng))
    with pytest.raises(InvalidParameters, match=r"frame 3 appears in several files \(frame_3.npz, take_3.npz\)"):
        read_observations(tmp_path / "c", P)
    write(tmp_path / "d", "frame_0.npz", frame(rng))
    write(tmp_path / "d", "intro.npz", frame(rng))
    with pytest.raises(InvalidParameters, match=r"intro.npz: no frame number in the file name"):
        read_observations(tmp_path / "d", P)
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "frame_0.npz").write_bytes(b"not a zip")
    with pytest.raises(InvalidParameters, match=r"frame_0.npz: not a readable .npz"):
        read_observations(tmp_path / "e", P)
    (tmp_path / "f").mkdir()
    with pytest.raises(InvalidParameters, match=r"no .npz files"):
        read_observations(tmp_path / "f", P)
    with pytest.raises(InvalidParameters, match=r"no such file or folder"):
        read_observations(tmp_path / "nowhere", P)


def test_nan_and_missing_expressions_are_warned_about(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    for f in range(4):
        arrays = frame(rng, expr_params=None) if f == 3 else frame(rng)
        if f == 2:
            arrays["mhr_model_params"][17] = np.nan
        write(tmp_path, f"frame_{f}.npz", arrays)
    with pytest.warns(MhrWarning) as rec:
        obs = read_observations(tmp_path, P)
    text = [str(r.message) for r in rec]
    assert any("frame_2.npz (frame 2): mhr_model_params[17] is not a finite number; the frame is treated as a gap"
               in t for t in text), text
    assert any("frame_3.npz: no expr_params (1 frame(s)); expressions are zero there" in t for t in text), text
    assert obs.valid.tolist() == [True, True, False, True]
    assert np.all(obs.expression[3] == 0)


# -- hostile inputs (issue 18): one clear error naming the file and field, or a gap with a warning -----

def stacked_clip(folder: Path, name: str, F: int = 4, **over: np.ndarray) -> Path:
    rng = np.random.default_rng(5)
    arrays = {k: v.reshape((F,) + v.shape[1:]) for k, v in frame(rng, people=F).items()}
    arrays.update(over)
    return write(folder, name, arrays)


def test_frame_numbers_beyond_int64_in_file_names(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    for name in ("frame_" + "9" * 30 + ".npz", "frame_0001_subj" + "7" * 25 + ".npz"):
        folder = tmp_path / name[:12]
        write(folder, "frame_0000.npz", frame(rng))
        write(folder, name, frame(rng))
        with pytest.raises(InvalidParameters, match=re.escape(name) + ": the frame or person number in the file "
                                                                      "name has more than 12 digits"):
            read_observations(folder, P)
    write(tmp_path / "zeros", "frame_" + "0" * 40 + "3.npz", frame(rng))   # leading zeros are no digits
    assert read_observations(tmp_path / "zeros", P).frames.tolist() == [3]


@pytest.mark.parametrize("names,message", [
    (["f_0.npz", "f_1000000.npz", "f_1000000000.npz", "f_5.npz"], "frame numbers 0..1000000000 span 1000000001 "
                                                                 "frames for 4 given (at most 10040"),
    (["a_0.npz", "b_0.npz", "c_999999999.npz"], "frame numbers 0..999999999 span 1000000000 frames for 2 given"),
    (["a_7.npz", "b_7.npz", "c_8.npz"], "frame 7 appears in several files (a_7.npz, b_7.npz)")])
def test_frame_spans_are_capped_before_anything_is_allocated(tmp_path: Path, names: list[str], message: str) -> None:
    rng = np.random.default_rng(7)
    for n in names:
        write(tmp_path, n, frame(rng))
    tracemalloc.start()
    try:
        with pytest.raises(InvalidParameters, match=re.escape(f"{tmp_path}: {message}")):
            read_observations(tmp_path, P)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 << 20, f"{peak / 1e6:.0f} MB for {len(names)} files"


@pytest.mark.parametrize("over,message", [
    ({"frame": np.array([0.0, 1.0, np.inf, 3.0])}, "frame[2] = inf is not an integer frame number below 10^12"),
    ({"frame": np.array([0.0, np.nan, 2.0, 3.0])}, "frame[1] = nan is not an integer frame number"),
    ({"frame": np.array([0.0, 1.5, 2.0, 3.0])}, "frame[1] = 1.5 is not an integer frame number"),
    ({"frame": np.array([0, 1, 2, 2 ** 64 - 1], np.uint64)}, "frame[3] = 18446744073709551615 is not an integer"),
    ({"frame": np.array(["0", "1", "2", "3"])}, "frame must be 4 integer frame numbers"),
    ({"frame": np.array([b"0", b"1", b"2", b"3"])}, "frame must be 4 integer frame numbers"),
    ({"frame": np.array([True, False, True, False])}, "frame must be 4 integer frame numbers"),
    ({"frame": np.array([0, 1, 2])}, "frame must be 4 integer frame numbers"),
    ({"frame": np.array([0, 10 ** 6, 10 ** 9, 10 ** 11])}, "frame numbers 0..100000000000 span 100000000001 frames"),
    ({"frame": np.array([0, 0, 10 ** 9, 5])}, "frame numbers repeat (frame 0)"),
    ({"fps": np.array(1e308)}, "fps must be a number in [0.001, 1000], got 1e+308"),
    ({"fps": np.array(1e-300)}, "fps must be a number in [0.001, 1000], got 1e-300"),
    ({"fps": np.array(np.inf)}, "fps must be a number in [0.001, 1000], got inf"),
    ({"fps": np.array(np.nan)}, "fps must be a number in [0.001, 1000], got nan"),
    ({"fps": np.array(2 ** 63 - 1)}, "fps must be a number in [0.001, 1000], got 9.22337e+18"),
    ({"fps": np.array("30")}, "fps must be one number (frames per second), got 1 <U2 value(s)"),
    ({"fps": np.array([30.0, 1e308])}, "fps must be one number (frames per second), got 2 float64 value(s)"),
    ({"fps": np.zeros(0)}, "fps must be one number (frames per second), got 0 float64 value(s)"),
    ({"fps": np.array(True)}, "fps must be one number (frames per second), got 1 bool value(s)"),
    ({"mhr_model_params": np.full((4, P), "0.1")}, "mhr_model_params holds <U3 values, not numbers"),
])
def test_hostile_stacked_files_name_file_and_field(tmp_path: Path, over: dict, message: str) -> None:
    path = stacked_clip(tmp_path, "clip.npz", **over)
    with pytest.raises(InvalidParameters, match="^" + re.escape(f"{path}: {message}")):
        read_observations(path, P)


@pytest.mark.parametrize("key,index,value,words", [
    ("mhr_model_params", 5, np.inf, "mhr_model_params[5] is not a finite number"),
    ("mhr_model_params", 0, 1e300, "mhr_model_params[0] = 1e+300 is outside ±1e+06"),
    ("shape_params", 3, -1e300, "shape_params[3] = -1e+300 is outside ±1e+06"),
    ("expr_params", 1, np.nan, "expr_params[1] is not a finite number"),
    ("pred_cam_t", 2, 1e300, "pred_cam_t[2] = 1e+300 is outside ±1000 m"),
    ("pred_cam_t", 0, 5e4, "pred_cam_t[0] = 5e+04 is outside ±1000 m"),
])
def test_non_finite_and_huge_values_are_gaps(tmp_path: Path, key: str, index: int, value: float, words: str) -> None:
    """Such a frame is no estimate (a gap, warned about with file, frame and field): never a value
    written into a parameter file."""
    rng = np.random.default_rng(8)
    arrays = {k: v.reshape((4,) + v.shape[1:]).astype(np.float64) for k, v in frame(rng, people=4).items()}
    arrays[key][2, index] = value
    path = write(tmp_path, "clip.npz", arrays)
    with pytest.warns(MhrWarning, match=re.escape(f"clip.npz[2] (frame 2): {words}; the frame is treated as a gap")):
        obs = read_observations(path, P)
    assert obs.valid.tolist() == [True, True, False, True]
    assert np.isnan(obs.pose[2]).all() and np.isfinite(obs.pose[[0, 1, 3]]).all()
