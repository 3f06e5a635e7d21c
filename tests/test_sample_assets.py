"""The embedded default model in sample_assets/: topology, skin, shapes, correctives, posing like MHR."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from mhr_cli.constants import LOD_VERTEX_COUNTS
from mhr_cli.assets import load_model
from mhr_cli.sample.topology import face_areas, is_closed_sphere, is_edge_manifold_oriented
from tests.reference import signed_volume
from mhr_cli.sample.shapes import expression_names
from mhr_cli.formats.meshdata import vertex_normals


@pytest.fixture(scope="module")
def lods(default_model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {n: load_model(None, n) for n in range(7)}


@pytest.mark.parametrize("lod", range(7))
def test_lod_is_a_closed_manifold_surface(lods, lod):
    m = lods[lod].mesh
    assert abs(m.num_vertices - LOD_VERTEX_COUNTS[lod]) <= 0.01 * LOD_VERTEX_COUNTS[lod]
    assert is_edge_manifold_oriented(m.faces) and is_closed_sphere(m.faces)
    areas = face_areas(m.vertices, m.faces)
    assert areas.min() > 1e-7  # cm²: no degenerate faces
    e = m.vertices[m.faces[:, [1, 2, 0]]] - m.vertices[m.faces]
    assert np.linalg.norm(e, axis=2).min() > 1e-4
    # Outward normals: positive enclosed volume, and the extreme vertices' normals point away from the body.
    assert signed_volume(m.vertices, m.faces) > 5e4  # cm³ (an adult is ~60 L)
    n = vertex_normals(m.vertices, m.faces)
    for axis in range(3):
        assert n[np.argmax(m.vertices[:, axis]), axis] > 0.3
        assert n[np.argmin(m.vertices[:, axis]), axis] < -0.3


@pytest.mark.parametrize("lod", range(7))
def test_skin_weights_are_normalized_and_limited(lods, lod):
    m = lods[lod].mesh
    assert m.max_influences <= (8 if lod == 0 else 4)
    assert np.allclose(m.skin_weights.sum(1), 1.0, atol=1e-5)
    assert m.skin_weights.min() >= 0


def test_twist_joints_share_the_limb(default_model):
    names = default_model.skeleton.names
    idx, w = default_model.mesh.skin_indices, default_model.mesh.skin_weights
    for limb in ("l_uparm_twist", "r_lowarm_twist", "l_upleg_twist", "r_lowleg_twist"):
        cols = [i for i, n in enumerate(names) if n.startswith(limb)]
        used = [c for c in cols if (w[idx == c] > 0.2).sum() > 20]
        assert len(cols) in (4, 5) and used == cols, limb  # every twist joint of the limb carries skin


def test_adult_size_and_mhr_structure(default_model):
    m = default_model
    height = np.ptp(m.mesh.vertices[:, 1])
    assert 165 <= height <= 180
    assert m.skeleton.num_joints == 127 and m.num_parameters == 204
    assert int(m.definition.scale_mask().sum()) == 68
    assert m.mesh.identity_shapes.shape[0] == 45 and m.mesh.expression_shapes.shape[0] == 72
    assert m.mesh.expression_names == expression_names()
    assert m.correctives is not None and m.correctives.first.shape == (3000, 750)


BONES = [("c_spine0", "c_spine1"), ("c_spine1", "c_spine2"), ("c_spine2", "c_spine3"), ("c_spine3", "c_neck"),
         ("c_neck", "c_head"), ("c_head", "c_head_null")]
for _s in "lr":
    BONES += [(f"{_s}_clavicle", f"{_s}_uparm"), (f"{_s}_uparm", f"{_s}_lowarm"), (f"{_s}_lowarm", f"{_s}_wrist"),
              (f"{_s}_wrist", f"{_s}_middle1"), (f"{_s}_upleg", f"{_s}_lowleg"), (f"{_s}_lowleg", f"{_s}_foot"),
              (f"{_s}_talocrural", f"{_s}_ball")]


def _bone_dirs(model, pose):
    j = model.evaluate(pose=pose).joints[0].astype(np.float64)
    ix = {n: i for i, n in enumerate(model.skeleton.names)}
    d = np.stack([j[ix[b]] - j[ix[a]] for a, b in BONES])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_sam3d_parameters_pose_the_sample_like_mhr(default_model, lod6_model, sam3d_outputs):
    poses = [np.zeros(204)] + [o["mhr_model_params"].astype(np.float64) for o in sam3d_outputs.values()]
    for pose in poses:
        a, b = _bone_dirs(default_model, pose), _bone_dirs(lod6_model, pose)
        err = np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1)))
        assert err.mean() <= 10.0, err
        assert err.max() <= 25.0, dict(zip(BONES, err.round(1)))


def _random_inputs(model, rng, n):
    lo, hi, _ = model.definition.limit_arrays()
    pose = rng.uniform(lo, hi, (n, len(lo)))
    pose[:, :6] = 0.0  # global placement aside
    return rng.uniform(-3, 3, (n, 45)), pose, rng.uniform(0, 1, (n, 72))


def test_random_identity_expression_and_pose_stay_plausible(default_model):
    m = default_model
    rng = np.random.default_rng(0)
    ident, pose, expr = _random_inputs(m, rng, 8)
    rest = m.mesh.vertices
    for k in range(8):
        shaped = m.rest_shape(ident[k], None)
        assert np.isfinite(shaped).all() and np.linalg.norm(shaped - rest, axis=1).max() < 15.0
        faced = m.rest_shape(None, expr[k])
        moved = np.linalg.norm(faced - rest, axis=1)
        assert moved.max() < 3.0 and rest[moved > 1e-4, 1].min() > 140.0  # expressions stay on the face
    posed = m.evaluate(ident, pose, expr)
    assert np.isfinite(posed.vertices).all()
    root = posed.joints[:, m.skeleton.index("root")]
    assert np.linalg.norm(posed.vertices - root[:, None], axis=2).max() < 200.0
    # Every vertex stays near the joint that carries it (no vertex flies away).
    main = m.mesh.skin_indices[np.arange(len(rest)), np.argmax(m.mesh.skin_weights, axis=1)]
    r0 = np.linalg.norm(rest - m.bind_world[main, :3, 3], axis=1)
    r = np.linalg.norm(posed.vertices - posed.joints[:, main], axis=2)
    assert np.abs(r - r0).max() < 25.0


def test_identity_never_changes_the_skeleton(default_model):
    rng = np.random.default_rng(1)
    a = default_model.evaluate(identity=rng.uniform(-3, 3, 45)).joints
    b = default_model.evaluate().joints
    assert np.array_equal(a, b)


def test_identity_shapes_are_confined_to_their_regions(default_model):
    v = default_model.mesh.vertices
    X = np.linalg.norm(default_model.mesh.identity_shapes, axis=2) > 0
    assert all(X[k].any() for k in range(45))
    assert v[X[20:40].any(0), 1].min() > 135.0           # head shapes on the head and upper neck
    assert np.abs(v[X[40:45].any(0), 0]).min() > 40.0    # hand shapes on the hands
    E = np.linalg.norm(default_model.mesh.expression_shapes, axis=2) > 0
    assert (E.sum(1) < 0.1 * len(v)).all()               # expressions are sparse


def _volume_change(model, pose, correctives):
    v = model.evaluate(pose=pose, correctives=correctives).vertices[0]
    return signed_volume(v, model.faces) - signed_volume(model.mesh.vertices, model.faces)


@pytest.mark.parametrize("params", [("l_elbow_bend", "r_elbow_bend"), ("l_knee_bend", "r_knee_bend")])
def test_correctives_reduce_volume_loss_at_elbows_and_knees(default_model, params):
    m = default_model
    pose = np.zeros(204)
    for p in params:
        pose[m.definition.index(p)] = 2.0
    lbs = _volume_change(m, pose, False)
    corr = _volume_change(m, pose, True)
    assert lbs < 0 and abs(corr) < 0.75 * abs(lbs)


def test_sparse_and_dense_corrective_layouts_load_the_same(tmp_path, default_model):
    import shutil

    from mhr_cli.files import npz_bytes, write_bytes_atomic
    from mhr_cli.assets import default_assets_dir, load_correctives

    src = default_assets_dir()
    sparse, _ = load_correctives(src, 6, 127, LOD_VERTEX_COUNTS[6])
    shutil.copy(src / "corrective_activation.npz", tmp_path / "corrective_activation.npz")
    dense = sparse.second.toarray().reshape(3000, -1, 3)
    write_bytes_atomic(tmp_path / "corrective_blendshapes_lod6.npz", npz_bytes({"corrective_blendshapes": dense}))
    again, _ = load_correctives(tmp_path, 6, 127, LOD_VERTEX_COUNTS[6])
    assert np.array_equal(again.second.toarray(), sparse.second.toarray())
    assert (sparse.first != again.first).nnz == 0


def test_info_shows_the_default(default_model):
    from mhr_cli.assets import describe_assets as model_summary

    s = model_summary(None, 1)
    assert s["joints"] == 127 and s["parameters"]["total"] == 204
    assert s["lods"]["1"]["correctives"] and s["identity_blendshapes"] == 45


def test_committed_default_model_stays_under_25_mb():
    from mhr_cli.assets import default_assets_dir

    total = sum(p.stat().st_size for p in default_assets_dir().iterdir() if p.is_file())
    assert total < 25_000_000, total
