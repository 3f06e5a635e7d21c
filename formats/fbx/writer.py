"""FBX writer: a :class:`~mhr_cli.rigpose.RigPose` as binary FBX 7.4 (64-bit ids, Y up, centimetres).

What the file holds, and why it reproduces ``Model.evaluate``:

* one ``LimbNode`` model per joint (the first one ``Root``) with ``PreRotation`` = MHR's fixed
  pre-rotation (degrees, XYZ), ``Lcl Translation`` = offset + translation, ``Lcl Rotation`` = the
  joint's own Euler angles (FBX's XYZ order is Momentum's ``Rz·Ry·Rx``) and ``Lcl Scaling`` =
  its uniform scale: the FBX local transform ``T · Rpre · R · S`` is Momentum's exactly;
* a skinned mesh (base shape with whatever is baked, normals, UVs, a material), a ``Skin`` with
  one ``Cluster`` per influencing joint (``TransformLink`` = the joint's bind world matrix, the
  zero-parameter world; ``Transform`` = its inverse times the mesh's identity, as the FBX SDK
  writes it) and a ``BindPose``;
* a ``BlendShape`` deformer with one channel per live morph (``DeformPercent`` = 100 × weight;
  the channel keeps the asset's own shape name in its ``mhr_shape`` property);
* for several frames an ``AnimationStack`` with one layer: linear curves (keys at every frame)
  for the joints' T/R/S that move and the channels' ``DeformPercent`` that change; the frame
  rate in ``GlobalSettings`` (``TimeMode``, ``CustomFrameRate``).

Lengths are centimetres (``UnitScaleFactor`` 1), or metres (``UnitScaleFactor`` 100) when the rig
asks for ``units="m"``. Object ids are assigned in a fixed order, so the same rig always gives
the same bytes.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mhr_cli.constants import GENERATOR
from mhr_cli.files import write_bytes_atomic
from mhr_cli.formats import Progress
from mhr_cli.formats.fbx.binary import CREATION_TIME, FILE_ID, FbxNode, Int64, write_fbx_bytes
from mhr_cli.formats.meshdata import NormalDeltas, vertex_normals
from mhr_cli.rigpose import RigMesh, RigPose, morph_records
from mhr_cli.rotations import matrix_to_euler_xyz

FBX_VERSION = 7400
KTIME_PER_SECOND = 46_186_158_000
# FBX's TimeMode enum for the common rates; anything else is eCustom (14) with CustomFrameRate.
TIME_MODES = {120.0: 1, 100.0: 2, 60.0: 3, 50.0: 4, 48.0: 5, 30.0: 6, 25.0: 10, 24.0: 11, 1000.0: 12,
              96.0: 15, 72.0: 16}
TIME_MODE_CUSTOM = 14
LINEAR_KEYS = 0x00000004 | 0x00000100  # eInterpolationLinear | eTangentAuto
SKIN_COLOR = (0.8, 0.62, 0.52)
ID_BASE = 1_000_000_000_000  # above 2³¹: ids are 64-bit to every reader


@dataclass(frozen=True)
class FbxOptions:
    """Encoding choices that do not change what the file shows."""

    creator: str = GENERATOR
    normals: bool = True             # write smooth vertex normals of the base shape
    mesh_dtype: type = np.float64    # precision of vertices, UVs and shape deltas (float32 keeps assets small);
                                     # always stored as doubles: the FBX SDK crashes on float32 geometry arrays
    compress_level: int = 1          # zlib level of the arrays: 1 is 4× faster than 6 for ~10 % more bytes


def write_fbx(path: Path, rig: RigPose, progress: Progress | None = None,
              options: FbxOptions = FbxOptions()) -> list[Path]:
    """Write ``rig`` (one LOD) as binary FBX 7.4, atomically; returns ``[path]``."""
    data = write_fbx_bytes(fbx_nodes(rig, options), FBX_VERSION, options.compress_level)
    write_bytes_atomic(path, data)
    if progress is not None:
        progress(1.0)
    return [Path(path)]


def ktime(seconds: np.ndarray | float) -> np.ndarray:
    """Seconds → FBX ``KTime`` ticks (int64)."""
    return np.round(np.asarray(seconds, np.float64) * KTIME_PER_SECOND).astype(np.int64)


# -- the document ------------------------------------------------------------------------

class _Ids:
    """Object ids in order of creation: deterministic, unique, 64-bit."""

    def __init__(self) -> None:
        self._next = ID_BASE

    def new(self) -> Int64:
        self._next += 1
        return Int64(self._next)


class _Document:
    """Objects and connections as they are created."""

    def __init__(self) -> None:
        self.ids = _Ids()
        self.objects: list[FbxNode] = []
        self.connections: list[FbxNode] = []
        self.counts: dict[str, int] = {}

    def add(self, kind: str, name: str, cls: str, subclass: str, children: list[FbxNode]) -> Int64:
        oid = self.ids.new()
        self.objects.append(FbxNode(kind, [oid, f"{name}\x00\x01{cls}", subclass], children))
        self.counts[kind] = self.counts.get(kind, 0) + 1
        return oid

    def link(self, child: int, parent: int, prop: str | None = None) -> None:
        if prop is None:
            self.connections.append(FbxNode("C", ["OO", Int64(child), Int64(parent)]))
        else:
            self.connections.append(FbxNode("C", ["OP", Int64(child), Int64(parent), prop]))


def _p(name: str, ptype: str, label: str, flags: str, *values: Any) -> FbxNode:
    return FbxNode("P", [name, ptype, label, flags, *values])


def _props(*ps: FbxNode) -> FbxNode:
    return FbxNode("Properties70", [], list(ps))


def _vec(name: str, ptype: str, v: np.ndarray, flags: str = "A") -> FbxNode:
    return _p(name, ptype, "", flags, *(float(x) for x in v))


def _col_major(m: np.ndarray, unit: float = 1.0) -> np.ndarray:
    """A 4×4 matrix in FBX's column-major order, its translation in the file's unit."""
    m = np.array(m, np.float64)
    m[:3, 3] *= unit
    return np.ascontiguousarray(m.T).reshape(16)


def _unit(rig: RigPose) -> float:
    """File units per centimetre."""
    return 0.01 if rig.units == "m" else 1.0


def fbx_nodes(rig: RigPose, options: FbxOptions = FbxOptions()) -> list[FbxNode]:
    """The top-level FBX nodes of a one-LOD rig."""
    mesh = rig.mesh
    doc = _Document()
    joints = _joint_objects(doc, rig)
    mesh_model, geometry = _mesh_objects(doc, rig, mesh, options)
    clustered = _skin_objects(doc, rig, mesh, joints, geometry)
    channels = _blendshape_objects(doc, mesh, geometry, options, _unit(rig))
    _bind_pose(doc, rig, joints, clustered, mesh_model)
    stack_name = None
    # A single pose with morph weights also gets a one-key take: readers such as assimp give a
    # target's current weight only through animation (its static weight is the target's full weight).
    if rig.animated or np.any(mesh.weights):
        stack_name = rig.name or "mhr"
        _animation(doc, rig, mesh, joints, channels, stack_name)
    return _header(rig, options) + [
        _global_settings(rig), _documents(doc, stack_name), FbxNode("References"), _definitions(doc),
        FbxNode("Objects", [], doc.objects), FbxNode("Connections", [], doc.connections), _takes(rig, stack_name)]


def _header(rig: RigPose, options: FbxOptions) -> list[FbxNode]:
    stamp = FbxNode("CreationTimeStamp", [], [FbxNode(k, [v]) for k, v in (
        ("Version", 1000), ("Year", 1970), ("Month", 1), ("Day", 1), ("Hour", 0), ("Minute", 0), ("Second", 0),
        ("Millisecond", 0))])
    header = FbxNode("FBXHeaderExtension", [], [
        FbxNode("FBXHeaderVersion", [1003]), FbxNode("FBXVersion", [FBX_VERSION]), FbxNode("EncryptionType", [0]),
        stamp, FbxNode("Creator", [options.creator])])
    return [header, FbxNode("FileId", [FILE_ID]), FbxNode("CreationTime", [CREATION_TIME]),
            FbxNode("Creator", [options.creator])]


def _time_mode(fps: float) -> int:
    return TIME_MODES.get(float(fps), TIME_MODE_CUSTOM)


def _global_settings(rig: RigPose) -> FbxNode:
    """Y up, right-handed (front +Z, coord +X), centimetres, the frame rate and time span."""
    stop = ktime((rig.num_frames - 1) / rig.fps)
    return FbxNode("GlobalSettings", [], [FbxNode("Version", [1000]), _props(
        _p("UpAxis", "int", "Integer", "", 1), _p("UpAxisSign", "int", "Integer", "", 1),
        _p("FrontAxis", "int", "Integer", "", 2), _p("FrontAxisSign", "int", "Integer", "", 1),
        _p("CoordAxis", "int", "Integer", "", 0), _p("CoordAxisSign", "int", "Integer", "", 1),
        _p("OriginalUpAxis", "int", "Integer", "", 1), _p("OriginalUpAxisSign", "int", "Integer", "", 1),
        _p("UnitScaleFactor", "double", "Number", "", 1.0 / _unit(rig)),
        _p("OriginalUnitScaleFactor", "double", "Number", "", 1.0 / _unit(rig)),
        _p("TimeMode", "enum", "", "", _time_mode(rig.fps)), _p("TimeProtocol", "enum", "", "", 2),
        _p("TimeSpanStart", "KTime", "Time", "", Int64(0)), _p("TimeSpanStop", "KTime", "Time", "", Int64(stop)),
        _p("CustomFrameRate", "double", "Number", "", float(rig.fps)))])


def _documents(doc: _Document, stack_name: str | None) -> FbxNode:
    return FbxNode("Documents", [], [FbxNode("Count", [1]), FbxNode("Document", [doc.ids.new(), "Scene", "Scene"], [
        _props(_p("SourceObject", "object", "", ""), _p("ActiveAnimStackName", "KString", "", "", stack_name or "")),
        FbxNode("RootNode", [Int64(0)])])])


def _definitions(doc: _Document) -> FbxNode:
    kinds = ["GlobalSettings"] + sorted(doc.counts)
    counts = {**doc.counts, "GlobalSettings": 1}
    return FbxNode("Definitions", [], [FbxNode("Version", [100]), FbxNode("Count", [sum(counts.values())])]
                   + [FbxNode("ObjectType", [k], [FbxNode("Count", [counts[k]])]) for k in kinds])


def _key_times(rig: RigPose) -> np.ndarray:
    """KTime of every key: one per frame; a single pose holds for one frame (keys at 0 and 1/fps).

    A take spanning 0..0 is not a valid span: assimp then takes the span from the joint curves,
    which a pose has none of, and reports a duration of -2e10 ticks."""
    return ktime(np.arange(max(rig.num_frames, 2)) / rig.fps)


def _takes(rig: RigPose, stack_name: str | None) -> FbxNode:
    if stack_name is None:
        return FbxNode("Takes", [], [FbxNode("Current", [""])])
    stop = Int64(_key_times(rig)[-1])
    take = FbxNode("Take", [stack_name], [FbxNode("FileName", [f"{stack_name}.tak"]),
                                          FbxNode("LocalTime", [Int64(0), stop]),
                                          FbxNode("ReferenceTime", [Int64(0), stop])])
    return FbxNode("Takes", [], [FbxNode("Current", [stack_name]), take])


# -- skeleton ------------------------------------------------------------------------------

def _unwrap_degrees(angles: np.ndarray) -> np.ndarray:
    """Euler angles (radians, frames first) → degrees without 360° jumps between frames."""
    return np.degrees(np.unwrap(np.asarray(angles, np.float64), axis=0))


def _joint_objects(doc: _Document, rig: RigPose) -> list[Int64]:
    """A NodeAttribute and a Model per joint, connected down the hierarchy; their default
    transforms are the pose itself for one frame, else the rig's rest."""
    rest = rig.pose if not rig.animated else rig.rest
    euler = np.degrees(rest.euler[0])
    pre = np.degrees(matrix_to_euler_xyz(rig.pre_rotations))
    ids: list[Int64] = []
    for j, name in enumerate(rig.joint_names):
        is_root = rig.parents[j] < 0
        kind = "Root" if is_root else "LimbNode"
        attr = doc.add("NodeAttribute", name, "NodeAttribute", kind,
                       [FbxNode("TypeFlags", ["Null", "Skeleton", "Root"] if is_root else ["Skeleton"])])
        props = [_vec("PreRotation", "Vector3D", pre[j], ""), _p("RotationActive", "bool", "", "", 1),
                 _p("InheritType", "enum", "", "", 1), _p("DefaultAttributeIndex", "int", "Integer", "", 0),
                 _vec("Lcl Translation", "Lcl Translation", rest.translation[0, j] * _unit(rig)),
                 _vec("Lcl Rotation", "Lcl Rotation", euler[j]),
                 _vec("Lcl Scaling", "Lcl Scaling", np.full(3, rest.scale[0, j]))]
        model = doc.add("Model", name, "Model", kind, [FbxNode("Version", [232]), _props(*props),
                                                      FbxNode("Shading", [True]), FbxNode("Culling", ["CullingOff"])])
        doc.link(attr, model)
        doc.link(model, 0 if is_root else ids[int(rig.parents[j])])
        ids.append(model)
    return ids


