"""The ``mhr`` command line: option parsing and reporting only; the work is in the library.

One module per command; each imports the library inside the command, so ``mhr --help``
loads neither numpy nor scipy nor pxr.
"""
from __future__ import annotations

import sys
import warnings
from typing import Any

import click

from mhr_cli.cli import eval as eval_cmd
from mhr_cli.cli import animate, convert, export, fit, info, mapping, preview, report, sample
from mhr_cli.cli.shared import CliError
from mhr_cli.errors import MhrError, reset_notes


class MhrGroup(click.Group):
    """Click group that maps ``MhrError`` to clean messages and shows library warnings once."""

    def invoke(self, ctx: click.Context) -> Any:
        shown: set[str] = set()

        def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
            text = str(message)
            if text not in shown:
                shown.add(text)
                click.echo(f"warning: {text}", err=True)

        old = warnings.showwarning
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                warnings.showwarning = show
                reset_notes()  # asset notes are said once per run
                return super().invoke(ctx)
        except MhrError as e:
            raise CliError(str(e), e.exit_code) from None
        finally:
            warnings.showwarning = old


@click.group(cls=MhrGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mhr")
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
