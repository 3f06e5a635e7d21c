"""Foot contacts and foot planting.

Each foot has two contact points, the heel (MHR's ``*_subtalar``) and the toe (``*_ball``).
A point is in contact while its sole is near the floor and it is nearly still, with
hysteresis (it enters below ``height`` and ``speed``, and leaves only above twice the height or
twice the speed), contacts shorter than ``min_frames`` dropped and breaks shorter than that
closed; then each contact is trimmed at its ends where the point is further than ``drag`` from
where it would be held (a foot already lifting or still landing is not dragged). The sole height of a point is its height minus how far it sits above the sole at rest
(from the body's rest mesh); the floor is a running low percentile of the lowest sole, so a
gently tilted camera or a slope still works.

Planting holds every contact point at one position for its whole contact (the median of its
filtered positions there) and corrects the legs by inverse kinematics (Levenberg-Marquardt,
:mod:`mhr_cli.motion.ik`), staying as close as it can to the filtered pose. Outside the
contact the target blends back to the filtered position over ``blend`` frames on each side.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from mhr_cli.model import Model
from mhr_cli.motion.ik import JointRig, solve_joint_targets
from mhr_cli.motion.timeline import runs

POINTS = ("l_heel", "l_toe", "r_heel", "r_toe")
POINT_JOINTS = {"l_heel": "l_subtalar", "l_toe": "l_ball", "r_heel": "r_subtalar", "r_toe": "r_ball"}
LEG_ROOTS = {"l": "l_upleg", "r": "r_upleg"}
FOOT_ROOTS = {"l": "l_talocrural", "r": "r_talocrural"}
ROTATION_REG = 10.0   # cm² per rad² of change from the filtered pose
ROOT_REG = (10.0, 1.0, 10.0)   # cm² per unit² of the root translation parameters moving it along x, y, z
BLEND_WEIGHT = 0.2   # weight of a point fading in or out of its contact (× its blend), against 1 for held points
FREE_WEIGHT = 0.02   # weight of the free point of a planted foot at its filtered place
LIMIT_WEIGHT = 100.0  # cm² per unit² of a parameter beyond its limits
ROOT_SMOOTH = 2.0     # frames (Gaussian σ, zero phase) the root's planting correction is smoothed over
FIRST_ITERATIONS = 12  # Gauss-Newton steps of the first solve (legs and root)
RESOLVE_ITERATIONS = 4  # the legs' second solve starts next to its answer
REACH_ROUNDS = 3       # rounds of moving the smoothed root again where the legs cannot reach
REACH_TOLERANCE = 0.2  # cm a held point may be left from its place before the root moves again


@dataclass(frozen=True)
class ContactOptions:
    height: float = 5.0       # cm of sole above its floor to enter a contact (leaves above twice that)
    speed: float = 50.0       # cm/s to enter a contact (leaves above twice that)
    min_frames: int = 3       # shortest contact (and shortest break between two)
    blend: int = 5            # frames over which planting fades in and out around a contact
    drag: float = 6.0         # cm a contact point may be moved to its held place; further, the contact ends
    floor_window: float = 2.0  # s, the running window of the floor estimate


class FeetModel:
    """Which joints are the contact points and the leg parameters that move them, for one model."""

    def __init__(self, model: Model, free_mask: np.ndarray, root_translation: np.ndarray | None = None):
        sk = model.skeleton
        missing = [j for j in POINT_JOINTS.values() if j not in sk.names]
        if missing:
            raise ValueError(f"the model has no joint {missing[0]} (a foot contact point)")
        self.model = model
        self.joints = np.array([sk.index(POINT_JOINTS[p]) for p in POINTS], np.int64)
        self.rig = JointRig(model, self.joints)
        full = JointRig(model)
        lo, hi = full.lo, full.hi
        T = full.T
        below = {side: full.anc[:, sk.index(root)] for side, root in LEG_ROOTS.items()}
        # leg parameters: free (not skeleton, not root), driving rotations of that leg's joints only,
        # and not locked by their limits
        self.leg_params = {}
        for side, sub in below.items():
            drives_leg = np.abs(T[sub, 3:6]).sum(axis=(0, 1)) > 0
            drives_other = np.abs(T[~sub, :]).sum(axis=(0, 1)) > 0
            ok = drives_leg & ~drives_other & free_mask & ~(lo == hi)
            self.leg_params[side] = np.flatnonzero(ok)
        self.root_translation = np.asarray([] if root_translation is None else root_translation, np.int64)
        # the root may drop or rise to keep a held foot in reach more freely than it may slide sideways
        T = self.rig.T
        moves = np.abs(T[:, :3][:, :, self.root_translation]).sum(axis=0)   # (3 axes, parameters)
        self.root_regularisation = np.array([ROOT_REG[int(np.argmax(moves[:, k]))]
                                             for k in range(len(self.root_translation))])
        self.foot_joints = {side: np.flatnonzero(full.anc[:, sk.index(FOOT_ROOTS[side])])
                            for side in ("l", "r")}

    def sole_offsets(self, identity: np.ndarray, skeleton_pose: np.ndarray) -> np.ndarray:
        """How high each contact point sits above its foot's lowest vertex at rest ``(4,)`` cm."""
        m = self.model
        posed = m.evaluate(identity[None], skeleton_pose[None], None, correctives=False)
        verts, joints = posed.vertices[0].astype(np.float64), posed.state.translation[0]
        dominant = m.mesh.skin_indices[np.arange(m.mesh.num_vertices), np.argmax(m.mesh.skin_weights, axis=1)]
        out = np.empty(len(POINTS))
        for i, p in enumerate(POINTS):
            on_foot = np.isin(dominant, self.foot_joints[p[0]])
            sole = verts[on_foot, 1].min() if on_foot.any() else 0.0
            out[i] = joints[self.joints[i], 1] - sole
        return np.maximum(out, 0.0)


