"""``mhr fit``: fit MHR parameters to target meshes in MHR topology."""
from __future__ import annotations

import time
from pathlib import Path
import click

from mhr_cli.cli.shared import assets_option, fit_options, fit_summary, lod_option, output_option, progress_bar


@click.command("fit")
@click.option("--vertices", "vertices", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Target vertices in MHR topology at --lod: .npy (F,V,3)|(V,3) or .npz key 'vertices'; cm, model frame.")
@assets_option
@lod_option()
@click.option("--single-identity", is_flag=True, help="Share identity and skeleton scale across all frames.")
@click.option("--weights", "weights", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Per-vertex weights/mask (V,) as .npy or .npz (key --weights-key).")
@click.option("--weights-key", default="weights", show_default=True, help="Array name inside a --weights .npz.")
@fit_options
@click.option("--fps", type=float, default=None, help="Frame rate written to the output.")
@output_option("OUT.npz or OUT.json: identity, pose, expression (+ vertex_error_mm per frame).")
def fit_cmd(vertices: Path, assets: Path | None, lod: str, single_identity: bool, weights: Path | None,
            weights_key: str, robust: str, no_correctives: bool, fps: float | None, output: Path) -> None:
    """Fit MHR parameters to target meshes (Levenberg-Marquardt, analytic Jacobians)."""
    from mhr_cli.assets import load_model
    from mhr_cli.files import check_output
    from mhr_cli.fit import FitOptions, Fitter, load_targets, load_weights
    from mhr_cli.params import Params, write_params
    from mhr_cli.smpl.convert import lod1_to_model_map

    check_output(output)
    model = load_model(assets, int(lod))
    targets = load_targets(vertices, model.mesh.num_vertices, model.lod)
    w = None
    if weights is not None:
        w = load_weights(weights, model.mesh.num_vertices, weights_key, lod1_to_model_map(model))
    fitter = Fitter(model, FitOptions(robust=robust, correctives=not no_correctives), w)
    t0 = time.perf_counter()
    bar, tick = progress_bar(len(targets), "fitting")
    with bar:
        res = fitter.fit_sequence(targets, single_identity=single_identity, progress=tick)
    dt = time.perf_counter() - t0
    write_params(output, Params(res.identity, res.pose, res.expression, fps), model,
                 {"vertex_error_mm": res.vertex_error_mm, "vertex_error_max_mm": res.vertex_error_max_mm},
                 {"lod": model.lod, "single_identity": single_identity, "robust": robust,
                  "correctives": res.correctives})
    click.echo(f"wrote {output}: " + fit_summary(res.vertex_error_mm, dt))


COMMANDS = [fit_cmd]
