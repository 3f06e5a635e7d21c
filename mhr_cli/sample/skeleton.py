"""The sample's skeleton: MHR's 127 joints (names, parents, axis conventions) on our own body design.

Interface facts written here as a table (allowed by issue 3): the joint names
and their order, each joint's parent, and the axis convention of each joint
(its x axis runs along its bone, so ``rx`` is twist; which world direction
its z axis, the main bending axis, roughly points to; right-side frames are
the left ones with world y and z negated, so one positive value bends both
knees backwards). The rest pose follows MHR's A-pose convention (arms about
45 degrees down, elbows slightly flexed with the forearms forward, feet apart)
because SAM 3D Body's parameters are rotations relative to that pose.

Everything else (where each joint sits, the segment lengths) is our own
anthropometric design for a 172 cm adult, written below in centimetres with
Y up, Z forward and +X the body's left.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HEIGHT = 172.0

# (name, parent) in MHR's joint order (parents precede children).
_FINGERS = ("pinky", "ring", "middle", "index")


def _side_chain(s: str) -> list[tuple[str, str]]:
    hand = [(f"{s}_pinky0", f"{s}_wrist"), (f"{s}_pinky1", f"{s}_pinky0"), (f"{s}_pinky2", f"{s}_pinky1"),
            (f"{s}_pinky3", f"{s}_pinky2"), (f"{s}_pinky_null", f"{s}_pinky3")]
    for f in _FINGERS[1:]:
        hand += [(f"{s}_{f}1", f"{s}_wrist"), (f"{s}_{f}2", f"{s}_{f}1"), (f"{s}_{f}3", f"{s}_{f}2"),
                 (f"{s}_{f}_null", f"{s}_{f}3")]
    hand += [(f"{s}_thumb0", f"{s}_wrist"), (f"{s}_thumb1", f"{s}_thumb0"), (f"{s}_thumb2", f"{s}_thumb1"),
             (f"{s}_thumb3", f"{s}_thumb2"), (f"{s}_thumb_null", f"{s}_thumb3")]
    return ([(f"{s}_clavicle", "c_spine3"), (f"{s}_uparm", f"{s}_clavicle"), (f"{s}_lowarm", f"{s}_uparm"),
             (f"{s}_wrist_twist", f"{s}_lowarm"), (f"{s}_wrist", f"{s}_wrist_twist")] + hand
            + [(f"{s}_lowarm_twist{k}_proc", f"{s}_lowarm") for k in range(1, 5)]
            + [(f"{s}_uparm_twist{k}_proc", f"{s}_uparm") for k in range(5)])


def _leg_chain(s: str) -> list[tuple[str, str]]:
    return ([(f"{s}_upleg", "root"), (f"{s}_lowleg", f"{s}_upleg"), (f"{s}_foot", f"{s}_lowleg"),
             (f"{s}_talocrural", f"{s}_foot"), (f"{s}_subtalar", f"{s}_talocrural"),
             (f"{s}_transversetarsal", f"{s}_subtalar"), (f"{s}_ball", f"{s}_transversetarsal")]
            + [(f"{s}_lowleg_twist{k}_proc", f"{s}_lowleg") for k in range(1, 5)]
            + [(f"{s}_upleg_twist{k}_proc", f"{s}_upleg") for k in range(5)])


JOINTS: tuple[tuple[str, str | None], ...] = tuple(
    [("body_world", None), ("root", "body_world")] + _leg_chain("l") + _leg_chain("r")
    + [("c_spine0", "root"), ("c_spine1", "c_spine0"), ("c_spine2", "c_spine1"), ("c_spine3", "c_spine2")]
    + _side_chain("r") + _side_chain("l")
    + [("c_neck", "c_spine3"), ("c_neck_twist1_proc", "c_neck"), ("c_neck_twist0_proc", "c_neck"),
       ("c_head", "c_neck"), ("c_jaw", "c_head"), ("c_teeth", "c_jaw"), ("c_jaw_null", "c_jaw"),
       ("c_tongue0", "c_jaw"), ("c_tongue1", "c_tongue0"), ("c_tongue2", "c_tongue1"), ("c_tongue3", "c_tongue2"),
       ("c_tongue4", "c_tongue3"), ("r_eye", "c_head"), ("r_eye_null", "r_eye"), ("l_eye", "c_head"),
       ("l_eye_null", "l_eye"), ("c_head_null", "c_head")])

JOINT_NAMES: tuple[str, ...] = tuple(n for n, _ in JOINTS)
MIRROR = np.diag([-1.0, 1.0, 1.0])   # world mirror x -> -x (left <-> right positions)
FLIP = np.diag([1.0, -1.0, -1.0])    # right frame = FLIP @ left frame (MHR's left/right convention)


def direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector: elevation above the horizontal plane, azimuth from +X (left) towards +Z (front)."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)])


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)


def frame_from(x: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """Rotation with columns (x, y, z): x as given, z the hint made orthogonal to x, y = z × x."""
    x = _unit(x)
    z = _unit(np.asarray(z_hint, float) - np.dot(z_hint, x) * x)
    return np.stack([x, np.cross(z, x), z], axis=1)


# -- our body design (left side and centre line) --------------------------------------

# Finger layout in the wrist frame (x along the hand, y palmar, z towards the little finger):
# knuckle (MCP) position, splay about the palm normal (deg) and phalanx lengths (cm).
_HAND = {
    "index": ((8.2, 0.7, -2.7), -10.0, (3.9, 2.4, 2.1)),
    "middle": ((8.4, 0.3, -0.6), 0.0, (4.3, 2.8, 2.3)),
    "ring": ((7.8, 0.6, 1.4), 9.0, (3.9, 2.7, 2.2)),
    "pinky": ((6.8, 1.1, 3.3), 18.0, (3.1, 2.0, 2.0)),
}
_PINKY_CMC = (2.2, 1.0, 2.3)
_FINGER_CURL = 6.0  # relaxed flexion per finger joint (deg)
# Thumb: carpometacarpal joint, then segments (length, direction in the wrist frame).
_THUMB_BASE = (0.8, 1.3, -1.2)
_THUMB = ((2.4, (0.62, 0.42, -0.66)), (3.1, (0.66, 0.40, -0.64)), (3.2, (0.62, 0.32, -0.72)),
          (2.6, (0.56, 0.30, -0.77)))
# Axis convention of the thumb joints (z axis, in the wrist frame).
_THUMB_Z = ((0.7, -0.6, 0.4), (0.5, -0.85, 0.0), (0.5, -0.85, 0.0), (0.5, -0.85, 0.0), (0.5, -0.85, 0.0))
_WRIST_Z = (0.4, -0.4, -0.8)  # little-finger side of the left hand points back and down (palms face the thighs)


def _rot_about(axis: np.ndarray, deg: float) -> np.ndarray:
    a = _unit(axis)
    t = np.radians(deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _twists(P: dict, R: dict, joint: str, bone: np.ndarray, ks: range, parts: int) -> None:
    """The twist joints ``JOINT_twist{k}_proc`` along ``bone``: at ``k / parts`` of it, in the joint's frame."""
    for k in ks:
        P[f"{joint}_twist{k}_proc"] = P[joint] + bone * k / parts
        R[f"{joint}_twist{k}_proc"] = R[joint]


