"""Posed-mesh writers (OBJ, PLY, STL, static GLB) through trimesh.

Each frame of the :class:`~mhr_cli.rigpose.PosedFrames` (evaluated by the core, block by
block) is written as one file; several frames give numbered files
``<stem>_0000<ext>`` … (all of them or none: they are renamed into place together).
Normals are smooth vertex normals of the posed surface computed on MHR's own topology;
where the model has UVs, vertices are split on UV seams (OBJ, PLY and GLB carry the UVs).
Units: OBJ/PLY/STL keep the model's centimetres (like the MHR FBX); GLB is in metres (glTF).
"""
from __future__ import annotations

import array
import contextlib
import io
import os
from pathlib import Path

import numpy as np

from mhr_cli import safeload
from mhr_cli.formats import Progress
from mhr_cli.formats.meshdata import split_uv_seams, vertex_normals
from mhr_cli.errors import InvalidAsset, InvalidOutput, short_value
from mhr_cli.files import atomic_path
from mhr_cli.rigpose import PosedFrames

SKIN_COLOR = [204, 158, 133, 255]


def frame_paths(path: Path, frames: int) -> list[Path]:
    """The output names: ``path`` for one frame, else ``<stem>_0000<ext>`` … (at least 4 digits)."""
    path = Path(path)
    if frames == 1:
        return [path]
    digits = max(4, len(str(frames - 1)))
    return [path.with_name(f"{path.stem}_{i:0{digits}d}{path.suffix}") for i in range(frames)]


def _meshes(frames: PosedFrames, file_type: str):  # noqa: ANN202
    """Yield one trimesh per frame (lazily, so long sequences are not all held in memory)."""
    import trimesh
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import PBRMaterial

    with_uv = file_type != "stl" and frames.uvs is not None
    topo = split_uv_seams(frames.faces, frames.num_vertices, frames.uvs if with_uv else None,
                          frames.uv_faces if with_uv else None)
    scale = 0.01 if file_type == "glb" else 1.0
    for v in frames.vertices():
        v = v.astype(np.float64)
        n = vertex_normals(v, frames.faces)  # on the unsplit topology: no shading seams at UV seams
        visual = None
        if with_uv:
            material = PBRMaterial(name="mhr_skin", baseColorFactor=SKIN_COLOR, metallicFactor=0.0,
                                   roughnessFactor=0.6)
            visual = TextureVisuals(uv=topo.uvs, material=material)
        yield trimesh.Trimesh(vertices=topo.expand(v) * scale, faces=topo.faces, vertex_normals=topo.expand(n),
                              visual=visual, process=False, validate=False)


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


def write_posed(path: Path, frames: PosedFrames, file_type: str, progress: Progress | None = None) -> list[Path]:
    """Write every frame as a posed mesh of ``file_type``; returns the files written."""
    count = frames.num_frames
    paths = frame_paths(Path(path), count)
    header = (f"MHR LOD{frames.lod} posed mesh, {'metres' if file_type == 'glb' else 'centimetres'}, Y up, "
              f"correctives {'on' if frames.correctives else 'off'}")
    mtl_name = f"{Path(path).stem}.mtl"  # one material library shared by every frame
    written = list(paths)
    try:
        with contextlib.ExitStack() as stack:
            # every frame goes to its own temporary file; they are renamed together at the end
            for i, (target, mesh) in enumerate(zip(paths, _meshes(frames, file_type))):
                data, side = _export(mesh, file_type, header, mtl_name)
                stack.enter_context(atomic_path(target)).write_bytes(data)
                if progress is not None:
                    progress((i + 1) / count)
                if i == 0:
                    for name, content in sorted(side.items()):
                        side_path = Path(path).with_name(name)
                        stack.enter_context(atomic_path(side_path)).write_bytes(content)
                        written.append(side_path)
    except PermissionError as e:
        raise InvalidOutput(f"{path}: cannot write ({e.strerror})") from None
    return written


def write_obj(path: Path, frames: PosedFrames, progress: Progress | None = None) -> list[Path]:
    """Posed Wavefront OBJ (v, vt, vn; centimetres) and its material library ``<stem>.mtl``."""
    return write_posed(path, frames, "obj", progress)


def write_ply(path: Path, frames: PosedFrames, progress: Progress | None = None) -> list[Path]:
    """Posed binary PLY (positions, normals, UVs as s/t; centimetres)."""
    return write_posed(path, frames, "ply", progress)


def write_stl(path: Path, frames: PosedFrames, progress: Progress | None = None) -> list[Path]:
    """Posed binary STL (centimetres)."""
    return write_posed(path, frames, "stl", progress)


