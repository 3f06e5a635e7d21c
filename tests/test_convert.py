"""SMPL-family ⇄ MHR conversion: analytic SMPL Jacobians, MHR's mappings, round trips, the CLI."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.formats.mapping import build_mapping, save_mapping
from mhr_cli.smpl.convert import mhr_to_smpl, smpl_meshes, smpl_to_mhr, smpl_to_mhr_map
from mhr_cli.errors import FitError, InvalidAsset
from mhr_cli.fit import FitOptions, Fitter
from mhr_cli.fit.forward import FitForward as Rig
from mhr_cli.smpl.motion import load_motion
from mhr_cli.smpl.body import SmplParams, forward
from mhr_cli.smpl.model_file import model_from_arrays
from mhr_cli.threads import single_blas_thread
from mhr_cli.smpl.fitter import SmplProblem, SmplForward as SmplRig
from mhr_cli.smpl.fitter import SmplFitter
from tests.smpl_synth import smplx_arrays_from_mhr, synthetic_arrays, unrelated_smplx_poses, write_npz


@pytest.mark.parametrize("kind", ["smpl", "smplx"])
def test_smpl_jacobian_matches_finite_differences(kind):
    m = model_from_arrays(synthetic_arrays(kind, num_vertices=150, seed=1))
    rig = SmplRig(m)
    x = np.random.default_rng(0).normal(0, 0.4, rig.N)
    c = rig.forward(x)
    p = SmplParams(x[rig.shape_slice][None, :rig.NB], x[:3 * rig.J].reshape(1, -1, 3),
                   x[rig.transl_slice][None] / 100, x[rig.shape_slice][None, rig.NB:] if rig.NE else None)
    assert np.abs(forward(m, p).vertices[0] * 100 - c["verts"]).max() < 1e-9
    prob = SmplProblem(rig, c["verts"], None, FitOptions())
    J = rig.jacobian(c, np.arange(rig.N))
    eps = 1e-6
    for k in range(rig.N):
        xp = prob.retract(x, np.array([k]), np.array([eps]))
        xm = prob.retract(x, np.array([k]), np.array([-eps]))
        num = (rig.forward(xp)["verts"] - rig.forward(xm)["verts"]).ravel() / (2 * eps)
        assert np.abs(J[:, k] - num).max() <= 1e-6 * (np.abs(num).max() + 1e-3), k


def _topology(model):
    """A different mesh on the same rest surface: subdivided (small LODs) or decimated (dense ones)."""
    import trimesh

    v, f = model.mesh.vertices, model.mesh.faces
    if len(v) < 3000:
        return trimesh.remesh.subdivide(v, f)
    import fast_simplification

    return fast_simplification.simplify(v.astype(np.float32), f.astype(np.int64), 1 - 6000 / len(v))


def _mhr_params(model, frames: int, seed: int):
    """A plausible MHR motion of one person (inside the limits, no skeleton scale)."""
    rig = Rig(model)
    rng = np.random.default_rng(seed)
    lo, hi = np.nan_to_num(rig.lo, neginf=-0.5), np.nan_to_num(rig.hi, posinf=0.5)
    # SMPL's bones have fixed lengths: zero the parameters that change the skeleton (scale, and
    # the translation channels of the flexible joints) except the rigid placement
    Tj = np.abs(model.definition.transform.reshape(-1, 7, rig.P))
    skeletal = (Tj[:, [0, 1, 2, 6]].sum((0, 1)) > 0) | model.definition.scale_mask()
    skeletal[Fitter(model).rigid] = False
    pose = np.clip(rng.normal(0, 0.2, (frames, rig.P)), lo, hi) * ~skeletal
    pose[:, 3:6] = rng.normal(0, 0.3, (frames, 3))
    identity = np.repeat(rng.normal(0, 0.8, (1, rig.NI)), frames, 0)
    return identity, pose, np.zeros((frames, rig.NE))


def _roundtrip(model, tmp_path, frames=2):
    """MHR → SMPL-X (synthetic model on a computed mapping) → MHR; returns the mean vertex errors (mm)."""
    tv, tf = _topology(model)
    smplx = model_from_arrays(smplx_arrays_from_mhr(model, tv, tf), "synthetic SMPL-X")
    m2s, _ = build_mapping(model.mesh.vertices, model.faces, smplx.v_template * 100)
    s2m, _ = build_mapping(smplx.v_template * 100, smplx.faces, model.mesh.vertices)
    save_mapping(m2s, tmp_path / "mhr2smplx.npz")
    save_mapping(s2m, tmp_path / "smplx2mhr.npz")
    ident, pose, expr = _mhr_params(model, frames, 11)
    original = model.evaluate(ident, pose, expr).vertices  # what mhr eval gives (with the model's correctives)
    sp, err_smpl, _ = mhr_to_smpl(model, smplx, ident, pose, expr, tmp_path / "mhr2smplx.npz")
    res, _ = smpl_to_mhr(model, smplx, sp, tmp_path / "smplx2mhr.npz", single_identity=True)
    back = model.evaluate(res.identity, res.pose, res.expression).vertices
    return np.linalg.norm(back - original, axis=2).mean(1) * 10, err_smpl


def test_roundtrip_real_lod6(lod6_model, tmp_path):
    err, err_smpl = _roundtrip(lod6_model, tmp_path)
    assert err_smpl.max() < 5.0
    assert err.mean() < 5.0


def test_roundtrip_default_model(default_model, tmp_path):
    err, _ = _roundtrip(default_model, tmp_path, frames=1)
    assert err.mean() < 5.0


def test_real_mhr_mapping_chained_to_lod6(lod6_model, reference_dir):
    """MHR's smpl2mhr map (onto LOD1) composes with lod1_to_lod6 to give LOD6 targets."""
    arrays = synthetic_arrays("smpl", num_vertices=6890, num_betas=10, seed=4)
    rng = np.random.default_rng(0)
    arrays["f"] = rng.integers(0, 6890, (13776, 3)).astype(np.uint32)  # SMPL's face count
    arrays["posedirs"] = np.zeros_like(arrays["posedirs"])
    smpl = model_from_arrays(arrays)
    vmap = smpl_to_mhr_map(lod6_model, smpl)
    assert "smpl2mhr_mapping.npz + lod1_to_lod6_mapping.npz" == vmap.description
    verts = smpl_meshes(smpl, SmplParams(np.zeros((1, 10)), np.zeros((2, 24, 3)), np.zeros((2, 3))))
    t = vmap(verts)
    assert t.shape == (2, 595, 3)
    # a constant mesh maps to the same constant (barycentric weights sum to one), metres → cm
    assert np.allclose(vmap(np.full((1, 6890, 3), 0.5)), 50.0)


