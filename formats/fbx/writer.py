"""FBX asset writer: a skinned, blend-shaped rig as binary FBX 7.4, structured like MHR's ``lod{N}.fbx``.

Joints are ``Root``/``LimbNode`` models with ``Lcl Translation`` = offset, ``PreRotation`` =
the joint's pre-rotation (degrees, XYZ), ``Lcl Scaling`` = its rest scale; the mesh carries a
``Skin`` (one ``Cluster`` per joint, ``TransformLink`` = the joint's bind world matrix) and a
``BlendShape`` deformer (one channel per shape). Object ids are fixed, so the same rig always
gives the same bytes.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mhr_cli.files import write_bytes_atomic
from mhr_cli.formats.fbx.binary import FbxNode, write_fbx_bytes
from mhr_cli.formats.fbx.reader import FbxAsset
from mhr_cli.rotations import matrix_to_euler_xyz

_ID_BASE = 1_000_000  # fixed object ids: the same rig always gives the same bytes


def _p(name: str, ptype: str, label: str, flags: str, *values) -> FbxNode:  # noqa: ANN002
    return FbxNode("P", [name, ptype, label, flags, *values])


def _props(*ps: FbxNode) -> FbxNode:
    return FbxNode("Properties70", [], list(ps))


def _col_major(m: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(m, np.float64).T).reshape(16)


class _Ids:
    """The fixed object ids of one rig's FBX document."""

    def __init__(self, num_joints: int, num_shapes: int):
        self.mesh_model, self.geometry, self.skin, self.blendshape, self.pose = (_ID_BASE + k for k in range(1, 6))
        self.joint = [_ID_BASE + 100_000 + j for j in range(num_joints)]
        self.attr = [_ID_BASE + 200_000 + j for j in range(num_joints)]
        self.cluster = [_ID_BASE + 300_000 + j for j in range(num_joints)]
        self.channel = [_ID_BASE + 400_000 + k for k in range(num_shapes)]
        self.shape = [_ID_BASE + 500_000 + k for k in range(num_shapes)]


def _document_nodes(creator: str, J: int, S: int) -> list[FbxNode]:
    """Header, global settings (Y up, centimetres), document and object-type definitions."""
    header = FbxNode("FBXHeaderExtension", [], [
        FbxNode("FBXHeaderVersion", [1003]), FbxNode("FBXVersion", [7400]), FbxNode("EncryptionType", [0]),
        FbxNode("Creator", [creator])])
    settings = FbxNode("GlobalSettings", [], [FbxNode("Version", [1000]), _props(
        _p("UpAxis", "int", "Integer", "", 1), _p("UpAxisSign", "int", "Integer", "", 1),
        _p("FrontAxis", "int", "Integer", "", 2), _p("FrontAxisSign", "int", "Integer", "", 1),
        _p("CoordAxis", "int", "Integer", "", 0), _p("CoordAxisSign", "int", "Integer", "", 1),
        _p("OriginalUpAxis", "int", "Integer", "", 1), _p("OriginalUpAxisSign", "int", "Integer", "", 1),
        _p("UnitScaleFactor", "double", "Number", "", 1.0), _p("OriginalUnitScaleFactor", "double", "Number", "", 1.0),
        _p("TimeMode", "enum", "", "", 0), _p("TimeSpanStart", "KTime", "Time", "", 0),
        _p("TimeSpanStop", "KTime", "Time", "", 0))])
    documents = FbxNode("Documents", [], [FbxNode("Count", [1]), FbxNode("Document", [_ID_BASE, "Scene", "Scene"], [
        _props(_p("SourceObject", "object", "", ""), _p("ActiveAnimStackName", "KString", "", "", "")),
        FbxNode("RootNode", [0])])])
    n_deformers = 1 + J + (1 + S if S else 0)
    definitions = FbxNode("Definitions", [], [
        FbxNode("Version", [100]), FbxNode("Count", [1 + 2 * J + 1 + 1 + S + n_deformers + 1]),
        FbxNode("ObjectType", ["GlobalSettings"], [FbxNode("Count", [1])]),
        FbxNode("ObjectType", ["Model"], [FbxNode("Count", [J + 1])]),
        FbxNode("ObjectType", ["NodeAttribute"], [FbxNode("Count", [J])]),
        FbxNode("ObjectType", ["Geometry"], [FbxNode("Count", [1 + S])]),
        FbxNode("ObjectType", ["Deformer"], [FbxNode("Count", [n_deformers])]),
        FbxNode("ObjectType", ["Pose"], [FbxNode("Count", [1])])])
    return [header, FbxNode("FileId", [bytes(range(16))]), FbxNode("CreationTime", ["1970-01-01 00:00:00:000"]),
            FbxNode("Creator", [creator]), settings, documents, FbxNode("References"), definitions]


