"""``mhr animate``: per-frame SAM 3D Body outputs → one animation; the work is in :mod:`mhr_cli.motion`."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from mhr_cli.cli.batch import batch_options, batch_setup, run_batch
from mhr_cli.cli.shared import (SafePath, assets_option, bake_options, clamp_option, correctives_option,
                                format_option, fps_option, lod_option, output_option, report_option,
                                skeleton_options)
from mhr_cli.formats import writable

ROOT_CHOICES = ("camera", "centered", "grounded")


def _animation_extensions() -> str:
    """The registry's animated formats' extensions, for ``--help``."""
    return "/".join(e for f in writable() if f.animated for e in f.extensions)


SMOOTH_CHOICES = ("auto", "spline", "one-euro", "savgol", "gaussian", "none")


@click.command("animate")
@click.argument("frames", nargs=-1, required=True, type=SafePath(path_type=Path))
@output_option("Output: an MHR parameter file (.npz/.json, what mhr export reads) or an animation "
               f"({_animation_extensions()}). A clip split by long gaps gives NAME_seg0.EXT, "
               "NAME_seg1.EXT, …. For a batch of clips: an existing folder (OUT/CLIP.EXT).", dir_okay=True)
@assets_option
@lod_option(help="Level of detail of the model (and of an animation file's mesh). [default: 1]")
@format_option("Output format by name (default: from the extension; in a batch npz, i.e. OUT/CLIP.npz).")
@click.option("--clips", "clips_flag", is_flag=True,
              help="Each FRAMES folder is a folder of clips: every subfolder of per-frame .npz files and every "
                   "stacked .npz file in it is a clip (needed when a folder holds both, or only stacked files).")
@fps_option("Frame rate of the video. [default: the input's, else 30]")
@click.option("--person", type=click.IntRange(min=0), default=None,
              help="The person with this number in every frame (stacked index, or the NN of subjNN files).")
@click.option("--track", type=click.IntRange(min=0), default=None,
              help="Start with this person in the first frame and follow them (nearest pred_cam_t).")
@click.option("--root", type=click.Choice(ROOT_CHOICES), default="camera", show_default=True,
              help="Root motion: as the (static) camera saw it, none (in place at the origin), or grounded "
                   "(floor at y = 0, first frame over the origin).")
@click.option("--camera", "camera_file", type=SafePath(path_type=Path), default=None,
              help="The camera's per-frame poses (a moving camera): a TUM trajectory (timestamp tx ty tz qx qy qz qw, "
                   "camera-to-world, OpenCV axes, metres), a COLMAP images.txt or an .npz with poses (F, 4, 4). "
                   "The body goes into the trajectory's world.")
@click.option("--camera-scale", "camera_scale", default="1",
              help="Metres per unit of the --camera trajectory (monocular SLAM is up to scale), or auto: the scale "
                   "that keeps planted feet still.  [default: 1]")
@click.option("--smooth", type=click.Choice(SMOOTH_CHOICES), default="auto", show_default=True,
              help="Temporal filter of rotations (on SO(3)), translation and expressions: auto is the spline "
                   "smoother (strength per joint from its estimated noise) offline, One-Euro with --causal.")
@click.option("--min-cutoff", type=click.FloatRange(min=0, min_open=True), default=0.7, show_default=True,
              help="One-Euro: cutoff frequency at rest (Hz); lower = smoother.")
@click.option("--beta", type=click.FloatRange(min=0), default=0.8, show_default=True,
              help="One-Euro: cutoff gained per rad/s (m/s for the root) of speed; higher = less lag.")
@click.option("--d-cutoff", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="One-Euro: cutoff of the speed estimate (Hz).")
@click.option("--causal", is_flag=True, help="One-Euro: forward pass only (as in real time, with its lag).")
@click.option("--window", type=click.IntRange(min=3), default=15, show_default=True,
              help="Savitzky-Golay: window length in frames (odd).")
@click.option("--polyorder", type=click.IntRange(min=0), default=2, show_default=True,
              help="Savitzky-Golay: polynomial order.")
@click.option("--sigma", type=click.FloatRange(min=0, min_open=True), default=1.5, show_default=True,
              help="Gaussian: standard deviation in frames.")
@click.option("--max-gap", type=click.IntRange(min=0), default=10, show_default=True,
              help="Longest run of missing frames filled by interpolation; longer gaps split the animation.")
@click.option("--spike-threshold", type=click.FloatRange(min=0, min_open=True), default=25.0, show_default=True,
              help="Degrees a joint must stand out from its neighbours to be an outlier.")
@click.option("--no-outliers", is_flag=True, help="Keep every sample (no spike or flip detection).")
@click.option("--identity", "identity_method", type=click.Choice(["trimmed-mean", "median"]), default="trimmed-mean",
              show_default=True, help="How the clip's one identity and skeleton are taken from the frames.")
@click.option("--plant/--no-plant", default=True, show_default=True,
              help="Hold feet in place during contacts (inverse kinematics).")
@click.option("--contact-height", type=click.FloatRange(min=0, min_open=True), default=5.0, show_default=True,
              help="cm of sole above the floor below which a slow foot point is in contact.")
@click.option("--contact-speed", type=click.FloatRange(min=0, min_open=True), default=50.0, show_default=True,
              help="cm/s below which a low foot point is in contact.")
@click.option("--blend", type=click.IntRange(min=0), default=5, show_default=True,
              help="Frames over which planting fades in and out around a contact.")
@click.option("--contact-drag", type=click.FloatRange(min=0, min_open=True), default=6.0, show_default=True,
              help="cm a foot point may be pulled to where it is held; further, its contact ends there.")
@clamp_option("Project every parameter into the model's [Limits], also those it locks (MHR's *_flexible), "
              "which by default keep the range the input uses.")
@skeleton_options
@bake_options("Animation files: identity and skeleton baked into the rest.",
              "Animation files: pose correctives as morph targets.")
@correctives_option("Animation files: no pose correctives.")
@report_option("Write a JSON report: segments, gaps, outliers, contacts, outputs, timings (a batch: one entry per "
               "clip, as mhr fit and mhr convert).")
@batch_options
def animate(frames: tuple[Path, ...], output: Path, assets: Path | None, lod: str, fmt: str | None,
            clips_flag: bool, person: int | None, track: int | None, camera_file: Path | None,
            camera_scale: str, **kw: Any) -> None:
    """Turn a video's per-frame SAM 3D Body outputs (a folder of .npz, or one stacked .npz) into one
    clean animation: one body, root motion, filtered rotations, planted feet.

    \b
    Several FRAMES, a folder of clip folders, --clips, --jobs, --scheduler, --shard, --resume or
    --journal make it a batch (one job per clip; -o an output folder for several clips; see
    docs/scale.md).

    \b
    Examples:
      mhr animate frames/ -o walk.npz                       # parameters for mhr export
      mhr animate frames/ -o walk.glb --root grounded       # a rigged, animated glTF
      mhr animate frames/ -o walk.bvh --skeleton mixamo --rest tpose
      mhr animate clip.npz --track 0 --smooth savgol -o walk.usdc
      mhr animate videos/ -o out/ --jobs 2 --report report.json   # videos/CLIP/frame_*.npz → out/CLIP.npz
    """
    from mhr_cli.errors import InvalidOutput, InvalidParameters
    from mhr_cli.motion import output_kind
    from mhr_cli.motion.clips import find_clips, output_folder
    from mhr_cli.motion.jobs import AnimateSpec, batch_extension, clip_report, plan_animate

    batch_flags = {k: kw.pop(k) for k in ("jobs", "scheduler", "shard", "resume", "journal", "report")}
    rig_flags = {k: kw.pop(k) for k in ("skeleton", "rest", "units", "rotation_order", "bake_identity",
                                        "bake_correctives", "no_correctives")}
    options = replace(_animate_options(**kw), camera_scale=_camera_scale(camera_scale))
    if person is not None and track is not None:
        raise InvalidParameters("choose the person with either --person or --track, not both")
    clipset = find_clips(frames, clips_flag, output)
    if not clipset.batch and output.is_dir():
        raise InvalidOutput(f"{output}: -o is a folder, but {frames[0]} is one clip; for a batch give several FRAMES, "
                            "a folder of clip folders, or --clips (a folder of stacked .npz files)")
    batch = clipset.batch or batch_flags["jobs"] > 1 or any(batch_flags[k] for k in ("scheduler", "shard", "resume",
                                                                                      "journal"))
    if camera_file is not None and batch:
        raise InvalidParameters(f"{camera_file}: --camera is one clip's camera; it does not apply to a batch")
    setup = batch_setup(**batch_flags)
    if not batch:   # one clip: no journal beside its report
        setup = replace(setup, journal_path=None)
    if clipset.batch:
        outputs = [output_folder(output) / f"{c.name}{batch_extension(fmt)}" for c in clipset.clips]
    else:
        outputs = [output]
    # everything about the outputs is checked before any work
    _check_output(outputs[0], output_kind(outputs[0], fmt), **rig_flags)
    options.check()
    spec = AnimateSpec(clipset.clips[0].path, outputs[0], assets, int(lod), fmt, options, person, track,
                       rig_flags["bake_identity"], rig_flags["bake_correctives"], not rig_flags["no_correctives"],
                       rig_flags["skeleton"], rig_flags["rest"], rig_flags["units"], rig_flags["rotation_order"],
                       camera_file)
    jobs = plan_animate(list(clipset.clips), outputs, spec)
    if batch:
        run_batch("animate", jobs, setup, _clip_description)
        return
    # a single clip is a one-job batch with its own report and summary
    done = run_batch("animate", jobs, setup, single=True, bar=False,
                     report=lambda info, js, results, seconds: clip_report(results[0], seconds))
    _summary(done.jobs[0].label, done.results[0], output, options, done.seconds, setup.report)


def _camera_scale(text: str | None) -> float | None:
    """``--camera-scale``: a positive number, or ``auto`` (None); anything else is one error line."""
    import math

    from mhr_cli.errors import InvalidParameters

    if text is None or text == "auto":
        return None
    try:
        scale = float(text)
    except ValueError:
        scale = math.nan
    if not math.isfinite(scale) or scale <= 0:
        raise InvalidParameters(f"--camera-scale: '{text}' is neither a positive number nor auto")
    return scale


def _animate_options(fps: float | None, root: str, smooth: str, min_cutoff: float, beta: float, d_cutoff: float,
                     causal: bool, window: int, polyorder: int, sigma: float, max_gap: int, spike_threshold: float,
                     no_outliers: bool, identity_method: str, plant: bool, contact_height: float,
                     contact_speed: float, blend: int, contact_drag: float, clamp: bool) -> Any:
    """The motion options of the command line as :class:`mhr_cli.motion.AnimateOptions`."""
    from mhr_cli.motion import AnimateOptions, ContactOptions, SmoothOptions

    return AnimateOptions(
        fps=fps, root=root, max_gap=max_gap, outliers=not no_outliers, spike_threshold=spike_threshold,
        identity=identity_method, plant=plant, clamp=clamp,
        smooth=SmoothOptions(smooth, min_cutoff, beta, d_cutoff, causal, window, polyorder, sigma),
        contact=ContactOptions(height=contact_height, speed=contact_speed, blend=blend, drag=contact_drag))


def _summary(source: str, r, output: Path, options, seconds: float, report: Path | None) -> None:  # noqa: ANN001
    """Print what was read, found and written (the files are printed as they are published)."""
    from mhr_cli.motion import segment_paths
    from mhr_cli.motion.contacts import POINTS
    from mhr_cli.motion.quality import describe_world

    d, meta_all = r.details, r.details["animate"]
    frames, segs = d["frames"], meta_all["segment_records"]
    click.echo(f"read {frames['input']} frames of {source} ({frames['with_estimate']} with an estimate); "
               f"{d['fps']:g} fps; {len(segs)} segment{'s' if len(segs) != 1 else ''}")
    click.echo(f"body: one identity and skeleton from {meta_all['identity']['frames']} frames "
               f"({options.identity})")
    for k, (meta, path) in enumerate(zip(segs, segment_paths(output, len(segs)))):
        o = meta["outliers"]
        parts = [f"{len(o[key])} {label} ({', '.join(map(str, o[key][:6]))}{' …' if len(o[key]) > 6 else ''})"
                 for key, label in (("flip", "flipped"), ("spike", "root spike"), ("crowd", "bad"),
                                    ("translation", "root jump")) if o[key]]
        if meta["joint_spikes"]:
            parts.append(f"{meta['joint_spikes']} joint spike(s)")
        filled = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in meta["filled"][:6])
        contacts = ", ".join(f"{p} {len(meta['contacts'][p])}" for p in POINTS)
        planted = f"planted, held within {meta['plant_error_mm']:.2f} mm" if options.plant and \
            options.root != "centered" else "not planted"
        click.echo(f"segment {k}: frames {meta['frames'][0]}-{meta['frames'][1]} → {path.name}; outliers: "
                   f"{'; '.join(parts) or 'none'}; filled: {filled or 'none'}; contacts: {contacts} ({planted})")
        for line in describe_world(meta):
            click.echo(f"  {line}")
    st, n = r.stages, frames["output"]
    click.echo(f"{n} frames in {seconds:.2f} s ({n / max(seconds, 1e-9):.1f} frames/s; reading "
               f"{st.get('read', 0):.2f} s, animating {st.get('animate', 0):.2f} s, writing {st.get('write', 0):.2f} s)")
    if report is not None:
        click.echo(f"wrote {report}")


def _check_output(output: Path, kind, skeleton: str | None, rest: str | None, units: str | None,  # noqa: ANN001
                  rotation_order: str | None, bake_identity: bool, bake_correctives: bool,
                  no_correctives: bool) -> None:
    """The output path and the rig options for it (``kind`` None: a parameter file), before any work."""
    from mhr_cli.errors import InvalidOutput
    from mhr_cli.export.manifest import Options
    from mhr_cli.export.plan import check_rig_options
    from mhr_cli.outputs import PARAM_SUFFIXES, check_output

    if kind is None:
        check_output(output, "output", PARAM_SUFFIXES)
        for flag, value in (("--skeleton", skeleton), ("--rest", rest), ("--units", units),
                            ("--rotation-order", rotation_order), ("--bake-identity", bake_identity or None),
                            ("--bake-correctives", bake_correctives or None)):
            if value is not None:
                raise InvalidOutput(f"{output}: {flag} applies to animation files, not to a parameter file")
        return
    check_output(output)
    check_rig_options(kind, output, Options(skeleton=skeleton, rest=rest, units=units, rotation_order=rotation_order,
                                            bake_identity=bake_identity or None,
                                            bake_correctives=bake_correctives or None))
    if bake_correctives and no_correctives:
        raise InvalidOutput(f"{output}: --bake-correctives contradicts --no-correctives")


def _clip_description(r) -> str:  # noqa: ANN001
    """``F frames (V with an estimate), S segment(s) in T s``."""
    d = r.details
    f = d.get("frames", {})
    n = d.get("segments", 0)
    return (f"{f.get('output', '?')} frames ({f.get('with_estimate', '?')} with an estimate), {n} segment"
            f"{'s' if n != 1 else ''} in {r.seconds:.2f} s")


COMMANDS = [animate]
