"""Posed-mesh writers (OBJ, PLY, STL, static GLB) through trimesh.

Each frame of the parameters is evaluated with ``Model.evaluate`` (correctives included
unless the job turns them off) and written as one file; several frames give numbered files
``<stem>_0000<ext>`` … (all of them or none: they are renamed into place together).
Normals are smooth vertex normals of the posed surface computed on MHR's own topology;
where the model has UVs, vertices are split on UV seams (OBJ, PLY and GLB carry the UVs).
Units: OBJ/PLY/STL keep the model's centimetres (like the MHR FBX); GLB is in metres (glTF).
"""
from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from formats import ExportJob
from formats.meshdata import split_uv_seams, vertex_normals
from mhr_cli.errors import InvalidOutput
from mhr_cli.io_utils import atomic_path

SKIN_COLOR = [204, 158, 133, 255]


def frame_paths(path: Path, frames: int) -> list[Path]:
    """The output names: ``path`` for one frame, else ``<stem>_0000<ext>`` … (at least 4 digits)."""
    path = Path(path)
    if frames == 1:
        return [path]
    digits = max(4, len(str(frames - 1)))
    return [path.with_name(f"{path.stem}_{i:0{digits}d}{path.suffix}") for i in range(frames)]


def _meshes(job: ExportJob, file_type: str):  # noqa: ANN202
    """Yield one trimesh per frame (lazily, so long sequences are not all held in memory)."""
    import trimesh
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import PBRMaterial

    m = job.model.mesh
    with_uv = file_type != "stl" and m.uvs is not None
    topo = split_uv_seams(m.faces, m.num_vertices, m.uvs if with_uv else None, m.uv_faces if with_uv else None)
    scale = 0.01 if file_type == "glb" else 1.0
    for v in _posed_frames(job):
        v = v.astype(np.float64)
        n = vertex_normals(v, m.faces)  # on the unsplit topology: no shading seams at UV seams
        visual = None
        if with_uv:
            material = PBRMaterial(name="mhr_skin", baseColorFactor=SKIN_COLOR, metallicFactor=0.0,
                                   roughnessFactor=0.6)
            visual = TextureVisuals(uv=topo.uvs, material=material)
        yield trimesh.Trimesh(vertices=topo.expand(v) * scale, faces=topo.faces, vertex_normals=topo.expand(n),
                              visual=visual, process=False, validate=False)


def _posed_frames(job: ExportJob, block: int = 64):  # noqa: ANN202
    """Evaluated vertices frame by frame, ``block`` frames at a time (long sequences stay small in memory)."""
    p = job.params
    pick = lambda a, f0, f1: a if a.shape[0] == 1 else a[f0:f1]  # noqa: E731  (1|F rows)
    for f0 in range(0, p.num_frames, block):
        f1 = min(p.num_frames, f0 + block)
        posed = job.model.evaluate(pick(p.identity, f0, f1), pick(p.pose, f0, f1), pick(p.expression, f0, f1),
                                   correctives=job.correctives)
        yield from posed.vertices


def _export(mesh, file_type: str, header: str, mtl_name: str | None = None) -> tuple[bytes, dict[str, bytes]]:  # noqa: ANN001
    """The file's bytes and its side files (an OBJ's material library)."""
    from trimesh.exchange.obj import export_obj
    from trimesh.exchange.ply import export_ply
    from trimesh.exchange.stl import export_stl

    if file_type == "obj":
        has_uv = getattr(mesh.visual, "uv", None) is not None
        text, side = export_obj(mesh, include_normals=True, include_color=False, include_texture=has_uv,
                                write_texture=False, return_texture=True, mtl_name=mtl_name, header=header)
        return text.encode("utf-8"), dict(side or {})
    if file_type == "ply":
        return export_ply(mesh, encoding="binary", vertex_normal=True), {}
    if file_type == "stl":
        return export_stl(mesh), {}
    if file_type == "glb":
        return mesh.export(file_type="glb", include_normals=True), {}
    raise InvalidOutput(f"unknown mesh file type '{file_type}'")


def write_posed(path: Path, job: ExportJob, file_type: str) -> list[Path]:
    """Write every frame of ``job`` as a posed mesh of ``file_type``; returns the files written."""
    model = job.model
    frames = job.params.num_frames
    paths = frame_paths(Path(path), frames)
    header = (f"MHR LOD{model.lod} posed mesh, {'metres' if file_type == 'glb' else 'centimetres'}, Y up, "
              f"correctives {'on' if job.correctives and model.correctives is not None else 'off'}")
    mtl_name = f"{Path(path).stem}.mtl"  # one material library shared by every frame
    written = list(paths)
    try:
        with contextlib.ExitStack() as stack:
            # every frame goes to its own temporary file; they are renamed together at the end
            for i, (target, mesh) in enumerate(zip(paths, _meshes(job, file_type))):
                data, side = _export(mesh, file_type, header, mtl_name)
                stack.enter_context(atomic_path(target)).write_bytes(data)
                job.report((i + 1) / frames)
                if i == 0:
                    for name, content in sorted(side.items()):
                        side_path = Path(path).with_name(name)
                        stack.enter_context(atomic_path(side_path)).write_bytes(content)
                        written.append(side_path)
    except PermissionError as e:
        raise InvalidOutput(f"{path}: cannot write ({e.strerror})") from None
    return written


def write_obj(path: Path, job: ExportJob) -> list[Path]:
    """Posed Wavefront OBJ (v, vt, vn; centimetres) and its material library ``<stem>.mtl``."""
    return write_posed(path, job, "obj")


def write_ply(path: Path, job: ExportJob) -> list[Path]:
    """Posed binary PLY (positions, normals, UVs as s/t; centimetres)."""
    return write_posed(path, job, "ply")


def write_stl(path: Path, job: ExportJob) -> list[Path]:
    """Posed binary STL (centimetres)."""
    return write_posed(path, job, "stl")


def write_mesh_glb(path: Path, job: ExportJob) -> list[Path]:
    """Posed static GLB without rig (metres), written by trimesh."""
    return write_posed(path, job, "glb")
