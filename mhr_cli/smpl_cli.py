"""``mhr fit``, ``mhr convert smpl2mhr|mhr2smpl``, ``mhr mapping build``: options and reports only."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import click



# Same options as mhr_cli.cli's; not imported from there because cli.py imports this module.
def assets_option(f):  # noqa: ANN001, ANN201
    return click.option("--assets", type=click.Path(file_okay=False, path_type=Path), default=None,
                        envvar="MHR_ASSETS", show_envvar=True,
                        help="MHR assets folder (lod{N}.fbx, *.model, correctives). Default: the embedded model.")(f)


def lod_option(default: str = "1"):  # noqa: ANN201
    return click.option("--lod", type=click.Choice([str(i) for i in range(7)]), default=default,
                        show_default=True, help="Level of detail.")


def _progress(total: int, label: str) -> tuple[Any, Callable[[int], None]]:
    bar = click.progressbar(length=total, label=label, file=click.get_text_stream("stderr"), show_pos=True)
    return bar, (lambda _f: bar.update(1))


def _summary(errors_mm, seconds: float, what: str = "vertex error") -> str:  # noqa: ANN001
    import numpy as np

    e = np.asarray(errors_mm, np.float64)
    return (f"{len(e)} frame(s) in {seconds:.2f} s ({len(e) / max(seconds, 1e-9):.1f} frames/s); {what} "
            f"mean {e.mean():.2f} mm, median {np.median(e):.2f} mm, worst frame {e.max():.2f} mm "
            f"(frame {int(e.argmax())})")


def _robust_option(f):  # noqa: ANN001, ANN201
    f = click.option("--no-correctives", is_flag=True,
                     help="Fit without the model's pose correctives (faster; they are included by default).")(f)
    return click.option("--robust", type=click.Choice(["gm", "huber", "none"]), default="gm", show_default=True,
                        help="Robust loss on vertex distances (Geman-McClure, Huber, plain least squares).")(f)


@click.command("fit")
@click.option("--vertices", "vertices", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Target vertices in MHR topology at --lod: .npy (F,V,3)|(V,3) or .npz key 'vertices'; cm, model frame.")
@assets_option
@lod_option()
@click.option("--single-identity", is_flag=True, help="Share identity and skeleton scale across all frames.")
@click.option("--weights", "weights", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Per-vertex weights/mask (V,) as .npy or .npz (key --weights-key).")
@click.option("--weights-key", default="weights", show_default=True, help="Array name inside a --weights .npz.")
@_robust_option
@click.option("--fps", type=float, default=None, help="Frame rate written to the output.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="OUT.npz or OUT.json: identity, pose, expression (+ vertex_error_mm per frame).")
def fit_cmd(vertices: Path, assets: Path | None, lod: str, single_identity: bool, weights: Path | None,
            weights_key: str, robust: str, no_correctives: bool, fps: float | None, output: Path) -> None:
    """Fit MHR parameters to target meshes (Levenberg-Marquardt, analytic Jacobians)."""
    from mhr_cli.fit import FitOptions, Fitter
    from mhr_cli.fit_io import check_output, load_targets, load_weights, write_mhr_params
    from mhr_cli.model import load_model

    check_output(output)
    model = load_model(assets, int(lod))
    targets = load_targets(vertices, model.mesh.num_vertices, model.lod)
    w = None
    if weights is not None:
        from mhr_cli.convert import lod1_to_model_map

        w = load_weights(weights, model.mesh.num_vertices, weights_key,
                         lambda a: lod1_to_model_map(model)(a) if lod1_to_model_map(model) else a)
    fitter = Fitter(model, FitOptions(robust=robust, correctives=not no_correctives), w)
    t0 = time.perf_counter()
    bar, tick = _progress(len(targets), "fitting")
    with bar:
        res = fitter.fit_sequence(targets, single_identity=single_identity, progress=tick)
    dt = time.perf_counter() - t0
    write_mhr_params(output, model, res.identity, res.pose, res.expression,
                     {"vertex_error_mm": res.vertex_error_mm, "vertex_error_max_mm": res.vertex_error_max_mm},
                     fps, {"lod": model.lod, "single_identity": single_identity, "robust": robust,
                           "correctives": res.correctives})
    click.echo(f"wrote {output}: " + _summary(res.vertex_error_mm, dt))


@click.group("mapping")
def mapping_group() -> None:
    """Barycentric topology mappings between meshes."""


@mapping_group.command("build")
@click.argument("src", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("dst", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Mapping .npz (triangle_ids, baryc_coords): one SRC triangle per DST vertex.")
def mapping_build(src: Path, dst: Path, output: Path) -> None:
    """Map DST's vertices onto SRC's surface (closest point); both meshes in one rest pose and unit.

    SRC and DST are .obj/.ply/.npz meshes (an .npz with vertices/faces, or an SMPL-family
    model's v_template/f). The result transfers any per-vertex quantity from SRC to DST.
    """
    import numpy as np

    from formats.mapping import build_mapping, save_mapping
    from mhr_cli.fit_io import check_output, load_mesh

    check_output(output, (".npz",))
    sv, sf = load_mesh(src, need_faces=True)
    dv, _ = load_mesh(dst, need_faces=False)
    t0 = time.perf_counter()
    mapping, dist = build_mapping(sv, sf, dv)
    save_mapping(mapping, output)
    diag = float(np.linalg.norm(sv.max(0) - sv.min(0)))
    far = int((dist > 0.02 * diag).sum())
    click.echo(f"wrote {output}: {len(dv)} target vertices onto {len(sf)} source triangles "
               f"in {time.perf_counter() - t0:.2f} s")
    click.echo(f"distance to the source surface (mesh units): mean {dist.mean():.4g}, median "
               f"{np.median(dist):.4g}, 95% {np.percentile(dist, 95):.4g}, max {dist.max():.4g} "
               f"(vertex {int(dist.argmax())}); {far} vertex(es) farther than 2% of the source size ({0.02 * diag:.4g})")
    if far:
        click.echo("warning: some target vertices are far from the source surface: are both meshes in the "
                   "same rest pose, unit and frame?", err=True)


@click.group("convert")
def convert_group() -> None:
    """Convert SMPL / SMPL+H / SMPL-X parameters to MHR and back."""


@convert_group.command("smpl2mhr")
@click.option("--smpl-model", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="SMPL, SMPL+H or SMPL-X model file as distributed (.npz or .pkl).")
@click.option("--motion", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="AMASS .npz (poses, betas, trans) or per-part .npz/.pkl/.json (global_orient, body_pose, ...).")
@click.option("--mapping", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="SMPL(-X)→MHR mapping .npz (default: the assets folder's smpl_mappings/).")
@assets_option
@lod_option()
@click.option("--single-identity/--per-frame-identity", default=None,
              help="Share MHR identity and skeleton scale across frames (default: when the motion's betas are shared).")
@click.option("--flat-hand-mean/--no-flat-hand-mean", default=None,
              help="Hand poses are absolute (flat) or relative to the model's hand mean. Default: AMASS and "
                   "45-value hand poses flat, PCA hand poses relative to the mean (smplx's defaults).")
@_robust_option
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="OUT.npz or OUT.json MHR parameter file (+ vertex_error_mm per frame).")
def smpl2mhr_cmd(smpl_model: Path, motion: Path, mapping: Path | None, assets: Path | None, lod: str,
                 single_identity: bool | None, flat_hand_mean: bool | None, robust: str, no_correctives: bool,
                 output: Path) -> None:
    """SMPL-family parameters → MHR parameters (SMPL mesh → mapped MHR targets → fit)."""
    from mhr_cli.convert import smpl_to_mhr
    from mhr_cli.fit import FitOptions
    from mhr_cli.fit_io import check_output, write_mhr_params
    from mhr_cli.model import load_model
    from mhr_cli.motion import load_motion
    from mhr_cli.smpl import load_smpl_model

    check_output(output)
    smpl = load_smpl_model(smpl_model)
    params = load_motion(motion, smpl, flat_hand_mean)
    model = load_model(assets, int(lod))
    shared = params.betas.shape[0] == 1 if single_identity is None else single_identity
    t0 = time.perf_counter()
    bar, tick = _progress(params.num_frames, "fitting")
    with bar:
        res, vmap = smpl_to_mhr(model, smpl, params, mapping, shared,
                                FitOptions(robust=robust, correctives=not no_correctives), tick)
    dt = time.perf_counter() - t0
    write_mhr_params(output, model, res.identity, res.pose, res.expression,
                     {"vertex_error_mm": res.vertex_error_mm, "vertex_error_max_mm": res.vertex_error_max_mm},
                     params.fps, {"lod": model.lod, "single_identity": shared, "robust": robust,
                                  "mapping": vmap.description, "source": smpl.kind, "correctives": res.correctives})
    click.echo(f"wrote {output}: {smpl.kind.upper()} → MHR LOD{model.lod} via {vmap.description}; "
               + _summary(res.vertex_error_mm, dt))


@convert_group.command("mhr2smpl")
@click.option("--params", "params_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="MHR parameter file (.json/.npz, or a SAM 3D Body .npz).")
@click.option("--smpl-model", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="SMPL, SMPL+H or SMPL-X model file as distributed (.npz or .pkl).")
@click.option("--mapping", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="MHR→SMPL(-X) mapping .npz (default: the assets folder's smpl_mappings/).")
@assets_option
@lod_option()
@click.option("--num-betas", type=click.IntRange(1, 400), default=None, help="Shape coefficients to fit (default: all).")
@click.option("--per-frame-betas", is_flag=True, help="Fit betas per frame instead of one shape for the sequence.")
@_robust_option
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="OUT.npz or OUT.json: betas, global_orient, body_pose, hands, jaw/eyes, expression, transl, "
                   "AMASS poses/trans, vertex_error_mm.")
def mhr2smpl_cmd(params_path: Path, smpl_model: Path, mapping: Path | None, assets: Path | None, lod: str,
                 num_betas: int | None, per_frame_betas: bool, robust: str, no_correctives: bool,
                 output: Path) -> None:
    """MHR parameters → SMPL-family parameters (MHR mesh → mapped SMPL targets → fit)."""
    from mhr_cli.convert import mhr_to_smpl, write_smpl_params
    from mhr_cli.fit import FitOptions
    from mhr_cli.fit_io import check_output
    from mhr_cli.model import load_model
    from mhr_cli.params import load_params
    from mhr_cli.smpl import load_smpl_model

    check_output(output)
    smpl = load_smpl_model(smpl_model)
    model = load_model(assets, int(lod))
    p = load_params(params_path, model)
    if no_correctives:
        model.correctives = None  # the MHR meshes to convert are evaluated without them
    t0 = time.perf_counter()
    bar, tick = _progress(p.num_frames, "fitting")
    with bar:
        out, err, vmap = mhr_to_smpl(model, smpl, p.identity, p.pose, p.expression, mapping, not per_frame_betas,
                                     FitOptions(robust=robust), num_betas, tick)
    dt = time.perf_counter() - t0
    write_smpl_params(output, smpl, out, err, p.fps)
    click.echo(f"wrote {output}: MHR LOD{model.lod} → {smpl.kind.upper()} via {vmap.description}; "
               + _summary(err, dt))


COMMANDS = [fit_cmd, mapping_group, convert_group]
