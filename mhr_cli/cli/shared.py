"""What the commands share, defined once: ``--assets``, ``--lod``, ``--params``, ``-o``, the error type."""
from __future__ import annotations

import sys
import threading
import time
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


PROGRESS_INTERVAL = 10.0  # seconds: the longest a log (stderr not a terminal) stays silent while work runs
PROGRESS_VARIABLE = "MHR_PROGRESS_INTERVAL"


def progress_interval() -> float:
    """Seconds between progress lines in a log: ``$MHR_PROGRESS_INTERVAL`` (a number > 0), else 10."""
    import math
    import os

    try:
        seconds = float(os.environ.get(PROGRESS_VARIABLE, PROGRESS_INTERVAL))
    except ValueError:
        return PROGRESS_INTERVAL
    return seconds if math.isfinite(seconds) and seconds > 0 else PROGRESS_INTERVAL


def duration(seconds: float) -> str:
    """``42 s``, ``3 min 20 s``, ``1 h 05 min``."""
    s = max(0, int(round(seconds)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Eta:
    """Time left from the measured progress: the run's own rate (elapsed / steps done) × steps left.

    The whole run's average (not the last few steps, as click's bar does), so a slow first step
    (a model load, keyframes) or a run of quick ones does not swing it by an order of magnitude."""

    def __init__(self, total: int, clock: Callable[[], float] = time.monotonic):
        self.total, self.clock, self.done = max(1, int(total)), clock, 0
        self.t0 = clock()

    def advance(self, n: int = 1) -> None:
        self.done = min(self.total, self.done + n)

    def elapsed(self) -> float:
        return self.clock() - self.t0

    def left(self) -> float | None:
        """Seconds left, or None before the first step is done."""
        if self.done <= 0:
            return None
        return self.elapsed() / self.done * (self.total - self.done)

    def text(self) -> str:
        left = self.left()
        if self.done >= self.total:
            return f"{duration(self.elapsed())} elapsed"
        return f"{duration(self.elapsed())} elapsed, " + ("time left unknown" if left is None
                                                          else f"about {duration(left)} left")


def progress_bar(total: int, label: str, unit: str = "frame(s)", quarters: bool = True,
                 interval: float | None = None, clock: Callable[[], float] = time.monotonic,
                 tty: bool | None = None) -> tuple[Any, Callable[[Any], None]]:
    """Progress on stderr over ``total`` steps (frames, jobs), and the callback that advances it by one.

    On a terminal a bar with the time left from :class:`Eta`. Without one (logs, CI) lines
    ``fitting: 5/20 frame(s), 12 s elapsed, about 36 s left``: at the start and each quarter
    (``quarters``), and whenever nothing was printed for ``interval`` seconds (default
    :data:`PROGRESS_INTERVAL`), also while one long step runs."""
    if sys.stderr.isatty() if tty is None else tty:
        eta = Eta(total, clock)
        bar = click.progressbar(length=max(1, int(total)), label=label, file=sys.stderr, show_pos=True,
                                show_eta=False, item_show_func=lambda text: text)

        def tick(_f: Any = None) -> None:
            eta.advance(1)
            bar.update(1, eta.text())

        return bar, tick
    lines = ProgressLines(total, label, unit, quarters, interval, clock)
    return lines, lines


class ProgressLines:
    """The non-terminal progress (see :func:`progress_bar`): a context manager whose call advances it
    by one; :meth:`heard` tells it something else was printed (a job's own line)."""

    def __init__(self, total: int, label: str, unit: str = "frame(s)", quarters: bool = True,
                 interval: float | None = None, clock: Callable[[], float] = time.monotonic):
        self.total, self.label, self.unit, self.quarters = max(1, int(total)), label, unit, quarters
        self.interval, self.clock = float(progress_interval() if interval is None else interval), clock
        self.eta = Eta(self.total, clock)
        self.said, self.last = -1, clock()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> "ProgressLines":
        if self.quarters:
            self._say(force=True)
        self._thread = threading.Thread(target=self._heartbeat, name="mhr-progress", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        return None

    def __call__(self, _frame: Any = None) -> None:
        with self._lock:
            self.eta.advance(1)
        self._say()

    def heard(self) -> None:
        with self._lock:
            self.last = self.clock()

    def _heartbeat(self) -> None:
        """A line when nothing was printed for ``interval`` seconds (a long step between ticks)."""
        while not self._stop.wait(max(0.01, min(self.interval, 1.0) / 4)):
            self._say(quiet_only=True)

    def _say(self, force: bool = False, quiet_only: bool = False) -> None:
        with self._lock:
            now = self.clock()
            done = self.eta.done
            quarter = 4 * done // self.total
            due = now - self.last >= self.interval
            new_quarter = self.quarters and quarter != self.said and (self.total > 1 or done == self.total)
            if not (force or due or (new_quarter and not quiet_only)):
                return
            if new_quarter or force:
                self.said = quarter
            self.last = now
            text = f"{self.label}: {done}/{self.total} {self.unit}, {self.eta.text()}"
        click.echo(text, err=True)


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
