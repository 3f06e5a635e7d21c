"""USD writer (``.usda``, ``.usdc``, ``.usdz``): MHR as a UsdSkel asset.

Layout (one ``Body`` mesh, or one child mesh per LOD under ``Body`` with a ``lod`` variant set)::

    /MHR                      SkelRoot, default prim, customData["mhr"] = names, sources, options
      Skeleton                joints (paths), jointNames, bindTransforms (world, zero parameters),
                              restTransforms (local), skel:animationSource
        Animation             SkelAnimation: translations / rotations / scales, blendShapeWeights
      Body                    Mesh (single LOD), or Xform + LODRootAPI with Mesh children lod0 …
        <shape>               BlendShape: sparse offsets + pointIndices (identity, expression, corrective)

Units: centimetres (``metersPerUnit`` 0.01) or, with ``units="m"``, metres (``metersPerUnit`` 1:
what Blender's importer, which ignores ``metersPerUnit``, shows at true size and full precision);
``upAxis`` Y, time codes = frames at the rig's fps.
Momentum's local joint transform ``T(offset + t) · Rpre · R(euler) · S`` is exactly UsdSkel's
translate · rotate · scale, so the animation needs no approximation except that UsdSkel stores
scales as half floats; :func:`quantise_scales` rounds them along the hierarchy and compensates the
child translations, so joint positions stay exact (float) and only the per-joint scale of the
skinning matrices carries the half rounding (relative ≤ 2.5e-4 for MHR's scale range).
"""
from __future__ import annotations

import errno
import json
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli.formats import Progress
from mhr_cli.constants import GENERATOR
from mhr_cli.errors import InvalidOutput
from mhr_cli.files import atomic_path
from mhr_cli.outputs import shown_path
from mhr_cli.rigpose import Morph, RigMesh, RigPose, morph_records

EXTENSIONS = (".usda", ".usdc", ".usdz")
ROOT = "/MHR"
FORMAT_TAG = "mhr-usd/1"


# -- pure helpers (numpy only) ---------------------------------------------------------

def joint_paths(names: list[str], parents: np.ndarray) -> list[str]:
    """UsdSkel joint tokens: each joint's path from the root, ``body_world/root/l_upleg`` …

    A path element must be an identifier, so a name such as Mixamo's ``mixamorig:Hips`` becomes
    ``mixamorig_Hips`` here (siblings kept apart); ``jointNames`` keeps every name as it is.
    """
    from pxr import Tf

    out: list[str] = []
    used: dict[str, set[str]] = {}
    for j, p in enumerate(parents):
        parent = out[p] if p >= 0 else ""
        element, k = Tf.MakeValidIdentifier(names[j]), 1
        siblings = used.setdefault(parent, set())
        while element in siblings:
            element, k = f"{Tf.MakeValidIdentifier(names[j])}_{k}", k + 1
        siblings.add(element)
        out.append(f"{parent}/{element}" if parent else element)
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

CORRECTIVE_LABELS = {"none": "none", "baked": "baked", "morphs": "blendshapes", "dropped": "dropped"}


@dataclass
class SkelData:
    """Skeleton and animation arrays shared by every LOD (they do not depend on the mesh)."""

    joints: list[str]
    bind: np.ndarray          # (J, 4, 4) world at zero parameters
    rest: np.ndarray          # (J, 4, 4) local rest
    translations: np.ndarray  # (F, J, 3) float32
    rotations: np.ndarray     # (F, J, 4) float32, (x, y, z, w)
    scales: np.ndarray        # (F, J) float16


def unit_factor(rig: RigPose) -> float:
    """File units per centimetre."""
    return 0.01 if rig.units == "m" else 1.0


def skeleton_data(rig: RigPose) -> SkelData:
    """Joint tokens, bind/rest matrices and the per-frame local TRS of the animation, in file units.

    The bind stays the zero-parameter world transforms, also when identity is baked: the
    personalised skeleton lives in restTransforms / the animation, the bind in the points.
    """
    u = unit_factor(rig)
    half, t = quantise_scales(rig.parents, rig.pose.translation, rig.pose.scale)
    rest_trs = rig.rest
    rest = np.zeros((len(rig.joint_names), 4, 4))
    rest[:, :3, :3] = rest_trs.rotation[0] * rest_trs.scale[0][:, None, None]
    rest[:, :3, 3] = rest_trs.translation[0] * u
    rest[:, 3, 3] = 1.0
    bind = rig.bind_world.copy()
    bind[:, :3, 3] *= u
    return SkelData(joint_paths(rig.joint_names, rig.parents), bind, rest,
                    (t * u).astype(np.float32), rig.pose.quaternion.astype(np.float32), half)


