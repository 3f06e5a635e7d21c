"""``mhr sample``: regenerate the embedded default model (sample_assets/)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import click

from mhr_cli.cli.shared import output_option


@click.command("sample")
@output_option("Output folder (default: the package's sample_assets/).", required=False, dir_okay=True,
               file_okay=False)
@click.option("-q", "--quiet", is_flag=True, help="Do not print progress.")
def sample(output: Path | None, quiet: bool) -> None:
    """Regenerate the procedural default model from scratch (the same bytes on every run and machine)."""
    from mhr_cli.assets import default_assets_dir
    from mhr_cli.errors import InvalidOutput
    from mhr_cli.outputs import OutputRun
    from mhr_cli.sample.generate import run_pinned

    out = output or default_assets_dir()
    if out.exists() and not out.is_dir():
        raise InvalidOutput(f"{out}: exists and is not a folder")
    run = OutputRun()
    run.folder_for(out / "x")
    if not os.access(out, os.W_OK):
        run.undo()
        raise InvalidOutput(f"{out}: cannot write (permission denied)")
    code = run_pinned(out, quiet)
    if code:
        if run.created:   # a folder this run made goes again, with whatever the generator wrote
            shutil.rmtree(run.created[0], ignore_errors=True)
        if code in (InvalidOutput.exit_code,):   # the generator said why, in one error: line
            raise click.exceptions.Exit(code)
        raise InvalidOutput(f"{out}: the generator failed (exit {code})")


COMMANDS = [sample]
