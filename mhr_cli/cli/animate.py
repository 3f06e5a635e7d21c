"""``mhr animate``: per-frame SAM 3D Body outputs → one animation; the work is in :mod:`mhr_cli.motion`."""
from __future__ import annotations

import time
from pathlib import Path

import click

from mhr_cli.cli.batch import batch_options, batch_setup, run_batch
from mhr_cli.cli.shared import FPS, SafePath, assets_option, lod_option, output_option, skeleton_options

ROOT_CHOICES = ("camera", "centered", "grounded")
SMOOTH_CHOICES = ("one-euro", "savgol", "gaussian", "none")


@click.command("animate")
@click.argument("frames", nargs=-1, required=True, type=SafePath(path_type=Path))
@output_option("Output: an MHR parameter file (.npz/.json, what mhr export reads) or an animation "
               "(.glb/.gltf/.usda/.usdc/.usdz/.fbx/.bvh). A clip split by long gaps gives NAME_seg0.EXT, "
               "NAME_seg1.EXT, …. For a batch of clips: an existing folder (OUT/CLIP.EXT).", dir_okay=True)
@assets_option
@lod_option(help="Level of detail of the model (and of an animation file's mesh). [default: 1]")
@click.option("--format", "fmt", default=None,
              help="Output format by name (default: from the extension; in a batch npz, i.e. OUT/CLIP.npz).")
@click.option("--clips", "clips_flag", is_flag=True,
              help="Each FRAMES folder is a folder of clips: every subfolder of per-frame .npz files and every "
                   "stacked .npz file in it is a clip (needed when a folder holds both, or only stacked files).")
@click.option("--fps", type=FPS, default=None,
              help="Frame rate of the video. [default: the input's, else 30]")
@click.option("--person", type=click.IntRange(min=0), default=None,
              help="The person with this number in every frame (stacked index, or the NN of subjNN files).")
@click.option("--track", type=click.IntRange(min=0), default=None,
              help="Start with this person in the first frame and follow them (nearest pred_cam_t).")
@click.option("--root", type=click.Choice(ROOT_CHOICES), default="camera", show_default=True,
              help="Root motion: as the (static) camera saw it, none (in place at the origin), or grounded "
                   "(floor at y = 0, first frame over the origin).")
@click.option("--smooth", type=click.Choice(SMOOTH_CHOICES), default="one-euro", show_default=True,
              help="Temporal filter of rotations (on SO(3)), translation and expressions.")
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
@click.option("--blend", type=click.IntRange(min=0), default=3, show_default=True,
              help="Frames over which planting fades in and out around a contact.")
@click.option("--contact-drag", type=click.FloatRange(min=0, min_open=True), default=6.0, show_default=True,
              help="cm a foot point may be pulled to where it is held; further, its contact ends there.")
@click.option("--clamp", is_flag=True, help="Project every parameter into the model's [Limits], also those it "
              "locks (MHR's *_flexible), which by default keep the range the input uses.")
@skeleton_options
@click.option("--bake-identity", is_flag=True, help="Animation files: identity and skeleton baked into the rest.")
@click.option("--bake-correctives", is_flag=True, help="Animation files: pose correctives as morph targets.")
@click.option("--no-correctives", is_flag=True, help="Animation files: no pose correctives.")
@click.option("--report", type=SafePath(path_type=Path), default=None,
              help="Write a JSON report: segments, gaps, outliers, contacts, outputs, timings (a batch: one "
                   "entry per clip, as mhr fit and mhr convert).")
