"""The MHR fitter: analytic Jacobians vs finite differences, recovery, real SAM 3D Body meshes, the CLI."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.formats.mapping import load_mapping
from mhr_cli.errors import FitError
from mhr_cli.fit import FitOptions, Fitter, fit_vertices
from mhr_cli.fit.forward import FitForward as Rig
from mhr_cli.fit.solve import Problem, robust_cost, robust_weights
from tests.conftest import SAM3D, camera_to_model


def _random_x(rig: Rig, seed: int, scale: float = 0.3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros(rig.N)
    x[:rig.P] = rng.normal(0, scale, rig.P)
    x[rig.P:] = rng.normal(0, 0.5, rig.N - rig.P)
    return x


def _plausible(rig: Rig, seed: int) -> np.ndarray:
    """Parameters inside the limits (moderate pose, some identity and expression)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.nan_to_num(rig.lo, neginf=-0.5), np.nan_to_num(rig.hi, posinf=0.5)
    x = np.zeros(rig.N)
    x[:rig.P] = np.clip(rng.normal(0, 0.25, rig.P), lo, hi)
    x[3:6] = rng.normal(0, 0.5, 3)   # any global orientation
    x[rig.P:rig.P + rig.NI] = rng.normal(0, 0.8, rig.NI)
    x[rig.P + rig.NI:] = np.abs(rng.normal(0, 0.2, rig.NE))
    return x


def test_forward_matches_engine(lod6_model):
    rig = Rig(lod6_model)
    x = _random_x(rig, 0)
    posed = lod6_model.evaluate(x[rig.P:rig.P + rig.NI], x[:rig.P], x[rig.P + rig.NI:], correctives=False)
    assert np.abs(rig.forward(x)["verts"] - posed.vertices[0]).max() < 1e-3  # engine output is float32


@pytest.mark.parametrize("seed", [1, 2])
def test_jacobian_matches_finite_differences(lod6_model, seed):
    rig = Rig(lod6_model)
    x = _random_x(rig, seed)
    rng = np.random.default_rng(seed)
    free = np.sort(rng.choice(rig.N, 120, replace=False))
    J = rig.jacobian(rig.forward(x), free)
    eps = 1e-6
    num = np.empty_like(J)
    for k, i in enumerate(free):
        xp, xm = x.copy(), x.copy()
        xp[i] += eps
        xm[i] -= eps
        num[:, k] = (rig.forward(xp)["verts"] - rig.forward(xm)["verts"]).reshape(-1) / (2 * eps)
    scale = np.abs(num).max(0) + 1e-3
    assert (np.abs(J - num).max(0) / scale).max() < 1e-6
    # every pose parameter is covered, including translation, rotation and scale channels
    assert {c for c in rig.t_c} >= {0, 1, 2, 3, 4, 5, 6}


def test_robust_weights_are_irls_of_the_cost():
    e = np.linspace(0.01, 5, 50)
    h = 1e-6
    for kind in ("gm", "huber", "none"):
        d = (robust_cost(e + h, kind, 1.0) - robust_cost(e - h, kind, 1.0)) / (2 * h)
        assert np.allclose(robust_weights(e, kind, 1.0), d / (2 * e), rtol=1e-4, atol=1e-6)


def test_recovers_synthetic_parameters(lod6_model):
    rig = Rig(lod6_model)
    x = _plausible(rig, 3)
    target = rig.forward(x)["verts"]
    res = fit_vertices(lod6_model, target)
    assert res.vertex_error_mm[0] < 0.5
    fitted = lod6_model.evaluate(res.identity, res.pose, res.expression, correctives=False)
    true = lod6_model.evaluate(x[rig.P:rig.P + rig.NI], x[:rig.P], x[rig.P + rig.NI:], correctives=False)
    assert np.abs(fitted.joints - true.joints).max() < 1.0  # cm


