"""Posed-mesh writers (OBJ, PLY, STL, static GLB).

Each frame of the :class:`~mhr_cli.rigpose.PosedFrames` (evaluated by the core, block by
block) is written as one file; several frames give numbered files
``<stem>_0000<ext>`` … (all of them or none: they are renamed into place together).
Normals are smooth vertex normals of the posed surface computed on MHR's own topology.

OBJ and PLY keep MHR's vertices: one position (and normal) per model vertex, in the model's
order, so a file reads back as ``(V, 3)`` targets (``mhr fit --vertices f.obj``) and its vertex
``i`` is MHR's vertex ``i``. UVs travel as MHR stores them, per face corner: an OBJ's ``vt``
list with its own indices (``f v/vt/vn``), a PLY's per-face ``texcoord`` lists (the convention
of MeshLab, trimesh and assimp). Static GLB (glTF holds one UV per vertex) is split on UV
seams; STL has no UVs. Units: OBJ/PLY/STL keep the model's centimetres (like the MHR FBX);
GLB is in metres (glTF).
"""
from __future__ import annotations

import array
import contextlib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from mhr_cli import safeload
from mhr_cli.formats import Progress
from mhr_cli.formats.meshdata import SplitTopology, split_uv_seams, vertex_normals
from mhr_cli.errors import InvalidAsset, InvalidOutput, short_value
from mhr_cli.files import atomic_path
from mhr_cli.rigpose import PosedFrames

SKIN_COLOR = [204, 158, 133, 255]
MATERIAL = "mhr_skin"


def frame_paths(path: Path, frames: int) -> list[Path]:
    """The output names: ``path`` for one frame, else ``<stem>_0000<ext>`` … (at least 4 digits)."""
    path = Path(path)
    if frames == 1:
        return [path]
    digits = max(4, len(str(frames - 1)))
    return [path.with_name(f"{path.stem}_{i:0{digits}d}{path.suffix}") for i in range(frames)]


@dataclass
class Topology:
    """What every frame of a sequence shares: MHR's faces and its per-corner UVs, with the encoded
    parts of the files that do not change between frames (built on first use)."""

    faces: np.ndarray             # (T, 3) int
    uvs: np.ndarray | None        # (U, 2) float32, v up
    uv_faces: np.ndarray | None   # (T, 3) int
    num_vertices: int
    _cache: dict = field(default_factory=dict, repr=False)

    def split(self) -> SplitTopology:
        """One vertex per (vertex, uv) pair: what a per-vertex-UV format (glTF) needs."""
        if "split" not in self._cache:
            self._cache["split"] = split_uv_seams(self.faces, self.num_vertices, self.uvs, self.uv_faces)
        return self._cache["split"]

    def obj_tail(self) -> str:
        """The OBJ's ``vt`` list, material and faces (``f v/vt/vn``, 1-based)."""
        if "obj" not in self._cache:
            f = np.asarray(self.faces, np.int64) + 1
            parts = []
            if self.uvs is not None:
                uv = np.asarray(self.uvs, np.float64)
                parts.append(("vt %.8f %.8f\n" * len(uv)) % tuple(uv.ravel()))
                t = np.asarray(self.uv_faces, np.int64) + 1
                corners = np.stack([f, t, f], axis=2).reshape(len(f), 9)
                face_fmt = "f %d/%d/%d %d/%d/%d %d/%d/%d\n"
                parts.append(f"usemtl {MATERIAL}\n")
            else:
                corners = np.stack([f, f], axis=2).reshape(len(f), 6)
                face_fmt = "f %d//%d %d//%d %d//%d\n"
            parts.append((face_fmt * len(f)) % tuple(corners.ravel().tolist()))
            self._cache["obj"] = "".join(parts)
        return self._cache["obj"]

    def ply_faces(self) -> tuple[str, bytes]:
        """The PLY face element: its header lines and its binary records (indices, per-corner UVs)."""
        if "ply" not in self._cache:
            T = len(self.faces)
            fields = [("n", "u1"), ("vertex_indices", "<i4", (3,))]
            header = "element face %d\nproperty list uchar int vertex_indices\n" % T
            if self.uvs is not None:
                fields += [("m", "u1"), ("texcoord", "<f4", (6,))]
                header += "property list uchar float texcoord\n"
            rec = np.zeros(T, dtype=np.dtype(fields))
            rec["n"] = 3
            rec["vertex_indices"] = self.faces
            if self.uvs is not None:
                rec["m"] = 6
                rec["texcoord"] = np.asarray(self.uvs, np.float32)[np.asarray(self.uv_faces)].reshape(T, 6)
            self._cache["ply"] = (header, rec.tobytes())
        return self._cache["ply"]


