"""USD export, proven by UsdSkel's own skinning and OpenUSD's validators.

Every exported file is opened with ``pxr`` and its points are recomputed from the file alone
(``UsdSkel.Cache`` + ``BlendShapeQuery`` + ``SkinningQuery``, and ``UsdSkel.BakeSkinning`` for
animations), then compared with ``Model.evaluate`` within 1e-2 cm.
"""
from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdValidation  # noqa: E402

from mhr_cli.formats.usd import quantise_scales, write_usd  # noqa: E402
from mhr_cli.errors import InvalidOutput, InvalidParameters  # noqa: E402
from mhr_cli.model import LodMesh, Model  # noqa: E402
from mhr_cli.params import Params  # noqa: E402
from mhr_cli.correctives import Correctives  # noqa: E402
from tests.export_helpers import coefficients, rig, sub_lod  # noqa: E402

TOL_CM = 1e-2
EXTS = ("usda", "usdc", "usdz")


# -- reading back through UsdSkel -----------------------------------------------------------

def skinned_points(stage: Usd.Stage, mesh_path: str, time: float) -> np.ndarray:
    """Blend shapes then LBS, both computed by UsdSkel from the stage's own data."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root.Find(stage.GetPrimAtPath(mesh_path))
    assert root, f"{mesh_path} is not under a SkelRoot"
    cache.Populate(root, Usd.PrimDefaultPredicate)
    prim = stage.GetPrimAtPath(mesh_path)
    skinning = cache.GetSkinningQuery(prim)
    assert skinning and skinning.HasJointInfluences(), f"{mesh_path} has no skinning"
    skel = cache.GetSkelQuery(UsdSkel.BindingAPI(prim).GetInheritedSkeleton())
    tc = Usd.TimeCode(time)
    points = UsdGeom.Mesh(prim).GetPointsAttr().Get(tc)
    if skinning.HasBlendShapes():
        weights = skel.GetAnimQuery().ComputeBlendShapeWeights(tc)
        weights = skinning.GetBlendShapeMapper().Remap(weights)
        shapes = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
        sub, bs, subi = shapes.ComputeSubShapeWeights(weights)
        assert shapes.ComputeDeformedPoints(sub, bs, subi, shapes.ComputeBlendShapePointIndices(),
                                            shapes.ComputeSubShapePointOffsets(), points)
    assert skinning.ComputeSkinnedPoints(skel.ComputeSkinningTransforms(tc), points, tc)
    return np.array(points, dtype=np.float64)


def baked_points(path: Path, mesh_path: str, frames: int) -> np.ndarray:
    """``UsdSkel.BakeSkinning`` on an in-memory copy: the points UsdSkel itself bakes per frame.

    The copy is the flattened stage (its own root layer, with the file's time metadata): baking into
    a session layer makes UsdSkel step time by that layer's default 24 fps instead of the file's.
    """
    stage = Usd.Stage.Open(Usd.Stage.Open(str(path)).Flatten())
    assert UsdSkel.BakeSkinning(UsdSkel.Root(stage.GetPrimAtPath("/MHR")), Gf.Interval(0, frames - 1))
    pts = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path)).GetPointsAttr()
    return np.stack([np.array(pts.Get(Usd.TimeCode(f)), dtype=np.float64) for f in range(frames)])


def validation_issues(path: Path, variant: str | None = None) -> list[str]:
    """Every issue that all of OpenUSD's registered validators report on the file."""
    stage = Usd.Stage.Open(str(path))
    if variant is not None:
        stage.GetPrimAtPath("/MHR").GetVariantSets().GetVariantSet("lod").SetVariantSelection(variant)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    plugins = {v.GetMetadata().name.split(":")[0] for v in validators}
    assert {"usdSkelValidators", "usdGeomValidators", "usdShadeValidators", "usdUtilsValidators"} <= plugins
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetType().displayName}: {e.GetName()}: {e.GetMessage()}" for e in errors]


