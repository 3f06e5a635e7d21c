"""The sample's parameterization: a Momentum ``.model`` with MHR's 204 parameter names in MHR's order.

Interface facts (allowed by issue 3): the 204 names and their order, and what
each name drives (``r_elbow_bend`` bends ``r_lowarm`` about its z axis, ...),
in MHR's units (root translation in decimetres, angles in radians). The
coefficients are ours, derived from the sample skeleton:

* twist joints get the fraction of the limb twist given by their position
  along the bone (upper limbs counter-rotate from the shoulder/hip, forearm and
  shin joints follow the wrist/ankle twist) -- the candy-wrapper fix;
* the two spine groups overlap: each bends, leans and twists three vertebrae
  with weights 0.2/0.2/0.1 (lumbar group) and 0.1/0.2/0.2 (thoracic group);
* lengths are in decimetres of bone length (10 cm per unit), spread over the
  segments in proportion to their rest length; finger lengths in centimetres;
  positive always lengthens; widths move joints horizontally in the world;
* limits are anatomical ranges of our own; parameter sets group the names.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from mhr_cli.sample.skeleton import MIRROR, SkeletonDesign

SIDES = ("r", "l")
FINGERS = ("index", "middle", "ring", "pinky", "thumb")


def _names() -> list[str]:
    n = ["root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz",
         "spine0_rx_flexible", "spine_twist0", "spine0_ry_flexible", "spine_lean0", "spine0_rz_flexible",
         "spine_bend0", "spine1_rx_flexible", "spine_twist1", "spine1_ry_flexible", "spine_lean1",
         "spine1_rz_flexible", "spine_bend1", "spine2_rx_flexible", "spine2_ry_flexible", "spine2_rz_flexible",
         "spine3_rx_flexible", "spine3_ry_flexible", "spine3_rz_flexible",
         "neck_twist", "neck_lean", "neck_bend", "head_twist", "head_lean", "head_bend"]
    for s in SIDES:
        n += [f"{s}_clavicle_rx", f"{s}_clavicle_ry", f"{s}_clavicle_rz", f"{s}_uparm_twist", f"{s}_uparm_ry",
              f"{s}_uparm_rz", f"{s}_elbow_bend", f"{s}_lowarm_twist", f"{s}_wrist_ry", f"{s}_wrist_rz"]
    for s in SIDES:
        n += [f"{s}_upleg_twist", f"{s}_upleg_ry", f"{s}_upleg_rz", f"{s}_knee_bend", f"{s}_lowleg_twist",
              f"{s}_foot_bend", f"{s}_foot_lean0", f"{s}_foot_lean1", f"{s}_ball_bend"]
    for s in SIDES:
        n += [f"{s}_thumb0_ry", f"{s}_thumb0_rz", f"{s}_thumb1_rx", f"{s}_thumb1_ry", f"{s}_thumb1_rz",
              f"{s}_thumb2_rz", f"{s}_thumb3_rz"]
        n += [f"{s}_{f}1_ry" for f in ("index", "ring", "pinky", "middle")]
        for f in ("index", "middle", "ring", "pinky"):
            n += [f"{s}_{f}{k}_rz" for k in (1, 2, 3)]
        n += [f"{s}_{f}1_rx" for f in ("index", "ring", "pinky", "middle")]
    for s in ("l", "r"):
        n += [f"{s}_foot_ry_flexible", f"{s}_subtalar_rz_flexible", f"{s}_talocrural_rx_flexible",
              f"{s}_ball_rx_flexible"]
    n += ["spine_length_flexible", "neck_length_flexible", "shoulder_width_flexible", "arm_length_flexible",
          "hip_width_flexible", "leg_length_flexible"]
    n += ["scale_eye_width", "scale_eye_height", "scale_eye_depth", "scale_spine_length", "scale_neck_length",
          "scale_shoulder_width", "scale_uparms", "scale_lowarms", "scale_r_hands", "scale_l_hands",
          "scale_hip_width", "scale_hip_height", "scale_hip_depth", "scale_uplegs", "scale_lowlegs",
          "scale_knee_knock", "scale_ankle_height", "scale_foot_length"]
    for s in SIDES:
        for kind in ("1_length", "1_offset", "2_length", "3_length", "_null_tx"):
            n += [f"scale_{s}_{f}{kind}" for f in FINGERS]
    return n


PARAMETER_NAMES: tuple[str, ...] = tuple(_names())
NUM_POSE = 136
assert len(PARAMETER_NAMES) == 204 and len(set(PARAMETER_NAMES)) == 204

Terms = dict[str, list[tuple[str, str, float]]]  # parameter -> [(joint, channel, coefficient)]


def _translate(skel: SkeletonDesign, joint: str, world_left: np.ndarray) -> list[tuple[str, str, float]]:
    """Terms moving ``joint`` by the world vector given for the left side (mirrored for the right)."""
    d = MIRROR @ world_left if joint.startswith("r_") else np.asarray(world_left, float)
    parent = skel.parents[skel.index(joint)]
    local = skel.frames[parent].T @ d
    return [(joint, ch, float(v)) for ch, v in zip(("tx", "ty", "tz"), local) if abs(v) > 5e-4]


def _lengthen(skel: SkeletonDesign, joint: str, amount: float) -> list[tuple[str, str, float]]:
    """Terms moving ``joint`` away from its parent along the bone by ``amount`` cm per unit."""
    i = skel.index(joint)
    off = skel.offsets[i]
    return [(joint, ch, float(v)) for ch, v in zip(("tx", "ty", "tz"), amount * off / np.linalg.norm(off))
            if abs(v) > 5e-4]


def _along(skel: SkeletonDesign, joints: list[str], total: float) -> list[tuple[str, str, float]]:
    """Spread ``total`` cm of length over consecutive bones in proportion to their rest lengths."""
    lengths = np.array([np.linalg.norm(skel.offsets[skel.index(j)]) for j in joints])
    out = []
    for j, L in zip(joints, lengths):
        out += _lengthen(skel, j, total * L / lengths.sum())
    return out


def _twist_fraction(skel: SkeletonDesign, joint: str, start: str, end: str) -> float:
    """Position of ``joint`` along the bone ``start`` → ``end`` (0..1)."""
    a, b, p = skel.position(start), skel.position(end), skel.position(joint)
    return float(np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0))


def _limb_length(skel: SkeletonDesign, s: str, upper: str, lower: str, end: str, up_twists: str,
                 low_twists: str, total: float, part: str) -> list[tuple[str, str, float]]:
    """Lengthening of a limb's upper bone, lower bone or both (twist joints follow proportionally)."""
    Lu = np.linalg.norm(skel.position(f"{s}_{lower}") - skel.position(f"{s}_{upper}"))
    Ll = np.linalg.norm(skel.position(f"{s}_{end}") - skel.position(f"{s}_{lower}"))
    up, low = {"upper": (total, 0.0), "lower": (0.0, total),
               "both": (total * Lu / (Lu + Ll), total * Ll / (Lu + Ll))}[part]
    out = []
    if up:
        for k in range(1, 5):
            j = f"{s}_{up_twists}{k}_proc"
            out += _lengthen(skel, j, up * _twist_fraction(skel, j, f"{s}_{upper}", f"{s}_{lower}"))
        out += _lengthen(skel, f"{s}_{lower}", up)
    if low:
        for k in range(1, 5):
            j = f"{s}_{low_twists}{k}_proc"
            out += _lengthen(skel, j, low * _twist_fraction(skel, j, f"{s}_{lower}", f"{s}_{end}"))
        out += _lengthen(skel, f"{s}_{end}", low)
    return out


