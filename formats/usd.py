"""USD writer (``.usda``, ``.usdc``, ``.usdz``): MHR as a UsdSkel asset.

Layout (one ``Body`` mesh, or one child mesh per LOD under ``Body`` with a ``lod`` variant set)::

    /MHR                      SkelRoot, default prim, customData["mhr"] = names, sources, options
      Skeleton                joints (paths), jointNames, bindTransforms (world, zero parameters),
                              restTransforms (local), skel:animationSource
        Animation             SkelAnimation: translations / rotations / scales, blendShapeWeights
      Body                    Mesh (single LOD), or Xform + LODRootAPI with Mesh children lod0 …
        <shape>               BlendShape: sparse offsets + pointIndices (identity, expression, corrective)

Units: centimetres (``metersPerUnit`` 0.01), ``upAxis`` Y, time codes = frames at ``job.fps``.
Momentum's local joint transform ``T(offset + t) · Rpre · R(euler) · S`` is exactly UsdSkel's
translate · rotate · scale, so the animation needs no approximation except that UsdSkel stores
scales as half floats; :func:`quantise_scales` rounds them along the hierarchy and compensates the
child translations, so joint positions stay exact (float) and only the per-joint scale of the
skinning matrices carries the half rounding (relative ≤ 2.5e-4 for MHR's scale range).
"""
from __future__ import annotations

import json
import math
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from mhr_cli.errors import InvalidOutput, InvalidParameters

if TYPE_CHECKING:
    from formats import ExportJob
    from mhr_cli.model import Model

EXTENSIONS = (".usda", ".usdc", ".usdz")
ROOT = "/MHR"
FORMAT_TAG = "mhr-usd/1"


# -- pure helpers (numpy only) ---------------------------------------------------------

def joint_paths(names: list[str], parents: np.ndarray) -> list[str]:
    """UsdSkel joint tokens: each joint's path from the root, ``body_world/root/l_upleg`` …"""
    out: list[str] = []
    for j, p in enumerate(parents):
        out.append(names[j] if p < 0 else f"{out[p]}/{names[j]}")
    return out