@dataclass
class MeshData:
    """One LOD's mesh: rest points and the blendshapes that stay live."""

    points: np.ndarray               # (V, 3) float32
    shapes: list[tuple[str, np.ndarray, np.ndarray]]  # (name, point indices, offsets)
    weights: np.ndarray              # (F, S) weights of ``shapes`` per frame


def mesh_data(mesh: RigMesh, unit: float = 1.0) -> MeshData:
    """A LOD's points and BlendShapes (``unit``: file units per cm) with valid, unique prim names."""
    prim_names = unique_identifiers([m.name for m in mesh.morphs])
    shapes = [(n, *_point_offsets(m, unit)) for n, m in zip(prim_names, mesh.morphs)]
    points = mesh.points if unit == 1.0 else mesh.points * unit
    return MeshData(points.astype(np.float32), shapes, mesh.weights.astype(np.float32))


def _point_offsets(morph: Morph, unit: float) -> tuple[np.ndarray, np.ndarray]:
    """A morph as UsdSkel point indices and offsets; an empty one keeps one zero row
    (UsdSkel reads an empty ``pointIndices`` as invalid)."""
    if morph.indices.size == 0:
        return np.zeros(1, np.int32), np.zeros((1, 3), np.float32)
    deltas = morph.deltas if unit == 1.0 else np.asarray(morph.deltas, np.float64) * unit
    return morph.indices.astype(np.int32), np.ascontiguousarray(deltas, dtype=np.float32)


# -- authoring ---------------------------------------------------------------------------

def build_layer(rig: RigPose, file_format: str = "usda"):  # noqa: ANN201 (pxr types)
    """The whole asset as an anonymous ``Sdf.Layer`` in ``file_format`` (usda or usdc)."""
    from pxr import Sdf, Usd, UsdGeom, UsdSkel

    lods = rig.lods
    skel = skeleton_data(rig)
    F = rig.num_frames
    layer = Sdf.Layer.CreateAnonymous(f"mhr.{file_format}")
    stage = Usd.Stage.Open(layer)
    stage.SetMetadata("metersPerUnit", 0.01 / unit_factor(rig))
    stage.SetMetadata("upAxis", UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(float(rig.fps))
    stage.SetFramesPerSecond(float(rig.fps))
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(F - 1))
    root = UsdSkel.Root.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root).SetKind("component")
    meta = provenance(rig)
    root.GetPrim().SetCustomDataByKey("mhr", custom_value(meta))
    layer.customLayerData = {"mhr": custom_value({"format": FORMAT_TAG, "generator": meta["generator"]})}

    skeleton = author_skeleton(stage, rig, skel)
    anim_shapes: list[str] = []
    meshes = [mesh_data(rig.meshes[n], unit_factor(rig)) for n in lods]
    for md in meshes:
        for name, _, _ in md.shapes:
            if name not in anim_shapes:
                anim_shapes.append(name)
    author_animation(stage, skel, meshes, anim_shapes, F)
    if len(lods) == 1:
        author_mesh(stage, f"{ROOT}/Body", rig.meshes[lods[0]], meshes[0], skeleton)
    else:
        body = UsdGeom.Xform.Define(stage, f"{ROOT}/Body")
        lod_root = _lod_root(body.GetPrim())
        for n, md in zip(lods, meshes):
            author_mesh(stage, f"{ROOT}/Body/lod{n}", rig.meshes[n], md, skeleton)
        # LODRootAPI reads the LOD index from the child order; the variants' overs must not change it.
        body.GetPrim().SetChildrenReorder([f"lod{n}" for n in lods])
        author_lod_variants(root.GetPrim(), lods, lod_root)
    return layer


def provenance(rig: RigPose) -> dict[str, Any]:
    """customData written on ``/MHR``: enough for a reader to map the file back to MHR parameters."""
    meta: dict[str, Any] = {
        "format": FORMAT_TAG,
        "generator": GENERATOR,
        "lods": rig.lods,
        "frames": rig.num_frames,
        "units": rig.units,
        "fps": float(rig.fps),
        "jointNames": list(rig.joint_names),
        "parameterNames": list(rig.parameter_names),
        "identityNames": list(rig.identity_names),
        "expressionNames": list(rig.expression_names),
        "bakeIdentity": bool(rig.bake_identity),
        "correctives": CORRECTIVE_LABELS[rig.correctives],
        "morphs": {f"lod{n}": morph_records(rig.meshes[n]) for n in rig.lods},
        "sources": rig.sources,
    }
    if rig.bake_identity:
        meta["bakedIdentity"] = rig.identity[0].tolist()
        meta["bakedScaleParameters"] = {n: float(v) for n, v, keep in
                                        zip(rig.parameter_names, rig.parameters[0], rig.scale_mask) if keep}
    if rig.provenance:
        meta["extras"] = rig.provenance
    return meta