def test_mapping_errors(lod6_model, tmp_path):
    import copy

    small = model_from_arrays(synthetic_arrays("smplx", num_vertices=100, seed=1))
    # the assets folder's own (real) mapping is for the real SMPL-X mesh: refused for another one
    with pytest.raises(InvalidAsset, match="smplx2mhr_mapping.npz: refers to triangle 20896"):
        smpl_to_mhr_map(lod6_model, small)
    bare = copy.copy(lod6_model)
    bare.sources = {}
    with pytest.raises(FitError, match="no SMPLX→MHR mapping"):
        smpl_to_mhr_map(bare, small)
    from mhr_cli.formats.mapping import Mapping

    save_mapping(Mapping(np.full(595, 10_000), np.full((595, 3), 1 / 3)), tmp_path / "big.npz")
    with pytest.raises(InvalidAsset, match="refers to triangle 10000"):
        smpl_to_mhr_map(lod6_model, small, tmp_path / "big.npz")
    save_mapping(Mapping(np.zeros(17, np.int64), np.full((17, 3), 1 / 3)), tmp_path / "few.npz")
    with pytest.raises(FitError, match="maps onto 17 vertices"):
        smpl_to_mhr_map(lod6_model, small, tmp_path / "few.npz")


# -- sequences: a warm start never makes a frame worse than converting it alone ---------------

