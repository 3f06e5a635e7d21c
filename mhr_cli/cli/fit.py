"""``mhr fit``: fit MHR parameters to target meshes in MHR topology."""
from __future__ import annotations

from pathlib import Path

import click

from mhr_cli.cli.batch import batch_options, batch_setup, fit_description, run_batch
from mhr_cli.cli.shared import (SafePath, assets_option, fit_options, fps_option, lod_option, output_option,
                                report_option, single_identity_option)


@click.command("fit")
@click.option("--vertices", "vertices", type=SafePath(path_type=Path), required=True,
              help="Target vertices in MHR topology at --lod: .npy (F,V,3)|(V,3), .npz key 'vertices', or one "
                   "frame as .obj/.ply in MHR's vertex order (as `mhr export` writes them); cm, model frame. "
                   "A folder: every .npy/.npz/.obj/.ply in it is a job (-o is then a folder).")
@assets_option
@lod_option()
@single_identity_option()
@click.option("--weights", "weights", type=SafePath(dir_okay=False, path_type=Path), default=None,
              help="Per-vertex weights/mask (V,) as .npy or .npz (key --weights-key).")
@click.option("--weights-key", default="weights", show_default=True, help="Array name inside a --weights .npz.")
@fit_options
@fps_option("Frame rate written to the output.")
@click.option("--chunk", type=click.IntRange(min=1), default=None, metavar="FRAMES",
              help="Split long sequences into jobs of this many frames (stitched into one output).")
@click.option("--overlap", type=click.IntRange(min=0), default=8, show_default=True, metavar="FRAMES",
              help="Lead-in frames fitted before each chunk (warm start), then discarded.")
@report_option()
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
    batch (one job per file or chunk; see docs/scale.md); one file is a one-job batch.
    """
    from mhr_cli.fit.jobs import FitSpec, plan_fit
    from mhr_cli.outputs import check_output_folder

    setup = batch_setup(jobs, scheduler, shard, resume, journal, report)
    if vertices.is_dir():
        check_output_folder(output, f"--vertices {vertices} is a folder", (".npz", ".json", ".npy"))
    spec = FitSpec(vertices, output, assets, int(lod), robust, not no_correctives, single_identity, weights,
                   weights_key, fps)
    batch = vertices.is_dir() or chunk or jobs > 1 or scheduler or shard or resume or report or journal
    run_batch("fit", plan_fit(vertices, output, spec, chunk, overlap), setup, fit_description, single=not batch,
              frames=None if batch else "fitting")


COMMANDS = [fit_cmd]
