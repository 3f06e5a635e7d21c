"""Camera trajectories for mhr animate --camera: TUM, COLMAP images.txt and .npz read alike, matched to
frames by time (nearest within half a frame) or by frame number; bad files are one error naming file and line."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.errors import InvalidParameters
from mhr_cli.motion.camera import read_trajectory
from mhr_cli.rotations import matrix_to_quaternion, quaternion_to_matrix


def poses(n: int = 5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world rotations and centres (OpenCV axes, metres)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return quaternion_to_matrix(q), rng.normal(size=(n, 3))


def tum_text(R: np.ndarray, t: np.ndarray, times: np.ndarray) -> str:
    q = matrix_to_quaternion(R)
    return "# timestamp tx ty tz qx qy qz qw\n" + "".join(
        f"{ts:.6f} {' '.join(f'{v:.12f}' for v in (*tt, *qq))}\n" for ts, tt, qq in zip(times, t, q))


def colmap_text(R: np.ndarray, t: np.ndarray, frames: list[int]) -> str:
    lines = ["# Image list with two lines of data per image:", "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for k, (Rc, tc, f) in enumerate(zip(R, t, frames)):
        R_wc = Rc.T
        t_wc = -R_wc @ tc
        qx, qy, qz, qw = matrix_to_quaternion(R_wc)
        lines.append(f"{k + 1} {qw:.12f} {qx:.12f} {qy:.12f} {qz:.12f} {' '.join(f'{v:.12f}' for v in t_wc)} 1 "
                     f"video/frame_{f:04d}.jpg")
        lines.append("" if k % 2 else "12.5 30.1 -1 40.2 11.0 7")
    return "\n".join(lines) + "\n"


def test_three_formats_give_the_same_cameras(tmp_path: Path) -> None:
    R, t = poses()
    frames = np.array([0, 1, 2, 4, 5])                       # frame 3 has no pose
    (tmp_path / "traj.txt").write_text(tum_text(R, t, frames / 30.0))
    (tmp_path / "images.txt").write_text(colmap_text(R, t, frames.tolist()))
    M = np.tile(np.eye(4), (5, 1, 1))
    M[:, :3, :3], M[:, :3, 3] = R, t
    np.savez(tmp_path / "poses.npz", poses=M, frame=frames)
    want = np.arange(7)
    got = [read_trajectory(tmp_path / n).at(want, 30.0) for n in ("traj.txt", "images.txt", "poses.npz")]
    D = np.diag([1.0, -1.0, -1.0])
    for has, Rm, cm in got:
        assert has.tolist() == [True, True, True, False, True, True, False]
        np.testing.assert_allclose(Rm[has], D @ R @ D, atol=1e-9)
        np.testing.assert_allclose(cm[has], 100.0 * t @ D, atol=1e-7)


def test_timestamps_match_the_nearest_frame_within_half_a_frame(tmp_path: Path) -> None:
    R, t = poses(3)
    (tmp_path / "t.txt").write_text(tum_text(R, t, np.array([0.0, 1 / 30 + 0.016, 3 / 30 + 0.018])))
    has, _, _ = read_trajectory(tmp_path / "t.txt").at(np.arange(5), 30.0)
    # frame 2 is 0.0173 s from its nearest pose, frame 3 0.018 s: more than half a frame (0.0167 s)
    assert has.tolist() == [True, True, False, False, True]
    has, _, _ = read_trajectory(tmp_path / "t.txt").at(np.arange(5), 25.0)
    assert has.tolist() == [True, True, False, True, False]


@pytest.mark.parametrize("name,text,message", [
    ("t.txt", "0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0\n", r"t\.txt:2: expected 8 numbers"),
    ("t.txt", "# c\n0 1 2 x 0 0 0 1\n", r"t\.txt:2: 'x' is not a number"),
    ("t.txt", "0 1 2 3 0 0 0 0\n", r"t\.txt:1: the rotation quaternion has no length"),
    ("t.txt", "0 1 2 nan 0 0 0 1\n", r"t\.txt:1: a value is not a finite number"),
    ("t.txt", "# only a comment\n", r"t\.txt: no camera poses"),
    ("images.txt", "1 1 0 0 0 0 0 0 1\n", r"images\.txt:1: expected an image line"),
    ("images.txt", "1 1 0 0 0 0 0 0 1 a.jpg\n\n", r"images\.txt:1: no frame number in the image name"),
    ("images.txt", "1 1 0 0 0 0 0 0 1 f1.jpg\n\n2 1 0 0 0 0 0 0 1 g1.jpg\n\n", r"images\.txt:3: frame 1 already"),
    ("images.txt", "1 1 0 0 0 0 0 0 1 f" + "9" * 400 + ".jpg\n\n", r"images\.txt:1: the frame number in the image name .* has more than 12 digits"),
])
def test_bad_text_files_name_file_and_line(tmp_path: Path, name: str, text: str, message: str) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(InvalidParameters, match=message):
        read_trajectory(tmp_path / name)


def test_bad_npz_files(tmp_path: Path) -> None:
    np.savez(tmp_path / "a.npz", other=np.zeros(3))
    with pytest.raises(InvalidParameters, match="expected 'poses'"):
        read_trajectory(tmp_path / "a.npz")
    M = np.tile(np.eye(4), (3, 1, 1))
    M[1, :3, :3] *= 2.0
    np.savez(tmp_path / "b.npz", poses=M)
    with pytest.raises(InvalidParameters, match=r"poses\[1\] is not a rigid camera pose"):
        read_trajectory(tmp_path / "b.npz")
    np.savez(tmp_path / "c.npz", poses=np.tile(np.eye(4), (3, 1, 1)), timestamps=np.zeros(2))
    with pytest.raises(InvalidParameters, match="timestamps must be 3 finite numbers"):
        read_trajectory(tmp_path / "c.npz")
    with pytest.raises(InvalidParameters, match="no such camera trajectory"):
        read_trajectory(tmp_path / "missing.txt")


def test_command_line_errors(tmp_path: Path) -> None:
    from mhr_cli.assets import load_model
    from tests import motion_synth as ms

    model = load_model(None, 6)
    est = ms.noisy_estimates(model, ms.procedural_walk(model, 30), spikes=0, flips=0, gap=0)
    (tmp_path / "frames").mkdir()
    ms.write_frames(tmp_path / "frames", est)
    (tmp_path / "bad.txt").write_text("0 0 0 0 0 0 0 1\nnot a pose\n")

    def animate(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "mhr_cli.cli", "animate", "frames", "-o", "out.npz", "--lod", "6",
                               *args], capture_output=True, text=True, cwd=tmp_path)

    for args, message in ((("--camera", "bad.txt"), "error: bad.txt:2: expected 8 numbers"),
                          (("--camera", "missing.txt"), "error: missing.txt: no such camera trajectory file"),
                          (("--camera-scale", "zero"), "error: --camera-scale: 'zero' is neither")):
        done = animate(*args)
        assert done.returncode == 4, done.stderr
        assert done.stderr.strip().splitlines() == [done.stderr.strip()] and done.stderr.startswith(message), \
            done.stderr
        assert not (tmp_path / "out.npz").exists()
    far = np.tile(np.eye(4), (3, 1, 1))
    np.savez(tmp_path / "late.npz", poses=far, timestamps=np.array([100.0, 101.0, 102.0]))
    done = animate("--camera", "late.npz")
    assert done.returncode == 4 and "no camera pose matches a frame" in done.stderr
    # a static camera given as a trajectory changes nothing
    ms.write_tum(tmp_path / "still.txt", np.tile(np.eye(3), (30, 1, 1)), np.zeros((30, 3)), 30.0)
    a, b = animate(), subprocess.run([sys.executable, "-m", "mhr_cli.cli", "animate", "frames", "-o", "cam.npz",
                                      "--lod", "6", "--camera", "still.txt"], capture_output=True, text=True,
                                     cwd=tmp_path)
    assert a.returncode == 0 and b.returncode == 0, b.stderr
    assert "camera: still.txt, 30 frames with a pose; scale 1 (given)" in b.stdout
    with np.load(tmp_path / "out.npz") as x, np.load(tmp_path / "cam.npz") as y:
        np.testing.assert_allclose(x["pose"], y["pose"], atol=1e-9)