@pytest.fixture(scope="module")
def sam3d_lod6(reference_dir, sam3d_outputs):
    """SAM 3D Body's real LOD1 meshes mapped to LOD6 (model frame, cm), with their true parameters."""
    import trimesh

    faces = np.asarray(trimesh.load(reference_dir / "lod1_rest_face_mask.ply", process=False).faces)
    m = load_mapping(reference_dir / "lod_mappings" / "lod1_to_lod6_mapping.npz")
    out = {}
    for name in SAM3D:
        o = sam3d_outputs[name]
        out[name] = (m.apply(faces, camera_to_model(o["pred_vertices"])), camera_to_model(o["pred_joint_coords"]), o)
    return out


# mean vertex errors (mm) of the fitter before issue 11's speed work: the faster one must not be worse
ERROR_BEFORE_MM = {"img_subj00": 5.045, "img_subj01": 5.144}


@pytest.mark.parametrize("name", SAM3D)
def test_real_sam3d_meshes(lod6_model, sam3d_lod6, name):
    target, joints, o = sam3d_lod6[name]
    res = fit_vertices(lod6_model, target)
    assert res.vertex_error_mm[0] <= ERROR_BEFORE_MM[name]
    fitted = lod6_model.evaluate(res.identity, res.pose, res.expression)
    joint_err = np.linalg.norm(fitted.joints[0] - joints, axis=1)
    assert joint_err.mean() <= 1.0  # cm
    true = lod6_model.evaluate(o["shape_params"], o["mhr_model_params"], o["expr_params"])
    true_err = np.linalg.norm(true.vertices[0] - target, axis=1).mean() * 10
    assert res.vertex_error_mm[0] <= true_err
    assert np.isclose(res.vertex_error_mm[0], np.linalg.norm(fitted.vertices[0] - target, axis=1).mean() * 10,
                      atol=0.01)


def test_sequence_warm_start_and_single_identity(lod6_model):
    rig = Rig(lod6_model)
    base = _plausible(rig, 4)
    xs = np.stack([base.copy() for _ in range(4)])
    rng = np.random.default_rng(5)
    pose_idx = Fitter(lod6_model).body_levels[-1][0]
    for f in range(1, 4):
        xs[f, pose_idx] += rng.normal(0, 0.02, len(pose_idx)) * f  # a moving body, one person
        xs[f, :rig.P] = np.clip(xs[f, :rig.P], rig.lo, rig.hi)
    targets = np.stack([rig.forward(x)["verts"] for x in xs])
    res = Fitter(lod6_model).fit_sequence(targets, single_identity=True)
    assert np.all(res.identity == res.identity[:1])
    scale = lod6_model.definition.scale_mask()
    assert np.all(res.pose[:, scale] == res.pose[:1, scale])
    assert res.vertex_error_mm.max() < 1.0
    seq = Fitter(lod6_model).fit_sequence(targets)
    assert seq.vertex_error_mm.max() < 1.0
    assert seq.iterations[1:].max() < seq.iterations[0]  # warm starts skip the staged search


def test_outliers_with_weights_and_robust_loss(lod6_model):
    rig = Rig(lod6_model)
    x = _plausible(rig, 6)
    clean = rig.forward(x)["verts"]
    target = clean.copy()
    bad = np.random.default_rng(7).choice(rig.V, 30, replace=False)
    target[bad] += 25.0  # 25 cm off
    w = np.ones(rig.V)
    w[bad] = 0
    masked = fit_vertices(lod6_model, target, vertex_weights=w)
    fm = Rig(lod6_model).forward(np.concatenate([masked.pose[0], masked.identity[0], masked.expression[0]]))
    assert np.linalg.norm(fm["verts"] - clean, axis=1).mean() < 0.05
    robust = fit_vertices(lod6_model, target, options=FitOptions(robust="gm"))
    plain = fit_vertices(lod6_model, target, options=FitOptions(robust="none"))

    def clean_err(r):
        v = rig.forward(np.concatenate([r.pose[0], r.identity[0], r.expression[0]]))["verts"]
        keep = np.setdiff1d(np.arange(rig.V), bad)
        return np.linalg.norm(v[keep] - clean[keep], axis=1).mean()

    assert clean_err(robust) < 0.2 < clean_err(plain)