@batch_options
def animate(frames: tuple[Path, ...], output: Path, assets: Path | None, lod: str, fmt: str | None,
            clips_flag: bool, fps: float | None,
            person: int | None, track: int | None, root: str, smooth: str, min_cutoff: float, beta: float,
            d_cutoff: float, causal: bool, window: int, polyorder: int, sigma: float, max_gap: int,
            spike_threshold: float, no_outliers: bool, identity_method: str, plant: bool, contact_height: float,
            contact_speed: float, blend: int, contact_drag: float, clamp: bool, skeleton: str | None, rest: str | None,
            units: str | None, rotation_order: str | None, bake_identity: bool, bake_correctives: bool,
            no_correctives: bool, report: Path | None, jobs: int, scheduler: str | None, shard: str | None,
            resume: bool, journal: Path | None) -> None:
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
    from mhr_cli.assets import load_model
    from mhr_cli.errors import InvalidOutput, InvalidParameters
    from mhr_cli.evaluate import RigOptions
    from mhr_cli.export.report import check_report_path
    from mhr_cli.motion import (AnimateOptions, ContactOptions, SmoothOptions, animate as run, output_kind,
                                read_observations, write_animation)
    from mhr_cli.motion.clips import find_clips
    from mhr_cli.outputs import OutputRun

    t0 = time.perf_counter()
    options = AnimateOptions(
        fps=fps, root=root, max_gap=max_gap, outliers=not no_outliers, spike_threshold=spike_threshold,
        identity=identity_method, plant=plant, clamp=clamp,
        smooth=SmoothOptions(smooth, min_cutoff, beta, d_cutoff, causal, window, polyorder, sigma),
        contact=ContactOptions(height=contact_height, speed=contact_speed, blend=blend, drag=contact_drag))
    rig_flags = dict(skeleton=skeleton, rest=rest, units=units, rotation_order=rotation_order,
                     bake_identity=bake_identity, bake_correctives=bake_correctives, no_correctives=no_correctives)
    if person is not None and track is not None:
        raise InvalidParameters("choose the person with either --person or --track, not both")
    clipset = find_clips(frames, clips_flag, output)
    if not clipset.batch and output.is_dir():
        raise InvalidOutput(f"{output}: -o is a folder, but {frames[0]} is one clip; for a batch give several FRAMES, "
                            "a folder of clip folders, or --clips (a folder of stacked .npz files)")
    if clipset.batch or jobs > 1 or scheduler or shard or resume or journal:
        from mhr_cli.motion.jobs import AnimateSpec, batch_extension, plan_animate
        from mhr_cli.motion.clips import output_folder

        check_report_path(report)
        setup = batch_setup(jobs, scheduler, shard, resume, journal, report)
        if clipset.batch:
            ext = batch_extension(fmt)
            outputs = [output_folder(output) / f"{c.name}{ext}" for c in clipset.clips]
        else:
            outputs = [output]
        # everything about the outputs is checked before any work
        _check_output(outputs[0], output_kind(outputs[0], fmt), **rig_flags)
        options.check()
        spec = AnimateSpec(clipset.clips[0].path, outputs[0], assets, int(lod), fmt, options, person, track,
                           bake_identity, bake_correctives, not no_correctives, skeleton, rest, units, rotation_order)
        run_batch("animate", plan_animate(list(clipset.clips), outputs, spec), setup, _clip_description)
        return
    # everything about the output is checked before any work
    kind = output_kind(output, fmt)
    _check_output(output, kind, **rig_flags)
    check_report_path(report)
    options.check()
    model = load_model(assets, int(lod))
    obs = read_observations(clipset.clips[0].path, model.num_parameters, person=person, track=track)
    t_read = time.perf_counter()
    anim = run(obs, model, options)
    t_anim = time.perf_counter()
    rig = RigOptions(fps=anim.fps, bake_identity=bake_identity, bake_correctives=bake_correctives,
                     correctives=not no_correctives, skeleton=skeleton or "mhr", rest=rest or "model", units=units,
                     rotation_order=rotation_order)
    run_files = OutputRun()
    with run_files.guard():  # a report that cannot be written takes the animation with it
        run_files.folder_for(output)
        files = write_animation(anim, output, {model.lod: model}, kind, rig)
        run_files.wrote(files)
        if report is not None:
            run_files.folder_for(report)
        _summary(obs, anim, files, output, report, plant, root, identity_method, t0, t_read, t_anim)


