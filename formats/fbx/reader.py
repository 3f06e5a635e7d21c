"""FBX asset reader: the official MHR ``lod{N}.fbx`` files → plain arrays.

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

from mhr_cli.errors import InvalidAsset
from mhr_cli.formats.fbx.binary import FbxNode, parse_fbx, parse_fbx_bytes
from mhr_cli.rotations import euler_xyz_to_matrix
from mhr_cli.safeload import clip

MAX_INFLUENCES = 8
# Dense blendshapes and sampled curves a rig may make (MHR's LOD0: 0.2 GB and a few MB).
MAX_BLENDSHAPE_BYTES = 512 << 20
MAX_ANIMATION_SAMPLES = 4_000_000  # frames × joints
MAX_COORDINATE = 1e6            # vertex positions (cm) and UVs: beyond it a file is corrupt, not a body
MIN_JOINT_SCALE = 1e-6           # uniform joint scales within [1e-6, 1e6]
_JOINT_TYPES = ("Root", "LimbNode")


@dataclass
class FbxAsset:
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
    return euler_xyz_to_matrix(np.deg2rad(np.asarray(angles, dtype=np.float64)))


def _name(node: FbxNode) -> str:
    raw = node.props[1] if len(node.props) > 1 and isinstance(node.props[1], str) else ""
    name = raw.split("\x00", 1)[0]
    return name.rsplit(":", 1)[-1]  # strip a namespace, as momentum does


def _shown(name: str) -> str:
    """A name from the file as shown in a message: printable, at most 60 characters."""
    return clip(name, 60)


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
        raise InvalidAsset(f"{path}: property '{key}' of '{_shown(obj)}' is not a 3-vector") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InvalidAsset(f"{path}: property '{key}' of '{_shown(obj)}' is not a finite 3-vector")
    return arr


def _scalar(props: dict[str, list], key: str, default: float, path: str, owner: str) -> float:
    """A numeric Properties70 value (the first after the P header), finite; ``default`` when absent."""
    v = props.get(key.lower())
    if not v:
        return default
    x = v[0]
    if isinstance(x, (bool, int, float, np.integer, np.floating)):
        x = float(x)
        if np.isfinite(x):
            return x
    raise InvalidAsset(f"{path}: property '{key}' of '{_shown(owner)}' is not a finite number")


def _integer(props: dict[str, list], key: str, default: int, path: str, owner: str) -> int:
    x = _scalar(props, key, default, path, owner)
    if x != int(x) or abs(x) > 1 << 31:
        raise InvalidAsset(f"{path}: property '{key}' of '{_shown(owner)}' is not an integer")
    return int(x)


def _text(node: FbxNode | None, key: str) -> str:
    """The string value of a child node (``MappingInformationType`` …), '' when absent or not a string."""
    child = node.find(key) if node is not None else None
    if child is None or not child.props or not isinstance(child.props[0], str):
        return ""
    return child.props[0]


def _array(node: FbxNode | None, key: str, path: str, owner: str) -> np.ndarray | None:
    if node is None:
        return None
    child = node.find(key)
    if child is None:
        return None
    if not child.props or not isinstance(child.props[0], np.ndarray):
        raise InvalidAsset(f"{path}: '{key}' of '{_shown(owner)}' is not an array")
    return child.props[0]


def _indices(node: FbxNode | None, key: str, path: str, owner: str) -> np.ndarray | None:
    """An index array as int64: integers, or floats that are all finite whole numbers within int32
    (some exporters store indices as doubles); anything else is an error naming the array."""
    a = _array(node, key, path, owner)
    if a is None or a.dtype.kind in "iu":
        return None if a is None else a.astype(np.int64)
    if a.dtype.kind != "f":
        raise InvalidAsset(f"{path}: '{key}' of '{_shown(owner)}' is not an index array ({a.dtype})")
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(a) & (np.abs(a) < 2**31) & (a == np.round(a))
    if not ok.all():
        bad = int(np.argmin(ok))
        raise InvalidAsset(f"{path}: '{key}' of '{_shown(owner)}'[{bad}] = {float(a[bad])!r} is not an index")
    return a.astype(np.int64)


def _matrix(node: FbxNode, key: str, path: str, owner: str) -> np.ndarray | None:
    a = _array(node, key, path, owner)
    if a is None:
        return None
    if a.size != 16:
        raise InvalidAsset(f"{path}: '{key}' of '{_shown(owner)}' has {a.size} values, expected 16")
    m = a.astype(np.float64).reshape(4, 4).T  # FBX stores column-major
    if not np.all(np.isfinite(m)) or np.abs(m).max() > 1e12:
        raise InvalidAsset(f"{path}: '{key}' of '{_shown(owner)}' is not a finite matrix")
    return m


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


class _Scene:
    """The objects of an FBX document by id, and its object-object connections."""

    def __init__(self, root: FbxNode, path: str):
        self.path = path
        self.byid: dict[int, FbxNode] = {}
        for o in root.find("Objects").children:
            if o.props and isinstance(o.props[0], int):
                self.byid[o.props[0]] = o
        self.children: dict[int, list[int]] = {}
        self.parents: dict[int, list[int]] = {}
        self.property_of: dict[tuple[int, int], str] = {}  # (child, parent) → property of an OP connection
        seen = set()
        conns = root.find("Connections")
        for c in (conns.find_all("C") if conns is not None else []):
            if len(c.props) < 3 or not isinstance(c.props[1], int) or not isinstance(c.props[2], int):
                continue
            key = (c.props[1], c.props[2])
            if key in seen:  # FBX SDK writes some connections twice
                continue
            seen.add(key)
            self.children.setdefault(c.props[2], []).append(c.props[1])
            self.parents.setdefault(c.props[1], []).append(c.props[2])
            if isinstance(c.props[0], str) and c.props[0] == "OP" and len(c.props) > 3 and isinstance(c.props[3], str):
                self.property_of[key] = c.props[3]

    def kind(self, oid: int) -> tuple[str, str]:
        """(node name, object class) of an object, e.g. ("Deformer", "Skin")."""
        o = self.byid.get(oid)
        if o is None:
            return ("", "")
        return (o.name, o.props[2] if len(o.props) > 2 and isinstance(o.props[2], str) else "")

    def children_of(self, oid: int, kind: tuple[str, str]) -> list[int]:
        return [c for c in self.children.get(oid, []) if self.kind(c) == kind]

    def is_joint(self, oid: int) -> bool:
        n, t = self.kind(oid)
        return n == "Model" and t in _JOINT_TYPES


def read_fbx_asset(path: str | Path, data: bytes | None = None) -> FbxAsset:
    """Read a skinned, blend-shaped rig from a binary FBX file (or its bytes)."""
    path = str(path)
    version, root = parse_fbx_bytes(data, path) if data is not None else parse_fbx(path)
    scene = _Scene(root, path)
    up_axis, unit = _global_settings(root, path)
    order, names, jparent = _joint_order(scene)
    offsets, prerot, scales = _joint_rest(scene, order, names, unit)
    gid, skins = _skinned_geometry(scene)
    geo = scene.byid[gid]
    gname = _name(geo)
    vertices, poly, faces, corners = _mesh(geo, path, gname, unit)
    uvs, uv_faces = _uvs(geo, poly, corners, path, gname)
    V = vertices.shape[0]
    joint_of = {oid: i for i, oid in enumerate(order)}
    skin_indices, skin_weights, bind, mesh_xf = _skin(scene, skins, joint_of, V, gname, unit)
    if mesh_xf is not None:
        vertices = vertices @ mesh_xf[:3, :3].T + mesh_xf[:3, 3]
    with np.errstate(over="ignore", invalid="ignore"):
        if not (np.all(np.isfinite(vertices)) and np.all(np.isfinite(offsets))):
            raise InvalidAsset(f"{path}: joint offsets or vertex positions overflow (check UnitScaleFactor)")
    bs_names, blendshapes = _blendshapes(scene, gid, V, unit)
    return FbxAsset(joint_names=names, parents=np.array(jparent, np.int32), offsets=offsets, pre_rotations=prerot,
                    rest_scales=scales, vertices=vertices, faces=faces, uvs=uvs, uv_faces=uv_faces,
                    skin_indices=skin_indices, skin_weights=skin_weights, bind_world=bind,
                    blendshape_names=bs_names, blendshapes=blendshapes, version=version, up_axis=up_axis,
                    unit_scale=unit, mesh_name=gname, source=path)


def _global_settings(root: FbxNode, path: str) -> tuple[int, float]:
    """(up axis, unit scale factor); only Y-up files are supported."""
    up_axis, unit = 1, 1.0
    gs = root.find("GlobalSettings")
    if gs is not None:
        g = _props70(gs)
        up_axis = _integer(g, "UpAxis", 1, path, "GlobalSettings")
        unit = _scalar(g, "UnitScaleFactor", 1.0, path, "GlobalSettings")
    if up_axis != 1:
        raise InvalidAsset(f"{path}: FBX up axis is {'XYZ'[up_axis] if 0 <= up_axis < 3 else up_axis}; only Y-up rigs are supported")
    if not np.isfinite(unit) or unit <= 0:
        raise InvalidAsset(f"{path}: invalid UnitScaleFactor {unit}")
    return up_axis, unit


def _joint_order(scene: _Scene) -> tuple[list[int], list[str], list[int]]:
    """Root/LimbNode models depth first in connection order: (object ids, names, parent indices)."""
    path = scene.path
    roots = [oid for oid in scene.byid if scene.is_joint(oid)
             and not any(scene.is_joint(p) for p in scene.parents.get(oid, []))]
    if not roots:
        raise InvalidAsset(f"{path}: no skeleton (no Root/LimbNode models)")
    order: list[int] = []
    jparent: list[int] = []
    stack = [(r, -1) for r in reversed(roots)]  # keeps the file's object order among several roots
    visited = set()
    while stack:
        oid, par = stack.pop()
        if oid in visited:
            raise InvalidAsset(f"{path}: skeleton hierarchy has a cycle at '{_shown(_name(scene.byid[oid]))}'")
        visited.add(oid)
        me = len(order)
        order.append(oid)
        jparent.append(par)
        kids = [k for k in scene.children.get(oid, []) if scene.is_joint(k)]
        stack.extend((k, me) for k in reversed(kids))
    names = [_name(scene.byid[o]) for o in order]
    if len(set(names)) != len(order):
        from collections import Counter

        dup = sorted(n for n, c in Counter(names).items() if c > 1)
        raise InvalidAsset(f"{path}: duplicate joint names {[_shown(n) for n in dup[:5]]}")
    return order, names, jparent


def _joint_rest(scene: _Scene, order: list[int], names: list[str], unit: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each joint's offset (Lcl Translation), pre-rotation (PreRotation · Lcl Rotation) and uniform scale."""
    path = scene.path
    J = len(order)
    offsets = np.zeros((J, 3))
    prerot = np.zeros((J, 3, 3))
    scales = np.ones(J)
    for i, oid in enumerate(order):
        p = _props70(scene.byid[oid])
        nm = names[i]
        offsets[i] = _vec3(p, "Lcl Translation", 0.0, path, nm) * unit
        order_prop = _integer(p, "RotationOrder", 0, path, nm)
        if order_prop != 0:
            raise InvalidAsset(f"{path}: joint '{_shown(nm)}' uses rotation order {order_prop}; only XYZ is supported")
        pre = euler_xyz_degrees(_vec3(p, "PreRotation", 0.0, path, nm))
        lcl = euler_xyz_degrees(_vec3(p, "Lcl Rotation", 0.0, path, nm))
        prerot[i] = pre @ lcl
        post = _vec3(p, "PostRotation", 0.0, path, nm)
        if np.abs(post).max() > 1e-6:
            raise InvalidAsset(f"{path}: joint '{_shown(nm)}' has a PostRotation, which the Momentum joint model cannot represent")
        sc = _vec3(p, "Lcl Scaling", 1.0, path, nm)
        if np.ptp(sc) > 1e-6 * max(1.0, np.abs(sc).max()) or sc[0] <= 0:
            raise InvalidAsset(f"{path}: joint '{_shown(nm)}' has non-uniform or non-positive Lcl Scaling {sc.tolist()}")
        if not MIN_JOINT_SCALE <= sc[0] <= 1 / MIN_JOINT_SCALE:   # the bind inverse would overflow
            raise InvalidAsset(f"{path}: joint '{_shown(nm)}' has Lcl Scaling {sc[0]:.3g}, outside "
                               f"[{MIN_JOINT_SCALE:g}, {1 / MIN_JOINT_SCALE:g}]")
        scales[i] = sc[0]
    return offsets, prerot, scales


