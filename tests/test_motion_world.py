"""Issue 16 on clips with known truth (tests/motion_synth.py): the offline smoother against the textbook
one, no transients at the ends, gravity and the floor from a pitched camera, a moving camera with its
trajectory, the trajectory's scale found from the planted feet; issue 18 (clips of 3 frames)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from mhr_cli.motion import AnimateOptions, animate
from mhr_cli.motion.camera import read_trajectory
from mhr_cli.motion.contacts import FeetModel
from mhr_cli.motion.frames import Observations
from mhr_cli.rotations import quaternion_to_matrix
from tests import motion_synth as ms

SMOOTHER_CLIPS = ("short60", "short120", "walk150")


def observations(est: ms.Estimates, name: str = "clip") -> Observations:
    n = len(est.frames)
    return Observations(est.frames.astype(np.int64), [f"frame_{f:04d}.npz" for f in est.frames],
                        est.mhr_model_params.astype(np.float64), est.shape_params.astype(np.float64),
                        est.expr_params.astype(np.float64), est.pred_cam_t.astype(np.float64), np.ones(n, bool), name,
                        30.0)


def run(model, est, options=AnimateOptions(), camera=None):  # noqa: ANN001, ANN201
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return animate(observations(est), model, options, camera)


@pytest.fixture(scope="module", params=SMOOTHER_CLIPS)
def scored(request, default_model):  # noqa: ANN001, ANN201
    """One clip scored: the textbook GCV spline on the raw numbers, and mhr animate with and without planting."""
    model = default_model
    clip = ms.clip(model, request.param)
    F = clip.truth.params.pose.shape[0]
    truth = ms.view(model, clip.truth, clip.R, clip.c).params.pose        # the camera's frame: a static camera
    raw, seen = ms.raw_pose(model, clip.est, F)
    rows = {"textbook": ms.gcv_spline_peer(model, raw, seen)}
    for label, plant in (("animate", True), ("animate --no-plant", False)):
        seg = run(model, clip.est, AnimateOptions(plant=plant)).segments
        assert len(seg) == 1
        rows[label] = seg[0].params.pose
    return request.param, {k: ms.metrics(model, v, truth) for k, v in rows.items()}


@pytest.fixture(scope="session")
def default_model():  # noqa: ANN201
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(None, 1)


@pytest.mark.parametrize("row", ["animate", "animate --no-plant"])
def test_the_smoother_dominates_the_textbook_one(scored, row: str) -> None:
    """Lower joint error and no more jitter (acceleration error) than a per-parameter GCV smoothing spline."""
    name, m = scored
    ours, peer = m[row], m["textbook"]
    print(name, row, {k: round(v, 3) for k, v in ours.items()}, "textbook", {k: round(v, 3) for k, v in peer.items()})
    assert ours["mpjpe"] < peer["mpjpe"], (name, ours["mpjpe"], peer["mpjpe"])
    assert ours["accel"] <= peer["accel"], (name, ours["accel"], peer["accel"])


def test_planting_adds_no_jitter_on_a_rolled_camera_walk(default_model) -> None:
    """Planting's corrections (the root's share smoothed over time) keep the acceleration error at or below
    the textbook smoother's where one foot takes over from the other, on the walk seen by a rolled camera
    (it was 1.04× with the correction frame by frame), with the feet held."""
    model = default_model
    clip = ms.clip(model, "rolled")
    F = clip.truth.params.pose.shape[0]
    raw, seen = ms.raw_pose(model, clip.est, F)
    peer = ms.metrics(model, ms.gcv_spline_peer(model, raw, seen), clip.truth.params.pose, clip.truth.stance)
    out = {}
    for plant in (True, False):
        pose = run(model, clip.est, AnimateOptions(root="grounded", plant=plant)).segments[0].params.pose
        out[plant] = ms.metrics(model, pose, clip.truth.params.pose, clip.truth.stance)
    print({k: round(v["accel"], 3) for k, v in out.items()}, "textbook", round(peer["accel"], 3))
    assert out[True]["accel"] <= peer["accel"]
    assert out[True]["accel"] <= 1.15 * out[False]["accel"]
    assert out[True]["foot_slide_mm"] < 0.25 * out[False]["foot_slide_mm"]


@pytest.mark.parametrize("name", SMOOTHER_CLIPS)
def test_no_transient_at_the_ends(default_model, name: str) -> None:
    """The root-relative joint error over the first and last 8 frames is at most 1.3× the rest's: averaged
    over 8 noise draws of the clip (a transient is a systematic error; one draw's ends are only 16 frames,
    and single draws of the 60-frame clip spread over 0.9–1.8). Seeds 300–307 were not used to tune the
    smoother (its ends were chosen on seeds 100–123 and 200–223)."""
    model = default_model
    clip = ms.clip(model, name)
    truth = ms.view(model, clip.truth, clip.R, clip.c)
    q = ms.joints(model, truth.params.pose)
    ends, rest = [], []
    for seed in range(300, 308):
        est = ms.noisy_estimates(model, truth, seed=seed, **({} if name == "walk150" else
                                                                  dict(spikes=1, flips=0, gap=0)))
        p = ms.joints(model, run(model, est, AnimateOptions(plant=False)).segments[0].params.pose)
        e, r = ms.ends_and_rest(p, q)
        ends.append(e)
        rest.append(r)
    ratio = float(np.mean(ends) / np.mean(rest))
    print(name, "edge ratio", round(ratio, 3))
    assert ratio <= 1.3


def _world_up_in_root(model, pose: np.ndarray) -> np.ndarray:  # noqa: ANN001
    R = quaternion_to_matrix(ms.root_quaternion(model, pose))
    return np.einsum("fji,j->fi", R, [0.0, 1.0, 0.0])


def _sole_heights(model, anim) -> np.ndarray:  # noqa: ANN001
    seg = anim.segments[0]
    feet = FeetModel(model, np.ones(model.num_parameters, bool))
    sole = feet.sole_offsets(anim.body.identity, anim.body.skeleton)
    pts = ms.joints(model, seg.params.pose)[:, feet.joints - 1]
    return np.array([np.median(pts[seg.contacts[:, i], i, 1] - sole[i]) for i in range(4)])


def test_a_pitched_camera_gives_an_upright_body_on_a_level_floor(default_model) -> None:
    """Static camera pitched 20° down, a person standing: --root grounded levels the scene by the floor."""
    model = default_model
    clip = ms.clip(model, "pitched")
    anim = run(model, clip.est, AnimateOptions(root="grounded"))
    seg = anim.segments[0]
    up_out, up_true = _world_up_in_root(model, seg.params.pose), _world_up_in_root(model, clip.truth.params.pose)
    tilt = np.degrees(np.arccos(np.clip(np.sum(up_out * up_true, axis=1), -1, 1)))
    soles = _sole_heights(model, anim)
    w = seg.metadata()["world"]
    print({"tilt_deg": (round(float(tilt.mean()), 3), round(float(tilt.max()), 3)), "soles_cm": soles.round(3),
           "world": w})
    assert tilt.max() <= 2.0                               # within 2° of the true vertical, every frame
    assert np.ptp(soles) <= 1.0 and np.abs(soles).max() <= 1.0   # feet level, on y = 0, within 1 cm
    assert abs(w["pitch_deg"] - 20.0) <= 2.0 and abs(w["roll_deg"]) <= 2.0
    assert abs(w["floor"]["camera_height_cm"] - 150.0) <= 10.0
    # without the floor (the camera's frame as it is) the body leans by the camera's pitch
    cam = run(model, clip.est, AnimateOptions(root="camera", plant=False)).segments[0]
    lean = np.degrees(np.arccos(np.clip(np.sum(_world_up_in_root(model, cam.params.pose) * up_true, axis=1), -1, 1)))
    assert lean.mean() > 15.0


def test_a_rolled_camera_and_a_walk(default_model) -> None:
    model = default_model
    clip = ms.clip(model, "rolled")
    seg = run(model, clip.est, AnimateOptions(root="grounded")).segments[0]
    w = seg.metadata()["world"]
    up_out, up_true = _world_up_in_root(model, seg.params.pose), _world_up_in_root(model, clip.truth.params.pose)
    tilt = np.degrees(np.arccos(np.clip(np.sum(up_out * up_true, axis=1), -1, 1)))
    print(w, tilt.mean(), tilt.max())
    assert abs(w["pitch_deg"] - 10.0) <= 2.0 and abs(w["roll_deg"] - 8.0) <= 2.0
    assert tilt.mean() <= 2.0


@pytest.fixture(scope="module")
def moving(default_model, tmp_path_factory):  # noqa: ANN001, ANN201
    clip = ms.clip(default_model, "scaled")
    folder = tmp_path_factory.mktemp("moving")
    ms.write_tum(folder / "metric.txt", clip.R, clip.c, 30.0)
    ms.write_tum(folder / "scaled.txt", clip.R, clip.c, 30.0, scale=1.7)     # SLAM units: 1.7 of them a metre
    return clip, folder


def _drift_cm(model, pose: np.ndarray) -> float:  # noqa: ANN001
    root = ms.joints(model, pose)[:, 0][:, [0, 2]]
    return float(np.linalg.norm(root - np.median(root, axis=0), axis=1).max())


def test_a_moving_camera_with_its_trajectory_keeps_a_standing_person_still(default_model, moving) -> None:
    model = default_model
    clip, folder = moving
    anim = run(model, clip.est, AnimateOptions(root="grounded"), read_trajectory(folder / "metric.txt"))
    drift = _drift_cm(model, anim.segments[0].params.pose)
    still = run(model, clip.est, AnimateOptions(root="grounded"))       # the camera's motion ignored
    ignored = _drift_cm(model, still.segments[0].params.pose)
    print({"drift_cm": round(drift, 3), "without the trajectory": round(ignored, 3)})
    assert drift <= 2.0
    assert ignored > 20.0


def test_auto_scale(default_model, moving) -> None:
    model = default_model
    clip, folder = moving
    anim = run(model, clip.est, AnimateOptions(root="grounded", camera_scale=None), read_trajectory(folder / "scaled.txt"))
    cam = anim.segments[0].metadata()["world"]["camera"]
    print(cam)
    assert cam["scale_from"] == "auto" and abs(cam["scale"] / 1.7 - 1.0) <= 0.05
    assert _drift_cm(model, anim.segments[0].params.pose) <= 2.0


def test_the_record_holds_noise_quality_and_world(default_model, moving) -> None:
    model = default_model
    clip, folder = moving
    meta = run(model, clip.est, AnimateOptions(root="grounded"), read_trajectory(folder / "metric.txt")) \
        .segments[0].metadata()
    noise = meta["noise"]
    # the synthetic estimator: 3° on every rotation parameter, 1.5 / 1.5 / 4 cm on the camera translation
    assert {"root", "trunk", "head", "left arm", "right leg"} <= set(noise["rotation_deg"])
    assert 3.0 < noise["rotation_deg"]["root"] < 7.5        # three parameters of 3°: RMS angle 5.2°
    assert len(noise["translation_cm"]) == 3 and all(0.5 < v < 6.0 for v in noise["translation_cm"])
    q = meta["quality"]
    assert q["jitter_cm_per_frame2"] > 0 and q["foot_skate_mm"]["mean"] <= q["foot_skate_mm"]["max"]
    assert {"pitch_deg", "roll_deg", "floor", "camera"} <= set(meta["world"])


@pytest.mark.parametrize("frames", [2, 3, 4])
def test_very_short_clips(default_model, frames: int) -> None:
    """Issue 18: a clip (or segment) of exactly 3 frames crashed the outlier test."""
    model = default_model
    est = ms.noisy_estimates(model, ms.procedural_walk(model, 40), spikes=0, flips=0, gap=0)
    keep = est.frames < frames
    short = ms.Estimates(est.frames[keep], est.mhr_model_params[keep], est.shape_params[keep], est.expr_params[keep],
                         est.pred_cam_t[keep])
    for smooth in ("auto", "one-euro"):
        from mhr_cli.motion import SmoothOptions

        seg = run(model, short, AnimateOptions(smooth=SmoothOptions(method=smooth))).segments[0]
        assert seg.params.pose.shape[0] == frames and np.all(np.isfinite(seg.params.pose))
