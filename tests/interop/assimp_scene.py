"""What assimp (Debian's libassimp, 5.2.5) makes of a file, and what an engine would draw from it.

``assimp_probe.cpp`` beside this file is compiled on first use with ``g++ … -lassimp`` and cached
under ``$MHR_TOOL_CACHE`` (default ``<tmp>/mhr-interop-tools``) keyed by the source's hash. It
imports with ``aiProcess_Triangulate`` only — the step every engine asks for, and one that never
welds, reorders or drops vertices (``JoinIdenticalVertices`` would) — and dumps the scene.

``AssimpScene.pose(t)`` then evaluates the scene as an assimp-based engine does:

* node channels sampled at ``t · ticksPerSecond`` ticks: positions and scalings linearly,
  rotations by shortest-path slerp (``aiQuaternion::Interpolate``), clamped to the first/last key;
  a node without a channel (or a channel without keys of one kind) keeps its ``mTransformation``
  (or that part of its decomposition); local = T · R · S;
* world transforms through the whole hierarchy, ``$AssimpFbx$`` pivot helpers included;
* morph then skin: ``v = Σ_k w_k · world(bone_k) · offset_k · (base + Σ_i λ_i (target_i − base))``
  (assimp stores morph targets as absolute positions), λ from the animation's morph channel at
  ``t`` (linear between keys) or else the anim mesh's ``mWeight``; vertices with no bone weight
  (and unskinned meshes) take the mesh node's world transform instead.

Install: ``apt-get install -y g++ libassimp-dev`` (``assimp-utils`` adds the ``assimp`` CLI).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("assimp_probe.cpp")
INSTALL_HINT = "apt-get install -y g++ libassimp-dev"
TRIANGULATE = 0x8  # aiProcess_Triangulate


class AssimpUnavailable(RuntimeError):
    """The probe cannot be built (no g++ or no libassimp-dev)."""


class AssimpImportError(RuntimeError):
    """assimp refused the file; ``message`` is its error string, verbatim."""

    def __init__(self, path: Path, message: str):
        super().__init__(f"assimp refused {path.name}: {message}")
        self.path = path
        self.message = message


def _cache_dir() -> Path:
    return Path(os.environ.get("MHR_TOOL_CACHE", Path(tempfile.gettempdir()) / "mhr-interop-tools"))


def build_probe() -> Path:
    """The compiled probe (built once per source hash); raises ``AssimpUnavailable`` naming the apt packages."""
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]
    binary = _cache_dir() / f"assimp_probe-{digest}"
    if binary.is_file():
        return binary
    cxx = shutil.which("g++")
    if cxx is None:
        raise AssimpUnavailable(f"g++ not found: install it with `{INSTALL_HINT}`")
    if not Path("/usr/include/assimp/Importer.hpp").is_file():
        raise AssimpUnavailable(f"assimp headers not found (/usr/include/assimp): install them with `{INSTALL_HINT}`")
    binary.parent.mkdir(parents=True, exist_ok=True)
    tmp = binary.with_name(f"{binary.name}.{os.getpid()}.tmp")
    done = subprocess.run([cxx, "-O1", "-std=c++17", "-o", str(tmp), str(SOURCE), "-lassimp"],
                          capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        raise AssimpUnavailable(f"building {SOURCE.name} failed (is libassimp-dev installed? `{INSTALL_HINT}`):\n"
                                f"{done.stderr[-3000:]}")
    tmp.replace(binary)  # atomic: parallel builds never see half a binary
    return binary


# -- the dumped scene ----------------------------------------------------------------------------

@dataclass
class AssimpNode:
    name: str
    parent: int                     # index into AssimpScene.nodes, -1 for the root
    transform: np.ndarray           # (4, 4) mTransformation, column vectors
    meshes: list[int]
    metadata: dict


@dataclass
class AssimpBone:
    name: str
    offset: np.ndarray              # (4, 4) mOffsetMatrix: mesh space → bone space at bind
    vertex_ids: np.ndarray          # (n,) uint32
    weights: np.ndarray             # (n,) float32


@dataclass
class AssimpAnimMesh:
    name: str
    weight: float                   # mWeight (glTF: mesh.weights; FBX: DeformPercent / 100)
    vertices: np.ndarray | None     # (V, 3) absolute positions of the target
    normals: np.ndarray | None


@dataclass
class AssimpMesh:
    name: str
    vertices: np.ndarray            # (V, 3) float32, mesh space
    normals: np.ndarray | None
    uv0: np.ndarray | None
    face_sizes: np.ndarray
    face_indices: np.ndarray
    bones: list[AssimpBone]
    anim_meshes: list[AssimpAnimMesh]
    morphing_method: int

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3) faces; only meaningful when every face is a triangle (aiProcess_Triangulate)."""
        assert (self.face_sizes == 3).all(), "mesh has non-triangle faces"
        return self.face_indices.reshape(-1, 3).astype(np.int64)

    def influences(self) -> np.ndarray:
        """Number of bones weighting each vertex (weight > 0)."""
        n = np.zeros(len(self.vertices), np.int64)
        for b in self.bones:
            np.add.at(n, b.vertex_ids[b.weights > 0].astype(np.int64), 1)
        return n