def write_mesh_glb(path: Path, frames: PosedFrames, progress: Progress | None = None) -> list[Path]:
    """Posed static GLB without rig (metres), written by trimesh."""
    return write_posed(path, frames, "glb", progress)


# -- reading ---------------------------------------------------------------------------

MAX_OBJ_INDEX = 2**31 - 1
# Bounds of a mesh read as an input (``mhr mapping build``, fit targets): beyond them a file is not
# a body mesh, and reading or mapping it would only exhaust time and memory.
MAX_MESH_BYTES = 512 << 20        # an .obj/.ply file
MAX_MESH_VERTICES = 2_000_000
MAX_MESH_TRIANGLES = 4_000_000    # after fan triangulation
MAX_FACE_CORNERS = 256            # corners of one polygon
MAX_LINE = 1 << 16                # characters of one OBJ line (comments excepted)
MAX_COORDINATE = 1e6              # |x|, |y|, |z| in the mesh's unit (cm: 10 km)


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """An OBJ's ``v`` positions in file order and its faces fan-triangulated, on those positions
    (texture and normal indices ignored: the vertex order is the file's, whatever its UV seams).

    Bounded before the work: a regular file of at most :data:`MAX_MESH_BYTES`, lines of at most
    :data:`MAX_LINE` characters, faces of at most :data:`MAX_FACE_CORNERS` corners, at most
    :data:`MAX_MESH_VERTICES` vertices and :data:`MAX_MESH_TRIANGLES` triangles (read line by
    line into packed arrays)."""
    verts = array.array("d")
    faces = array.array("q")
    nv = 0
    with _open_bounded(path) as fh:
        text = io.TextIOWrapper(fh, encoding="utf-8", errors="replace", newline=None)
        n = 0
        while line := text.readline(MAX_LINE + 1):   # never more than a line's cap in memory
            n += 1
            if len(line) > MAX_LINE and not line.endswith("\n"):
                if line.lstrip()[:1] != "#":
                    raise InvalidAsset(f"{path}: line {n} is longer than {MAX_LINE} characters")
                while len(line) > MAX_LINE and not line.endswith("\n"):   # the rest of a long comment
                    line = text.readline(MAX_LINE + 1)
                continue
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                if nv >= MAX_MESH_VERTICES:
                    raise InvalidAsset(f"{path}: line {n}: more than {MAX_MESH_VERTICES} vertices")
                try:
                    xyz = [float(x) for x in parts[1:4]]
                except ValueError:
                    raise InvalidAsset(f"{path}: line {n}: a vertex needs 3 numbers") from None
                if len(xyz) != 3:
                    raise InvalidAsset(f"{path}: line {n}: a vertex needs 3 numbers")
                verts.extend(xyz)
                nv += 1
            elif parts[0] == "f":
                corners = len(parts) - 1
                if corners > MAX_FACE_CORNERS:
                    raise InvalidAsset(f"{path}: line {n}: a face of {corners} corners (at most {MAX_FACE_CORNERS})")
                if len(faces) // 3 + corners - 2 > MAX_MESH_TRIANGLES:
                    raise InvalidAsset(f"{path}: line {n}: more than {MAX_MESH_TRIANGLES} triangles")
                idx = []
                for token in parts[1:]:
                    head = token.split("/")[0]
                    try:
                        k = int(head) if len(head) <= 12 else MAX_OBJ_INDEX + 1
                    except ValueError:
                        raise InvalidAsset(f"{path}: line {n}: bad face index {short_value(token, 20)}") from None
                    if k == 0 or abs(k) > MAX_OBJ_INDEX:
                        raise InvalidAsset(f"{path}: line {n}: face index {short_value(head, 20)} out of range")
                    idx.append(k - 1 if k > 0 else nv + k)  # 1-based, or relative when negative
                if len(idx) < 3:
                    raise InvalidAsset(f"{path}: line {n}: a face needs 3 vertices")
                for i in range(1, len(idx) - 1):
                    faces.extend((idx[0], idx[i], idx[i + 1]))
    v = np.frombuffer(verts, np.float64).reshape(-1, 3).copy()
    f = np.frombuffer(faces, np.int64).reshape(-1, 3).copy() if len(faces) else None
    if f is not None and ((f < 0) | (f >= len(v))).any():
        bad = int(np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))[0])
        raise InvalidAsset(f"{path}: face {bad} names a vertex outside the file's {len(v)} vertices")
    return v, f


