"""Identity space (45 shapes: 20 body, 20 head, 5 hands) and 72 FACS-like expressions, on LOD1.

Every shape is a smooth displacement field confined by a soft region mask:
the masks come from the skin weights (sums over a region's joints, which are
smooth by construction) and from Gaussian falloffs around landmarks of our
head. One unit of an identity coefficient is about one standard deviation of
adult variation (a few millimetres to ~1.5 cm), so -3..3 stays plausible.
Identity moves only the surface: bone lengths are the skeleton-scale
parameters' job. Expressions are local to the face and sparse.
"""
from __future__ import annotations

import numpy as np

from mhr_cli.sample.skeleton import SkeletonDesign

SPARSE_EPS = 5e-3  # cm: smaller displacements are dropped (shapes are stored sparsely)


class _Ctx:
    def __init__(self, v: np.ndarray, n: np.ndarray, W: np.ndarray, S: SkeletonDesign):
        self.v, self.n, self.W, self.S = v, n, W, S
        self.sx = np.sign(v[:, 0]) + (v[:, 0] == 0)

    def mask(self, *prefixes: str) -> np.ndarray:
        """Soft region mask: the region's total skin weight, its faint heat-diffusion tail cut off."""
        cols = [i for i, nm in enumerate(self.S.names) if nm.startswith(prefixes)]
        return np.clip((self.W[:, cols].sum(1) - 0.05) / 0.95, 0.0, 1.0)

    def gauss(self, c, r: float, mirror: bool = False) -> np.ndarray:
        c = np.asarray(c, float)
        if mirror:  # the same landmark on both sides
            c2 = c * [-1, 1, 1]
            return np.maximum(self._g(c, r), self._g(c2, r))
        return self._g(c, r)

    def _g(self, c: np.ndarray, r: float) -> np.ndarray:
        d2 = ((self.v - c) ** 2).sum(1)
        g = np.exp(-0.5 * d2 / (r * r))
        return np.where(d2 < (3 * r) ** 2, g, 0.0)

    def normal(self, s: np.ndarray) -> np.ndarray:
        return s[:, None] * self.n

    def along(self, s: np.ndarray, direction) -> np.ndarray:
        return s[:, None] * np.asarray(direction, float)[None]

    def lateral(self, s: np.ndarray) -> np.ndarray:
        return (s * self.sx)[:, None] * np.array([1.0, 0.0, 0.0])


