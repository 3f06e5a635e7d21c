"""``mhr export``: option parsing and reporting; the work is in :mod:`mhr_cli.export`."""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import click

from mhr_cli.cli.shared import CliError, assets_option, lod_option, output_option, skeleton_options
from mhr_cli.formats import writable


def _format_help() -> str:
    rows = [f"{f.name} ({'/'.join(f.extensions)})" for f in writable()]
    return "Output format (default: from the extension): " + ", ".join(rows) + "."


@click.command("export")
@click.option("--params", "params", type=click.Path(path_type=Path), default=None,
              help="Parameter file (.json/.npz, SAM 3D Body .npz), a folder of them, or a manifest "
                   "(.yaml/.yml/.json listing jobs). Default: the neutral model in rest pose.")
@assets_option
@lod_option(default=None, allow_all=True,
            help="Level of detail, or 'all' (one file per LOD: NAME_lod0.glb …; USD: one file). [default: 1]")
@click.option("--format", "fmt", default=None, help=_format_help())
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Animation frame rate (rigged formats). [default: the parameter file's, else 30]")
@click.option("--bake-identity", is_flag=True, help="Bake identity and skeleton scale into the rest shape "
              "and skeleton (a personalised avatar; expressions stay live morph targets).")
@click.option("--bake-correctives", is_flag=True, help="Animations: export the pose correctives as extra "
              "morph targets driven per frame (exact). Without it they are dropped from animations.")
@click.option("--no-correctives", is_flag=True, help="Skip the pose correctives entirely.")
@click.option("--clamp", is_flag=True, help="Clamp pose values to the model's [Limits].")
@skeleton_options
@click.option("--report", type=click.Path(path_type=Path), default=None,
              help="Write a JSON summary (inputs, outputs, sizes, SHA-256, timings, warnings).")
@click.option("--jobs", "jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Worker processes for a batch.")
@output_option("Output file; for a folder of parameters or a manifest, the output folder.", required=False,
               dir_okay=True)
def export(params: Path | None, assets: Path | None, lod: str | None, fmt: str | None, fps: float | None,
           bake_identity: bool, bake_correctives: bool, no_correctives: bool, clamp: bool, skeleton: str | None,
           rest: str | None, units: str | None, rotation_order: str | None, report: Path | None,
           jobs: int, output: Path | None) -> None:
    """Export posed meshes (OBJ/PLY/STL/static GLB), rigged glTF 2.0, USD or BVH, per LOD.

    \b
    Examples:
      mhr export -o body.glb                                  # neutral rigged avatar, LOD1
      mhr export --params pose.json --lod all -o out/body.glb # body_lod0.glb … body_lod6.glb
      mhr export --params anim.npz --fps 30 --bake-correctives -o anim.glb
      mhr export --params frames.npz --format obj -o out/frame.obj   # frame_0000.obj …
      mhr export --params jobs.yaml --jobs 2 --report report.json
      mhr export --params anim.npz --skeleton mixamo --rest tpose -o anim.bvh
    """
    from mhr_cli.export import Options, build_report, check_report_path, plan_export, run_plan, write_report
    from mhr_cli.formats import format_for

    # command-line options are the base layer; a manifest's defaults and entries override them
    options = Options(lod=lod, format=fmt, fps=fps, bake_identity=bake_identity or None,
                      bake_correctives=bake_correctives or None, correctives=False if no_correctives else None,
                      clamp=clamp or None, skeleton=skeleton, rest=rest, units=units, rotation_order=rotation_order)
    check_report_path(report)
    plan = plan_export(params, output, assets, options)

    shown: set[str] = set()
    batch = len(plan.jobs) > 1

    def show(job, r) -> None:  # noqa: ANN001
        for w in r.warnings:
            if w not in shown:
                shown.add(w)
                click.echo(f"warning: {w}", err=True)
        for o in r.outputs:
            click.echo(f"wrote {o['path']} ({o['bytes']:,} bytes)")
        if not r.ok and batch:
            click.echo(f"error: {job.label}: {r.error}", err=True)
        if r.traceback:
            click.echo(r.traceback, err=True)

    t0 = time.perf_counter()
    old_term = signal.getsignal(signal.SIGTERM)
    # SIGTERM → SystemExit so that interrupted jobs remove their staging folders
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        long_work = plan.num_units > 1 or not format_for(name=plan.jobs[0].format).animated
        if long_work and sys.stderr.isatty():
            # a live bar on the terminal: the per-job lines follow it
            with click.progressbar(length=plan.num_steps, label="exporting", file=sys.stderr) as bar:
                results = run_plan(plan, jobs, bar.update)
            for job, r in zip(plan.jobs, results):
                show(job, r)
        else:  # lines as jobs finish (logs, CI)
            results = run_plan(plan, jobs, on_result=show)
    finally:
        signal.signal(signal.SIGTERM, old_term)
    seconds = time.perf_counter() - t0

    if report is not None:
        write_report(report, build_report(plan, results, seconds))
    failed = [r for r in results if not r.ok]
    if len(plan.jobs) > 1:
        files = sum(len(r.outputs) for r in results)
        size = sum(o["bytes"] for r in results for o in r.outputs)
        click.echo(f"{len(results)} jobs: {len(results) - len(failed)} ok, {len(failed)} failed; "
                   f"{files} files, {size / 1e6:.1f} MB in {seconds:.1f} s", err=bool(failed))
    if failed:
        first = failed[0]
        if len(plan.jobs) == 1:
            raise CliError(first.error or "export failed", first.exit_code or 1)
        raise CliError(f"{len(failed)} of {len(results)} jobs failed", first.exit_code or 1)


COMMANDS = [export]
