"""The sample's body: an ordered list of implicit primitives placed on the skeleton.

Our own sculpt of a neutral adult (172 cm): pelvis, abdomen, ribcage and chest
volumes, neck, a head with cranium, jaw, chin, cheeks, brow, nose, eye
sockets with eyeballs, lips and ears, limbs with the main muscle masses, hands
with a palm and five separate fingers, feet with heel, arch and toes. Each
primitive names the joint whose body part it is (used for skin weights).
Left-side parts are mirrored to the right.
"""
from __future__ import annotations

import numpy as np

from mhr_cli.sample.implicit import Primitive, capsule, ellipsoid, roundbox
from mhr_cli.sample.skeleton import MIRROR, SkeletonDesign, frame_from

FINGER_RADII = {"index": (0.95, 0.86, 0.78), "middle": (0.98, 0.89, 0.80), "ring": (0.92, 0.84, 0.76),
                "pinky": (0.82, 0.75, 0.68)}


def _along(a: np.ndarray, b: np.ndarray, hint=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Frame whose first column runs from ``a`` to ``b``."""
    d = b - a
    h = np.asarray(hint, float)
    if abs(np.dot(h, d / np.linalg.norm(d))) > 0.95:
        h = np.array([1.0, 0.0, 0.0])
    return frame_from(d, h)


def _left_parts(S: SkeletonDesign) -> tuple[list[Primitive], list[Primitive], list[Primitive]]:
    """Left-side parts: (body parts, eye-socket subtractions, eyeballs)."""
    P = S.position
    parts: list[Primitive] = []
    # Legs.
    hip, knee, ankle, ball = P("l_upleg"), P("l_lowleg"), P("l_foot"), P("l_ball")
    thigh = knee - hip
    Rt = _along(hip, knee)
    parts += [
        ellipsoid(hip + [2.2, -1.5, -0.8], (6.8, 9.0, 8.2), "l_upleg", 4.0),
        ellipsoid(P("root") + [6.6, -4.0, -7.2], (7.6, 9.2, 6.4), "root", 3.5),           # gluteus
        capsule(hip + [0.0, 0.0, 0.2], knee, 8.0, 5.1, "l_upleg", 4.0),
        ellipsoid(hip + 0.45 * thigh + [0.0, 0.0, 2.6], (14.0, 4.6, 4.6), "l_upleg", 3.0, Rt),   # quadriceps
        ellipsoid(hip + 0.40 * thigh + [-2.2, 0.0, -2.0], (13.0, 3.8, 4.2), "l_upleg", 3.0, Rt),  # adductors
        ellipsoid(hip + 0.50 * thigh + [0.6, 0.0, -3.2], (13.0, 4.2, 4.0), "l_upleg", 3.0, Rt),   # hamstrings
        ellipsoid(knee + [0.0, 0.0, 0.4], (4.7, 5.2, 4.6), "l_lowleg", 2.5),
        ellipsoid(knee + [0.1, 0.6, 3.6], (2.2, 2.5, 1.6), "l_lowleg", 1.5),               # kneecap
    ]
    shank = ankle - knee
    Rs = _along(knee, ankle)
    parts += [
        capsule(knee, ankle + [0.0, 1.5, 0.0], 4.6, 2.9, "l_lowleg", 2.5),
        ellipsoid(knee + 0.30 * shank + [0.0, 0.0, -2.4], (10.5, 4.0, 4.2), "l_lowleg", 3.0, Rs),  # calf
        ellipsoid(knee + 0.22 * shank + [0.9, 0.0, 1.2], (9.0, 2.6, 2.6), "l_lowleg", 2.5, Rs),   # shin muscles
        ellipsoid(ankle + [0.0, 0.2, -0.6], (3.0, 2.6, 3.0), "l_talocrural", 2.5),         # ankle, malleoli
    ]
    toe_dir = np.array([ball[0] - ankle[0], 0.0, ball[2] - ankle[2]])
    toe_dir /= np.linalg.norm(toe_dir)
    up = np.array([0.0, 1.0, 0.0])
    Rf = np.stack([np.cross(up, toe_dir), up, toe_dir], 1)  # columns: lateral, up, forward
    heel = np.array([ankle[0] - 0.2, 3.0, ankle[2] - 4.0])
    parts += [
        ellipsoid(heel, (3.0, 3.0, 3.4), "l_talocrural", 1.8),
        ellipsoid(0.5 * (heel + ball) + [0.2, 0.2, 0.0], (4.0, 2.9, 8.6), "l_transversetarsal", 2.0, Rf),
        ellipsoid([ball[0] + 0.2, 2.0, ball[2]], (4.3, 2.0, 2.8), "l_ball", 2.0, Rf),
        ellipsoid(np.array([ball[0] + 0.4, 1.3, ball[2]]) + 3.0 * toe_dir, (3.7, 1.25, 2.7), "l_ball", 2.0, Rf),
    ]
    # Torso sides, shoulders, arms.
    sh, el, wr = P("l_uparm"), P("l_lowarm"), P("l_wrist")
    up, fo = el - sh, wr - el
    Ru, Rl = _along(sh, el), _along(el, wr)
    front_u = Ru[:, 1] if Ru[2, 1] > 0 else -Ru[:, 1]
    parts += [
        ellipsoid([7.0, 130.5, 6.2], (7.0, 5.2, 2.8), "c_spine3", 4.0),                    # pectoral
        ellipsoid([7.8, 131.0, -8.4], (7.2, 9.0, 3.6), "c_spine3", 3.0),                   # scapula / back
        ellipsoid([11.0, 112.0, -1.0], (4.0, 8.0, 7.5), "c_spine2", 4.0),                  # flank
        capsule([0.0, 146.0, -3.0], [14.0, 142.4, -3.2], 4.6, 3.0, "l_clavicle", 3.0),     # trapezius
        ellipsoid(sh + 0.12 * up + [1.6, 0.8, 0.2], (5.6, 5.4, 5.6), "l_uparm", 3.0),      # deltoid
        capsule(sh, el, 4.7, 3.7, "l_uparm", 2.5),
        ellipsoid(sh + 0.55 * up + 1.4 * front_u, (8.0, 2.7, 2.7), "l_uparm", 2.0, Ru),   # biceps
        ellipsoid(sh + 0.45 * up - 1.5 * front_u, (9.0, 2.8, 2.8), "l_uparm", 2.0, Ru),   # triceps
        ellipsoid(el, (3.4, 3.3, 3.4), "l_lowarm", 2.0),
        capsule(el, wr, 4.0, 2.5, "l_lowarm", 2.0),
        ellipsoid(el + 0.28 * fo, (7.5, 3.3, 3.7), "l_lowarm", 2.0, Rl),                  # forearm muscles
    ]
    W = S.frame("l_wrist")

    def hp(local) -> np.ndarray:
        return wr + W @ np.asarray(local, float)

    parts += [
        ellipsoid(wr, (1.6, 1.7, 2.6), "l_wrist", 1.5, W),
        roundbox(hp([4.6, 0.35, 0.3]), (3.8, 1.3, 3.6), W, 1.1, "l_wrist", 1.0),        # palm
        ellipsoid(hp([3.0, 1.4, -2.2]), (2.4, 1.2, 1.4), "l_thumb0", 1.0, W),             # thenar
        ellipsoid(hp([3.4, 1.2, 2.9]), (2.9, 1.1, 1.1), "l_wrist", 1.0, W),               # hypothenar
    ]
    for f, (r1, r2, r3) in FINGER_RADII.items():
        j1, j2, j3, tip = (P(f"l_{f}1"), P(f"l_{f}2"), P(f"l_{f}3"), P(f"l_{f}_null"))
        end = tip - r3 * 0.9 * (tip - j3) / np.linalg.norm(tip - j3)
        parts += [capsule(j1 - 0.6 * (j2 - j1) / np.linalg.norm(j2 - j1), j2, r1, r2, f"l_{f}1", 0.7),
                  capsule(j2, j3, r2, r3, f"l_{f}2", 0.3),
                  capsule(j3, end, r3, r3 * 0.95, f"l_{f}3", 0.3)]
    t0, t1, t2, t3 = (P(f"l_thumb{k}") for k in range(4))
    tt = P("l_thumb_null")
    end = tt - 0.9 * (tt - t3) / np.linalg.norm(tt - t3)
    parts += [capsule(t0, t1, 1.4, 1.3, "l_thumb0", 1.0),
              capsule(t1, t2, 1.3, 1.15, "l_thumb1", 0.8),
              capsule(t2, t3, 1.05, 0.95, "l_thumb2", 0.3),
              capsule(t3, end, 0.95, 0.88, "l_thumb3", 0.3)]
    # Face (left half of paired features).
    eye = P("l_eye")
    parts += [
        ellipsoid([4.5, 159.2, 7.2], (2.1, 1.4, 1.9), "c_head", 2.5),                      # cheekbone
        ellipsoid([3.4, 164.0, 8.0], (3.2, 1.2, 1.6), "c_head", 2.5),                      # brow
        ellipsoid([3.9, 156.4, 6.8], (2.5, 2.4, 2.2), "c_head", 2.5),                      # cheek
        ellipsoid([7.5, 161.0, -0.8], (0.9, 3.0, 1.9), "c_head", 0.8,
                  frame_from([0.15, 0.0, 1.0], [1.0, 0.0, 0.0])[:, [2, 1, 0]] * [1, 1, 1]),  # ear
        ellipsoid([1.3, 157.9, 11.0], (0.9, 0.8, 0.9), "c_head", 0.6),                    # nose wing
    ]
    sockets = [ellipsoid(eye + [0.0, 0.2, 1.9], (1.7, 1.3, 1.45), "c_head", 0.8, op="subtract")]
    eyes = [ellipsoid(eye, (1.2, 1.2, 1.2), "l_eye", 0.3)]
    return parts, sockets, eyes


def _mirror(p: Primitive) -> Primitive:
    label = "r_" + p.label[2:] if p.label.startswith("l_") else p.label
    if p.kind == "capsule":
        a, b, ra, rb = p.params
        return Primitive(p.kind, (MIRROR @ a, MIRROR @ b, ra, rb), label, p.k, p.op)
    c, size, R, *rest = p.params
    return Primitive(p.kind, (MIRROR @ c, size, MIRROR @ R, *rest), label, p.k, p.op)


def body_primitives(S: SkeletonDesign) -> list[Primitive]:
    """All primitives in blending order."""
    centre = [
        ellipsoid([0.0, 93.0, -1.0], (14.6, 10.0, 10.6), "root", 0.0),                   # pelvis
        ellipsoid([0.0, 99.5, 1.2], (13.4, 8.5, 9.8), "c_spine0", 4.0),                   # lower abdomen
        ellipsoid([0.0, 106.5, 0.0], (12.8, 8.0, 9.2), "c_spine1", 5.0),                  # waist
        ellipsoid([0.0, 102.5, 4.6], (10.0, 8.0, 5.4), "c_spine1", 4.0),                  # belly
        ellipsoid([0.0, 117.5, 0.0], (14.4, 10.5, 10.4), "c_spine2", 5.0),                # lower ribcage
        ellipsoid([0.0, 129.0, -0.5], (15.8, 10.0, 10.8), "c_spine3", 5.0),               # chest
        ellipsoid([0.0, 137.5, -1.8], (17.2, 6.5, 8.8), "c_spine3", 4.0),                 # shoulder girdle
        capsule([0.0, 140.5, -2.2], [0.0, 153.5, 1.2], 5.8, 5.3, "c_neck", 3.0),         # neck
        ellipsoid([0.0, 163.6, 0.3], (7.7, 8.4, 9.8), "c_head", 2.5),                     # cranium
        ellipsoid([0.0, 157.6, 3.9], (6.3, 6.6, 6.6), "c_head", 2.5),                     # face
        ellipsoid([0.0, 153.2, 4.4], (5.7, 3.8, 5.6), "c_jaw", 2.5),                      # jaw
        ellipsoid([0.0, 150.9, 8.5], (2.6, 2.0, 1.8), "c_jaw", 1.5),                      # chin
        capsule([0.0, 162.0, 9.8], [0.0, 158.4, 12.0], 0.7, 1.0, "c_head", 0.9),        # nose
        ellipsoid([0.0, 158.2, 11.7], (0.95, 0.85, 0.85), "c_head", 0.6),                  # nose tip
        ellipsoid([0.0, 155.0, 10.4], (2.4, 0.7, 0.85), "c_head", 0.7),                   # upper lip
        ellipsoid([0.0, 153.75, 10.1], (2.1, 0.75, 0.85), "c_jaw", 0.6),                  # lower lip
    ]
    parts, sockets, eyes = _left_parts(S)
    mouth = [capsule([-2.1, 154.38, 11.1], [2.1, 154.38, 11.1], 0.22, 0.22, "c_head", 0.25, op="subtract")]
    both = lambda items: items + [_mirror(p) for p in items]  # noqa: E731
    return centre + both(parts) + both(sockets) + both(eyes) + mouth