def identity_shapes(v: np.ndarray, n: np.ndarray, W: np.ndarray, S: SkeletonDesign
                    ) -> tuple[list[str], np.ndarray]:
    """45 identity shapes ``(45, V, 3)`` (cm per unit) and their names."""
    c = _Ctx(v, n, W, S)
    head = c.mask("c_head", "c_jaw", "l_eye", "r_eye")
    hands = c.mask("l_wrist", "r_wrist", "l_thumb", "r_thumb", "l_index", "r_index", "l_middle", "r_middle",
                   "l_ring", "r_ring", "l_pinky", "r_pinky")
    fingers = c.mask("l_index", "r_index", "l_middle", "r_middle", "l_ring", "r_ring", "l_pinky", "r_pinky",
                     "l_thumb1", "r_thumb1", "l_thumb2", "r_thumb2", "l_thumb3", "r_thumb3")
    body = np.clip(1.0 - head - hands, 0.0, 1.0)
    torso = c.mask("root", "c_spine")
    upleg, lowleg = c.mask("l_upleg", "r_upleg"), c.mask("l_lowleg", "r_lowleg", "l_foot", "r_foot")
    uparm, lowarm = c.mask("l_uparm", "r_uparm"), c.mask("l_lowarm", "r_lowarm", "l_wrist_twist", "r_wrist_twist")
    feet = c.mask("l_talocrural", "r_talocrural", "l_transversetarsal", "r_transversetarsal", "l_ball", "r_ball")
    neck = c.mask("c_neck")
    nz, nx = c.n[:, 2], c.n[:, 0]
    front, back = np.clip(nz, 0, 1), np.clip(-nz, 0, 1)
    y = v[:, 1]
    band = lambda y0, r: np.exp(-0.5 * ((y - y0) / r) ** 2)  # noqa: E731
    shapes = [
        ("body_weight", c.normal(1.1 * body * (0.55 + 0.45 * torso))),
        ("belly", c.normal(1.6 * torso * front * c.gauss([0, 101, 8], 9))),
        ("chest_girth", c.normal(0.9 * c.mask("c_spine2", "c_spine3"))),
        ("chest_volume", c.normal(0.7 * front * c.gauss([7, 130, 7], 5, True))),
        ("shoulder_breadth", c.lateral(0.8 * c.gauss([19, 140, -3], 6, True))),
        ("waist", c.normal(0.9 * torso * band(106, 5))),
        ("hip_width", c.lateral(1.0 * c.gauss([14, 90, 0], 8, True))),
        ("buttocks", c.normal(1.1 * back * c.gauss([7, 88, -8], 7, True))),
        ("thigh_girth", c.normal(0.9 * upleg)),
        ("calf_girth", c.normal(0.6 * lowleg * band(35, 8))),
        ("upper_arm_girth", c.normal(0.55 * uparm)),
        ("forearm_girth", c.normal(0.4 * lowarm)),
        ("neck_girth", c.normal(0.5 * neck)),
        ("upper_back", c.normal(0.8 * back * c.gauss([0, 131, -9], 9))),
        ("flanks", c.normal(0.9 * c.gauss([13, 108, -1], 6, True))),
        ("muscularity", c.normal(0.5 * (uparm + lowarm + c.mask("l_clavicle", "r_clavicle") + 0.5 * upleg))),
        ("torso_depth", c.along(0.9 * torso * nz, [0, 0, 1])),
        ("torso_width", c.along(0.9 * torso * nx, [1, 0, 0])),
        ("knee_ankle_thickness", c.normal(0.35 * lowleg * (band(49, 5) + band(9, 4)))),
        ("foot_width", c.along(0.35 * feet * nx, [1, 0, 0])),
    ]
    face = head * front
    shapes += [
        ("head_width", c.along(0.45 * head * nx * (y > 157), [1, 0, 0])),
        ("head_length", c.along(0.5 * head * nz * (y > 157), [0, 0, 1])),
        ("head_height", c.along(0.4 * head * np.clip(c.n[:, 1], 0, 1) * (y > 160), [0, 1, 0])),
        ("jaw_width", c.lateral(0.35 * c.gauss([5, 152, 2.5], 3, True))),
        ("chin_prominence", c.along(0.35 * c.gauss([0, 150.5, 9], 2.2), [0, 0, 1])),
        ("chin_height", c.along(0.3 * c.gauss([0, 150, 8], 2.5), [0, -1, 0])),
        ("cheek_fullness", c.normal(0.3 * c.gauss([4, 156.5, 7], 2.5, True))),
        ("cheekbones", c.normal(0.25 * c.gauss([4.6, 159.2, 7.4], 1.8, True))),
        ("nose_length", c.along(0.3 * c.gauss([0, 158.2, 12], 1.4), [0, -0.3, 1])),
        ("nose_width", c.along(0.25 * c.gauss([0, 158, 11], 1.7) * nx, [1, 0, 0])),
        ("nose_bridge", c.along(0.25 * c.gauss([0, 161, 10.2], 1.3), [0, 0, 1])),
        ("brow_ridge", c.normal(0.22 * c.gauss([3.4, 164, 8.4], 2.0, True))),
        ("forehead_slope", c.along(0.4 * c.gauss([0, 167.5, 7.5], 3.0), [0, 0, 1])),
        ("eye_depth", c.along(0.18 * c.gauss([3.2, 162, 9.8], 1.8, True), [0, 0, -1])),
        ("lip_fullness", c.normal(0.18 * c.gauss([0, 154.4, 10.5], 1.5))),
        ("mouth_width", c.lateral(0.2 * c.gauss([2.2, 154.4, 10.3], 1.2, True))),
        ("ear_size", c.normal(0.3 * c.gauss([7.6, 161, -0.8], 2.5, True))),
        ("face_fullness", c.normal(0.3 * face * (y < 161))),
        ("occiput", c.normal(0.4 * c.gauss([0, 163, -9], 4.0))),
        ("midface_height", c.along(0.25 * face * (y < 156.5) * c.gauss([0, 153, 7], 4.0), [0, -1, 0])),
    ]
    palm = c.mask("l_wrist", "r_wrist", "l_thumb0", "r_thumb0", "l_pinky0", "r_pinky0") * hands
    zw = {s: S.frame(f"{s}_wrist")[:, 2] for s in "lr"}
    yw = {s: S.frame(f"{s}_wrist")[:, 1] for s in "lr"}
    side = np.where(v[:, 0] > 0, 0, 1)

    def hand_dir(axes: dict[str, np.ndarray], s: np.ndarray) -> np.ndarray:
        a = np.stack([axes["l"], axes["r"]])[side]
        return (s * np.einsum("ij,ij->i", c.n, a))[:, None] * a

    shapes += [
        ("palm_width", hand_dir(zw, 0.2 * palm)),
        ("hand_thickness", hand_dir(yw, 0.18 * hands)),
        ("finger_thickness", c.normal(0.07 * fingers)),
        ("fingertip_taper", c.normal(0.07 * c.mask("l_index3", "r_index3", "l_middle3", "r_middle3", "l_ring3",
                                                    "r_ring3", "l_pinky3", "r_pinky3", "l_thumb3", "r_thumb3"))),
        ("palm_fleshiness", c.normal(0.12 * palm)),
    ]
    assert len(shapes) == 45
    names = [f"id_{i:02d}_{nm}" for i, (nm, _) in enumerate(shapes)]
    return names, _sparse(np.stack([s for _, s in shapes]))