def quantise_scales(parents: np.ndarray, local_t: np.ndarray, local_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-float local scales whose products track the exact world scales, and compensated translations.

    UsdSkel animations hold scales as ``half3``. Rounding each local scale on its own would
    accumulate along the chain and move every descendant joint; instead each joint's half scale
    is chosen so the product along its ancestors is the nearest to the exact world scale, and
    its translation is multiplied by ``exact parent world scale / quantised parent world scale``
    so every joint lands exactly where Momentum puts it. Inputs ``(F, J, 3)`` and ``(F, J)``.
    """
    F, J = local_s.shape
    exact = np.empty((F, J))
    quant = np.empty((F, J))
    half = np.empty((F, J), np.float16)
    t = np.array(local_t, dtype=np.float64, copy=True)
    for j, p in enumerate(parents):
        if p < 0:
            exact[:, j] = local_s[:, j]
            half[:, j] = local_s[:, j].astype(np.float16)
            quant[:, j] = half[:, j]
            continue
        exact[:, j] = exact[:, p] * local_s[:, j]
        half[:, j] = (exact[:, j] / quant[:, p]).astype(np.float16)
        quant[:, j] = quant[:, p] * half[:, j].astype(np.float64)
        t[:, j] *= (exact[:, p] / quant[:, p])[:, None]
    return half, t


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs over frames ``(F, J, 4)`` so consecutive samples interpolate the short way."""
    q = np.array(q, copy=True)
    for f in range(1, q.shape[0]):
        flip = np.einsum("jk,jk->j", q[f], q[f - 1]) < 0
        q[f, flip] *= -1
    return q


def sparse_rows(shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A ``(V, 3)`` offset field as (point indices, offsets) of its non-zero rows.

    An all-zero shape keeps one zero row: UsdSkel reads an empty ``pointIndices`` as invalid.
    """
    idx = np.flatnonzero(np.any(shape != 0, axis=1))
    if idx.size == 0:
        idx = np.zeros(1, np.int64)
    return idx.astype(np.int32), np.ascontiguousarray(shape[idx], dtype=np.float32)


def csr_row_offsets(matrix, row: int) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Row ``row`` of a ``(n, 3V)`` CSR offset matrix as (point indices, offsets), without densifying."""
    lo, hi = matrix.indptr[row], matrix.indptr[row + 1]
    cols, vals = matrix.indices[lo:hi], matrix.data[lo:hi]
    keep = vals != 0
    cols, vals = cols[keep], vals[keep]
    verts, inverse = np.unique(cols // 3, return_inverse=True)
    if verts.size == 0:
        return np.zeros(1, np.int32), np.zeros((1, 3), np.float32)
    offsets = np.zeros((len(verts), 3), np.float32)
    offsets[inverse, cols % 3] = vals
    return verts.astype(np.int32), offsets


def unique_identifiers(names: list[str], used: set[str] | None = None) -> list[str]:
    """Valid, unique USD prim names for ``names`` (kept as they are when already valid)."""
    from pxr import Tf

    used = set() if used is None else used
    out = []
    for n in names:
        base = Tf.MakeValidIdentifier(str(n)) or "shape"
        name, k = base, 1
        while name in used:
            name, k = f"{base}_{k}", k + 1
        used.add(name)
        out.append(name)
    return out


def to_usd_matrices(m: np.ndarray) -> np.ndarray:
    """Column-vector ``(..., 4, 4)`` matrices → USD's row-vector layout (the transpose)."""
    return np.ascontiguousarray(np.swapaxes(m, -1, -2), dtype=np.float64)


def custom_value(value: Any) -> Any:
    """A JSON-like value as something USD's customData holds (dicts, strings, numbers, arrays)."""
    from pxr import Vt

    if isinstance(value, dict):
        return {str(k): custom_value(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (str, Path)):
        return str(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, str) for v in value):
            return Vt.StringArray(list(value))
        if value and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value):
            return Vt.IntArray([int(v) for v in value])
        if value and all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in value):
            return Vt.DoubleArray([float(v) for v in value])
    return json.dumps(value, sort_keys=True, default=str)


# -- what goes into the file ---------------------------------------------------------

@dataclass
class SkelData:
    """Skeleton and animation arrays shared by every LOD (they do not depend on the mesh)."""

    joints: list[str]
    bind: np.ndarray          # (J, 4, 4) world at zero parameters
    rest: np.ndarray          # (J, 4, 4) local rest
    translations: np.ndarray  # (F, J, 3) float32
    rotations: np.ndarray     # (F, J, 4) float32, (x, y, z, w)
    scales: np.ndarray        # (F, J) float16


@dataclass
class Inputs:
    """Validated, broadcast parameters and the decisions taken from the job's options."""

    identity: np.ndarray      # (F, 45)
    pose: np.ndarray          # (F, P)
    expression: np.ndarray    # (F, 72)
    correctives: str          # "none" | "baked" | "blendshapes" | "dropped"

    @property
    def frames(self) -> int:
        return self.pose.shape[0]


def prepare_inputs(job: "ExportJob") -> Inputs:
    """Broadcast the parameters against the first model and decide how correctives are written."""
    from mhr_cli.params import broadcast_inputs

    models = list(job.models.values())
    if not models:
        raise InvalidOutput("USD export: no model to write (job.models is empty)")
    if not math.isfinite(job.fps) or job.fps <= 0:
        raise InvalidParameters(f"fps must be a positive number, got {job.fps}")
    p = job.params
    ident, pose, expr = (np.array(a, dtype=np.float64) for a in
                         broadcast_inputs(models[0], p.identity, p.pose, p.expression, p.source))
    if job.bake_identity and not np.allclose(ident, ident[:1], rtol=0, atol=0):
        raise InvalidParameters(f"{p.source or 'parameters'}: identity: --bake-identity needs one identity, "
                                f"but it varies over the {len(ident)} frames")
    if job.bake_identity:
        mask = models[0].definition.scale_mask()
        if not np.all(pose[:, mask] == pose[:1, mask]):
            raise InvalidParameters(f"{p.source or 'parameters'}: pose: --bake-identity needs constant skeleton-scale "
                                    "parameters, but they vary over the frames")
    has_corr = job.correctives and any(m.correctives is not None for m in models)
    if not has_corr:
        mode = "none"
    elif pose.shape[0] == 1:
        mode = "baked"
    elif job.bake_correctives:
        mode = "blendshapes"
    else:
        mode = "dropped"
        from mhr_cli.model import MhrWarning

        warnings.warn(f"{p.source or 'parameters'}: pose correctives are not in the USD animation "
                      f"({pose.shape[0]} frames); pass --bake-correctives to write them as blendshapes",
                      MhrWarning, stacklevel=3)
    return Inputs(ident, pose, expr, mode)


def corrective_activations(models: list["Model"], inp: Inputs) -> np.ndarray | None:
    """Hidden activations ``(F, H)`` of the corrective network, when correctives are written at all.

    The first layer is shared by every LOD (it reads only the pose), so one evaluation serves all.
    """
    from mhr_cli.skinning import pose_features

    corr = next((m.correctives for m in models if m.correctives is not None), None)
    if corr is None or inp.correctives not in ("baked", "blendshapes"):
        return None
    return corr.hidden(pose_features(models[0].joint_parameters(inp.pose)))


def skeleton_data(model: "Model", inp: Inputs, bake_identity: bool) -> SkelData:
    """Joint tokens, bind/rest matrices and the per-frame local TRS of the animation."""
    from mhr_cli.kinematics import forward_kinematics
    from mhr_cli.rig import local_transforms, matrix_to_quaternion, scale_only

    s = model.skeleton
    jp = model.joint_parameters(inp.pose)
    trs = local_transforms(model, jp)
    half, t = quantise_scales(s.parents, trs.translation, trs.scale)
    q = continuous_quaternions(matrix_to_quaternion(trs.rotation))
    rest_pose = scale_only(model, inp.pose[:1]) if bake_identity else np.zeros((1, model.num_parameters))
    rest_trs = local_transforms(model, model.joint_parameters(rest_pose))
    rest = np.zeros((s.num_joints, 4, 4))
    rest[:, :3, :3] = rest_trs.rotation[0] * rest_trs.scale[0][:, None, None]
    rest[:, :3, 3] = rest_trs.translation[0]
    rest[:, 3, 3] = 1.0
    # The bind stays the zero-parameter world transforms, also when identity is baked: the
    # personalised skeleton lives in restTransforms / the animation, the bind in the points.
    zero = forward_kinematics(s.parents, s.offsets, s.pre_rotations, np.zeros((1, s.num_joints, 7)), s.rest_scales, s.levels)
    return SkelData(joint_paths(s.names, s.parents), zero.matrices()[0], rest,
                    t.astype(np.float32), q.astype(np.float32), half)


@dataclass
class MeshData:
    """One LOD's mesh: rest points and the blendshapes that stay live."""

    points: np.ndarray               # (V, 3) float32
    shapes: list[tuple[str, np.ndarray, np.ndarray]]  # (name, point indices, offsets)
    weights: np.ndarray              # (F, S) weights of ``shapes`` per frame


def mesh_data(model: "Model", inp: Inputs, bake_identity: bool, hidden: np.ndarray | None) -> MeshData:
    """Rest points (+ baked identity, + baked single-pose correctives) and the live blendshapes."""
    m = model.mesh
    points = m.vertices.astype(np.float64).copy()
    names: list[str] = []
    fields: list[np.ndarray] = []
    weights: list[np.ndarray] = []
    if bake_identity:
        points += np.tensordot(inp.identity[0], m.identity_shapes.astype(np.float64), axes=(0, 0))
    else:
        names += list(m.identity_names) or [f"identity_{i}" for i in range(len(m.identity_shapes))]
        fields += list(m.identity_shapes)
        weights.append(inp.identity)
    names += list(m.expression_names) or [f"expression_{i}" for i in range(len(m.expression_shapes))]
    fields += list(m.expression_shapes)
    weights.append(inp.expression)
    if hidden is not None and model.correctives is not None:
        second = model.correctives.second
        if inp.correctives == "baked":
            points += np.asarray(second.T @ hidden[0].astype(np.float64)).reshape(-1, 3)
        elif inp.correctives == "blendshapes":
            # Exact: the second layer is linear in the hidden activations, i.e. a set of
            # blendshapes; only units active in some frame are worth writing.
            active = np.flatnonzero(hidden.max(axis=0) > 0)
            rows = sp.csr_matrix(second[active])
            for k, unit in enumerate(active):
                names.append(f"corrective_{unit:04d}")
                fields.append(csr_row_offsets(rows, k))
            weights.append(hidden[:, active])
    prim_names = unique_identifiers(names)
    shapes = [(n,) + (f if isinstance(f, tuple) else sparse_rows(np.asarray(f))) for n, f in zip(prim_names, fields)]
    W = np.concatenate(weights, axis=1) if weights else np.zeros((inp.frames, 0))
    return MeshData(points.astype(np.float32), shapes, W.astype(np.float32))


# -- authoring ---------------------------------------------------------------------------

def build_layer(job: "ExportJob", file_format: str = "usda"):  # noqa: ANN201 (pxr types)
    """The whole asset as an anonymous ``Sdf.Layer`` in ``file_format`` (usda or usdc)."""
    from pxr import Sdf, Usd, UsdGeom, UsdSkel

    inp = prepare_inputs(job)
    lods = sorted(job.models)
    models = [job.models[n] for n in lods]
    skel = skeleton_data(models[0], inp, job.bake_identity)
    F = inp.frames
    layer = Sdf.Layer.CreateAnonymous(f"mhr.{file_format}")
    stage = Usd.Stage.Open(layer)
    stage.SetMetadata("metersPerUnit", 0.01)
    stage.SetMetadata("upAxis", UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(float(job.fps))
    stage.SetFramesPerSecond(float(job.fps))
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(F - 1))
    root = UsdSkel.Root.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root).SetKind("component")
    meta = provenance(job, inp, models, lods)
    root.GetPrim().SetCustomDataByKey("mhr", custom_value(meta))
    layer.customLayerData = {"mhr": custom_value({"format": FORMAT_TAG, "generator": meta["generator"]})}

    skeleton = author_skeleton(stage, models[0], skel)
    anim_shapes: list[str] = []
    hidden = corrective_activations(models, inp)
    meshes = [mesh_data(m, inp, job.bake_identity, hidden) for m in models]
    for md in meshes:
        for name, _, _ in md.shapes:
            if name not in anim_shapes:
                anim_shapes.append(name)
    author_animation(stage, skel, meshes, anim_shapes, F)
    if len(models) == 1:
        author_mesh(stage, f"{ROOT}/Body", models[0], meshes[0], skeleton)
    else:
        body = UsdGeom.Xform.Define(stage, f"{ROOT}/Body")
        lod_root = _lod_root(body.GetPrim())
        for n, m, md in zip(lods, models, meshes):
            author_mesh(stage, f"{ROOT}/Body/lod{n}", m, md, skeleton)
        # LODRootAPI reads the LOD index from the child order; the variants' overs must not change it.
        body.GetPrim().SetChildrenReorder([f"lod{n}" for n in lods])
        author_lod_variants(root.GetPrim(), lods, lod_root)
    return layer


