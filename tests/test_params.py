"""Parameter files: SAM 3D Body outputs, our JSON/NPZ, names, and every error."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mhr_cli.errors import InvalidParameters
from mhr_cli.errors import MhrWarning
from mhr_cli.params import load_params, params_to_json


def write_json(path, doc):
    path.write_text(json.dumps(doc))
    return path


def test_sam3d_output_as_is(reference_dir, lod6_model) -> None:
    p = load_params(reference_dir / "sam3d_body_outputs" / "img_subj00.npz", lod6_model)
    with np.load(reference_dir / "sam3d_body_outputs" / "img_subj00.npz") as z:
        np.testing.assert_array_equal(p.pose[0], z["mhr_model_params"])
        np.testing.assert_array_equal(p.identity[0], z["shape_params"])
    assert p.pose.shape == (1, 204) and p.expression.shape == (1, 72)


def test_json_by_name_and_missing_blocks(tmp_path, lod6_model) -> None:
    p = load_params(write_json(tmp_path / "p.json", {"pose": {"l_elbow_bend": 1.2}, "fps": 24}), lod6_model)
    assert p.pose[0, lod6_model.definition.index("l_elbow_bend")] == 1.2
    assert p.pose.sum() == 1.2 and not p.identity.any() and p.fps == 24
    seq = load_params(write_json(tmp_path / "s.json", {"pose": [{"l_knee_bend": 0.1}, {"l_knee_bend": 0.2}],
                                                         "expression": {"shape_c_50": 0.5}}), lod6_model)
    assert seq.pose.shape == (2, 204) and seq.num_frames == 2 and seq.expression[0, 5] == 0.5


def test_npz_sequences_and_round_trip_json(tmp_path, lod6_model) -> None:
    np.savez(tmp_path / "p.npz", pose=np.zeros((3, 204)), identity=np.ones(45) * 0.1)
    p = load_params(tmp_path / "p.npz", lod6_model)
    assert p.pose.shape == (3, 204) and p.identity.shape == (1, 45)
    again = load_params(write_json(tmp_path / "r.json", params_to_json(p, lod6_model)), lod6_model)
    np.testing.assert_array_equal(again.pose, p.pose)


@pytest.mark.parametrize("doc, message", [
    ({"pose": {"l_elbo_bend": 1}}, r"pose\[0\]: unknown name 'l_elbo_bend' \(did you mean 'l_elbow_bend'\?\)"),
    ({"pose": [0.0] * 203}, r"pose: shape \(203,\) is not \(204,\) or \(F, 204\)"),
    ({"identity": [[0.0] * 45] * 2, "pose": [[0.0] * 204] * 3}, "identity has 2 frames but another block has 3"),
    ({"pose": {"l_knee_bend": "a"}}, r"\['l_knee_bend'\]: expected a number"),
    ({"poses": []}, r"unknown field\(s\) \['poses'\]"),
    ({"pose": [0.0] * 204, "fps": -3}, r"fps must be a number in \[0.001, 1000\]"),
])
def test_json_errors_name_the_field(tmp_path, lod6_model, doc, message) -> None:
    with pytest.raises(InvalidParameters, match=message):
        load_params(write_json(tmp_path / "bad.json", doc), lod6_model)


def test_nan_is_named_with_index(tmp_path, lod6_model) -> None:
    pose = np.zeros((2, 204))
    pose[1, 10] = np.inf
    np.savez(tmp_path / "n.npz", pose=pose)
    name = lod6_model.parameter_names[10]
    with pytest.raises(InvalidParameters, match=rf"n\.npz: pose\[1, 10\] \({name}\) is infinite"):
        load_params(tmp_path / "n.npz", lod6_model)


@pytest.mark.parametrize("content, message", [
    (b"{not json", "invalid JSON at line 1"), (b"PK\x03\x04broken", "not a readable .npz"),
])
def test_corrupt_files(tmp_path, lod6_model, content, message) -> None:
    path = tmp_path / ("x.json" if content.startswith(b"{") else "x.npz")
    path.write_bytes(content)
    with pytest.raises(InvalidParameters, match=message):
        load_params(path, lod6_model)


def test_other_errors(tmp_path, lod6_model) -> None:
    with pytest.raises(InvalidParameters, match="not found"):
        load_params(tmp_path / "none.json", lod6_model)
    (tmp_path / "p.txt").write_text("1 2 3")
    with pytest.raises(InvalidParameters, match="unsupported parameter file type"):
        load_params(tmp_path / "p.txt", lod6_model)
    np.savez(tmp_path / "e.npz", something=np.zeros(3))
    with pytest.raises(InvalidParameters, match="no parameter arrays"):
        load_params(tmp_path / "e.npz", lod6_model)


def test_limits_warn_and_clamp(tmp_path, lod6_model) -> None:
    path = write_json(tmp_path / "l.json", {"pose": {"r_knee_bend": -0.4}})
    with pytest.warns(MhrWarning, match=r"1 pose value\(s\) outside .* r_knee_bend = -0.4 not in \[0, 2.8\] "
                                        r"\(0.4 beyond\)"):
        p = load_params(path, lod6_model)
    assert p.pose[0, lod6_model.definition.index("r_knee_bend")] == -0.4
    with pytest.warns(MhrWarning, match="clamped"):
        p = load_params(path, lod6_model, clamp=True)
    assert p.pose[0, lod6_model.definition.index("r_knee_bend")] == 0.0


def test_limits_are_compared_with_a_tolerance(tmp_path, lod6_model) -> None:
    """A fit's soft limits end a rounding error past a limit: no warning; a real excess is shown
    with digits enough to see it (not `-0.8 not in [-0.8, 0.8]`)."""
    import warnings

    from mhr_cli.params import LIMIT_TOLERANCE

    d = lod6_model.definition
    lo, hi, _ = d.limit_arrays()
    i, j = d.index("spine_twist0"), d.index("r_knee_bend")
    pose = np.zeros(d.num_parameters)
    pose[i], pose[j] = lo[i] - 5e-7, hi[j] + LIMIT_TOLERANCE / 2
    path = write_json(tmp_path / "near.json", {"pose": pose.tolist()})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = load_params(path, lod6_model)
    assert p.pose[0, i] == lo[i] - 5e-7          # kept as given
    assert load_params(path, lod6_model, clamp=True).pose[0, i] == lo[i]   # --clamp still clamps it
    pose[i] = lo[i] - 3e-4
    path = write_json(tmp_path / "past.json", {"pose": pose.tolist()})
    shown = f"spine_twist0 = {lo[i] - 3e-4:.6g} not in [{lo[i]:.6g}, {hi[i]:.6g}] (0.0003 beyond)"
    assert f"{lo[i] - 3e-4:.6g}" != f"{lo[i]:.6g}"
    with pytest.warns(MhrWarning, match=r"1 pose value\(s\) outside .* " + re.escape(shown)):
        load_params(path, lod6_model)