def _summary(obs, anim, files, output, report, plant, root, identity_method, t0, t_read, t_anim) -> None:  # noqa: ANN001
    """Print what was read, found and written; write the --report."""
    from mhr_cli.files import json_bytes, write_bytes_atomic
    from mhr_cli.motion import segment_paths
    from mhr_cli.motion.contacts import POINTS

    seconds = time.perf_counter() - t0

    n_valid = int(obs.valid.sum())
    segs = anim.segments
    click.echo(f"read {obs.num_frames} frames of {obs.source} ({n_valid} with an estimate); "
               f"{anim.fps:g} fps; {len(segs)} segment{'s' if len(segs) != 1 else ''}")
    click.echo(f"body: one identity and skeleton from {anim.body.used} frames ({identity_method})")
    for k, (seg, path) in enumerate(zip(segs, segment_paths(output, len(segs)))):
        meta = seg.metadata()
        o = meta["outliers"]
        parts = [f"{len(o[key])} {label} ({', '.join(map(str, o[key][:6]))}{' …' if len(o[key]) > 6 else ''})"
                 for key, label in (("flip", "flipped"), ("spike", "root spike"), ("crowd", "bad"),
                                    ("translation", "root jump")) if o[key]]
        if meta["joint_spikes"]:
            parts.append(f"{meta['joint_spikes']} joint spike(s)")
        filled = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in meta["filled"][:6])
        contacts = ", ".join(f"{p} {len(meta['contacts'][p])}" for p in POINTS)
        planted = f"planted, held within {meta['plant_error_mm']:.2f} mm" if plant and root != "centered" \
            else "not planted"
        click.echo(f"segment {k}: frames {meta['frames'][0]}-{meta['frames'][1]} → {path.name}; outliers: "
                   f"{'; '.join(parts) or 'none'}; filled: {filled or 'none'}; contacts: {contacts} ({planted})")
    for f in files:
        click.echo(f"wrote {f} ({f.stat().st_size:,} bytes)")
    F = sum(s.num_frames for s in segs)
    click.echo(f"{F} frames in {seconds:.2f} s ({F / max(seconds, 1e-9):.1f} frames/s; reading "
               f"{t_read - t0:.2f} s, animating {t_anim - t_read:.2f} s, writing {t0 + seconds - t_anim:.2f} s)")
    if report is not None:
        doc = {**anim.metadata(), "outputs": [{"path": str(f), "bytes": f.stat().st_size} for f in files],
               "seconds": {"read": round(t_read - t0, 4), "animate": round(t_anim - t_read, 4),
                           "write": round(t0 + seconds - t_anim, 4), "total": round(seconds, 4)},
               "frames": {"input": obs.num_frames, "with_estimate": n_valid, "output": F}}
        write_bytes_atomic(report, json_bytes(doc))
        click.echo(f"wrote {report}")


def _check_output(output: Path, kind, skeleton: str | None, rest: str | None, units: str | None,  # noqa: ANN001
                  rotation_order: str | None, bake_identity: bool, bake_correctives: bool,
                  no_correctives: bool) -> None:
    """The output path and the rig options for it (``kind`` None: a parameter file), before any work."""
    from mhr_cli.errors import InvalidOutput
    from mhr_cli.export.manifest import Options
    from mhr_cli.export.plan import check_rig_options
    from mhr_cli.files import check_output
    from mhr_cli.outputs import check_output as check_writable

    if kind is None:
        check_output(output)
        for flag, value in (("--skeleton", skeleton), ("--rest", rest), ("--units", units),
                            ("--rotation-order", rotation_order), ("--bake-identity", bake_identity or None),
                            ("--bake-correctives", bake_correctives or None)):
            if value is not None:
                raise InvalidOutput(f"{output}: {flag} applies to animation files, not to a parameter file")
        return
    check_writable(output)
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
