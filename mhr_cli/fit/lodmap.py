"""Vertex maps between topologies, chained through an assets folder's LOD mappings.

A :class:`VertexMap` carries values from a source mesh's vertices to a target's (barycentric
mappings, :mod:`mhr_cli.formats.mapping`, applied in turn, then a unit scale). Fitting uses it to
bring LOD1 values (weights, SMPL-family targets) to the model's LOD through
``lod_mappings/lod1_to_lod{N}_mapping.npz``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhr_cli.assets import load_model
from mhr_cli.errors import InvalidAsset
from mhr_cli.formats.mapping import Mapping, load_mapping
from mhr_cli.formats.mesh import read_mesh
from mhr_cli.model import Model


def assets_folder(model: Model) -> Path | None:
    a = model.sources.get("assets")
    return Path(a) if a else None


def lod1_faces(folder: Path) -> np.ndarray:
    """LOD1 triangles of an assets folder (``lod1.fbx``, else MHR's ``lod1_rest_face_mask.ply``)."""
    if (folder / "lod1.fbx").is_file():
        return load_model(folder, 1, correctives=False).faces
    ply = folder / "lod1_rest_face_mask.ply"
    if ply.is_file():
        return read_mesh(ply)[1]
    raise InvalidAsset(f"{folder}: the mapping targets LOD1, but the folder has no lod1.fbx (or "
                       "lod1_rest_face_mask.ply) to chain it to another LOD")


@dataclass
class VertexMap:
    """Source vertices (..., Vs, 3) → target vertices (..., Vt, 3), with unit scaling."""

    steps: list[tuple[Mapping, np.ndarray]]
    scale: float
    description: str

    def __call__(self, verts: np.ndarray) -> np.ndarray:
        out = np.asarray(verts, np.float64)
        for m, faces in self.steps:
            out = m.apply(faces, out)
        return out * self.scale


def check_mapping(m: Mapping, path: Path, num_source_faces: int, what: str) -> Mapping:
    if m.triangle_ids.size and m.triangle_ids.max() >= num_source_faces:
        raise InvalidAsset(f"{path}: refers to triangle {int(m.triangle_ids.max())} but {what} has "
                           f"{num_source_faces} triangles (a mapping for another mesh?)")
    return m


def lod1_to_model_map(model: Model) -> VertexMap | None:
    """LOD1 values → the model's LOD through the assets folder's ``lod_mappings`` (None if unavailable)."""
    folder = assets_folder(model)
    if folder is None or model.lod == 1:
        return None
    chain = folder / "lod_mappings" / f"lod1_to_lod{model.lod}_mapping.npz"
    if not chain.is_file():
        return None
    faces1 = lod1_faces(folder)
    m = check_mapping(load_mapping(chain), chain, len(faces1), "LOD1")
    return VertexMap([(m, faces1)], 1.0, chain.name) if m.num_targets == model.mesh.num_vertices else None
