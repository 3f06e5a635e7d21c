"""Momentum .model reader: the real file and every kind of bad line."""
from __future__ import annotations

import numpy as np
import pytest

from mhr_cli.definition import CHANNELS, load_model_definition, parse_model_definition
from mhr_cli.errors import InvalidAsset

JOINTS = ["body_world", "root", "a", "b"]
HEAD = "Momentum Model Definition V1.0\n"


def parse(body: str):
    return parse_model_definition(HEAD + body, JOINTS, "t.model")


def row(joint: str, channel: str) -> int:
    return JOINTS.index(joint) * 7 + CHANNELS.index(channel)


def test_order_of_first_appearance_and_additive_assignments() -> None:
    d = parse("[ParameterTransform]\na.rx = 1.0 * p + 0.5 * q\nb.rz = 2 * q\na.rx = 0.25 * p  # again: adds\n")
    assert d.parameter_names == ["p", "q"]
    assert d.transform[row("a", "rx"), 0] == 1.25
    assert d.transform[row("a", "rx"), 1] == 0.5
    assert d.transform[row("b", "rz"), 1] == 2.0
    assert d.transform.shape == (len(JOINTS) * 7, 2)


def test_joint_reference_and_constant_offset() -> None:
    d = parse("[ParameterTransform]\na.rx = 1.0 * p + 0.1\nb.rx = 0.5 * a.rx\n")
    assert d.transform[row("b", "rx"), 0] == 0.5
    assert d.offsets[row("a", "rx")] == pytest.approx(0.1)
    assert d.offsets[row("b", "rx")] == pytest.approx(0.05)


def test_sets_limits_constraints() -> None:
    d = parse("[ParameterTransform]\na.rx = 1 * p\nb.sc = 1 * scale_b\n[ParameterSets]\nparameterset scale scale_b\n"
              "[Limits]\nlimit p minmax [-0.5, 1.5] 0.1\nlimit b.rx minmax [0, 1]\nlimit p linear scale_b [1, 0]\n"
              "[PoseConstraints]\nposeconstraints tpose p=0.3\n")
    assert d.parameter_sets == {"scale": ["scale_b"]}
    assert d.scale_mask().tolist() == [False, True]
    lo, hi, w = d.limit_arrays()
    assert (lo[0], hi[0], w[0]) == (-0.5, 1.5, 0.1) and np.isinf(lo[1])
    assert d.limits[1].kind == "minmax_joint"
    assert len(d.other_limits) == 1
    assert d.pose_constraints == {"tpose": {"p": 0.3}}


@pytest.mark.parametrize("body, line, message", [
    ("[ParameterTransform]\nnope.rx = 1 * p\n", 3, "unknown joint 'nope'"),
    ("[ParameterTransform]\na.rw = 1 * p\n", 3, "unknown channel 'rw'"),
    ("[ParameterTransform]\na.rx 1 * p\n", 3, "expected 'joint.channel = expression'"),
    ("[ParameterTransform]\na.rx = x * p\n", 3, "expected a number"),
    ("[ParameterTransform]\na.rx = 1 * 2 * p\n", 3, "is not 'coefficient \\* name'"),
    ("[ParameterTransform]\na.rx = 1 * zz.rx\n", 3, "neither a parameter nor a known joint channel"),
    ("[ParameterTransform]\na.rx = 1 * p\n[ParameterSets]\nparameterset s p q\n", 5, "unknown parameter 'q'"),
    ("[ParameterTransform]\na.rx = 1 * p\n[Limits]\nlimit p minmax [2, 1]\n", 5, "lower limit 2.0 is above"),
    ("[ParameterTransform]\na.rx = 1 * p\n[Limits]\nlimit p minmax 2 1\n", 5, "expected 'minmax \\[lo, hi\\] weight'"),
    ("[ParameterTransform]\na.rx = 1 * p\n[Limits]\nlimit q minmax [0, 1]\n", 5, "unknown parameter 'q'"),
    ("[ParameterTransform]\na.rx = 1 * p\n[Limits]\nlimit p wobble [0, 1]\n", 5, "unknown limit type"),
    ("[ParameterTransform]\na.rx = 1 * p\n[PoseConstraints]\nposeconstraints c p:1\n", 5, "is not 'param=value'"),
    ("[Bogus]\n", 2, "unknown section"),
    ("a.rx = 1 * p\n", 2, "line outside any"),
])
def test_bad_lines_name_file_and_line(body: str, line: int, message: str) -> None:
    with pytest.raises(InvalidAsset, match=rf"^t\.model:{line}: .*{message}"):
        parse(body)


def test_missing_header() -> None:
    with pytest.raises(InvalidAsset, match=r"t\.model:1: expected the header"):
        parse_model_definition("[ParameterTransform]\n", JOINTS, "t.model")
    with pytest.raises(InvalidAsset, match="empty file"):
        parse_model_definition("", JOINTS, "t.model")


def test_unreadable_file(tmp_path) -> None:
    with pytest.raises(InvalidAsset, match="cannot read"):
        load_model_definition(tmp_path / "missing.model", JOINTS)
    p = tmp_path / "bin.model"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InvalidAsset, match="not a text model definition"):
        load_model_definition(p, JOINTS)


def test_real_definition(lod6_model) -> None:
    d = lod6_model.definition
    assert d.num_parameters == 204
    assert d.parameter_names[:6] == ["root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz"]
    scale = d.scale_mask()
    assert scale.sum() == 68 and not scale[:136].any() and scale[136:].all()  # scale parameters come last
    assert d.transform.shape == (127 * 7, 204)
    i = d.index("r_uparm_twist")
    j = lod6_model.skeleton.index("r_uparm_twist2_proc")
    assert d.transform[j * 7 + 3, i] == -0.5  # passive twist joints: fractions of the limb twist
    assert d.pose_constraints["tpose"]["l_elbow_bend"] == -0.5
