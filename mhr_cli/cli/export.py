"""``mhr export``: option parsing and reporting; the work is in :mod:`mhr_cli.export`."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from mhr_cli.cli.batch import batch_options, batch_setup, run_batch
from mhr_cli.cli.shared import (assets_option, bake_options, clamp_option, correctives_option, format_option,
                                fps_option, lod_option, output_option, params_option, report_option,
                                skeleton_options)
from mhr_cli.formats import writable


def _format_help() -> str:
    rows = [f"{f.name} ({'/'.join(f.extensions)})" for f in writable()]
    return "Output format (default: from the extension): " + ", ".join(rows) + "."


@click.command("export")
@params_option("Parameter file (.json/.npz, SAM 3D Body .npz), a folder of them, or a manifest "
               "(.yaml/.yml/.json listing jobs). Default: the neutral model in rest pose.", dir_okay=True)
@assets_option
@lod_option(default=None, allow_all=True,
            help="Level of detail, or 'all' (one file per LOD: NAME_lod0.glb …; USD: one file). [default: 1]")
@format_option(_format_help())
@fps_option("Animation frame rate (rigged formats). [default: the parameter file's, else 30]")
@bake_options("Bake identity and skeleton scale into the rest shape and skeleton (a personalised avatar; "
              "expressions stay live morph targets).", "Animations: export the pose correctives as extra morph "
              "targets driven per frame (exact). Without it they are dropped from animations.")
@correctives_option("Skip the pose correctives entirely.")
@clamp_option()
@click.option("--morph-range", type=click.Choice(["unit", "signed"]), default=None,
              help="Morph weights kept in [0, 1] by splitting signed shapes into _pos/_neg pairs (what engines "
                   "and Blender expect), or MHR's signed coefficients as they are. [default: unit]")
@click.option("--max-influences", type=click.Choice(["4", "8"]), default=None,
              help="Skin influences per vertex (LOD0 has 8; three.js reads 4): prunes to the heaviest and "
                   "reports the largest vertex error. [default: as the model]")
@skeleton_options
@report_option("Write a JSON summary (inputs, outputs, sizes, SHA-256, timings, warnings).")
@batch_options
@click.option("--allow-outside", is_flag=True,
              help="Let a manifest's outputs leave the output folder (../x, absolute paths).")
@output_option("Output file; for a folder of parameters or a manifest, the output folder (made if missing).",
               required=False, dir_okay=True)
def export(params_path: Path | None, assets: Path | None, output: Path | None, allow_outside: bool,
           **options: Any) -> None:
    """Export posed meshes (OBJ/PLY/STL/static GLB), rigged glTF 2.0, FBX, USD or BVH, per LOD.

    \b
    Examples:
      mhr export -o body.glb                                  # neutral rigged avatar, LOD1
      mhr export --params pose.json --lod all -o out/body.glb # body_lod0.glb … body_lod6.glb
      mhr export --params anim.npz --fps 30 --bake-correctives -o anim.glb
      mhr export --params frames.npz --format obj -o out/frame.obj   # frame_0000.obj …
      mhr export --params jobs.yaml --jobs 2 --report report.json
      mhr export --params jobs.yaml --scheduler local:2 --resume --report report.json
      mhr export --params anim.npz --skeleton mixamo --rest tpose -o anim.bvh
    """
    import functools

    from mhr_cli.export import build_report, export_jobs, plan_export
    from mhr_cli.export.plan import planned_paths
    from mhr_cli.formats import format_for
    from mhr_cli.outputs import check_outputs

    setup = batch_setup(*(options.pop(k) for k in ("jobs", "scheduler", "shard", "resume", "journal", "report")))
    plan = plan_export(params_path, output, assets, _layer(**options), allow_outside)
    # every file this run writes, checked before any work: no output is also the report or the journal
    check_outputs([(p, "output") for j in plan.jobs for p in planned_paths(j)] + setup.paths())
    long_work = plan.num_units > 1 or (plan.jobs and not format_for(name=plan.jobs[0].format).animated)
    run_batch("export", export_jobs(plan), setup, single=len(plan.jobs) == 1, bar=bool(long_work),
              report=functools.partial(build_report, assets=plan.assets))


def _layer(lod: str | None, fmt: str | None, fps: float | None, bake_identity: bool, bake_correctives: bool,
           no_correctives: bool, clamp: bool, morph_range: str | None, max_influences: str | None,
           skeleton: str | None, rest: str | None, units: str | None, rotation_order: str | None) -> Any:
    """The command line's options as the base layer of :class:`mhr_cli.export.Options` (a manifest's
    defaults and entries override them; unset flags are None)."""
    from mhr_cli.export import Options

    return Options(lod=lod, format=fmt, fps=fps, bake_identity=bake_identity or None,
                   bake_correctives=bake_correctives or None, correctives=False if no_correctives else None,
                   clamp=clamp or None, morph_range=morph_range,
                   max_influences=int(max_influences) if max_influences else None, skeleton=skeleton, rest=rest,
                   units=units, rotation_order=rotation_order)


COMMANDS = [export]