def parameter_terms(skel: SkeletonDesign) -> Terms:
    """What every model parameter drives, with coefficients computed from the skeleton."""
    T: Terms = defaultdict(list)
    _trunk_terms(T, skel)
    for s in SIDES:
        _limb_terms(T, skel, s)
        _twist_terms(T, skel, s)
        _finger_terms(T, s)
    _proportion_terms(T, skel)
    missing = [n for n in PARAMETER_NAMES if not T.get(n)]
    assert not missing, missing
    return dict(T)


def _trunk_terms(T: Terms, skel: SkeletonDesign) -> None:
    """Root placement, the spine (per-vertebra flexible channels and two overlapping groups), neck, head."""
    for k, ch in enumerate(("tx", "ty", "tz")):
        T[f"root_{ch}"].append(("root", ch, 10.0))
    for ch in ("rx", "ry", "rz"):
        T[f"root_{ch}"].append(("root", ch, 1.0))
    for k in range(4):
        for ch in ("rx", "ry", "rz"):
            T[f"spine{k}_{ch}_flexible"].append((f"c_spine{k}", ch, 1.0))
    groups = {"0": ((0, 0.2), (1, 0.2), (2, 0.1)), "1": ((1, 0.1), (2, 0.2), (3, 0.2))}
    for g, weights in groups.items():
        for motion, ch in (("twist", "rx"), ("lean", "ry"), ("bend", "rz")):
            for k, w in weights:
                T[f"spine_{motion}{g}"].append((f"c_spine{k}", ch, w))
    for motion, ch in (("twist", "rx"), ("lean", "ry"), ("bend", "rz")):
        T[f"neck_{motion}"].append(("c_neck", ch, 1.0))
        T[f"head_{motion}"].append(("c_head", ch, 1.0))
    for k in range(2):
        j = f"c_neck_twist{k}_proc"
        T["neck_twist"].append((j, "rx", -(1.0 - _twist_fraction(skel, j, "c_neck", "c_head"))))


