"""The ``mhr`` command line: option parsing and reporting only; the work is in the library.

One module per command; each imports the library inside the command, so ``mhr --help``
loads neither numpy nor scipy nor pxr.
"""
from __future__ import annotations

import signal
import sys
import threading
import warnings
from typing import Any

import click

from mhr_cli.cli import eval as eval_cmd
from mhr_cli.cli import animate, convert, export, fit, info, mapping, preview, report, sample
from mhr_cli.cli.shared import CliError
from mhr_cli.constants import __version__
from mhr_cli.errors import Interrupted, MhrError, interrupted_line, one_line, reset_notes, user_facing


class MhrGroup(click.Group):
    """Click group that maps ``MhrError`` to clean one-line messages, shows the library's own
    warnings once each (never other packages' deprecation or resource warnings), and turns
    Ctrl-C into exit 130 and SIGTERM into 143, each with one line."""

    def invoke(self, ctx: click.Context) -> Any:
        shown: set[str] = set()

        def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
            if not user_facing(category, filename):
                return
            text = one_line(str(message))
            if text not in shown:
                shown.add(text)
                click.echo(f"warning: {text}", err=True)

        old = warnings.showwarning
        old_term = _install_sigterm()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                warnings.showwarning = show
                reset_notes()  # asset notes are said once per run
                return super().invoke(ctx)
        except MhrError as e:
            raise CliError(str(e), e.exit_code) from None
        except OSError as e:
            # a write that failed outside the atomic writers (a staging folder on a full disk):
            # one line naming the path, the output-error exit code; anything else stays a bug
            from mhr_cli.files import is_write_error, write_error

            if not is_write_error(e) or not e.filename:
                raise
            err = write_error(e.filename, e)
            raise CliError(str(err), err.exit_code) from None
        except KeyboardInterrupt as e:
            click.echo(interrupted_line(e), err=True)
            raise click.exceptions.Exit(130) from None
        except Interrupted as e:
            click.echo(interrupted_line(e), err=True)
            raise click.exceptions.Exit(e.exit_code) from None
        finally:
            warnings.showwarning = old
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)


def _terminate(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise Interrupted(signum)


def _install_sigterm() -> Any:
    """SIGTERM → :class:`Interrupted` (unwinds like Ctrl-C); the previous handler, or None off the
    main thread (tests invoke the CLI from threads)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _terminate)


@click.group(cls=MhrGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(version=__version__, prog_name="mhr",
                      message="%(prog)s (mhr-cli) %(version)s")
def main() -> None:
    """MHR (Momentum Human Rig) assets: evaluate the model and export meshes, glTF, USD and BVH; animate video."""


for _module in (info, eval_cmd, export, animate, preview, fit, convert, mapping, sample, report):
    for _command in _module.COMMANDS:
        main.add_command(_command)


def run() -> None:
    """Console entry point."""
    main(prog_name="mhr")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run())
