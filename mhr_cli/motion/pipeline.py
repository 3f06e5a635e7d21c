"""Per-frame estimates → one clean animation: one body, root motion, filtering on SO(3), planted feet.

``animate(observations, model, options)`` runs, for the whole clip and then per segment:

1. **one body**: a shared identity and skeleton from every frame (:mod:`.body`); frames of a
   different body are dropped (warning) and become gaps;
2. **timeline**: frames by number; gaps up to ``max_gap`` frames are filled, longer ones split the
   clip into segments (each written on its own);
3. **root motion**: SAM 3D Body's camera-frame ``pred_cam_t`` (metres, x right, y down, z forward)
   becomes the root translation in the model frame, ``(x, −y, −z) · 100`` cm (static camera);
4. **outliers** (:mod:`.outliers`): rotation spikes of single joints are replaced; a frame whose root
   spikes or flips (180°), or where many joints spike, is replaced as a whole; translation jumps too;
5. **filtering** (:mod:`.filters`) of every joint's rotation on SO(3), of the root translation and the
   expressions; the parameters come back by least squares (:mod:`.space`) and are projected into the
   model's joint limits (for a parameter the model locks but the estimator drives, MHR's
   ``*_flexible``, the range the input uses, unless ``clamp``);
6. **contacts and planting** (:mod:`.contacts`); ``grounded`` puts the floor at y = 0 and the first
   frame's root over the origin.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from mhr_cli.errors import InvalidParameters, MhrWarning
from mhr_cli.model import Model
from mhr_cli.motion.body import FK_CHUNK, Body, estimate_body, joint_positions
from mhr_cli.motion.contacts import POINTS, ContactOptions, FeetModel, contact_spans, detect_contacts, plant_feet
from mhr_cli.motion import smoother as spline
from mhr_cli.motion.filters import SmoothOptions, smooth_rotations, smooth_vectors
from mhr_cli.motion.camera import Trajectory, estimate_scale
from mhr_cli.motion.frames import Observations
from mhr_cli.motion.gravity import Y, camera_tilt, floor_of, level_pose, rotation_between
from mhr_cli.motion.quality import Noise, acceleration_norms, body_parts, noise_record, quality_record
from mhr_cli.motion.outliers import FLIP, rotation_outliers, translation_outliers
from mhr_cli.motion.smoother import rotation_noise, vector_noise
from mhr_cli.motion.so3 import qnormalize
from mhr_cli.motion.space import PoseSpace
from mhr_cli.motion.timeline import Span, fill_rotations, fill_vectors, runs, split_segments
from mhr_cli.motion.world import RootFrame
from mhr_cli.params import Params
from mhr_cli.rotations import continuous_quaternions
from mhr_cli.threads import single_blas_thread

ROOT_MODES = ("camera", "centered", "grounded")
DEFAULT_FPS = 30.0
CAMERA_TO_MODEL = np.array([1.0, -1.0, -1.0]) * 100.0   # SAM 3D Body camera metres → model cm
NECK = "c_neck"                     # the body's up runs from the feet to here


@dataclass(frozen=True)
class AnimateOptions:
    """How ``animate`` turns per-frame estimates into an animation (lengths in cm, angles in degrees)."""

    fps: float | None = None            # None: the input's, else 30
    root: str = "camera"                # camera | centered | grounded
    smooth: SmoothOptions = SmoothOptions()
    max_gap: int = 10                   # frames filled by interpolation; a longer gap splits the clip
    outliers: bool = True
    outlier_window: int = 4             # frames on each side the outlier tests look at
    spike_threshold: float = 25.0       # degrees a joint stands out from its neighbours
    translation_threshold: float = 20.0  # cm the root jumps out of its neighbours' median
    frame_outlier_fraction: float = 0.3  # spiking joints that make the whole frame an outlier
    identity: str = "trimmed-mean"      # trimmed-mean | median
    trim: float = 0.2                   # fraction cut from each end by the trimmed mean
    plant: bool = True
    contact: ContactOptions = ContactOptions()
    clamp: bool = False                 # strict limits also for the parameters the model locks
    camera_scale: float | None = 1.0    # a camera trajectory's unit in metres; None: estimated (auto)

    def check(self) -> None:
        """``InvalidParameters`` for settings that cannot work."""
        if self.root not in ROOT_MODES:
            raise InvalidParameters(f"unknown root mode '{self.root}' (use {', '.join(ROOT_MODES)})")
        if self.fps is not None and (not math.isfinite(self.fps) or self.fps <= 0):
            raise InvalidParameters(f"fps must be a positive number, got {self.fps}")
        if self.camera_scale is not None and (not math.isfinite(self.camera_scale) or self.camera_scale <= 0):
            raise InvalidParameters(f"--camera-scale must be a positive number or auto, got {self.camera_scale}")
        if self.max_gap < 0 or self.outlier_window < 1:
            raise InvalidParameters("max-gap must be ≥ 0 and the outlier window ≥ 1 frame")
        try:
            self.smooth.check()
        except ValueError as e:
            raise InvalidParameters(str(e)) from None


@dataclass
class Segment:
    """One continuous stretch of the clip, ready to export."""

    frames: np.ndarray                 # (F,) source frame numbers
    params: Params                     # identity (1, 45), pose (F, P), expression (F, 72), fps
    contacts: np.ndarray               # (F, 4) bool: l_heel, l_toe, r_heel, r_toe
    filled: np.ndarray                 # (F,) bool: frames made by interpolation (gaps, outlier frames)
    outliers: dict[str, list[int]]     # frame numbers by kind: flip, spike, crowd, translation
    joint_spikes: int                  # single-joint samples replaced
    plant_error_cm: float              # largest distance of a held point from its place (IK residual)
    noise: dict[str, Any] = field(default_factory=dict)     # the input's estimated noise per body part
    quality: dict[str, Any] = field(default_factory=dict)   # the output's jitter and foot skate
    world: dict[str, Any] = field(default_factory=dict)     # camera pitch, roll, floor, trajectory scale

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def metadata(self) -> dict[str, Any]:
        """JSON-ready record of how the segment was made (files' metadata, reports)."""
        frames = self.frames
        return {
            "frames": [int(frames[0]), int(frames[-1])],
            "filled": [[int(frames[r.start]), int(frames[r.stop - 1])] for r in runs(self.filled)],
            "outliers": {k: [int(f) for f in v] for k, v in self.outliers.items()},
            "joint_spikes": int(self.joint_spikes),
            "contacts": contact_spans(self.contacts, frames),
            "plant_error_mm": round(10.0 * self.plant_error_cm, 4),
            "noise": self.noise, "quality": self.quality, **({"world": self.world} if self.world else {}),
        }


@dataclass
class Animation:
    """The clip's segments and the body they share."""

    segments: list[Segment]
    body: Body
    fps: float
    source: str
    options: AnimateOptions
    dropped: list[list[int]] = field(default_factory=list)   # [first, last] frames too short to animate

    def metadata(self, segment: int | None = None) -> dict[str, Any]:
        """What ``mhr animate`` records (the whole clip, or one segment of it)."""
        o = self.options
        meta: dict[str, Any] = {
            "tool": "mhr animate", "input": self.source.rsplit("/", 1)[-1], "fps": self.fps,
            "segments": len(self.segments), "root": o.root,
            "smooth": {"method": o.smooth.method, "min_cutoff": o.smooth.min_cutoff, "beta": o.smooth.beta,
                       "d_cutoff": o.smooth.d_cutoff, "causal": o.smooth.causal, "window": o.smooth.window,
                       "polyorder": o.smooth.polyorder, "sigma": o.smooth.sigma},
            "max_gap": o.max_gap, "plant": o.plant, "identity": {"method": o.identity, "frames": self.body.used},
            "contact_points": list(POINTS),
        }
        if segment is None:
            meta["segment_records"] = [s.metadata() for s in self.segments]
            if self.dropped:
                meta["dropped"] = self.dropped
        else:
            meta["segment"] = segment
            meta.update(self.segments[segment].metadata())
        return meta


def _warn(message: str) -> None:
    warnings.warn(message, MhrWarning, stacklevel=3)


Progress = Callable[[float], None]
BODY_SHARE = 0.05        # of the work, the shared body (before any segment)
# a segment's stages and the share of its work done at the end of each (measured on a walk at LOD6:
# the outlier tests and the planting's per-frame IK take most of the time)
SEGMENT_STAGES = {"outliers": 0.22, "filtering": 0.30, "contacts": 0.33, "planting": 0.95, "quality": 1.0}


def animate(obs: Observations, model: Model, options: AnimateOptions = AnimateOptions(),
            camera: Trajectory | None = None, progress: Progress | None = None) -> Animation:
    """One animation (in segments) from per-frame estimates of one person; with ``camera``, the moving
    camera's poses, the body is placed in the trajectory's world. ``progress(done)`` is called with
    the share of the work done (0..1, never decreasing): after the body, then after each stage of
    each segment (:data:`SEGMENT_STAGES`), by the frames of the segments done."""
    options.check()
    with single_blas_thread():   # small dense solves: BLAS threads only cost here
        return _animate(obs, model, options, camera, progress or (lambda done: None))


def _animate(obs: Observations, model: Model, options: AnimateOptions, camera: Trajectory | None,
             progress: Progress) -> Animation:
    src = obs.source
    if obs.num_frames < 2:
        raise InvalidParameters(f"{obs.label(0) if obs.num_frames else src}: a single frame; an animation needs "
                                "at least 2 (for one pose use mhr export --params FILE)")
    if obs.valid.sum() < 2:
        raise InvalidParameters(f"{src}: {int(obs.valid.sum())} of {obs.num_frames} frames have a usable estimate; "
                                "an animation needs at least 2")
    fps = float(options.fps or obs.fps or DEFAULT_FPS)
    body = estimate_body(model, obs.identity.astype(np.float64), obs.pose.astype(np.float64), obs.valid, options.identity,
                         options.trim)
    progress(BODY_SHARE)
    valid = obs.valid & ~body.outliers
    for row in np.flatnonzero(body.outliers):
        _warn(f"{obs.label(row)}: a different body (identity and skeleton {body.distance_cm[row]:.1f} cm from the "
              "clip's); treated as a gap")
    if camera is not None:
        has_pose, cam_R, cam_c = camera.at(obs.frames, fps)
        if not has_pose.any():
            raise InvalidParameters(f"{camera.source}: no camera pose matches a frame of {src} (frames "
                                    f"{int(obs.frames[0])}-{int(obs.frames[-1])} at {fps:g} fps)")
        missing = valid & ~has_pose
        if missing.any():
            rows = np.flatnonzero(missing)
            _warn(f"{camera.source}: {len(rows)} frame(s) have no camera pose (first: frame {int(obs.frames[rows[0]])});"
                  " treated as gaps")
        valid &= has_pose
    if valid.sum() < 2:
        raise InvalidParameters(f"{src}: fewer than 2 frames share one body")
    first = int(obs.frames[0])
    T = int(obs.frames[-1]) - first + 1
    at = obs.frames - first
    valid_t = np.zeros(T, bool)
    valid_t[at] = valid
    space = PoseSpace(model)
    feet = FeetModel(model, ~space.skeleton & ~np.isin(np.arange(model.num_parameters), space.translation),
                     space.translation)
    lo, hi = _limit_envelope(space, obs, options.clamp)
    sole = feet.sole_offsets(body.identity, body.skeleton)

    segments, dropped = [], []
    spans = split_segments(valid_t, options.max_gap)
    views: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(spans)
    world: dict[str, Any] = {}
    if camera is not None:
        R_t = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        c_t = np.zeros((T, 3))
        R_t[at], c_t[at] = cam_R, cam_c
        views = [(R_t[sp.start:sp.stop], c_t[sp.start:sp.stop]) for sp in spans]
        scale = options.camera_scale
        world["camera"] = {"file": camera.source.rsplit("/", 1)[-1], "frames_with_pose": int(has_pose.sum())}
        if scale is None:
            long = [(sp, v) for sp, v in zip(spans, views) if sp.length >= 8]
            if not long:
                raise InvalidParameters("--camera-scale auto: no stretch of 8 or more frames to find the scale on")
            feet_cam = [_camera_points(space, feet, body, on_timeline(obs.pose, at, sp), on_timeline(obs.cam_t, at, sp),
                                       valid_t[sp.start:sp.stop]) for sp, _ in long]
            scale, used = estimate_scale([f[0] for f in feet_cam], [f[1] for f in feet_cam], [v[0] for _, v in long],
                                         [v[1] for _, v in long], sole, fps, options.contact)
            world["camera"].update(scale=round(scale, 6), scale_from="auto", scale_contact_frames=used)
        else:
            world["camera"].update(scale=scale, scale_from="given")
        views = [(R, c * scale) for R, c in views]
    for a, b in zip(spans[:-1], spans[1:]):
        _warn(f"{src}: frames {first + a.stop}-{first + b.start - 1} have no estimate ({b.start - a.stop} frames, "
              f"more than --max-gap {options.max_gap}); the animation is split there")
    todo = max(1, sum(sp.length for sp in spans))   # the work after the body, by frames
    done = 0
    for k, span in enumerate(spans):
        start, done = done, done + span.length
        if span.length < 2:
            dropped.append([first + span.start, first + span.stop - 1])
            _warn(f"{src}: frame {first + span.start} stands alone between long gaps; left out")
            progress(BODY_SHARE + (1.0 - BODY_SHARE) * done / todo)
            continue
        sl = slice(span.start, span.stop)

        def report(share: float, start: int = start, length: int = span.length) -> None:
            progress(BODY_SHARE + (1.0 - BODY_SHARE) * (start + share * length) / todo)

        segments.append(_segment(space, feet, body, sole, np.arange(span.start, span.stop) + first,
                                 lambda span=span: on_timeline(obs.pose, at, span), on_timeline(obs.expression, at, span),
                                 on_timeline(obs.cam_t, at, span), valid_t[sl], fps, lo, hi, options, views[k], world,
                                 report))
    if not segments:
        raise InvalidParameters(f"{src}: no stretch of 2 or more frames to animate")
    return Animation(segments, body, fps, src, options, dropped)


def on_timeline(values: np.ndarray, at: np.ndarray, span: Span) -> np.ndarray:
    """The timeline rows ``span`` of per-input-row ``values`` ``(N, ...)`` (row ``i`` at timeline index
    ``at[i]``, increasing): float64, NaN where no row falls. Made for one span when it is needed, so
    the clip's arrays are not held twice."""
    lo, hi = np.searchsorted(at, [span.start, span.stop])
    out = np.full((span.length,) + values.shape[1:], np.nan)
    out[at[lo:hi] - span.start] = values[lo:hi]
    return out


def _limit_envelope(space: PoseSpace, obs: Observations, strict: bool) -> tuple[np.ndarray, np.ndarray]:
    """The limits results are projected into: the model's joint limits; for a parameter the model locks
    (lower = upper limit, MHR's ``*_flexible``) but the estimator drives anyway, the range the input
    uses, unless ``strict``. The root's placement is not a joint limit: it is never cut."""
    lo, hi = space.lo.copy(), space.hi.copy()
    lo[space.translation], hi[space.translation] = -np.inf, np.inf
    if strict:
        return lo, hi
    seen = obs.pose[obs.valid]
    locked = lo == hi
    lo[locked] = np.minimum(lo[locked], seen[:, locked].min(axis=0))
    hi[locked] = np.maximum(hi[locked], seen[:, locked].max(axis=0))
    return lo, hi


def _segment(space: PoseSpace, feet: FeetModel, body: Body, sole: np.ndarray, frames: np.ndarray,
             raw_pose: Callable[[], np.ndarray], expr: np.ndarray, cam: np.ndarray, ok: np.ndarray, fps: float,
             lo: np.ndarray, hi: np.ndarray, o: AnimateOptions, view: tuple[np.ndarray, np.ndarray] | None,
             world: dict[str, Any], progress: Progress) -> Segment:
    """One segment; ``raw_pose()`` makes its input parameters (when needed: they are not held throughout);
    ``progress(share)`` after each of :data:`SEGMENT_STAGES` (share of the segment done)."""
    F = len(frames)
    stages = SEGMENT_STAGES
    times = np.arange(F) / fps
    pose = _with_body(space, body, raw_pose())
    translation = space.root_translation(np.nan_to_num(pose)) + cam * CAMERA_TO_MODEL
    q = space.quaternions(fill_vectors(pose, ok, inplace=True))
    del pose
    frame = RootFrame.of(space, body.skeleton)
    if view is not None:   # the body into the moving camera's world, before anything looks at its motion
        q[:, space.root_row], translation = frame.move(q[:, space.root_row], translation, view[0], view[1])
    outliers: dict[str, list[int]] = {"flip": [], "spike": [], "crowd": [], "translation": []}
    ok_joint = np.repeat(ok[:, None], len(space.joints), axis=1)
    ok_frame, ok_trans = ok.copy(), ok.copy()
    joint_spikes = 0
    if o.outliers and ok.sum() >= 3:
        flags, score = rotation_outliers(q, ok, o.outlier_window, math.radians(o.spike_threshold))
        crowd = flags.mean(axis=1) >= o.frame_outlier_fraction
        root = flags[:, space.root_row] if space.root_row is not None else np.zeros(F, bool)
        flip = root & (score[:, space.root_row] > FLIP) if space.root_row is not None else root
        whole = root | crowd
        outliers["flip"] = frames[flip].tolist()
        outliers["spike"] = frames[root & ~flip].tolist()
        outliers["crowd"] = frames[crowd & ~root].tolist()
        joint_spikes = int(flags[~whole].sum())
        ok_joint &= ~flags
        ok_joint[whole] = False
        ok_frame &= ~whole
        jumps = translation_outliers(translation, ok_frame, o.outlier_window, o.translation_threshold)
        outliers["translation"] = frames[jumps].tolist()
        ok_trans = ok_frame & ~jumps
        del flags, score   # (F, J) each: not held through the filtering
    progress(stages["outliers"])
    q = fill_rotations(q, ok_joint, inplace=True)
    translation = fill_vectors(translation, ok_trans)
    expr = fill_vectors(expr, ok_frame)
    # filtering (the noise is measured whatever the filter: it goes into the record)
    for f0 in range(0, F, FK_CHUNK):   # in place, in blocks of frames: no copies of the clip's rotations
        q[f0:f0 + FK_CHUNK] = qnormalize(q[f0:f0 + FK_CHUNK])
    q = continuous_quaternions(q, inplace=True)
    if o.smooth.kind == "spline":   # the spline measures the same noise on its way (not twice)
        fit_q, fit_t = spline.smooth_rotations(q, ok_joint, inplace=True), spline.smooth_vectors(translation, ok_trans)
        q, translation, noise = fit_q.values, fit_t.values, Noise(fit_q.sigma, fit_t.sigma)
        del fit_q, fit_t
        expr = spline.smooth_vectors(expr, ok_frame).values
    else:
        noise = Noise(rotation_noise(q, ok_joint)[1], vector_noise(translation, ok_trans))
        q = smooth_rotations(q, times, o.smooth)
        translation = smooth_vectors(translation, times, o.smooth, unit=0.01)     # speed in m/s
        expr = smooth_vectors(expr[..., None], times, o.smooth)[..., 0]
    # the reference parameters (gaps and outlier frames filled), made only now: not held while q is filtered
    ref = fill_vectors(_with_body(space, body, raw_pose()), ok_frame, inplace=True)
    other = None
    if len(space.other) and o.smooth.kind == "spline":
        other = spline.smooth_vectors(ref[:, space.other], ok_frame).values
    elif len(space.other):
        other = smooth_vectors(ref[:, space.other, None], times, o.smooth)[..., 0]
    rotation = space.rotation_parameters(q, ref)
    del q
    out, ref = ref, None   # the filtered parameters replace the reference's, column set by column set
    if other is not None:
        out[:, space.other] = other
    out[:, space.rotation] = rotation
    del rotation, other
    out[:, space.skeleton] = body.skeleton[space.skeleton]
    out[:, space.translation] = space.translation_parameters(translation)
    out = _project(space, out, lo, hi)
    model = space.model
    world = dict(world)
    if o.root == "grounded":   # gravity from the floor: the scene levelled, contacts and planting in it
        out, world_floor = _level(space, feet, frame, sole, out, fps, o, view)
        out = _project(space, out, lo, hi)
        world.update(world_floor)
    progress(stages["filtering"])
    # contacts and planting
    points = joint_positions(model, out, feet.joints)
    contacts, _ = detect_contacts(points, sole, fps, o.contact)
    progress(stages["contacts"])
    plant_error = 0.0
    if o.plant and o.root != "centered" and contacts.any():
        out, plant_error = plant_feet(feet, out, points, contacts, o.contact.blend)
        out = _project(space, out, lo, hi)
    if o.root == "centered":
        out[:, space.translation] = space.translation_parameters(np.zeros((F, 3)))
    elif o.root == "grounded":
        points = joint_positions(model, out, feet.joints)
        soles = points[..., 1] - sole[None]
        level = float(np.median(soles[contacts])) if contacts.any() else float(np.percentile(soles.min(1), 5))
        t = space.root_translation(out)
        shift = np.array([-t[0, 0], -level, -t[0, 2]])
        out[:, space.translation] = space.translation_parameters(t + shift)
    progress(stages["planting"])
    params = Params(body.identity[None].copy(), out, expr, fps, "")
    jitter, points = _final_motion(model, out, feet.joints)
    parts = body_parts(model.skeleton.names, model.skeleton.parents, space.joints, space.root)
    progress(stages["quality"])
    return Segment(frames, params, contacts, ~ok_frame, outliers, joint_spikes, plant_error,
                   noise_record(noise, parts), quality_record(jitter, points, contacts), world)


def _with_body(space: PoseSpace, body: Body, pose: np.ndarray) -> np.ndarray:
    """``pose`` ``(F, P)`` (float64) with the clip's one skeleton, in place."""
    pose[:, space.skeleton] = body.skeleton[space.skeleton]
    return pose


def _project(space: PoseSpace, pose: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``pose`` ``(F, P)`` wrapped into ``[lo, hi]`` by whole turns and clipped there, in place, in blocks
    of :data:`FK_CHUNK` frames (each frame's numbers are their own: no copies of the clip)."""
    for f0 in range(0, len(pose), FK_CHUNK):
        b = slice(f0, f0 + FK_CHUNK)
        pose[b] = np.clip(space.wrap_into(pose[b], lo, hi), lo, hi)
    return pose


def _final_motion(model: Model, pose: np.ndarray, feet: np.ndarray) -> tuple[float, np.ndarray]:
    """The output's jitter (mean joint acceleration, cm/frame²) and its contact points ``(F, 4, 3)``,
    from the joints of :data:`FK_CHUNK` frames at a time (the clip's joint positions are never all held;
    the accelerations, one number per joint and frame, are, so their mean is that of one pass)."""
    F = len(pose)
    norms = np.empty((max(F - 2, 0), model.skeleton.num_joints))
    points = np.empty((F, len(feet), 3))
    for f0 in range(0, F, FK_CHUNK):
        lo, f1 = max(0, f0 - 2), min(F, f0 + FK_CHUNK)
        pos = joint_positions(model, pose[lo:f1])
        points[f0:f1] = pos[f0 - lo:, feet]
        if len(pos) >= 3:
            norms[lo:f1 - 2] = acceleration_norms(pos)
    return (float(norms.mean()) if F >= 3 else 0.0), points


def _camera_points(space: PoseSpace, feet: FeetModel, body: Body, pose: np.ndarray, cam: np.ndarray,
                   ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Contact points ``(F, 4, 3)`` and neck ``(F, 3)`` in the camera frame from the raw estimates (gaps
    filled, smoothed as points): enough to find contacts and the trajectory's scale before filtering."""
    model = space.model
    pose = fill_vectors(np.where(space.skeleton, body.skeleton, pose), ok)
    pose[:, space.translation] = space.translation_parameters(fill_vectors(cam, ok) * CAMERA_TO_MODEL)
    joints = joint_positions(model, pose)
    neck = model.skeleton.index(NECK) if NECK in model.skeleton.names else space.root
    pts = np.concatenate([joints[:, feet.joints], joints[:, neck][:, None]], axis=1)
    pts = spline.smooth_vectors(pts, ok).values
    return pts[:, :-1], pts[:, -1]


def _level(space: PoseSpace, feet: FeetModel, frame: RootFrame, sole: np.ndarray, out: np.ndarray, fps: float,
           o: AnimateOptions, view: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, dict[str, Any]]:
    """The motion rotated so that the floor fitted to its contacts is level (+Y up), and the record of it:
    the camera's pitch and roll (the first frame's, for a moving camera), the floor and its support."""
    model = space.model
    neck = model.skeleton.index(NECK) if NECK in model.skeleton.names else space.root
    joints = joint_positions(model, out, [*feet.joints, neck])
    normal, floor = floor_of(np.ascontiguousarray(joints[:, :-1]), joints[:, -1], sole, fps, o.contact)
    R = rotation_between(normal, Y)
    cam_R, cam_c = (view[0][0], view[1][0]) if view is not None else (np.eye(3), np.zeros(3))
    pitch, roll = camera_tilt(cam_R.T @ normal)
    rec: dict[str, Any] = {"pitch_deg": round(pitch, 3), "roll_deg": round(roll, 3)}
    if floor is not None:
        rec["floor"] = {"normal": [round(float(v), 6) for v in floor.normal],
                        "camera_height_cm": round(float(floor.normal @ cam_c - floor.offset), 3),
                        "contact_points": floor.points, "inliers": floor.inliers}
    else:
        _warn("no floor found under the feet (too few contacts); up is the body's own")
        rec["floor"] = None
    return level_pose(space, frame, out, R), rec


__all__ = ["ROOT_MODES", "AnimateOptions", "Animation", "Segment", "animate"]
