"""The MHR model: skeleton, parameter transform, one LOD's mesh, skin, blendshapes, correctives.

``Model.evaluate(identity, pose, expression)`` is MHR's forward pass:

    rest   = base + B_id · identity + B_expr · expression (+ correctives(pose))
    joints = FK(parameter_transform · pose)
    posed  = LBS(rest, world · bind⁻¹)

A ``Model`` is pure data plus this pass; reading one from an assets folder is
``mhr_cli.assets.load_model``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mhr_cli.blocks import MAX_RESULT, broadcast_blocks, check_finite_result
from mhr_cli.correctives import Correctives, pose_features
from mhr_cli.definition import ModelDefinition
from mhr_cli.kinematics import SkeletonState, apply_parameter_transform, depth_levels, forward_kinematics
from mhr_cli.skinning import SkinningPlan
from mhr_cli.threads import evaluation_threads, map_in_order


MIN_THREAD_BLOCK = 8  # frames: smaller blocks cost more in hand-offs than a second thread gives


def frame_spans(frames: int, block: int, threads: int) -> list[tuple[int, int]]:
    """``(start, stop)`` blocks of at most ``block`` frames, small enough that ``threads`` share a batch."""
    if threads > 1 and frames >= 2 * MIN_THREAD_BLOCK:
        block = max(MIN_THREAD_BLOCK, min(block, -(-frames // threads)))
    return [(f0, min(frames, f0 + block)) for f0 in range(0, frames, block)]


@dataclass
class Skeleton:
    """Joint hierarchy in Momentum form (parents precede children)."""

    names: list[str]
    parents: np.ndarray        # (J,) int32, -1 = root
    offsets: np.ndarray        # (J, 3) float64, cm
    pre_rotations: np.ndarray  # (J, 3, 3) float64
    rest_scales: np.ndarray    # (J,) float64

    def __post_init__(self) -> None:
        self.levels = depth_levels(self.parents)
        self._index = {n: i for i, n in enumerate(self.names)}

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self._index[name]

    def state(self, joint_params: np.ndarray) -> SkeletonState:
        """Joint parameters ``(F, J, 7)`` → world transforms."""
        return forward_kinematics(self.parents, self.offsets, self.pre_rotations, joint_params, self.rest_scales,
                                  self.levels)

    def bind(self) -> np.ndarray:
        """World transforms at zero parameters ``(J, 4, 4)``: MHR's bind pose."""
        return self.state(np.zeros((1, self.num_joints, 7))).matrices()[0]


@dataclass
class LodMesh:
    """One level of detail: rest mesh, skin and blendshapes."""

    lod: int
    vertices: np.ndarray           # (V, 3) float64, cm
    faces: np.ndarray              # (T, 3) int32
    skin_indices: np.ndarray       # (V, K) int32
    skin_weights: np.ndarray       # (V, K) float32
    identity_shapes: np.ndarray    # (45, V, 3) float32
    expression_shapes: np.ndarray  # (72, V, 3) float32
    identity_names: list[str] = field(default_factory=list)
    expression_names: list[str] = field(default_factory=list)
    uvs: np.ndarray | None = None      # (U, 2) float32, v up (FBX/OpenGL convention)
    uv_faces: np.ndarray | None = None  # (T, 3) int32
    expression_sources: list[str] = field(default_factory=list)  # the FBX's channel names, when renamed

    @property
    def num_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def max_influences(self) -> int:
        return int((self.skin_weights > 0).sum(1).max())


@dataclass
class Posed:
    """Result of an evaluation, batched over F frames; centimetres, model frame."""

    vertices: np.ndarray         # (F, V, 3) float32
    state: SkeletonState         # float64 world transforms
    joint_parameters: np.ndarray  # (F, J, 7) float64

    @property
    def joints(self) -> np.ndarray:
        """World joint positions ``(F, J, 3)`` float32."""
        return self.state.translation.astype(np.float32)

    @property
    def joint_rotations(self) -> np.ndarray:
        """World joint rotations ``(F, J, 3, 3)`` float32."""
        return self.state.rotation.astype(np.float32)

    def arrays(self, faces: np.ndarray) -> dict[str, np.ndarray]:
        """What ``mhr eval`` writes: vertices, joints, joint_rotations, faces (float32, cm, model frame)."""
        return {"vertices": self.vertices.astype(np.float32), "joints": self.joints,
                "joint_rotations": self.joint_rotations, "faces": np.asarray(faces).astype(np.int32)}