def _windows(x: np.ndarray, half: int) -> np.ndarray:
    """``(F, 2·half + 1)`` windows of ``x`` centred on each frame, NaN beyond the ends."""
    padded = np.concatenate([np.full(half, np.nan), np.asarray(x, np.float64), np.full(half, np.nan)])
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)


def _row_percentile(w: np.ndarray, q: float) -> np.ndarray:
    """The ``q``-th percentile of each row, NaN ignored (NaN for a row without numbers); linear
    interpolation between order statistics, as ``np.percentile``."""
    s = np.sort(w, axis=1)                     # NaN sort last
    n = np.sum(~np.isnan(w), axis=1)
    pos = q / 100.0 * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    rows = np.arange(len(w))
    a, b = s[rows, lo], s[rows, hi]
    out = a + (pos - lo) * (b - a)
    return np.where(n > 0, out, np.nan)


def _running_percentile(x: np.ndarray, half: int, q: float) -> np.ndarray:
    return _row_percentile(_windows(x, half), q)


def _velocity(points: np.ndarray, fps: float, k: int = 2) -> np.ndarray:
    """Velocity (cm/s) by central differences over ±k frames (fewer at the ends): steadier than ±1."""
    F = points.shape[0]
    idx = np.arange(F)
    a, b = np.maximum(idx - k, 0), np.minimum(idx + k, F - 1)
    span = np.maximum(b - a, 1)[(...,) + (None,) * (points.ndim - 1)]
    return (points[b] - points[a]) / span * fps


