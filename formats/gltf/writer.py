"""Rigged glTF 2.0 writer (``.glb``; ``.gltf`` + ``.bin``): skin, sparse morph targets, animation.

What the file holds, and why it reproduces ``Model.evaluate`` exactly (glTF's rule is
"morph, then skin": ``v = Σ_k w_k · world_k · IBM_k · (base + Σ_i λ_i δ_i)``):

* one node per joint with its local TRS (Momentum's ``T(offset + t) · Rpre · R · S(2^sc)``
  is a TRS, so nothing is approximated) and a skin whose ``inverseBindMatrices`` are the
  zero-parameter bind, as MHR's skinning uses ``world(pose) · bind(0)⁻¹``;
* morph targets: the 45 identity and 72 expression blendshapes (POSITION + NORMAL deltas,
  sparse), ``mesh.weights`` = the coefficients; with ``bake_identity`` the identity is added
  to the base POSITION instead and the skeleton-scale parameters go into the joints' rest TRS
  (the inverse bind matrices stay the zero-parameter bind, so this is still exact);
* a single pose: the nodes carry the pose, correctives are added to the base POSITION;
* several frames: an animation (joint TRS channels, a morph-weight channel); correctives are
  dropped (a warning says so) unless ``bake_correctives``: then every corrective hidden unit
  active in the animation becomes a morph target whose weight channel is its activation
  (MHR's corrective second layer is linear, so this is exact).

Units: metres (model centimetres × 0.01), Y up. UVs are flipped to glTF's v-down; vertices
are split on UV seams and the attribute ``_MHR_VERTEX`` gives each one's MHR vertex index.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli.formats import Progress
from mhr_cli.formats.gltf.browser import fit_browser_limits
from mhr_cli.formats.gltf.buffers import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, GltfBuilder, index_dtype
from mhr_cli.formats.meshdata import NormalDeltas, SplitTopology, split_uv_seams
from mhr_cli.constants import GENERATOR
from mhr_cli.errors import InvalidOutput
from mhr_cli.files import atomic_path, write_bytes_atomic
from mhr_cli.rigpose import JointTracks, RigPose, morph_records

UNIT = 0.01               # model centimetres → glTF metres
NORMAL_EPS = 5e-3         # unit-normal deltas below this (0.3°) are left out of the sparse targets
SKIN_COLOR = [0.8, 0.62, 0.52, 1.0]


@dataclass
class Target:
    """One morph target on the split vertices: sparse POSITION and NORMAL deltas."""

    name: str
    indices: np.ndarray         # (n,) sorted new-vertex indices where the position moves
    positions: np.ndarray       # (n, 3) float32 metres
    normal_indices: np.ndarray  # (m,) sorted new-vertex indices where the normal changes
    normals: np.ndarray         # (m, 3) float32


@dataclass
class Animation:
    """Sampled at the frame times: per-joint channels and the morph weights."""

    times: np.ndarray                                  # (F,) float32 seconds
    channels: list[tuple[int, str, np.ndarray]]        # (joint, "translation"|"rotation"|"scale", (F, C))
    weights: np.ndarray | None                         # (F, T) or None when constant


@dataclass
class GltfScene:
    """Everything the glTF file holds, as arrays (metres, glTF conventions)."""

    lod: int
    joint_names: list[str]
    parents: np.ndarray
    translation: np.ndarray    # (J, 3) float32
    rotation: np.ndarray       # (J, 4) float32 (x, y, z, w)
    scale: np.ndarray          # (J, 3) float32
    inverse_bind: np.ndarray   # (J, 4, 4) float32, row-major here
    positions: np.ndarray      # (V', 3) float32
    normals: np.ndarray        # (V', 3) float32
    uvs: np.ndarray | None     # (V', 2) float32, v down
    source: np.ndarray         # (V',) MHR vertex index
    faces: np.ndarray          # (T, 3)
    joints: np.ndarray         # (V', K) uint8/uint16
    weights: np.ndarray        # (V', K) float32
    targets: list[Target]
    target_weights: np.ndarray  # (T,) mesh.weights
    animation: Animation | None
    extras: dict[str, Any] = field(default_factory=dict)
    name: str = "mhr"          # the animation's name (the parameter file's stem)
    morph_normals: bool = True  # targets carry NORMAL deltas (off only to fit a browser: formats/gltf/browser.py)


# -- the scene ------------------------------------------------------------------------------

CORRECTIVE_LABELS = {"none": "none", "baked": "baked into the base shape", "morphs": "morph targets",
                     "dropped": "dropped"}


def gltf_scene(rig: RigPose) -> GltfScene:
    """What the glTF file holds for ``rig`` (one LOD), in glTF's units and conventions."""
    mesh = rig.mesh
    topo = split_uv_seams(mesh.faces, mesh.num_vertices, mesh.uvs, mesh.uv_faces)
    normals = NormalDeltas(mesh.points, mesh.faces)
    scratch = np.zeros((mesh.num_vertices, 3), np.float32)  # one dense buffer, cleared after each morph
    targets = []
    for morph in mesh.morphs:
        scratch[morph.indices] = morph.deltas
        targets.append(_target(morph.name, scratch, morph.indices, normals, topo))
        scratch[morph.indices] = 0.0
    W = mesh.weights
    # Nodes carry the pose itself for one frame; an animation's nodes rest at the rig's rest
    # (zero parameters, or the personalised skeleton with bake_identity).
    rest = rig.pose if not rig.animated else rig.rest
    t0 = (rest.translation[0] * UNIT).astype(np.float32)
    q0 = rest.quaternion[0].astype(np.float32)
    s0 = np.repeat(rest.scale[0][:, None], 3, axis=1).astype(np.float32)
    animation = None
    default_w = W[0].copy()
    if rig.animated:
        animation = _animation(rig.pose, W, rig.fps, t0, q0, s0)
        live = np.array([m.kind == "corrective" for m in mesh.morphs], bool)
        default_w[live] = 0.0  # the rest pose has no correctives
    joints, weights = _skin(mesh.skin_indices, mesh.skin_weights, len(rig.joint_names))
    ibm = rig.inverse_bind.copy()
    ibm[:, :3, 3] *= UNIT
    ibm[:, 3] = (0.0, 0.0, 0.0, 1.0)
    uvs = None
    if topo.uvs is not None:
        uvs = topo.uvs.copy()
        uvs[:, 1] = 1.0 - uvs[:, 1]  # FBX/OBJ v-up → glTF v-down
    return GltfScene(
        lod=mesh.lod, joint_names=list(rig.joint_names), parents=rig.parents,
        translation=t0, rotation=q0, scale=s0, inverse_bind=ibm.astype(np.float32),
        positions=(topo.expand(mesh.points) * UNIT).astype(np.float32),
        normals=topo.expand(normals.base_unit).astype(np.float32),
        uvs=uvs, source=topo.source, faces=topo.faces,
        joints=topo.expand(joints), weights=topo.expand(weights),
        targets=targets, target_weights=np.asarray(default_w, np.float32), animation=animation,
        extras=_extras(rig, targets), name=rig.name)