def _smplx_on(model, tmp_path):
    """A synthetic SMPL-X on ``model``'s own surface and its SMPL-X → MHR mapping file."""
    arrays = smplx_arrays_from_mhr(model, model.mesh.vertices, model.faces)
    smplx = model_from_arrays(arrays, "synthetic SMPL-X")
    save_mapping(build_mapping(arrays["v_template"] * 100, arrays["f"], model.mesh.vertices)[0], tmp_path / "s2m.npz")
    return smplx, tmp_path / "s2m.npz"


def _sequence_and_alone(model, smplx, mapping, poses):
    """smpl2mhr's per-frame errors (mm) on the sequence, and on each frame converted alone."""
    F = len(poses)
    params = SmplParams(np.zeros((1, 10)), poses, np.zeros((F, 3)))
    seq, _ = smpl_to_mhr(model, smplx, params, mapping, single_identity=False)
    alone = [smpl_to_mhr(model, smplx, SmplParams(np.zeros((1, 10)), poses[k:k + 1], np.zeros((1, 3))), mapping,
                         single_identity=False)[0].vertex_error_mm[0] for k in range(F)]
    return seq, np.array(alone)


def test_sequence_of_unrelated_poses_is_never_worse_than_each_frame_alone(tmp_path):
    """Synthetic poses in sequence (without the jump detection frame 2 had 78 mm against 18 mm alone)."""
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(None, lod=6)
    smplx, mapping = _smplx_on(model, tmp_path)
    seq, alone = _sequence_and_alone(model, smplx, mapping, unrelated_smplx_poses(4, seed=1))
    assert np.all(seq.vertex_error_mm <= 1.02 * alone), (seq.vertex_error_mm, alone)
    assert any("restarted cold" in n for n in seq.notes)


def test_real_example_poses_in_sequence_are_never_worse_than_alone(lod6_model, reference_dir, tmp_path):
    """MHR's 8 example SMPL-X poses (unrelated to each other) converted as one sequence: each frame within
    2 % of its conversion alone (without the jump detection frame 6 had 18 mm against 6.9 mm)."""
    path = reference_dir / "example_smplx_poses.npy"
    if not path.is_file():
        pytest.skip(f"{path} not found (the reference set has no example SMPL-X poses)")
    poses = np.load(path).astype(np.float64).reshape(-1, 55, 3)
    smplx, mapping = _smplx_on(lod6_model, tmp_path)
    seq, alone = _sequence_and_alone(lod6_model, smplx, mapping, poses)
    assert np.all(seq.vertex_error_mm <= 1.02 * alone), (seq.vertex_error_mm, alone)


def test_a_shared_identity_sequence_is_never_worse_than_each_frame_alone_with_that_identity(lod6_model,
                                                                                           reference_dir, tmp_path):
    """With one identity for the whole sequence (smpl2mhr's default for one betas row) each frame of MHR's 8
    example poses is within 2 % of fitting it alone, cold, with that identity and skeleton scale held: the
    warm starts cost nothing. (A frame fitted alone with an identity of its own can be closer still: that
    is the freedom the shared identity gives up, 8-30 % on these poses.)"""
    path = reference_dir / "example_smplx_poses.npy"
    if not path.is_file():
        pytest.skip(f"{path} not found (the reference set has no example SMPL-X poses)")
    poses = np.load(path).astype(np.float64).reshape(-1, 55, 3)
    smplx, mapping = _smplx_on(lod6_model, tmp_path)
    F = len(poses)
    targets = smpl_to_mhr_map(lod6_model, smplx, mapping)(
        smpl_meshes(smplx, SmplParams(np.zeros((1, 10)), poses, np.zeros((F, 3)))))
    fitter = Fitter(lod6_model)
    with single_blas_thread():
        res = fitter.fit_sequence(targets, single_identity=True)
        shared = np.concatenate([fitter.scale_idx, fitter.rig.identity_indices])
        xs = np.concatenate([res.pose, res.identity, res.expression], axis=1)
        seq = np.array([fitter._frame_error(x, t) for x, t in zip(xs, targets)])
        alone = np.array([fitter._frame_error(fitter._fit_frame(t, xs[0], shared, cold=True)[0], t)
                          for t in targets])
    assert np.allclose(xs[:, shared], xs[:1, shared])   # one identity and skeleton scale
    assert np.all(seq <= 1.02 * alone), (seq, alone)