def _joint_objects(rig: FbxAsset, ids: _Ids, objects: list[FbxNode], conns: list[tuple[int, int]]) -> None:
    """A NodeAttribute and a Model per joint, connected down the hierarchy."""
    for j, name in enumerate(rig.joint_names):
        is_root = rig.parents[j] < 0
        kind = "Root" if is_root else "LimbNode"
        objects.append(FbxNode("NodeAttribute", [ids.attr[j], f"{name}\x00\x01NodeAttribute", kind],
                               [FbxNode("TypeFlags", ["Null", "Skeleton", "Root"] if is_root else ["Skeleton"])]))
        pre = np.degrees(matrix_to_euler_xyz(rig.pre_rotations[j]))
        props = [_p("RotationActive", "bool", "", "", 1), _p("InheritType", "enum", "", "", 1),
                 _p("DefaultAttributeIndex", "int", "Integer", "", 0),
                 _p("Lcl Translation", "Lcl Translation", "", "A", *map(float, rig.offsets[j]))]
        if np.abs(pre).max() > 1e-12:
            props.insert(0, _p("PreRotation", "Vector3D", "Vector", "", *map(float, pre)))
        if abs(rig.rest_scales[j] - 1.0) > 1e-12:
            props.append(_p("Lcl Scaling", "Lcl Scaling", "", "A", *([float(rig.rest_scales[j])] * 3)))
        objects.append(FbxNode("Model", [ids.joint[j], f"{name}\x00\x01Model", kind], [
            FbxNode("Version", [232]), _props(*props), FbxNode("Shading", [True]), FbxNode("Culling", ["CullingOff"])]))
        conns.append((ids.attr[j], ids.joint[j]))
        conns.append((ids.joint[j], 0 if is_root else ids.joint[int(rig.parents[j])]))


def _mesh_objects(rig: FbxAsset, ids: _Ids, objects: list[FbxNode], conns: list[tuple[int, int]]) -> None:
    """The mesh Model and its Geometry (vertices, polygons, UVs)."""
    mesh_name = rig.mesh_name or "body_mesh"
    objects.append(FbxNode("Model", [ids.mesh_model, f"{mesh_name}\x00\x01Model", "Mesh"], [
        FbxNode("Version", [232]), _props(_p("DefaultAttributeIndex", "int", "Integer", "", 0)),
        FbxNode("Shading", [True]), FbxNode("Culling", ["CullingOff"])]))
    conns.append((ids.mesh_model, 0))
    poly = np.asarray(rig.faces, np.int32).copy()
    poly[:, 2] = -poly[:, 2] - 1  # the last corner of a polygon is stored as -(index + 1)
    geo_children = [FbxNode("Vertices", [np.asarray(rig.vertices, np.float32).reshape(-1)]),
                    FbxNode("PolygonVertexIndex", [poly.reshape(-1)]), FbxNode("GeometryVersion", [124])]
    layer = []
    if rig.uvs is not None and rig.uv_faces is not None:
        geo_children.append(FbxNode("LayerElementUV", [0], [
            FbxNode("Version", [101]), FbxNode("Name", ["map1"]), FbxNode("MappingInformationType", ["ByPolygonVertex"]),
            FbxNode("ReferenceInformationType", ["IndexToDirect"]),
            FbxNode("UV", [np.asarray(rig.uvs, np.float32).reshape(-1)]),
            FbxNode("UVIndex", [np.asarray(rig.uv_faces, np.int32).reshape(-1)])]))
        layer.append(FbxNode("LayerElement", [], [FbxNode("Type", ["LayerElementUV"]), FbxNode("TypedIndex", [0])]))
    if layer:
        geo_children.append(FbxNode("Layer", [0], [FbxNode("Version", [100]), *layer]))
    objects.append(FbxNode("Geometry", [ids.geometry, "mesh\x00\x01Geometry", "Mesh"], geo_children))
    conns.append((ids.geometry, ids.mesh_model))


