"""FBX rig reader: the official MHR ``lod{N}.fbx`` files → plain arrays.

Follows what momentum's FBX loader takes from such a file: the joints are the
``Root``/``LimbNode`` models in depth-first connection order; a joint's offset
is ``Lcl Translation``, its pre-rotation is ``PreRotation`` (degrees, XYZ
order, R = Rz·Ry·Rx) times ``Lcl Rotation``; the mesh comes with its skin
clusters (``TransformLink`` = joint world transform at bind) and blendshape
channels whose ``Shape`` geometries hold sparse deltas.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formats.fbx_binary import FbxNode, parse_fbx, parse_fbx_bytes
from mhr_cli.errors import InvalidAsset

MAX_INFLUENCES = 8
_JOINT_TYPES = ("Root", "LimbNode")


@dataclass
class FbxRig:
    """Everything a rigged, skinned, blend-shaped FBX mesh holds, in model units (cm)."""

    joint_names: list[str]
    parents: np.ndarray          # (J,) int32, -1 for the root
    offsets: np.ndarray          # (J, 3) float64, translation offset to the parent
    pre_rotations: np.ndarray    # (J, 3, 3) float64
    rest_scales: np.ndarray      # (J,) float64, uniform Lcl Scaling (1 when absent)
    vertices: np.ndarray         # (V, 3) float64
    faces: np.ndarray            # (T, 3) int32
    uvs: np.ndarray | None       # (U, 2) float32, FBX convention (v up)
    uv_faces: np.ndarray | None  # (T, 3) int32
    skin_indices: np.ndarray     # (V, K) int32
    skin_weights: np.ndarray     # (V, K) float32, rows sum to 1
    bind_world: np.ndarray       # (J, 4, 4) float64, NaN where a joint has no cluster
    blendshape_names: list[str] = field(default_factory=list)
    blendshapes: np.ndarray | None = None  # (S, V, 3) float32 deltas
    version: int = 0
    up_axis: int = 1
    unit_scale: float = 1.0
    mesh_name: str = ""
    source: str = ""


def euler_xyz_degrees(angles: np.ndarray) -> np.ndarray:
    """FBX Euler XYZ (degrees) → rotation matrix Rz·Ry·Rx."""
    from mhr_cli.kinematics import euler_xyz_to_matrix

    return euler_xyz_to_matrix(np.deg2rad(np.asarray(angles, dtype=np.float64)))


def _name(node: FbxNode) -> str:
    raw = node.props[1] if len(node.props) > 1 else ""
    name = str(raw).split("\x00", 1)[0]
    return name.rsplit(":", 1)[-1]  # strip a namespace, as momentum does


def _props70(node: FbxNode) -> dict[str, list]:
    p70 = node.find("Properties70")
    out: dict[str, list] = {}
    if p70 is not None:
        for p in p70.find_all("P"):
            if p.props and isinstance(p.props[0], str):
                out[p.props[0].lower()] = p.props[4:]
    return out


def _vec3(props: dict[str, list], key: str, default: float, path: str, obj: str) -> np.ndarray:
    v = props.get(key.lower())
    if v is None:
        return np.full(3, default)
    try:
        arr = np.array([float(x) for x in v[:3]])
    except (TypeError, ValueError):
        raise InvalidAsset(f"{path}: property '{key}' of '{obj}' is not a 3-vector") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InvalidAsset(f"{path}: property '{key}' of '{obj}' is not a finite 3-vector")
    return arr


def _array(node: FbxNode | None, key: str, path: str, owner: str) -> np.ndarray | None:
    if node is None:
        return None
    child = node.find(key)
    if child is None:
        return None
    if not child.props or not isinstance(child.props[0], np.ndarray):
        raise InvalidAsset(f"{path}: '{key}' of '{owner}' is not an array")
    return child.props[0]


def _matrix(node: FbxNode, key: str, path: str, owner: str) -> np.ndarray | None:
    a = _array(node, key, path, owner)
    if a is None:
        return None
    if a.size != 16:
        raise InvalidAsset(f"{path}: '{key}' of '{owner}' has {a.size} values, expected 16")
    return a.astype(np.float64).reshape(4, 4).T  # FBX stores column-major


def _triangulate(poly: np.ndarray, nverts: int | None, path: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate a PolygonVertexIndex array; returns (faces, corner index per face corner)."""
    poly = poly.astype(np.int64)
    if poly.size == 0:
        raise InvalidAsset(f"{path}: {what} has no polygons")
    ends = np.flatnonzero(poly < 0)
    if ends.size == 0 or ends[-1] != poly.size - 1:
        raise InvalidAsset(f"{path}: {what} PolygonVertexIndex does not end with an end-of-polygon marker")
    idx = np.where(poly < 0, -poly - 1, poly)
    if nverts is not None and (idx.max() >= nverts):
        bad = int(np.argmax(idx >= nverts))
        raise InvalidAsset(f"{path}: {what} PolygonVertexIndex[{bad}] = {idx[bad]} is out of range (mesh has {nverts} vertices)")
    starts = np.concatenate([[0], ends[:-1] + 1])
    sizes = ends - starts + 1
    if sizes.min() < 3:
        bad = int(np.argmax(sizes < 3))
        raise InvalidAsset(f"{path}: {what} polygon {bad} has only {sizes[bad]} corners")
    if np.all(sizes == 3):
        corners = np.arange(poly.size).reshape(-1, 3)
    else:
        ntri = sizes - 2
        poly_of_tri = np.repeat(np.arange(sizes.size), ntri)
        k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
        s = starts[poly_of_tri]
        corners = np.stack([s, s + k + 1, s + k + 2], axis=1)
    return idx[corners].astype(np.int32), corners


