"""mhr animate against a known motion: a procedural walk with contacts and turns, on the default model
and the real LOD6, seen through SAM 3D Body-like per-frame estimates (noise of a few degrees and
centimetres, single-joint spikes, a 180° flip of the body, a run of missing frames).

What it must achieve (issue 10): rotation error against the truth at least halved against the
unfiltered input, mean joint acceleration at least 5× lower, feet sliding at most 5 mm per frame
while in contact, bone lengths constant to 1e-6 cm, the spikes and the flip gone.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mhr_cli.motion import AnimateOptions, SmoothOptions, animate, read_observations
from mhr_cli.motion.contacts import FeetModel
from tests.motion_metrics import bone_lengths, foot_slide_mm, jitter, joint_positions, rotation_error_deg
from mhr_cli.motion.pipeline import CAMERA_TO_MODEL
from mhr_cli.motion.so3 import qangle
from mhr_cli.motion.space import PoseSpace
from tests.motion_synthetic import noisy_estimates, procedural_walk, write_frames

FRAMES = 150


@pytest.fixture(scope="module", params=["default", "lod6"])
def clip(request, default_model, lod6_model, tmp_path_factory):  # noqa: ANN001, ANN201
    model = default_model if request.param == "default" else lod6_model
    truth = procedural_walk(model, FRAMES)
    est = noisy_estimates(model, truth)
    folder = tmp_path_factory.mktemp(f"walk-{request.param}")
    write_frames(folder, est)
    obs = read_observations(folder, model.num_parameters)
    return model, truth, est, obs


def raw_input(model, est) -> np.ndarray:  # noqa: ANN001
    """The estimates as they are, on the truth's frames (NaN in the gap), root from pred_cam_t."""
    space = PoseSpace(model)
    raw = np.full((FRAMES, model.num_parameters), np.nan)
    raw[est.frames] = est.mhr_model_params
    raw[np.ix_(est.frames, space.translation)] = space.translation_parameters(est.pred_cam_t * CAMERA_TO_MODEL)
    return raw


@pytest.fixture(scope="module")
def result(clip):  # noqa: ANN001, ANN201
    model, truth, est, obs = clip
    return animate(obs, model)