def _skin_objects(rig: FbxAsset, ids: _Ids, objects: list[FbxNode], conns: list[tuple[int, int]]) -> None:
    """The Skin deformer and one Cluster per joint (its vertices, weights and bind matrix)."""
    objects.append(FbxNode("Deformer", [ids.skin, "meshskinning\x00\x01Deformer", "Skin"], [
        FbxNode("Version", [101]), FbxNode("Link_DeformAcuracy", [50.0]), FbxNode("SkinningType", ["Linear"])]))
    conns.append((ids.skin, ids.geometry))
    si, sw = np.asarray(rig.skin_indices), np.asarray(rig.skin_weights, np.float32)
    identity = _col_major(np.eye(4))
    for j, name in enumerate(rig.joint_names):
        sel = (si == j) & (sw > 0)
        verts = np.flatnonzero(sel.any(1)).astype(np.int32)
        weights = (sw * sel).sum(1)[verts].astype(np.float32)
        children = [FbxNode("Version", [100]), FbxNode("UserData", ["", ""])]
        if len(verts):
            children += [FbxNode("Indexes", [verts]), FbxNode("Weights", [weights])]
        children += [FbxNode("Transform", [identity]), FbxNode("TransformLink", [_col_major(rig.bind_world[j])])]
        objects.append(FbxNode("Deformer", [ids.cluster[j], f"skin_{name}\x00\x01SubDeformer", "Cluster"], children))
        conns.append((ids.cluster[j], ids.skin))
        conns.append((ids.joint[j], ids.cluster[j]))


def _blendshape_objects(rig: FbxAsset, ids: _Ids, objects: list[FbxNode], conns: list[tuple[int, int]]) -> None:
    """The BlendShape deformer, one channel per shape and its sparse Shape geometry."""
    if rig.blendshapes is None or not len(rig.blendshapes):
        return
    objects.append(FbxNode("Deformer", [ids.blendshape, "blendshape\x00\x01Deformer", "BlendShape"],
                           [FbxNode("Version", [100])]))
    conns.append((ids.blendshape, ids.geometry))
    for k, cname in enumerate(rig.blendshape_names):
        d = np.asarray(rig.blendshapes[k], np.float32)
        nz = np.flatnonzero(np.any(d != 0, axis=1)).astype(np.int32)
        objects.append(FbxNode("Geometry", [ids.shape[k], f"{cname}\x00\x01Geometry", "Shape"], [
            FbxNode("Version", [100]), FbxNode("Indexes", [nz]), FbxNode("Vertices", [d[nz].reshape(-1)])]))
        objects.append(FbxNode("Deformer", [ids.channel[k], f"{cname}\x00\x01SubDeformer", "BlendShapeChannel"], [
            FbxNode("Version", [100]), FbxNode("DeformPercent", [0.0]), FbxNode("FullWeights", [np.array([100.0])])]))
        conns.append((ids.channel[k], ids.blendshape))
        conns.append((ids.shape[k], ids.channel[k]))


def _bind_pose(rig: FbxAsset, ids: _Ids) -> FbxNode:
    """The BindPose: the mesh at identity and every joint at its bind world matrix."""
    identity = _col_major(np.eye(4))
    pose_nodes = [FbxNode("PoseNode", [], [FbxNode("Node", [ids.mesh_model]), FbxNode("Matrix", [identity])])]
    pose_nodes += [FbxNode("PoseNode", [], [FbxNode("Node", [ids.joint[j]]), FbxNode("Matrix", [_col_major(rig.bind_world[j])])])
                   for j in range(len(rig.joint_names))]
    return FbxNode("Pose", [ids.pose, "BindPose\x00\x01Pose", "BindPose"], [
        FbxNode("Type", ["BindPose"]), FbxNode("Version", [100]), FbxNode("NbPoseNodes", [len(pose_nodes)]), *pose_nodes])


def fbx_asset_nodes(rig: FbxAsset, creator: str = "mhr") -> list[FbxNode]:
    """The top-level FBX nodes of a skinned, blend-shaped rig (``rig.bind_world`` must be complete)."""
    J = len(rig.joint_names)
    S = 0 if rig.blendshapes is None else len(rig.blendshapes)
    if rig.bind_world is None or np.isnan(rig.bind_world).any():
        raise ValueError("fbx_asset_nodes needs every joint's bind world matrix")
    ids = _Ids(J, S)
    objects: list[FbxNode] = []
    conns: list[tuple[int, int]] = []
    _joint_objects(rig, ids, objects, conns)
    _mesh_objects(rig, ids, objects, conns)
    _skin_objects(rig, ids, objects, conns)
    _blendshape_objects(rig, ids, objects, conns)
    objects.append(_bind_pose(rig, ids))
    return _document_nodes(creator, J, S) + [
        FbxNode("Objects", [], objects),
        FbxNode("Connections", [], [FbxNode("C", ["OO", c, p]) for c, p in conns]),
        FbxNode("Takes", [], [FbxNode("Current", [""])])]


def write_fbx_asset(rig: FbxAsset, path: str | Path, creator: str = "mhr") -> None:
    """Write a rig as binary FBX 7.4 (Y up, centimetres), atomically and deterministically."""
    write_bytes_atomic(path, write_fbx_bytes(fbx_asset_nodes(rig, creator), 7400))