def _limb_terms(T: Terms, skel: SkeletonDesign, s: str) -> None:
    """One side's clavicle, arm, leg and foot rotations."""
    for ch in ("rx", "ry", "rz"):
        T[f"{s}_clavicle_{ch}"].append((f"{s}_clavicle", ch, 1.0))
    T[f"{s}_uparm_twist"].append((f"{s}_uparm", "rx", 1.0))
    T[f"{s}_uparm_ry"].append((f"{s}_uparm", "ry", 1.0))
    T[f"{s}_uparm_rz"].append((f"{s}_uparm", "rz", 1.0))
    T[f"{s}_elbow_bend"].append((f"{s}_lowarm", "rz", 1.0))
    T[f"{s}_lowarm_twist"].append((f"{s}_wrist_twist", "rx", 1.0))
    T[f"{s}_wrist_ry"].append((f"{s}_wrist", "ry", 1.0))
    T[f"{s}_wrist_rz"].append((f"{s}_wrist", "rz", 1.0))
    T[f"{s}_upleg_twist"].append((f"{s}_upleg", "rx", 1.0))
    T[f"{s}_upleg_ry"].append((f"{s}_upleg", "ry", 1.0))
    T[f"{s}_upleg_rz"].append((f"{s}_upleg", "rz", 1.0))
    T[f"{s}_knee_bend"].append((f"{s}_lowleg", "rz", 1.0))
    T[f"{s}_lowleg_twist"].append((f"{s}_foot", "rx", 1.0))
    T[f"{s}_foot_bend"].append((f"{s}_talocrural", "rz", 1.0))
    T[f"{s}_foot_lean0"].append((f"{s}_subtalar", "rx", 1.0))
    T[f"{s}_foot_lean1"].append((f"{s}_transversetarsal", "rx", 1.0))
    T[f"{s}_ball_bend"].append((f"{s}_ball", "rz", 1.0))


def _twist_terms(T: Terms, skel: SkeletonDesign, s: str) -> None:
    """Twist joints share their limb's twist (the candy-wrapper fix)."""
    for limb, start, end, param, counter in (("uparm", "uparm", "lowarm", "uparm_twist", True),
                                             ("lowarm", "lowarm", "wrist", "lowarm_twist", False),
                                             ("upleg", "upleg", "lowleg", "upleg_twist", True),
                                             ("lowleg", "lowleg", "foot", "lowleg_twist", False)):
        for k in range(0 if counter else 1, 5):
            j = f"{s}_{limb}_twist{k}_proc"
            t = _twist_fraction(skel, j, f"{s}_{start}", f"{s}_{end}")
            coef = -(1.0 - t) if counter else t
            if abs(coef) > 1e-6:
                T[f"{s}_{param}"].append((j, "rx", coef))


def _finger_terms(T: Terms, s: str) -> None:
    """One side's thumb and finger rotations, and the flexible foot channels."""
    T[f"{s}_thumb0_ry"].append((f"{s}_thumb0", "ry", 1.0))
    T[f"{s}_thumb0_rz"].append((f"{s}_thumb0", "rz", 1.0))
    for ch in ("rx", "ry", "rz"):
        T[f"{s}_thumb1_{ch}"].append((f"{s}_thumb1", ch, 1.0))
    T[f"{s}_thumb2_rz"].append((f"{s}_thumb2", "rz", 1.0))
    T[f"{s}_thumb3_rz"].append((f"{s}_thumb3", "rz", 1.0))
    for f in ("index", "middle", "ring", "pinky"):
        T[f"{s}_{f}1_rx"].append((f"{s}_{f}1", "rx", 1.0))
        T[f"{s}_{f}1_ry"].append((f"{s}_{f}1", "ry", 1.0))
        for k in (1, 2, 3):
            T[f"{s}_{f}{k}_rz"].append((f"{s}_{f}{k}", "rz", 1.0))
    T[f"{s}_foot_ry_flexible"].append((f"{s}_foot", "ry", 1.0))
    T[f"{s}_subtalar_rz_flexible"].append((f"{s}_subtalar", "rz", 1.0))
    T[f"{s}_talocrural_rx_flexible"].append((f"{s}_talocrural", "rx", 1.0))
    T[f"{s}_ball_rx_flexible"].append((f"{s}_ball", "rx", 1.0))


