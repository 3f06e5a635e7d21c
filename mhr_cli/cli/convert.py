"""``mhr convert smpl2mhr|mhr2smpl``: SMPL / SMPL+H / SMPL-X parameters ⇄ MHR parameter files."""
from __future__ import annotations

import time
from pathlib import Path

import click

from mhr_cli.cli.batch import batch_options, batch_setup, fit_description, run_batch
from mhr_cli.cli.shared import (SafePath, assets_option, check_batch_paths, fit_options, fit_summary, lod_option,
                               output_option, progress_bar)


@click.group("convert")
def convert_group() -> None:
    """Convert SMPL / SMPL+H / SMPL-X parameters to MHR and back."""


@convert_group.command("smpl2mhr")
@click.option("--smpl-model", type=SafePath(dir_okay=False, path_type=Path), required=True,
              help="SMPL, SMPL+H or SMPL-X model file as distributed (.npz or .pkl).")
@click.option("--motion", type=SafePath(path_type=Path), required=True,
              help="AMASS .npz (poses, betas, trans) or per-part .npz/.pkl/.json (global_orient, body_pose, ...); "
                   "a folder: every motion file in it is a job (-o is then a folder).")
@click.option("--mapping", type=SafePath(dir_okay=False, path_type=Path), default=None,
              help="SMPL(-X)→MHR mapping .npz (default: the assets folder's smpl_mappings/).")
@assets_option
@lod_option()
@click.option("--single-identity/--per-frame-identity", default=None,
              help="Share MHR identity and skeleton scale across frames (default: when the motion's betas are shared).")
@click.option("--flat-hand-mean/--no-flat-hand-mean", default=None,
              help="Hand poses are absolute (flat) or relative to the model's hand mean. Default: AMASS and "
                   "45-value hand poses flat, PCA hand poses relative to the mean (smplx's defaults).")
@fit_options
@click.option("--report", type=SafePath(dir_okay=False, path_type=Path), default=None,
              help="Write a JSON report of the batch (jobs, outputs, SHA-256, errors, timings).")
@batch_options
@output_option("OUT.npz or OUT.json MHR parameter file (+ vertex_error_mm per frame); a folder for a folder "
               "of motions.", dir_okay=True)
def smpl2mhr_cmd(smpl_model: Path, motion: Path, mapping: Path | None, assets: Path | None, lod: str,
                 single_identity: bool | None, flat_hand_mean: bool | None, robust: str, no_correctives: bool,
                 report: Path | None, jobs: int, scheduler: str | None, shard: str | None, resume: bool,
                 journal: Path | None, output: Path) -> None:
    """SMPL-family parameters → MHR parameters (SMPL mesh → mapped MHR targets → fit).

    \b
    A folder of motions, --jobs, --scheduler, --shard, --resume or --report make it a batch
    (one job per motion file; see docs/scale.md).
    """
    if motion.is_dir() or jobs > 1 or scheduler or shard or resume or report or journal:
        from mhr_cli.distributed.fitjobs import ConvertSpec, plan_convert
        from mhr_cli.export import check_report_path
        from mhr_cli.outputs import check_output_folder

        check_report_path(report)
        if motion.is_dir():
            check_output_folder(output, f"--motion {motion} is a folder", (".npz", ".json", ".pkl"))
        setup = batch_setup(jobs, scheduler, shard, resume, journal, report)
        spec = ConvertSpec(smpl_model, motion, output, assets, int(lod), mapping, single_identity, flat_hand_mean,
                           robust, not no_correctives)
        planned = plan_convert(motion, output, spec)
        check_batch_paths(planned, report, setup.journal_path)
        run_batch("convert", planned, setup, fit_description)
        return
    from mhr_cli.assets import load_model
    from mhr_cli.files import check_output
    from mhr_cli.fit import FitOptions
    from mhr_cli.outputs import OutputRun
    from mhr_cli.params import Params, write_params
    from mhr_cli.smpl.convert import smpl_to_mhr
    from mhr_cli.smpl.model_file import load_smpl_model
    from mhr_cli.smpl.motion import load_motion

    check_output(output, inputs=(smpl_model, motion, mapping))
    smpl = load_smpl_model(smpl_model)
    params = load_motion(motion, smpl, flat_hand_mean)
    model = load_model(assets, int(lod))
    shared = params.betas.shape[0] == 1 if single_identity is None else single_identity
    t0 = time.perf_counter()
    bar, tick = progress_bar(params.num_frames, "fitting")
    with bar:
        res, vmap = smpl_to_mhr(model, smpl, params, mapping, shared,
                                FitOptions(robust=robust, correctives=not no_correctives), tick)
    dt = time.perf_counter() - t0
    with OutputRun().guard() as run:
        run.folder_for(output)
        write_params(output, Params(res.identity, res.pose, res.expression, params.fps), model,
                     {"vertex_error_mm": res.vertex_error_mm, "vertex_error_max_mm": res.vertex_error_max_mm},
                     {"lod": model.lod, "single_identity": shared, "robust": robust,
                      "mapping": vmap.description, "source": smpl.kind, "correctives": res.correctives})
    click.echo(f"wrote {output}: {smpl.kind.upper()} → MHR LOD{model.lod} via {vmap.description}; "
               + fit_summary(res.vertex_error_mm, dt))


