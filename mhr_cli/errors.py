"""The library's error family. Every user-facing failure is an ``MhrError``.

The CLI maps each class to an exit code and prints only the message, so the
message must name the file, the field and (where there is one) the index.
"""
from __future__ import annotations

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


_noted: set[str] = set()


def note_once(message: str) -> None:
    """Warn (``MhrWarning``) about an asset the first time only: a batch loads each LOD once per job."""
    if message not in _noted:
        _noted.add(message)
        warnings.warn(message, MhrWarning, stacklevel=3)


def reset_notes() -> None:
    """Forget which notes were given, so the next load says them again (one CLI run = once)."""
    _noted.clear()