def test_smooth_sequence_keeps_the_warm_start(lod6_model, tmp_path):
    """Small motions are warm-started only: no frame is restarted cold (the speed of sequences)."""
    smplx, mapping = _smplx_on(lod6_model, tmp_path)
    a = np.linspace(0, 1, 6)[:, None, None]
    poses = unrelated_smplx_poses(2, seed=3) * 0.5
    poses = (1 - a) * poses[0] + a * poses[1]
    res, _ = smpl_to_mhr(lod6_model, smplx, SmplParams(np.zeros((1, 10)), poses, np.zeros((6, 3))), mapping,
                         single_identity=False)
    assert not any("restarted" in n for n in res.notes), res.notes
    assert res.iterations[1:].max() < res.iterations[0]


def test_mhr2smpl_sequence_of_unrelated_poses_is_never_worse_than_alone(tmp_path):
    """The SMPL-family fitter (mhr2smpl) guards its warm starts the same way: MHR meshes of unrelated
    poses (the SMPL-X model is on the same surface, so they are SMPL-X targets as they are)."""
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(None, lod=6)
    smplx, _ = _smplx_on(model, tmp_path)
    ident, pose, expr = _mhr_params(model, 4, 3)
    targets = model.evaluate(ident, 3 * pose, expr).vertices / 100
    fitter = SmplFitter(smplx)
    _, seq = fitter.fit_sequence(targets, single_shape=False)
    alone = np.array([fitter.fit_sequence(t[None], single_shape=False)[1][0] for t in targets])
    assert np.all(seq <= 1.005 * alone), (seq, alone)


# -- CLI --------------------------------------------------------------------------------------