# -- mesh ------------------------------------------------------------------------------------

def _metadata(rig: RigPose, mesh: RigMesh) -> dict[str, Any]:
    """What a reader needs to map the file back to MHR (also in glTF's extras and USD's customData)."""
    meta: dict[str, Any] = {
        "format": "mhr-fbx/1", "lod": mesh.lod, "units": rig.units, "upAxis": "Y", "frames": rig.num_frames,
        "fps": float(rig.fps), "jointNames": list(rig.joint_names), "parameterNames": list(rig.parameter_names),
        "morphs": morph_records(mesh),
        "bakeIdentity": bool(rig.bake_identity), "correctives": rig.correctives,
    }
    if not rig.animated:
        meta["parameters"] = {"identity": rig.identity[0].tolist(), "pose": rig.parameters[0].tolist(),
                              "expression": rig.expression[0].tolist()}
    if rig.provenance:
        meta["source"] = rig.provenance
    return meta


def _geometry_array(values: np.ndarray, options: FbxOptions) -> np.ndarray:
    """Geometry values rounded to ``options.mesh_dtype`` and stored as float64 (FBX type ``d``).

    The Autodesk FBX SDK reads ``Vertices``, ``UV`` and Shape arrays as doubles only: given float32
    (``f``) arrays it crashes (FBX2glTF: segmentation fault). Values rounded to float32 still
    compress well as doubles (their low mantissa bits are zero)."""
    return np.asarray(values, options.mesh_dtype).astype(np.float64).reshape(-1)


