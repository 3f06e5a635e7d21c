"""``mhr fit``: fit MHR parameters to target meshes in MHR topology."""
from __future__ import annotations

import time
from pathlib import Path
import click

from mhr_cli.cli.batch import batch_options, batch_setup, fit_description, run_batch
from mhr_cli.cli.shared import (FPS, SafePath, assets_option, check_batch_paths, fit_options, fit_summary, lod_option,
                               output_option, progress_bar)


@click.command("fit")
@click.option("--vertices", "vertices", type=SafePath(path_type=Path), required=True,
              help="Target vertices in MHR topology at --lod: .npy (F,V,3)|(V,3) or .npz key 'vertices'; cm, "
                   "model frame. A folder: every .npy/.npz in it is a job (-o is then a folder).")
@assets_option
@lod_option()
@click.option("--single-identity", is_flag=True, help="Share identity and skeleton scale across all frames.")
@click.option("--weights", "weights", type=SafePath(dir_okay=False, path_type=Path), default=None,
              help="Per-vertex weights/mask (V,) as .npy or .npz (key --weights-key).")
@click.option("--weights-key", default="weights", show_default=True, help="Array name inside a --weights .npz.")
@fit_options
@click.option("--fps", type=FPS, default=None, help="Frame rate written to the output (0 < fps ≤ 1000).")
@click.option("--chunk", type=click.IntRange(min=1), default=None, metavar="FRAMES",
              help="Split long sequences into jobs of this many frames (stitched into one output).")
@click.option("--overlap", type=click.IntRange(min=0), default=8, show_default=True, metavar="FRAMES",
              help="Lead-in frames fitted before each chunk (warm start), then discarded.")
@click.option("--report", type=SafePath(dir_okay=False, path_type=Path), default=None,
              help="Write a JSON report of the batch (jobs, outputs, SHA-256, errors, timings).")
@batch_options
@output_option("OUT.npz or OUT.json: identity, pose, expression (+ vertex_error_mm per frame); a folder for a "
               "folder of targets.", dir_okay=True)
def fit_cmd(vertices: Path, assets: Path | None, lod: str, single_identity: bool, weights: Path | None,
            weights_key: str, robust: str, no_correctives: bool, fps: float | None, chunk: int | None, overlap: int,
            report: Path | None, jobs: int, scheduler: str | None, shard: str | None, resume: bool,
            journal: Path | None, output: Path) -> None:
    """Fit MHR parameters to target meshes (Levenberg-Marquardt, analytic Jacobians).

    \b
    A folder of targets, --chunk, --jobs, --scheduler, --shard, --resume or --report make it a
    batch (one job per file or chunk; see docs/scale.md).
    """
    if vertices.is_dir() or chunk or jobs > 1 or scheduler or shard or resume or report or journal:
        from mhr_cli.distributed.fitjobs import FitSpec, plan_fit
        from mhr_cli.export import check_report_path
        from mhr_cli.outputs import check_output_folder

        check_report_path(report)
        if vertices.is_dir():
            check_output_folder(output, f"--vertices {vertices} is a folder", (".npz", ".json", ".npy"))
        setup = batch_setup(jobs, scheduler, shard, resume, journal, report)
        spec = FitSpec(vertices, output, assets, int(lod), robust, not no_correctives, single_identity, weights,
                       weights_key, fps)
        planned = plan_fit(vertices, output, spec, chunk, overlap)
        check_batch_paths(planned, report, setup.journal_path)
        run_batch("fit", planned, setup, fit_description)
        return
    from mhr_cli.assets import load_model
    from mhr_cli.files import check_output
    from mhr_cli.outputs import OutputRun
    from mhr_cli.fit import FitOptions, Fitter, load_targets, load_weights
    from mhr_cli.params import Params, write_params
    from mhr_cli.smpl.convert import lod1_to_model_map

    check_output(output, inputs=(vertices, weights))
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
    with OutputRun().guard() as run:
        run.folder_for(output)
        write_params(output, Params(res.identity, res.pose, res.expression, fps), model,
                     {"vertex_error_mm": res.vertex_error_mm, "vertex_error_max_mm": res.vertex_error_max_mm},
                     {"lod": model.lod, "single_identity": single_identity, "robust": robust,
                      "correctives": res.correctives})
    click.echo(f"wrote {output}: " + fit_summary(res.vertex_error_mm, dt))


COMMANDS = [fit_cmd]