@dataclass
class PosedSurface:
    """One frame: MHR's vertices (cm, float64) and smooth normals, on the sequence's topology."""

    vertices: np.ndarray  # (V, 3)
    normals: np.ndarray   # (V, 3)
    topology: Topology


def _meshes(frames: PosedFrames, file_type: str) -> Iterator[PosedSurface]:
    """One surface per frame (lazily, so long sequences are not all held in memory)."""
    with_uv = file_type != "stl" and frames.uvs is not None and frames.uv_faces is not None
    topo = Topology(np.asarray(frames.faces), frames.uvs if with_uv else None,
                    frames.uv_faces if with_uv else None, frames.num_vertices)
    for v in frames.vertices():
        v = v.astype(np.float64)
        yield PosedSurface(v, vertex_normals(v, frames.faces), topo)


def _obj(surface: PosedSurface, header: str, mtl_name: str | None) -> tuple[bytes, dict[str, bytes]]:
    v, n = surface.vertices, surface.normals
    head = f"# {header}\n" + (f"mtllib {mtl_name}\n" if mtl_name else "")
    text = (head + ("v %.8f %.8f %.8f\n" * len(v)) % tuple(v.ravel().tolist())
            + ("vn %.8f %.8f %.8f\n" * len(n)) % tuple(n.ravel().tolist()) + surface.topology.obj_tail())
    side = {}
    if mtl_name:
        kd = " ".join(f"{c / 255:.8f}" for c in SKIN_COLOR[:3])
        side[mtl_name] = (f"# {header}\n\nnewmtl {MATERIAL}\nKa 0.40000000 0.40000000 0.40000000\nKd {kd}\n"
                          "Ks 0.40000000 0.40000000 0.40000000\nNs 13.43209877\n").encode("utf-8")
    return text.encode("utf-8"), side


def _ply(surface: PosedSurface, header: str) -> bytes:
    face_header, face_data = surface.topology.ply_faces()
    V = len(surface.vertices)
    head = ("ply\nformat binary_little_endian 1.0\ncomment %s\nelement vertex %d\n" % (header, V)
            + "".join(f"property float {c}\n" for c in ("x", "y", "z", "nx", "ny", "nz"))
            + face_header + "end_header\n")
    verts = np.concatenate([surface.vertices, surface.normals], axis=1).astype("<f4")
    return head.encode("ascii") + verts.tobytes() + face_data


def _trimesh(surface: PosedSurface, file_type: str):  # noqa: ANN202
    """STL (MHR's vertices) and GLB (split on UV seams, with the UVs) go through trimesh."""
    import trimesh
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import PBRMaterial

    topo = surface.topology
    if file_type == "stl" or topo.uvs is None:
        return trimesh.Trimesh(vertices=surface.vertices * (0.01 if file_type == "glb" else 1.0), faces=topo.faces,
                               vertex_normals=surface.normals, process=False, validate=False)
    split = topo.split()
    material = PBRMaterial(name=MATERIAL, baseColorFactor=SKIN_COLOR, metallicFactor=0.0, roughnessFactor=0.6)
    return trimesh.Trimesh(vertices=split.expand(surface.vertices) * 0.01, faces=split.faces,
                           vertex_normals=split.expand(surface.normals),
                           visual=TextureVisuals(uv=split.uvs, material=material), process=False, validate=False)