def _skinned_geometry(scene: _Scene) -> tuple[int, list[int]]:
    """The first mesh geometry that has a skin deformer, and its skins."""
    meshes = []
    for oid, o in scene.byid.items():
        if o.name != "Geometry" or len(o.props) < 3 or not isinstance(o.props[2], str) or o.props[2] != "Mesh":
            continue
        meshes.append((oid, scene.children_of(oid, ("Deformer", "Skin"))))
    skinned = [(g, s) for g, s in meshes if s]
    if not skinned:
        raise InvalidAsset(f"{scene.path}: no skinned mesh (found {len(meshes)} mesh geometries, none with a Skin deformer)")
    if len(skinned) > 1:
        warnings.warn(f"{scene.path}: {len(skinned)} skinned meshes; using the first")
    return skinned[0]


def _mesh(geo: FbxNode, path: str, gname: str, unit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, PolygonVertexIndex, triangles, polygon-vertex corner of each triangle corner)."""
    verts = _array(geo, "Vertices", path, gname)
    poly = _indices(geo, "PolygonVertexIndex", path, gname)
    if verts is None or poly is None:
        raise InvalidAsset(f"{path}: mesh '{_shown(gname)}' lacks Vertices or PolygonVertexIndex")
    if verts.size % 3 or verts.size == 0:
        raise InvalidAsset(f"{path}: mesh '{_shown(gname)}' Vertices has {verts.size} values, not a multiple of 3")
    vertices = verts.astype(np.float64).reshape(-1, 3) * unit
    if not np.all(np.isfinite(vertices)) or np.abs(vertices).max() > MAX_COORDINATE:
        raise InvalidAsset(f"{path}: mesh '{_shown(gname)}' has non-finite vertex positions or positions beyond "
                           f"±{MAX_COORDINATE:g} cm")
    faces, corners = _triangulate(poly, vertices.shape[0], path, f"mesh '{_shown(gname)}'")
    return vertices, poly, faces, corners


def _uvs(geo: FbxNode, poly: np.ndarray, corners: np.ndarray, path: str, gname: str
         ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The first UV layer as (UVs, per-triangle-corner UV indices), or (None, None)."""
    le = geo.find("LayerElementUV")
    if le is None:
        return None, None
    uv = _array(le, "UV", path, gname)
    mapping = _text(le, "MappingInformationType")
    ref = _text(le, "ReferenceInformationType")
    if uv is None or not uv.size or uv.size % 2:
        return None, None
    uvs = uv.astype(np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(uvs)) or np.abs(uvs).max() > MAX_COORDINATE:
        raise InvalidAsset(f"{path}: mesh '{_shown(gname)}' has non-finite or absurd UVs")
    uvs = uvs.astype(np.float32)
    if ref == "IndexToDirect":
        uvi = _indices(le, "UVIndex", path, gname)
        if uvi is None or uvi.size != poly.size:
            raise InvalidAsset(f"{path}: mesh '{_shown(gname)}' UVIndex has {0 if uvi is None else uvi.size} entries, expected {poly.size}")
        per_corner = uvi.astype(np.int64)
    elif mapping == "ByPolygonVertex":
        per_corner = np.arange(poly.size)
    else:  # ByVertice / Direct: one UV per vertex
        per_corner = np.where(poly < 0, -poly.astype(np.int64) - 1, poly)
    if per_corner.size and (per_corner.min() < 0 or per_corner.max() >= len(uvs)):
        raise InvalidAsset(f"{path}: mesh '{_shown(gname)}' UV indices out of range")
    return uvs, per_corner[corners].astype(np.int32)


