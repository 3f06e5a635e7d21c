"""``mhr export``: option parsing and reporting; the work is in :mod:`mhr_cli.export`."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from mhr_cli.cli.batch import batch_options, batch_setup, batch_summary, result_printer
from mhr_cli.cli.shared import FPS, SafePath, CliError, assets_option, lod_option, output_option, skeleton_options
from mhr_cli.formats import writable


def _format_help() -> str:
    rows = [f"{f.name} ({'/'.join(f.extensions)})" for f in writable()]
    return "Output format (default: from the extension): " + ", ".join(rows) + "."


@click.command("export")
@click.option("--params", "params", type=SafePath(path_type=Path), default=None,
              help="Parameter file (.json/.npz, SAM 3D Body .npz), a folder of them, or a manifest "
                   "(.yaml/.yml/.json listing jobs). Default: the neutral model in rest pose.")
@assets_option
@lod_option(default=None, allow_all=True,
            help="Level of detail, or 'all' (one file per LOD: NAME_lod0.glb …; USD: one file). [default: 1]")
@click.option("--format", "fmt", default=None, help=_format_help())
@click.option("--fps", type=FPS, default=None,
              help="Animation frame rate (rigged formats). [default: the parameter file's, else 30]")
@click.option("--bake-identity", is_flag=True, help="Bake identity and skeleton scale into the rest shape "
              "and skeleton (a personalised avatar; expressions stay live morph targets).")
@click.option("--bake-correctives", is_flag=True, help="Animations: export the pose correctives as extra "
              "morph targets driven per frame (exact). Without it they are dropped from animations.")
@click.option("--no-correctives", is_flag=True, help="Skip the pose correctives entirely.")
@click.option("--clamp", is_flag=True, help="Clamp pose values to the model's [Limits].")
@click.option("--morph-range", type=click.Choice(["unit", "signed"]), default=None,
              help="Morph weights kept in [0, 1] by splitting signed shapes into _pos/_neg pairs (what engines "
                   "and Blender expect), or MHR's signed coefficients as they are. [default: unit]")
@click.option("--max-influences", type=click.Choice(["4", "8"]), default=None,
              help="Skin influences per vertex (LOD0 has 8; three.js reads 4): prunes to the heaviest and "
                   "reports the largest vertex error. [default: as the model]")
@skeleton_options
@click.option("--report", type=SafePath(path_type=Path), default=None,
              help="Write a JSON summary (inputs, outputs, sizes, SHA-256, timings, warnings).")
@batch_options
@click.option("--allow-outside", is_flag=True,
              help="Let a manifest's outputs leave the output folder (../x, absolute paths).")
@output_option("Output file; for a folder of parameters or a manifest, the output folder (made if missing).",
               required=False, dir_okay=True)
def export(params: Path | None, assets: Path | None, lod: str | None, fmt: str | None, fps: float | None,
           bake_identity: bool, bake_correctives: bool, no_correctives: bool, clamp: bool, morph_range: str | None,
           max_influences: str | None, skeleton: str | None, rest: str | None, units: str | None,
           rotation_order: str | None, report: Path | None, jobs: int, scheduler: str | None, shard: str | None,
           resume: bool, journal: Path | None, allow_outside: bool, output: Path | None) -> None:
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
    from mhr_cli.distributed import batch_section
    from mhr_cli.export import Options, build_report, check_report_path, plan_export, run_plan, write_report
    from mhr_cli.export.plan import planned_paths, shard_plan
    from mhr_cli.export.run import export_jobs
    from mhr_cli.formats import format_for
    from mhr_cli.outputs import OutputRun, check_outputs

    # command-line options are the base layer; a manifest's defaults and entries override them
    options = Options(lod=lod, format=fmt, fps=fps, bake_identity=bake_identity or None,
                      bake_correctives=bake_correctives or None, correctives=False if no_correctives else None,
                      clamp=clamp or None, morph_range=morph_range,
                      max_influences=int(max_influences) if max_influences else None, skeleton=skeleton, rest=rest,
                      units=units, rotation_order=rotation_order)
    check_report_path(report)
    setup = batch_setup(jobs, scheduler, shard, resume, journal, report)
    plan = plan_export(params, output, assets, options, allow_outside)
    # every file this run writes, checked before any work: no output is also the report or the journal
    check_outputs([(p, "output") for j in plan.jobs for p in planned_paths(j)]
                  + ([(report, "report")] if report else []) + ([(setup.journal_path, "journal")]
                                                               if setup.journal_path else []))
    run = OutputRun()
    batch_info = batch_section("export", export_jobs(plan), setup.shard, setup.engine.describe())
    plan = shard_plan(plan, setup.shard)

    batch = batch_info["jobs"] > 1
    show = result_printer(errors=batch)

    t0 = time.perf_counter()
    with run.guard():  # a failure of the run itself (report, Ctrl-C, SIGTERM) removes what it wrote
        for j in plan.jobs:
            for p in planned_paths(j):
                run.folder_for(p)
        for p in (report, setup.journal_path):
            if p is not None:
                run.folder_for(p)
        fresh_journal = setup.journal_path is not None and not setup.journal_path.exists()
        setup.open(batch_info)
        long_work = plan.num_units > 1 or (plan.jobs and not format_for(name=plan.jobs[0].format).animated)
        try:
            if long_work and sys.stderr.isatty():
                # a live bar on the terminal: the per-job lines follow it
                with click.progressbar(length=plan.num_steps, label="exporting", file=sys.stderr) as bar:
                    results = run_plan(plan, progress=bar.update, engine=setup.engine, journal=setup.journal,
                                       resume=resume)
                for job, r in zip(plan.jobs, results):
                    show(job, r)
            else:  # lines as jobs finish (logs, CI)
                results = run_plan(plan, on_result=show, engine=setup.engine, journal=setup.journal,
                                   resume=resume)
        finally:
            setup.close()
        seconds = time.perf_counter() - t0
        if report is not None:
            # a report that cannot be written takes this run's exports with it
            run.wrote(o["path"] for r in results if not r.skipped for o in r.outputs)
            run.wrote([setup.journal_path] if fresh_journal else [])
            write_report(report, build_report(plan, results, seconds, batch_info))
    failed = [r for r in results if not r.ok]
    if failed:
        run.remove_empty_folders()  # folders made for outputs that never came
    if batch:
        click.echo(batch_summary(results, seconds), err=bool(failed))
    if failed:
        first = failed[0]
        if not batch:
            raise CliError(first.error or "export failed", first.exit_code or 1)
        raise CliError(f"{len(failed)} of {len(results)} jobs failed", first.exit_code or 1)


COMMANDS = [export]