def test_bad_inputs(lod6_model):
    with pytest.raises(FitError, match=r"\(F, 595, 3\)"):
        fit_vertices(lod6_model, np.zeros((2, 10, 3)))
    t = np.zeros((1, 595, 3))
    t[0, 7, 1] = np.nan
    with pytest.raises(FitError, match=r"vertices\[0, 7\] is not finite"):
        fit_vertices(lod6_model, t)
    with pytest.raises(FitError, match="vertex weights"):
        Fitter(lod6_model, vertex_weights=np.ones(3))
    with pytest.raises(FitError, match="all zero"):
        Fitter(lod6_model, vertex_weights=np.zeros(595))


# -- CLI --------------------------------------------------------------------------------

def _cli(*args):
    from mhr_cli.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_cli_fit_writes_a_parameter_file(tmp_path, reference_dir, lod6_model, sam3d_lod6):
    from mhr_cli.params import load_params

    target = sam3d_lod6["img_subj01"][0]
    np.savez(tmp_path / "t.npz", vertices=target[None].astype(np.float32))
    for out in ("fit.npz", "fit.json"):
        r = _cli("fit", "--vertices", tmp_path / "t.npz", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / out)
        assert r.exit_code == 0, r.output
        assert "vertex error mean" in r.output
        p = load_params(tmp_path / out, lod6_model)
        assert p.pose.shape == (1, 204) and p.identity.shape == (1, 45) and p.expression.shape == (1, 72)
    first = (tmp_path / "fit.npz").read_bytes()
    r = _cli("fit", "--vertices", tmp_path / "t.npz", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / "fit.npz")
    assert r.exit_code == 0 and (tmp_path / "fit.npz").read_bytes() == first  # deterministic bytes
    doc = json.loads((tmp_path / "fit.json").read_text())
    assert len(doc["vertex_error_mm"]) == 1 and doc["vertex_error_mm"][0] < 6
    with np.load(tmp_path / "fit.npz") as z:
        assert z["vertex_error_mm"].shape == (1,)
    # the output feeds mhr eval directly
    r = _cli("eval", "--params", tmp_path / "fit.npz", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / "e.npz")
    assert r.exit_code == 0, r.output
    with np.load(tmp_path / "e.npz") as z:
        assert np.linalg.norm(z["vertices"][0] - target, axis=1).mean() * 10 < 6


def test_cli_fit_errors(tmp_path, reference_dir):
    np.save(tmp_path / "wrong.npy", np.zeros((1, 100, 3)))
    r = _cli("fit", "--vertices", tmp_path / "wrong.npy", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / "o.npz")
    assert r.exit_code == FitError.exit_code and "100 vertices per frame" in r.output
    assert not (tmp_path / "o.npz").exists()
    r = _cli("fit", "--vertices", tmp_path / "missing.npy", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / "o.npz")
    assert r.exit_code == FitError.exit_code and "not found" in r.output
    np.save(tmp_path / "ok.npy", np.zeros((595, 3)))
    r = _cli("fit", "--vertices", tmp_path / "ok.npy", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / "o.txt")
    assert r.exit_code != 0 and "unsupported output type" in r.output
    np.save(tmp_path / "w.npy", np.ones(12))
    r = _cli("fit", "--vertices", tmp_path / "ok.npy", "--weights", tmp_path / "w.npy", "--assets", reference_dir,
             "--lod", 6, "-o", tmp_path / "o.npz")
    assert r.exit_code == FitError.exit_code and "12 vertex weights" in r.output
    np.savez(tmp_path / "nokey.npz", a=np.zeros(3), b=np.zeros(3))
    r = _cli("fit", "--vertices", tmp_path / "nokey.npz", "--assets", reference_dir, "--lod", 6, "-o", tmp_path / "o.npz")
    assert r.exit_code == FitError.exit_code and "no 'vertices' array" in r.output