def _proportion_terms(T: Terms, skel: SkeletonDesign) -> None:
    """The skeleton's proportions: flexible lengths and the 68 scale parameters' offsets."""
    spine_bones = ["c_spine1", "c_spine2", "c_spine3", "c_neck"]
    neck = _along(skel, ["c_head"], 10.0) + _lengthen(
        skel, "c_neck_twist1_proc", 10.0 * _twist_fraction(skel, "c_neck_twist1_proc", "c_neck", "c_head"))
    for prefix, suffix in (("", "_flexible"), ("scale_", "")):
        T[f"{prefix}spine_length{suffix}"] += _along(skel, spine_bones, 10.0)
        T[f"{prefix}neck_length{suffix}"] += neck
        for s in SIDES:
            T[f"{prefix}shoulder_width{suffix}"] += _translate(skel, f"{s}_uparm", [10.0, 0.0, 0.0])
            T[f"{prefix}hip_width{suffix}"] += _translate(skel, f"{s}_upleg", [10.0, 0.0, 0.0])
    for s in SIDES:
        arm = ("uparm", "lowarm", "wrist_twist", "uparm_twist", "lowarm_twist")
        leg = ("upleg", "lowleg", "foot", "upleg_twist", "lowleg_twist")
        T["arm_length_flexible"] += _limb_length(skel, s, *arm, 10.0, "both")
        T["leg_length_flexible"] += _limb_length(skel, s, *leg, 10.0, "both")
        T["scale_uparms"] += _limb_length(skel, s, *arm, 10.0, "upper")
        T["scale_lowarms"] += _limb_length(skel, s, *arm, 10.0, "lower")
        T["scale_uplegs"] += _limb_length(skel, s, *leg, 10.0, "upper")
        T["scale_lowlegs"] += _limb_length(skel, s, *leg, 10.0, "lower")
        T["scale_eye_width"] += _translate(skel, f"{s}_eye", [1.0, 0.0, 0.0])
        T["scale_eye_height"] += _translate(skel, f"{s}_eye", [0.0, 1.0, 0.0])
        T["scale_eye_depth"] += _translate(skel, f"{s}_eye", [0.0, 0.0, 1.0])
        T[f"scale_{s}_hands"].append((f"{s}_wrist", "sc", 1.0))
        T["scale_hip_height"] += _translate(skel, f"{s}_upleg", [0.0, 10.0, 0.0])
        T["scale_hip_depth"] += _translate(skel, f"{s}_upleg", [0.0, 0.0, 10.0])
        T["scale_knee_knock"].append((f"{s}_lowleg", "ry", 1.0))
        T["scale_ankle_height"] += _translate(skel, f"{s}_subtalar", [0.0, -10.0, 0.0])
        toe = skel.position("l_ball") - skel.position("l_subtalar")  # _translate mirrors it for the right side
        toe = np.array([toe[0], 0.0, toe[2]]) / np.hypot(toe[0], toe[2])
        T["scale_foot_length"] += _translate(skel, f"{s}_transversetarsal", 5.0 * toe)
        T["scale_foot_length"] += _translate(skel, f"{s}_ball", 5.0 * toe)
        wrist_z = skel.frame("l_wrist")[:, 2]
        for f in FINGERS:
            first = f"{s}_{f}1"
            T[f"scale_{s}_{f}1_length"] += _lengthen(skel, first, 1.0)
            T[f"scale_{s}_{f}1_offset"] += _translate(skel, first, wrist_z)
            T[f"scale_{s}_{f}2_length"] += _lengthen(skel, f"{s}_{f}2", 1.0)
            T[f"scale_{s}_{f}3_length"] += _lengthen(skel, f"{s}_{f}3", 1.0)
            T[f"scale_{s}_{f}_null_tx"] += _lengthen(skel, f"{s}_{f}_null", 1.0)


# -- limits (radians for rotations, model units for the rest) -------------------------

