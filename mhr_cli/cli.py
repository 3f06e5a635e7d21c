"""The ``mhr`` command line: option parsing and reporting only; the work is in the library."""
from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

import click

from mhr_cli.errors import InvalidOutput, MhrError


class CliError(click.ClickException):
    """A library error shown as one line, with the error class's exit code."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.exit_code = code

    def show(self, file: Any = None) -> None:
        click.echo(f"error: {self.format_message()}", err=True)


class MhrGroup(click.Group):
    """Click group that maps ``MhrError`` to clean messages and shows library warnings once."""

    def invoke(self, ctx: click.Context) -> Any:
        from mhr_cli.model import reset_notes

        reset_notes()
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
                return super().invoke(ctx)
        except MhrError as e:
            raise CliError(str(e), e.exit_code) from None
        finally:
            warnings.showwarning = old


def assets_option(f):  # noqa: ANN001, ANN201
    return click.option("--assets", type=click.Path(file_okay=False, path_type=Path), default=None,
                        envvar="MHR_ASSETS", show_envvar=True,
                        help="MHR assets folder (lod{N}.fbx, *.model, correctives). Default: the embedded model.")(f)


def lod_option(default: str = "1", allow_all: bool = False):  # noqa: ANN201
    choices = [str(i) for i in range(7)] + (["all"] if allow_all else [])
    return click.option("--lod", type=click.Choice(choices), default=default, show_default=True,
                        help="Level of detail" + (" ('all': every LOD in the assets folder)." if allow_all else "."))


@click.group(cls=MhrGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mhr")
def main() -> None:
    """MHR (Momentum Human Rig) assets: evaluate the model and export meshes, glTF and USD."""


def _output_suffix(path: Path, allowed: tuple[str, ...]) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise InvalidOutput(f"{path}: unsupported output type '{path.suffix}' (use {', '.join(allowed)})")
    if not path.parent.exists() and str(path.parent):
        raise InvalidOutput(f"{path}: output folder '{path.parent}' does not exist")
    return suffix


@main.command()
@assets_option
@lod_option(default="all", allow_all=True)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def info(assets: Path | None, lod: str, as_json: bool) -> None:
    """Summarise a model: LODs, skeleton, parameters, blendshapes, correctives, sources."""
    from mhr_cli.summary import model_summary, format_summary

    summary = model_summary(assets, None if lod == "all" else int(lod))
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
    else:
        click.echo(format_summary(summary))


@main.command("eval")
@click.option("--params", "params_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Parameter file (.json/.npz, or a SAM 3D Body .npz). Default: the neutral rest pose.")
@assets_option
@lod_option()
@click.option("--no-correctives", is_flag=True, help="Skip the pose correctives.")
@click.option("--clamp", is_flag=True, help="Clamp pose values to the model's [Limits].")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="OUT.npz or OUT.json: vertices, joints, joint_rotations, faces (float32, cm).")
def eval_cmd(params_path: Path | None, assets: Path | None, lod: str, no_correctives: bool, clamp: bool,
             output: Path) -> None:
    """Evaluate the model: posed vertices, world joint positions and rotations."""
    from mhr_cli.evaluate import evaluate_to_file

    suffix = _output_suffix(output, (".npz", ".json"))
    info = evaluate_to_file(params_path, output, assets=assets, lod=int(lod),
                            correctives=not no_correctives, clamp=clamp, fmt=suffix[1:])
    click.echo(f"wrote {output}: {info['frames']} frame(s), {info['vertices']} vertices, "
               f"{info['joints']} joints (LOD{lod}{', correctives' if info['correctives'] else ''})")


# Commands that live in their own modules, each exposing ``COMMANDS`` (a list of click
# commands). They must import heavy libraries (pxr, trimesh, scipy) inside the commands
# so that ``mhr --help`` stays fast.
COMMAND_MODULES = (
    "mhr_cli.export_cli",   # mhr export
    "mhr_cli.preview_cli",  # mhr preview
    "mhr_cli.sample_cli",   # mhr sample (regenerate the embedded default model)
    "mhr_cli.smpl_cli",     # mhr fit, mhr convert, mhr mapping
)


def _register_commands() -> None:
    import importlib

    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue  # that part of the tool is not installed in this build
            raise
        for cmd in module.COMMANDS:
            main.add_command(cmd)


_register_commands()


def run() -> None:
    """Console entry point."""
    main(prog_name="mhr")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run())