def provenance(job: "ExportJob", inp: Inputs, models: list["Model"], lods: list[int]) -> dict[str, Any]:
    """customData written on ``/MHR``: enough for a reader to map the file back to MHR parameters."""
    from mhr_cli import __version__
    from mhr_cli.io_utils import file_digest

    m0 = models[0]
    sources: dict[str, Any] = {}
    for key, value in sorted(m0.sources.items()):
        p = Path(value)
        entry: dict[str, Any] = {"file": p.name}
        if p.is_file():
            try:
                entry["sha256"] = file_digest(p)
            except OSError:
                pass
        sources[key] = entry
    meta: dict[str, Any] = {
        "format": FORMAT_TAG,
        "generator": f"mhr {__version__}",
        "lods": lods,
        "frames": inp.frames,
        "fps": float(job.fps),
        "jointNames": list(m0.skeleton.names),
        "parameterNames": list(m0.parameter_names),
        "identityNames": list(m0.mesh.identity_names),
        "expressionNames": list(m0.mesh.expression_names),
        "bakeIdentity": bool(job.bake_identity),
        "correctives": inp.correctives,
        "sources": sources,
    }
    if job.bake_identity:
        mask = m0.definition.scale_mask()
        meta["bakedIdentity"] = inp.identity[0].tolist()
        meta["bakedScaleParameters"] = {n: float(v) for n, v, keep in
                                        zip(m0.parameter_names, inp.pose[0], mask) if keep}
    if job.extras:
        meta["extras"] = job.extras
    return meta