def test_cli_mapping_build(tmp_path, lod6_model):
    import trimesh

    from mhr_cli.formats.mapping import load_mapping as load

    m = lod6_model.mesh
    src = trimesh.Trimesh(m.vertices, m.faces, process=False)
    src.export(tmp_path / "src.obj")
    sub_v, sub_f = trimesh.remesh.subdivide(m.vertices, m.faces)
    np.savez(tmp_path / "dst.npz", vertices=sub_v, faces=sub_f)
    r = _cli("mapping", "build", tmp_path / "src.obj", tmp_path / "dst.npz", "-o", tmp_path / "map.npz")
    assert r.exit_code == 0, r.output
    assert "distance to the source surface" in r.output and "0 vertex(es) farther" in r.output
    mp = load(tmp_path / "map.npz")
    assert mp.num_targets == len(sub_v)
    assert np.abs(mp.apply(m.faces, m.vertices) - sub_v).max() < 1e-4
    r = _cli("mapping", "build", tmp_path / "dst.npz", tmp_path / "nope.obj", "-o", tmp_path / "m2.npz")
    assert r.exit_code != 0 and "not found" in r.output and not (tmp_path / "m2.npz").exists()
    np.savez(tmp_path / "nofaces.npz", vertices=sub_v)
    r = _cli("mapping", "build", tmp_path / "nofaces.npz", tmp_path / "dst.npz", "-o", tmp_path / "m3.npz")
    assert r.exit_code != 0 and "needs triangle faces" in r.output


def test_dense_meshes_fit_on_a_vertex_sample(lod6_model, sam3d_lod6):
    target, joints, _ = sam3d_lod6["img_subj01"]
    fitter = Fitter(lod6_model, FitOptions(max_fit_vertices=300))
    assert fitter.rig.V == 300 and fitter.full.V == 595
    res = fitter.fit_sequence(target[None])
    fitted = lod6_model.evaluate(res.identity, res.pose, res.expression)
    assert np.linalg.norm(fitted.joints[0] - joints, axis=1).mean() <= 1.0
    assert res.vertex_error_mm[0] < 7.0  # measured on all 595 vertices (true parameters: 5.4)


def test_pose_correctives_are_included(lod6_model):
    """A model with (synthetic) pose correctives: the fit accounts for them; errors are what mhr eval gives."""
    import copy

    import scipy.sparse as sp

    from mhr_cli.correctives import Correctives

    J, V, H = lod6_model.skeleton.num_joints, lod6_model.mesh.num_vertices, 48
    first = sp.random(H, 6 * (J - 2), density=0.02, random_state=1, format="csr", dtype=np.float32) * 4
    second = sp.random(H, 3 * V, density=0.3, random_state=2, format="csr", dtype=np.float32)
    second.data = (second.data - 0.5) * 0.4  # offsets of a few mm, like MHR's
    model = copy.copy(lod6_model)
    model.__dict__.pop("_plan", None)
    model.correctives = Correctives(first.tocsr(), second.tocsr())
    rig = Rig(model)
    x = _plausible(rig, 9)
    target = model.evaluate(x[rig.P:rig.P + rig.NI], x[:rig.P], x[rig.P + rig.NI:]).vertices[0].astype(np.float64)
    plain = model.evaluate(x[rig.P:rig.P + rig.NI], x[:rig.P], x[rig.P + rig.NI:], correctives=False).vertices[0]
    assert np.linalg.norm(target - plain, axis=1).mean() > 0.3  # the correctives matter (> 3 mm)
    res = fit_vertices(model, target)
    without = fit_vertices(model, target, options=FitOptions(correctives=False))
    assert res.vertex_error_mm[0] < 1.0 and without.vertex_error_mm[0] > 3 * res.vertex_error_mm[0]
    got = model.evaluate(res.identity, res.pose, res.expression).vertices[0]
    assert np.isclose(np.linalg.norm(got - target, axis=1).mean() * 10, res.vertex_error_mm[0], atol=0.01)


