"""Per-frame SAM 3D Body outputs in: a folder of ``.npz`` files, or one ``.npz`` with the frames stacked.

SAM 3D Body saves one ``.npz`` per image and person with ``mhr_model_params`` (204),
``shape_params`` (45), ``expr_params`` (72), ``pred_cam_t`` (3, metres, camera frame), ``bbox``
(4) and more. Here:

* a **folder**: every ``*.npz`` in it is one frame; the frame number is the last group of digits
  in the file name (``frame_0012.npz`` → 12), after taking out a person token (``subj01``,
  ``person2``, ``track3``, ``id4``: that number is the person). A file may also hold several
  people as stacked arrays (``mhr_model_params`` (K, 204) …).
* one **file**: the same keys with a leading frame axis (F, …), optionally a person axis
  (F, K, …), ``frame`` (F,) frame numbers and ``fps``.

Frames without a usable estimate (the person not detected, non-finite numbers) are kept as
gaps, with a warning naming the file and frame. Errors (missing keys, wrong sizes, file names
without a frame number, duplicate frames) name the file and stop before any work.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mhr_cli import safeload
from mhr_cli.constants import MAX_FPS, MIN_FPS, fps_ok
from mhr_cli.errors import InvalidParameters, MhrWarning

REQUIRED = ("mhr_model_params", "shape_params", "pred_cam_t")
OPTIONAL = ("expr_params", "bbox")
PERSON_TOKEN = re.compile(r"(?:subj|subject|person|track|pid|id)[_-]?(\d+)", re.IGNORECASE)
DIGITS = re.compile(r"\d+")
MAX_FRAME_DIGITS = 12          # frame numbers below 10^12 (an int64 holds 9.2e18)
SPAN_PER_FRAME, SPAN_SLACK = 10, 10_000   # a clip's span of frame numbers, relative to the frames given
MAX_VALUE = 1e6                # |values| of a usable estimate (cm, radians, coefficients)
MAX_CAMERA_M = 1e3             # |pred_cam_t| (metres from the camera): 1 km, in cm far inside ±MAX_VALUE
LIMITS = {"pred_cam_t": MAX_CAMERA_M}


@dataclass
class Observations:
    """One row per input frame of the chosen person, sorted by frame number."""

    frames: np.ndarray        # (N,) int64 frame numbers
    labels: list[str]         # per row: the file (and person) it came from, for messages
    pose: np.ndarray          # (N, P) model parameters (NaN rows where not valid); float32 from float32 files
    identity: np.ndarray      # (N, 45)
    expression: np.ndarray    # (N, 72)
    cam_t: np.ndarray         # (N, 3) metres, SAM 3D Body's camera frame
    valid: np.ndarray         # (N,) bool: a usable estimate
    source: str               # the folder or file, for messages and provenance
    fps: float | None = None  # from a stacked file's ``fps``
    notes: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def label(self, row: int) -> str:
        return f"{self.labels[row]} (frame {int(self.frames[row])})"


def frame_number(path: Path) -> tuple[int, int | None]:
    """(frame number, person number or None) from a file name; ``InvalidParameters`` without digits."""
    stem = path.stem
    person = None
    m = PERSON_TOKEN.search(stem)
    if m:
        person = int(m.group(1))
        stem = stem[:m.start()] + "_" + stem[m.end():]
    groups = DIGITS.findall(stem)
    if not groups:
        raise InvalidParameters(f"{path}: no frame number in the file name (frames are ordered by the digits in "
                                "their names, e.g. frame_0012.npz)")
    if len(groups[-1].lstrip("0")) > MAX_FRAME_DIGITS or (m and len(m.group(1).lstrip("0")) > MAX_FRAME_DIGITS):
        raise InvalidParameters(f"{safeload.clip(path, 120)}: the frame or person number in the file name has more "
                                f"than {MAX_FRAME_DIGITS} digits")
    return int(groups[-1]), person


def check_frame_span(numbers: np.ndarray, where: str) -> None:
    """Frame numbers may leave gaps, but the clip's span (last - first + 1) is what the timeline
    allocates: at most ``SPAN_PER_FRAME`` × the frames given + ``SPAN_SLACK``."""
    if len(numbers) == 0:
        return
    lo, hi = int(numbers.min()), int(numbers.max())
    limit = SPAN_PER_FRAME * len(numbers) + SPAN_SLACK
    if hi - lo + 1 > limit:
        raise InvalidParameters(f"{where}: frame numbers {lo}..{hi} span {hi - lo + 1} frames for {len(numbers)} "
                                f"given (at most {limit}: {SPAN_PER_FRAME} per frame given + {SPAN_SLACK}); split "
                                "the clip or renumber its frames")


def _read(path: Path) -> dict[str, np.ndarray]:
    files = safeload.npz_members(path, InvalidParameters)
    missing = [k for k in REQUIRED if k not in files]
    if missing:
        raise InvalidParameters(f"{path}: missing {', '.join(missing)} (a SAM 3D Body output has "
                                f"{', '.join(REQUIRED + OPTIONAL)}; this file has {safeload.clip(', '.join(sorted(files)))})")
    # only the arrays used are inflated; the rest of the file (images, features) is never read
    return safeload.read_npz_arrays(path, InvalidParameters, REQUIRED + OPTIONAL + ("frame", "fps"), REQUIRED)


def _people(arrays: dict[str, np.ndarray], path: Path, sizes: dict[str, int], lead: int) -> dict[str, np.ndarray]:
    """Arrays shaped ``lead`` leading axes + (K, n): a missing person axis is added, sizes checked."""
    out = {}
    for key, n in sizes.items():
        if key not in arrays:
            continue
        a = np.asarray(arrays[key])
        if a.dtype.kind not in "fiu":
            raise InvalidParameters(f"{path}: {key} holds {a.dtype} values, not numbers")
        if a.ndim == lead + 1:
            a = a[..., None, :]
        if a.ndim != lead + 2 or a.shape[-1] != n:
            shape = "(n,) or (K, n)" if lead == 0 else "(F, n) or (F, K, n)"
            raise InvalidParameters(f"{path}: {key} has shape {np.shape(arrays[key])}, expected {shape} with n = {n}")
        out[key] = a.astype(storage_dtype(a.dtype))
    k = {a.shape[lead] for a in out.values()}
    if len(k) > 1:
        raise InvalidParameters(f"{path}: the arrays disagree on the number of people "
                                f"({', '.join(f'{key} {a.shape[lead]}' for key, a in out.items())})")
    lead_shape = out["mhr_model_params"].shape[:-1]
    for key, n in sizes.items():   # optional arrays a file does not have: NaN (reported by the caller)
        if key not in out:
            out[key] = np.full(lead_shape + (n,), np.nan, np.float32)
    return out


def storage_dtype(dtype: np.dtype) -> type:
    """How an input array's numbers are held: float32 for floats of 32 bits or fewer (SAM 3D Body writes
    float32; widening them to float64 where they are used gives the same numbers, in half the memory of a
    long clip), float64 for everything else."""
    return np.float32 if dtype.kind == "f" and dtype.itemsize <= 4 else np.float64


def _common_dtype(frames: list[_Frame], key: str) -> type:
    """float32 if every frame's ``key`` is held in float32, else float64 (see :func:`storage_dtype`)."""
    kinds = {fr.people[key].dtype for fr in frames}
    return np.float32 if kinds <= {np.dtype(np.float32)} else np.float64