@convert_group.command("mhr2smpl")
@click.option("--params", "params_path", type=SafePath(dir_okay=False, path_type=Path), required=True,
              help="MHR parameter file (.json/.npz, or a SAM 3D Body .npz).")
@click.option("--smpl-model", type=SafePath(dir_okay=False, path_type=Path), required=True,
              help="SMPL, SMPL+H or SMPL-X model file as distributed (.npz or .pkl).")
@click.option("--mapping", type=SafePath(dir_okay=False, path_type=Path), default=None,
              help="MHR→SMPL(-X) mapping .npz (default: the assets folder's smpl_mappings/).")
@assets_option
@lod_option()
@click.option("--num-betas", type=click.IntRange(1, 400), default=None, help="Shape coefficients to fit (default: all).")
@click.option("--per-frame-betas", is_flag=True, help="Fit betas per frame instead of one shape for the sequence.")
@fit_options
@output_option("OUT.npz or OUT.json: betas, global_orient, body_pose, hands, jaw/eyes, expression, transl, "
               "AMASS poses/trans, vertex_error_mm.")
def mhr2smpl_cmd(params_path: Path, smpl_model: Path, mapping: Path | None, assets: Path | None, lod: str,
                 num_betas: int | None, per_frame_betas: bool, robust: str, no_correctives: bool,
                 output: Path) -> None:
    """MHR parameters → SMPL-family parameters (MHR mesh → mapped SMPL targets → fit)."""
    from mhr_cli.assets import load_model
    from mhr_cli.files import check_output
    from mhr_cli.fit import FitOptions
    from mhr_cli.outputs import OutputRun
    from mhr_cli.params import load_params
    from mhr_cli.smpl.convert import mhr_to_smpl, write_smpl_params
    from mhr_cli.smpl.model_file import load_smpl_model

    check_output(output, inputs=(params_path, smpl_model, mapping))
    smpl = load_smpl_model(smpl_model)
    model = load_model(assets, int(lod))
    p = load_params(params_path, model)
    if no_correctives:
        model.correctives = None  # the MHR meshes to convert are evaluated without them
    t0 = time.perf_counter()
    bar, tick = progress_bar(p.num_frames, "fitting")
    with bar:
        out, err, vmap = mhr_to_smpl(model, smpl, p.identity, p.pose, p.expression, mapping, not per_frame_betas,
                                     FitOptions(robust=robust), num_betas, tick)
    dt = time.perf_counter() - t0
    with OutputRun().guard() as run:
        run.folder_for(output)
        write_smpl_params(output, smpl, out, err, p.fps)
    click.echo(f"wrote {output}: MHR LOD{model.lod} → {smpl.kind.upper()} via {vmap.description}; "
               + fit_summary(err, dt))


COMMANDS = [convert_group]
