"""The library's error family. Every user-facing failure is an ``MhrError``.

The CLI maps each class to an exit code and prints only the message, so the
message must name the file, the field and (where there is one) the index.
"""
from __future__ import annotations

import os
import warnings


class MhrError(Exception):
    """Base class of every error the library raises on bad input."""

    exit_code = 1


class InvalidAsset(MhrError):
    """An asset file (FBX, .model, corrective npz, mapping) is missing or malformed."""

    exit_code = 3


class InvalidParameters(MhrError):
    """A parameter file or parameter array has the wrong shape, names or values."""

    exit_code = 4


class InvalidOutput(MhrError):
    """An output path or format cannot be written (bad folder, unsupported combination)."""

    exit_code = 5


class FitError(MhrError):
    """A fitting or conversion input is inconsistent with the model."""

    exit_code = 6


class MhrWarning(UserWarning):
    """A non-fatal issue with inputs or assets (the CLI shows each one once)."""


def user_facing(category: type[Warning], filename: str = "") -> bool:
    """Whether a warning is for the user: the library's own (``MhrWarning``, or a ``UserWarning``
    raised from this package), not another package's deprecation, resource or numeric warnings."""
    if issubclass(category, MhrWarning):
        return True
    if not issubclass(category, UserWarning):
        return False
    import sys

    where = os.path.abspath(filename or "")
    roots = [os.path.dirname(os.path.abspath(__file__))]
    formats = sys.modules.get("mhr_cli.formats")
    roots += list(getattr(formats, "__path__", []))  # formats/ sits beside mhr_cli/ in a checkout
    return any(where.startswith(os.path.join(os.path.abspath(r), "")) for r in roots)


_noted: set[str] = set()


def note_once(message: str) -> None:
    """Warn (``MhrWarning``) about an asset the first time only: a batch loads each LOD once per job."""
    if message not in _noted:
        _noted.add(message)
        warnings.warn(message, MhrWarning, stacklevel=3)


def reset_notes() -> None:
    """Forget which notes were given, so the next load says them again (one CLI run = once)."""
    _noted.clear()


class UsageError(MhrError):
    """A required option is missing or options contradict each other (click's usage exit code)."""

    exit_code = 2


class Interrupted(BaseException):
    """SIGTERM (or another terminating signal) during a command: unwinds like Ctrl-C, so every
    ``finally`` removes what the run left half-done; the CLI exits ``128 + signum``."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.exit_code = 128 + signum


def note_batch_progress(error: BaseException, finished: int, total: int) -> None:
    """Remember on an interrupt (``KeyboardInterrupt`` or :class:`Interrupted`) how far its batch got."""
    error.mhr_batch = (finished, total)  # type: ignore[attr-defined]


def interrupted_line(error: BaseException) -> str:
    """The one line the CLI prints for an interrupt: the signal, and for a batch how many of its
    jobs finished (their files stay) and that nothing else was written."""
    signum = getattr(error, "exit_code", 130) - 128
    name = {2: "SIGINT", 15: "SIGTERM", 1: "SIGHUP"}.get(signum, f"signal {signum}")
    batch = getattr(error, "mhr_batch", None)
    if batch is None or batch[1] <= 1:   # one file: it was not written
        return f"error: interrupted ({name}); nothing left behind"
    done, total = batch
    kept = "their files kept; " if done else ""
    return f"error: interrupted ({name}): {done} of {total} jobs finished, {kept}nothing else written"


MAX_MESSAGE = 300


def one_line(text: str, limit: int = MAX_MESSAGE) -> str:
    """A message fit for one terminal line: control characters and lone surrogates escaped,
    newlines joined with "; ", at most ``limit`` characters (the middle elided)."""
    parts = [p.strip() for p in str(text).splitlines() if p.strip()]
    text = "; ".join(parts)
    out = []
    for ch in text:
        code = ord(ch)
        if 0xD800 <= code <= 0xDFFF or code < 0x20 or 0x7F <= code < 0xA0 or not ch.isprintable() and ch != " ":
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(ch)
    text = "".join(out)
    if len(text) > limit:
        keep = limit - 5
        text = text[: keep * 2 // 3] + " … " + text[-(keep - keep * 2 // 3):]
    return text


def short_value(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for echoing user input in a message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"
