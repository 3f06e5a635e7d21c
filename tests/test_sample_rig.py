"""The sample generator's skeleton table and .model writer (cheap, no generated assets needed)."""
from __future__ import annotations


import numpy as np
import pytest

from mhr_cli.definition import parse_model_definition
from mhr_cli.sample.parameters import LIMITS, NUM_POSE, PARAMETER_NAMES, model_definition_text
from mhr_cli.sample.skeleton import MIRROR, build_skeleton


@pytest.fixture(scope="module")
def skel():
    return build_skeleton()


def test_skeleton_matches_mhr_interface(skel, lod6_model):
    assert list(skel.names) == lod6_model.skeleton.names
    assert np.array_equal(skel.parents, lod6_model.skeleton.parents)


def test_skeleton_is_an_adult_and_symmetric(skel):
    top = skel.position("c_head_null")[1]
    assert 168.0 <= top <= 176.0
    for i, n in enumerate(skel.names):
        if n.startswith("l_"):
            j = skel.index("r_" + n[2:])
            assert np.allclose(MIRROR @ skel.positions[i], skel.positions[j])
    R = skel.frames
    assert np.allclose(np.einsum("jab,jac->jbc", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_x_axis_runs_along_the_bone(skel):
    for a, b in (("l_uparm", "l_lowarm"), ("l_lowarm", "l_wrist"), ("l_upleg", "l_lowleg"), ("c_spine1", "c_spine2"),
                 ("r_uparm", "r_lowarm"), ("l_index1", "l_index2")):
        d = skel.position(b) - skel.position(a)
        x = skel.frame(a)[:, 0]
        sign = -1.0 if a.startswith("r_") else 1.0  # right-side x points back to the parent (MHR convention)
        assert np.dot(sign * x, d / np.linalg.norm(d)) > 0.999


def test_model_definition_has_mhr_parameters_in_order(skel, lod6_model):
    text = model_definition_text(skel)
    d = parse_model_definition(text, list(skel.names))
    assert d.parameter_names == list(PARAMETER_NAMES) == lod6_model.parameter_names
    assert int(d.scale_mask().sum()) == 204 - NUM_POSE == 68
    lo, hi, _ = d.limit_arrays()
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)
    assert {"rigid", "scale", "handPose", "fingers", "spine"} <= set(d.parameter_sets)
    assert text == model_definition_text(build_skeleton())  # deterministic


def test_twist_joints_take_a_fraction_of_the_limb_twist(skel):
    d = parse_model_definition(model_definition_text(skel), list(skel.names))
    col = d.parameter_names.index("l_lowarm_twist")
    rx = {n: d.transform[7 * i + 3, col] for i, n in enumerate(skel.names)}
    fr = [rx[f"l_lowarm_twist{k}_proc"] for k in range(1, 5)]
    assert np.all(np.diff(fr) > 0) and 0 < fr[0] and fr[-1] < 1 and rx["l_wrist_twist"] == 1.0
    col = d.parameter_names.index("r_uparm_twist")
    counter = [d.transform[7 * skel.index(f"r_uparm_twist{k}_proc") + 3, col] for k in range(4)]
    assert counter[0] == pytest.approx(-1.0) and np.all(np.diff(counter) > 0)
    # Overlapping spine groups: vertebrae 1 and 2 are driven by both bend parameters.
    b0, b1 = d.parameter_names.index("spine_bend0"), d.parameter_names.index("spine_bend1")
    rz = lambda j, c: d.transform[7 * skel.index(j) + 5, c]  # noqa: E731
    assert rz("c_spine1", b0) > 0 and rz("c_spine1", b1) > 0 and rz("c_spine2", b0) > 0 and rz("c_spine2", b1) > 0


def test_identity_of_limits_table():
    assert set(LIMITS) == set(PARAMETER_NAMES)