def read_fbx_rig(path: str | Path, data: bytes | None = None) -> FbxRig:
    """Read a skinned, blend-shaped rig from a binary FBX file (or its bytes)."""
    path = str(path)
    version, root = parse_fbx_bytes(data, path) if data is not None else parse_fbx(path)
    objects = root.find("Objects")
    byid: dict[int, FbxNode] = {}
    for o in objects.children:
        if o.props and isinstance(o.props[0], int):
            byid[o.props[0]] = o

    children: dict[int, list[int]] = {}
    parents_of: dict[int, list[int]] = {}
    seen = set()
    conns = root.find("Connections")
    for c in (conns.find_all("C") if conns is not None else []):
        if len(c.props) < 3 or not isinstance(c.props[1], int) or not isinstance(c.props[2], int):
            continue
        key = (c.props[1], c.props[2])
        if key in seen:  # FBX SDK writes some connections twice
            continue
        seen.add(key)
        children.setdefault(c.props[2], []).append(c.props[1])
        parents_of.setdefault(c.props[1], []).append(c.props[2])

    def kind(oid: int) -> tuple[str, str]:
        o = byid.get(oid)
        if o is None:
            return ("", "")
        return (o.name, str(o.props[2]) if len(o.props) > 2 else "")

    # Global settings: up axis and unit.
    up_axis, unit = 1, 1.0
    gs = root.find("GlobalSettings")
    if gs is not None:
        g = _props70(gs)
        up_axis = int(g.get("upaxis", [1])[0])
        unit = float(g.get("unitscalefactor", [1.0])[0])
    if up_axis != 1:
        raise InvalidAsset(f"{path}: FBX up axis is {'XYZ'[up_axis] if 0 <= up_axis < 3 else up_axis}; only Y-up rigs are supported")
    if not np.isfinite(unit) or unit <= 0:
        raise InvalidAsset(f"{path}: invalid UnitScaleFactor {unit}")

    # Skeleton: Root/LimbNode models, depth first in connection order.
    def is_joint(oid: int) -> bool:
        n, t = kind(oid)
        return n == "Model" and t in _JOINT_TYPES

    roots = [oid for oid, o in byid.items() if is_joint(oid) and not any(is_joint(p) for p in parents_of.get(oid, []))]
    # Keep the file's object order among several roots.
    if not roots:
        raise InvalidAsset(f"{path}: no skeleton (no Root/LimbNode models)")
    order: list[int] = []
    jparent: list[int] = []
    stack = [(r, -1) for r in reversed(roots)]
    visited = set()
    while stack:
        oid, par = stack.pop()
        if oid in visited:
            raise InvalidAsset(f"{path}: skeleton hierarchy has a cycle at '{_name(byid[oid])}'")
        visited.add(oid)
        me = len(order)
        order.append(oid)
        jparent.append(par)
        kids = [k for k in children.get(oid, []) if is_joint(k)]
        stack.extend((k, me) for k in reversed(kids))
    joint_of = {oid: i for i, oid in enumerate(order)}
    J = len(order)
    names = [_name(byid[o]) for o in order]
    if len(set(names)) != J:
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InvalidAsset(f"{path}: duplicate joint names {dup[:5]}")
    offsets = np.zeros((J, 3))
    prerot = np.zeros((J, 3, 3))
    scales = np.ones(J)
    for i, oid in enumerate(order):
        p = _props70(byid[oid])
        nm = names[i]
        offsets[i] = _vec3(p, "Lcl Translation", 0.0, path, nm) * unit
        order_prop = int(p.get("rotationorder", [0])[0]) if p.get("rotationorder") else 0
        if order_prop != 0:
            raise InvalidAsset(f"{path}: joint '{nm}' uses rotation order {order_prop}; only XYZ is supported")
        pre = euler_xyz_degrees(_vec3(p, "PreRotation", 0.0, path, nm))
        lcl = euler_xyz_degrees(_vec3(p, "Lcl Rotation", 0.0, path, nm))
        prerot[i] = pre @ lcl
        post = _vec3(p, "PostRotation", 0.0, path, nm)
        if np.abs(post).max() > 1e-6:
            raise InvalidAsset(f"{path}: joint '{nm}' has a PostRotation, which the Momentum joint model cannot represent")
        sc = _vec3(p, "Lcl Scaling", 1.0, path, nm)
        if np.ptp(sc) > 1e-6 * max(1.0, np.abs(sc).max()) or sc[0] <= 0:
            raise InvalidAsset(f"{path}: joint '{nm}' has non-uniform or non-positive Lcl Scaling {sc.tolist()}")
        scales[i] = sc[0]

    # Mesh: the first mesh geometry that has a skin deformer.
    meshes = []
    for oid, o in byid.items():
        if o.name != "Geometry" or (len(o.props) < 3 or o.props[2] != "Mesh"):
            continue
        skins = [d for d in children.get(oid, []) if kind(d) == ("Deformer", "Skin")]
        meshes.append((oid, skins))
    skinned = [(g, s) for g, s in meshes if s]
    if not skinned:
        raise InvalidAsset(f"{path}: no skinned mesh (found {len(meshes)} mesh geometries, none with a Skin deformer)")
    if len(skinned) > 1:
        warnings.warn(f"{path}: {len(skinned)} skinned meshes; using the first")
    gid, skins = skinned[0]
    geo = byid[gid]
    gname = _name(geo)
    verts = _array(geo, "Vertices", path, gname)
    poly = _array(geo, "PolygonVertexIndex", path, gname)
    if verts is None or poly is None:
        raise InvalidAsset(f"{path}: mesh '{gname}' lacks Vertices or PolygonVertexIndex")
    if verts.size % 3 or verts.size == 0:
        raise InvalidAsset(f"{path}: mesh '{gname}' Vertices has {verts.size} values, not a multiple of 3")
    vertices = verts.astype(np.float64).reshape(-1, 3) * unit
    if not np.all(np.isfinite(vertices)):
        raise InvalidAsset(f"{path}: mesh '{gname}' has non-finite vertex positions")
    V = vertices.shape[0]
    faces, corners = _triangulate(poly, V, path, f"mesh '{gname}'")

    uvs = uv_faces = None
    le = geo.find("LayerElementUV")
    if le is not None:
        uv = _array(le, "UV", path, gname)
        mapping = (le.find("MappingInformationType").props[0] if le.find("MappingInformationType") else "")
        ref = (le.find("ReferenceInformationType").props[0] if le.find("ReferenceInformationType") else "")
        if uv is not None and uv.size and uv.size % 2 == 0:
            uvs = uv.astype(np.float32).reshape(-1, 2)
            if ref == "IndexToDirect":
                uvi = _array(le, "UVIndex", path, gname)
                if uvi is None or uvi.size != poly.size:
                    raise InvalidAsset(f"{path}: mesh '{gname}' UVIndex has {0 if uvi is None else uvi.size} entries, expected {poly.size}")
                per_corner = uvi.astype(np.int64)
            elif mapping == "ByPolygonVertex":
                per_corner = np.arange(poly.size)
            else:  # ByVertice / Direct: one UV per vertex
                per_corner = np.where(poly < 0, -poly.astype(np.int64) - 1, poly)
            if per_corner.size and (per_corner.min() < 0 or per_corner.max() >= len(uvs)):
                raise InvalidAsset(f"{path}: mesh '{gname}' UV indices out of range")
            uv_faces = per_corner[corners].astype(np.int32)

    # Skin clusters.
    bind = np.full((J, 4, 4), np.nan)
    vi_all, ji_all, w_all = [], [], []
    geom_xf: list[np.ndarray] = []
    for skin in skins:
        for cid in children.get(skin, []):
            if kind(cid) != ("Deformer", "Cluster"):
                continue
            cl = byid[cid]
            cname = _name(cl)
            links = [j for j in children.get(cid, []) if j in joint_of]
            if not links:
                raise InvalidAsset(f"{path}: skin cluster '{cname}' is not linked to a skeleton joint")
            j = joint_of[links[0]]
            tl = _matrix(cl, "TransformLink", path, cname)
            if tl is not None:
                tl[:3, 3] *= unit
                bind[j] = tl
            xf = _matrix(cl, "Transform", path, cname)
            if xf is not None:
                geom_xf.append(xf)
            idx = _array(cl, "Indexes", path, cname)
            if idx is None:
                continue
            w = _array(cl, "Weights", path, cname)
            if w is None or w.size != idx.size:
                raise InvalidAsset(f"{path}: skin cluster '{cname}' has {idx.size} Indexes but {0 if w is None else w.size} Weights")
            if idx.size and (idx.min() < 0 or idx.max() >= V):
                raise InvalidAsset(f"{path}: skin cluster '{cname}' indexes vertex {int(idx.max())} (mesh has {V})")
            if not np.all(np.isfinite(w)):
                raise InvalidAsset(f"{path}: skin cluster '{cname}' has non-finite weights")
            keep = w > 0
            vi_all.append(idx[keep].astype(np.int64))
            ji_all.append(np.full(int(keep.sum()), j, np.int64))
            w_all.append(np.clip(w[keep].astype(np.float64), 0.0, 1.0))
    if not vi_all:
        raise InvalidAsset(f"{path}: the skin of mesh '{gname}' has no weighted clusters")
    vi = np.concatenate(vi_all)
    ji = np.concatenate(ji_all)
    ww = np.concatenate(w_all)
    skin_indices, skin_weights = _pack_influences(vi, ji, ww, V, path, gname)
    # The FBX SDK's cluster Transform is the mesh's bind-time global matrix, the
    # same for every cluster. Momentum's writer stores each joint's inverse bind
    # matrix there instead (it differs per cluster) and its reader ignores it, so
    # only a shared, non-identity Transform is applied to the mesh.
    if geom_xf and all(np.allclose(x, geom_xf[0], atol=1e-9) for x in geom_xf) \
            and not np.allclose(geom_xf[0], np.eye(4), atol=1e-6):
        xf = geom_xf[0].copy()
        xf[:3, 3] *= unit
        vertices = vertices @ xf[:3, :3].T + xf[:3, 3]

    # Blendshapes.
    bs_names: list[str] = []
    bs_list: list[np.ndarray] = []
    for d in children.get(gid, []):
        if kind(d) != ("Deformer", "BlendShape"):
            continue
        for ch in children.get(d, []):
            if kind(ch) != ("Deformer", "BlendShapeChannel"):
                continue
            chname = _name(byid[ch])
            shapes = [s for s in children.get(ch, []) if kind(s) == ("Geometry", "Shape")]
            for k, sid in enumerate(shapes):
                sh = byid[sid]
                sname = _name(sh)
                si = _array(sh, "Indexes", path, sname)
                sv = _array(sh, "Vertices", path, sname)
                if si is None or sv is None or sv.size != 3 * si.size:
                    raise InvalidAsset(f"{path}: blendshape '{sname}' Indexes/Vertices sizes disagree")
                if si.size and (si.min() < 0 or si.max() >= V):
                    raise InvalidAsset(f"{path}: blendshape '{sname}' indexes vertex {int(si.max())} (mesh has {V})")
                values = sv.reshape(-1, 3).astype(np.float64) * unit
                if not np.all(np.isfinite(values)) or (values.size and np.abs(values).max() > 1e6):
                    raise InvalidAsset(f"{path}: blendshape '{sname}' has non-finite or absurd deltas")
                delta = np.zeros((V, 3), np.float32)
                delta[si.astype(np.int64)] = values
                bs_list.append(delta)
                bs_names.append(chname if len(shapes) == 1 else f"{chname}_{k}")
    blendshapes = np.stack(bs_list) if bs_list else None

    return FbxRig(joint_names=names, parents=np.array(jparent, np.int32), offsets=offsets, pre_rotations=prerot,
                  rest_scales=scales, vertices=vertices, faces=faces, uvs=uvs, uv_faces=uv_faces,
                  skin_indices=skin_indices, skin_weights=skin_weights, bind_world=bind,
                  blendshape_names=bs_names, blendshapes=blendshapes, version=version, up_axis=up_axis,
                  unit_scale=unit, mesh_name=gname, source=path)