def _skin(scene: _Scene, skins: list[int], joint_of: dict[int, int], V: int, gname: str, unit: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Skin clusters → (indices, weights, per-joint TransformLink (NaN if none), mesh transform or None)."""
    path = scene.path
    bind = np.full((len(joint_of), 4, 4), np.nan)
    vi_all, ji_all, w_all = [], [], []
    geom_xf: list[np.ndarray] = []
    for skin in skins:
        for cid in scene.children_of(skin, ("Deformer", "Cluster")):
            cl = scene.byid[cid]
            cname = _name(cl)
            links = [j for j in scene.children.get(cid, []) if j in joint_of]
            if not links:
                raise InvalidAsset(f"{path}: skin cluster '{_shown(cname)}' is not linked to a skeleton joint")
            j = joint_of[links[0]]
            tl = _matrix(cl, "TransformLink", path, cname)
            if tl is not None:
                tl[:3, 3] *= unit
                bind[j] = tl
            xf = _matrix(cl, "Transform", path, cname)
            if xf is not None:
                geom_xf.append(xf)
            idx = _indices(cl, "Indexes", path, cname)
            if idx is None:
                continue
            w = _array(cl, "Weights", path, cname)
            if w is None or w.size != idx.size:
                raise InvalidAsset(f"{path}: skin cluster '{_shown(cname)}' has {idx.size} Indexes but {0 if w is None else w.size} Weights")
            if idx.size and (idx.min() < 0 or idx.max() >= V):
                raise InvalidAsset(f"{path}: skin cluster '{_shown(cname)}' indexes vertex {int(idx.max())} (mesh has {V})")
            if not np.all(np.isfinite(w)):
                raise InvalidAsset(f"{path}: skin cluster '{_shown(cname)}' has non-finite weights")
            keep = w > 0
            vi_all.append(idx[keep].astype(np.int64))
            ji_all.append(np.full(int(keep.sum()), j, np.int64))
            w_all.append(np.clip(w[keep].astype(np.float64), 0.0, 1.0))
    if not vi_all:
        raise InvalidAsset(f"{path}: the skin of mesh '{_shown(gname)}' has no weighted clusters")
    skin_indices, skin_weights = _pack_influences(np.concatenate(vi_all), np.concatenate(ji_all),
                                                  np.concatenate(w_all), V, path, gname)
    # The FBX SDK's cluster Transform is the mesh's bind-time global matrix, the
    # same for every cluster. Momentum's writer stores each joint's inverse bind
    # matrix there instead (it differs per cluster) and its reader ignores it, so
    # only a shared, non-identity Transform is applied to the mesh.
    mesh_xf = None
    if geom_xf and all(np.allclose(x, geom_xf[0], atol=1e-9) for x in geom_xf) \
            and not np.allclose(geom_xf[0], np.eye(4), atol=1e-6):
        mesh_xf = geom_xf[0].copy()
        mesh_xf[:3, 3] *= unit
    return skin_indices, skin_weights, bind, mesh_xf


def _blendshapes(scene: _Scene, gid: int, V: int, unit: float) -> tuple[list[str], np.ndarray | None]:
    """Blendshape channels of the mesh: names and dense deltas ``(S, V, 3)`` (None without any)."""
    path = scene.path
    bs_names: list[str] = []
    bs_list: list[np.ndarray] = []
    for d in scene.children_of(gid, ("Deformer", "BlendShape")):
        for ch in scene.children_of(d, ("Deformer", "BlendShapeChannel")):
            chname = _name(scene.byid[ch])
            shapes = scene.children_of(ch, ("Geometry", "Shape"))
            for k, sid in enumerate(shapes):
                if (len(bs_list) + 1) * V * 12 > MAX_BLENDSHAPE_BYTES:  # dense (S, V, 3) float32
                    raise InvalidAsset(f"{path}: blendshapes of {V} vertices exceed {MAX_BLENDSHAPE_BYTES >> 20} MiB "
                                       f"when dense ({len(bs_list) + 1} shapes)")
                sh = scene.byid[sid]
                sname = _name(sh)
                si = _indices(sh, "Indexes", path, sname)
                sv = _array(sh, "Vertices", path, sname)
                if si is None or sv is None or sv.size != 3 * si.size:
                    raise InvalidAsset(f"{path}: blendshape '{_shown(sname)}' Indexes/Vertices sizes disagree")
                if si.size and (si.min() < 0 or si.max() >= V):
                    raise InvalidAsset(f"{path}: blendshape '{_shown(sname)}' indexes vertex {int(si.max())} (mesh has {V})")
                values = sv.reshape(-1, 3).astype(np.float64) * unit
                if not np.all(np.isfinite(values)) or (values.size and np.abs(values).max() > 1e6):
                    raise InvalidAsset(f"{path}: blendshape '{_shown(sname)}' has non-finite or absurd deltas")
                delta = np.zeros((V, 3), np.float32)
                delta[si.astype(np.int64)] = values
                bs_list.append(delta)
                bs_names.append(chname if len(shapes) == 1 else f"{chname}_{k}")
    return bs_names, (np.stack(bs_list) if bs_list else None)


# -- animation ------------------------------------------------------------------------------

KTIME_PER_SECOND = 46_186_158_000
_TIME_MODE_FPS = {1: 120.0, 2: 100.0, 3: 60.0, 4: 50.0, 5: 48.0, 6: 30.0, 7: 30.0, 8: 29.97, 9: 29.97, 10: 25.0,
                  11: 24.0, 12: 1000.0, 13: 23.976, 15: 96.0, 16: 72.0, 17: 59.94, 18: 119.88}


@dataclass
class FbxAnimation:
    """A take's joint and blendshape-channel curves, sampled at their keys."""

    fps: float
    times: np.ndarray          # (F,) seconds, every key time of the take
    joint_names: list[str]     # in the order of :func:`read_fbx_asset`
    pre_rotation: np.ndarray   # (J, 3, 3) PreRotation (the local transform is T · Rpre · R(Lcl Rotation) · S)
    translation: np.ndarray    # (F, J, 3) Lcl Translation, cm
    rotation: np.ndarray       # (F, J, 3) Lcl Rotation, degrees (XYZ order)
    scaling: np.ndarray        # (F, J, 3) Lcl Scaling
    channel_names: list[str]
    deform_percent: np.ndarray  # (F, S) DeformPercent of each blendshape channel


def read_fbx_animation(path: str | Path, data: bytes | None = None) -> FbxAnimation:
    """The first take of a rig's FBX, sampled (linearly) at every key time of its curves.

    Properties without a curve keep their value in the file; a file without a take gives one
    sample at time 0 (its static pose).
    """
    path = str(path)
    _, root = parse_fbx_bytes(data, path) if data is not None else parse_fbx(path)
    scene = _Scene(root, path)
    _, unit = _global_settings(root, path)
    order, names, _ = _joint_order(scene)
    curves = _curves_by_target(scene)
    times = np.unique(np.concatenate([t for tv in curves.values() for t, _ in tv.values()] or [np.zeros(1)]))
    F, J = len(times), len(order)
    if F * J > MAX_ANIMATION_SAMPLES:
        raise InvalidAsset(f"{path}: {F} key times × {J} joints is over the limit of {MAX_ANIMATION_SAMPLES} samples")
    if not np.all(np.isfinite(times)):
        raise InvalidAsset(f"{path}: animation key times are not finite")
    out = {prop: np.zeros((F, J, 3)) for prop in ("Lcl Translation", "Lcl Rotation", "Lcl Scaling")}
    pre = np.zeros((J, 3, 3))
    for j, oid in enumerate(order):
        props = _props70(scene.byid[oid])
        pre[j] = euler_xyz_degrees(_vec3(props, "PreRotation", 0.0, path, names[j]))
        for prop, default in (("Lcl Translation", 0.0), ("Lcl Rotation", 0.0), ("Lcl Scaling", 1.0)):
            out[prop][:, j] = _vec3(props, prop, default, path, names[j])
            for c, axis in enumerate("XYZ"):
                key = curves.get((oid, prop), {}).get(f"d|{axis}")
                if key is not None:
                    out[prop][:, j, c] = np.interp(times, *key)
    channels = [ch for d in scene.byid if scene.kind(d) == ("Deformer", "BlendShape")
                for ch in scene.children_of(d, ("Deformer", "BlendShapeChannel"))]
    percent = np.zeros((F, len(channels)))
    for k, ch in enumerate(channels):
        node = scene.byid[ch].find("DeformPercent")
        value = node.props[0] if node is not None and node.props else 0.0
        if not isinstance(value, (int, float)) or not np.isfinite(value):
            raise InvalidAsset(f"{path}: DeformPercent of '{_shown(_name(scene.byid[ch]))}' is not a finite number")
        percent[:, k] = float(value)
        key = curves.get((ch, "DeformPercent"), {}).get("d|DeformPercent")
        if key is not None:
            percent[:, k] = np.interp(times, *key)
    return FbxAnimation(_frame_rate(root, path), times, names, pre, out["Lcl Translation"] * unit, out["Lcl Rotation"],
                        out["Lcl Scaling"], [_name(scene.byid[c]) for c in channels], percent)


def _curves_by_target(scene: _Scene) -> dict[tuple[int, str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(animated object, property) → channel (``d|X`` …) → (key times in seconds, values)."""
    out: dict[tuple[int, str], dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for node_id in scene.byid:
        if scene.kind(node_id)[0] != "AnimationCurveNode":
            continue
        targets = [(p, scene.property_of.get((node_id, p))) for p in scene.parents.get(node_id, [])]
        for target, prop in targets:
            if prop is None:
                continue
            for curve_id in scene.children.get(node_id, []):
                channel = scene.property_of.get((curve_id, node_id))
                curve = scene.byid.get(curve_id)
                if channel is None or curve is None or curve.name != "AnimationCurve":
                    continue
                t = _array(curve, "KeyTime", scene.path, "AnimationCurve")
                v = _array(curve, "KeyValueFloat", scene.path, "AnimationCurve")
                if t is None or v is None or t.size != v.size or t.size == 0:
                    raise InvalidAsset(f"{scene.path}: AnimationCurve {curve_id} KeyTime/KeyValueFloat sizes disagree")
                tv = (t.astype(np.float64) / KTIME_PER_SECOND, v.astype(np.float64))
                if not (np.all(np.isfinite(tv[0])) and np.all(np.isfinite(tv[1]))):
                    raise InvalidAsset(f"{scene.path}: AnimationCurve {curve_id} has non-finite keys")
                out.setdefault((target, prop), {})[channel] = tv
    return out


def _frame_rate(root: FbxNode, path: str = "<fbx>") -> float:
    """GlobalSettings' TimeMode (or CustomFrameRate), 30 when absent."""
    gs = root.find("GlobalSettings")
    g = _props70(gs) if gs is not None else {}
    mode = _integer(g, "TimeMode", 0, path, "GlobalSettings")
    custom = _scalar(g, "CustomFrameRate", -1.0, path, "GlobalSettings")
    if mode == 14 and custom > 0:
        return custom
    return _TIME_MODE_FPS.get(mode, custom if custom > 0 else 30.0)


def _pack_influences(vi: np.ndarray, ji: np.ndarray, w: np.ndarray, V: int, path: str, mesh: str
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(vertex, joint, weight) triplets → (V, K) arrays, heaviest first, at most 8, normalized."""
    # Sort by vertex, then weight descending; stable so ties keep cluster order as momentum does.
    order = np.lexsort((-w, vi))
    vi, ji, w = vi[order], ji[order], w[order]
    counts = np.bincount(vi, minlength=V)
    if np.any(counts == 0):
        bad = int(np.argmax(counts == 0))
        raise InvalidAsset(f"{path}: vertex {bad} of mesh '{_shown(mesh)}' has no skin weights")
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
        raise InvalidAsset(f"{path}: vertex {bad} of mesh '{_shown(mesh)}' has zero total skin weight")
    return idx, (wts / total).astype(np.float32)