def _left_and_centre() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """World positions and frames of the centre-line and left joints."""
    P: dict[str, np.ndarray] = {}
    R: dict[str, np.ndarray] = {}
    X = np.array([1.0, 0.0, 0.0])
    I = np.eye(3)
    P["body_world"], R["body_world"] = np.zeros(3), I
    P["root"], R["root"] = np.array([0.0, 92.5, 0.0]), I

    # Leg: hip joint centre, thigh and shank of 42 cm each, legs slightly apart and slanted back.
    P["l_upleg"] = P["root"] + [8.4, -1.9, 0.4]
    P["l_lowleg"] = P["l_upleg"] + 42.0 * direction(-82.0, -25.0)
    P["l_foot"] = P["l_lowleg"] + 42.0 * direction(-82.0, -40.0)
    P["l_talocrural"] = P["l_foot"].copy()
    P["l_subtalar"] = P["l_foot"] + [0.8, -3.3, 0.9]
    P["l_transversetarsal"] = P["l_subtalar"] + [0.1, 1.0, 6.0]
    P["l_ball"] = P["l_transversetarsal"] + [0.7, -3.0, 7.2]
    thigh, shank = P["l_lowleg"] - P["l_upleg"], P["l_foot"] - P["l_lowleg"]
    R["l_upleg"] = frame_from(thigh, X)
    R["l_lowleg"] = R["l_foot"] = R["l_talocrural"] = frame_from(shank, X)
    # Foot joints: x points back towards the heel (MHR's convention), z to the side.
    R["l_subtalar"] = frame_from(P["l_subtalar"] - P["l_transversetarsal"], X)
    R["l_transversetarsal"] = frame_from(P["l_transversetarsal"] - P["l_ball"], X)
    R["l_ball"] = frame_from(-direction(0.0, 80.0), X)  # toes point forward, turned out 10 degrees
    _twists(P, R, "l_upleg", thigh, range(5), 4)
    _twists(P, R, "l_lowleg", shank, range(1, 5), 5)

    # Spine: lumbar lordosis, thoracic kyphosis, neck leaning forward.
    spine = {"c_spine0": (94.5, -3.2), "c_spine1": (105.5, -2.2), "c_spine2": (116.5, -4.4),
             "c_spine3": (134.8, -3.8), "c_neck": (144.4, -0.6), "c_head": (154.0, 2.6),
             "c_head_null": (HEIGHT, 2.6)}
    for n, (y, z) in spine.items():
        P[n] = np.array([0.0, y, z])
    chain = list(spine)
    for a, b in zip(chain[:-1], chain[1:]):
        R[a] = frame_from(P[b] - P[a], X)
    R["c_head_null"] = R["c_head"]
    P["c_neck_twist0_proc"], R["c_neck_twist0_proc"] = P["c_neck"].copy(), R["c_neck"]
    P["c_neck_twist1_proc"], R["c_neck_twist1_proc"] = 0.5 * (P["c_neck"] + P["c_head"]), R["c_neck"]

    # Face rig: jaw hinge, teeth, chin, tongue, eyes (world-aligned frames, tongue along itself).
    P["c_jaw"], R["c_jaw"] = np.array([0.0, 156.5, 2.5]), I
    P["c_teeth"], R["c_teeth"] = np.array([0.0, 155.4, 8.0]), I
    P["c_jaw_null"], R["c_jaw_null"] = np.array([0.0, 150.4, 9.2]), I
    tongue = [(154.8, 4.0), (155.3, 5.2), (155.6, 6.8), (155.3, 8.2), (154.9, 9.2)]
    for k, (y, z) in enumerate(tongue):
        P[f"c_tongue{k}"] = np.array([0.0, y, z])
    for k in range(4):
        R[f"c_tongue{k}"] = frame_from(P[f"c_tongue{k + 1}"] - P[f"c_tongue{k}"], -X)
    R["c_tongue4"] = R["c_tongue3"]
    P["l_eye"], R["l_eye"] = np.array([3.2, 162.0, 8.4]), I
    P["l_eye_null"], R["l_eye_null"] = P["l_eye"] + [0.0, 0.0, 1.6], I

    # Arm: clavicle from the sternum back to the shoulder, A-pose arm, forearm forward.
    P["l_clavicle"] = np.array([2.3, 141.2, 5.6])
    P["l_uparm"] = np.array([17.4, 142.2, -3.4])
    P["l_lowarm"] = P["l_uparm"] + 27.5 * direction(-47.0, 5.0)
    P["l_wrist"] = P["l_lowarm"] + 26.0 * direction(-25.0, 38.0)
    P["l_wrist_twist"] = P["l_wrist"].copy()
    upper, fore = P["l_lowarm"] - P["l_uparm"], P["l_wrist"] - P["l_lowarm"]
    elbow_axis = np.cross(_unit(upper), _unit(fore))  # positive rz flexes the elbow
    R["l_clavicle"] = frame_from(P["l_uparm"] - P["l_clavicle"], [0.0, -1.0, 0.0])
    R["l_uparm"] = frame_from(upper, elbow_axis)
    R["l_lowarm"] = frame_from(fore, elbow_axis)
    _twists(P, R, "l_uparm", upper, range(5), 4)
    _twists(P, R, "l_lowarm", fore, range(1, 5), 5)
    W = frame_from(direction(-31.0, 45.0), _WRIST_Z)
    R["l_wrist"] = R["l_wrist_twist"] = W
    pw = P["l_wrist"]

    def hand_point(local: np.ndarray) -> np.ndarray:
        return pw + W @ np.asarray(local, float)

    palm_normal, ulnar = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    for f, (mcp, splay, lengths) in _HAND.items():
        d = _rot_about(palm_normal, -splay) @ np.array([1.0, 0.0, 0.0])  # positive splay: towards the little finger
        pos = np.asarray(mcp, float)
        names = [f"l_{f}1", f"l_{f}2", f"l_{f}3", f"l_{f}_null"]
        for k, n in enumerate(names):
            P[n] = hand_point(pos)
            if k < 3:
                d = _rot_about(ulnar, _FINGER_CURL) @ d  # curl towards the palm (+y)
                pos = pos + lengths[k] * d
        for a, b in zip(names[:-1], names[1:]):
            R[a] = frame_from(P[b] - P[a], W @ ulnar)
        R[names[-1]] = R[names[-2]]
    P["l_pinky0"] = hand_point(_PINKY_CMC)
    R["l_pinky0"] = frame_from(P["l_pinky1"] - P["l_pinky0"], W @ ulnar)
    pos = np.asarray(_THUMB_BASE, float)
    names = ["l_thumb0", "l_thumb1", "l_thumb2", "l_thumb3", "l_thumb_null"]
    for k, n in enumerate(names):
        P[n] = hand_point(pos)
        if k < 4:
            length, d = _THUMB[k]
            pos = pos + length * _unit(d)
    for k, n in enumerate(names):
        x = P[names[k + 1]] - P[n] if k < 4 else P[n] - P[names[k - 1]]
        R[n] = frame_from(x, W @ np.asarray(_THUMB_Z[k]))
    return P, R