def _pack_influences(vi: np.ndarray, ji: np.ndarray, w: np.ndarray, V: int, path: str, mesh: str
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(vertex, joint, weight) triplets → (V, K) arrays, heaviest first, at most 8, normalized."""
    # Sort by vertex, then weight descending; stable so ties keep cluster order as momentum does.
    order = np.lexsort((-w, vi))
    vi, ji, w = vi[order], ji[order], w[order]
    counts = np.bincount(vi, minlength=V)
    if np.any(counts == 0):
        bad = int(np.argmax(counts == 0))
        raise InvalidAsset(f"{path}: vertex {bad} of mesh '{mesh}' has no skin weights")
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(vi.size) - start[vi]
    keep = rank < MAX_INFLUENCES
    K = int(min(counts.max(), MAX_INFLUENCES))
    idx = np.zeros((V, K), np.int32)
    wts = np.zeros((V, K), np.float64)
    idx[vi[keep], rank[keep]] = ji[keep]
    wts[vi[keep], rank[keep]] = w[keep]
    total = wts.sum(1, keepdims=True)
    if np.any(total <= 0):
        bad = int(np.argmax(total[:, 0] <= 0))
        raise InvalidAsset(f"{path}: vertex {bad} of mesh '{mesh}' has zero total skin weight")
    return idx, (wts / total).astype(np.float32)


# -- writing -------------------------------------------------------------------------

_ID_BASE = 1_000_000  # fixed object ids: the same rig always gives the same bytes


def _p(name: str, ptype: str, label: str, flags: str, *values) -> FbxNode:
    return FbxNode("P", [name, ptype, label, flags, *values])


def _props(*ps: FbxNode) -> FbxNode:
    return FbxNode("Properties70", [], list(ps))


def _col_major(m: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(m, np.float64).T).reshape(16)


def matrix_to_euler_xyz_degrees(R: np.ndarray) -> np.ndarray:
    """Rotation matrix → FBX Euler XYZ degrees (R = Rz·Ry·Rx), also at gimbal lock (ry = ±90°)."""
    from mhr_cli.kinematics import matrix_to_euler_xyz

    R = np.asarray(R, np.float64)
    if abs(R[2, 0]) > 1.0 - 1e-10:
        # cos(ry) = 0: only rz - rx (or rz + rx) is defined; take rx = 0.
        return np.degrees([0.0, -np.sign(R[2, 0]) * np.pi / 2, np.arctan2(-R[0, 1], R[1, 1])])
    return np.degrees(matrix_to_euler_xyz(R))


def fbx_rig_nodes(rig: FbxRig, creator: str = "mhr") -> list[FbxNode]:
    """The top-level FBX nodes of a skinned, blend-shaped rig (structured like MHR's ``lod{N}.fbx``)."""
    from mhr_cli.kinematics import forward_kinematics

    J = len(rig.joint_names)
    ids = {"mesh_model": _ID_BASE + 1, "geometry": _ID_BASE + 2, "skin": _ID_BASE + 3, "blendshape": _ID_BASE + 4,
           "pose": _ID_BASE + 5}
    joint_id = [_ID_BASE + 100_000 + j for j in range(J)]
    attr_id = [_ID_BASE + 200_000 + j for j in range(J)]
    cluster_id = [_ID_BASE + 300_000 + j for j in range(J)]
    S = 0 if rig.blendshapes is None else len(rig.blendshapes)
    channel_id = [_ID_BASE + 400_000 + k for k in range(S)]
    shape_id = [_ID_BASE + 500_000 + k for k in range(S)]
    bind = rig.bind_world
    if bind is None or np.isnan(bind).any():
        bind = forward_kinematics(rig.parents, rig.offsets, rig.pre_rotations, np.zeros((1, J, 7)),
                                  rig.rest_scales).matrices()[0]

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

    objects: list[FbxNode] = []
    conns: list[tuple[int, int]] = []
    for j, name in enumerate(rig.joint_names):
        is_root = rig.parents[j] < 0
        kind = "Root" if is_root else "LimbNode"
        objects.append(FbxNode("NodeAttribute", [attr_id[j], f"{name}\x00\x01NodeAttribute", kind],
                               [FbxNode("TypeFlags", ["Null", "Skeleton", "Root"] if is_root else ["Skeleton"])]))
        pre = matrix_to_euler_xyz_degrees(rig.pre_rotations[j])
        props = [_p("RotationActive", "bool", "", "", 1), _p("InheritType", "enum", "", "", 1),
                 _p("DefaultAttributeIndex", "int", "Integer", "", 0),
                 _p("Lcl Translation", "Lcl Translation", "", "A", *map(float, rig.offsets[j]))]
        if np.abs(pre).max() > 1e-12:
            props.insert(0, _p("PreRotation", "Vector3D", "Vector", "", *map(float, pre)))
        if abs(rig.rest_scales[j] - 1.0) > 1e-12:
            props.append(_p("Lcl Scaling", "Lcl Scaling", "", "A", *([float(rig.rest_scales[j])] * 3)))
        objects.append(FbxNode("Model", [joint_id[j], f"{name}\x00\x01Model", kind], [
            FbxNode("Version", [232]), _props(*props), FbxNode("Shading", [True]), FbxNode("Culling", ["CullingOff"])]))
        conns.append((attr_id[j], joint_id[j]))
        conns.append((joint_id[j], 0 if is_root else joint_id[int(rig.parents[j])]))

    mesh_name = rig.mesh_name or "body_mesh"
    objects.append(FbxNode("Model", [ids["mesh_model"], f"{mesh_name}\x00\x01Model", "Mesh"], [
        FbxNode("Version", [232]), _props(_p("DefaultAttributeIndex", "int", "Integer", "", 0)),
        FbxNode("Shading", [True]), FbxNode("Culling", ["CullingOff"])]))
    conns.append((ids["mesh_model"], 0))
    faces = np.asarray(rig.faces, np.int32)
    poly = faces.copy()
    poly[:, 2] = -poly[:, 2] - 1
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
    objects.append(FbxNode("Geometry", [ids["geometry"], "mesh\x00\x01Geometry", "Mesh"], geo_children))
    conns.append((ids["geometry"], ids["mesh_model"]))

    objects.append(FbxNode("Deformer", [ids["skin"], "meshskinning\x00\x01Deformer", "Skin"], [
        FbxNode("Version", [101]), FbxNode("Link_DeformAcuracy", [50.0]), FbxNode("SkinningType", ["Linear"])]))
    conns.append((ids["skin"], ids["geometry"]))
    si, sw = np.asarray(rig.skin_indices), np.asarray(rig.skin_weights, np.float32)
    identity = _col_major(np.eye(4))
    for j, name in enumerate(rig.joint_names):
        sel = (si == j) & (sw > 0)
        verts = np.flatnonzero(sel.any(1)).astype(np.int32)
        weights = (sw * sel).sum(1)[verts].astype(np.float32)
        children = [FbxNode("Version", [100]), FbxNode("UserData", ["", ""])]
        if len(verts):
            children += [FbxNode("Indexes", [verts]), FbxNode("Weights", [weights])]
        children += [FbxNode("Transform", [identity]), FbxNode("TransformLink", [_col_major(bind[j])])]
        objects.append(FbxNode("Deformer", [cluster_id[j], f"skin_{name}\x00\x01SubDeformer", "Cluster"], children))
        conns.append((cluster_id[j], ids["skin"]))
        conns.append((joint_id[j], cluster_id[j]))

    if S:
        objects.append(FbxNode("Deformer", [ids["blendshape"], "blendshape\x00\x01Deformer", "BlendShape"],
                               [FbxNode("Version", [100])]))
        conns.append((ids["blendshape"], ids["geometry"]))
        for k, cname in enumerate(rig.blendshape_names):
            d = np.asarray(rig.blendshapes[k], np.float32)
            nz = np.flatnonzero(np.any(d != 0, axis=1)).astype(np.int32)
            objects.append(FbxNode("Geometry", [shape_id[k], f"{cname}\x00\x01Geometry", "Shape"], [
                FbxNode("Version", [100]), FbxNode("Indexes", [nz]), FbxNode("Vertices", [d[nz].reshape(-1)])]))
            objects.append(FbxNode("Deformer", [channel_id[k], f"{cname}\x00\x01SubDeformer", "BlendShapeChannel"], [
                FbxNode("Version", [100]), FbxNode("DeformPercent", [0.0]), FbxNode("FullWeights", [np.array([100.0])])]))
            conns.append((channel_id[k], ids["blendshape"]))
            conns.append((shape_id[k], channel_id[k]))

    pose_nodes = [FbxNode("PoseNode", [], [FbxNode("Node", [ids["mesh_model"]]), FbxNode("Matrix", [identity])])]
    pose_nodes += [FbxNode("PoseNode", [], [FbxNode("Node", [joint_id[j]]), FbxNode("Matrix", [_col_major(bind[j])])])
                   for j in range(J)]
    objects.append(FbxNode("Pose", [ids["pose"], "BindPose\x00\x01Pose", "BindPose"], [
        FbxNode("Type", ["BindPose"]), FbxNode("Version", [100]), FbxNode("NbPoseNodes", [len(pose_nodes)]), *pose_nodes]))

    return [header, FbxNode("FileId", [bytes(range(16))]), FbxNode("CreationTime", ["1970-01-01 00:00:00:000"]),
            FbxNode("Creator", [creator]), settings, documents, FbxNode("References"), definitions,
            FbxNode("Objects", [], objects),
            FbxNode("Connections", [], [FbxNode("C", ["OO", c, p]) for c, p in conns]),
            FbxNode("Takes", [], [FbxNode("Current", [""])])]


def write_fbx_rig(rig: FbxRig, path: str | Path, creator: str = "mhr") -> None:
    """Write a rig as binary FBX 7.4 (Y up, centimetres), atomically and deterministically."""
    from formats.fbx_binary import write_fbx_bytes
    from mhr_cli.io_utils import write_bytes_atomic

    write_bytes_atomic(path, write_fbx_bytes(fbx_rig_nodes(rig, creator), 7400))
