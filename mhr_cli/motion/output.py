"""Writing an animation: MHR parameter files or animation files, one per segment, all or nothing.

* ``.npz`` / ``.json``: the parameter layout ``mhr export`` reads (one ``identity`` row, ``pose``
  (F, P) with one skeleton, ``expression`` (F, 72), ``fps``) and how it was made: in ``.json`` the
  ``fit`` record (:meth:`Animation.metadata`), in ``.npz`` the arrays ``frame`` (source frame
  numbers), ``contacts`` (F, 4: l_heel, l_toe, r_heel, r_toe) and ``provenance`` (the same record
  as JSON text).
* any rigged format of the registry (``.glb``, ``.gltf``, ``.usd*``, ``.fbx`` where available,
  ``.bvh``), through :func:`mhr_cli.export.write_export`: the record goes into the file's metadata
  (glTF ``extras.mhr.source.animate``, USD ``customData``); a BVH has no place for it, so it is
  written beside it as ``NAME.motion.json``.

A clip split by long gaps gives one file per segment: ``walk.glb`` → ``walk_seg0.glb``,
``walk_seg1.glb`` …; a single segment is written at the path given. Every file is first
written into a private folder beside the outputs and moved into place only when all are done,
so an error leaves nothing behind.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mhr_cli.blocks import BLOCKS, as_block
from mhr_cli.constants import GENERATOR
from mhr_cli.distributed.staging import publish, staged
from mhr_cli.errors import InvalidOutput
from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.export.run import model_records
from mhr_cli.files import json_bytes, write_bytes_atomic, write_result
from mhr_cli.formats import FORMATS, Format, format_for, writable
from mhr_cli.model import Model
from mhr_cli.outputs import PARAM_SUFFIXES
from mhr_cli.motion.pipeline import Animation
from mhr_cli.params import Params, write_params

SIDECAR = ".motion.json"


def output_kind(path: Path, fmt: str | None = None) -> Format | None:
    """None for a parameter file, else the animation format (``fmt`` by name, or from the extension)."""
    if fmt is None and path.suffix.lower() in PARAM_SUFFIXES:
        return None
    if fmt in ("params", "npz", "json"):
        if path.suffix.lower() not in PARAM_SUFFIXES:
            raise InvalidOutput(f"{path}: a parameter file ends in .npz or .json")
        return None
    try:
        f = format_for(path, name=fmt, where="-o")
    except InvalidOutput:
        known = next((f for f in FORMATS.values() if path.suffix.lower() in f.extensions), None)
        if fmt is None and known is not None:   # e.g. FBX before its writer is installed: say so
            raise InvalidOutput(f"{path}: this installation reads '{known.name}' files but has no writer for "
                                "them") from None
        raise
    if not f.animated:
        animated = ", ".join(g.name for g in writable() if g.animated)
        raise InvalidOutput(f"{path}: '{f.name}' holds posed meshes, not an animation (use a parameter file, "
                            f"{animated})")
    if fmt is not None and path.suffix.lower() not in f.extensions:
        raise InvalidOutput(f"{path}: format '{f.name}' writes {'/'.join(f.extensions)} files, not '{path.suffix}'")
    return f


def segment_paths(path: Path, count: int) -> list[Path]:
    """Where each segment goes: ``path`` itself for one, ``NAME_seg{k}.EXT`` for several."""
    if count == 1:
        return [path]
    return [path.with_name(f"{path.stem}_seg{k}{path.suffix}") for k in range(count)]


def segment_params(anim: Animation, k: int, source: str) -> Params:
    seg = anim.segments[k]
    p = seg.params
    return Params(p.identity, p.pose, p.expression, anim.fps, source)


def check_segment(anim: Animation, k: int, model: Model, target: Path) -> None:
    """Before anything is written: the segment's parameters are what ``mhr export`` reads back
    (finite, within ±1e6), or ``InvalidParameters`` naming the clip, the segment and the value (far
    but finite estimates, a camera trajectory far away, filters overshooting such values)."""
    p = anim.segments[k].params
    where = f"{anim.source}: the animation for {target.name}"
    for block in BLOCKS:
        as_block(getattr(p, block), block, model.block_sizes[block], where, model.block_names[block])


def write_parameter_file(path: Path, params: Params, model: Model, meta: dict[str, Any], frames: np.ndarray,
                         contacts: np.ndarray) -> None:
    """A parameter file ``mhr export`` reads, with the record of how it was made."""
    if path.suffix.lower() == ".json":
        write_params(path, params, model, meta=meta)
        return
    # the blocks exactly as write_params writes them, and the record beside them
    arrays = {"identity": np.asarray(params.identity, np.float64), "pose": np.asarray(params.pose, np.float64),
              "expression": np.asarray(params.expression, np.float64), "fps": np.asarray(params.fps, np.float64),
              "frame": np.asarray(frames, np.int64), "contacts": np.asarray(contacts, bool),
              "provenance": np.array(json.dumps(meta, sort_keys=True))}
    write_result(path, arrays)


def write_animation(anim: Animation, output: Path, models: dict[int, Model], fmt: Format | None,
                    options: RigOptions, provenance: dict[str, Any] | None = None) -> list[Path]:
    """Every segment of ``anim`` at ``output`` (see the module); returns the files written."""
    output = Path(output)
    folder = output.parent if str(output.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidOutput(f"{output}: output folder '{folder}' does not exist")
    targets = segment_paths(output, len(anim.segments))
    model = models[min(models)]
    for k, target in enumerate(targets):
        check_segment(anim, k, model, target)
    written: list[tuple[Path, Path]] = []
    with staged(folder, output.name) as staging:   # the one staging of every job (short names, cleaned)
        for k, target in enumerate(targets):
            meta = {**anim.metadata(k), "model": model_records(models)}
            params = segment_params(anim, k, str(target))
            tmp = staging / target.name
            seg = anim.segments[k]
            if fmt is None:
                write_parameter_file(tmp, params, model, meta, seg.frames, seg.contacts)
                written.append((tmp, target))
                continue
            record = {"generator": GENERATOR, **(provenance or {}), "animate": meta,
                      "export": {"skeleton": options.skeleton, "rest": options.rest, "lods": sorted(models)}}
            for f in write_export(tmp, models, params, fmt, options, record):
                written.append((f, target.with_name(f.name)))
            if not fmt.mesh:
                side = staging / (target.stem + SIDECAR)
                write_bytes_atomic(side, json_bytes(record))
                written.append((side, target.with_name(side.name)))
        for src, dst in written:
            if dst.is_dir():
                raise InvalidOutput(f"{dst}: is a folder, not a file")
        publish(staging, folder, [src for src, _ in written])
    return [dst for _, dst in written]
