"""What a rigged, animated file holds, as plain arrays: the core evaluates it once for every writer.

``mhr_cli.evaluate.pose_rig`` fills a :class:`RigPose` (skeleton, per-frame local joint
transforms, each LOD's base shape, skin and live morphs with their weights) and
``posed_frames`` a :class:`PosedFrames` (posed vertices, frame by frame). Writers in
``mhr_cli.formats`` receive one of these and only convert units and axes and encode bytes;
nothing here needs the model's maths. Lengths are the model's centimetres, Y up.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from mhr_cli.errors import InvalidOutput

# How the pose correctives are in a file.
CORRECTIVES_NONE = "none"        # the model has none, or they were turned off
CORRECTIVES_BAKED = "baked"      # a single pose: added to the base shape (exact)
CORRECTIVES_MORPHS = "morphs"    # an animation: one morph per active hidden unit, driven by its activation (exact)
CORRECTIVES_DROPPED = "dropped"  # an animation without --bake-correctives: not in the file


@dataclass(frozen=True)
class JointTracks:
    """Joint transforms of F frames: the local ones, Momentum's ``T(offset + t) · Rpre · R(euler) · S``,
    and the world ones they compose to (``p_world = t + s · R · p_local``), evaluated once in the
    core so no writer computes kinematics."""

    translation: np.ndarray  # (F, J, 3) float64, cm
    rotation: np.ndarray     # (F, J, 3, 3) float64, pre-rotation included
    quaternion: np.ndarray   # (F, J, 4) float64 (x, y, z, w) of ``rotation``, continuous along the frames
    scale: np.ndarray        # (F, J) float64, uniform
    euler: np.ndarray        # (F, J, 3) float64, the joint's own Euler angles (rad, Rz·Ry·Rx), without Rpre
    world_rotation: np.ndarray     # (F, J, 3, 3) float64
    world_translation: np.ndarray  # (F, J, 3) float64, cm
    world_scale: np.ndarray        # (F, J) float64

    @property
    def num_frames(self) -> int:
        return self.scale.shape[0]


@dataclass(frozen=True)
class Morph:
    """One blendshape: the vertices it moves and their offsets."""

    name: str
    kind: str            # "identity" | "expression" | "corrective"
    indices: np.ndarray  # (n,) sorted vertex indices
    deltas: np.ndarray   # (n, 3) float32, cm
    source: str = ""     # the asset's own name for it (an FBX channel name), when it differs
    scale: float = 1.0   # MHR's coefficient = weight × scale (unit-range morphs are rescaled)

    def __post_init__(self) -> None:
        if not self.source:
            object.__setattr__(self, "source", self.name)

    def dense(self, num_vertices: int) -> np.ndarray:
        """The offsets of every vertex ``(V, 3)`` float32."""
        out = np.zeros((num_vertices, 3), np.float32)
        out[self.indices] = self.deltas
        return out


@dataclass(frozen=True)
class RigMesh:
    """One LOD's skinned mesh: base shape (with whatever is baked), skin, live morphs."""

    lod: int
    points: np.ndarray            # (V, 3) float64, cm, in the bind pose
    faces: np.ndarray             # (T, 3) int32
    uvs: np.ndarray | None        # (U, 2) float32, v up (FBX convention)
    uv_faces: np.ndarray | None   # (T, 3) int32
    skin_indices: np.ndarray      # (V, K) int32
    skin_weights: np.ndarray      # (V, K) float32, rows sum to 1
    morphs: tuple[Morph, ...]
    weights: np.ndarray           # (F, M) float64, each morph's weight per frame

    @property
    def num_vertices(self) -> int:
        return self.points.shape[0]


def morph_records(mesh: RigMesh) -> list[dict[str, Any]]:
    """What files record about their morphs (name, kind, the asset's name, scale to MHR's coefficient)."""
    return [{"name": m.name, "kind": m.kind, "source": m.source, "scale": float(m.scale)} for m in mesh.morphs]


@dataclass(frozen=True)
class RigPose:
    """Everything a rigged file needs for every frame, evaluated once by ``pose_rig``."""

    name: str                     # e.g. the animation's name (the parameter file's stem)
    source: str                   # where the parameters came from, for messages
    fps: float
    joint_names: list[str]
    parents: np.ndarray           # (J,) int32, -1 = root
    pre_rotations: np.ndarray     # (J, 3, 3) each joint's fixed pre-rotation (Rpre)
    bind_world: np.ndarray        # (J, 4, 4) world transforms at zero parameters (the skin's bind)
    inverse_bind: np.ndarray      # (J, 4, 4)
    rest: JointTracks             # one frame: zero parameters, or the personal skeleton with bake_identity
    pose: JointTracks             # F frames
    meshes: dict[int, RigMesh]    # by LOD
    correctives: str              # one of the CORRECTIVES_* above
    bake_identity: bool
    identity: np.ndarray          # (F, 45) the parameters evaluated, for the files' metadata
    parameters: np.ndarray        # (F, P)
    expression: np.ndarray        # (F, 72)
    parameter_names: list[str]
    identity_names: list[str]
    expression_names: list[str]
    scale_mask: np.ndarray        # (P,) bool, the skeleton-scale parameters
    sources: dict[str, dict[str, str]] = field(default_factory=dict)  # model files: name and SHA-256, by key
    provenance: dict[str, Any] = field(default_factory=dict)          # what the caller records about inputs
    units: str = "cm"             # the length unit the file should use where its format lets one choose
    notes: list[str] = field(default_factory=list)                    # what the evaluation wants said (once)

    @property
    def num_frames(self) -> int:
        return self.pose.num_frames

    @property
    def animated(self) -> bool:
        return self.num_frames > 1

    @property
    def lods(self) -> list[int]:
        return sorted(self.meshes)

    @property
    def mesh(self) -> RigMesh:
        """The mesh of a single-LOD rig (writers that hold one LOD)."""
        if len(self.meshes) != 1:
            raise InvalidOutput(f"this format holds one LOD at a time, got LODs {self.lods}")
        return next(iter(self.meshes.values()))


@dataclass(frozen=True)
class PosedFrames:
    """Posed vertices of F frames, produced block by block so long sequences never sit in memory."""

    lod: int
    num_vertices: int
    faces: np.ndarray             # (T, 3) int32
    uvs: np.ndarray | None
    uv_faces: np.ndarray | None
    num_frames: int
    correctives: bool             # whether the pose correctives are in the vertices
    blocks: Callable[[], Iterator[np.ndarray]] = field(repr=False)  # yields (f, V, 3) float32 cm, in order

    def vertices(self) -> Iterator[np.ndarray]:
        """Each frame's posed vertices ``(V, 3)`` float32, in order."""
        for block in self.blocks():
            yield from block
