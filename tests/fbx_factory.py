"""Small synthetic FBX rigs for reader tests, laid out like the official MHR files."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mhr_cli.formats.fbx.binary import FbxNode, write_fbx_bytes
from mhr_cli.rotations import euler_xyz_to_matrix


def P(name: str, kind: str, *values) -> FbxNode:  # noqa: N802 - FBX's own name for a property
    return FbxNode("P", [name, kind, "", "", *values])


@dataclass
class TinyRig:
    """A 5-joint arm-like chain with a skinned tube mesh and a few blendshapes."""

    names: list[str] = field(default_factory=lambda: ["body_world", "root", "a", "b", "c"])
    parents: list[int] = field(default_factory=lambda: [-1, 0, 1, 2, 3])
    offsets: np.ndarray = field(default_factory=lambda: np.array(
        [[0, 0, 0], [0, 90, 0], [10, 5, 0], [20, 0, 1], [15, 0, 0]], float))
    prerot_deg: np.ndarray = field(default_factory=lambda: np.array(
        [[0, 0, 0], [0, 0, 0], [-90, 10, -80], [0, 0, 15], [5, -3, 0]], float))
    vertices: np.ndarray = None  # type: ignore[assignment]
    polygons: list[list[int]] = None  # type: ignore[assignment]
    weights: np.ndarray = None  # type: ignore[assignment]  # (V, J) dense
    shapes: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (name, (V,3) deltas)

    def __post_init__(self) -> None:
        if self.vertices is None:
            self._tube()

    def _tube(self, rings: int = 9, seg: int = 6) -> None:
        world = self.world_matrices()
        start, end = world[2][:3, 3], world[4][:3, 3]
        axis = end - start
        u = np.cross(axis, [0, 0, 1.0])
        u /= np.linalg.norm(u)
        w = np.cross(axis / np.linalg.norm(axis), u)
        verts, polys = [], []
        for r in range(rings):
            c = start + axis * r / (rings - 1)
            for s in range(seg):
                a = 2 * np.pi * s / seg
                verts.append(c + 3 * (np.cos(a) * u + np.sin(a) * w))
        for r in range(rings - 1):
            for s in range(seg):
                i0, i1 = r * seg + s, r * seg + (s + 1) % seg
                polys.append([i0, i1, i1 + seg, i0 + seg])  # quads: exercise triangulation
        self.vertices = np.array(verts)
        self.polygons = polys
        V = len(verts)
        t = np.repeat(np.linspace(0, 1, rings), seg)
        W = np.zeros((V, len(self.names)))
        W[:, 2] = np.clip(1 - 2 * t, 0, 1)
        W[:, 4] = np.clip(2 * t - 1, 0, 1)
        W[:, 3] = 1 - W[:, 2] - W[:, 4]
        W[:, 1] = np.where(t < 0.1, 0.2, 0.0)
        self.weights = W / W.sum(1, keepdims=True)
        rng = np.random.default_rng(7)
        self.shapes = []
        for k in range(117):
            d = np.zeros((V, 3))
            idx = rng.choice(V, size=5, replace=False)
            d[idx] = rng.normal(0, 0.5, (5, 3))
            self.shapes.append((f"shape_c_{k}", d))

    def world_matrices(self) -> np.ndarray:
        J = len(self.names)
        out = np.zeros((J, 4, 4))
        for j in range(J):
            local = np.eye(4)
            local[:3, :3] = euler_xyz_to_matrix(np.deg2rad(self.prerot_deg[j]))
            local[:3, 3] = self.offsets[j]
            out[j] = local if self.parents[j] < 0 else out[self.parents[j]] @ local
        return out

    def nodes(self, *, lcl_rotation: dict[int, list[float]] | None = None, with_skin: bool = True,
              with_shapes: bool = True, uv: bool = True, unit_scale: float = 1.0) -> list[FbxNode]:
        """The FBX document's top-level nodes."""
        ids = iter(range(1000, 100000))
        objects: list[FbxNode] = []
        conns: list[FbxNode] = []
        world = self.world_matrices()
        joint_ids = []
        for j, name in enumerate(self.names):
            oid = next(ids)
            joint_ids.append(oid)
            props = [P("PreRotation", "Vector3D", *map(float, self.prerot_deg[j])),
                     P("Lcl Translation", "Lcl Translation", *map(float, self.offsets[j]))]
            if lcl_rotation and j in lcl_rotation:
                props.append(P("Lcl Rotation", "Lcl Rotation", *map(float, lcl_rotation[j])))
            kind = "Root" if j == 0 else "LimbNode"
            objects.append(FbxNode("Model", [oid, f"{name}\x00\x01Model", kind],
                                   [FbxNode("Version", [232]), FbxNode("Properties70", [], props)]))
            parent = 0 if self.parents[j] < 0 else joint_ids[self.parents[j]]
            conns.append(FbxNode("C", ["OO", oid, parent]))
        # A collision capsule under a joint must not become a joint.
        cap = next(ids)
        objects.append(FbxNode("Model", [cap, "Collision 0\x00\x01Model", "Null"], [FbxNode("Properties70", [], [])]))
        conns.append(FbxNode("C", ["OO", cap, joint_ids[2]]))
        mesh_model, geo = next(ids), next(ids)
        objects.append(FbxNode("Model", [mesh_model, "body_mesh\x00\x01Model", "Mesh"], [FbxNode("Properties70", [], [])]))
        pvi = []
        for poly in self.polygons:
            pvi.extend(poly[:-1] + [-poly[-1] - 1])
        geo_children = [FbxNode("Vertices", [self.vertices.ravel().astype(np.float64)]),
                        FbxNode("PolygonVertexIndex", [np.array(pvi, np.int32)])]
        if uv:
            uvs = np.stack([self.vertices[:, 0] / 50, self.vertices[:, 1] / 200], 1)
            geo_children.append(FbxNode("LayerElementUV", [0], [
                FbxNode("MappingInformationType", ["ByPolygonVertex"]),
                FbxNode("ReferenceInformationType", ["IndexToDirect"]),
                FbxNode("UV", [uvs.ravel().astype(np.float64)]),
                FbxNode("UVIndex", [np.array([i if i >= 0 else -i - 1 for i in pvi], np.int32)])]))
        objects.append(FbxNode("Geometry", [geo, "mesh\x00\x01Geometry", "Mesh"], geo_children))
        conns += [FbxNode("C", ["OO", mesh_model, 0]), FbxNode("C", ["OO", geo, mesh_model])]
        if with_skin:
            skin = next(ids)
            objects.append(FbxNode("Deformer", [skin, "meshskinning\x00\x01Deformer", "Skin"], [FbxNode("Version", [101])]))
            conns += [FbxNode("C", ["OO", skin, geo]), FbxNode("C", ["OO", skin, geo])]  # duplicated, as the SDK does
            for j in range(len(self.names)):
                cid = next(ids)
                idx = np.flatnonzero(self.weights[:, j] > 0)
                children = [FbxNode("Version", [100]),
                            FbxNode("Transform", [np.linalg.inv(world[j]).T.ravel().copy()]),
                            FbxNode("TransformLink", [world[j].T.ravel().copy()])]
                if idx.size:
                    children[1:1] = [FbxNode("Indexes", [idx.astype(np.int32)]),
                                     FbxNode("Weights", [self.weights[idx, j].astype(np.float64)])]
                objects.append(FbxNode("Deformer", [cid, f"skinningcluster_{j}\x00\x01SubDeformer", "Cluster"], children))
                conns += [FbxNode("C", ["OO", cid, skin]), FbxNode("C", ["OO", joint_ids[j], cid])]
        if with_shapes:
            bs = next(ids)
            objects.append(FbxNode("Deformer", [bs, "blendshape\x00\x01Deformer", "BlendShape"], [FbxNode("Version", [100])]))
            conns.append(FbxNode("C", ["OO", bs, geo]))
            for k, (name, d) in enumerate(self.shapes):
                ch, sh = next(ids), next(ids)
                idx = np.flatnonzero(np.abs(d).sum(1) > 0)
                objects.append(FbxNode("Deformer", [ch, f"{name}\x00\x01SubDeformer", "BlendShapeChannel"],
                                       [FbxNode("DeformPercent", [0.0]), FbxNode("FullWeights", [np.array([100.0])])]))
                objects.append(FbxNode("Geometry", [sh, f"shape_{k}\x00\x01Geometry", "Shape"],
                                       [FbxNode("Indexes", [idx.astype(np.int32)]),
                                        FbxNode("Vertices", [d[idx].ravel().astype(np.float64)])]))
                conns += [FbxNode("C", ["OO", ch, bs]), FbxNode("C", ["OO", sh, ch])]
        settings = FbxNode("GlobalSettings", [], [FbxNode("Properties70", [], [
            P("UpAxis", "int", 1), P("UnitScaleFactor", "double", float(unit_scale))])])
        return [FbxNode("FBXHeaderExtension", [], [FbxNode("FBXVersion", [7400])]), settings,
                FbxNode("Objects", [], objects), FbxNode("Connections", [], conns)]

    def write(self, path: Path, version: int = 7400, **kw) -> Path:
        path.write_bytes(write_fbx_bytes(self.nodes(**kw), version))
        return path