def author_skeleton(stage, model: "Model", skel: SkelData):  # noqa: ANN001, ANN201
    """The Skeleton prim (bound to its animation)."""
    from pxr import Vt, UsdSkel

    sk = UsdSkel.Skeleton.Define(stage, f"{ROOT}/Skeleton")
    sk.CreateJointsAttr(Vt.TokenArray(skel.joints))
    sk.CreateJointNamesAttr(Vt.TokenArray(list(model.skeleton.names)))
    sk.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(to_usd_matrices(skel.bind)))
    sk.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(to_usd_matrices(skel.rest)))
    binding = UsdSkel.BindingAPI.Apply(sk.GetPrim())
    binding.CreateAnimationSourceRel().SetTargets([f"{ROOT}/Skeleton/Animation"])
    return sk


def author_animation(stage, skel: SkelData, meshes: list[MeshData], shape_names: list[str], F: int) -> None:  # noqa: ANN001
    """SkelAnimation: one time sample per frame (and the default value too for a single pose)."""
    from pxr import Usd, UsdSkel, Vt

    anim = UsdSkel.Animation.Define(stage, f"{ROOT}/Skeleton/Animation")
    anim.CreateJointsAttr(Vt.TokenArray(skel.joints))
    anim.CreateBlendShapesAttr(Vt.TokenArray(shape_names))
    # Weights in the animation's order, taken from whichever LOD has the shape (all agree).
    W = np.zeros((F, len(shape_names)), np.float32)
    col = {n: i for i, n in enumerate(shape_names)}
    for md in meshes:
        for k, (name, _, _) in enumerate(md.shapes):
            W[:, col[name]] = md.weights[:, k]
    scales = np.repeat(skel.scales[..., None], 3, axis=-1)
    attrs = (anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr(),
             anim.CreateBlendShapeWeightsAttr())
    makers = (Vt.Vec3fArray.FromNumpy, Vt.QuatfArray.FromNumpy, Vt.Vec3hArray.FromNumpy, Vt.FloatArray.FromNumpy)
    data = (skel.translations, skel.rotations, scales, W)
    for attr, make, arr in zip(attrs, makers, data):
        if F == 1:
            # A static pose: readers that query the default time see it, and so do importers
            # that read only time samples (Blender 4.2 ignores a default-only SkelAnimation).
            attr.Set(make(np.ascontiguousarray(arr[0])))
        for f in range(F):
            attr.Set(make(np.ascontiguousarray(arr[f])), Usd.TimeCode(f))