@dataclass
class _Frame:
    number: int
    label: str
    people: dict[str, np.ndarray]   # key → (K, n)


def _folder_frames(folder: Path, sizes: dict[str, int]) -> list[_Frame]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".npz")
    if not files:
        raise InvalidParameters(f"{folder}: no .npz files (per-frame SAM 3D Body outputs) in the folder")
    named = [(p, *frame_number(p)) for p in files]
    by_frame: dict[int, list[tuple[Path, int | None]]] = {}
    for p, number, person in named:
        by_frame.setdefault(number, []).append((p, person))
    check_frame_span(np.fromiter(by_frame, np.int64, len(by_frame)), str(folder))
    frames = []
    for number in sorted(by_frame):
        entries = by_frame[number]
        persons = [person for _, person in entries]
        if len(entries) > 1 and (None in persons or len(set(persons)) != len(persons)):
            names = ", ".join(p.name for p, _ in entries)
            raise InvalidParameters(f"{folder}: frame {number} appears in several files ({names}); "
                                    "name each frame's file with its own number")
        people: dict[str, list[np.ndarray]] = {}
        ids: list[int] = []
        for p, person in sorted(entries, key=lambda e: -1 if e[1] is None else e[1]):
            arrays = _people(_read(p), p, sizes, 0)
            K = arrays["mhr_model_params"].shape[0]
            for key in sizes:
                people.setdefault(key, []).append(arrays[key])
            ids += [person] * K if person is not None else list(range(len(ids), len(ids) + K))
        label = entries[0][0].name if len(entries) == 1 else f"{entries[0][0].name} …"
        stacked = {key: np.concatenate(v, axis=0) for key, v in people.items()}
        stacked["_ids"] = np.asarray(ids, np.int64)
        frames.append(_Frame(number, label, stacked))
    return frames