def test_normal_equations_do_not_depend_on_the_order_of_variables(lod6_model):
    rig = Rig(lod6_model)
    x = _random_x(rig, 12, scale=1.0)  # far outside some limits
    prob = Problem(rig, rig.forward(_random_x(rig, 13))["verts"], None, FitOptions())
    c = rig.forward(x)
    free = np.arange(rig.N)
    perm = np.random.default_rng(0).permutation(rig.N)
    H, g = prob.normal_equations(c, free)
    Hp, gp = prob.normal_equations(c, free[perm])
    tol = 1e-10 * np.abs(H).max()
    assert np.abs(Hp - H[np.ix_(perm, perm)]).max() < tol and np.abs(gp - g[perm]).max() < 1e-10 * np.abs(g).max()


def test_cli_fit_with_mhr_lod1_masks(tmp_path, reference_dir, sam3d_lod6):
    """MHR's head/hand/body masks are given for LOD1; fitting LOD6 transfers them through lod_mappings."""
    np.save(tmp_path / "t.npy", sam3d_lod6["img_subj00"][0][None])
    mask = reference_dir / "smpl_mappings" / "head_hand_mask.npz"
    r = _cli("fit", "--vertices", tmp_path / "t.npy", "--assets", reference_dir, "--lod", 6, "--weights", mask,
             "--weights-key", "body_mask", "-o", tmp_path / "o.npz")
    assert r.exit_code == 0, r.output
    with np.load(tmp_path / "o.npz") as z:
        assert z["vertex_error_mm"][0] < 12  # over the body (where the LOD6 surface departs most from LOD1)
    r = _cli("fit", "--vertices", tmp_path / "t.npy", "--assets", reference_dir, "--lod", 6, "--weights", mask,
             "--weights-key", "nope", "-o", tmp_path / "o2.npz")
    assert r.exit_code == FitError.exit_code and "no 'nope' array" in r.output


def test_single_blas_thread_restores_the_pool():
    from mhr_cli.threads import _openblas_handles, single_blas_thread

    handles = _openblas_handles()
    assert handles  # numpy's and scipy's wheels bundle OpenBLAS
    before = [get() for get, _ in handles]
    with single_blas_thread():
        assert all(get() == 1 for get, _ in handles)
    assert [get() for get, _ in handles] == before


def test_cli_fit_reads_its_own_obj_and_ply_exports(tmp_path, default_model):
    """`mhr export` OBJ/PLY keep MHR's vertices, so `mhr fit` fits them back (LOD1, the embedded model)."""
    from tests.distributed_helpers import write_params_json

    src = write_params_json(default_model, tmp_path / "p.json", frames=2, seed=7)
    truth = default_model.evaluate(*(np.asarray(json.loads(src.read_text())[k]) for k in
                                     ("identity", "pose", "expression"))).vertices
    for kind in ("obj", "ply"):
        (tmp_path / kind).mkdir()
        r = _cli("export", "--params", src, "--format", kind, "-o", tmp_path / kind / f"a.{kind}")
        assert r.exit_code == 0, r.output
        files = sorted((tmp_path / kind).glob(f"a_*.{kind}"))
        assert len(files) == 2
        r = _cli("fit", "--vertices", files[1], "-o", tmp_path / f"{kind}.json")
        assert r.exit_code == 0, r.output
        doc = json.loads((tmp_path / f"{kind}.json").read_text())
        assert doc["vertex_error_mm"][0] < 1.0, doc["vertex_error_mm"]
        r = _cli("eval", "--params", tmp_path / f"{kind}.json", "-o", tmp_path / f"{kind}_e.npz")
        assert r.exit_code == 0 and "[Limits]" not in r.output, r.output   # the fit is within the limits' tolerance
        with np.load(tmp_path / f"{kind}_e.npz") as z:
            assert np.linalg.norm(z["vertices"][0] - truth[1], axis=1).mean() * 10 < 1.0
    (tmp_path / "fits").mkdir()   # a folder of OBJ frames (and their .mtl): one job per frame
    r = _cli("fit", "--vertices", tmp_path / "obj", "-o", tmp_path / "fits")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "fits").iterdir()) == ["a_0000.npz", "a_0001.npz"]


