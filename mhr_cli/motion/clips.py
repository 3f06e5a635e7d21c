"""Which clips ``mhr animate`` was given: one clip, or a batch of them.

A **clip** is a folder of per-frame ``.npz`` files (SAM 3D Body's output for one video) or one
stacked ``.npz``. Each FRAMES argument is read so:

* a ``.npz`` **file**: one clip (stacked frames), named by its stem;
* a **folder** with ``.npz`` files in it: one clip (its per-frame files), named by the folder;
  subfolders are not looked at (a clip's folder may hold previews, logs …);
* a **folder of clips**: no ``.npz`` of its own and subfolders that hold ``.npz`` files: each such
  subfolder is a clip, named by the subfolder (hidden subfolders, subfolders without ``.npz`` files
  and the output folder are skipped);
* with ``--clips``, every FRAMES folder is a folder of clips: each subfolder holding ``.npz`` files
  and each ``.npz`` file in it is a clip (a folder of stacked clips, or both kinds together).

A folder that holds ``.npz`` files *and* clip subfolders is ambiguous without ``--clips`` and an
error. Several FRAMES arguments, a folder of clips or ``--clips`` make a **batch**: ``-o`` is then
an output folder and clip NAME goes to ``OUT/NAME.EXT``; two clips of one name are an error.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from mhr_cli.errors import InvalidOutput, InvalidParameters

SUFFIX = ".npz"


@dataclass(frozen=True)
class Clip:
    """One clip: its name (the output's stem in a batch), where it is and the files it reads."""

    name: str
    path: Path
    files: tuple[Path, ...]


@dataclass(frozen=True)
class ClipSet:
    """The clips of one ``mhr animate`` call; ``batch``: the input was a collection (``-o`` a folder)."""

    clips: tuple[Clip, ...]
    batch: bool


def npz_files(folder: Path) -> list[Path]:
    """The ``.npz`` files directly in ``folder``, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == SUFFIX)


def _clip_folders(folder: Path, skip: Path | None) -> list[Path]:
    subs = sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    return [p for p in subs if not (skip is not None and _same(p, skip)) and npz_files(p)]


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _folder_clip(folder: Path) -> Clip:
    return Clip(folder.resolve().name if folder.name in ("", ".", "..") else folder.name, folder,
                tuple(npz_files(folder)))


def _file_clip(path: Path) -> Clip:
    if path.suffix.lower() != SUFFIX:
        raise InvalidParameters(f"{path}: expected a folder of per-frame .npz files or one stacked .npz")
    return Clip(path.stem, path, (path,))


def _expand(path: Path, clips_flag: bool, skip: Path | None) -> tuple[list[Clip], bool]:
    """The clips of one FRAMES argument and whether it was a collection."""
    if path.is_file():
        if clips_flag:
            raise InvalidParameters(f"{path}: --clips takes folders of clips, not a file")
        return [_file_clip(path)], False
    if not path.is_dir():
        raise InvalidParameters(f"{path}: no such file or folder")
    own = npz_files(path)
    subs = _clip_folders(path, skip)
    if clips_flag:
        clips = [_folder_clip(p) for p in subs] + [_file_clip(p) for p in own]
        if not clips:
            raise InvalidParameters(f"{path}: no clips (subfolders of per-frame .npz files, or stacked .npz files) "
                                    "in the folder")
        return sorted(clips, key=lambda c: (c.name, str(c.path))), True
    if own and subs:
        raise InvalidParameters(f"{path}: holds both .npz files and clip folders ({subs[0].name}{', …' if len(subs) > 1 else ''}); "
                                "give --clips to animate each .npz file and each subfolder as a clip of its own, or "
                                "the folder of one clip's frames")
    if own:
        return [_folder_clip(path)], False
    if subs:
        return [_folder_clip(p) for p in subs], True
    raise InvalidParameters(f"{path}: no .npz files (per-frame SAM 3D Body outputs) and no clip folders in the folder")


def find_clips(frames: Sequence[Path], clips_flag: bool = False, output: Path | None = None) -> ClipSet:
    """The clips of ``mhr animate FRAMES…`` (see the module docstring); ``output`` (a batch's output
    folder) is never taken for a clip."""
    if not frames:
        raise InvalidParameters("no FRAMES given (a folder of per-frame .npz files, a stacked .npz, or a folder of "
                                "clips)")
    clips: list[Clip] = []
    collection = len(frames) > 1 or clips_flag
    for f in frames:
        found, many = _expand(Path(f), clips_flag, output)
        clips += found
        collection = collection or many
    seen: dict[str, Clip] = {}
    for c in clips:
        if c.name in seen and _same(c.path, seen[c.name].path):
            raise InvalidParameters(f"{c.path}: the same clip is given twice")
        if c.name in seen:
            raise InvalidParameters(f"{c.path}: clip name '{c.name}' is also {seen[c.name].path}'s (each clip is "
                                    f"written as OUT/{c.name}.EXT): rename one")
        seen[c.name] = c
    for c in clips:  # a split clip NAME writes NAME_segK.EXT: another clip of that name would collide
        base, sep, k = c.name.rpartition("_seg")
        if sep and k.isdigit() and base in seen:
            raise InvalidParameters(f"{c.path}: clip name '{c.name}' is the name of a segment of clip '{base}' "
                                    f"({seen[base].path}) when a long gap splits it: rename one")
    return ClipSet(tuple(clips), collection)


def output_folder(output: Path) -> Path:
    """``-o`` of a batch: an existing folder."""
    if not output.is_dir():
        what = "is a file" if output.exists() else "does not exist (create it first)"
        raise InvalidOutput(f"{output}: output folder {what} (a batch of clips writes OUT/CLIP.EXT)")
    return output
