"""BVH writer (``.bvh``): the skeleton's hierarchy and its motion, one line per frame.

BVH has no pre-rotations and no scale: at zero rotation every joint's frame is the world's, and
a child sits at ``OFFSET`` in its parent's frame. The rig's transforms are baked into that form
so that every joint's world position is exactly the rig's:

* the **rest** (zero rotations) is the rig's rest orientation: each joint's BVH rotation is its
  world rotation relative to the rest, ``G_j = R_j · Q_jᵀ`` (``R_j`` world rotation at the frame,
  ``Q_j`` at rest), and its channels hold the local ``L_j = G_parentᵀ · G_j``;
* a joint's **offset** is its position in its parent's BVH frame, ``G_parentᵀ (p_j − p_parent)``
  (world positions, so pre-rotations and the skeleton's scale are baked in). Where that is the
  same in every frame it is the ``OFFSET`` and the joint has 3 rotation channels; where it varies
  (the root, a joint whose translation is animated, a joint placed by a folded-away joint that
  rotates) the joint also has ``Xposition Yposition Zposition`` channels holding it each frame,
  and its ``OFFSET`` is the first frame's value. Position channels replace the offset (Blender's,
  MotionBuilder's reading);
* rotation channels in the chosen order (default ``ZXY``: ``Zrotation Xrotation Yrotation``, the
  matrix ``Rz · Rx · Ry``), in degrees, unwrapped along the frames so no channel jumps by 360°
  or takes the other of the two equivalent Euler solutions;
* lengths in centimetres (the model's) or metres; ``Frame Time`` is ``1 / fps``.

Leaves get an ``End Site`` half their own offset further along. No mesh is written.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mhr_cli.errors import InvalidOutput
from mhr_cli.files import write_bytes_atomic
from mhr_cli.formats import Progress
from mhr_cli.rigpose import RigPose
from mhr_cli.rotations import EULER_ORDERS as ORDERS
from mhr_cli.rotations import matrix_to_euler

DEFAULT_ORDER = "ZXY"
UNITS = {"cm": 1.0, "m": 0.01}
STATIC_EPS = 1e-6      # cm: a joint's offset varying less than this over the frames is constant


# -- Euler channels ---------------------------------------------------------------------

def unwrap(angles: np.ndarray) -> np.ndarray:
    """Euler triples ``(F, J, 3)`` made continuous along the frames: each frame takes, of the two
    equivalent triples and their whole turns, the one nearest the previous frame's."""
    out = np.empty_like(angles)
    prev = angles[0]
    for f in range(angles.shape[0]):
        a = angles[f]
        b = np.stack([a[..., 0] + np.pi, np.pi - a[..., 1], a[..., 2] + np.pi], axis=-1)
        a = a + 2 * np.pi * np.round((prev - a) / (2 * np.pi))
        b = b + 2 * np.pi * np.round((prev - b) / (2 * np.pi))
        pick = np.where((np.abs(b - prev).sum(-1) < np.abs(a - prev).sum(-1))[..., None], b, a)
        prev = out[f] = pick
    return out


# -- what the file holds ------------------------------------------------------------------