@dataclass(frozen=True)
class SkeletonDesign:
    """The rest skeleton: world positions and frames, and their Momentum form (offsets, pre-rotations)."""

    names: tuple[str, ...]
    parents: np.ndarray       # (J,) int32
    positions: np.ndarray     # (J, 3) world, cm
    frames: np.ndarray        # (J, 3, 3) world rotations (columns = joint axes)
    offsets: np.ndarray       # (J, 3) translation in the parent frame
    pre_rotations: np.ndarray  # (J, 3, 3) parent⁻¹ · joint rotation

    def index(self, name: str) -> int:
        return self.names.index(name)

    def position(self, name: str) -> np.ndarray:
        return self.positions[self.index(name)]

    def frame(self, name: str) -> np.ndarray:
        return self.frames[self.index(name)]


def _mirror_name(name: str) -> str:
    return "l_" + name[2:] if name.startswith("r_") else name


def build_skeleton() -> SkeletonDesign:
    """The sample skeleton (pure function of the tables above)."""
    P, R = _left_and_centre()
    names = JOINT_NAMES
    index = {n: i for i, n in enumerate(names)}
    J = len(names)
    pos = np.zeros((J, 3))
    rot = np.zeros((J, 3, 3))
    for i, n in enumerate(names):
        if n.startswith("r_"):
            src = _mirror_name(n)
            pos[i] = MIRROR @ P[src]
            rot[i] = FLIP @ R[src]
        else:
            pos[i], rot[i] = P[n], R[n]
    parents = np.array([-1 if p is None else index[p] for _, p in JOINTS], np.int32)
    offsets = np.zeros((J, 3))
    pre = np.zeros((J, 3, 3))
    for i in range(J):
        p = parents[i]
        if p < 0:
            offsets[i], pre[i] = pos[i], rot[i]
        else:
            offsets[i] = rot[p].T @ (pos[i] - pos[p])
            pre[i] = rot[p].T @ rot[i]
    return SkeletonDesign(names, parents, pos, rot, offsets, pre)