def author_mesh(stage, path: str, model: "Model", md: MeshData, skeleton) -> None:  # noqa: ANN001
    """A skinned Mesh with UVs, joint influences and its BlendShape children."""
    from pxr import Gf, Sdf, UsdGeom, UsdSkel, Vt

    m = model.mesh
    mesh = UsdGeom.Mesh.Define(stage, path)
    pts = md.points
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(m.faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(m.faces, np.int32).ravel()))
    # A body mesh is a polygon cage, not a subdivision surface; renderers compute smooth normals.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, pts.min(0))), Gf.Vec3f(*map(float, pts.max(0)))]))
    if m.uvs is not None and m.uv_faces is not None:
        # USD's st has v up like FBX, so the UVs go in unflipped.
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                    UsdGeom.Tokens.faceVarying)
        st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(m.uvs, np.float32)))
        st.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(m.uv_faces, np.int32).ravel()))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    K = m.skin_indices.shape[1]
    w = np.where(m.skin_weights > 0, m.skin_weights, 0).astype(np.float32)
    idx = np.where(w > 0, m.skin_indices, 0).astype(np.int32)
    binding.CreateJointIndicesPrimvar(False, K).Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(idx).ravel()))
    binding.CreateJointWeightsPrimvar(False, K).Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(w).ravel()))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    names = [n for n, _, _ in md.shapes]
    binding.CreateBlendShapesAttr(Vt.TokenArray(names))
    binding.CreateBlendShapeTargetsRel().SetTargets([f"{path}/{n}" for n in names])
    author_blendshapes(stage.GetEditTarget().GetLayer(), path, md.shapes)


def author_blendshapes(layer, mesh_path: str, shapes: list[tuple[str, np.ndarray, np.ndarray]]) -> None:  # noqa: ANN001
    """BlendShape children, authored as plain specs in one change block.

    Thousands of corrective shapes make the per-prim cost of the Usd API dominate; the specs are
    exactly what ``UsdSkel.BlendShape.Define`` + ``Create*Attr`` write.
    """
    from pxr import Sdf, Vt

    parent = layer.GetPrimAtPath(mesh_path)
    v3 = Sdf.ValueTypeNames.Vector3fArray
    ints = Sdf.ValueTypeNames.IntArray
    with Sdf.ChangeBlock():
        for name, pidx, offsets in shapes:
            spec = Sdf.PrimSpec(parent, name, Sdf.SpecifierDef, "BlendShape")
            Sdf.AttributeSpec(spec, "offsets", v3, Sdf.VariabilityUniform).default = Vt.Vec3fArray.FromNumpy(offsets)
            Sdf.AttributeSpec(spec, "pointIndices", ints, Sdf.VariabilityUniform).default = Vt.IntArray.FromNumpy(pidx)