def _export(surface: PosedSurface, file_type: str, header: str,
            mtl_name: str | None = None) -> tuple[bytes, dict[str, bytes]]:
    """The file's bytes and its side files (an OBJ's material library)."""
    if file_type == "obj":
        return _obj(surface, header, mtl_name if surface.topology.uvs is not None else None)
    if file_type == "ply":
        return _ply(surface, header), {}
    if file_type == "stl":
        from trimesh.exchange.stl import export_stl

        return export_stl(_trimesh(surface, "stl")), {}
    if file_type == "glb":
        return _trimesh(surface, "glb").export(file_type="glb", include_normals=True), {}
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
    """Posed Wavefront OBJ (MHR's vertices as ``v``/``vn``, UVs as ``vt`` with their own indices;
    centimetres) and its material library ``<stem>.mtl`` (when the model has UVs)."""
    return write_posed(path, frames, "obj", progress)


def write_ply(path: Path, frames: PosedFrames, progress: Progress | None = None) -> list[Path]:
    """Posed binary PLY (MHR's vertices with normals, UVs as per-face ``texcoord`` lists; centimetres)."""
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


def _obj_face(parts: list[str], path: Path, n: int, nv: int) -> list[int]:
    """An OBJ ``f`` line (``parts``, line ``n``, after ``nv`` vertices) fan-triangulated into
    0-based position indices."""
    corners = len(parts) - 1
    if corners > MAX_FACE_CORNERS:
        raise InvalidAsset(f"{path}: line {n}: a face of {corners} corners (at most {MAX_FACE_CORNERS})")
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
    return [c for i in range(1, len(idx) - 1) for c in (idx[0], idx[i], idx[i + 1])]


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
                tris = _obj_face(parts, path, n, nv)
                if (len(faces) + len(tris)) // 3 > MAX_MESH_TRIANGLES:
                    raise InvalidAsset(f"{path}: line {n}: more than {MAX_MESH_TRIANGLES} triangles")
                faces.extend(tris)
    v = np.frombuffer(verts, np.float64).reshape(-1, 3).copy()
    f = np.frombuffer(faces, np.int64).reshape(-1, 3).copy() if len(faces) else None
    if f is not None and ((f < 0) | (f >= len(v))).any():
        bad = int(np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))[0])
        raise InvalidAsset(f"{path}: face {bad} names a vertex outside the file's {len(v)} vertices")
    return v, f


def _open_bounded(path: Path):  # noqa: ANN202 (a binary file object)
    """A mesh file opened for reading: a regular file (a FIFO or device is refused, never waited
    on) of at most :data:`MAX_MESH_BYTES`."""
    return safeload.open_bounded(path, InvalidAsset, "mesh file", MAX_MESH_BYTES)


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


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A PLY's vertex element in file order and its faces (per-face UVs do not split the vertices)."""
    from trimesh.exchange.ply import load_ply  # noqa: PLC0415 (heavy; only mesh files need it)

    try:
        with _open_bounded(path) as fh:
            data = load_ply(fh, fix_texture=False)
    except InvalidAsset:
        raise
    except Exception as e:  # noqa: BLE001 (trimesh raises many kinds)
        raise InvalidAsset(f"{path}: not a readable PLY file ({safeload.clip(e, 120)})") from None
    v = np.asarray(data.get("vertices", np.zeros((0, 3))), np.float64)
    faces = data.get("faces")
    f = np.asarray(faces, np.int64) if faces is not None and len(faces) else None
    return v, f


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
    elif suffix == ".ply":
        v, f = _read_ply(p)
    elif suffix in (".off", ".stl", ".glb"):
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