def _cli(*args):
    from mhr_cli.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_cli_roundtrip(lod6_model, reference_dir, tmp_path):
    """mhr convert mhr2smpl then smpl2mhr, with mappings from mhr mapping build."""
    import trimesh

    tv, tf = _topology(lod6_model)
    arrays = smplx_arrays_from_mhr(lod6_model, tv, tf)
    write_npz(tmp_path / "SMPLX_NEUTRAL.npz", arrays)
    trimesh.Trimesh(lod6_model.mesh.vertices, lod6_model.faces, process=False).export(tmp_path / "mhr.obj")
    np.savez(tmp_path / "smplx_cm.npz", vertices=arrays["v_template"] * 100, faces=arrays["f"].astype(np.int64))
    for src, dst, out in (("mhr.obj", "smplx_cm.npz", "m2s.npz"), ("smplx_cm.npz", "mhr.obj", "s2m.npz")):
        r = _cli("mapping", "build", tmp_path / src, tmp_path / dst, "-o", tmp_path / out)
        assert r.exit_code == 0, r.output
    ident, pose, expr = _mhr_params(lod6_model, 2, 5)
    np.savez(tmp_path / "mhr_params.npz", identity=ident, pose=pose, expression=expr, fps=np.array(30.0))
    common = ("--assets", reference_dir, "--lod", 6)
    r = _cli("convert", "mhr2smpl", "--params", tmp_path / "mhr_params.npz", "--smpl-model",
             tmp_path / "SMPLX_NEUTRAL.npz", "--mapping", tmp_path / "m2s.npz", *common, "-o", tmp_path / "smplx.npz")
    assert r.exit_code == 0, r.output
    assert "MHR LOD6 → SMPLX" in r.output and "vertex error mean" in r.output
    with np.load(tmp_path / "smplx.npz") as z:
        assert z["poses"].shape == (2, 165) and z["betas"].shape == (10,) and z["vertex_error_mm"].shape == (2,)
        assert float(z["mocap_framerate"]) == 30.0 and str(z["gender"]) == "neutral"
    # our SMPL-X output is a motion file our loader (and AMASS tools) read
    smplx = model_from_arrays(arrays)
    assert load_motion(tmp_path / "smplx.npz", smplx).num_frames == 2
    for out in ("back.json", "back.npz"):
        r = _cli("convert", "smpl2mhr", "--smpl-model", tmp_path / "SMPLX_NEUTRAL.npz", "--motion",
                 tmp_path / "smplx.npz", "--mapping", tmp_path / "s2m.npz", *common, "-o", tmp_path / out)
        assert r.exit_code == 0, r.output
        # without a terminal: progress over the motion's frames (counted when planned), not one step
        assert "fitting: 0/2 frame(s), " in r.output and "fitting: 2/2 frame(s), " in r.output, r.output
    r = _cli("eval", "--params", tmp_path / "back.npz", *common, "-o", tmp_path / "eval.npz")
    assert r.exit_code == 0, r.output
    original = lod6_model.evaluate(ident, pose, expr).vertices
    with np.load(tmp_path / "eval.npz") as z:
        err = np.linalg.norm(z["vertices"] - original, axis=2).mean() * 10
    assert err < 5.0
    with np.load(tmp_path / "back.npz") as z:
        assert float(z["fps"]) == 30.0 and np.all(z["identity"] == z["identity"][:1])


def test_cli_convert_errors(lod6_model, reference_dir, tmp_path):
    arrays = synthetic_arrays("smplx", num_vertices=100, seed=3)
    write_npz(tmp_path / "m.npz", arrays)
    np.savez(tmp_path / "motion.npz", poses=np.zeros((2, 165)))
    common = ("--assets", reference_dir, "--lod", 6)
    r = _cli("convert", "smpl2mhr", "--smpl-model", tmp_path / "m.npz", "--motion", tmp_path / "motion.npz",
             *common, "-o", tmp_path / "o.npz")
    assert r.exit_code == InvalidAsset.exit_code and "smplx2mhr_mapping.npz: refers to triangle" in r.output
    assert not (tmp_path / "o.npz").exists()
    r = _cli("convert", "smpl2mhr", "--smpl-model", tmp_path / "nope.npz", "--motion", tmp_path / "motion.npz",
             *common, "-o", tmp_path / "o.npz")
    assert r.exit_code == InvalidAsset.exit_code and "SMPL model file not found" in r.output
    np.savez(tmp_path / "badmotion.npz", poses=np.zeros((2, 7)))
    r = _cli("convert", "smpl2mhr", "--smpl-model", tmp_path / "m.npz", "--motion", tmp_path / "badmotion.npz",
             *common, "-o", tmp_path / "o.npz")
    assert r.exit_code != 0 and "poses has shape (2, 7)" in r.output
    r = _cli("convert", "mhr2smpl", "--params", tmp_path / "motion.npz", "--smpl-model", tmp_path / "m.npz",
             *common, "-o", tmp_path / "o.npz")
    assert r.exit_code != 0 and "no parameter arrays" in r.output
    np.savez(tmp_path / "p.npz", pose=np.zeros((1, 204)))
    r = _cli("convert", "mhr2smpl", "--params", tmp_path / "p.npz", "--smpl-model", tmp_path / "m.npz",
             *common, "-o", tmp_path / "o.npz")
    assert r.exit_code == InvalidAsset.exit_code and "mhr2smplx_mapping.npz: refers to triangle" in r.output
