"""Validation of the three parameter blocks (identity, pose, expression) as arrays.

A block is given as numbers ``(n,)`` or ``(F, n)``, or by name (a dict, or a list of dicts,
one per frame). Errors name the source, the block and the index. Used by the model's
evaluation and by the parameter-file reader alike.
"""
from __future__ import annotations

import difflib
import math
from typing import Any, Callable

import numpy as np

from mhr_cli.errors import InvalidParameters
from mhr_cli.safeload import clip

BLOCKS = ("identity", "pose", "expression")
MAX_RESULT = 1e30  # evaluated positions (cm): float32 files hold up to 3.4e38
MAX_VALUE = 1e6   # any parameter (cm, radians, log2 scales, shape coefficients): far beyond a body


def as_block(value: Any, block: str, n: int, src: str, names: list[str],
             aliases: dict[str, int] | None = None) -> np.ndarray:
    """A block's value → ``(F, n)`` float64, with errors naming ``src``, the block and the index.

    By-name values may use ``names`` or the ``aliases`` (other names of the same entries).
    """
    where = f"{src}: {block}" if src else block
    if isinstance(value, dict):
        value = [value]
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        arr = _named_frames(value, where, n, names, aliases or {})
    else:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidParameters(f"{where}: expected numbers, got {type(value).__name__}") from None
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != n or arr.shape[0] == 0:
        raise InvalidParameters(f"{where}: shape {tuple(np.shape(value)) if not isinstance(value, np.ndarray) else value.shape}"
                                f" is not ({n},) or (F, {n})")
    bad = ~np.isfinite(arr)
    if bad.any():
        f, i = (int(x) for x in np.argwhere(bad)[0])
        what = "NaN" if math.isnan(arr[f, i]) else "infinite"
        label = f" ({names[i]})" if i < len(names) else ""
        raise InvalidParameters(f"{where}[{f}, {i}]{label} is {what} ({int(bad.sum())} non-finite value(s) in all)")
    big = np.abs(arr) > MAX_VALUE
    if big.any():
        f, i = (int(x) for x in np.argwhere(big)[0])
        label = f" ({names[i]})" if i < len(names) else ""
        raise InvalidParameters(f"{where}[{f}, {i}]{label} = {arr[f, i]:.3g} is outside ±{MAX_VALUE:g} "
                                f"({int(big.sum())} such value(s) in all)")
    return arr


def check_finite_result(name: str, values: np.ndarray, pose: np.ndarray, src: str, parameter_names: list[str],
                        scale_mask: np.ndarray | Callable[[], np.ndarray] | None = None, first: int = 0) -> None:
    """Evaluated ``values`` (F, …) must be finite and within ±``MAX_RESULT`` (float32 files):
    parameters within the caps can still overflow (a skeleton scale of 200 is 2^200); the error
    names the first bad frame (``first`` + its index: ``values`` may be a block of a batch) and its
    largest pose parameter."""
    flat = values.reshape(values.shape[0], -1)
    with np.errstate(invalid="ignore"):
        finite = (np.abs(flat) <= MAX_RESULT).all(axis=1)   # NaN compares False
    if finite.all():
        return
    f = int(np.argmin(finite))
    if callable(scale_mask):   # computed only for the message
        scale_mask = scale_mask()
    row = np.asarray(pose[min(first + f, pose.shape[0] - 1)], np.float64)
    # scales are exponents (2^sc): a large one is the likely cause even when a translation is larger
    what, weight = "pose parameter", np.abs(row)
    if scale_mask is not None and np.abs(row[scale_mask]).max(initial=0) > 10:
        what, weight = "skeleton-scale parameter", np.where(scale_mask, np.abs(row), -1)
    i = int(np.argmax(weight))
    label = f" ({parameter_names[i]} = {row[i]:.3g})" if i < len(parameter_names) else ""
    where = f"{src}: " if src else ""
    span = "all" if first == 0 and len(finite) == pose.shape[0] else f"frames {first}-{first + len(finite) - 1}"
    raise InvalidParameters(f"{where}frame {first + f}: the parameters give non-finite {name} (or beyond ±{MAX_RESULT:g}, "
                            f"what float32 files hold); its largest {what} is [{i}]{label} "
                            f"({int((~finite).sum())} frame(s) in {span})")


def _named_frames(frames: list[dict], where: str, n: int, names: list[str], aliases: dict[str, int]) -> np.ndarray:
    """``[{name: value, …}, …]`` (one dict per frame) → ``(F, n)``, unnamed values zero."""
    out = np.zeros((len(frames), n))
    index = {**aliases, **{nm: i for i, nm in enumerate(names)}}
    for f, frame in enumerate(frames):
        for key, v in frame.items():
            if key not in index:
                # difflib is quadratic in the length: only suggest for names of plausible length
                close = difflib.get_close_matches(str(key), names, n=1) if len(str(key)) <= 64 else []
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise InvalidParameters(f"{where}[{f}]: unknown name '{clip(key, 64)}'{hint}")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InvalidParameters(f"{where}[{f}]['{key}']: expected a number, got {type(v).__name__}")
            out[f, index[key]] = float(v)
    return out


def common_frames(blocks: dict[str, np.ndarray], src: str = "") -> int:
    """The frame count F shared by blocks of 1 or F rows (error naming the block that disagrees)."""
    F = max(b.shape[0] for b in blocks.values())
    for name, b in blocks.items():
        if b.shape[0] not in (1, F):
            where = f"{src}: " if src else ""
            raise InvalidParameters(f"{where}{name} has {b.shape[0]} frames but another block has {F}")
    return F


def broadcast_blocks(sizes: dict[str, int], names: dict[str, list[str]], identity: Any = None, pose: Any = None,
                     expression: Any = None, source: str = "",
                     aliases: dict[str, dict[str, int]] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate the three blocks (missing = zeros) and broadcast them to a common frame count F."""
    given = {"identity": identity, "pose": pose, "expression": expression}
    aliases = aliases or {}
    blocks = {b: (np.zeros((1, sizes[b])) if given[b] is None
                  else as_block(given[b], b, sizes[b], source, names[b], aliases.get(b)))
              for b in BLOCKS}
    F = common_frames(blocks, source)
    return tuple(np.broadcast_to(blocks[b], (F, sizes[b])) for b in BLOCKS)  # type: ignore[return-value]
