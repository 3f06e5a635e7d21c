"""Readers and writers, one module per format, behind a small registry (the meshio pattern).

A writer is ``write(path, data, progress=None) -> list[Path]`` (the files it wrote), where
``data`` is what the core evaluated for it (``takes``): a :class:`~mhr_cli.rigpose.RigPose`
for rigged formats, :class:`~mhr_cli.rigpose.PosedFrames` for posed meshes. Writers only
convert units and axes and encode; they write atomically and deterministically, and report
their progress (0..1) to ``progress`` when they take long. Modules are imported only when
their format is used, so ``import formats`` stays cheap.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from mhr_cli.errors import InvalidOutput

Progress = Callable[[float], None]
RIG, FRAMES = "rig", "frames"   # what a writer is handed


@dataclass(frozen=True)
class Format:
    name: str
    extensions: tuple[str, ...]
    writer: str | None = None       # "module:function", imported on first use
    reader: str | None = None
    takes: str = RIG                # RIG: a RigPose; FRAMES: PosedFrames (one file per frame)
    multi_lod: bool = False         # can hold every LOD in one file (USD variant set)
    side_suffixes: tuple[str, ...] = ()  # files written beside the main one (same stem)
    units: tuple[str, ...] = ("cm",)     # length units it can write, the default first
    options: tuple[str, ...] = ()   # RigOptions fields the writer takes as keyword arguments (rotation order, …)
    mesh: bool = True               # holds the skinned mesh (False: the skeleton and its motion only)

    @property
    def animated(self) -> bool:
        """Holds several frames (and the rig options: fps, baking) in one file."""
        return self.takes == RIG

    def side_paths(self, path: str | Path) -> list[Path]:
        """The files this format writes beside ``path`` (known before any work)."""
        return [Path(path).with_suffix(s) for s in self.side_suffixes]

    def load(self, which: str = "writer") -> Callable:
        """The format's writer (or reader) function."""
        ref = getattr(self, which)
        if ref is None:
            raise InvalidOutput(f"format '{self.name}' has no {which}")
        module, _, func = ref.partition(":")
        return getattr(importlib.import_module(module), func)


FORMATS: dict[str, Format] = {}


def register_format(name: str, extensions: tuple[str, ...], writer: str | None = None, reader: str | None = None,
                    takes: str = RIG, multi_lod: bool = False, side_suffixes: tuple[str, ...] = (),
                    units: tuple[str, ...] = ("cm",), options: tuple[str, ...] = (), mesh: bool = True) -> Format:
    """Add a format to the registry (later registrations replace earlier ones)."""
    fmt = Format(name, tuple(e.lower() for e in extensions), writer, reader, takes, multi_lod, side_suffixes,
                 tuple(units), tuple(options), mesh)
    FORMATS[name] = fmt
    return fmt


def writable(role: str = "writer") -> list[Format]:
    """Formats that have a ``role`` ("writer" or "reader"), in registration order."""
    return [f for f in FORMATS.values() if getattr(f, role)]


def format_for(path: str | Path | None = None, name: str | None = None, where: str = "",
               role: str = "writer") -> Format:
    """The format named ``name``, or the one with a ``role`` whose extension ``path`` has."""
    prefix = f"{where}: " if where else ""
    candidates = writable(role)
    if name:
        fmt = FORMATS.get(name)
        if fmt is None or fmt not in candidates:
            what = "unknown format" if fmt is None else ("no writer for" if role == "writer" else "no reader for")
            raise InvalidOutput(f"{prefix}{what} '{name}' (known: {', '.join(f.name for f in candidates)})")
        return fmt
    suffix = Path(path or "").suffix.lower()
    for fmt in candidates:
        if suffix in fmt.extensions:
            return fmt
    known = sorted({e for f in candidates for e in f.extensions})
    raise InvalidOutput(f"{prefix}{path}: cannot tell the format from '{suffix or '(no extension)'}' "
                        f"(known: {', '.join(known)}; or pass --format)")


# Rigged formats first: a bare .glb means the rigged glTF; the static one is "mesh-glb".
register_format("glb", (".glb",), writer="mhr_cli.formats.gltf.writer:write_glb", units=("m",))
register_format("gltf", (".gltf",), writer="mhr_cli.formats.gltf.writer:write_gltf", side_suffixes=(".bin",),
                units=("m",))
register_format("fbx", (".fbx",), writer="mhr_cli.formats.fbx.writer:write_fbx",
                reader="mhr_cli.formats.fbx.reader:read_fbx_asset", units=("cm", "m"))
register_format("usd", (".usda", ".usdc", ".usdz"), writer="mhr_cli.formats.usd:write_usd", multi_lod=True,
                units=("cm", "m"))
register_format("bvh", (".bvh",), writer="mhr_cli.formats.bvh:write_bvh", units=("cm", "m"),
                options=("units", "rotation_order"), mesh=False)
register_format("obj", (".obj",), writer="mhr_cli.formats.mesh:write_obj", takes=FRAMES, side_suffixes=(".mtl",))
register_format("ply", (".ply",), writer="mhr_cli.formats.mesh:write_ply", takes=FRAMES)
register_format("stl", (".stl",), writer="mhr_cli.formats.mesh:write_stl", takes=FRAMES)
register_format("mesh-glb", (".glb",), writer="mhr_cli.formats.mesh:write_mesh_glb", takes=FRAMES, units=("m",))