def _file_frames(path: Path, sizes: dict[str, int]) -> tuple[list[_Frame], float | None]:
    raw = _read(path)
    arrays = _people(raw, path, sizes, 1)
    for key in sizes:   # the file's own copies are not needed once converted (a long clip's memory)
        raw.pop(key, None)
    F = next(iter(arrays.values())).shape[0]
    bad = [k for k, a in arrays.items() if a.shape[0] != F]
    if bad:
        raise InvalidParameters(f"{path}: {bad[0]} has {arrays[bad[0]].shape[0]} frames, mhr_model_params has {F}")
    numbers = np.arange(F)
    if "frame" in raw:
        numbers = np.asarray(raw["frame"]).reshape(-1)
        if numbers.shape != (F,) or numbers.dtype.kind not in "iuf":
            raise InvalidParameters(f"{path}: frame must be {F} integer frame numbers")
        with np.errstate(invalid="ignore"):
            whole = (np.abs(numbers.astype(np.float64)) < 10.0 ** MAX_FRAME_DIGITS) & (numbers == np.round(numbers))
        if not whole.all():
            bad = int(np.argmin(whole))
            raise InvalidParameters(f"{path}: frame[{bad}] = {safeload.clip(numbers[bad], 40)} is not an integer frame "
                                    f"number below 10^{MAX_FRAME_DIGITS}")
        numbers = numbers.astype(np.int64)
        values, counts = np.unique(numbers, return_counts=True)   # never a bincount over the span
        if len(values) != F:
            raise InvalidParameters(f"{path}: frame numbers repeat (frame {int(values[np.argmax(counts)])})")
    check_frame_span(numbers, str(path))
    fps = None
    if "fps" in raw:
        value = np.asarray(raw["fps"])
        if value.size != 1 or value.dtype.kind not in "fiu":
            raise InvalidParameters(f"{path}: fps must be one number (frames per second), got "
                                    f"{value.size} {value.dtype} value(s)")
        with np.errstate(over="ignore", invalid="ignore"):
            fps = float(value.reshape(-1)[0].astype(np.float64))
        if not fps_ok(fps):
            raise InvalidParameters(f"{path}: fps must be a number in [{MIN_FPS:g}, {MAX_FPS:g}], got {fps:.6g}")
    K = next(iter(arrays.values())).shape[1]
    order = np.argsort(numbers, kind="stable")
    frames = [_Frame(int(numbers[f]), f"{path.name}[{int(f)}]",
                     {**{k: a[f] for k, a in arrays.items()}, "_ids": np.arange(K)}) for f in order]
    return frames, fps


def _track(frames: list[_Frame], start: int, max_jump_m: float) -> list[int | None]:
    """Follow one person: ``start`` in the first frame that has it, then the nearest ``pred_cam_t``."""
    picks: list[int | None] = []
    last: np.ndarray | None = None
    for fr in frames:
        cams = fr.people["pred_cam_t"].astype(np.float64)   # distances as from float64 inputs
        ok = np.all(np.isfinite(cams), axis=1)
        if last is None:
            hit = np.flatnonzero((fr.people["_ids"] == start) & ok)
            pick = int(hit[0]) if len(hit) else None
        else:
            d = np.where(ok, np.linalg.norm(cams - last, axis=1), np.inf)
            pick = int(np.argmin(d)) if len(d) and d.min() <= max_jump_m else None
        if pick is not None:
            last = cams[pick]
        picks.append(pick)
    return picks


