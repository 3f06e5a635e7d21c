"""An independent BVH reader (for the tests), and its own tests on hand-written files.

It follows the BVH convention as Blender's importer and MotionBuilder read it, written here
from the format's description without the project's code: a joint's rotation channels, in the
order listed, compose ``R = R_first · R_second · R_third`` (intrinsic rotations, degrees);
position channels, where a joint has them, replace its ``OFFSET``; a child sits at
``p_parent + R_parent_world · offset``. Rotations go through scipy's ``Rotation``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation


@dataclass
class BvhJoint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end_site: np.ndarray | None = None


@dataclass
class Bvh:
    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray                     # (F, channels)
    columns: dict[int, slice] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def num_frames(self) -> int:
        return self.motion.shape[0]

    def world(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``(J, 3)`` and rotations ``(J, 3, 3)`` at ``frame``."""
        row = self.motion[frame]
        J = len(self.joints)
        pos, rot = np.zeros((J, 3)), np.zeros((J, 3, 3))
        for j, joint in enumerate(self.joints):
            vals = dict(zip(joint.channels, row[self.columns[j]]))
            local_t = np.array([vals.get(f"{a}position", joint.offset[i]) for i, a in enumerate("XYZ")])
            order = "".join(c[0].upper() for c in joint.channels if c.lower().endswith("rotation"))
            angles = [vals[f"{a}rotation"] for a in order]
            local_r = Rotation.from_euler(order, angles, degrees=True).as_matrix() if order else np.eye(3)
            if joint.parent < 0:
                pos[j], rot[j] = local_t, local_r
            else:
                pos[j] = pos[joint.parent] + rot[joint.parent] @ local_t
                rot[j] = rot[joint.parent] @ local_r
        return pos, rot


def read_bvh(path: str | Path) -> Bvh:
    tokens = Path(path).read_text().split()
    i = 0
    joints: list[BvhJoint] = []
    stack: list[int] = []

    def take() -> str:
        nonlocal i
        i += 1
        return tokens[i - 1]

    assert take() == "HIERARCHY"
    while True:
        t = take()
        if t in ("ROOT", "JOINT"):
            name = take()
            assert take() == "{"
            assert take() == "OFFSET"
            offset = np.array([float(take()) for _ in range(3)])
            assert take() == "CHANNELS"
            channels = [take() for _ in range(int(take()))]
            joints.append(BvhJoint(name, stack[-1] if stack else -1, offset, channels))
            stack.append(len(joints) - 1)
        elif t == "End":
            assert take() == "Site" and take() == "{" and take() == "OFFSET"
            joints[stack[-1]].end_site = np.array([float(take()) for _ in range(3)])
            assert take() == "}"
        elif t == "}":
            stack.pop()
        elif t == "MOTION":
            break
        else:
            raise ValueError(f"unexpected token {t!r}")
    assert take() == "Frames:"
    F = int(take())
    assert take() == "Frame" and take() == "Time:"
    frame_time = float(take())
    values = np.array([float(x) for x in tokens[i:]])
    width = sum(len(j.channels) for j in joints)
    assert values.size == F * width, (values.size, F, width)
    columns, c = {}, 0
    for j, joint in enumerate(joints):
        columns[j] = slice(c, c + len(joint.channels))
        c += len(joint.channels)
    return Bvh(joints, frame_time, values.reshape(F, width), columns)


HAND_WRITTEN = """HIERARCHY
ROOT hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 20 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
  JOINT leg
  {
    OFFSET 10 -5 0
    CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
1 90 2 0 0 0 0 0 0 10 -5 0 0 0 0
0 90 0 90 0 0 0 0 0 12 -5 0 0 0 90
"""


def test_reader_on_a_hand_written_file(tmp_path: Path) -> None:
    p = tmp_path / "tiny.bvh"
    p.write_text(HAND_WRITTEN)
    b = read_bvh(p)
    assert b.names == ["hips", "spine", "leg"] and [j.parent for j in b.joints] == [-1, 0, 0]
    assert b.num_frames == 2 and b.frame_time == 0.04
    np.testing.assert_allclose(b.joints[1].end_site, [0, 10, 0])
    pos, _ = b.world(0)
    np.testing.assert_allclose(pos, [[1, 90, 2], [1, 110, 2], [11, 85, 2]], atol=1e-12)
    # frame 1: hips turned 90° about Z (first channel): +Y goes to -X; the leg's position channel
    # (12, -5, 0) replaces its offset and turns with the hips
    pos, rot = b.world(1)
    np.testing.assert_allclose(pos[1], [-20, 90, 0], atol=1e-12)
    np.testing.assert_allclose(pos[2], [5, 102, 0], atol=1e-12)
    np.testing.assert_allclose(rot[2] @ [0, -40, 0], [0, 40, 0], atol=1e-12)  # 90° hips + 90° leg about Z


def test_channel_order_is_the_product_in_listed_order() -> None:
    a = np.radians([30.0, 20.0, 10.0])   # Z, X, Y as listed
    Rz = Rotation.from_euler("z", a[0]).as_matrix()
    Rx = Rotation.from_euler("x", a[1]).as_matrix()
    Ry = Rotation.from_euler("y", a[2]).as_matrix()
    np.testing.assert_allclose(Rotation.from_euler("ZXY", a).as_matrix(), Rz @ Rx @ Ry, atol=1e-12)


def test_reader_rejects_a_truncated_motion(tmp_path: Path) -> None:
    p = tmp_path / "bad.bvh"
    p.write_text(HAND_WRITTEN.rsplit("\n", 2)[0] + "\n")
    with pytest.raises(AssertionError):
        read_bvh(p)
