"""Readers and writers, one module per format, behind a small registry (the meshio pattern).

A writer is ``write(path: Path, job: ExportJob) -> list[Path]`` (the files it wrote);
it must write atomically (``mhr_cli.io_utils.atomic_path``) and deterministically.
Modules are imported only when their format is used, so ``import formats`` stays cheap.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from mhr_cli.errors import InvalidOutput

if TYPE_CHECKING:
    from mhr_cli.model import Model
    from mhr_cli.params import Params


@dataclass
class ExportJob:
    """What a writer needs: the model (one per LOD), the parameters and the options."""

    models: dict[int, "Model"]        # LOD -> model; a single-LOD writer gets exactly one
    params: "Params"
    fps: float = 30.0
    bake_identity: bool = False       # identity + skeleton scale baked in, expressions stay live
    bake_correctives: bool = False    # animations: reproduce correctives per frame
    correctives: bool = True          # apply pose correctives at all
    extras: dict = field(default_factory=dict)  # provenance written into the file's metadata
    # optional: writers of long outputs (frame sequences) call it with the fraction done, 0..1
    progress: Callable[[float], None] | None = field(default=None, repr=False, compare=False)

    def report(self, fraction: float) -> None:
        """Tell the caller how far the writer is (no-op without a ``progress`` callback)."""
        if self.progress is not None:
            self.progress(min(1.0, max(0.0, float(fraction))))

    @property
    def model(self) -> "Model":
        """The model of a single-LOD job."""
        if len(self.models) != 1:
            raise InvalidOutput("this writer takes one LOD at a time")
        return next(iter(self.models.values()))


@dataclass(frozen=True)
class Format:
    name: str
    extensions: tuple[str, ...]
    writer: str | None = None   # "module:function", imported on first use
    reader: str | None = None
    multi_lod: bool = False     # can hold every LOD in one file (USD variant set)
    animated: bool = True       # can hold several frames in one file

    def load(self, which: str = "writer") -> Callable:
        ref = getattr(self, which)
        if ref is None:
            raise InvalidOutput(f"format '{self.name}' has no {which}")
        module, _, func = ref.partition(":")
        return getattr(importlib.import_module(module), func)


FORMATS: dict[str, Format] = {}


def register_format(name: str, extensions: tuple[str, ...], writer: str | None = None, reader: str | None = None,
                    multi_lod: bool = False, animated: bool = True) -> Format:
    """Add a format to the registry (later registrations replace earlier ones)."""
    fmt = Format(name, tuple(e.lower() for e in extensions), writer, reader, multi_lod, animated)
    FORMATS[name] = fmt
    return fmt


def format_for(path: str | Path, name: str | None = None) -> Format:
    """The format named ``name``, or the one whose extension ``path`` has."""
    if name:
        if name not in FORMATS:
            raise InvalidOutput(f"unknown format '{name}' (known: {', '.join(sorted(FORMATS))})")
        return FORMATS[name]
    suffix = Path(path).suffix.lower()
    for fmt in FORMATS.values():
        if suffix in fmt.extensions:
            return fmt
    known = sorted({e for f in FORMATS.values() for e in f.extensions})
    raise InvalidOutput(f"{path}: cannot tell the format from '{suffix or '(no extension)'}' (known: {', '.join(known)}; or pass --format)")


register_format("fbx", (".fbx",), reader="formats.fbx:read_fbx_rig", animated=False)
# Rigged formats first: a bare .glb means the rigged glTF; the static one is "mesh-glb".
register_format("glb", (".glb",), writer="formats.gltf:write_glb")
register_format("gltf", (".gltf",), writer="formats.gltf:write_gltf")
register_format("usd", (".usda", ".usdc", ".usdz"), writer="formats.usd:write_usd", multi_lod=True)
register_format("obj", (".obj",), writer="formats.mesh:write_obj", animated=False)
register_format("ply", (".ply",), writer="formats.mesh:write_ply", animated=False)
register_format("stl", (".stl",), writer="formats.mesh:write_stl", animated=False)
register_format("mesh-glb", (".glb",), writer="formats.mesh:write_mesh_glb", animated=False)