def author_skeleton(stage, rig: RigPose, skel: SkelData):  # noqa: ANN001, ANN201
    """The Skeleton prim (bound to its animation)."""
    from pxr import Vt, UsdSkel

    sk = UsdSkel.Skeleton.Define(stage, f"{ROOT}/Skeleton")
    sk.CreateJointsAttr(Vt.TokenArray(skel.joints))
    sk.CreateJointNamesAttr(Vt.TokenArray(list(rig.joint_names)))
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


def author_mesh(stage, path: str, m: RigMesh, md: MeshData, skeleton) -> None:  # noqa: ANN001
    """A skinned Mesh with UVs, joint influences and its BlendShape children."""
    from pxr import Gf, Sdf, UsdGeom, UsdSkel, Vt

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

def write_usd(path: Path, rig: RigPose, progress: Progress | None = None) -> list[Path]:
    """Write ``rig`` as ``.usda``, ``.usdc`` or ``.usdz`` at ``path`` (atomically); returns ``[path]``."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in EXTENSIONS:
        raise InvalidOutput(f"{path}: USD output must end in {', '.join(EXTENSIONS)}")
    if not path.parent.is_dir():  # before any work, not after it
        raise InvalidOutput(f"{path}: output folder '{path.parent}' does not exist")
    layer = build_layer(rig, "usda" if ext == ".usda" else "usdc")
    with atomic_path(path) as tmp:   # write failures: InvalidOutput naming the path (exit 5)
        if ext == ".usdz":
            _package_usdz(layer, tmp, path.stem, path)
        else:
            export_layer(layer, tmp, path)
    return [path]


# reasons a failed write gives, as the operating system words them (pxr quotes strerror)
_SYSTEM_REASONS = tuple(os.strerror(e) for e in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES,
                                                  errno.EPERM, errno.EFBIG, errno.EIO))


def pxr_summary(text: str) -> str:
    """One line for pxr's diagnostics (often hundreds of ``Error in '…' at line … : '…'`` lines,
    one per failed buffer flush): the system's reason if one is quoted (``No space left on
    device``), else the first diagnostic's own words, and how many there were."""
    quoted = [m.group(1) for m in re.finditer(r":\s*'([^'\n]*)'\s*$", text, re.MULTILINE)]
    reasons = [r for r in quoted for sys_reason in _SYSTEM_REASONS if sys_reason in r]
    for sys_reason in _SYSTEM_REASONS:
        if any(sys_reason in r for r in reasons):
            return sys_reason[:1].lower() + sys_reason[1:]
    first = quoted[0] if quoted else " ".join(text.split())
    first = first if len(first) <= 160 else first[:159] + "…"
    return first + (f" (and {len(quoted) - 1} more USD diagnostics)" if len(quoted) > 1 else "")


def export_layer(layer, file: Path, target: Path) -> None:  # noqa: ANN001
    """``layer.Export(file)`` with pxr's diagnostics captured (``Tf.Error.Mark``) rather than
    printed: a failure is one :class:`InvalidOutput` line naming ``target``."""
    from pxr import Tf

    mark = Tf.Error.Mark()
    try:
        ok = layer.Export(str(file))
    except Tf.ErrorException as e:
        raise InvalidOutput(f"{shown_path(target)}: cannot write ({pxr_summary(str(e))})") from None
    finally:
        errors = [] if mark.IsClean() else list(mark.GetErrors())
        mark.Clear()
    if not ok or errors:
        why = pxr_summary("\n".join(f"Error: '{er.commentary}'" for er in errors)) if errors else "USD refused the layer"
        raise InvalidOutput(f"{shown_path(target)}: cannot write ({why})")


def _package_usdz(layer, target: Path, stem: str, final: Path | None = None) -> None:  # noqa: ANN001
    """A usdz holding one usdc: written first to a private temporary folder, then zipped.

    USD's own zip writer stamps the current time into the archive, so the package is written
    here: stored (uncompressed) entries whose data start on 64-byte boundaries, as the usdz
    spec requires, with fixed timestamps so the same asset gives the same bytes.
    """
    # beside the output (not in the system's temporary folder): a full disk names the output
    with tempfile.TemporaryDirectory(prefix=".mhr-usdz-", dir=Path(target).parent) as d:
        inner = Path(d) / f"{stem or 'mhr'}.usdc"
        export_layer(layer, inner, final or target)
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