def reference(model: Model, params: Params, correctives: bool | None = None) -> np.ndarray:
    """``Model.evaluate``; correctives by default as the writer's defaults treat them (baked for one pose)."""
    if correctives is None:
        correctives = params.num_frames == 1
    return model.evaluate(params.identity, params.pose, params.expression, correctives=correctives).vertices


def assert_close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    err = np.abs(np.asarray(got, np.float64) - np.asarray(want, np.float64)).max()
    assert err < TOL_CM, f"{what}: UsdSkel points differ from Model.evaluate by {err:.3g} cm"


# -- parameters and models --------------------------------------------------------------

def sam3d_params(out: dict[str, np.ndarray]) -> Params:
    return Params(out["shape_params"][None].astype(np.float64), out["mhr_model_params"][None].astype(np.float64),
                  out["expr_params"][None].astype(np.float64))


def animation(model: Model, target: Params, frames: int = 4, seed: int = 0) -> Params:
    """Rest → the target pose over ``frames``, with expression weights that change every frame."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, frames)[:, None]
    expr = rng.uniform(0.0, 0.8, (frames, model.mesh.expression_shapes.shape[0]))
    return Params(target.identity, target.pose * s, expr, fps=24.0)


@pytest.fixture(scope="session")
def corrective_model(lod6_model: Model, reference_dir: Path) -> Model:
    """LOD6 with the real first corrective layer and a synthetic, local second layer.

    The shared data has no ``corrective_blendshapes_lod6.npz``; the second layer's values do not
    matter for the writer (it copies them), only that they are sparse, local and non-zero.
    """
    with np.load(reference_dir / "corrective_activation.npz") as z:
        rows, cols = z["0.sparse_indices"]
        first = sp.csr_matrix((z["0.sparse_weight"].astype(np.float32), (rows, cols)),
                              shape=z["posedirs_sparse_mask"].shape)
    H, V = first.shape[0], lod6_model.mesh.num_vertices
    rng = np.random.default_rng(7)
    per = 12
    r = np.repeat(np.arange(H), per * 3)
    verts = rng.integers(0, V, (H, per))
    c = (3 * verts[..., None] + np.arange(3)).reshape(-1)
    second = sp.csr_matrix((rng.normal(0, 0.3, r.size).astype(np.float32), (r, c)), shape=(H, 3 * V))
    second.sum_duplicates()
    m = lod6_model
    return Model(m.definition, m.skeleton, m.mesh, m.bind_world, Correctives(first, second), m.sources, m.notes)


@pytest.fixture(params=["lod6_model", "default_model"])
def any_model(request: pytest.FixtureRequest) -> Model:
    """The real LOD6 now; the embedded default model (LOD1) once it lands."""
    return request.getfixturevalue(request.param)


def write(tmp_path: Path, name: str, models: dict[int, Model], params: Params, **opts) -> Path:
    path = tmp_path / name
    assert write_usd(path, rig(models, params, **opts)) == [path]
    assert path.is_file()
    return path


def neutral(model: Model) -> Params:
    return Params(np.zeros((1, 45)), np.zeros((1, model.num_parameters)), np.zeros((1, 72)))


# -- round trips ------------------------------------------------------------------------------

@pytest.mark.parametrize("ext", EXTS)
def test_rest_round_trip_and_stage_metadata(tmp_path: Path, any_model: Model, ext: str) -> None:
    params = neutral(any_model)
    path = write(tmp_path, f"rest.{ext}", {any_model.lod: any_model}, params, fps=25.0)
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetTimeCodesPerSecond() == 25.0 and stage.GetFramesPerSecond() == 25.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 0.0)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/MHR")
    assert stage.GetDefaultPrim().IsA(UsdSkel.Root)
    for t in (Usd.TimeCode.Default().GetValue(), 0.0):
        assert_close(skinned_points(stage, "/MHR/Body", t), reference(any_model, params)[0], f"{ext} rest")


def test_posed_single_frame_with_live_identity_and_expression(tmp_path: Path, lod6_model: Model,
                                                              sam3d_outputs: dict) -> None:
    for name, out in sam3d_outputs.items():
        params = sam3d_params(out)
        params.expression = np.random.default_rng(1).uniform(0, 1, (1, 72))
        path = write(tmp_path, f"{name}.usdc", {6: lod6_model}, params)
        stage = Usd.Stage.Open(str(path))
        anim = UsdSkel.Animation(stage.GetPrimAtPath("/MHR/Skeleton/Animation"))
        w = np.array(anim.GetBlendShapeWeightsAttr().Get(0))
        assert w.min() >= 0.0 and w.max() <= 1.0  # --morph-range unit (the default)
        morphs = json.loads(stage.GetDefaultPrim().GetCustomDataByKey("mhr")["morphs"]["lod6"])
        got = coefficients(w, morphs)
        names = lod6_model.mesh.identity_names + lod6_model.mesh.expression_sources
        np.testing.assert_allclose([got[n] for n in names], np.concatenate([params.identity[0], params.expression[0]]),
                                   atol=1e-6)
        assert_close(skinned_points(stage, "/MHR/Body", 0), reference(lod6_model, params)[0], name)


def test_animation_every_time_code(tmp_path: Path, any_model: Model, sam3d_outputs: dict) -> None:
    params = animation(any_model, sam3d_params(sam3d_outputs["img_subj00"]), frames=4)
    path = write(tmp_path, "anim.usda", {any_model.lod: any_model}, params, fps=24.0)
    stage = Usd.Stage.Open(str(path))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 3.0)
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/MHR/Skeleton/Animation"))
    assert anim.GetRotationsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
    want = reference(any_model, params)
    got = np.stack([skinned_points(stage, "/MHR/Body", f) for f in range(4)])
    for f in range(4):
        assert_close(got[f], want[f], f"frame {f}")
    assert np.abs(want[3] - want[0]).max() > 10  # the frames really differ
    assert_close(baked_points(path, "/MHR/Body", 4), want, "UsdSkel.BakeSkinning")


def test_metres(tmp_path: Path, any_model: Model, sam3d_outputs: dict) -> None:
    """``--units m``: metersPerUnit 1 and every length in metres; UsdSkel skins it to mhr eval / 100."""
    params = animation(any_model, sam3d_params(sam3d_outputs["img_subj00"]), frames=3)
    path = write(tmp_path, "anim_m.usdc", {any_model.lod: any_model}, params, fps=24.0, units="m")
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetPrimAtPath("/MHR").GetCustomDataByKey("mhr")["units"] == "m"
    want = reference(any_model, params) / 100.0
    for f in range(3):
        assert_close(skinned_points(stage, "/MHR/Body", f) * 100.0, want[f] * 100.0, f"frame {f}")
    assert_close(baked_points(path, "/MHR/Body", 3) * 100.0, want * 100.0, "UsdSkel.BakeSkinning")
    assert validation_issues(path) == []


def test_varying_identity_is_animated_too(tmp_path: Path, lod6_model: Model) -> None:
    rng = np.random.default_rng(3)
    params = Params(rng.normal(0, 1, (3, 45)), np.zeros((3, 204)), rng.uniform(0, 1, (3, 72)))
    path = write(tmp_path, "ident.usdc", {6: lod6_model}, params)
    want = reference(lod6_model, params)
    assert_close(baked_points(path, "/MHR/Body", 3), want, "varying identity")


def test_bake_identity(tmp_path: Path, any_model: Model, sam3d_outputs: dict) -> None:
    """Identity + skeleton scale baked: points carry the identity, restTransforms the scales, the bind
    stays the zero-parameter bind, and only the expressions remain as blendshapes."""
    params = animation(any_model, sam3d_params(sam3d_outputs["img_subj01"]), frames=3)
    mask = any_model.definition.scale_mask()
    params.pose[:, mask] = sam3d_outputs["img_subj01"]["mhr_model_params"][mask]  # constant scales
    path = write(tmp_path, "avatar.usdz", {any_model.lod: any_model}, params, bake_identity=True)
    stage = Usd.Stage.Open(str(path))
    mesh = stage.GetPrimAtPath("/MHR/Body")
    shapes = list(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get())
    assert shapes == list(any_model.mesh.expression_names)
    pts = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    np.testing.assert_allclose(pts, any_model.rest_shape(params.identity[0]), atol=1e-4)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/MHR/Skeleton"))
    bind = np.array(skel.GetBindTransformsAttr().Get())
    np.testing.assert_allclose(np.swapaxes(bind, 1, 2), any_model.bind_world, atol=1e-9)
    rest = np.swapaxes(np.array(skel.GetRestTransformsAttr().Get()), 1, 2)
    scales = np.linalg.norm(rest[:, :3, 0], axis=1)
    from mhr_cli.evaluate import joint_tracks, scale_only
    want_s = joint_tracks(any_model.skeleton, any_model.joint_parameters(scale_only(any_model, params.pose[:1]))).scale[0]
    np.testing.assert_allclose(scales, want_s, atol=1e-9)
    assert np.ptp(scales) > 0.05  # the personalised skeleton is really scaled
    meta = stage.GetDefaultPrim().GetCustomDataByKey("mhr")
    assert meta["bakeIdentity"] and len(meta["bakedIdentity"]) == 45 and len(meta["bakedScaleParameters"]) == 68
    want = reference(any_model, params)
    for f in range(3):
        assert_close(skinned_points(stage, "/MHR/Body", f), want[f], f"bake-identity frame {f}")


def test_bake_identity_needs_one_identity(tmp_path: Path, lod6_model: Model) -> None:
    params = Params(np.random.default_rng(0).normal(size=(2, 45)), np.zeros((2, 204)), np.zeros((1, 72)))
    with pytest.raises(InvalidParameters, match="identity"):
        write_usd(tmp_path / "x.usda", rig({6: lod6_model}, params, bake_identity=True))
    pose = np.zeros((2, 204))
    pose[1, lod6_model.definition.scale_mask()] = 0.1
    with pytest.raises(InvalidParameters, match="skeleton-scale"):
        write_usd(tmp_path / "x.usda", rig({6: lod6_model}, Params(np.zeros((1, 45)), pose, np.zeros((1, 72))),
                                                 bake_identity=True))
    assert not list(tmp_path.iterdir())


# -- correctives ---------------------------------------------------------------------------------

def test_single_pose_correctives_baked_into_points(tmp_path: Path, corrective_model: Model, sam3d_outputs: dict) -> None:
    params = sam3d_params(sam3d_outputs["img_subj00"])
    with_c, without = reference(corrective_model, params, True)[0], reference(corrective_model, params, False)[0]
    assert np.abs(with_c - without).max() > 0.1  # the correctives matter in this pose
    path = write(tmp_path, "c.usdc", {6: corrective_model}, params)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetCustomDataByKey("mhr")["correctives"] == "baked"
    assert len(UsdSkel.BindingAPI(stage.GetPrimAtPath("/MHR/Body")).GetBlendShapesAttr().Get()) == 117
    assert_close(skinned_points(stage, "/MHR/Body", 0), with_c, "baked correctives")


def test_animation_correctives_as_blendshapes(tmp_path: Path, corrective_model: Model, sam3d_outputs: dict) -> None:
    params = animation(corrective_model, sam3d_params(sam3d_outputs["img_subj00"]), frames=4)
    path = write(tmp_path, "c.usdc", {6: corrective_model}, params, bake_correctives=True)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetCustomDataByKey("mhr")["correctives"] == "blendshapes"
    names = list(UsdSkel.BindingAPI(stage.GetPrimAtPath("/MHR/Body")).GetBlendShapesAttr().Get())
    from mhr_cli.correctives import pose_features
    h = corrective_model.correctives.hidden(pose_features(corrective_model.joint_parameters(params.pose)))
    active = np.flatnonzero(h.max(0) > 0)
    morphs = json.loads(stage.GetDefaultPrim().GetCustomDataByKey("mhr")["morphs"]["lod6"])
    sources = list(dict.fromkeys(m["source"] for m in morphs if m["kind"] == "corrective"))
    assert sources == [f"corrective_{k:04d}" for k in active] and 0 < len(active) < h.shape[1]
    assert len(names) == len(morphs)
    want = reference(corrective_model, params, True)
    assert np.abs(want - reference(corrective_model, params, False)).max() > 0.1
    got = baked_points(path, "/MHR/Body", 4)
    assert_close(got, want, "corrective blendshapes")


def test_animation_correctives_dropped_without_bake(tmp_path: Path, corrective_model: Model, sam3d_outputs: dict) -> None:
    params = animation(corrective_model, sam3d_params(sam3d_outputs["img_subj00"]), frames=3)
    with pytest.warns(UserWarning, match="bake-correctives"):
        path = write(tmp_path, "c.usda", {6: corrective_model}, params)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetCustomDataByKey("mhr")["correctives"] == "dropped"
    assert len(UsdSkel.BindingAPI(stage.GetPrimAtPath("/MHR/Body")).GetBlendShapesAttr().Get()) == 117
    assert_close(baked_points(path, "/MHR/Body", 3), reference(corrective_model, params, False), "dropped")
    path = write(tmp_path, "off.usda", {6: corrective_model}, params.frame(2), correctives=False)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetCustomDataByKey("mhr")["correctives"] == "none"
    assert_close(skinned_points(stage, "/MHR/Body", 0), reference(corrective_model, params.frame(2), False)[0], "off")


# -- LODs ------------------------------------------------------------------------------------------

def lod_models(model: Model) -> dict[int, Model]:
    """Real LODs of the default model when it is the one given, else stand-ins cut from LOD6."""
    if model.lod == 6:
        return {4: sub_lod(model, 4, 1), 5: sub_lod(model, 5, 2), 6: model}
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {n: model if n == model.lod else load_model(None, lod=n) for n in (1, 4, 6)}


@pytest.mark.parametrize("ext", EXTS)
def test_lod_variant_set_every_variant(tmp_path: Path, any_model: Model, sam3d_outputs: dict, ext: str) -> None:
    models = lod_models(any_model)
    lods = sorted(models)
    params = animation(any_model, sam3d_params(sam3d_outputs["img_subj01"]), frames=2)
    path = write(tmp_path, f"lods.{ext}", models, params)
    stage = Usd.Stage.Open(str(path))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("lod")
    assert sorted(vset.GetVariantNames()) == sorted([f"lod{n}" for n in lods] + ["all"])
    assert vset.GetVariantSelection() == f"lod{lods[0]}"
    body = stage.GetPrimAtPath("/MHR/Body")
    from pxr import UsdLod
    assert body.HasAPI(UsdLod.RootAPI)
    assert [c.GetName() for c in body.GetAllChildren()] == [f"lod{n}" for n in lods]
    refs = {n: reference(m, params) for n, m in models.items()}
    for variant in vset.GetVariantNames():
        vset.SetVariantSelection(variant)
        active = [n for n in lods if stage.GetPrimAtPath(f"/MHR/Body/lod{n}").IsActive()]
        assert active == (lods if variant == "all" else [int(variant[3:])])
        index = UsdLod.RootAPI(body).GetLodDefaultIndexAttr().Get()
        assert index == (0 if variant == "all" else lods.index(int(variant[3:])))
        for n in active:
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/MHR/Body/lod{n}"))
            assert len(mesh.GetPointsAttr().Get()) == models[n].mesh.num_vertices
            for f in range(2):
                assert_close(skinned_points(stage, f"/MHR/Body/lod{n}", f), refs[n][f], f"{variant}/lod{n} frame {f}")


# -- file contents -----------------------------------------------------------------------------

def test_prims_skeleton_and_metadata(tmp_path: Path, lod6_model: Model) -> None:
    params = neutral(lod6_model)
    extras = {"job": "ci-42", "params": "x.json", "frames": [0, 1]}
    path = write(tmp_path, "m.usda", {6: lod6_model}, params, provenance=extras)
    stage = Usd.Stage.Open(str(path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/MHR/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    names = lod6_model.skeleton.names
    assert len(joints) == 127 and list(skel.GetJointNamesAttr().Get()) == names
    topo = UsdSkel.Topology(joints)
    assert list(topo.GetParentIndices()) == list(lod6_model.skeleton.parents)
    assert all(j.split("/")[-1] == n for j, n in zip(joints, names))
    rest = np.swapaxes(np.array(skel.GetRestTransformsAttr().Get()), 1, 2)
    bind = np.swapaxes(np.array(skel.GetBindTransformsAttr().Get()), 1, 2)
    # rest (local) transforms concatenated along the hierarchy give the bind (world) transforms
    world = np.array(UsdSkel.ConcatJointTransforms(topo, skel.GetRestTransformsAttr().Get()))
    np.testing.assert_allclose(np.swapaxes(world, 1, 2), bind, atol=1e-6)
    np.testing.assert_allclose(bind, lod6_model.bind_world, atol=1e-9)
    assert rest.shape == (127, 4, 4)
    meta = stage.GetDefaultPrim().GetCustomDataByKey("mhr")
    assert list(meta["jointNames"]) == names and list(meta["parameterNames"]) == lod6_model.parameter_names
    assert meta["sources"]["fbx"]["file"] == "lod6.fbx" and len(meta["sources"]["fbx"]["sha256"]) == 64
    assert meta["extras"]["job"] == "ci-42" and list(meta["extras"]["frames"]) == [0, 1]
    mesh = stage.GetPrimAtPath("/MHR/Body")
    binding = UsdSkel.BindingAPI(mesh)
    assert binding.GetJointIndicesPrimvar().GetElementSize() == 4
    assert binding.GetJointWeightsPrimvar().GetInterpolation() == UsdGeom.Tokens.vertex
    assert binding.GetGeomBindTransformAttr().Get() == Gf.Matrix4d(1)
    assert UsdGeom.Mesh(mesh).GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    for name, field in zip(lod6_model.mesh.identity_names[:3], lod6_model.mesh.identity_shapes[:3]):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(f"/MHR/Body/{name}"))
        idx = np.array(bs.GetPointIndicesAttr().Get())
        assert 0 < len(idx) < lod6_model.mesh.num_vertices  # sparse
        dense = np.zeros_like(field)
        dense[idx] = np.array(bs.GetOffsetsAttr().Get())
        np.testing.assert_array_equal(dense, field)


def test_uvs_are_face_varying_and_unflipped(tmp_path: Path, lod6_model: Model) -> None:
    path = write(tmp_path, "uv.usdc", {6: lod6_model}, neutral(lod6_model))
    stage = Usd.Stage.Open(str(path))
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/MHR/Body")).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert st.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
    np.testing.assert_array_equal(np.array(st.Get()), lod6_model.mesh.uvs)  # USD st is v-up like FBX
    np.testing.assert_array_equal(np.array(st.GetIndices()), lod6_model.mesh.uv_faces.ravel())


def test_eight_influences(tmp_path: Path, lod6_model: Model, sam3d_outputs: dict) -> None:
    """LOD0 skins with up to 8 joints: elementSize 8, and UsdSkel agrees."""
    m = lod6_model.mesh
    rng = np.random.default_rng(5)
    extra = rng.integers(2, 127, (m.num_vertices, 4)).astype(np.int32)
    w = np.concatenate([m.skin_weights * 0.8, np.full((m.num_vertices, 4), 0.05, np.float32)], axis=1)
    mesh = LodMesh(0, m.vertices, m.faces, np.concatenate([m.skin_indices, extra], 1), (w / w.sum(1, keepdims=True)).astype(np.float32),
                   m.identity_shapes, m.expression_shapes, m.identity_names, m.expression_names, m.uvs, m.uv_faces)
    model = Model(lod6_model.definition, lod6_model.skeleton, mesh, lod6_model.bind_world, None)
    params = sam3d_params(sam3d_outputs["img_subj00"])
    path = write(tmp_path, "k8.usda", {0: model}, params)
    stage = Usd.Stage.Open(str(path))
    assert UsdSkel.BindingAPI(stage.GetPrimAtPath("/MHR/Body")).GetJointIndicesPrimvar().GetElementSize() == 8
    assert_close(skinned_points(stage, "/MHR/Body", 0), reference(model, params)[0], "8 influences")


def test_half_float_scales_keep_joints_exact() -> None:
    """UsdSkel scales are half floats; joint positions must still be exact, world scale within half rounding."""
    rng = np.random.default_rng(0)
    J, F = 40, 3
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    t = rng.normal(0, 10, (F, J, 3))
    s = 2.0 ** rng.uniform(-0.2, 0.2, (F, J))
    half, t2 = quantise_scales(parents, t, s)
    assert half.dtype == np.float16

    def world(tt: np.ndarray, ss: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, sc = np.zeros((F, J, 3)), np.zeros((F, J))
        for j, p in enumerate(parents):
            pos[:, j] = tt[:, j] if p < 0 else pos[:, p] + sc[:, p, None] * tt[:, j]
            sc[:, j] = ss[:, j] if p < 0 else sc[:, p] * ss[:, j]
        return pos, sc

    p_exact, s_exact = world(t, s)
    p_q, s_q = world(t2, half.astype(np.float64))
    np.testing.assert_allclose(p_q, p_exact, atol=1e-9)
    assert np.abs(s_q / s_exact - 1).max() <= 2.0 ** -11
    naive = world(t, s.astype(np.float16).astype(np.float64))[0]
    assert np.abs(naive - p_exact).max() > 1e-3  # what the compensation avoids


# -- validation, determinism, atomicity -------------------------------------------------------

def test_all_registered_validators_report_nothing(tmp_path: Path, any_model: Model, corrective_model: Model,
                                                  sam3d_outputs: dict) -> None:
    params = animation(any_model, sam3d_params(sam3d_outputs["img_subj00"]), frames=3)
    files = [(write(tmp_path, f"v.{e}", {any_model.lod: any_model}, params), None) for e in EXTS]
    files += [(write(tmp_path, f"avatar.{e}", {any_model.lod: any_model}, params.frame(1), bake_identity=True), None)
              for e in EXTS]
    files.append((write(tmp_path, "corr.usdz", {6: corrective_model}, animation(corrective_model, params, 3),
                        bake_correctives=True), None))
    models = lod_models(any_model)
    for e in EXTS:
        path = write(tmp_path, f"lods.{e}", models, params)
        files += [(path, v) for v in [f"lod{n}" for n in sorted(models)] + ["all"]]
    for path, variant in files:
        assert validation_issues(path, variant) == [], f"{path.name} ({variant or 'default'})"
    from pxr import UsdUtils

    if hasattr(UsdUtils, "ComplianceChecker"):  # removed in OpenUSD 26 (UsdValidation replaces it)
        for path, _ in files:
            checker = UsdUtils.ComplianceChecker(arkit=False, skipARKitRootLayerCheck=False)
            checker.CheckCompliance(str(path))
            assert not checker.GetErrors() and not checker.GetFailedChecks(), path.name


def test_validators_do_catch_broken_files(tmp_path: Path, lod6_model: Model) -> None:
    """Negative controls: the same validators flag a missing upAxis, a missing SkelBindingAPI and a
    misaligned usdz, so an empty report above means something."""
    path = write(tmp_path, "ok.usda", {6: lod6_model}, neutral(lod6_model))
    text = path.read_text()
    (tmp_path / "no_axis.usda").write_text(text.replace('upAxis = "Y"', ""))
    assert any("MissingUpAxisMetadata" in i for i in validation_issues(tmp_path / "no_axis.usda"))
    (tmp_path / "no_api.usda").write_text(text.replace('prepend apiSchemas = ["SkelBindingAPI"]', ""))
    assert any("MissingSkelBindingAPI" in i for i in validation_issues(tmp_path / "no_api.usda"))
    inner = write(tmp_path, "inner.usdc", {6: lod6_model}, neutral(lod6_model))
    bad_z = tmp_path / "bad.usdz"
    with zipfile.ZipFile(bad_z, "w", compression=zipfile.ZIP_STORED) as zf:
        zf.write(inner, "inner.usdc")  # data at offset 40: not on the 64-byte boundary usdz requires
    assert any("ByteMisalignment" in i for i in validation_issues(bad_z))


def test_same_inputs_same_bytes(tmp_path: Path, lod6_model: Model, sam3d_outputs: dict) -> None:
    params = animation(lod6_model, sam3d_params(sam3d_outputs["img_subj00"]), frames=3)
    models = {5: sub_lod(lod6_model, 5, 2), 6: lod6_model}
    for ext in EXTS:
        (tmp_path / "a").mkdir(exist_ok=True)
        (tmp_path / "b").mkdir(exist_ok=True)
        a = write(tmp_path / "a", f"x.{ext}", models, params)
        b = write(tmp_path / "b", f"x.{ext}", models, params)
        assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest(), ext
    with zipfile.ZipFile(tmp_path / "a" / "x.usdz") as zf:
        infos = zf.infolist()
        assert [i.filename for i in infos] == ["x.usdc"]
        assert all(i.date_time == (1980, 1, 1, 0, 0, 0) and i.compress_type == zipfile.ZIP_STORED for i in infos)
    assert b"Generated" not in (tmp_path / "a" / "x.usda").read_bytes()  # no doc/timestamp line from USD


def test_failed_write_leaves_nothing(tmp_path: Path, lod6_model: Model, monkeypatch: pytest.MonkeyPatch) -> None:
    import mhr_cli.formats.usd as usd

    params = neutral(lod6_model)
    old = tmp_path / "keep.usdz"
    old.write_bytes(b"previous version")

    def broken(target: Path, files: list) -> None:
        Path(target).write_bytes(b"PK half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(usd, "write_usdz", broken)
    for name in ("keep.usdz", "new.usdz"):
        with pytest.raises(OSError):
            write_usd(tmp_path / name, rig({6: lod6_model}, params))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.usdz"]
    assert old.read_bytes() == b"previous version"

    def fail_build(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(usd, "build_layer", fail_build)
    with pytest.raises(RuntimeError):
        write_usd(tmp_path / "x.usda", rig({6: lod6_model}, params))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.usdz"]


def test_bad_outputs_get_clear_errors(tmp_path: Path, lod6_model: Model) -> None:
    job = rig({6: lod6_model}, neutral(lod6_model))
    with pytest.raises(InvalidOutput, match="must end in"):
        write_usd(tmp_path / "x.usd", job)
    with pytest.raises(InvalidOutput, match="does not exist"):
        write_usd(tmp_path / "missing" / "x.usda", job)
    with pytest.raises(InvalidParameters, match="no model"):
        rig({}, neutral(lod6_model))
    with pytest.raises(InvalidParameters, match="fps"):
        rig({6: lod6_model}, neutral(lod6_model), fps=0.0)
    assert not list(tmp_path.iterdir())
