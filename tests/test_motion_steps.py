"""The steps of mhr animate one by one: outliers, timeline, one body, parameters ↔ joint rotations, IK, contacts."""
from __future__ import annotations

import numpy as np
import pytest

from mhr_cli.motion.body import estimate_body, skeleton_mask
from mhr_cli.motion.contacts import ContactOptions, FeetModel, contact_targets, detect_contacts
from mhr_cli.motion.ik import JointRig, JointTargets, solve_joint_targets
from mhr_cli.motion.outliers import FLIP, rotation_outliers, translation_outliers
from mhr_cli.motion.so3 import qangle, qexp, qmul
from mhr_cli.motion.space import PoseSpace, unwrap_euler
from mhr_cli.motion.timeline import Span, fill_rotations, fill_vectors, runs, split_segments
from mhr_cli.rotations import euler_xyz_to_matrix, matrix_to_euler_xyz


def walk_like(rng: np.random.Generator, F: int = 120, J: int = 10, noise_deg: float = 3.0) -> np.ndarray:
    t = np.arange(F) / 30.0
    axes = rng.normal(size=(J, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angle = 0.6 * np.sin(2 * np.pi * 0.9 * t)[:, None] + np.linspace(0, 1, J)
    truth = qexp(axes[None] * angle[..., None])
    return qmul(truth, qexp(rng.normal(0, np.radians(noise_deg) / np.sqrt(3), (F, J, 3))))


def test_spikes_and_flips_are_found_and_nothing_else() -> None:
    rng = np.random.default_rng(0)
    q = walk_like(rng)
    valid = np.ones(len(q), bool)
    q[40, 3] = qmul(q[40, 3], qexp(np.radians([0.0, 45.0, 0.0])))          # a 45° spike on joint 3
    q[70:73, 5] = qmul(q[70:73, 5], qexp(np.radians([30.0, 0.0, 30.0])))   # 3 bad frames in a row, joint 5
    q[90, 0] = qmul(qexp(np.array([0.0, np.pi, 0.0])), q[90, 0])           # the root turned round
    flags, score = rotation_outliers(q, valid, window=4, threshold=np.radians(25))
    assert sorted(map(tuple, np.argwhere(flags).tolist())) == [(40, 3), (70, 5), (71, 5), (72, 5), (90, 0)]
    assert score[90, 0] > FLIP and score[40, 3] < FLIP


def test_fast_smooth_motion_is_not_an_outlier() -> None:
    t = np.arange(90) / 30.0
    q = qexp(np.stack([0 * t, 8.0 * t, 0 * t], -1))[:, None]   # 8 rad/s (15° per frame), perfectly smooth
    flags, _ = rotation_outliers(q, np.ones(90, bool), 4, np.radians(25))
    assert not flags.any()


def test_translation_jumps() -> None:
    rng = np.random.default_rng(1)
    x = np.stack([np.linspace(0, 300, 100), np.zeros(100), -500 + np.zeros(100)], -1) + rng.normal(0, 1.5, (100, 3))
    x[33, 2] += 60.0
    valid = np.ones(100, bool)
    valid[50] = False
    assert np.flatnonzero(translation_outliers(x, valid, 4, 20.0)).tolist() == [33]


def test_segments_and_filling() -> None:
    valid = np.array([0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0, 1, 1, 1, 0], bool)
    assert split_segments(valid, max_gap=3) == [Span(1, 7), Span(11, 14)]
    assert split_segments(valid, max_gap=4) == [Span(1, 14)]
    assert split_segments(np.zeros(3, bool), 2) == []
    assert runs(valid) == [Span(1, 3), Span(5, 7), Span(11, 14)]
    # SLERP halfway between the two good samples of a joint, holding at the ends
    a, b = qexp(np.array([0.0, 0.0, 0.0])), qexp(np.array([0.0, 1.0, 0.0]))
    q = np.stack([a, a, a, b, b])[:, None].copy()
    ok = np.array([[False], [True], [False], [True], [False]])
    out = fill_rotations(q, ok)
    np.testing.assert_allclose(qangle(out[2, 0], qexp(np.array([0.0, 0.5, 0.0]))), 0, atol=1e-12)
    np.testing.assert_allclose(qangle(out[0, 0], a), 0, atol=1e-12)
    np.testing.assert_allclose(qangle(out[4, 0], b), 0, atol=1e-12)
    x = np.array([[0.0], [np.nan], [np.nan], [3.0], [np.nan]])
    np.testing.assert_allclose(fill_vectors(x, ~np.isnan(x[:, 0]))[:, 0], [0, 1, 2, 3, 3])


def test_skeleton_mask_is_the_proportions(lod6_model) -> None:  # noqa: ANN001
    names = lod6_model.parameter_names
    mask = skeleton_mask(lod6_model)
    chosen = {n for n, m in zip(names, mask) if m}
    assert set(lod6_model.definition.parameter_sets["scale"]) <= chosen
    assert {"spine_length_flexible", "leg_length_flexible", "arm_length_flexible"} <= chosen
    assert not chosen & {"root_tx", "root_ty", "root_tz", "root_ry", "l_knee_bend"}
    assert mask.sum() == 68 + 6


def test_one_body_from_noisy_frames_and_a_stranger(lod6_model, sam3d_outputs) -> None:  # noqa: ANN001
    rng = np.random.default_rng(2)
    a, b = (sam3d_outputs[k] for k in ("img_subj00", "img_subj01"))
    N = 40
    ident = a["shape_params"][None] + rng.normal(0, 0.05, (N, 45))
    pose = np.repeat(a["mhr_model_params"][None].astype(np.float64), N, 0)
    mask = skeleton_mask(lod6_model)
    pose[:, mask] += rng.normal(0, 0.02, (N, mask.sum()))
    ident[[7, 21]] = b["shape_params"]                      # two frames show the other person
    pose[[7, 21]] = b["mhr_model_params"]
    valid = np.ones(N, bool)
    valid[30] = False
    body = estimate_body(lod6_model, ident, pose, valid)
    assert np.flatnonzero(body.outliers).tolist() == [7, 21] and body.used == N - 3
    assert np.isnan(body.distance_cm[30])
    # the estimate is the person's, within the noise averaged over the frames
    np.testing.assert_allclose(body.identity, a["shape_params"], atol=0.05)
    np.testing.assert_allclose(body.skeleton[mask], a["mhr_model_params"][mask], atol=0.02)
    assert np.all(body.skeleton[~mask] == 0)
    med = estimate_body(lod6_model, ident, pose, valid, method="median")
    np.testing.assert_allclose(med.identity, a["shape_params"], atol=0.06)
    with pytest.raises(ValueError):
        estimate_body(lod6_model, ident, pose, valid, method="mode")


def test_parameters_and_joint_rotations_round_trip(lod6_model, sam3d_outputs) -> None:  # noqa: ANN001
    space = PoseSpace(lod6_model)
    assert len(space.translation) == 3 and lod6_model.skeleton.names[space.root] == "root"
    assert set(space.rotation) | set(np.flatnonzero(space.skeleton)) | set(space.translation) == set(range(204))
    pose = np.stack([o["mhr_model_params"] for o in sam3d_outputs.values()]).astype(np.float64)
    q = space.quaternions(pose)
    back = space.rotation_parameters(q, pose)
    np.testing.assert_allclose(back, pose[:, space.rotation], atol=1e-9)
    # from another reference the parameters differ along what no joint sees, the joint rotations agree
    other = pose.copy()
    other[:, space.rotation] = 0.0
    again = pose.copy()
    again[:, space.rotation] = space.rotation_parameters(q, other)
    np.testing.assert_allclose(qangle(space.quaternions(again), q), 0.0, atol=1e-9)
    t = np.array([[12.0, -3.0, 250.0]])
    full = np.zeros((1, 204))
    full[:, space.translation] = space.translation_parameters(t)
    np.testing.assert_allclose(space.root_translation(full), t)
    joints = lod6_model.skeleton_state(lod6_model.joint_parameters(full)).translation[0]
    np.testing.assert_allclose(joints[space.root] - lod6_model.bind_world[space.root, :3, 3], t[0], atol=1e-9)


def test_euler_angles_stay_continuous_through_a_full_turn() -> None:
    yaw = np.linspace(0, 4 * np.pi, 200)          # two turns about y
    e = matrix_to_euler_xyz(euler_xyz_to_matrix(np.stack([0.1 + 0 * yaw, yaw, 0.05 + 0 * yaw], -1)))[:, None]
    out = unwrap_euler(e, e)
    assert np.abs(np.diff(out, axis=0)).max() < 0.2
    np.testing.assert_allclose(euler_xyz_to_matrix(out[:, 0]), euler_xyz_to_matrix(e[:, 0]), atol=1e-10)


def test_joint_position_jacobian_and_ik(lod6_model, sam3d_outputs) -> None:  # noqa: ANN001
    rig = JointRig(lod6_model)
    x = sam3d_outputs["img_subj00"]["mhr_model_params"].astype(np.float64)
    names = lod6_model.parameter_names
    free = np.array([names.index(n) for n in ("root_tx", "root_ry", "l_upleg_rz", "l_knee_bend", "l_foot_bend",
                                              "scale_uplegs", "leg_length_flexible")])
    joints = np.array([lod6_model.skeleton.index(j) for j in ("l_subtalar", "l_ball", "l_lowleg")])
    prob = JointTargets(rig, joints, np.zeros((3, 3)), np.ones(3), x)
    J = prob.jacobian(prob.forward(x), free)
    num = np.zeros_like(J)
    for a, p in enumerate(free):
        d = np.zeros_like(x)
        d[p] = 1e-6
        num[:, a] = (prob.forward(x + d)["p"] - prob.forward(x - d)["p"]).reshape(-1) / 2e-6
    np.testing.assert_allclose(J, num, atol=1e-6)
    # a reachable target: the ankle point 2 cm forward, the toe with it
    feet = FeetModel(lod6_model, ~skeleton_mask(lod6_model))
    target = prob.forward(x)["p"][:2] + np.array([0.0, 0.0, 2.0])
    out, err = solve_joint_targets(rig, x, feet.leg_params["l"], joints[:2], target, np.ones(2))
    assert err.max() < 0.01                                           # cm
    assert np.all(out[~np.isin(np.arange(len(x)), feet.leg_params["l"])] == x[~np.isin(np.arange(len(x)),
                                                                                         feet.leg_params["l"])])


def test_contacts_with_hysteresis_and_held_targets() -> None:
    fps = 30.0
    F = 96
    t = np.arange(F)
    # one point: down and still for 20 frames, then a 12-frame step of 60 cm (150 cm/s) lifting 12 cm;
    # jitter of a few mm
    rng = np.random.default_rng(3)
    phase, step = t % 32, t // 32
    swing = np.clip((phase - 20) / 12, 0, 1)
    y = 2.0 + 12 * np.sin(np.pi * swing)
    x = step * 60.0 + 60 * swing
    p = np.stack([x, y, 0 * x], -1)[:, None] + rng.normal(0, 0.2, (F, 1, 3))
    contacts, floor = detect_contacts(p, np.array([2.0]), fps, ContactOptions())
    spans = runs(contacts[:, 0])
    assert len(spans) == 3
    for s, start in zip(spans, (0, 32, 64)):
        assert abs(s.start - start) <= 2 and abs(s.stop - (start + 21)) <= 2, spans
    np.testing.assert_allclose(floor[contacts[:, 0], 0], 0.0, atol=0.5)
    targets, weight = contact_targets(p, contacts, blend=3, pairs=())
    assert np.all(weight[contacts[:, 0], 0] == 1.0)
    s = spans[1]
    held = targets[s.start:s.stop, 0]
    assert np.ptp(held, axis=0).max() == 0.0                            # one place for the whole contact
    np.testing.assert_allclose(held[0], [60.0, 2.0, 0.0], atol=0.3)
    assert 0 < weight[s.stop, 0] < 1 and weight[s.stop + 3, 0] == 0     # fading out over 3 frames
    assert 0 < weight[s.start - 1, 0] < 1