def _mesh_objects(doc: _Document, rig: RigPose, mesh: RigMesh, options: FbxOptions) -> tuple[Int64, Int64]:
    """The mesh Model (with the MHR metadata as a user property), its Geometry and material: (model, geometry)."""
    meta = json.dumps(_metadata(rig, mesh), sort_keys=True, separators=(",", ":"))
    model = doc.add("Model", "mhr_body", "Model", "Mesh", [
        FbxNode("Version", [232]),
        # InheritType RSrs, as for the joints: the SDK's default (RrSs) is one FBX2glTF warns it cannot convert
        _props(_p("InheritType", "enum", "", "", 1), _p("DefaultAttributeIndex", "int", "Integer", "", 0),
               _p("mhr", "KString", "", "U", meta)),
        FbxNode("Shading", [True]), FbxNode("Culling", ["CullingOff"])])
    doc.link(model, 0)
    poly = np.asarray(mesh.faces, np.int32).copy()
    poly[:, 2] = -poly[:, 2] - 1  # the last corner of a polygon is stored as -(index + 1)
    children = [FbxNode("Vertices", [_geometry_array(mesh.points * _unit(rig), options)]),
                FbxNode("PolygonVertexIndex", [poly.reshape(-1)]), FbxNode("GeometryVersion", [124])]
    layer = []
    if options.normals:
        n = vertex_normals(mesh.points, mesh.faces)
        children.append(FbxNode("LayerElementNormal", [0], [
            FbxNode("Version", [101]), FbxNode("Name", [""]), FbxNode("MappingInformationType", ["ByVertice"]),
            FbxNode("ReferenceInformationType", ["Direct"]), FbxNode("Normals", [n.reshape(-1)])]))
        layer.append(FbxNode("LayerElement", [], [FbxNode("Type", ["LayerElementNormal"]), FbxNode("TypedIndex", [0])]))
    if mesh.uvs is not None and mesh.uv_faces is not None:
        children.append(FbxNode("LayerElementUV", [0], [
            FbxNode("Version", [101]), FbxNode("Name", ["map1"]), FbxNode("MappingInformationType", ["ByPolygonVertex"]),
            FbxNode("ReferenceInformationType", ["IndexToDirect"]),
            FbxNode("UV", [_geometry_array(mesh.uvs, options)]),
            FbxNode("UVIndex", [np.asarray(mesh.uv_faces, np.int32).reshape(-1)])]))
        layer.append(FbxNode("LayerElement", [], [FbxNode("Type", ["LayerElementUV"]), FbxNode("TypedIndex", [0])]))
    children.append(FbxNode("LayerElementMaterial", [0], [
        FbxNode("Version", [101]), FbxNode("Name", [""]), FbxNode("MappingInformationType", ["AllSame"]),
        FbxNode("ReferenceInformationType", ["IndexToDirect"]), FbxNode("Materials", [np.zeros(1, np.int32)])]))
    layer.append(FbxNode("LayerElement", [], [FbxNode("Type", ["LayerElementMaterial"]), FbxNode("TypedIndex", [0])]))
    children.append(FbxNode("Layer", [0], [FbxNode("Version", [100]), *layer]))
    geometry = doc.add("Geometry", "mhr_body", "Geometry", "Mesh", children)
    doc.link(geometry, model)
    material = doc.add("Material", "mhr_skin", "Material", "", [
        FbxNode("Version", [102]), FbxNode("ShadingModel", ["phong"]), FbxNode("MultiLayer", [0]),
        _props(_vec("DiffuseColor", "Color", np.array(SKIN_COLOR), "A"),
               _p("DiffuseFactor", "Number", "", "A", 1.0),
               _vec("SpecularColor", "Color", np.array((0.1, 0.1, 0.1)), "A"),
               _p("Shininess", "Number", "", "A", 20.0))])
    doc.link(material, model)
    return model, geometry


