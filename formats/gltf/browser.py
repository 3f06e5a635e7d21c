"""What a browser can draw: the morph-target limits of three.js on WebGL2, applied to a glTF scene.

three.js (``WebGLMorphtargets``) packs every morph target of a mesh into one float
``DataArrayTexture``: one layer per target, each layer ``vertices × (1 + has NORMAL targets)``
RGBA32F texels, so ``16 · V · (1 or 2) · N`` bytes for ``N`` targets on ``V`` vertices. When the
allocation fails, WebGL only logs a console warning (Chromium's ANGLE: "glTexStorage3D: Texture
total allocation size is too large") and the mesh is drawn with no morph at all. Measured in
Chromium 156 (SwiftShader): a 1.17 GB texture fails, 386 MB works; ANGLE caps one texture
allocation at 1 GiB. The layers are bounded by ``MAX_ARRAY_TEXTURE_LAYERS`` (2048 there and on
most desktop GPUs).

A scene over the byte limit with NORMAL targets keeps every POSITION target and drops the NORMAL
ones (the texture halves; positions stay exact, only the shading of morphed regions keeps the base
normals), with a warning; a scene over the limit even then, or with more targets than layers, is
refused with one ``error:`` line.
"""
from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

from mhr_cli.errors import InvalidOutput, MhrWarning

MAX_TEXTURE_BYTES = 1 << 30   # ANGLE's cap on one texture allocation (Chromium)
MAX_LAYERS = 2048             # MAX_ARRAY_TEXTURE_LAYERS in Chromium's ANGLE / SwiftShader and desktop GPUs
TEXEL_BYTES = 16              # RGBA32F


def morph_texture_bytes(vertices: int, targets: int, normals: bool) -> int:
    """Bytes of the morph texture three.js allocates for one mesh."""
    return TEXEL_BYTES * vertices * (2 if normals else 1) * targets


def fit_browser_limits(scene: Any, path: str | Path) -> Any:
    """``scene`` (a ``GltfScene``) kept inside three.js's morph-texture limits: as it is, or with its
    NORMAL targets dropped (a warning says so); raises ``InvalidOutput`` when it cannot fit."""
    V, N = len(scene.positions), len(scene.targets)
    if N == 0:
        return scene
    path = Path(path).name  # writers get a staging path; the file's name is what the user chose
    if N > MAX_LAYERS:
        raise InvalidOutput(
            f"{path}: {N} morph targets exceed the {MAX_LAYERS} texture layers WebGL2 browsers give three.js "
            f"(MAX_ARRAY_TEXTURE_LAYERS); a browser would draw no morph at all. Use fewer frames, or "
            f"--format fbx|usd (no such limit)")
    size = morph_texture_bytes(V, N, scene.morph_normals)
    if size <= MAX_TEXTURE_BYTES:
        return scene
    plain = morph_texture_bytes(V, N, False)
    if plain > MAX_TEXTURE_BYTES:
        per = max(1, MAX_TEXTURE_BYTES // morph_texture_bytes(V, 1, False))
        raise InvalidOutput(
            f"{path}: {N} morph targets on {V} vertices need a {plain / 2**30:.2f} GiB morph texture in three.js, "
            f"over the 1 GiB a browser allocates for one texture (at most {per} targets at this LOD); a browser "
            f"would draw no morph at all. Use a coarser --lod, fewer frames, or --format fbx|usd")
    warnings.warn(
        f"{path}: {N} morph targets with normals would need a {size / 2**30:.2f} GiB morph texture in three.js "
        f"(browsers allocate at most 1 GiB per texture): NORMAL deltas left out of the morph targets "
        f"({plain / 2**30:.2f} GiB; positions exact, morphed regions keep the base normals)", MhrWarning, stacklevel=2)
    return replace(scene, morph_normals=False)
