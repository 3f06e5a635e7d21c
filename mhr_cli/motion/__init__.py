"""Motion from video: per-frame SAM 3D Body estimates → one clean animation (``mhr animate``).

    from pathlib import Path
    from mhr_cli.assets import load_model
    from mhr_cli.evaluate import RigOptions
    from mhr_cli.motion import AnimateOptions, animate, read_observations, write_animation, output_kind

    model = load_model()
    obs = read_observations("frames/", model.num_parameters)
    anim = animate(obs, model, AnimateOptions(root="grounded"))
    write_animation(anim, Path("walk.glb"), {model.lod: model}, output_kind(Path("walk.glb")), RigOptions(fps=anim.fps))

The steps are modules of their own: ``frames`` (reading), ``body`` (one identity and skeleton),
``timeline`` (gaps, segments), ``outliers``, ``filters`` (SO(3) One-Euro, Savitzky-Golay,
Gaussian), ``space`` (parameters ↔ joint rotations), ``contacts`` and ``ik`` (foot planting),
``pipeline`` (all of it), ``output`` (files), ``jobs`` (clips as batch jobs); the measuring
helpers (``tests/motion_metrics.py``, ``tests/motion_synthetic.py``) are test support, not shipped.
"""
from mhr_cli.motion.contacts import ContactOptions
from mhr_cli.motion.filters import SmoothOptions
from mhr_cli.motion.frames import Observations, read_observations
from mhr_cli.motion.output import output_kind, segment_paths, write_animation
from mhr_cli.motion.pipeline import ROOT_MODES, AnimateOptions, Animation, Segment, animate

__all__ = ["AnimateOptions", "Animation", "ContactOptions", "Observations", "ROOT_MODES", "Segment", "SmoothOptions",
           "animate", "output_kind", "read_observations", "segment_paths", "write_animation"]