def _picks(p: Path, frames: list, person: int | None, track: int | None, max_track_jump_m: float) -> list[int | None]:
    """Which person of each frame is the one (None: not in that frame); see :func:`read_observations`."""
    if person is None and track is None:
        crowded = next((fr for fr in frames if len(fr.people["_ids"]) > 1), None)
        if crowded is not None:
            ids = ", ".join(str(int(i)) for i in crowded.people["_ids"])
            raise InvalidParameters(f"{crowded.label} (frame {crowded.number}) holds {len(crowded.people['_ids'])} "
                                    f"people ({ids}); choose one with --person N or --track N")
        picks: list[int | None] = [0 if len(fr.people["_ids"]) else None for fr in frames]
    elif track is not None:
        picks = _track(frames, track, max_track_jump_m)
        if all(pk is None for pk in picks):
            raise InvalidParameters(f"{p}: person {track} (to track) is in no frame")
    else:
        picks = []
        for fr in frames:
            hit = np.flatnonzero(fr.people["_ids"] == person)
            picks.append(int(hit[0]) if len(hit) else None)
        if all(pk is None for pk in picks):
            raise InvalidParameters(f"{p}: person {person} is in no frame")
    return picks


def read_observations(path: str | Path, num_parameters: int, person: int | None = None,
                      track: int | None = None, max_track_jump_m: float = 0.5) -> Observations:
    """Read per-frame SAM 3D Body outputs (a folder, or one stacked file) for one person.

    ``person``: the person with this number in every frame (a stacked array's index, or the
    ``subjNN`` of per-person files); ``track``: start with that person in the first frame and
    follow it by the nearest root position (``pred_cam_t``) from frame to frame. With neither, a
    clip must show one person.
    """
    p = Path(path)
    if person is not None and track is not None:
        raise InvalidParameters("choose the person with either --person or --track, not both")
    sizes = {"mhr_model_params": num_parameters, "shape_params": 45, "expr_params": 72, "pred_cam_t": 3, "bbox": 4}
    fps = None
    if p.is_dir():
        frames = _folder_frames(p, sizes)
    elif p.is_file():
        if p.suffix.lower() != ".npz":
            raise InvalidParameters(f"{p}: expected a folder of per-frame .npz files or one stacked .npz")
        frames, fps = _file_frames(p, sizes)
    else:
        raise InvalidParameters(f"{p}: no such file or folder")
    picks = _picks(p, frames, person, track, max_track_jump_m)
    N = len(frames)
    pose = np.full((N, num_parameters), np.nan, _common_dtype(frames, "mhr_model_params"))
    ident = np.full((N, 45), np.nan, _common_dtype(frames, "shape_params"))
    expr = np.zeros((N, 72), _common_dtype(frames, "expr_params"))
    cam = np.full((N, 3), np.nan, _common_dtype(frames, "pred_cam_t"))
    valid = np.zeros(N, bool)
    labels = []
    no_expression = []
    for i, (fr, pk) in enumerate(zip(frames, picks)):
        who = "" if person is None and track is None else f" person {person if person is not None else 'tracked'}"
        labels.append(fr.label + who)
        if pk is None:
            warnings.warn(f"{fr.label} (frame {fr.number}): the person is not in this frame; treated as a gap",
                          MhrWarning, stacklevel=2)
            continue
        row = {k: fr.people[k][pk] for k in sizes if k in fr.people}
        if np.all(np.isnan(row["expr_params"])):
            no_expression.append(fr.label)
            row["expr_params"] = np.zeros(72)
        usable = {k: np.isfinite(row[k]) & (np.abs(row[k]) <= LIMITS.get(k, MAX_VALUE))
                  for k in ("mhr_model_params", "shape_params", "expr_params", "pred_cam_t")}
        bad = [(k, int(np.argmin(ok))) for k, ok in usable.items() if not ok.all()]
        if bad:
            k, idx = bad[0]
            what = "is not a finite number" if not np.isfinite(row[k][idx]) else \
                f"= {row[k][idx]:.3g} is outside ±{LIMITS.get(k, MAX_VALUE):g}" + (" m" if k in LIMITS else "")
            warnings.warn(f"{fr.label} (frame {fr.number}): {k}[{idx}] {what}; the frame is treated as a gap",
                          MhrWarning, stacklevel=2)
            continue
        pose[i], ident[i], expr[i], cam[i] = row["mhr_model_params"], row["shape_params"], row["expr_params"], \
            row["pred_cam_t"]
        valid[i] = True
    if no_expression:
        warnings.warn(f"{no_expression[0]}: no expr_params ({len(no_expression)} frame(s)); expressions are zero there",
                      MhrWarning, stacklevel=2)
    return Observations(np.array([fr.number for fr in frames], np.int64), labels, pose, ident, expr, cam, valid,
                        str(p), fps)