class Model:
    """An MHR model at one LOD. Pure data plus the forward pass."""

    def __init__(self, definition: ModelDefinition, skeleton: Skeleton, mesh: LodMesh,
                 bind_world: np.ndarray, correctives: Correctives | None = None,
                 sources: dict[str, str] | None = None, notes: list[str] | None = None):
        self.definition = definition
        self.skeleton = skeleton
        self.mesh = mesh
        self.bind_world = bind_world  # (J, 4, 4) world transforms at zero parameters
        self.inverse_bind = np.linalg.inv(bind_world)
        self.correctives = correctives
        self.sources = dict(sources or {})
        self.notes = list(notes or [])

    @property
    def lod(self) -> int:
        return self.mesh.lod

    @property
    def parameter_names(self) -> list[str]:
        return self.definition.parameter_names

    @property
    def num_parameters(self) -> int:
        return self.definition.num_parameters

    @property
    def faces(self) -> np.ndarray:
        return self.mesh.faces

    @property
    def block_sizes(self) -> dict[str, int]:
        """Length of each parameter block: identity, pose (all model parameters), expression."""
        return {"identity": self.mesh.identity_shapes.shape[0], "pose": self.num_parameters,
                "expression": self.mesh.expression_shapes.shape[0]}

    @property
    def block_names(self) -> dict[str, list[str]]:
        """Names of each block's entries (parameter names; blendshape channel names)."""
        m = self.mesh
        return {"identity": m.identity_names or [f"identity_{i}" for i in range(m.identity_shapes.shape[0])],
                "pose": self.parameter_names,
                "expression": m.expression_names or [f"expression_{i}" for i in range(m.expression_shapes.shape[0])]}

    @property
    def block_aliases(self) -> dict[str, dict[str, int]]:
        """Other names accepted for a block's entries: the FBX channel names of renamed expressions."""
        m = self.mesh
        aliases = {n: i for i, n in enumerate(m.expression_sources) if i < len(m.expression_names)
                   and n != m.expression_names[i]}
        return {"expression": aliases} if aliases else {}

    def broadcast(self, identity: np.ndarray | None = None, pose: np.ndarray | None = None,
                  expression: np.ndarray | None = None, source: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The three blocks validated against this model and broadcast to one frame count."""
        return broadcast_blocks(self.block_sizes, self.block_names, identity, pose, expression, source,
                                self.block_aliases)

    # -- pieces of the forward pass -------------------------------------------------
    @functools.cached_property
    def _sparse_transform(self) -> sp.csr_matrix:
        # MHR's transform is 889 × 204 with ~1 % non-zeros: sparse is faster and sums in a fixed order
        return sp.csr_matrix(self.definition.transform)

    def joint_parameters(self, pose: np.ndarray) -> np.ndarray:
        """Model parameters ``(F, P)`` → joint parameters ``(F, J, 7)``."""
        return apply_parameter_transform(self._sparse_transform, self.definition.offsets,
                                         np.asarray(pose, dtype=np.float64))

    def skeleton_state(self, joint_params: np.ndarray) -> SkeletonState:
        """Joint parameters → world transforms."""
        return self.skeleton.state(joint_params)

    def skinning_transforms(self, state: SkeletonState) -> np.ndarray:
        """``world · bind⁻¹`` per frame and joint, ``(F, J, 4, 4)``."""
        return np.matmul(state.matrices(), self.inverse_bind[None])

    def rest_shape(self, identity: np.ndarray | None = None, expression: np.ndarray | None = None) -> np.ndarray:
        """Un-posed surface for one identity/expression, ``(V, 3)`` float64 (no correctives)."""
        m = self.mesh
        x = m.vertices.copy()
        if identity is not None and np.any(identity):
            x += np.tensordot(np.asarray(identity, np.float64), m.identity_shapes, axes=(0, 0))
        if expression is not None and np.any(expression):
            x += np.tensordot(np.asarray(expression, np.float64), m.expression_shapes, axes=(0, 0))
        return x

    def block_offsets(self, block: str, coefficients: np.ndarray) -> np.ndarray:
        """The rest offsets ``(V, 3)`` float64 of one block's coefficients (``identity``, ``expression``,
        ``correctives``): the sparse fixed-order sum the evaluation adds, so a shape baked into a file
        is the same bytes as the evaluated one's, at any BLAS thread count."""
        return self._plan.shared_columns({block: np.asarray(coefficients, np.float64)})[block].reshape(-1, 3)

    def _shared_columns(self, shared: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``SkinningPlan.shared_columns`` memoised for the last coefficients: sequences reuse one identity."""
        key = {name: c.tobytes() for name, c in shared.items()}
        cached = getattr(self, "_shared_memo", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        columns = self._plan.shared_columns(shared)
        self._shared_memo = (key, columns)
        return columns

    @functools.cached_property
    def _plan(self) -> SkinningPlan:
        m = self.mesh
        V = m.num_vertices
        blocks: dict[str, sp.spmatrix] = {
            # float64, as the rest shape adds them (exact copies of the float32 shapes)
            "identity": sp.csr_matrix(m.identity_shapes.reshape(len(m.identity_shapes), 3 * V).astype(np.float64)),
            "expression": sp.csr_matrix(m.expression_shapes.reshape(len(m.expression_shapes), 3 * V).astype(np.float64)),
        }
        if self.correctives is not None:
            blocks["correctives"] = self.correctives.second
        return SkinningPlan(m.skin_indices, m.skin_weights, blocks)

    frame_block = 64  # frames whose skinning transforms, correctives and rest offsets are in memory at once

    def evaluate(self, identity: np.ndarray | None = None, pose: np.ndarray | None = None,
                 expression: np.ndarray | None = None, correctives: bool = True, source: str = "") -> Posed:
        """MHR forward pass, batched. Any argument may be omitted (zeros) or given for one frame.

        identity (45,)|(F,45), pose (204,)|(F,204) model parameters, expression (72,)|(F,72).
        Frames go through in blocks of at most ``frame_block``, spread over ``evaluation_threads()``
        threads: the memory beyond the result is bounded, and a frame's vertices are the same bytes
        whatever batch it is evaluated in and whatever the thread count. Non-finite joints
        or vertices (parameters that overflow) raise InvalidParameters naming ``source`` and the frame.
        """
        ident, pose_, expr = self.broadcast(identity, pose, expression, source)
        jp = self.joint_parameters(pose_)
        F, J = jp.shape[:2]
        state = SkeletonState(np.empty((F, J, 3, 3)), np.empty((F, J, 3)), np.empty((F, J)))
        # A shared identity/expression is one offset column for every frame, varying ones are per frame;
        # both are added to the base shape in the same order, so a frame's bytes never depend on which
        # blocks the batch it is evaluated in happens to share (zero blocks add nothing).
        shared: dict[str, np.ndarray] = {}
        varying: dict[str, np.ndarray] = {}
        for name, block in (("identity", ident), ("expression", expr)):
            if not np.all(block == block[:1]):
                varying[name] = block
            elif np.any(block[0]):
                shared[name] = np.array(block[0])
        columns = self._shared_columns(shared)
        x0 = self.mesh.vertices.astype(np.float64, copy=False)
        verts = np.empty((F, self.mesh.num_vertices, 3), np.float32)
        with_correctives = correctives and self.correctives is not None
        self._plan.prepare(J)  # the plan's lazily built parts exist before threads share it

        def run(span: tuple[int, int]) -> None:
            f0, f1 = span
            block = self.skeleton_state(jp[f0:f1])
            state.rotation[f0:f1], state.translation[f0:f1], state.scale[f0:f1] = \
                block.rotation, block.translation, block.scale
            coeffs = {name: c[f0:f1] for name, c in varying.items()}
            if with_correctives:
                coeffs["correctives"] = self.correctives.hidden(pose_features(jp[f0:f1]))
            check_finite_result("joints", block.translation, pose_, source, self.parameter_names,
                                self.definition.scale_mask, first=f0)
            _, finite = self._plan.evaluate_checked(x0, self.skinning_transforms(block), coeffs, out=verts[f0:f1],
                                                    shared=columns, limit=MAX_RESULT)
            if not finite:  # the check names the first bad frame and the parameters that overflow
                check_finite_result("vertices", verts[f0:f1], pose_, source, self.parameter_names,
                                    self.definition.scale_mask, first=f0)

        threads = evaluation_threads()
        map_in_order(run, frame_spans(F, self.frame_block, threads), threads)
        return Posed(verts, state, jp)