class BvhMotion:
    """The BVH hierarchy (names, parents, offsets, channels) and motion values of a rig."""

    def __init__(self, rig: RigPose, order: str = DEFAULT_ORDER, units: str = "cm"):
        if order not in ORDERS:
            raise InvalidOutput(f"{rig.source}: BVH rotation order '{order}' is not one of {', '.join(ORDERS)}")
        if units not in UNITS:
            raise InvalidOutput(f"{rig.source}: BVH units '{units}' must be cm or m")
        parents = np.asarray(rig.parents)
        roots = np.flatnonzero(parents < 0)
        if len(roots) != 1:
            raise InvalidOutput(f"{rig.source}: BVH holds one hierarchy; the rig has {len(roots)} root joints")
        self.names, self.parents, self.order, self.units = list(rig.joint_names), parents, order, units
        Rw, pw = rig.pose.world_rotation, rig.pose.world_translation
        Q = rig.rest.world_rotation
        G = Rw @ np.swapaxes(Q[:1], -1, -2)                  # rotation relative to the rest, per frame
        F, J = rig.pose.scale.shape
        local = np.empty_like(G)
        offset = np.empty((F, J, 3))
        for j, par in enumerate(parents):
            if par < 0:
                local[:, j], offset[:, j] = G[:, j], pw[:, j]
            else:
                Gp = np.swapaxes(G[:, par], -1, -2)
                local[:, j] = Gp @ G[:, j]
                offset[:, j] = np.einsum("fab,fb->fa", Gp, pw[:, j] - pw[:, par])
        self.positions = (np.abs(offset - offset[:1]).max(axis=(0, 2)) > STATIC_EPS) | (parents < 0)
        self.offset = offset * UNITS[units]
        self.angles = np.degrees(unwrap(matrix_to_euler(local, order)))
        self.frame_time = 1.0 / float(rig.fps)
        self.children = [[int(c) for c in np.flatnonzero(parents == j)] for j in range(J)]

    @property
    def num_frames(self) -> int:
        return self.angles.shape[0]

    def channels(self, j: int) -> list[str]:
        rot = [f"{a}rotation" for a in self.order]
        return (["Xposition", "Yposition", "Zposition"] if self.positions[j] else []) + rot

    def motion(self) -> np.ndarray:
        """The MOTION block's numbers ``(F, channels)`` in hierarchy (depth-first) order."""
        cols = []
        for j in self.depth_first():
            if self.positions[j]:
                cols.append(self.offset[:, j])
            cols.append(self.angles[:, j])
        return np.concatenate(cols, axis=1)

    def depth_first(self) -> list[int]:
        out: list[int] = []
        stack = [int(np.flatnonzero(self.parents < 0)[0])]
        while stack:
            j = stack.pop()
            out.append(j)
            stack.extend(reversed(self.children[j]))
        return out

    def text(self) -> str:
        """The whole file."""
        digits = 6 if self.units == "cm" else 8
        num = f"{{:.{digits}f}}"
        lines = ["HIERARCHY"]

        def vec(v: np.ndarray) -> str:
            return " ".join(num.format(x) for x in (np.round(v, digits) + 0.0).tolist())

        def visit(j: int, depth: int) -> None:
            pad = "\t" * depth
            kind = "ROOT" if self.parents[j] < 0 else "JOINT"
            lines.append(f"{pad}{kind} {self.names[j]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {vec(self.offset[0, j])}")
            ch = self.channels(j)
            lines.append(f"{pad}\tCHANNELS {len(ch)} {' '.join(ch)}")
            if self.children[j]:
                for c in self.children[j]:
                    visit(c, depth + 1)
            else:
                tip = 0.5 * self.offset[0, j] if np.linalg.norm(self.offset[0, j]) > 0 else \
                    np.array([0.0, 1.0, 0.0]) * UNITS[self.units]
                lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {vec(tip)}", f"{pad}\t}}"])
            lines.append(f"{pad}}}")

        visit(self.depth_first()[0], 0)
        lines += ["MOTION", f"Frames: {self.num_frames}", f"Frame Time: {self.frame_time:.8f}"]
        values = np.round(self.motion(), digits) + 0.0      # no "-0.000000"
        fmt = " ".join([num] * values.shape[1])
        lines += [fmt.format(*row) for row in values.tolist()]
        return "\n".join(lines) + "\n"


def _check_names(names: list[str], source: str) -> None:
    seen: set[str] = set()
    for n in names:
        if not n or not n.isascii() or any(c.isspace() or c in "{}" for c in n):
            raise InvalidOutput(f"{source}: joint name {n!r} cannot be written to BVH (ASCII, no spaces or braces)")
        if n in seen:
            raise InvalidOutput(f"{source}: joint name {n!r} appears twice; BVH joint names must be unique")
        seen.add(n)


def write_bvh(path: Path, rig: RigPose, progress: Progress | None = None, units: str | None = None,
              rotation_order: str | None = None) -> list[Path]:
    """Write the rig's skeleton and motion as BVH (``units`` cm|m, default cm; ``rotation_order``
    one of :data:`ORDERS`, default ZXY)."""
    _check_names(rig.joint_names, rig.source)
    motion = BvhMotion(rig, rotation_order or DEFAULT_ORDER, units or "cm")
    if progress:
        progress(0.5)
    write_bytes_atomic(path, motion.text().encode("ascii"))
    if progress:
        progress(1.0)
    return [Path(path)]