@dataclass
class AssimpChannel:
    node: str
    position: tuple[np.ndarray, np.ndarray]   # (times in ticks, (n, 3))
    rotation: tuple[np.ndarray, np.ndarray]   # (times, (n, 4) quaternions x, y, z, w)
    scaling: tuple[np.ndarray, np.ndarray]


@dataclass
class AssimpMorphChannel:
    name: str                                  # the node (glTF) or mesh the weights drive
    times: np.ndarray                          # (K,) ticks
    weights: np.ndarray                        # (K, num anim meshes): 0 where a key does not list a target


@dataclass
class AssimpAnimation:
    name: str
    duration: float
    ticks_per_second: float
    channels: list[AssimpChannel]
    morph_channels: list[AssimpMorphChannel]
    mesh_channels: list[dict]


@dataclass
class AssimpScene:
    """A scene as assimp imported it (see the module docstring for how ``pose`` evaluates it)."""

    path: Path
    version: str
    metadata: dict
    nodes: list[AssimpNode]
    meshes: list[AssimpMesh]
    animations: list[AssimpAnimation]
    _index: dict[str, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._index = {}
        for i, n in enumerate(self.nodes):
            self._index.setdefault(n.name, i)

    # counts the tests check
    @property
    def num_meshes(self) -> int:
        return len(self.meshes)

    @property
    def bone_names(self) -> list[str]:
        """Distinct bone names over all meshes, in first-seen order."""
        seen: dict[str, None] = {}
        for m in self.meshes:
            for b in m.bones:
                seen.setdefault(b.name, None)
        return list(seen)

    @property
    def num_bones(self) -> int:
        return len(self.bone_names)

    @property
    def num_morph_targets(self) -> int:
        return sum(len(m.anim_meshes) for m in self.meshes)

    @property
    def num_channels(self) -> int:
        return sum(len(a.channels) for a in self.animations)

    @property
    def num_morph_channels(self) -> int:
        return sum(len(a.morph_channels) for a in self.animations)

    def node(self, name: str) -> AssimpNode:
        return self.nodes[self._index[name]]

    def mesh_nodes(self, mesh_index: int) -> list[int]:
        return [i for i, n in enumerate(self.nodes) if mesh_index in n.meshes]

    # evaluation
    def local_transforms(self, time_s: float | None = None, animation: int = 0) -> list[np.ndarray]:
        """Every node's local matrix at ``time_s`` seconds (``None``: the static ``mTransformation``)."""
        local = [n.transform.copy() for n in self.nodes]
        if time_s is None or not self.animations:
            return local
        anim = self.animations[animation]
        ticks = time_s * (anim.ticks_per_second or 25.0)  # assimp's documented fallback rate is 25
        for ch in anim.channels:
            i = self._index.get(ch.node)
            if i is None:
                continue
            t0, r0, s0 = decompose(local[i])
            t = _sample_linear(*ch.position, ticks) if len(ch.position[0]) else t0
            r = _sample_slerp(*ch.rotation, ticks) if len(ch.rotation[0]) else r0
            s = _sample_linear(*ch.scaling, ticks) if len(ch.scaling[0]) else s0
            local[i] = compose(t, r, s)
        return local

    def world_transforms(self, time_s: float | None = None, animation: int = 0) -> dict[str, np.ndarray]:
        """Node name → world matrix (first node of each name)."""
        mats = self._worlds(self.local_transforms(time_s, animation))
        return {n.name: mats[self._index[n.name]] for n in self.nodes}

    def _worlds(self, local: list[np.ndarray]) -> list[np.ndarray]:
        world: list[np.ndarray] = []
        for n, m in zip(self.nodes, local):  # dumped depth-first: parents come first
            world.append(m if n.parent < 0 else world[n.parent] @ m)
        return world

    def morph_weights(self, mesh_index: int, time_s: float | None = None, animation: int = 0) -> np.ndarray:
        """The anim-mesh weights of a mesh at ``time_s``: its morph channel if any, else ``mWeight``."""
        mesh = self.meshes[mesh_index]
        w = np.array([a.weight for a in mesh.anim_meshes], np.float64)
        if time_s is None or not self.animations:
            return w
        anim = self.animations[animation]
        # glTF channels are named after the mesh's node; FBX ones "node*k", k the mesh's slot in
        # that node's mMeshes (assimp's FBX converter)
        names = {mesh.name} | {self.nodes[i].name for i in self.mesh_nodes(mesh_index)}
        names |= {f"{self.nodes[i].name}*{self.nodes[i].meshes.index(mesh_index)}" for i in self.mesh_nodes(mesh_index)}
        for ch in anim.morph_channels:
            if ch.name in names:
                ticks = time_s * (anim.ticks_per_second or 25.0)
                sampled = _sample_linear(ch.times, ch.weights, ticks)
                w = np.zeros(len(w))  # a target a key does not list has weight 0 then
                w[: min(len(w), len(sampled))] = sampled[: len(w)]
        return w

    def pose(self, time_s: float | None = None, animation: int = 0, normalize: bool = False,
             weights: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Mesh name → (V, 3) world positions an engine would draw at ``time_s`` seconds.

        assimp hands bone weights over as the file has them; ``normalize=True`` divides each
        vertex's skinned position by its total weight (what the FBX SDK's Normalize clusters and
        Blender do). ``weights`` overrides the morph weights of the named meshes."""
        world = self._worlds(self.local_transforms(time_s, animation))
        out: dict[str, np.ndarray] = {}
        for mi, mesh in enumerate(self.meshes):
            base = mesh.vertices.astype(np.float64)
            w = self.morph_weights(mi, time_s, animation)
            if weights is not None and mesh.name in weights:
                w = np.asarray(weights[mesh.name], np.float64)
            for lam, am in zip(w, mesh.anim_meshes):
                if lam != 0.0 and am.vertices is not None:
                    base = base + lam * (am.vertices.astype(np.float64) - mesh.vertices)
            hom = np.c_[base, np.ones(len(base))]
            acc = np.zeros((len(base), 3))
            total = np.zeros(len(base))
            for b in mesh.bones:
                M = world[self._index[b.name]] @ b.offset
                ids = b.vertex_ids.astype(np.int64)
                wt = b.weights.astype(np.float64)
                np.add.at(acc, ids, wt[:, None] * (hom[ids] @ M.T)[:, :3])
                np.add.at(total, ids, wt)
            nodes = self.mesh_nodes(mi)
            node_world = world[nodes[0]] if nodes else np.eye(4)
            free = total == 0
            if normalize:
                acc[~free] /= total[~free, None]
            acc[free] = (hom[free] @ node_world.T)[:, :3]
            key = mesh.name if mesh.name not in out else f"{mesh.name}#{mi}"
            out[key] = acc
        return out


# -- maths ---------------------------------------------------------------------------------------

def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) → 3×3 rotation (normalised first, as aiQuaternion::GetMatrix assumes unit length)."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def compose(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = quat_to_matrix(q) * np.asarray(s, np.float64)[None, :]
    M[:3, 3] = t
    return M


def decompose(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """T, R (x, y, z, w), S of an affine matrix (aiMatrix4x4::Decompose: scale from column lengths)."""
    A = M[:3, :3]
    s = np.linalg.norm(A, axis=0)
    if np.linalg.det(A) < 0:
        s[0] = -s[0]
    return M[:3, 3].copy(), matrix_to_quat(A / s[None, :]), s


def _bracket(times: np.ndarray, t: float) -> tuple[int, int, float]:
    if t <= times[0] or len(times) == 1:
        return 0, 0, 0.0
    if t >= times[-1]:
        return len(times) - 1, len(times) - 1, 0.0
    j = int(np.searchsorted(times, t, side="right"))
    i = j - 1
    return i, j, float((t - times[i]) / (times[j] - times[i]))


def _sample_linear(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    i, j, f = _bracket(times, t)
    return (1 - f) * values[i] + f * values[j]


def _sample_slerp(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    i, j, f = _bracket(times, t)
    a, b = values[i] / np.linalg.norm(values[i]), values[j] / np.linalg.norm(values[j])
    cos = float(a @ b)
    if cos < 0:  # shortest path, as aiQuaternion::Interpolate
        b, cos = -b, -cos
    if 1.0 - cos > 1e-6:
        omega = np.arccos(min(cos, 1.0))
        q = (np.sin((1 - f) * omega) * a + np.sin(f * omega) * b) / np.sin(omega)
    else:
        q = (1 - f) * a + f * b
    return q / np.linalg.norm(q)


# -- loading -------------------------------------------------------------------------------------

def assimp_scene(path: str | Path, flags: int | None = None, workdir: str | Path | None = None,
                 preserve_pivots: bool = True) -> AssimpScene:
    """Import ``path`` with assimp and return the scene; raises ``AssimpImportError`` with assimp's message.

    ``flags`` is a raw ``aiPostProcessSteps`` mask (default: ``aiProcess_Triangulate`` only);
    ``preserve_pivots`` is ``AI_CONFIG_IMPORT_FBX_PRESERVE_PIVOTS`` (assimp's default: on).
    """
    path = Path(path)
    probe = build_probe()
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        prefix = Path(tmp) / "scene"
        cmd = [str(probe), str(path), str(prefix)]
        if flags is not None:
            cmd += ["--flags", str(int(flags))]
        if not preserve_pivots:
            cmd.append("--no-pivots")
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if done.returncode == 2:
            msg = json.loads((prefix.with_suffix(".json")).read_text())["error"]
            raise AssimpImportError(path, msg)
        if done.returncode != 0:
            raise RuntimeError(f"assimp_probe crashed on {path} (exit {done.returncode}):\n{done.stderr[-3000:]}")
        doc = json.loads(prefix.with_suffix(".json").read_text())
        blob = prefix.with_suffix(".bin").read_bytes()
    return _scene(path, doc, blob)


def _array(blob: bytes, ref: dict | None) -> np.ndarray | None:
    if ref is None:
        return None
    offset, count, dtype = ref["@"]
    return np.frombuffer(blob, dtype=np.dtype(dtype).newbyteorder("<"), count=count,
                         offset=offset).reshape(ref["shape"]).copy()


def _matrix(values: list[float]) -> np.ndarray:
    return np.array(values, np.float64).reshape(4, 4)


def _scene(path: Path, doc: dict, blob: bytes) -> AssimpScene:
    nodes = [AssimpNode(n["name"], n["parent"], _matrix(n["transform"]), n["meshes"], n["metadata"])
             for n in doc["nodes"]]
    meshes = []
    for m in doc["meshes"]:
        bones = [AssimpBone(b["name"], _matrix(b["offset"]), _array(blob, b["vertex_ids"]), _array(blob, b["weights"]))
                 for b in m["bones"]]
        anims = [AssimpAnimMesh(a["name"], a["weight"], _array(blob, a["vertices"]), _array(blob, a["normals"]))
                 for a in m["anim_meshes"]]
        meshes.append(AssimpMesh(m["name"], _array(blob, m["vertices"]), _array(blob, m["normals"]),
                                 _array(blob, m.get("uv0")), _array(blob, m["face_sizes"]),
                                 _array(blob, m["face_indices"]), bones, anims, m["morphing_method"]))
    animations = []
    for a in doc["animations"]:
        chans = [AssimpChannel(c["node"], *(( _array(blob, c[k]["times"]), _array(blob, c[k]["values"]))
                                          for k in ("position", "rotation", "scaling")))
                 for c in a["channels"]]
        morphs = []
        for c in a["morph_channels"]:
            n = 1 + max((max(k["values"], default=-1) for k in c["keys"]), default=-1)
            w = np.zeros((len(c["keys"]), n))
            for r, k in enumerate(c["keys"]):
                w[r, k["values"]] = k["weights"]
            morphs.append(AssimpMorphChannel(c["name"], np.array([k["time"] for k in c["keys"]], np.float64), w))
        animations.append(AssimpAnimation(a["name"], a["duration"], a["ticks_per_second"], chans, morphs,
                                          a["mesh_channels"]))
    return AssimpScene(path, doc["assimp_version"], doc["metadata"], nodes, meshes, animations)