def test_one_segment_with_the_gap_filled(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    assert obs.num_frames == FRAMES - 5 and len(result.segments) == 1
    seg = result.segments[0]
    assert seg.frames.tolist() == list(range(FRAMES))
    g0, g1 = est.gap
    meta = seg.metadata()
    assert [g0, g1] in meta["filled"]
    assert seg.params.identity.shape == (1, 45) and seg.params.pose.shape == (FRAMES, model.num_parameters)


def test_rotation_error_halved(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    space = PoseSpace(model)
    raw = raw_input(model, est)
    seen = ~np.isnan(raw[:, 0])
    out = result.segments[0].params.pose
    e_raw = rotation_error_deg(space, raw[seen], truth.params.pose[seen]).mean()
    e_out = rotation_error_deg(space, out[seen], truth.params.pose[seen]).mean()
    print({"rotation_error_deg": {"input": round(e_raw, 3), "output": round(e_out, 3), "ratio": round(e_raw / e_out, 2)}})
    assert e_out <= e_raw / 2


def test_jitter_five_times_lower(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    raw = raw_input(model, est)
    out = result.segments[0].params.pose
    g0 = est.gap[0]   # the input has a hole there: compare the stretch before it
    a_raw = jitter(joint_positions(model, raw[:g0]))
    a_out = jitter(joint_positions(model, out[:g0]))
    a_truth = jitter(joint_positions(model, truth.params.pose[:g0]))
    print({"jitter_cm_per_frame2": {"input": round(a_raw, 3), "output": round(a_out, 3), "truth": round(a_truth, 3)}})
    assert a_raw >= 5 * a_out


def test_feet_do_not_slide_in_contact(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    seg = result.segments[0]
    feet = FeetModel(model, np.ones(model.num_parameters, bool))
    points = joint_positions(model, seg.params.pose)[:, feet.joints]
    slide = foot_slide_mm(points, seg.contacts)
    print({"foot_slide_mm": {"mean": round(float(slide.mean()), 3), "max": round(float(slide.max()), 3),
                             "contact_fraction": seg.contacts.mean(axis=0).round(2).tolist()}})
    assert slide.max() <= 5.0
    # the contacts are the truth's stance phases, give or take the frames around heel strike and toe-off
    for i in range(4):
        agree = (seg.contacts[:, i] == truth.stance[seg.frames, i // 2]).mean()
        assert agree > 0.75, (i, agree)
    assert 0.35 < seg.contacts.mean() < 0.65


def test_bone_lengths_constant(clip, result) -> None:  # noqa: ANN001
    model = clip[0]
    b = bone_lengths(model, result.segments[0].params.pose)
    assert np.abs(b - b[:1]).max() < 1e-6


def test_spikes_and_flip_removed(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    space = PoseSpace(model)
    meta = result.segments[0].metadata()
    assert meta["outliers"]["flip"] == est.flips
    assert meta["joint_spikes"] >= len(est.spikes)
    # the spikes are judged before planting: its leg IK moves a knee near full stretch by several
    # degrees for a few millimetres of foot (seed 1, frame 24: 2.3° unplanted, 12.3° planted)
    seg = animate(obs, model, AnimateOptions(plant=False)).segments[0]
    assert seg.metadata()["joint_spikes"] == meta["joint_spikes"]
    out, ref = seg.params.pose, truth.params.pose
    names = model.parameter_names
    for f, name in est.spikes:   # 50° in the input; in the output no more than the filter's error elsewhere
        k = names.index(name)
        assert abs(out[f, k] - ref[f, k]) < np.radians(10), (f, name, np.degrees(out[f, k] - ref[f, k]))
        planted = result.segments[0].params.pose[f, k]   # and planting brings no spike back
        assert abs(planted - ref[f, k]) < np.radians(20), (f, name, np.degrees(planted - ref[f, k]))
    root = int(np.flatnonzero(space.joints == space.root)[0])
    for f in est.flips:
        q_out, q_ref = space.quaternions(out[f:f + 1]), space.quaternions(ref[f:f + 1])
        assert np.degrees(qangle(q_out[0, root], q_ref[0, root])) < 5


def test_root_follows_the_camera(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    space = PoseSpace(model)
    # the conversion itself: without noise, filtering or planting the root is pred_cam_t in the model frame
    exact = replace(obs, cam_t=space.root_translation(truth.params.pose)[est.frames] / CAMERA_TO_MODEL)
    opts = AnimateOptions(smooth=SmoothOptions(method="none"), outliers=False, plant=False)
    seg = animate(exact, model, opts).segments[0]
    np.testing.assert_allclose(space.root_translation(seg.params.pose)[est.frames],
                               space.root_translation(truth.params.pose)[est.frames], atol=1e-9)
    # with the estimator's noise (1.5 / 1.5 / 4 cm per frame), the filtered root is closer to the truth
    t_ref = space.root_translation(truth.params.pose)
    raw = np.linalg.norm(est.pred_cam_t * CAMERA_TO_MODEL - t_ref[est.frames], axis=1).mean()
    out = np.linalg.norm(space.root_translation(result.segments[0].params.pose) - t_ref, axis=1)
    print({"root_error_cm": {"input": round(raw, 3), "output": round(float(out.mean()), 3)}})
    assert out.mean() < raw


def test_limits(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    lo, hi, _ = model.definition.limit_arrays()
    space = PoseSpace(model)
    lo[space.translation], hi[space.translation] = -np.inf, np.inf   # the root's placement is not a joint limit
    pose = result.segments[0].params.pose
    locked = lo == hi
    assert np.all(pose[:, ~locked] >= lo[~locked] - 1e-12) and np.all(pose[:, ~locked] <= hi[~locked] + 1e-12)
    seen = obs.pose[obs.valid]
    assert np.all(pose[:, locked] >= seen[:, locked].min(0) - 1e-12)
    strict = animate(obs, model, AnimateOptions(clamp=True, plant=False)).segments[0].params.pose
    assert np.all(strict >= lo - 1e-12) and np.all(strict <= hi + 1e-12)


@pytest.mark.parametrize("method", ["savgol", "gaussian"])
def test_other_filters_also_halve_the_error(clip, method: str) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    space = PoseSpace(model)
    raw = raw_input(model, est)
    seen = ~np.isnan(raw[:, 0])
    out = animate(obs, model, AnimateOptions(smooth=SmoothOptions(method=method), plant=False)).segments[0].params.pose
    e_raw = rotation_error_deg(space, raw[seen], truth.params.pose[seen]).mean()
    e_out = rotation_error_deg(space, out[seen], truth.params.pose[seen]).mean()
    assert e_out <= e_raw / 2, (method, e_raw, e_out)


def test_no_filter_no_outliers_keeps_the_input(clip) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    space = PoseSpace(model)
    opts = AnimateOptions(smooth=SmoothOptions(method="none"), outliers=False, plant=False, clamp=True)
    seg = animate(obs, model, opts).segments[0]
    rows = est.frames
    lo, hi, _ = model.definition.limit_arrays()
    lo[space.translation], hi[space.translation] = -np.inf, np.inf
    inp = np.where(space.skeleton, seg.params.pose[rows], est.mhr_model_params)
    q_in = space.quaternions(np.clip(space.wrap_into(inp, lo, hi), lo, hi))
    np.testing.assert_allclose(qangle(space.quaternions(seg.params.pose[rows]), q_in), 0.0, atol=1e-6)


def test_root_modes(clip, result) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    space = PoseSpace(model)
    centered = animate(obs, model, AnimateOptions(root="centered", plant=False)).segments[0]
    assert np.all(space.root_translation(centered.params.pose) == 0)
    grounded = animate(obs, model, AnimateOptions(root="grounded")).segments[0]
    t = space.root_translation(grounded.params.pose)
    np.testing.assert_allclose(t[0, [0, 2]], 0.0, atol=1e-9)
    feet = FeetModel(model, np.ones(model.num_parameters, bool))
    sole = feet.sole_offsets(result.body.identity, result.body.skeleton)
    points = joint_positions(model, grounded.params.pose)[:, feet.joints]
    soles = points[..., 1] - sole
    assert abs(float(np.median(soles[grounded.contacts]))) < 0.05     # cm: the floor at y = 0
    # without planting, grounded is the camera's motion moved as a whole (levelled: rotated, then shifted)
    a = joint_positions(model, animate(obs, model, AnimateOptions(plant=False)).segments[0].params.pose)[:, 1:]
    b = joint_positions(model, animate(obs, model, AnimateOptions(root="grounded", plant=False)).segments[0]
                        .params.pose)[:, 1:]                          # (body_world stays at the origin)
    A, B = a.reshape(-1, 3) - a.reshape(-1, 3).mean(0), b.reshape(-1, 3) - b.reshape(-1, 3).mean(0)
    U, _, Vt = np.linalg.svd(B.T @ A)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    np.testing.assert_allclose(A @ R.T, B, atol=1e-6)
    assert np.degrees(np.arccos((np.trace(R) - 1) / 2)) < 5.0          # the demo camera is level: a small tilt


def test_a_long_gap_splits_the_clip(clip, tmp_path: Path) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    keep = (obs.frames < 60) | (obs.frames >= 80)   # 20 frames more (the clip's own gap is elsewhere)
    cut = replace(obs, frames=obs.frames[keep], labels=[lb for lb, k in zip(obs.labels, keep) if k],
                  pose=obs.pose[keep], identity=obs.identity[keep], expression=obs.expression[keep],
                  cam_t=obs.cam_t[keep], valid=obs.valid[keep])
    lost = sorted(set(range(60, 80)) | set(range(est.gap[0], est.gap[1] + 1)))
    first, last = lost[0], lost[-1]
    assert last - first + 1 == len(lost), "the test needs the clip's own gap next to the cut"
    with pytest.warns(UserWarning, match=f"frames {first}-{last} have no estimate"):
        anim = animate(cut, model, AnimateOptions(max_gap=10, plant=False))
    assert [s.frames[[0, -1]].tolist() for s in anim.segments] == [[0, first - 1], [last + 1, 149]]
    assert np.array_equal(anim.segments[0].params.identity, anim.segments[1].params.identity)
    one = animate(cut, model, AnimateOptions(max_gap=len(lost), plant=False))
    assert len(one.segments) == 1 and [first, last] in one.segments[0].metadata()["filled"]


def test_deterministic(clip) -> None:  # noqa: ANN001
    model, truth, est, obs = clip
    a = animate(obs, model, AnimateOptions(plant=False)).segments[0].params.pose
    b = animate(obs, model, AnimateOptions(plant=False)).segments[0].params.pose
    assert np.array_equal(a, b)