def _limits() -> dict[str, tuple[float, float]]:
    L: dict[str, tuple[float, float]] = {
        "root_tx": (-100.0, 100.0), "root_ty": (-100.0, 100.0), "root_tz": (-100.0, 100.0),
        "root_rx": (-3.2, 3.2), "root_ry": (-3.2, 3.2), "root_rz": (-3.2, 3.2),
        "spine_twist0": (-0.8, 0.8), "spine_lean0": (-0.6, 0.6), "spine_bend0": (-0.6, 1.4),
        "spine_twist1": (-0.8, 0.8), "spine_lean1": (-0.6, 0.6), "spine_bend1": (-0.6, 1.4),
        "neck_twist": (-0.9, 0.9), "neck_lean": (-0.6, 0.6), "neck_bend": (-0.7, 0.6),
        "head_twist": (-0.9, 0.9), "head_lean": (-0.4, 0.4), "head_bend": (-0.5, 0.5),
    }
    for k in range(4):
        for ch in ("rx", "ry", "rz"):
            L[f"spine{k}_{ch}_flexible"] = (-0.3, 0.3)
    for s in SIDES:
        L.update({f"{s}_clavicle_rx": (-0.6, 0.6), f"{s}_clavicle_ry": (-0.3, 0.7), f"{s}_clavicle_rz": (-0.4, 0.4),
                  f"{s}_uparm_twist": (-1.5, 1.5), f"{s}_uparm_ry": (-1.2, 1.4), f"{s}_uparm_rz": (-1.4, 2.2),
                  f"{s}_elbow_bend": (-0.7, 2.3), f"{s}_lowarm_twist": (-1.6, 1.6),
                  f"{s}_wrist_ry": (-0.7, 0.7), f"{s}_wrist_rz": (-1.3, 1.3),
                  f"{s}_upleg_twist": (-0.9, 0.9), f"{s}_upleg_ry": (-0.8, 0.8), f"{s}_upleg_rz": (-1.0, 2.0),
                  f"{s}_knee_bend": (-0.2, 2.5), f"{s}_lowleg_twist": (-0.6, 0.6),
                  f"{s}_foot_bend": (-0.8, 0.9), f"{s}_foot_lean0": (-0.5, 0.5), f"{s}_foot_lean1": (-0.5, 0.5),
                  f"{s}_ball_bend": (-0.8, 0.8),
                  f"{s}_thumb0_ry": (-0.6, 0.6), f"{s}_thumb0_rz": (-0.6, 0.6), f"{s}_thumb1_rx": (-0.6, 0.6),
                  f"{s}_thumb1_ry": (-0.8, 0.8), f"{s}_thumb1_rz": (-0.6, 0.8), f"{s}_thumb2_rz": (-0.4, 1.0),
                  f"{s}_thumb3_rz": (-0.4, 1.3)})
        for f in ("index", "middle", "ring", "pinky"):
            L[f"{s}_{f}1_rx"] = (-0.4, 0.4)
            L[f"{s}_{f}1_ry"] = (-0.5, 0.5)
            L[f"{s}_{f}1_rz"] = (-0.4, 1.6)
            L[f"{s}_{f}2_rz"] = (-0.2, 1.8)
            L[f"{s}_{f}3_rz"] = (-0.2, 1.4)
        L.update({f"{s}_foot_ry_flexible": (-0.4, 0.4), f"{s}_subtalar_rz_flexible": (-0.4, 0.4),
                  f"{s}_talocrural_rx_flexible": (-0.4, 0.4), f"{s}_ball_rx_flexible": (-0.3, 0.3)})
    for n in ("spine_length_flexible", "neck_length_flexible", "shoulder_width_flexible", "arm_length_flexible",
              "hip_width_flexible", "leg_length_flexible"):
        L[n] = (-1.0, 1.0)
    L.update({"scale_eye_width": (-1.0, 1.0), "scale_eye_height": (-1.0, 1.0), "scale_eye_depth": (-1.0, 1.0),
              "scale_spine_length": (-1.0, 1.0), "scale_neck_length": (-0.5, 0.5),
              "scale_shoulder_width": (-0.5, 0.5), "scale_uparms": (-0.6, 0.6), "scale_lowarms": (-0.6, 0.6),
              "scale_r_hands": (-0.3, 0.3), "scale_l_hands": (-0.3, 0.3), "scale_hip_width": (-0.4, 0.4),
              "scale_hip_height": (-0.2, 0.2), "scale_hip_depth": (-0.2, 0.2), "scale_uplegs": (-0.8, 0.8),
              "scale_lowlegs": (-0.8, 0.8), "scale_knee_knock": (-0.2, 0.2), "scale_ankle_height": (-0.2, 0.2),
              "scale_foot_length": (-0.4, 0.4)})
    for s in SIDES:
        for f in FINGERS:
            L[f"scale_{s}_{f}1_length"] = (-1.0, 1.0)
            L[f"scale_{s}_{f}1_offset"] = (-0.5, 0.5)
            for kind in ("2_length", "3_length", "_null_tx"):
                L[f"scale_{s}_{f}{kind}"] = (-0.6, 0.6)
    assert set(L) == set(PARAMETER_NAMES), set(PARAMETER_NAMES) ^ set(L)
    return L


