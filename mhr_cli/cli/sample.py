"""``mhr sample``: regenerate the embedded default model (sample_assets/)."""
from __future__ import annotations

from pathlib import Path

import click


@click.command("sample")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: the package's sample_assets/).")
@click.option("-q", "--quiet", is_flag=True, help="Do not print progress.")
def sample(output: Path | None, quiet: bool) -> None:
    """Regenerate the procedural default model from scratch (deterministic; a few minutes)."""
    from mhr_cli.assets import default_assets_dir
    from mhr_cli.errors import InvalidOutput
    from mhr_cli.sample.generate import main

    out = output or default_assets_dir()
    if out.exists() and not out.is_dir():
        raise InvalidOutput(f"{out}: exists and is not a folder")
    try:
        main(out, log=(lambda s: None) if quiet else click.echo)
    except PermissionError as e:
        raise InvalidOutput(f"{out}: cannot write ({e.strerror})") from None


COMMANDS = [sample]