def _sparse(X: np.ndarray) -> np.ndarray:
    X = X.astype(np.float32)
    X[np.linalg.norm(X, axis=2) < SPARSE_EPS] = 0.0
    return X


# Expressions: (name, [(centre on the left side or the midline, radius, direction, amplitude)], mirrored?)
_L = True
_EXPRESSIONS: list[tuple[str, list[tuple], bool]] = [
    ("lip_corner_puller", [((2.4, 154.4, 10.0), 1.3, (0.5, 0.6, -0.3), 0.6), ((3.6, 156.2, 8.6), 1.6, (0.2, 0.5, 0.2), 0.3)], _L),
    ("lip_corner_depressor", [((2.4, 154.2, 10.0), 1.3, (0.1, -0.9, -0.1), 0.45)], _L),
    ("lip_stretcher", [((2.4, 154.3, 10.0), 1.4, (1.0, -0.1, -0.3), 0.5)], _L),
    ("dimpler", [((3.0, 154.5, 9.3), 1.0, (0.3, 0.0, -1.0), 0.3)], _L),
    ("upper_lip_raiser", [((1.0, 155.0, 10.6), 1.0, (0.0, 1.0, 0.2), 0.35)], _L),
    ("lower_lip_depressor", [((1.0, 153.7, 10.3), 1.0, (0.0, -1.0, 0.2), 0.4)], _L),
    ("sharp_lip_puller", [((2.0, 155.2, 10.2), 0.9, (0.3, 0.9, 0.0), 0.35)], _L),
    ("nasolabial_deepener", [((2.8, 156.3, 9.5), 1.1, (0.0, 0.3, -1.0), 0.25)], _L),
    ("cheek_puff", [((3.8, 155.8, 7.6), 2.0, (0.6, 0.0, 0.6), 0.6)], _L),
    ("cheek_raiser", [((3.9, 158.6, 8.0), 1.6, (0.0, 1.0, 0.3), 0.35)], _L),
    ("nose_wrinkler", [((1.2, 159.8, 10.6), 1.0, (0.0, 0.7, -0.4), 0.3)], _L),
    ("nostril_dilator", [((1.3, 157.9, 11.0), 0.8, (1.0, 0.0, 0.0), 0.22)], _L),
    ("eye_blink", [((3.2, 162.8, 9.5), 0.95, (0.0, -1.0, 0.25), 0.85)], _L),
    ("upper_lid_raiser", [((3.2, 162.9, 9.4), 0.9, (0.0, 1.0, -0.2), 0.3)], _L),
    ("lid_tightener", [((3.2, 161.3, 9.5), 1.0, (0.0, 0.7, 0.0), 0.3), ((3.2, 162.8, 9.5), 0.9, (0.0, -0.5, 0.0), 0.25)], _L),
    ("lower_lid_raiser", [((3.2, 161.2, 9.5), 0.9, (0.0, 1.0, 0.1), 0.35)], _L),
    ("inner_brow_raiser", [((1.6, 164.1, 9.2), 1.3, (0.0, 1.0, 0.0), 0.5)], _L),
    ("outer_brow_raiser", [((4.8, 163.9, 8.1), 1.3, (0.0, 1.0, 0.0), 0.45)], _L),
    ("brow_lowerer", [((2.4, 164.0, 9.0), 1.4, (-0.4, -1.0, 0.2), 0.4)], _L),
    ("eye_look_up", [((3.2, 162.0, 9.6), 0.7, (0.0, 1.0, -0.1), 0.2)], _L),
    ("eye_look_down", [((3.2, 162.0, 9.6), 0.7, (0.0, -1.0, -0.1), 0.2)], _L),
    ("eye_look_in", [((3.2, 162.0, 9.6), 0.7, (-1.0, 0.0, -0.1), 0.2)], _L),
    ("eye_look_out", [((3.2, 162.0, 9.6), 0.7, (1.0, 0.0, -0.1), 0.2)], _L),
    ("mouth_press", [((1.6, 154.4, 10.6), 1.1, (0.0, 0.0, -1.0), 0.2)], _L),
    ("lip_tightener", [((1.4, 154.4, 10.7), 1.2, (0.0, 0.0, -0.6), 0.25)], _L),
    ("jaw_clench", [((5.2, 154.0, 2.5), 1.8, (1.0, 0.0, 0.0), 0.25)], _L),
    ("ear_raiser", [((7.6, 161.0, -0.8), 1.5, (0.0, 1.0, 0.0), 0.2)], _L),
    ("lip_pucker", [((0.0, 154.4, 10.6), 1.6, (0.0, 0.0, 1.0), 0.5)], False),
    ("lip_funneler", [((0.0, 154.4, 10.6), 1.4, (0.0, 0.0, 1.0), 0.35), ((0.0, 155.1, 10.6), 0.8, (0.0, 0.6, 0.0), 0.2)], False),
    ("lip_pressor", [((0.0, 154.4, 10.6), 1.2, (0.0, 0.0, -1.0), 0.25)], False),
    ("lips_part", [((0.0, 155.0, 10.6), 0.8, (0.0, 1.0, 0.0), 0.15), ((0.0, 153.8, 10.4), 0.8, (0.0, -1.0, 0.0), 0.2)], False),
    ("lip_suck_upper", [((0.0, 155.0, 10.6), 1.0, (0.0, -0.3, -1.0), 0.35)], False),
    ("lip_suck_lower", [((0.0, 153.8, 10.3), 1.0, (0.0, 0.3, -1.0), 0.35)], False),
    ("mouth_left", [((0.0, 154.4, 10.5), 2.0, (1.0, 0.0, 0.0), 0.5)], False),
    ("mouth_right", [((0.0, 154.4, 10.5), 2.0, (-1.0, 0.0, 0.0), 0.5)], False),
    ("chin_raiser", [((0.0, 151.0, 9.0), 1.8, (0.0, 0.8, 0.4), 0.4)], False),
    ("cheek_suck", [((3.8, 156.0, 7.6), 1.8, (-0.5, 0.0, -0.5), 0.35), ((-3.8, 156.0, 7.6), 1.8, (0.5, 0.0, -0.5), 0.35)], False),
    ("nostril_compressor", [((1.3, 157.9, 11.0), 0.8, (-1.0, 0.0, 0.0), 0.15), ((-1.3, 157.9, 11.0), 0.8, (1.0, 0.0, 0.0), 0.15)], False),
    ("neck_tightener", [((3.0, 147.0, 5.0), 2.5, (0.0, -0.3, -1.0), 0.25), ((-3.0, 147.0, 5.0), 2.5, (0.0, -0.3, -1.0), 0.25)], False),
]
_JAW = [("jaw_open", "rotate", 0.30), ("jaw_left", "shift", (0.7, 0.0, 0.0)), ("jaw_right", "shift", (-0.7, 0.0, 0.0)),
        ("jaw_forward", "shift", (0.0, 0.0, 0.6)), ("jaw_back", "shift", (0.0, 0.0, -0.4)),
        ("mouth_close", "rotate", -0.06)]