def _target(name: str, shape: np.ndarray, support: np.ndarray, normals: NormalDeltas,
            topo: SplitTopology) -> Target:
    """A blendshape ``(V, 3)`` cm moving the sorted vertices ``support`` → sparse POSITION (m) and
    NORMAL deltas on the split vertices."""
    nv, nd = normals(shape, support)
    keep = np.abs(nd).max(axis=1) > NORMAL_EPS if len(nv) else np.zeros(0, bool)
    idx_p, sel_p = topo.copies(support)
    idx_n, sel_n = topo.copies(nv[keep])
    positions = (np.asarray(shape[support], np.float32) * np.float32(UNIT))[sel_p]
    normals_ = nd[keep].astype(np.float32)[sel_n]
    # A target that moves nothing (or no normal) still gets one explicit zero entry: an accessor
    # without bufferView or sparse part is legal glTF, but assimp 5.2 refuses the whole file.
    if not len(idx_p):
        idx_p, positions = np.zeros(1, np.int64), np.zeros((1, 3), np.float32)
    if not len(idx_n):
        idx_n, normals_ = np.zeros(1, np.int64), np.zeros((1, 3), np.float32)
    return Target(name, idx_p, positions, idx_n, normals_)


def _animation(tracks: JointTracks, W: np.ndarray, fps: float, t0: np.ndarray, q0: np.ndarray,
               s0: np.ndarray) -> Animation:
    """Per-frame local joint transforms (cm) and morph weights → glTF channels."""
    F, J = tracks.scale.shape
    times = (np.arange(F, dtype=np.float64) / fps).astype(np.float32)
    tr = (tracks.translation * UNIT).astype(np.float32)
    rq = tracks.quaternion.astype(np.float32)
    sc = np.repeat(tracks.scale[..., None], 3, axis=2).astype(np.float32)
    channels = []
    for j in range(J):
        for path, values, rest_value in (("translation", tr[:, j], t0[j]), ("rotation", rq[:, j], q0[j]),
                                         ("scale", sc[:, j], s0[j])):
            # a channel that never leaves the rest value adds nothing: the node TRS already has it
            if not (np.all(values == values[:1]) and np.array_equal(values[0], rest_value)):
                channels.append((j, path, values))
    varying = not np.all(W == W[:1])
    return Animation(times, channels, W.astype(np.float32) if varying else None)