def test_cli_fit_mesh_target_errors(tmp_path, default_model):
    from mhr_cli.formats.meshdata import split_uv_seams

    m = default_model.mesh
    topo = split_uv_seams(m.faces, m.num_vertices, m.uvs, m.uv_faces)   # what exports used to write
    v = topo.expand(m.vertices)
    (tmp_path / "split.obj").write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v)
                                        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in topo.faces))
    r = _cli("fit", "--vertices", tmp_path / "split.obj", "-o", tmp_path / "o.json")
    assert r.exit_code == FitError.exit_code and f"have {len(v)} vertices per frame" in r.output
    assert "split on UV seams" in r.output and len(r.output.strip().splitlines()) == 1
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\nend_header\n")
    r = _cli("fit", "--vertices", tmp_path / "bad.ply", "-o", tmp_path / "o.json")
    assert r.exit_code == FitError.exit_code and "bad.ply" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    (tmp_path / "nan.obj").write_text("v 0 nan 0\n")
    r = _cli("fit", "--vertices", tmp_path / "nan.obj", "-o", tmp_path / "o.json")
    assert r.exit_code == FitError.exit_code and "not finite" in r.output, r.output
    r = _cli("fit", "--vertices", tmp_path / "x.stl", "-o", tmp_path / "o.json")
    assert r.exit_code == FitError.exit_code
    assert not (tmp_path / "o.json").exists()
def test_cli_fit_sequence_of_unrelated_targets_is_never_worse_than_each_frame_alone(tmp_path):
    """``mhr fit`` on an (F, V, 3) target whose frames are unrelated poses: every frame's error within
    2 % of fitting that frame alone (a warm start from an unrelated pose is detected and restarted cold)."""
    from mhr_cli.assets import load_model
    from mhr_cli.formats.mapping import build_mapping
    from mhr_cli.smpl.body import SmplParams
    from mhr_cli.smpl.convert import smpl_meshes
    from mhr_cli.smpl.model_file import model_from_arrays
    from tests.smpl_synth import smplx_arrays_from_mhr, unrelated_smplx_poses

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(None, lod=6)
    arrays = smplx_arrays_from_mhr(model, model.mesh.vertices, model.faces)
    smplx = model_from_arrays(arrays, "synthetic SMPL-X")
    mapping = build_mapping(arrays["v_template"] * 100, arrays["f"], model.mesh.vertices)[0]
    poses = unrelated_smplx_poses(4, seed=1)
    meshes = smpl_meshes(smplx, SmplParams(np.zeros((1, 10)), poses, np.zeros((4, 3)))) * 100
    targets = mapping.apply(arrays["f"].astype(np.int64), meshes)
    np.save(tmp_path / "seq.npy", targets)
    r = _cli("fit", "--vertices", tmp_path / "seq.npy", "--lod", 6, "-o", tmp_path / "fit.npz")
    assert r.exit_code == 0, r.output
    with np.load(tmp_path / "fit.npz") as z:
        seq = z["vertex_error_mm"]
    alone = np.array([fit_vertices(model, t).vertex_error_mm[0] for t in targets])
    assert np.all(seq <= 1.02 * alone), (seq, alone)