def _skin_objects(doc: _Document, rig: RigPose, mesh: RigMesh, joints: list[Int64], geometry: Int64) -> list[int]:
    """The Skin and one Cluster per joint that moves a vertex; returns those joints."""
    skin = doc.add("Deformer", "mhr_skin", "Deformer", "Skin", [
        FbxNode("Version", [101]), FbxNode("Link_DeformAcuracy", [50.0]), FbxNode("SkinningType", ["Linear"])])
    doc.link(skin, geometry)
    si, sw = np.asarray(mesh.skin_indices, np.int64), np.asarray(mesh.skin_weights, np.float64)
    V = len(si)
    live = sw > 0
    # (joint, vertex) pairs in joint-then-vertex order, a vertex's weights on one joint summed
    pair, slot = np.unique(si[live] * V + np.nonzero(live)[0], return_inverse=True)
    pair_w = np.bincount(slot, weights=sw[live], minlength=len(pair))
    pair_j, pair_v = np.divmod(pair, V)
    bounds = np.searchsorted(pair_j, np.arange(len(rig.joint_names) + 1))
    clustered = []
    for j, name in enumerate(rig.joint_names):
        a, b = bounds[j], bounds[j + 1]
        if a == b:
            continue
        clustered.append(j)
        verts, weights = pair_v[a:b], pair_w[a:b]
        cluster = doc.add("Deformer", f"skin_{name}", "SubDeformer", "Cluster", [
            FbxNode("Version", [100]), FbxNode("UserData", ["", ""]),
            FbxNode("Indexes", [verts.astype(np.int32)]), FbxNode("Weights", [weights]),
            # the FBX SDK's Transform is the mesh's bind matrix in the link's space (mesh at identity)
            FbxNode("Transform", [_col_major(rig.inverse_bind[j], _unit(rig))]),
            FbxNode("TransformLink", [_col_major(rig.bind_world[j], _unit(rig))])])
        doc.link(cluster, skin)
        doc.link(joints[j], cluster)
    return clustered


