"""``mhr eval``: evaluate parameters and write posed vertices, world joints and rotations."""
from __future__ import annotations

from pathlib import Path

import click

from mhr_cli.cli.shared import (assets_option, clamp_option, correctives_option, lod_option, output_option,
                                params_option)


@click.command("eval")
@params_option()
@assets_option
@lod_option()
@correctives_option()
@clamp_option()
@output_option("OUT.npz or OUT.json: vertices, joints, joint_rotations, faces (float32, cm).")
def eval_cmd(params_path: Path | None, assets: Path | None, lod: str, no_correctives: bool, clamp: bool,
             output: Path) -> None:
    """Evaluate the model: posed vertices, world joint positions and rotations."""
    from mhr_cli.assets import load_model
    from mhr_cli.files import write_result
    from mhr_cli.outputs import PARAM_SUFFIXES, OutputRun, check_output
    from mhr_cli.params import load_params

    check_output(output, "output", PARAM_SUFFIXES, inputs=(params_path,))
    model = load_model(assets, int(lod))
    params = load_params(params_path, model, clamp=clamp)
    posed = model.evaluate(params.identity, params.pose, params.expression, correctives=not no_correctives,
                           source=str(params_path or ""))
    arrays = posed.arrays(model.faces)
    with OutputRun().guard() as run:
        run.folder_for(output)
        write_result(output, arrays, {**{k: v.tolist() for k, v in arrays.items()}, "units": "cm"})
    applied = not no_correctives and model.correctives is not None
    click.echo(f"wrote {output}: {posed.vertices.shape[0]} frame(s), {posed.vertices.shape[1]} vertices, "
               f"{posed.joints.shape[1]} joints (LOD{lod}{', correctives' if applied else ''})")


COMMANDS = [eval_cmd]
