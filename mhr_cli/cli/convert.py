"""``mhr convert smpl2mhr|mhr2smpl``: SMPL / SMPL+H / SMPL-X parameters ⇄ MHR parameter files."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import click

from mhr_cli.cli.batch import batch_options, batch_setup, fit_description, run_batch
from mhr_cli.cli.shared import (SafePath, assets_option, fit_options, fit_summary, lod_option, output_option, params_option,
                                progress_bar, report_option, single_identity_option)


def smpl_model_option(f: Callable) -> Callable:
    """``--smpl-model FILE``: an SMPL-family model file."""
    return click.option("--smpl-model", type=SafePath(dir_okay=False, path_type=Path), required=True,
                        help="SMPL, SMPL+H or SMPL-X model file as distributed (.npz or .pkl).")(f)


def mapping_option(direction: str) -> Callable:
    """``--mapping FILE``: a topology mapping in ``direction``."""
    return click.option("--mapping", type=SafePath(dir_okay=False, path_type=Path), default=None,
                        help=f"{direction} mapping .npz (default: the assets folder's smpl_mappings/).")


@click.group("convert")
def convert_group() -> None:
    """Convert SMPL / SMPL+H / SMPL-X parameters to MHR and back."""


@convert_group.command("smpl2mhr")
@smpl_model_option
@click.option("--motion", type=SafePath(path_type=Path), required=True,
              help="AMASS .npz (poses, betas, trans) or per-part .npz/.pkl/.json (global_orient, body_pose, ...); "
                   "a folder: every motion file in it is a job (-o is then a folder).")
@mapping_option("SMPL(-X)→MHR")
@assets_option
@lod_option()
@single_identity_option(paired=True)
@click.option("--flat-hand-mean/--no-flat-hand-mean", default=None,
              help="Hand poses are absolute (flat) or relative to the model's hand mean. Default: AMASS and "
                   "45-value hand poses flat, PCA hand poses relative to the mean (smplx's defaults).")
@fit_options
@report_option()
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
    from mhr_cli.smpl.jobs import ConvertSpec, plan_convert

    from mhr_cli.outputs import check_output_folder

    setup = batch_setup(jobs, scheduler, shard, resume, journal, report)
    if motion.is_dir():
        check_output_folder(output, f"--motion {motion} is a folder", (".npz", ".json", ".pkl"))
    spec = ConvertSpec(smpl_model, motion, output, assets, int(lod), mapping, single_identity, flat_hand_mean,
                       robust, not no_correctives)
    batch = motion.is_dir() or jobs > 1 or scheduler or shard or resume or report or journal
    run_batch("convert", plan_convert(motion, output, spec), setup, _convert_description if not batch
              else fit_description, single=not batch, frames=None if batch else "fitting")


def _convert_description(r) -> str:  # noqa: ANN001
    """``KIND → MHR LODn via MAPPING; F frame(s) …``."""
    d = r.details
    return f"{d.get('source_kind', '?').upper()} → MHR via {d.get('mapping', '?')}; " + fit_description(r)


@convert_group.command("mhr2smpl")
@params_option("MHR parameter file (.json/.npz, or a SAM 3D Body .npz).", required=True)
@smpl_model_option
@mapping_option("MHR→SMPL(-X)")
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
    from mhr_cli.fit import FitOptions
    from mhr_cli.outputs import PARAM_SUFFIXES, OutputRun, check_output
    from mhr_cli.params import load_params
    from mhr_cli.smpl.convert import mhr_to_smpl, write_smpl_params
    from mhr_cli.smpl.model_file import load_smpl_model

    check_output(output, "output", PARAM_SUFFIXES, inputs=(params_path, smpl_model, mapping))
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