def _open_bounded(path: Path):  # noqa: ANN202 (a binary file object)
    """A mesh file opened for reading: a regular file (a FIFO or device is refused, never waited
    on) of at most :data:`MAX_MESH_BYTES`."""
    try:
        fh = safeload.open_regular(path, InvalidAsset, "mesh file")
    except FileNotFoundError:
        raise InvalidAsset(f"{path}: mesh file not found") from None
    except IsADirectoryError:
        raise InvalidAsset(f"{path}: is a folder, not a mesh file") from None
    except OSError as e:
        raise InvalidAsset(f"{path}: cannot read ({e.strerror or e})") from None
    size = os.fstat(fh.fileno()).st_size
    if size > MAX_MESH_BYTES:
        fh.close()
        raise InvalidAsset(f"{path}: mesh file of {size} bytes is over the limit of {MAX_MESH_BYTES} bytes")
    return fh


def check_mesh(path: Path, v: np.ndarray, f: np.ndarray | None, need_faces: bool) -> None:
    """The bounds every input mesh keeps, whatever its format: (V, 3) finite vertices within
    ±:data:`MAX_COORDINATE`, at most :data:`MAX_MESH_VERTICES`; (T, 3) faces on them, at most
    :data:`MAX_MESH_TRIANGLES` (when ``need_faces``)."""
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InvalidAsset(f"{path}: vertices have shape {v.shape}; expected (V, 3)")
    if len(v) > MAX_MESH_VERTICES:
        raise InvalidAsset(f"{path}: {len(v)} vertices, more than {MAX_MESH_VERTICES}")
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(v) <= MAX_COORDINATE).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        what = "is not finite" if not np.isfinite(v[i]).all() else f"is beyond ±{MAX_COORDINATE:g}"
        raise InvalidAsset(f"{path}: vertex {i} {what} ({short_value(v[i].tolist(), 80)})")
    if not need_faces:
        return
    if f is None or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InvalidAsset(f"{path}: needs triangle faces (T, 3)")
    if len(f) > MAX_MESH_TRIANGLES:
        raise InvalidAsset(f"{path}: {len(f)} triangles, more than {MAX_MESH_TRIANGLES}")
    if f.min() < 0 or f.max() >= len(v):
        raise InvalidAsset(f"{path}: faces refer to vertex {int(f.max()) if f.max() >= len(v) else int(f.min())} "
                           f"but there are {len(v)}")


def read_mesh(path: str | Path, need_faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (and faces) of ``.obj``/``.ply`` (trimesh, unprocessed) or ``.npz``, checked by
    :func:`check_mesh` (regular files only, sizes and counts bounded).

    An ``.npz`` may hold ``vertices``/``faces`` or an SMPL-family model's ``v_template``/``f``.
    """
    p = Path(path)
    if not p.is_file():
        raise InvalidAsset(f"{p}: mesh file {safeload.not_a_file(p)}")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        files = safeload.npz_members(p, InvalidAsset)
        vk = "vertices" if "vertices" in files else ("v_template" if "v_template" in files else None)
        fk = "faces" if "faces" in files else ("f" if "f" in files else None)
        if vk is None:
            raise InvalidAsset(f"{p}: no 'vertices' (or 'v_template') array (has {safeload.clip(files)})")
        z = safeload.read_npz_arrays(p, InvalidAsset, [k for k in (vk, fk) if k], [vk])
        try:
            v = np.asarray(z[vk], np.float64)
            f = None if fk is None else np.asarray(z[fk], np.int64)
        except (TypeError, ValueError, OverflowError):
            raise InvalidAsset(f"{p}: vertices/faces are not numeric arrays") from None
        if v.ndim == 3 and v.shape[0] == 1:
            v = v[0]
    elif suffix == ".obj":
        v, f = read_obj(p)  # in file order: trimesh would split vertices on UV seams
    elif suffix in (".ply", ".off", ".stl", ".glb"):
        import trimesh  # noqa: PLC0415 (heavy; only mesh files need it)

        with _open_bounded(p) as fh:
            data = fh.read(MAX_MESH_BYTES + 1)
        try:
            mesh = trimesh.load(io.BytesIO(data), file_type=suffix[1:], process=False, force="mesh")
            v = np.asarray(mesh.vertices, np.float64)
            f = np.asarray(mesh.faces, np.int64) if len(mesh.faces) else None
        except Exception as e:  # noqa: BLE001 (trimesh raises many kinds)
            raise InvalidAsset(f"{p}: cannot read mesh ({safeload.clip(e, 120)})") from None
    else:
        raise InvalidAsset(f"{p}: unsupported mesh type '{p.suffix}' (use .obj, .ply or .npz)")
    check_mesh(p, v, f, need_faces)
    return v, f