LIMITS: dict[str, tuple[float, float]] = _limits()


def parameter_sets() -> dict[str, list[str]]:
    """Named groups of parameters."""
    names = list(PARAMETER_NAMES)
    scale = names[NUM_POSE:]
    hand_pose = [n for n in names[:NUM_POSE] if any(f in n for f in FINGERS)]
    wrist = [f"{s}_{x}" for s in SIDES for x in ("lowarm_twist", "wrist_ry", "wrist_rz")]
    return {
        "translation": ["root_tx", "root_ty", "root_tz"],
        "rigid": names[:6],
        "pose": names[:NUM_POSE],
        "scale": scale,
        "body": [n for n in names[6:NUM_POSE] if n not in hand_pose],
        "spine": [n for n in names if n.startswith(("spine", "neck_", "head_")) and n in names[:NUM_POSE]],
        "arms": [n for n in names[:NUM_POSE] if any(x in n for x in ("clavicle", "uparm", "elbow", "lowarm", "wrist"))],
        "legs": [n for n in names[:NUM_POSE] if any(x in n for x in ("upleg", "knee", "lowleg", "foot", "ball", "subtalar", "talocrural"))],
        "handPose": wrist + hand_pose,
        "fingers": hand_pose,
        "handScale": [n for n in scale if n.startswith(("scale_r_", "scale_l_"))],
        "flexibleDofs": [n for n in names if n.endswith("_flexible") and "length" not in n and "width" not in n],
        "flexiblePose": [n for n in names if n.endswith(("length_flexible", "width_flexible"))],
    }


def rest_elbow_flexion(skel: SkeletonDesign) -> float:
    """Angle between upper arm and forearm at rest (radians)."""
    u = skel.position("l_lowarm") - skel.position("l_uparm")
    f = skel.position("l_wrist") - skel.position("l_lowarm")
    return float(np.arccos(np.dot(u, f) / np.linalg.norm(u) / np.linalg.norm(f)))


def _fmt(v: float) -> str:
    s = f"{v:.5f}".rstrip("0")
    return s + "0" if s.endswith(".") else s


def model_definition_text(skel: SkeletonDesign) -> str:
    """The ``.model`` file (deterministic text)."""
    T = parameter_terms(skel)
    out = ["Momentum Model Definition V1.0", "",
           "# Sample MHR-format model generated by mhr_cli/sample (not the official MHR definition).",
           "# One term per line; repeated assignments to one joint channel add up.",
           "[ParameterTransform]"]
    for name in PARAMETER_NAMES:
        out.append(f"# {name}")
        for joint, ch, c in T[name]:
            out.append(f"{joint}.{ch} = {_fmt(c)} * {name}")
    out += ["", "[ParameterSets]"]
    for set_name, members in parameter_sets().items():
        out.append(f"parameterset {set_name} " + " ".join(members))
    out += ["", "[Limits]"]
    for name in PARAMETER_NAMES:
        lo, hi = LIMITS[name]
        out.append(f"limit {name} minmax [{_fmt(lo)}, {_fmt(hi)}] 1.0")
    straighten = -rest_elbow_flexion(skel)
    zeros = " ".join(f"{n}=0.0" for n in ("spine_bend0", "spine_bend1", "spine_twist0", "spine_twist1",
                                           "spine_lean0", "spine_lean1", "neck_bend", "neck_twist", "neck_lean"))
    out += ["", "[PoseConstraints]",
            f"poseconstraints straight {zeros} l_elbow_bend={_fmt(straighten)} r_elbow_bend={_fmt(straighten)} "
            "l_knee_bend=0.0 r_knee_bend=0.0", ""]
    return "\n".join(out)