def model_text(names: list[str]) -> str:
    """A small Momentum model definition for the tiny rig."""
    return "\n".join([
        "Momentum Model Definition V1.0",
        "[ParameterTransform]",
        "root.tx = 10.0 * root_tx", "root.ty = 10.0 * root_ty", "root.tz = 10.0 * root_tz",
        "root.rx = 1.0 * root_rx", "root.ry = 1.0 * root_ry", "root.rz = 1.0 * root_rz",
        "a.rx = 1.0 * a_twist", "a.ry = 1.0 * a_ry", "a.rz = 1.0 * a_rz",
        "b.rz = 1.0 * b_bend",
        "c.rx = 0.5 * a_twist  # a second joint driven by a fraction of the twist",
        "c.rz = 1.0 * c_bend",
        "b.tx = 2.0 * scale_a",
        "c.tx = 1.5 * scale_b",
        "c.sc = 1.0 * scale_c",
        "[ParameterSets]",
        "parameterset scale scale_a scale_b scale_c",
        "[Limits]",
        "limit b_bend minmax [0.0, 2.5]",
        "limit a_twist minmax [-1, 1] 0.5",
        "[PoseConstraints]",
        "poseconstraints straight b_bend=0.0",
        "",
    ])


def write_assets(folder: Path, rig: TinyRig | None = None, lods: tuple[int, ...] = (1,), correctives: bool = True,
                 hidden: int = 24) -> Path:
    """A complete tiny assets folder: lod{N}.fbx, a .model and (optionally) correctives."""
    rig = rig or TinyRig()
    folder.mkdir(parents=True, exist_ok=True)
    for lod in lods:
        rig.write(folder / f"lod{lod}.fbx")
    (folder / "tiny.model").write_text(model_text(rig.names))
    if correctives:
        rng = np.random.default_rng(3)
        nfeat = 6 * (len(rig.names) - 2)
        mask = rng.random((hidden, nfeat)) < 0.4
        idx = np.stack(np.nonzero(mask))
        np.savez(folder / "corrective_activation.npz", posedirs_sparse_mask=mask,
                 **{"0.sparse_indices": idx, "0.sparse_weight": rng.normal(0, 1, idx.shape[1]).astype(np.float32)})
        for lod in lods:
            V = len(rig.vertices)
            blend = rng.normal(0, 0.3, (hidden, V, 3)).astype(np.float32)
            blend[:, rng.random(V) < 0.5] = 0  # local, like MHR's
            np.savez(folder / f"corrective_blendshapes_lod{lod}.npz", corrective_blendshapes=blend)
    return folder