def _blendshape_objects(doc: _Document, mesh: RigMesh, geometry: Int64, options: FbxOptions,
                        unit: float) -> list[Int64]:
    """The BlendShape deformer, one channel per live morph and its sparse Shape geometry.

    A Shape lists the vertices it moves and, with normals, also those whose normal it changes
    (their position delta is zero): FBX readers such as assimp require a Shape's Normals.
    """
    if not mesh.morphs:
        return []
    blend = doc.add("Deformer", "mhr_blendshapes", "Deformer", "BlendShape", [FbxNode("Version", [100])])
    doc.link(blend, geometry)
    normals = NormalDeltas(mesh.points, mesh.faces) if options.normals else None
    scratch = np.zeros((mesh.num_vertices, 3), np.float32)
    channels = []
    for k, m in enumerate(mesh.morphs):
        indices, deltas = np.asarray(m.indices, np.int64), np.asarray(m.deltas)
        children = [FbxNode("Version", [100])]
        if normals is not None:
            scratch[indices] = deltas
            nv, nd = normals(scratch, indices)
            union = np.union1d(indices, nv)
            deltas = scratch[union]
            scratch[indices] = 0.0
            full = np.zeros((len(union), 3))
            full[np.searchsorted(union, nv)] = nd
            indices = union
        children += [FbxNode("Indexes", [indices.astype(np.int32)]),
                     FbxNode("Vertices", [_geometry_array(deltas * unit, options)])]
        # assimp requires one normal delta per listed vertex: without normals, zeros (they compress away)
        children.append(FbxNode("Normals", [full.reshape(-1) if normals is not None else
                                            np.zeros(3 * len(indices))]))
        shape = doc.add("Geometry", m.name, "Geometry", "Shape", children)
        props = [_p("DeformPercent", "Number", "", "A", float(100.0 * mesh.weights[0, k]))]
        if m.source != m.name:
            props.append(_p("mhr_shape", "KString", "", "U", m.source))
        channel = doc.add("Deformer", m.name, "SubDeformer", "BlendShapeChannel", [
            FbxNode("Version", [100]), FbxNode("DeformPercent", [float(100.0 * mesh.weights[0, k])]),
            FbxNode("FullWeights", [np.array([100.0])]), _props(*props)])
        doc.link(channel, blend)
        doc.link(shape, channel)
        channels.append(channel)
    return channels


