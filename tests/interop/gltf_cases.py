"""glTF export cases shared by the third-party reader tests (assimp, three.js): each writes a GLB
with the product's writer and knows what ``mhr eval`` (``Model.evaluate``) says it should show."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pygltflib

from mhr_cli.formats.gltf.writer import write_glb, write_gltf
from mhr_cli.model import Model
from mhr_cli.params import Params, load_params
from tests.export_helpers import rig
from tests.gltf_reader import GltfFile


@dataclass
class GlbCase:
    name: str
    model: Model
    params: Params
    options: dict = field(default_factory=dict)
    path: Path | None = None
    suffix: str = ".glb"    # ".gltf": JSON + external .bin

    @property
    def fps(self) -> float:
        return self.params.fps or 30.0

    @property
    def frames(self) -> int:
        return self.params.num_frames

    @property
    def animated(self) -> bool:
        return self.params.num_frames > 1

    def times(self) -> list[float | None]:
        """Seconds of each frame (``None``: the file's static pose)."""
        return [f / self.fps for f in range(self.frames)] if self.animated else [None]

    def expected_cm(self) -> np.ndarray:
        """(F, V, 3) MHR vertices in cm: what the file must show (animations drop correctives
        unless baked, single poses bake them into the base shape)."""
        p = self.params
        correctives = self.options.get("correctives", True) and (not self.animated or
                                                                 self.options.get("bake_correctives", False))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return self.model.evaluate(p.identity, p.pose, p.expression, correctives=correctives).vertices

    def write(self, folder: Path) -> Path:
        self.path = folder / f"{self.name}{self.suffix}"
        job = rig({self.model.lod: self.model}, self.params, fps=self.fps, **self.options)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            (write_gltf if self.suffix == ".gltf" else write_glb)(self.path, job)
        return self.path

    def mhr_vertex(self) -> np.ndarray:
        """``_MHR_VERTEX`` of the file's vertices, read independently of any third-party tool."""
        return GltfFile(self.path).attribute("_MHR_VERTEX")[:, 0].astype(np.int64)


def sam3d(outputs: dict, name: str = "img_subj00") -> Params:
    """A real SAM 3D Body estimate (signed identity and expressions, some above 1)."""
    s = outputs[name]
    return Params(s["shape_params"][None].astype(np.float64), s["mhr_model_params"][None].astype(np.float64),
                  s["expr_params"][None].astype(np.float64), None, name)


def animation(model: Model, target: Params, frames: int = 4, fps: float = 24.0, seed: int = 0,
              identity: bool = True) -> Params:
    """Rest → ``target`` pose over ``frames``, skeleton scale held, expressions in [0, 0.8] changing.
    ``identity=False`` zeroes the identity (so every morph weight is non-negative)."""
    s = np.linspace(0.0, 1.0, frames)[:, None]
    pose = target.pose * s
    mask = model.definition.scale_mask()
    pose[:, mask] = target.pose[:, mask]
    expr = np.random.default_rng(seed).uniform(0.0, 0.8, (frames, model.mesh.expression_shapes.shape[0]))
    ident = target.identity if identity else np.zeros_like(target.identity)
    return Params(ident, pose, expr, fps=fps, source="animation")


def rest(model: Model) -> Params:
    return load_params(None, model)


def fill_null_accessors(src: Path, dst: Path) -> int:
    """Copy a GLB, giving every accessor with neither bufferView nor sparse (valid glTF: all
    zeros) an explicit zero-filled bufferView, the form assimp 5.2 accepts. Returns how many."""
    g = pygltflib.GLTF2().load(str(src))
    blob = bytearray(g.binary_blob())
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
    size_of = {5126: 4, 5125: 4, 5123: 2, 5122: 2, 5121: 1, 5120: 1}
    n = 0
    for acc in g.accessors:
        if acc.bufferView is None and acc.sparse is None:
            while len(blob) % 4:
                blob.append(0)
            nbytes = acc.count * width[acc.type] * size_of[acc.componentType]
            g.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=nbytes))
            blob.extend(bytes(nbytes))
            acc.bufferView, acc.byteOffset = len(g.bufferViews) - 1, 0
            n += 1
    while len(blob) % 4:
        blob.append(0)
    g.buffers[0].byteLength = len(blob)
    g.set_binary_blob(bytes(blob))
    g.save(str(dst))
    return n


def null_accessors(path: Path) -> list[int]:
    """Accessors with neither bufferView nor sparse (what assimp 5.2 refuses)."""
    g = pygltflib.GLTF2().load(str(path))
    return [i for i, a in enumerate(g.accessors) if a.bufferView is None and a.sparse is None]
