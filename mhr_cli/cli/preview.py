"""``mhr preview``: render the (posed) model to a PNG with the built-in software rasterizer."""
from __future__ import annotations

from pathlib import Path

import click

from mhr_cli.cli.shared import (FiniteFloat, assets_option, correctives_option, lod_option, output_option,
                                params_option)


@click.command("preview")
@params_option()
@output_option("OUT.png")
@assets_option
@lod_option()
@click.option("--frame", type=int, default=0, show_default=True, help="Frame of a sequence to render.")
@click.option("--size", type=(int, int), default=(600, 800), show_default=True, help="Width and height in pixels.")
@click.option("--yaw", type=FiniteFloat(), default=20.0, show_default=True,
              help="Camera angle around the body (degrees).")
@correctives_option()
def preview(params_path: Path | None, output: Path, assets: Path | None, lod: str, frame: int,
            size: tuple[int, int], yaw: float, no_correctives: bool) -> None:
    """Render the model (rest pose, or posed by a parameter file) to a PNG."""
    from mhr_cli.assets import load_model
    from mhr_cli.errors import InvalidOutput, InvalidParameters
    from mhr_cli.outputs import OutputRun, check_outputs
    from mhr_cli.params import load_params
    from mhr_cli.render import fit_camera, render, write_png

    if output.suffix.lower() != ".png":
        raise InvalidOutput(f"{output}: preview writes PNG images (use a .png name)")
    check_outputs([(output, "output")], inputs=[params_path])
    if not (16 <= size[0] <= 8192 and 16 <= size[1] <= 8192):
        raise InvalidOutput(f"--size {size[0]} {size[1]}: width and height must be between 16 and 8192")
    model = load_model(assets, int(lod))
    params = load_params(params_path, model)
    if not 0 <= frame < params.num_frames:
        raise InvalidParameters(f"{params_path}: --frame {frame} is out of range (the file has {params.num_frames} frame(s))")
    p = params.frame(frame)
    posed = model.evaluate(p.identity, p.pose, p.expression, correctives=not no_correctives,
                           source=str(params_path or ""))
    verts = posed.vertices[0]
    image = render(verts, model.faces, size[0], size[1], fit_camera(verts, yaw=yaw, aspect=size[0] / size[1]))
    with OutputRun().guard() as run:
        run.folder_for(output)
        write_png(output, image)
    click.echo(f"wrote {output} ({size[0]}x{size[1]}, LOD{lod}, {model.mesh.num_vertices} vertices)")


COMMANDS = [preview]