def _hysteresis(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """On where ``low`` (entry test) holds, staying on until ``high`` (exit test) fails."""
    out = np.zeros(len(low), bool)
    on = False
    for f in range(len(low)):
        on = bool(high[f]) if on else bool(low[f])
        out[f] = on
    return out


def _clean(mask: np.ndarray, min_frames: int) -> np.ndarray:
    """Breaks shorter than ``min_frames`` closed, then contacts shorter than it dropped."""
    m = mask.copy()
    for r in runs(~m):
        if 0 < r.start and r.stop < len(m) and r.length < min_frames:
            m[r.start:r.stop] = True
    for r in runs(m):
        if r.length < min_frames:
            m[r.start:r.stop] = False
    return m


def _running_median_of(x: np.ndarray, use: np.ndarray, half: int) -> np.ndarray:
    """Median of ``x[g]`` over frames g within ±half of f where ``use[g]`` (NaN where none)."""
    return _row_percentile(_windows(np.where(use, x, np.nan), half), 50.0)


def detect_contacts(points: np.ndarray, sole_offsets: np.ndarray, fps: float,
                    options: ContactOptions = ContactOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Contacts ``(F, n)`` of contact points at ``points`` ``(F, n, 3)`` (cm, y up), and each point's
    floor ``(F, n)`` (the height its sole rests at: the running median of its sole height while it is
    slow, or a low percentile where it never is)."""
    F, n = points.shape[:2]
    sole = points[..., 1] - sole_offsets[None]
    half = max(1, int(round(options.floor_window * fps / 2)))
    speed = np.linalg.norm(_velocity(points, fps), axis=-1)
    contacts = np.zeros((F, n), bool)
    floor = np.empty((F, n))
    for i in range(n):
        slow = speed[:, i] < options.speed
        low = _running_percentile(sole[:, i], half, 10.0)
        fl = _running_median_of(sole[:, i], slow & (sole[:, i] < low + 2 * options.height), half)
        floor[:, i] = np.where(np.isnan(fl), low, fl)
        height = sole[:, i] - floor[:, i]
        enter = (height < options.height) & slow
        stay = (height < 2.0 * options.height) & (speed[:, i] < 2.0 * options.speed)
        contacts[:, i] = _clean(_hysteresis(enter, stay), options.min_frames)
    return settle_contacts(points, contacts, options.drag), floor


def settle_contacts(points: np.ndarray, contacts: np.ndarray, drag: float, rounds: int = 3) -> np.ndarray:
    """Contacts trimmed at their ends where the point has left the place it would be held at (further
    than ``drag`` cm from its median over the contact): a foot that is already lifting or still
    landing is not dragged back. Contacts left shorter than 2 frames are dropped."""
    out = contacts.copy()
    for i in range(contacts.shape[1]):
        for r in runs(contacts[:, i]):
            a, b = r.start, r.stop
            for _ in range(rounds):
                held = np.median(points[a:b, i], axis=0)
                far = np.linalg.norm(points[a:b, i] - held, axis=-1) > drag
                while a < b and far[0]:
                    a, far = a + 1, far[1:]
                while a < b and far[-1]:
                    b, far = b - 1, far[:-1]
                if b - a < 2:
                    break
            out[r.start:r.stop, i] = False
            if b - a >= 2:
                out[a:b, i] = True
    return out


def _held(points: np.ndarray, contacts: np.ndarray, pairs: tuple[tuple[int, int], ...]) -> list[list[tuple]]:
    """Per point, its contacts as (span, held position); the heel and toe of a foot held at once are
    kept at the foot's own heel-to-toe distance, so both can be reached together."""
    held = [[(r, np.median(points[r.start:r.stop, i], axis=0)) for r in runs(contacts[:, i])]
            for i in range(contacts.shape[1])]
    for a, b in pairs:
        for ka, (ra, pa) in enumerate(held[a]):
            for kb, (rb, pb) in enumerate(held[b]):
                lo, hi = max(ra.start, rb.start), min(ra.stop, rb.stop)
                if lo >= hi:
                    continue
                length = float(np.median(np.linalg.norm(points[lo:hi, b] - points[lo:hi, a], axis=-1)))
                d = pb - pa
                norm = float(np.linalg.norm(d))
                if norm < 1e-9:
                    continue
                mid, u = 0.5 * (pa + pb), d / norm
                pa, pb = mid - 0.5 * length * u, mid + 0.5 * length * u
                held[a][ka], held[b][kb] = (ra, pa), (rb, pb)
    return held


def contact_targets(points: np.ndarray, contacts: np.ndarray, blend: int,
                    pairs: tuple[tuple[int, int], ...] = ((0, 1), (2, 3))) -> tuple[np.ndarray, np.ndarray]:
    """Where each point is held ``(F, n, 3)`` and how much ``(F, n)`` (1 in contact, fading outside)."""
    F, n = contacts.shape
    targets = points.copy()
    weight = np.zeros((F, n))
    for i, spans in enumerate(_held(points, contacts, pairs)):
        for k, (r, held) in enumerate(spans):
            targets[r.start:r.stop, i] = held
            weight[r.start:r.stop, i] = 1.0
            lo = max(0, r.start - blend, spans[k - 1][0].stop if k else 0)
            hi = min(F, r.stop + blend, spans[k + 1][0].start if k + 1 < len(spans) else F)
            for f in list(range(lo, r.start)) + list(range(r.stop, hi)):
                d = r.start - f if f < r.start else f - r.stop + 1
                w = 1.0 - d / (blend + 1.0)
                if w > weight[f, i]:
                    weight[f, i] = w
                    targets[f, i] = (1 - w) * points[f, i] + w * held
    return targets, weight


def _foot_solver(feet: FeetModel, targets: np.ndarray, weight: np.ndarray):  # noqa: ANN202 (a closure)
    """``solve(x, f, move_root, iterations)``: frame ``f``'s pose ``x`` with its contact points reached
    by the legs of the feet in contact (and the root translation where ``move_root``)."""
    # the legs bend first; the root moves only where a held foot is out of the legs' reach
    reg = np.full(feet.rig.P, ROTATION_REG)
    reg[feet.root_translation] = feet.root_regularisation
    limits = np.full(feet.rig.P, LIMIT_WEIGHT)
    limits[feet.root_translation] = 0.0          # where the body is is no joint limit

    def solve(x: np.ndarray, f: int, move_root: bool, iterations: int) -> tuple[np.ndarray, np.ndarray]:
        active = weight[f] > 0
        sides = sorted({POINTS[i][0] for i in np.flatnonzero(active)})
        free = np.concatenate([feet.leg_params[s] for s in sides] + ([feet.root_translation] if move_root else []))
        # held points rule; a point fading in or out follows its (blended) target more loosely, and a
        # free point of a planted foot keeps its filtered place loosely, so the foot does not roll
        w = np.where(weight[f] >= 1.0, 1.0, np.where(active, BLEND_WEIGHT * weight[f], 0.0))
        for i in range(len(POINTS)):
            if not active[i] and POINTS[i][0] in sides:
                w[i] = FREE_WEIGHT
        return solve_joint_targets(feet.rig, x, free, feet.joints, targets[f], w, regularisation=reg,
                                   iterations=iterations, limit_weight=limits)
    return solve


def plant_feet(feet: FeetModel, pose: np.ndarray, points: np.ndarray, contacts: np.ndarray,
               blend: int) -> tuple[np.ndarray, float]:
    """Poses ``(F, P)`` with the contact points held during their contacts; the largest remaining
    distance (cm) to a held position.

    First the legs and the root reach the held points frame by frame. The root's share of that
    correction answers the filtered pose's noise frame to frame and jumps where one foot takes over
    from the other, and it moves every joint: it is smoothed over time (:func:`_smooth_root`) and the
    legs reach the held points again with the root kept there.
    """
    targets, weight = contact_targets(points, contacts, blend)
    solve = _foot_solver(feet, targets, weight)
    out = np.array(pose, np.float64, copy=True)
    planted = np.flatnonzero(weight.max(axis=1) > 0)
    for f in planted:
        out[f], _ = solve(out[f], f, True, FIRST_ITERATIONS)
    left = _smooth_root(solve, out, pose, planted, weight >= 1.0, feet.root_translation,
                        np.concatenate(list(feet.leg_params.values())))
    worst = max((float(left[f][weight[f] >= 1.0].max()) for f in planted if (weight[f] >= 1.0).any()),
                default=0.0)
    return out, worst


def _smooth_root(solve, out: np.ndarray, pose: np.ndarray, planted: np.ndarray, held: np.ndarray,  # noqa: ANN001
                 rt: np.ndarray, legs: np.ndarray) -> dict[int, np.ndarray]:
    """The root translation of ``out`` (in place) as ``pose``'s plus its planting correction smoothed over
    time (zero phase, Gaussian ``ROOT_SMOOTH`` frames), the legs re-solved from their first answer with
    it. Where a held point is then further than ``REACH_TOLERANCE`` from its place (out of the legs'
    reach), the root's missing move there is added to the demand and smoothed again, up to
    ``REACH_ROUNDS`` times, then moved there unsmoothed. Returns each planted frame's distances."""
    demand = out[:, rt] - pose[:, rt]
    first_legs = out[:, legs].copy()
    radius = int(4.0 * ROOT_SMOOTH + 0.5)   # gaussian_filter1d's reach (truncate 4)
    redo: list[int] = []
    touched = planted
    left: dict[int, np.ndarray] = {}
    for _ in range(REACH_ROUNDS + 1):
        for f in redo:   # what the root must add there, added to the demand that is smoothed
            x, _ = solve(out[f], f, True, FIRST_ITERATIONS)
            demand[f] += x[rt] - out[f, rt]
        out[:, rt] = pose[:, rt] + gaussian_filter1d(demand, ROOT_SMOOTH, axis=0, mode="nearest")
        if redo:   # the smoothed root changed within its radius of the frames that moved it
            near = np.zeros(len(out), bool)
            for f in redo:
                near[max(0, f - radius):f + radius + 1] = True
            touched = planted[near[planted]]
        redo = []
        for f in touched:
            x = out[f].copy()
            x[legs] = first_legs[f]
            out[f], left[f] = solve(x, f, False, RESOLVE_ITERATIONS)
            if held[f].any() and left[f][held[f]].max() > REACH_TOLERANCE:
                redo.append(f)
        if not redo:
            break
    for f in redo:   # still out of the legs' reach
        out[f], left[f] = solve(out[f], f, True, FIRST_ITERATIONS)
    return left


def contact_spans(contacts: np.ndarray, frames: np.ndarray) -> dict[str, list[list[int]]]:
    """Each point's contacts as ``[first, last]`` source frame numbers (for metadata)."""
    out = {}
    for i, name in enumerate(POINTS):
        out[name] = [[int(frames[r.start]), int(frames[r.stop - 1])] for r in runs(contacts[:, i])]
    return out

