"""Forward kinematics in Momentum's conventions, checked against explicit matrix products."""
from __future__ import annotations

import numpy as np

from mhr_cli.kinematics import apply_parameter_transform, depth_levels, forward_kinematics
from mhr_cli.rotations import euler_xyz_to_matrix, matrix_to_euler_xyz


def axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_euler_xyz_is_rz_ry_rx() -> None:
    a = np.array([0.3, -1.1, 2.0])
    want = axis_rotation(2, a[2]) @ axis_rotation(1, a[1]) @ axis_rotation(0, a[0])
    np.testing.assert_allclose(euler_xyz_to_matrix(a), want, atol=1e-15)
    np.testing.assert_allclose(matrix_to_euler_xyz(want), a, atol=1e-12)


def explicit_fk(parents, offsets, pre, jp):
    """World = parent · T(offset + t) · Rpre · Rz·Ry·Rx · S(2^sc), one 4×4 product per joint."""
    out = []
    for j in range(len(parents)):
        L = np.eye(4)
        L[:3, 3] = offsets[j] + jp[j, :3]
        L[:3, :3] = pre[j] @ euler_xyz_to_matrix(jp[j, 3:6]) * 2.0 ** jp[j, 6]
        out.append(L if parents[j] < 0 else out[parents[j]] @ L)
    return np.stack(out)


def test_fk_matches_explicit_products_with_scale() -> None:
    rng = np.random.default_rng(1)
    parents = np.array([-1, 0, 1, 1, 3, 4, 2])
    J = len(parents)
    offsets = rng.normal(0, 10, (J, 3))
    pre = euler_xyz_to_matrix(rng.uniform(-3, 3, (J, 3)))
    jp = rng.normal(0, 0.5, (3, J, 7))
    st = forward_kinematics(parents, offsets, pre, jp)
    for f in range(3):
        np.testing.assert_allclose(st.matrices()[f], explicit_fk(parents, offsets, pre, jp[f]), atol=1e-10)
    np.testing.assert_allclose(st.scale[:, 5], np.exp2(jp[:, [0, 1, 3, 4, 5], 6].sum(1)))  # scale propagates


def test_levels() -> None:
    levels = depth_levels(np.array([-1, 0, 0, 1, 3]))
    assert [lv.tolist() for lv in levels] == [[0], [1, 2], [3], [4]]


def test_parameter_transform_shape() -> None:
    T = np.zeros((14, 3))
    T[3, 0], T[7 + 5, 2] = 1.0, -0.5
    jp = apply_parameter_transform(T, np.zeros(14), np.array([[0.2, 9.0, 1.0]]))
    assert jp.shape == (1, 2, 7) and jp[0, 0, 3] == 0.2 and jp[0, 1, 5] == -0.5


def test_real_rig_knees_bend_the_same_way(lod6_model) -> None:
    """MHR's mirrored frames: the same positive knee bend moves both shins backwards (−z)."""
    m = lod6_model
    for side in "lr":
        pose = np.zeros((1, m.num_parameters))
        pose[0, m.definition.index(f"{side}_knee_bend")] = 1.0
        st = m.skeleton_state(m.joint_parameters(pose))
        foot = st.translation[0, m.skeleton.index(f"{side}_foot")]
        knee = st.translation[0, m.skeleton.index(f"{side}_lowleg")]
        assert foot[2] - knee[2] < -10  # the shin points backwards