def expression_names() -> list[str]:
    """The 72 expression names in channel order."""
    out = [n for n, _, _ in _JAW]
    for name, _, mirrored in _EXPRESSIONS:
        out += [f"{name}_L", f"{name}_R"] if mirrored else [name]
    assert len(out) == 72, len(out)
    return out


def expression_shapes(v: np.ndarray, n: np.ndarray, W: np.ndarray, S: SkeletonDesign
                      ) -> tuple[list[str], np.ndarray]:
    """72 sparse expression shapes ``(72, V, 3)`` (cm at weight 1)."""
    c = _Ctx(v, n, W, S)
    head = c.mask("c_head", "c_jaw", "l_eye", "r_eye")
    jaw = np.clip(c.mask("c_jaw") * 1.6, 0.0, 1.0) * c.gauss([0, 152, 7], 5.0)
    pivot = S.position("c_jaw")
    out = []
    for name, kind, amount in _JAW:
        if kind == "rotate":
            t = amount
            R = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
            d = ((v - pivot) @ R.T + pivot - v) * jaw[:, None]
        else:
            d = c.along(jaw, amount)
        out.append(d)
    for name, bumps, mirrored in _EXPRESSIONS:
        sides = (1.0, -1.0) if mirrored else (1.0,)
        for sgn in sides:
            d = np.zeros_like(v)
            for centre, r, direction, amp in bumps:
                cc = np.asarray(centre, float) * [sgn, 1, 1]
                dd = np.asarray(direction, float) * [sgn, 1, 1]
                d += c.along(amp * c.gauss(cc, r), dd / np.linalg.norm(dd))
            out.append(d * head[:, None])
    return expression_names(), _sparse(np.stack(out))