def _bind_pose(doc: _Document, rig: RigPose, joints: list[Int64], clustered: list[int], mesh_model: Int64) -> None:
    """The BindPose: the mesh at identity and each joint that has a Cluster at its bind world matrix.

    Only the clustered joints: a loader that finds a joint without a cluster in the BindPose
    (three.js's FBXLoader, like Blender's importer) resets it there, which would move a posed chain
    joint (``l_lowarm``, ``r_upleg`` …) back to the bind; a joint left out keeps its ``Lcl`` pose in
    every reader. The clustered joints' matrices repeat their ``TransformLink``."""
    nodes = [FbxNode("PoseNode", [], [FbxNode("Node", [mesh_model]), FbxNode("Matrix", [_col_major(np.eye(4))])])]
    nodes += [FbxNode("PoseNode", [], [FbxNode("Node", [joints[j]]),
                                       FbxNode("Matrix", [_col_major(rig.bind_world[j], _unit(rig))])])
              for j in clustered]
    doc.add("Pose", "BindPose", "Pose", "BindPose", [
        FbxNode("Type", ["BindPose"]), FbxNode("Version", [100]), FbxNode("NbPoseNodes", [len(nodes)]), *nodes])


# -- animation ----------------------------------------------------------------------------------

def _curves(doc: _Document, node: Int64, keys: np.ndarray, values: np.ndarray, channels: tuple[str, ...]) -> None:
    """AnimationCurves (one per channel column of ``values``, keys at ``keys``) under a curve node."""
    flags = np.array([LINEAR_KEYS], np.int32)
    attr = np.zeros(4, np.float32)
    refcount = np.array([len(keys)], np.int32)
    for c, channel in enumerate(channels):
        curve = doc.add("AnimationCurve", "", "AnimCurve", "", [
            FbxNode("Default", [float(values[0, c])]), FbxNode("KeyVer", [4008]), FbxNode("KeyTime", [keys]),
            FbxNode("KeyValueFloat", [np.asarray(values[:, c], np.float32)]), FbxNode("KeyAttrFlags", [flags]),
            FbxNode("KeyAttrDataFloat", [attr]), FbxNode("KeyAttrRefCount", [refcount])])
        doc.link(curve, node, channel)


