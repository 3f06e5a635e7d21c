"""An independent reader and evaluator of binary FBX 7.x files, for the interoperability tests.

Written from the FBX binary format documentation (the node-record layout Blender's developers
published, the FBX SDK reference) and the FBX SDK's transform semantics, and sharing no code with
``formats/``: the point is to read our FBX files the way third-party programs do, not the way our
writer thinks they should be read.

File layout: a 27-byte header (magic, version), then node records. Before 7500 a record starts
with three uint32 (end offset, property count, property bytes); from 7500 on with three uint64.
Properties: ``Y`` int16, ``C`` bool, ``I`` int32, ``F`` float32, ``D`` float64, ``L`` int64,
``f d l i b`` arrays (uint32 length, encoding 0 raw / 1 zlib, uint32 byte count), ``S`` string,
``R`` raw bytes. Object names are ``name\\x00\\x01Class``.

Scene semantics (FBX SDK):

* node local matrix ``T · Roff · Rp · Rpre · R · Rpost⁻¹ · Rp⁻¹ · Soff · Sp · S · Sp⁻¹``; Euler
  angles in degrees, ``RotationOrder`` ``XYZ`` meaning ``Rz · Ry · Rx``; pre/post rotations are
  always XYZ. ``RotationActive`` false makes the SDK (and Blender) ignore ``RotationOrder``,
  ``PreRotation`` and ``PostRotation``; ``honour_rotation_active=False`` reads them anyway
  (what assimp does);
* world = parent world · local (``InheritType`` 0, RrSs); type 2 (Rrs) drops the parent's own
  local scaling first; type 1 (RSrs) composes rotation and scale separately;
* property values: the object's ``Properties70``, else its class template in ``Definitions``,
  else the SDK default; animated properties from ``AnimationCurveNode``\\s connected (``OP``) to
  the object with the property's name, one ``AnimationCurve`` per channel ``d|X``/``d|Y``/``d|Z``
  (or ``d|DeformPercent``), the curve node's own ``d|…`` value where a channel has no curve;
* curves: ``KeyTime`` in ticks (46186158000 per second), ``KeyValueFloat``, interpolation from
  ``KeyAttrFlags`` (constant 0x2 — with 0x100 "next" —, linear 0x4, cubic 0x8 as a Hermite
  spline on the stored slopes, weights ignored), the first/last value held outside the keys;
* skinning as the SDK's ViewScene sample: ``v' = Σ_c w_c · Global(link_c, t) · TransformLink_c⁻¹
  · Transform_c · v``, ``Normalize`` clusters divided by the total weight, unweighted vertices
  left at the mesh's own world transform (times its geometric transform);
* blendshapes before skinning: a channel's ``DeformPercent`` p (percent) blends its shapes'
  deltas piecewise-linearly over ``FullWeights`` (one shape: ``p / FullWeights[0] · δ``, signed
  and unbounded).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
TICKS_PER_SECOND = 46186158000
ARRAY_DTYPES = {"f": "<f4", "d": "<f8", "l": "<i8", "i": "<i4", "b": "?"}
SCALARS = {"Y": "<h", "C": "?", "I": "<i", "F": "<f", "D": "<d", "L": "<q"}
# FbxTime::EMode → frames per second (0 is the SDK's default mode, 30 fps; 14 is CustomFrameRate)
TIME_MODES = {0: 30.0, 1: 120.0, 2: 100.0, 3: 60.0, 4: 50.0, 5: 48.0, 6: 30.0, 7: 30.0, 8: 30000 / 1001,
              9: 30000 / 1001, 10: 25.0, 11: 24.0, 12: 1000.0, 13: 24000 / 1001, 15: 96.0, 16: 72.0,
              17: 60000 / 1001, 18: 120000 / 1001}
EULER_ORDERS = {0: "XYZ", 1: "XZY", 2: "YZX", 3: "YXZ", 4: "ZXY", 5: "ZYX", 6: "XYZ"}  # 6: eSphericXYZ
JOINT_TYPES = ("LimbNode", "Root")
INTERP_CONSTANT, INTERP_LINEAR, INTERP_CUBIC, CONSTANT_NEXT = 0x2, 0x4, 0x8, 0x100

# SDK defaults for the properties this reader evaluates (used when neither object nor template has them)
NODE_DEFAULTS: dict[str, Any] = {
    "Lcl Translation": (0.0, 0.0, 0.0), "Lcl Rotation": (0.0, 0.0, 0.0), "Lcl Scaling": (1.0, 1.0, 1.0),
    "PreRotation": (0.0, 0.0, 0.0), "PostRotation": (0.0, 0.0, 0.0), "RotationOffset": (0.0, 0.0, 0.0),
    "RotationPivot": (0.0, 0.0, 0.0), "ScalingOffset": (0.0, 0.0, 0.0), "ScalingPivot": (0.0, 0.0, 0.0),
    "GeometricTranslation": (0.0, 0.0, 0.0), "GeometricRotation": (0.0, 0.0, 0.0),
    "GeometricScaling": (1.0, 1.0, 1.0), "RotationOrder": 0, "RotationActive": 0, "InheritType": 0,
}


class FbxFormatError(ValueError):
    """The bytes are not a binary FBX file this reader understands."""


# -- the node tree -------------------------------------------------------------------------------

@dataclass
class FbxNode:
    """One node record: name, typed properties (``types`` holds their type codes) and children."""

    name: str
    props: list[Any]
    types: str
    children: list["FbxNode"] = field(default_factory=list)

    def find(self, name: str) -> "FbxNode | None":
        for c in self.children:
            if c.name == name:
                return c
        return None

    def find_all(self, name: str) -> list["FbxNode"]:
        return [c for c in self.children if c.name == name]

    def value(self, name: str, default: Any = None) -> Any:
        """The first property of child ``name`` (arrays as numpy arrays)."""
        c = self.find(name)
        return default if c is None or not c.props else c.props[0]

    def walk(self) -> Iterator["FbxNode"]:
        yield self
        for c in self.children:
            yield from c.walk()


@dataclass
class FbxDocument:
    version: int
    root: FbxNode                 # a nameless node holding the top-level records
    wide_headers: bool            # 64-bit record headers (version >= 7500)
    compressed_arrays: int        # how many array properties were zlib-compressed


class _Reader:
    def __init__(self, data: bytes):
        self.data = data
        self.compressed = 0

    def node(self, pos: int, wide: bool) -> tuple[FbxNode | None, int]:
        head = "<QQQ" if wide else "<III"
        size = struct.calcsize(head)
        if pos + size + 1 > len(self.data):
            raise FbxFormatError(f"truncated node record at {pos}")
        end, nprops, plen = struct.unpack_from(head, self.data, pos)
        name_len = self.data[pos + size]
        if end == 0:  # the null record closing a list of children
            return None, pos + size + 1
        if end > len(self.data) or end <= pos:
            raise FbxFormatError(f"bad end offset {end} in the node record at {pos}")
        p = pos + size + 1
        name = self.data[p:p + name_len].decode("utf-8", "replace")
        p += name_len
        props, types = [], []
        for _ in range(nprops):
            value, code, p = self.prop(p)
            props.append(value)
            types.append(code)
        node = FbxNode(name, props, "".join(types))
        if p < end:  # children up to the null record
            while p < end:
                child, p = self.node(p, wide)
                if child is None:
                    break
                node.children.append(child)
        if p != end:
            raise FbxFormatError(f"node {name!r} at {pos}: records end at {p}, header says {end}")
        return node, end

    def prop(self, p: int) -> tuple[Any, str, int]:
        code = chr(self.data[p])
        p += 1
        if code in SCALARS:
            fmt = SCALARS[code]
            (v,) = struct.unpack_from(fmt, self.data, p)
            return (bool(v) if code == "C" else v), code, p + struct.calcsize(fmt)
        if code in ARRAY_DTYPES:
            length, encoding, nbytes = struct.unpack_from("<III", self.data, p)
            p += 12
            raw = self.data[p:p + nbytes]
            if encoding == 1:
                raw = zlib.decompress(raw)
                self.compressed += 1
            elif encoding != 0:
                raise FbxFormatError(f"unknown array encoding {encoding}")
            dtype = np.dtype(ARRAY_DTYPES[code])
            if len(raw) != length * dtype.itemsize:
                raise FbxFormatError(f"array of {length} {code} holds {len(raw)} bytes")
            return np.frombuffer(raw, dtype).copy(), code, p + nbytes
        if code in "SR":
            (n,) = struct.unpack_from("<I", self.data, p)
            raw = self.data[p + 4:p + 4 + n]
            return (raw.decode("utf-8", "replace") if code == "S" else bytes(raw)), code, p + 4 + n
        raise FbxFormatError(f"unknown property type {code!r} at {p - 1}")


def parse_fbx(path: str | Path) -> FbxDocument:
    """The node tree of a binary FBX file (ASCII FBX is refused)."""
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise FbxFormatError(f"{path}: not a binary FBX file (ASCII FBX is not supported)")
    (version,) = struct.unpack_from("<I", data, 23)
    wide = version >= 7500
    reader = _Reader(data)
    root = FbxNode("", [], "")
    pos = 27
    while pos < len(data):
        node, pos = reader.node(pos, wide)
        if node is None:
            break
        root.children.append(node)
    return FbxDocument(version, root, wide, reader.compressed)


def write_fbx_document(doc: FbxDocument, path: str | Path, version: int | None = None,
                       compress: bool | None = None) -> None:
    """Serialise a node tree back to binary FBX (record headers of ``version``, default the
    document's; arrays zlib-compressed when ``compress``, default: those of 128+ bytes). Lets tests
    rewrite a file (say, change its ids) and see what third-party readers make of the result."""
    version = doc.version if version is None else version
    wide = version >= 7500
    head = "<QQQ" if wide else "<III"
    null = bytes(struct.calcsize(head) + 1)
    out = bytearray(MAGIC + struct.pack("<I", version))

    def prop(value: Any, code: str) -> bytes:
        if code in SCALARS:
            return code.encode() + struct.pack(SCALARS[code], value)
        if code in ARRAY_DTYPES:
            raw = np.ascontiguousarray(value, np.dtype(ARRAY_DTYPES[code])).tobytes()
            packed = compress if compress is not None else len(raw) >= 128
            body = zlib.compress(raw) if packed else raw
            return code.encode() + struct.pack("<III", len(value), int(packed), len(body)) + body
        data = value.encode("utf-8") if code == "S" else bytes(value)
        return code.encode() + struct.pack("<I", len(data)) + data

    def node(n: FbxNode) -> None:
        start = len(out)
        props = b"".join(prop(v, c) for v, c in zip(n.props, n.types))
        name = n.name.encode("utf-8")
        out.extend(bytes(struct.calcsize(head)) + bytes([len(name)]) + name + props)
        for c in n.children:
            node(c)
        if n.children or not n.props:
            out.extend(null)
        struct.pack_into(head, out, start, len(out), len(n.props), len(props))

    for n in doc.root.children:
        node(n)
    out.extend(null)
    # footer as the SDK writes it: a 16-byte id, padding to 16, the version, 120 zeros, the magic end
    out.extend(bytes.fromhex("fa bc ab 09 d0 c8 d4 66 b1 76 fb 83 1c f7 26 7e") + bytes(4))
    out.extend(bytes((16 - len(out) % 16) % 16))
    out.extend(struct.pack("<I", version) + bytes(120)
               + bytes.fromhex("f8 5a 8c 6a de f5 d9 7e ec e9 0c e3 75 8f 29 0b"))
    Path(path).write_bytes(bytes(out))


# -- objects and properties ------------------------------------------------------------------------

def split_name(full: str) -> tuple[str, str]:
    """``"name\\x00\\x01Class"`` → (name, class)."""
    if "\x00\x01" in full:
        name, cls = full.split("\x00\x01", 1)
        return name, cls
    if "::" in full:  # the ASCII spelling, "Class::name"
        cls, name = full.split("::", 1)
        return name, cls
    return full, ""


def read_properties70(node: FbxNode | None) -> dict[str, tuple[str, Any]]:
    """``Properties70`` → {name: (type, value)}; a vector's value is a tuple."""
    out: dict[str, tuple[str, Any]] = {}
    if node is None:
        return out
    for p in node.find_all("P"):
        name, ptype = p.props[0], p.props[1]
        vals = p.props[4:]
        out[name] = (ptype, vals[0] if len(vals) == 1 else tuple(vals) if vals else None)
    return out


@dataclass
class FbxObject:
    id: int
    cls: str            # the record name: Model, Geometry, Deformer, AnimationCurve, …
    name: str
    subclass: str       # LimbNode, Mesh, Skin, Cluster, BlendShapeChannel, Shape, …
    node: FbxNode
    properties: dict[str, tuple[str, Any]]
    template: dict[str, tuple[str, Any]]
    id_type: str        # the id's property type code: "L" in real files

    def prop(self, name: str, default: Any = None) -> Any:
        """Static value: the object's Properties70, else the class template, else ``default``."""
        if name in self.properties:
            return self.properties[name][1]
        if name in self.template:
            return self.template[name][1]
        return default


@dataclass
class Connection:
    kind: str           # "OO" or "OP"
    child: int
    parent: int
    prop: str | None    # OP: the parent's property the child drives
    types: str          # the record's property types, e.g. "SLL" or "SLLS"


@dataclass
class Curve:
    times: np.ndarray   # seconds
    values: np.ndarray
    flags: np.ndarray   # per key interpolation flags
    right_slope: np.ndarray
    next_left_slope: np.ndarray
    default: float

    def __call__(self, t: float) -> float:
        times, vals = self.times, self.values
        if len(times) == 0:
            return self.default
        if t <= times[0]:
            return float(vals[0])
        if t >= times[-1]:
            return float(vals[-1])
        j = int(np.searchsorted(times, t, side="right"))
        i = j - 1
        dt = times[j] - times[i]
        u = (t - times[i]) / dt
        f = int(self.flags[i])
        if f & INTERP_CONSTANT:
            return float(vals[j] if f & CONSTANT_NEXT else vals[i])
        if f & INTERP_CUBIC:
            h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
            h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
            return float(h00 * vals[i] + h10 * dt * self.right_slope[i] + h01 * vals[j]
                         + h11 * dt * self.next_left_slope[i])
        return float((1 - u) * vals[i] + u * vals[j])


@dataclass
class Cluster:
    """A skin cluster. The file's ``Transform`` is stored in bone space (geometry → bone at bind,
    ``TransformLink⁻¹ · mesh world``, as the FBX SDK writes it), while the SDK's API
    (``GetTransformMatrix``) reports the mesh's world matrix at bind: ``transform`` is the latter,
    ``TransformLink · Transform(file)``, so ``Global(link) · TransformLink⁻¹ · transform`` is the
    SDK's cluster matrix."""

    link: str               # the bone model's name
    link_id: int
    indexes: np.ndarray
    weights: np.ndarray
    transform_file: np.ndarray  # (4, 4) the record "Transform": geometry → bone at bind
    transform_link: np.ndarray  # (4, 4) "TransformLink": bone world at bind
    mode: str

    @property
    def transform(self) -> np.ndarray:
        """The mesh's world matrix at bind (FbxCluster::GetTransformMatrix)."""
        return self.transform_link @ self.transform_file


@dataclass
class BlendShapeChannel:
    id: int
    name: str
    deform_percent: float
    full_weights: np.ndarray        # percent, one per shape
    shapes: list[tuple[str, np.ndarray, np.ndarray]]   # (shape name, indexes, (n, 3) deltas)


@dataclass
class FbxMesh:
    model: str              # the Mesh model's name
    model_id: int
    geometry_id: int
    vertices: np.ndarray    # (V, 3) control points
    polygon_vertex_index: np.ndarray
    clusters: list[Cluster]
    channels: list[BlendShapeChannel]
    layers: dict[str, dict]  # LayerElementNormal/UV/…: {"mapping", "reference", "data", "index"}

    @property
    def polygons(self) -> list[np.ndarray]:
        """Control-point indices per polygon (a negative index ``~i`` ends a polygon)."""
        pvi = self.polygon_vertex_index.astype(np.int64)
        ends = np.flatnonzero(pvi < 0)
        idx = np.where(pvi < 0, ~pvi, pvi)
        return np.split(idx, ends + 1)[:-1]

    @property
    def polygon_vertices(self) -> np.ndarray:
        """The control point of each polygon corner (``PolygonVertexIndex`` decoded)."""
        pvi = self.polygon_vertex_index.astype(np.int64)
        return np.where(pvi < 0, ~pvi, pvi)

    def layer_per_corner(self, element: str = "LayerElementNormal") -> np.ndarray:
        """A layer element's data expanded to one row per polygon corner, whatever its mapping."""
        layer = self.layers[element]
        data, index = layer["data"], layer["index"]
        corners = self.polygon_vertices
        mapping, ref = layer["mapping"], layer["reference"]
        if mapping == "ByPolygonVertex":
            rows = np.arange(len(corners))
        elif mapping in ("ByVertice", "ByVertex", "ByControlPoint"):
            rows = corners
        elif mapping == "ByPolygon":
            sizes = [len(p) for p in self.polygons]
            rows = np.repeat(np.arange(len(sizes)), sizes)
        elif mapping == "AllSame":
            rows = np.zeros(len(corners), np.int64)
        else:
            raise FbxFormatError(f"{element}: unknown mapping {mapping}")
        if ref == "IndexToDirect":
            rows = index[rows]
        return data[rows]


class FbxScene:
    """A parsed FBX scene: objects, connections, settings, and its evaluation (see the module doc)."""

    def __init__(self, doc: FbxDocument, path: Path | None = None, honour_rotation_active: bool = True):
        self.doc = doc
        self.path = path
        self.honour_rotation_active = honour_rotation_active
        root = doc.root
        self.templates: dict[str, dict[str, tuple[str, Any]]] = {}
        defs = root.find("Definitions")
        if defs is not None:
            for ot in defs.find_all("ObjectType"):
                tmpl = ot.find("PropertyTemplate")
                if tmpl is not None:
                    self.templates[ot.props[0]] = read_properties70(tmpl.find("Properties70"))
        gs = root.find("GlobalSettings")
        self.global_settings = {k: v for k, (_, v) in read_properties70(gs.find("Properties70") if gs else None).items()}
        self.objects: dict[int, FbxObject] = {}
        objs = root.find("Objects")
        for n in (objs.children if objs else []):
            name, _ = split_name(n.props[1]) if len(n.props) > 1 and isinstance(n.props[1], str) else ("", "")
            sub = n.props[2] if len(n.props) > 2 and isinstance(n.props[2], str) else ""
            oid = int(n.props[0])
            self.objects[oid] = FbxObject(oid, n.name, name, sub, n, read_properties70(n.find("Properties70")),
                                          self.templates.get(n.name, {}), n.types[:1])
        self.connections: list[Connection] = []
        conns = root.find("Connections")
        for c in (conns.find_all("C") if conns else []):
            kind = c.props[0]
            prop = c.props[3] if kind == "OP" and len(c.props) > 3 else None
            self.connections.append(Connection(kind, int(c.props[1]), int(c.props[2]), prop, c.types))
        self._children: dict[int, list[Connection]] = {}
        self._parents: dict[int, list[Connection]] = {}
        # The SDK makes a connection once however often it is listed (real MHR files list the
        # Skin and BlendShape → Geometry links twice); count the repeats, connect once.
        seen: set[tuple] = set()
        self.duplicate_connections = 0
        for c in self.connections:
            key = (c.kind, c.child, c.parent, c.prop)
            if key in seen:
                self.duplicate_connections += 1
                continue
            seen.add(key)
            self._children.setdefault(c.parent, []).append(c)
            self._parents.setdefault(c.child, []).append(c)
        self._curves: dict[tuple[int, str], dict[str, Curve | float]] = {}
        self._build_models()
        self._build_animation()
        self.meshes = self._build_meshes()

    # structure ------------------------------------------------------------------------------
    @property
    def version(self) -> int:
        return self.doc.version

    def objects_of(self, cls: str, subclass: str | None = None) -> list[FbxObject]:
        return [o for o in self.objects.values() if o.cls == cls and (subclass is None or o.subclass == subclass)]

    def count(self, cls: str, subclass: str | None = None) -> int:
        return len(self.objects_of(cls, subclass))

    def children_of(self, oid: int, cls: str | None = None) -> list[FbxObject]:
        return self._linked([c.child for c in self._children.get(oid, [])], cls)

    def parents_of(self, oid: int, cls: str | None = None) -> list[FbxObject]:
        return self._linked([c.parent for c in self._parents.get(oid, [])], cls)

    def _linked(self, ids: list[int], cls: str | None) -> list[FbxObject]:
        """The objects of ``ids`` that exist (of class ``cls``, if given), in order."""
        return [o for i in ids if (o := self.objects.get(i)) is not None and (cls is None or o.cls == cls)]

    @property
    def id_types(self) -> set[str]:
        """The property type codes used for object ids (a real FBX 7.x file: {"L"})."""
        return {o.id_type for o in self.objects.values()}

    @property
    def connection_types(self) -> set[str]:
        """The property type strings of the connection records (real files: "SLL", "SLLS")."""
        return {c.types for c in self.connections}

    # settings -------------------------------------------------------------------------------
    @property
    def unit_scale_factor(self) -> float:
        """Centimetres per file unit (``UnitScaleFactor``; FBX's native unit is the cm)."""
        return float(self.global_settings.get("UnitScaleFactor", 1.0))

    @property
    def up_axis(self) -> tuple[int, int]:
        return int(self.global_settings.get("UpAxis", 1)), int(self.global_settings.get("UpAxisSign", 1))

    @property
    def frame_rate(self) -> float:
        mode = int(self.global_settings.get("TimeMode", 0))
        if mode == 14:
            return float(self.global_settings.get("CustomFrameRate", 30.0))
        return TIME_MODES.get(mode, 30.0)

    def frame_time(self, frame: float) -> float:
        return float(frame) / self.frame_rate

    @property
    def time_span(self) -> tuple[float, float]:
        """The scene's ``TimeSpanStart``/``TimeSpanStop`` in seconds."""
        return (int(self.global_settings.get("TimeSpanStart", 0)) / TICKS_PER_SECOND,
                int(self.global_settings.get("TimeSpanStop", 0)) / TICKS_PER_SECOND)

    # models ----------------------------------------------------------------------------------
    def _build_models(self) -> None:
        self.models: dict[int, FbxObject] = {o.id: o for o in self.objects_of("Model")}
        self.model_parent: dict[int, int | None] = {}
        for mid in self.models:
            parents = [c.parent for c in self._parents.get(mid, []) if c.kind == "OO" and c.parent in self.models]
            self.model_parent[mid] = parents[0] if parents else None
        self.by_name: dict[str, int] = {}
        for mid, m in self.models.items():
            self.by_name.setdefault(m.name, mid)
        order: list[int] = []
        seen: set[int] = set()

        def visit(mid: int) -> None:
            if mid in seen:
                return
            p = self.model_parent[mid]
            if p is not None:
                visit(p)
            seen.add(mid)
            order.append(mid)

        for mid in self.models:
            visit(mid)
        self.model_order = order

    @property
    def joints(self) -> list[str]:
        """Names of the skeleton models (``LimbNode`` and ``Root``), parents first."""
        return [self.models[m].name for m in self.model_order if self.models[m].subclass in JOINT_TYPES]

    def parent_name(self, name: str) -> str | None:
        p = self.model_parent[self.by_name[name]]
        return None if p is None else self.models[p].name

    # animation -------------------------------------------------------------------------------
    def _build_animation(self) -> None:
        self.stacks = self.objects_of("AnimationStack")
        # the first stack's layers (what every importer plays by default)
        layers: set[int] = set()
        if self.stacks:
            layers = {o.id for o in self.children_of(self.stacks[0].id, "AnimationLayer")}
        for cn in self.objects_of("AnimationCurveNode"):
            if layers and not any(p.id in layers for p in self.parents_of(cn.id, "AnimationLayer")):
                continue
            channels: dict[str, Curve | float] = {k[2:]: v for k, (_, v) in cn.properties.items() if k.startswith("d|")}
            for c in self._children.get(cn.id, []):
                curve = self.objects.get(c.child)
                if curve is None or curve.cls != "AnimationCurve" or c.prop is None:
                    continue
                channels[c.prop[2:] if c.prop.startswith("d|") else c.prop] = _curve(curve)
            for c in self._parents.get(cn.id, []):
                if c.kind == "OP" and c.prop:
                    self._curves[(c.parent, c.prop)] = channels

    def animated(self, oid: int, prop: str) -> bool:
        return (oid, prop) in self._curves

    @property
    def num_curves(self) -> int:
        return self.count("AnimationCurve")

    def prop_at(self, oid: int, prop: str, time_s: float | None, default: Any = None) -> Any:
        """A property's value at ``time_s`` (static when ``None`` or not animated)."""
        obj = self.objects[oid]
        base = obj.prop(prop, NODE_DEFAULTS.get(prop, default))
        chans = self._curves.get((oid, prop))
        if chans is None or time_s is None:
            return base
        if isinstance(base, tuple):
            out = []
            for axis, b in zip("XYZ", base):
                ch = chans.get(axis, b)
                out.append(ch(time_s) if isinstance(ch, Curve) else float(ch))
            return tuple(out)
        key = prop if prop in chans else next(iter(chans), None)
        ch = chans.get(key, base) if key is not None else base
        return ch(time_s) if isinstance(ch, Curve) else float(ch)

    def curve_times(self) -> np.ndarray:
        """All key times (seconds) of the first stack's curves."""
        ts = [c.times for chans in self._curves.values() for c in chans.values() if isinstance(c, Curve)]
        return np.unique(np.concatenate(ts)) if ts else np.zeros(0)

    # transforms --------------------------------------------------------------------------------
    def local_matrix(self, mid: int, time_s: float | None = None) -> np.ndarray:
        """The SDK local matrix of model ``mid``: T·Roff·Rp·Rpre·R·Rpost⁻¹·Rp⁻¹·Soff·Sp·S·Sp⁻¹."""
        get = lambda name: np.array(self.prop_at(mid, name, time_s), np.float64)  # noqa: E731
        active = bool(self.prop_at(mid, "RotationActive", None)) or not self.honour_rotation_active
        order = EULER_ORDERS.get(int(self.prop_at(mid, "RotationOrder", None)), "XYZ") if active else "XYZ"
        T = _translation(get("Lcl Translation"))
        R = _euler(get("Lcl Rotation"), order)
        Rpre = _euler(get("PreRotation"), "XYZ") if active else np.eye(4)
        Rpost = _euler(get("PostRotation"), "XYZ") if active else np.eye(4)
        Roff, Rp = _translation(get("RotationOffset")), _translation(get("RotationPivot"))
        Soff, Sp = _translation(get("ScalingOffset")), _translation(get("ScalingPivot"))
        S = np.diag([*get("Lcl Scaling"), 1.0])
        return T @ Roff @ Rp @ Rpre @ R @ np.linalg.inv(Rpost) @ np.linalg.inv(Rp) @ Soff @ Sp @ S @ np.linalg.inv(Sp)

    def geometric_matrix(self, mid: int) -> np.ndarray:
        """The model's geometric transform (applies to its geometry only, not inherited)."""
        get = lambda name: np.array(self.prop_at(mid, name, None), np.float64)  # noqa: E731
        return (_translation(get("GeometricTranslation")) @ _euler(get("GeometricRotation"), "XYZ")
                @ np.diag([*get("GeometricScaling"), 1.0]))

    def global_matrices(self, time_s: float | None = None) -> dict[int, np.ndarray]:
        """Model id → world matrix at ``time_s`` seconds (``None``: the static properties)."""
        out: dict[int, np.ndarray] = {}
        for mid in self.model_order:
            local = self.local_matrix(mid, time_s)
            p = self.model_parent[mid]
            if p is None:
                out[mid] = local
                continue
            parent = out[p]
            inherit = int(self.prop_at(mid, "InheritType", None))
            if inherit == 2:  # Rrs: the parent's own scaling does not reach the child
                ps = np.array(self.prop_at(p, "Lcl Scaling", time_s), np.float64)
                out[mid] = parent @ np.diag([*(1.0 / ps), 1.0]) @ local
            elif inherit == 1:  # RSrs: rotations and scalings compose separately
                pr, ps = _polar(parent[:3, :3])
                lr, ls = _polar(local[:3, :3])
                m = np.eye(4)
                m[:3, :3] = pr @ lr @ ps @ ls
                m[:3, 3] = (parent @ np.r_[local[:3, 3], 1.0])[:3]
                out[mid] = m
            else:
                out[mid] = parent @ local
        return out

    def world_joints(self, time_s: float | None = None, *, frame: float | None = None,
                     types: tuple[str, ...] = ("LimbNode", "Root")) -> dict[str, np.ndarray]:
        """Joint name → (4, 4) world matrix at ``time_s`` seconds (or at ``frame`` of the scene's rate).

        ``types``: the model subclasses to include (add ``"Null"``/``"Mesh"`` for those models)."""
        if frame is not None:
            time_s = self.frame_time(frame)
        g = self.global_matrices(time_s)
        return {self.models[m].name: g[m] for m in self.model_order if self.models[m].subclass in types}

    def bind_pose(self) -> dict[str, np.ndarray]:
        """The BindPose's node matrices by model name."""
        out: dict[str, np.ndarray] = {}
        for pose in self.objects_of("Pose"):
            if pose.subclass != "BindPose":
                continue
            for pn in pose.node.find_all("PoseNode"):
                mid = int(pn.value("Node"))
                if mid in self.models:
                    out[self.models[mid].name] = _matrix(pn.value("Matrix"))
        return out

    # geometry --------------------------------------------------------------------------------
    def _build_meshes(self) -> list[FbxMesh]:
        meshes = []
        for geo in self.objects_of("Geometry", "Mesh"):
            models = self.parents_of(geo.id, "Model")
            model = models[0] if models else None
            verts = np.asarray(geo.node.value("Vertices", np.zeros(0)), np.float64).reshape(-1, 3)
            pvi = np.asarray(geo.node.value("PolygonVertexIndex", np.zeros(0, np.int32)))
            layers = {}
            for n in geo.node.children:
                if not n.name.startswith("LayerElement") or n.name == "LayerElement":
                    continue
                data_name = {"LayerElementNormal": "Normals", "LayerElementUV": "UV",
                             "LayerElementBinormal": "Binormals", "LayerElementTangent": "Tangents",
                             "LayerElementColor": "Colors", "LayerElementMaterial": "Materials"}.get(n.name)
                if data_name is None:
                    continue
                width = {"UV": 2, "Colors": 4, "Materials": 1}.get(data_name, 3)
                data = n.value(data_name)
                idx_name = {"Normals": "NormalsIndex", "UV": "UVIndex", "Colors": "ColorIndex",
                            "Binormals": "BinormalsIndex", "Tangents": "TangentsIndex"}.get(data_name, "")
                layers.setdefault(n.name, {
                    "mapping": n.value("MappingInformationType", ""),
                    "reference": n.value("ReferenceInformationType", "Direct"),
                    "data": None if data is None else np.asarray(data).reshape(-1, width),
                    "index": None if n.find(idx_name) is None else np.asarray(n.value(idx_name), np.int64),
                })
            clusters, channels = [], []
            for d in self.children_of(geo.id, "Deformer"):
                if d.subclass == "Skin":
                    for cl in self.children_of(d.id, "Deformer"):
                        if cl.subclass != "Cluster":
                            continue
                        links = [o for o in self.children_of(cl.id, "Model")]
                        if not links:
                            continue
                        n = cl.node
                        clusters.append(Cluster(
                            links[0].name, links[0].id,
                            np.asarray(n.value("Indexes", np.zeros(0, np.int32)), np.int64),
                            np.asarray(n.value("Weights", np.zeros(0)), np.float64),
                            _matrix(n.value("Transform")) if n.find("Transform") else np.eye(4),
                            _matrix(n.value("TransformLink")) if n.find("TransformLink") else np.eye(4),
                            n.value("Mode", "Normalize") or "Normalize"))
                elif d.subclass == "BlendShape":
                    for ch in self.children_of(d.id, "Deformer"):
                        if ch.subclass != "BlendShapeChannel":
                            continue
                        shapes = []
                        for sh in self.children_of(ch.id, "Geometry"):
                            shapes.append((sh.name, np.asarray(sh.node.value("Indexes", np.zeros(0, np.int32)), np.int64),
                                           np.asarray(sh.node.value("Vertices", np.zeros(0)), np.float64).reshape(-1, 3)))
                        # one full weight per shape; Blender writes one per shape *vertex*: the
                        # SDK reads the first len(shapes), and so does this reader
                        full = np.asarray(ch.node.value("FullWeights", np.zeros(0)), np.float64)[:len(shapes)]
                        full = np.r_[full, np.full(len(shapes) - len(full), 100.0)]
                        percent = ch.prop("DeformPercent", None)
                        if percent is None:
                            percent = ch.node.value("DeformPercent", 0.0)
                        channels.append(BlendShapeChannel(ch.id, ch.name, float(percent), full, shapes))
            meshes.append(FbxMesh(model.name if model else geo.name, model.id if model else 0, geo.id, verts, pvi,
                                  clusters, channels, layers))
        return meshes

    def mesh(self, name: str | None = None) -> FbxMesh:
        """The mesh of model ``name`` (or the only one)."""
        if name is None:
            if len(self.meshes) != 1:
                raise KeyError(f"{len(self.meshes)} meshes: name one of {[m.model for m in self.meshes]}")
            return self.meshes[0]
        return next(m for m in self.meshes if m.model == name)

    def blendshape_weights(self, mesh: FbxMesh, time_s: float | None = None) -> dict[str, float]:
        """Channel name → DeformPercent (percent) at ``time_s``."""
        return {ch.name: float(self.prop_at(ch.id, "DeformPercent", time_s, ch.deform_percent))
                for ch in mesh.channels}

    def morphed_vertices(self, mesh: FbxMesh, time_s: float | None = None,
                         weights: dict[str, float] | None = None) -> np.ndarray:
        """Control points after the blendshapes (``weights``: channel → percent, overriding the file's)."""
        v = mesh.vertices.copy()
        current = self.blendshape_weights(mesh, time_s)
        if weights:
            current.update(weights)
        for ch in mesh.channels:
            p = current[ch.name]
            if p == 0.0 or not ch.shapes:
                continue
            for (idx, delta), f in _inbetween(ch, p):
                np.add.at(v, idx, f * delta)
        return v

    def skinned_vertices(self, time_s: float | None = None, mesh: str | None = None, *, frame: float | None = None,
                         weights: dict[str, float] | None = None) -> np.ndarray:
        """(V, 3) world control points at ``time_s``: blendshapes, then linear skinning (ViewScene's rule)."""
        if frame is not None:
            time_s = self.frame_time(frame)
        m = self.mesh(mesh)
        g = self.global_matrices(time_s)
        v = self.morphed_vertices(m, time_s, weights)
        hom = np.c_[v, np.ones(len(v))]
        mesh_world = g[m.model_id] @ self.geometric_matrix(m.model_id) if m.model_id in g else np.eye(4)
        rest = (hom @ mesh_world.T)[:, :3]
        if not m.clusters:
            return rest
        acc = np.zeros((len(v), 3))
        total = np.zeros(len(v))
        mode = np.full(len(v), "", object)
        for c in m.clusters:
            M = g[c.link_id] @ np.linalg.inv(c.transform_link) @ c.transform
            np.add.at(acc, c.indexes, c.weights[:, None] * (hom[c.indexes] @ M.T)[:, :3])
            np.add.at(total, c.indexes, c.weights)
            mode[c.indexes] = c.mode
        out = rest.copy()
        hit = total != 0
        norm = hit & (mode == "Normalize")
        out[norm] = acc[norm] / total[norm, None]
        add = hit & (mode == "Additive")
        out[add] = acc[add]
        one = hit & (mode == "TotalOne")
        out[one] = acc[one] + (1.0 - total[one, None]) * rest[one]
        return out

    def polygon_corner_positions(self, time_s: float | None = None, mesh: str | None = None) -> np.ndarray:
        """Skinned positions per polygon corner (how importers that split vertices order them)."""
        m = self.mesh(mesh)
        return self.skinned_vertices(time_s, m.model)[m.polygon_vertices]


def read_fbx(path: str | Path, honour_rotation_active: bool = True) -> FbxScene:
    """Parse and build the scene of a binary FBX file."""
    return FbxScene(parse_fbx(path), Path(path), honour_rotation_active)


# -- helpers -------------------------------------------------------------------------------------

def _curve(obj: FbxObject) -> Curve:
    n = obj.node
    times = np.asarray(n.value("KeyTime", np.zeros(0, np.int64)), np.int64) / TICKS_PER_SECOND
    vals = np.asarray(n.value("KeyValueFloat", np.zeros(0)), np.float64)
    k = len(times)
    flags_attr = np.asarray(n.value("KeyAttrFlags", np.array([INTERP_LINEAR])), np.int64)
    refcount = np.asarray(n.value("KeyAttrRefCount", np.array([k])), np.int64)
    data = np.asarray(n.value("KeyAttrDataFloat", np.zeros(4 * len(flags_attr))), np.float32)
    # attributes are run-length shared between keys: expand to one per key
    rep = np.repeat(np.arange(len(flags_attr)), refcount)[:k]
    if len(rep) < k:
        rep = np.r_[rep, np.full(k - len(rep), len(flags_attr) - 1)]
    data = data.reshape(-1, 4) if data.size else np.zeros((len(flags_attr), 4), np.float32)
    default = n.value("Default", 0.0)
    return Curve(times, vals, flags_attr[rep], data[rep, 0].astype(np.float64), data[rep, 1].astype(np.float64),
                 float(default if default is not None else 0.0))


def _inbetween(ch: BlendShapeChannel, percent: float) -> list[tuple[tuple[np.ndarray, np.ndarray], float]]:
    """(shape, factor) pairs for a channel at ``percent``: piecewise linear over FullWeights, from 0."""
    order = np.argsort(ch.full_weights)
    fw = ch.full_weights[order]
    shapes = [(ch.shapes[i][1], ch.shapes[i][2]) for i in order]
    if len(shapes) == 1:
        return [(shapes[0], percent / fw[0])]
    # segment k runs from shape k-1 (the base for k = 0) to shape k; extrapolate the end segments
    knots = np.r_[0.0, fw]
    k = int(np.clip(np.searchsorted(knots, percent, side="right") - 1, 0, len(fw) - 1))
    u = (percent - knots[k]) / (knots[k + 1] - knots[k])
    out = [(shapes[k], u)]
    if k > 0:
        out.append((shapes[k - 1], 1.0 - u))
    return out


def _matrix(values: Any) -> np.ndarray:
    """16 doubles as FBX stores them (column-major, translation last) → (4, 4) column-vector matrix."""
    return np.asarray(values, np.float64).reshape(4, 4).T


def _translation(t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _axis(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    m = np.eye(4)
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def _euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Euler angles in degrees; order "XYZ" applies X first: R = Rz · Ry · Rx."""
    m = np.eye(4)
    for axis in order:
        m = _axis(axis, float(angles["XYZ".index(axis)])) @ m
    return m


def _polar(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = R · S with S a diagonal scaling (column lengths), R orthonormal."""
    s = np.linalg.norm(A, axis=0)
    return A / s[None, :], np.diag(s)