def _skin(indices: np.ndarray, weights: np.ndarray, num_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex influences, heaviest first, duplicate joints merged, normalised, zero-padded."""
    V, K = indices.shape
    w = np.where(weights > 0, weights, 0).astype(np.float64)
    idx = np.where(w > 0, indices, 0).astype(np.int64)
    # merge duplicate joints of a vertex (sum their weights); skipped when there are none
    dup_any = any(np.any((idx[:, a] == idx[:, b]) & (w[:, a] > 0) & (w[:, b] > 0))
                  for a in range(K) for b in range(a + 1, K))
    if dup_any:
        order = np.argsort(idx, axis=1, kind="stable")
        idx = np.take_along_axis(idx, order, 1)
        w = np.take_along_axis(w, order, 1)
        dup = np.zeros_like(w, dtype=bool)
        dup[:, 1:] = (idx[:, 1:] == idx[:, :-1]) & (w[:, 1:] > 0) & (w[:, :-1] > 0)
        for k in range(K - 1, 0, -1):  # fold each duplicate into its predecessor
            w[:, k - 1] += np.where(dup[:, k], w[:, k], 0)
        w[dup] = 0
        idx[w <= 0] = 0
    if not np.all(w[:, :-1] >= w[:, 1:]):  # heaviest first (most assets already are)
        order = np.argsort(-w, axis=1, kind="stable")
        idx = np.take_along_axis(idx, order, 1)
        w = np.take_along_axis(w, order, 1)
    used = int((w > 0).sum(1).max()) if V else 1
    width = max(4, -(-used // 4) * 4)
    idx, w = idx[:, :width], w[:, :width]
    if idx.shape[1] < width:
        idx = np.pad(idx, ((0, 0), (0, width - idx.shape[1])))
        w = np.pad(w, ((0, 0), (0, width - w.shape[1])))
    total = w.sum(1, keepdims=True)
    w = w / np.where(total > 0, total, 1.0)
    w32 = w.astype(np.float32)
    # put float32 rounding residue on the heaviest weight so each row sums to 1 in float32
    w32[:, 0] += np.float32(1.0) - w32.sum(1, dtype=np.float32)
    return idx.astype(index_dtype(num_joints - 1)), w32


def _extras(rig: RigPose, targets: list[Target]) -> dict[str, Any]:
    mhr: dict[str, Any] = {
        "format": "mhr-gltf/1", "lod": rig.mesh.lod, "units": "m", "modelUnits": "cm", "upAxis": "Y",
        "jointNames": list(rig.joint_names), "parameterNames": list(rig.parameter_names),
        "identityNames": list(rig.identity_names), "expressionNames": list(rig.expression_names),
        "targetNames": [t.name for t in targets], "morphs": morph_records(rig.mesh),
        "bakeIdentity": bool(rig.bake_identity),
        "correctives": CORRECTIVE_LABELS[rig.correctives], "frames": int(rig.num_frames),
        "vertexAttribute": "_MHR_VERTEX",
    }
    if rig.animated:
        mhr["fps"] = float(rig.fps)
    else:
        mhr["parameters"] = {"identity": [float(x) for x in rig.identity[0]],
                             "pose": [float(x) for x in rig.parameters[0]],
                             "expression": [float(x) for x in rig.expression[0]]}
    if rig.bake_identity:
        mhr["bakedIdentity"] = [float(x) for x in rig.identity[0]]
    if rig.provenance:
        mhr["source"] = rig.provenance
    return mhr


# -- encoding -------------------------------------------------------------------------------

def encode(scene: GltfScene, generator: str) -> GltfBuilder:
    """The glTF document and binary buffer of a :class:`GltfScene`."""
    b = GltfBuilder(generator)
    b.doc["asset"]["extras"] = {"mhr": scene.extras}
    b.doc["scene"] = 0
    roots = _joint_nodes(b, scene)
    mesh_node = b.add("nodes", {"name": "mhr_body", "mesh": 0, "skin": 0})
    b.doc["scenes"] = [{"name": "mhr", "nodes": roots + [mesh_node]}]
    J = len(scene.joint_names)
    ibm = np.ascontiguousarray(np.swapaxes(scene.inverse_bind, 1, 2)).reshape(J, 16)  # column-major
    b.add("skins", {"name": "mhr_skeleton", "inverseBindMatrices": b.accessor(ibm.reshape(J, 4, 4)),
                    "joints": list(range(J)), "skeleton": roots[0]})
    mesh: dict[str, Any] = {"name": "mhr_body", "primitives": [_primitive(b, scene)]}
    if scene.targets:
        mesh["weights"] = _fl(scene.target_weights)
        mesh["extras"] = {"targetNames": [t.name for t in scene.targets]}
    b.add("meshes", mesh)
    if scene.animation is not None:
        _animation_channels(b, scene.animation, mesh_node, scene.name)
    return b


def _joint_nodes(b: GltfBuilder, scene: GltfScene) -> list[int]:
    """One node per joint with its rest TRS (node index = joint index); returns the roots."""
    J = len(scene.joint_names)
    children: list[list[int]] = [[] for _ in range(J)]
    roots = []
    for j, p in enumerate(scene.parents):
        (roots if p < 0 else children[int(p)]).append(j)
    for j in range(J):
        node: dict[str, Any] = {"name": scene.joint_names[j],
                                "translation": _fl(scene.translation[j]), "rotation": _fl(scene.rotation[j]),
                                "scale": _fl(scene.scale[j])}
        if children[j]:
            node["children"] = children[j]
        b.add("nodes", node)
    return roots


def _primitive(b: GltfBuilder, scene: GltfScene) -> dict[str, Any]:
    """The skinned triangle primitive: attributes, indices, material and morph targets."""
    V = len(scene.positions)
    attrs = {"POSITION": b.accessor(scene.positions, ARRAY_BUFFER, bounds=True),
             "NORMAL": b.accessor(scene.normals, ARRAY_BUFFER)}
    if scene.uvs is not None:
        attrs["TEXCOORD_0"] = b.accessor(scene.uvs, ARRAY_BUFFER)
    K = scene.joints.shape[1]
    for s in range(K // 4):
        attrs[f"JOINTS_{s}"] = b.accessor(np.ascontiguousarray(scene.joints[:, 4 * s:4 * s + 4]), ARRAY_BUFFER)
        attrs[f"WEIGHTS_{s}"] = b.accessor(np.ascontiguousarray(scene.weights[:, 4 * s:4 * s + 4]), ARRAY_BUFFER)
    attrs["_MHR_VERTEX"] = b.accessor(scene.source.astype(np.float32), ARRAY_BUFFER)
    # 65535 is the primitive-restart value of unsigned shorts, which indices must not use
    faces = scene.faces.astype(np.uint16 if V - 1 < 65535 else np.uint32).reshape(-1)
    prim: dict[str, Any] = {"attributes": attrs, "indices": b.accessor(faces, ELEMENT_ARRAY_BUFFER),
                            "mode": 4, "material": b.add("materials", {
                                "name": "mhr_skin", "pbrMetallicRoughness": {
                                    "baseColorFactor": SKIN_COLOR, "metallicFactor": 0.0, "roughnessFactor": 0.6}})}
    if scene.targets:
        prim["targets"] = []
        for t in scene.targets:
            pos = b.sparse_accessor(V, b.sparse_indices(V, t.indices), t.positions, bounds=True)
            target = {"POSITION": pos}
            if scene.morph_normals:
                target["NORMAL"] = b.sparse_accessor(V, b.sparse_indices(V, t.normal_indices), t.normals)
            prim["targets"].append(target)
    return prim


def _animation_channels(b: GltfBuilder, a: Animation, mesh_node: int, name: str) -> None:
    """One LINEAR sampler per animated joint property, and one for the morph weights."""
    time = b.accessor(a.times, bounds=True)
    samplers, channels = [], []
    for j, path, values in a.channels:
        channels.append({"sampler": len(samplers), "target": {"node": j, "path": path}})
        samplers.append({"input": time, "interpolation": "LINEAR", "output": b.accessor(values)})
    if a.weights is not None:
        channels.append({"sampler": len(samplers), "target": {"node": mesh_node, "path": "weights"}})
        samplers.append({"input": time, "interpolation": "LINEAR",
                         "output": b.accessor(np.ascontiguousarray(a.weights).reshape(-1))})
    b.add("animations", {"name": name, "samplers": samplers, "channels": channels})


def _fl(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float32).ravel()]


# -- writers (registry entry points) ----------------------------------------------------

def write_glb(path: Path, rig: RigPose, progress: Progress | None = None) -> list[Path]:
    """Write a rigged binary glTF (``.glb``) for one LOD."""
    data = encode(fit_browser_limits(gltf_scene(rig), path), GENERATOR).glb()
    write_bytes_atomic(path, data)
    return [Path(path)]


def write_gltf(path: Path, rig: RigPose, progress: Progress | None = None) -> list[Path]:
    """Write a rigged ``.gltf`` with its buffer in ``<stem>.bin`` beside it, for one LOD."""
    path = Path(path)
    bin_path = path.with_suffix(".bin")
    if bin_path == path:
        raise InvalidOutput(f"{path}: a .gltf output needs the .gltf extension (its buffer goes in a .bin)")
    text, binary = encode(fit_browser_limits(gltf_scene(rig), path), GENERATOR).gltf(bin_path.name)
    try:
        # the .bin is renamed into place first, so a .gltf never points at a missing buffer
        with atomic_path(path) as tmp_gltf, atomic_path(bin_path) as tmp_bin:
            tmp_bin.write_bytes(binary)
            tmp_gltf.write_bytes(text)
    except PermissionError as e:
        raise InvalidOutput(f"{path}: cannot write ({e.strerror})") from None
    return [path, bin_path]