def _joint_channels(rig: RigPose) -> Iterator[tuple[int, str, str, np.ndarray, np.ndarray]]:
    """(joint, FBX property, curve node name, per-frame values (F, 3), rest value (3,)) of what moves."""
    tracks = rig.pose
    rest = rig.rest if rig.animated else rig.pose  # one frame: the models' defaults are the pose
    euler = _unwrap_degrees(tracks.euler)
    rest_euler = np.degrees(rest.euler[0])
    scale = np.repeat(tracks.scale[..., None], 3, axis=2)
    for j in range(len(rig.joint_names)):
        for prop, name, values, rest_value in (
                ("Lcl Translation", "T", tracks.translation[:, j] * _unit(rig), rest.translation[0, j] * _unit(rig)),
                ("Lcl Rotation", "R", euler[:, j], rest_euler[j]),
                ("Lcl Scaling", "S", scale[:, j], np.full(3, rest.scale[0, j]))):
            # a channel that never leaves the rest value adds nothing: the model's default has it
            if not (np.all(values == values[:1]) and np.allclose(values[0], rest_value, rtol=0, atol=0)):
                yield j, prop, name, values, rest_value


def _held(values: np.ndarray, extra: int) -> np.ndarray:
    """Per-frame values with the last frame repeated ``extra`` more times."""
    return np.concatenate([values, np.repeat(values[-1:], extra, axis=0)]) if extra else values


def _animation(doc: _Document, rig: RigPose, mesh: RigMesh, joints: list[Int64], channels: list[Int64],
               stack_name: str) -> None:
    """One stack, one layer; linear curves with a key at every frame."""
    keys = _key_times(rig)
    hold = len(keys) - rig.num_frames  # a single pose: its one frame repeated at the second key
    stop = Int64(keys[-1])
    stack = doc.add("AnimationStack", stack_name, "AnimStack", "", [_props(
        _p("LocalStart", "KTime", "Time", "", Int64(0)), _p("LocalStop", "KTime", "Time", "", stop),
        _p("ReferenceStart", "KTime", "Time", "", Int64(0)), _p("ReferenceStop", "KTime", "Time", "", stop))])
    layer = doc.add("AnimationLayer", "BaseLayer", "AnimLayer", "", [_props()])  # readers require its scope
    doc.link(layer, stack)
    for j, prop, name, values, _ in _joint_channels(rig):
        node = doc.add("AnimationCurveNode", name, "AnimCurveNode", "", [_props(
            *(_p(f"d|{a}", "Number", "", "A", float(values[0, i])) for i, a in enumerate("XYZ")))])
        doc.link(node, layer)
        doc.link(node, joints[j], prop)
        _curves(doc, node, keys, _held(values, hold), ("d|X", "d|Y", "d|Z"))
    W = 100.0 * mesh.weights
    for k, channel in enumerate(channels):
        if not np.any(W[:, k]):  # a target no key lists has weight 0
            continue
        node = doc.add("AnimationCurveNode", "DeformPercent", "AnimCurveNode", "", [_props(
            _p("d|DeformPercent", "Number", "", "A", float(W[0, k])))])
        doc.link(node, layer)
        doc.link(node, channel, "DeformPercent")
        _curves(doc, node, keys, _held(W[:, k:k + 1], hold), ("d|DeformPercent",))
