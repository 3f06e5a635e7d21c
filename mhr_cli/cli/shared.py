"""What the commands share, defined once: ``--assets``, ``--lod``, ``--params``, ``-o``, the error type."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

import click

from mhr_cli.constants import DEFAULT_LOD, EULER_ORDERS, LENGTH_UNITS, LODS

LOD_CHOICES = [str(n) for n in LODS]
MAX_NAME_BYTES = 255   # a file name's limit on every common file system (mhr_cli.outputs says the same)


class SafePath(click.Path):
    """``click.Path`` that refuses, as a usage error, what no file system can hold: a NUL byte or a
    path component over 255 bytes (the OS would raise ``File name too long`` later, mid-work)."""

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        text = value if isinstance(value, str) else str(value)
        if "\x00" in text:
            self.fail("the path contains a NUL byte", param, ctx)
        for part in text.split("/"):
            n = len(part.encode("utf-8", "surrogateescape"))
            if n > MAX_NAME_BYTES:
                shown = part[:32] + "…"
                self.fail(f"the name '{shown}' is {n} bytes long, over the file system's {MAX_NAME_BYTES}", param,
                          ctx)
        return super().convert(value, param, ctx)


class FiniteFloat(click.FloatRange):
    """``click.FloatRange`` that also refuses NaN (which compares false with every bound) and ±inf."""

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        v = super().convert(value, param, ctx)
        if v != v or v in (float("inf"), float("-inf")):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return v


#: a frame rate: 0.001 to 1000 frames per second, as everywhere the tool reads one (mhr_cli.constants)
FPS = FiniteFloat(min=0.001, max=1000)


def assets_option(f: Callable) -> Callable:
    """``--assets DIR`` (or ``MHR_ASSETS``): an MHR assets folder; default: the embedded model."""
    return click.option("--assets", type=SafePath(file_okay=False, path_type=Path), default=None,
                        envvar="MHR_ASSETS", show_envvar=True,
                        help="MHR assets folder (lod{N}.fbx, *.model, correctives). Default: the embedded model.")(f)


def lod_option(default: str | None = str(DEFAULT_LOD), allow_all: bool = False,
               help: str | None = None) -> Callable:  # noqa: A002 (click's name)
    """``--lod N`` (``all`` where a command takes every LOD of the folder)."""
    choices = LOD_CHOICES + (["all"] if allow_all else [])
    text = help or ("Level of detail" + (" ('all': every LOD in the assets folder)." if allow_all else "."))
    return click.option("--lod", type=click.Choice(choices), default=default, show_default=default is not None,
                        help=text)


def params_option(help: str = "Parameter file (.json/.npz, or a SAM 3D Body .npz). "  # noqa: A002
                  "Default: the neutral rest pose.", dir_okay: bool = False, required: bool = False) -> Callable:
    """``--params FILE`` (a folder or manifest too where ``dir_okay``)."""
    return click.option("--params", "params_path", type=SafePath(dir_okay=dir_okay, path_type=Path),
                        default=None, required=required, help=help)


def report_option(help: str = "Write a JSON report of the batch (jobs, outputs, SHA-256, errors, timings).",  # noqa: A002
                  ) -> Callable:
    """``--report FILE``."""
    return click.option("--report", type=SafePath(dir_okay=False, path_type=Path), default=None, help=help)


def fps_option(help: str) -> Callable:  # noqa: A002
    """``--fps RATE`` (frames per second, 0.001 to 1000)."""
    return click.option("--fps", type=FPS, default=None, help=help)


def format_option(help: str) -> Callable:  # noqa: A002
    """``--format NAME``: a format of the registry by name (default: from the output's extension)."""
    return click.option("--format", "fmt", default=None, help=help)


def correctives_option(help: str = "Skip the pose correctives.") -> Callable:  # noqa: A002
    """``--no-correctives``."""
    return click.option("--no-correctives", is_flag=True, help=help)


def clamp_option(help: str = "Clamp pose values to the model's [Limits].") -> Callable:  # noqa: A002
    """``--clamp``."""
    return click.option("--clamp", is_flag=True, help=help)


def bake_options(identity: str, correctives: str) -> Callable:
    """``--bake-identity`` and ``--bake-correctives`` of the rigged formats."""
    def add(f: Callable) -> Callable:
        f = click.option("--bake-correctives", is_flag=True, help=correctives)(f)
        return click.option("--bake-identity", is_flag=True, help=identity)(f)
    return add


def output_option(help: str, required: bool = True, dir_okay: bool = False,  # noqa: A002
                  file_okay: bool = True) -> Callable:
    """``-o/--output PATH``."""
    return click.option("-o", "--output", type=SafePath(dir_okay=dir_okay, file_okay=file_okay, path_type=Path),
                        required=required, default=None, help=help)


# The choices of mhr_cli.retarget, spelled here so ``--help`` loads no numpy (tests/test_retarget.py
# checks they agree); units and rotation orders are the project's constants.
SKELETON_CHOICES = ("mhr", "mixamo", "unity", "smpl")
REST_CHOICES = ("model", "tpose")
UNIT_CHOICES = LENGTH_UNITS
ORDER_CHOICES = EULER_ORDERS


def skeleton_options(f: Callable) -> Callable:
    """``--skeleton``, ``--rest`` (rigged formats), ``--units`` (FBX, USD, BVH), ``--rotation-order`` (BVH)."""
    f = click.option("--rotation-order", type=click.Choice(ORDER_CHOICES), default=None,
                     help="BVH: Euler order of the rotation channels. [default: ZXY]")(f)
    f = click.option("--units", type=click.Choice(UNIT_CHOICES), default=None,
                     help="Length unit of FBX, USD and BVH (glTF is always metres); Blender reads FBX best in m "
                          "(docs/clients.md). [default: cm]")(f)
    f = click.option("--rest", type=click.Choice(REST_CHOICES), default=None,
                     help="The skeleton's rest: MHR's own, or a T-pose (arms horizontal); world motion unchanged. "
                          "[default: model]")(f)
    return click.option("--skeleton", type=click.Choice(SKELETON_CHOICES), default=None,
                        help="Joint names and hierarchy: MHR's, or Mixamo, Unity Humanoid, SMPL (24 joints), the "
                             "other joints folded into them. [default: mhr]")(f)


def single_identity_option(paired: bool = False) -> Callable:
    """``--single-identity`` (``paired``: ``--single-identity/--per-frame-identity``, None when not given)."""
    text = ("Share MHR identity and skeleton scale across frames (default: when the motion's betas are shared)."
            if paired else "Share identity and skeleton scale across all frames.")
    flags = "--single-identity/--per-frame-identity" if paired else "--single-identity"
    return click.option(flags, is_flag=True, default=None if paired else False, help=text)


def fit_options(f: Callable) -> Callable:
    """``--robust`` and ``--no-correctives`` of the fitting commands."""
    f = correctives_option("Fit without the model's pose correctives (faster; they are included by default).")(f)
    return click.option("--robust", type=click.Choice(["gm", "huber", "none"]), default="gm", show_default=True,
                        help="Robust loss on vertex distances (Geman-McClure, Huber, plain least squares).")(f)


class CliError(click.ClickException):
    """A library error shown as one line, with the error class's exit code."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.exit_code = code

    def show(self, file: Any = None) -> None:
        from mhr_cli.errors import one_line

        click.echo(f"error: {one_line(self.format_message())}", err=True)


def progress_bar(total: int, label: str) -> tuple[Any, Callable[[int], None]]:
    """A progress bar on stderr over ``total`` frames, and the callback that advances it by one.

    Without a terminal (logs, CI) a line per quarter instead: ``fitting: 5/20 frames``."""
    if sys.stderr.isatty():
        bar = click.progressbar(length=total, label=label, file=sys.stderr, show_pos=True)
        return bar, (lambda _f: bar.update(1))
    lines = _StageLines(total, label)
    return lines, lines


class _StageLines:
    """The non-terminal progress: one line when the step starts, then at each quarter."""

    def __init__(self, total: int, label: str):
        self.total, self.label, self.done, self.said = max(1, int(total)), label, 0, -1

    def __enter__(self) -> "_StageLines":
        self._say()
        return self

    def __exit__(self, *exc: Any) -> None:
        return None

    def __call__(self, _frame: Any = None) -> None:
        self.done += 1
        self._say()

    def _say(self) -> None:
        quarter = 4 * self.done // self.total
        if quarter != self.said and (self.done == 0 or self.total > 1 or self.done == self.total):
            self.said = quarter
            click.echo(f"{self.label}: {self.done}/{self.total} frame(s)", err=True)


def fit_summary(errors_mm: Any, seconds: float, what: str = "vertex error") -> str:
    """One line about a fit: frames, speed, mean/median/worst error."""
    import numpy as np

    e = np.asarray(errors_mm, np.float64)
    return (f"{len(e)} frame(s) in {seconds:.2f} s ({len(e) / max(seconds, 1e-9):.1f} frames/s); {what} "
            f"mean {e.mean():.2f} mm, median {np.median(e):.2f} mm, worst frame {e.max():.2f} mm "
            f"(frame {int(e.argmax())})")


def scheduler_option(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """``--scheduler`` (or ``$MHR_SCHEDULER``) checked as it is parsed: a malformed address, or a
    malformed ``$MHR_SCHEDULER_TIMEOUT`` with one, is a usage error (one line, exit 2) before any
    work; the canonical address otherwise."""
    if value is None:
        return None
    from mhr_cli.distributed.address import check_scheduler

    source = ctx.get_parameter_source(param.name or "scheduler")
    name = "$MHR_SCHEDULER" if source is click.core.ParameterSource.ENVIRONMENT else "--scheduler"
    try:
        return check_scheduler(value, name)[0]
    except ValueError as e:
        raise CliError(str(e), 2) from None
