"""An independent reading of glTF 2.0 files for the round-trip tests.

Parsing is pygltflib's; everything after it follows the glTF 2.0 specification directly and
shares no code with ``formats/``: accessors (strides, normalised integers, sparse
substitution), node matrices from TRS, scene-graph world matrices, animation sampling
(LINEAR, STEP; slerp for rotations), and the "morph, then skin" vertex rule

    p = Σ_k w_k · (world(joint_k) · IBM_k) · (POSITION + Σ_i λ_i · target_i.POSITION).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib

DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
NORMALISE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


class GltfFile:
    """A loaded glTF/GLB with its binary buffers."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.gltf = pygltflib.GLTF2().load(str(self.path))
        self.buffers = []
        self._cache: dict[int, np.ndarray] = {}
        for i, buf in enumerate(self.gltf.buffers):
            if buf.uri is None:
                blob = self.gltf.binary_blob()
                assert blob is not None, "GLB buffer without a BIN chunk"
                self.buffers.append(bytes(blob))
            else:
                assert not buf.uri.startswith("data:"), "data URIs are not expected"
                self.buffers.append((self.path.parent / buf.uri).read_bytes())
            assert len(self.buffers[-1]) >= buf.byteLength, f"buffer {i} shorter than its byteLength"

    def _view(self, index: int, offset: int, dtype, width: int, count: int) -> np.ndarray:  # noqa: ANN001
        bv = self.gltf.bufferViews[index]
        data = self.buffers[bv.buffer]
        start = (bv.byteOffset or 0) + offset
        item = np.dtype(dtype).itemsize * width
        stride = bv.byteStride or item
        assert start + stride * (count - 1) + item <= (bv.byteOffset or 0) + bv.byteLength, "accessor overruns view"
        raw = np.frombuffer(data, dtype=np.uint8, count=stride * (count - 1) + item, offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, item), strides=(stride, 1))
        return np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder("<")).reshape(count, width)

    def accessor(self, index: int) -> np.ndarray:
        """The accessor's elements as float64 (normalised integers scaled), shape (count, width)."""
        if index not in self._cache:
            self._cache[index] = self._decode(index)
        return self._cache[index]

    def _decode(self, index: int) -> np.ndarray:
        acc = self.gltf.accessors[index]
        width = WIDTH[acc.type]
        dtype = DTYPES[acc.componentType]
        if acc.bufferView is None:
            out = np.zeros((acc.count, width), dtype)
        else:
            out = self._view(acc.bufferView, acc.byteOffset or 0, dtype, width, acc.count).copy()
        if acc.sparse is not None:
            sp = acc.sparse
            idx = self._view(sp.indices.bufferView, sp.indices.byteOffset or 0,
                             DTYPES[sp.indices.componentType], 1, sp.count)[:, 0].astype(np.int64)
            assert np.all(np.diff(idx) > 0), "sparse indices must strictly increase"
            vals = self._view(sp.values.bufferView, sp.values.byteOffset or 0, dtype, width, sp.count)
            out[idx] = vals
        out = out.astype(np.float64)
        if acc.normalized:
            out = np.maximum(out / NORMALISE[acc.componentType], -1.0)
        return out

    # -- scene graph ---------------------------------------------------------------------
    def local_matrices(self, time: float | None = None, animation: int = 0) -> list[np.ndarray]:
        """Each node's local matrix (animated values at ``time`` when given)."""
        trs = []
        for n in self.gltf.nodes:
            trs.append({"translation": np.array(n.translation or [0, 0, 0], float),
                        "rotation": np.array(n.rotation or [0, 0, 0, 1], float),
                        "scale": np.array(n.scale or [1, 1, 1], float),
                        "matrix": None if n.matrix is None else np.array(n.matrix, float).reshape(4, 4).T})
        if time is not None and self.gltf.animations:
            anim = self.gltf.animations[animation]
            for ch in anim.channels:
                if ch.target.path == "weights":
                    continue
                s = anim.samplers[ch.sampler]
                trs[ch.target.node][ch.target.path] = sample(self.accessor(s.input)[:, 0], self.accessor(s.output),
                                                             time, s.interpolation, ch.target.path)
        out = []
        for t in trs:
            if t["matrix"] is not None:
                out.append(t["matrix"])
                continue
            m = np.eye(4)
            m[:3, :3] = quat_to_matrix(t["rotation"]) * t["scale"][None, :]
            m[:3, 3] = t["translation"]
            out.append(m)
        return out

    def world_matrices(self, time: float | None = None) -> dict[int, np.ndarray]:
        """World matrix of every node reachable from the default scene."""
        local = self.local_matrices(time)
        world: dict[int, np.ndarray] = {}
        stack = [(n, np.eye(4)) for n in self.gltf.scenes[self.gltf.scene or 0].nodes]
        while stack:
            n, parent = stack.pop()
            world[n] = parent @ local[n]
            for c in self.gltf.nodes[n].children or []:
                stack.append((c, world[n]))
        return world

    def morph_weights(self, node: int, time: float | None = None, animation: int = 0) -> np.ndarray:
        n = self.gltf.nodes[node]
        mesh = self.gltf.meshes[n.mesh]
        node_w = getattr(n, "weights", None)  # pygltflib has no Node.weights field
        w = np.array(node_w if node_w is not None else (mesh.weights or []), float)
        if time is not None and self.gltf.animations:
            anim = self.gltf.animations[animation]
            for ch in anim.channels:
                if ch.target.path == "weights" and ch.target.node == node:
                    s = anim.samplers[ch.sampler]
                    times = self.accessor(s.input)[:, 0]
                    vals = self.accessor(s.output).reshape(len(times), -1)
                    w = sample(times, vals, time, s.interpolation, "weights")
        return w

    def skinned_mesh_node(self) -> int:
        nodes = [i for i, n in enumerate(self.gltf.nodes) if n.mesh is not None]
        assert len(nodes) == 1, f"expected one mesh node, found {len(nodes)}"
        return nodes[0]

    def posed_vertices(self, time: float | None = None) -> np.ndarray:
        """Vertices of the (single) mesh after morphing and skinning, in the file's units."""
        node_i = self.skinned_mesh_node()
        node = self.gltf.nodes[node_i]
        prim = self.gltf.meshes[node.mesh].primitives[0]
        attrs = prim.attributes
        pos = self.accessor(attrs.POSITION)
        weights = self.morph_weights(node_i, time)
        for lam, target in zip(weights, prim.targets or []):
            if lam != 0:
                pos = pos + lam * self.accessor(target["POSITION"])
        world = self.world_matrices(time)
        if node.skin is None:
            return (np.c_[pos, np.ones(len(pos))] @ world[node_i].T)[:, :3]
        skin = self.gltf.skins[node.skin]
        ibm = self.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
        # the skinned mesh node's own transform is ignored (spec); joints are in scene space
        joint_mats = np.stack([world[j] @ ibm[k] for k, j in enumerate(skin.joints)])
        joints, wts = [], []
        s = 0
        while getattr(attrs, f"JOINTS_{s}", None) is not None:  # pygltflib keeps JOINTS_1 etc. as attributes
            joints.append(self.accessor(_attr(attrs, f"JOINTS_{s}")).astype(np.int64))
            wts.append(self.accessor(_attr(attrs, f"WEIGHTS_{s}")))
            s += 1
        J = np.concatenate(joints, axis=1)
        W = np.concatenate(wts, axis=1)
        ph = np.c_[pos, np.ones(len(pos))]
        out = np.zeros((len(pos), 3))
        for k in range(J.shape[1]):
            M = joint_mats[J[:, k]]
            out += W[:, k:k + 1] * np.einsum("vab,vb->va", M[:, :3, :], ph)
        return out

    def attribute(self, name: str) -> np.ndarray:
        attrs = self.gltf.meshes[self.gltf.nodes[self.skinned_mesh_node()].mesh].primitives[0].attributes
        return self.accessor(_attr(attrs, name))


def _attr(attrs, name: str) -> int:  # noqa: ANN001
    v = getattr(attrs, name, None)
    assert v is not None, f"attribute {name} missing"
    return v


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) → 3×3 rotation (spec convention)."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def sample(times: np.ndarray, values: np.ndarray, t: float, interpolation: str | None, path: str) -> np.ndarray:
    """Animation sampler value at time ``t`` (LINEAR with slerp for rotations, or STEP)."""
    values = values.reshape(len(times), -1)
    if t <= times[0]:
        return values[0]
    if t >= times[-1]:
        return values[-1]
    i = int(np.searchsorted(times, t, side="right") - 1)
    if interpolation == "STEP":
        return values[i]
    a = (t - times[i]) / (times[i + 1] - times[i])
    v0, v1 = values[i], values[i + 1]
    if path != "rotation":
        return (1 - a) * v0 + a * v1
    d = float(np.dot(v0, v1))
    if d < 0:
        v1, d = -v1, -d
    if d > 0.9995:
        q = (1 - a) * v0 + a * v1
    else:
        th = np.arccos(d)
        q = (np.sin((1 - a) * th) * v0 + np.sin(a * th) * v1) / np.sin(th)
    return q / np.linalg.norm(q)