def _lod_root(prim):  # noqa: ANN001, ANN202
    """Apply OpenUSD 26's ``LODRootAPI`` where this build has it (children = LOD items in order)."""
    try:
        from pxr import UsdLod
    except ImportError:  # older USD: the variant set alone carries the LODs
        return None
    return UsdLod.RootAPI.Apply(prim)


def author_lod_variants(root_prim, lods: list[int], lod_root) -> None:  # noqa: ANN001
    """A ``lod`` variant set: ``lodN`` keeps only that LOD's mesh active; ``all`` keeps every child
    (for renderers that pick LODs through ``LODRootAPI``). The first LOD is selected."""
    from pxr import Usd

    stage = root_prim.GetStage()
    vset = root_prim.GetVariantSets().AddVariantSet("lod", Usd.ListPositionBackOfPrependList)
    choices = [f"lod{n}" for n in lods] + ["all"]
    for choice in choices:
        vset.AddVariant(choice)
        vset.SetVariantSelection(choice)
        with vset.GetVariantEditContext():
            for n in lods:
                if choice not in ("all", f"lod{n}"):
                    stage.OverridePrim(f"{ROOT}/Body/lod{n}").SetActive(False)
            if lod_root is not None:
                index = lods.index(int(choice[3:])) if choice != "all" else 0
                lod_root.CreateLodDefaultIndexAttr().Set(index)
    vset.SetVariantSelection(choices[0])


# -- saving ----------------------------------------------------------------------------

def write_usd(path: Path, job: "ExportJob") -> list[Path]:
    """Write ``job`` as ``.usda``, ``.usdc`` or ``.usdz`` at ``path`` (atomically); returns ``[path]``."""
    from mhr_cli.io_utils import atomic_path

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in EXTENSIONS:
        raise InvalidOutput(f"{path}: USD output must end in {', '.join(EXTENSIONS)}")
    if not path.parent.is_dir():  # before any work, not after it
        raise InvalidOutput(f"{path}: output folder '{path.parent}' does not exist")
    layer = build_layer(job, "usda" if ext == ".usda" else "usdc")
    try:
        with atomic_path(path) as tmp:
            if ext == ".usdz":
                _package_usdz(layer, tmp, path.stem)
            elif not layer.Export(str(tmp)):
                raise InvalidOutput(f"{path}: USD could not write the layer")
    except PermissionError as e:
        raise InvalidOutput(f"{path}: cannot write ({e.strerror})") from None
    return [path]


def _package_usdz(layer, target: Path, stem: str) -> None:  # noqa: ANN001
    """A usdz holding one usdc: written first to a private temporary folder, then zipped.

    USD's own zip writer stamps the current time into the archive, so the package is written
    here: stored (uncompressed) entries whose data start on 64-byte boundaries, as the usdz
    spec requires, with fixed timestamps so the same asset gives the same bytes.
    """
    with tempfile.TemporaryDirectory(prefix="mhr-usdz-") as d:
        inner = Path(d) / f"{stem or 'mhr'}.usdc"
        if not layer.Export(str(inner)):
            raise InvalidOutput(f"{target}: USD could not write the packaged layer")
        write_usdz(target, [(inner.name, inner)])


def write_usdz(target: Path, files: list[tuple[str, Path]]) -> None:
    """A deterministic usdz archive of ``files`` (name in the archive, source path); first = root layer."""
    import shutil
    import struct
    import zipfile

    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, src in files:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            size = src.stat().st_size
            if size >= 0xFFFFFFFF:
                raise InvalidOutput(f"{target}: {name} is too large for a usdz package ({size} bytes)")
            # local header = 30 bytes + name + extra; pad the extra so the data is 64-byte aligned
            start = zf.fp.tell() + 30 + len(name.encode("utf-8")) + 4
            pad = -start % 64
            info.extra = struct.pack("<HH", 0x1986, pad) + b"\0" * pad
            info.file_size = size
            with open(src, "rb") as f, zf.open(info, "w") as out:
                shutil.copyfileobj(f, out, 1 << 22)
