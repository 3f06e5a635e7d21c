"""Posed-mesh writers (OBJ, PLY, STL, static GLB): geometry read back by third-party readers."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mhr_cli.formats.mesh import frame_paths, write_mesh_glb, write_obj, write_ply, write_stl
from tests.export_helpers import frames, random_params, validate, with_correctives
from tests.gltf_reader import GltfFile

WRITERS = {"obj": (write_obj, 1.0), "ply": (write_ply, 1.0), "stl": (write_stl, 1.0), "glb": (write_mesh_glb, 0.01)}
TOL_CM = 1e-2  # 1e-4 m


def _read_points(path: Path, kind: str) -> np.ndarray:
    """Vertex positions as a third-party reader sees them (model units of the file)."""
    if kind == "glb":
        f = GltfFile(path)
        return f.attribute("POSITION")
    if kind == "ply":  # trimesh's PLY parser (its loader would need Pillow for the UV material)
        from trimesh.exchange.ply import load_ply

        with open(path, "rb") as fh:
            return np.asarray(load_ply(fh)["vertices"], np.float64)
    mesh = trimesh.load(path, process=False, force="mesh")
    return np.asarray(mesh.vertices, np.float64)


def _same_point_sets(got: np.ndarray, expected: np.ndarray, tol: float) -> None:
    """Every exported vertex is an evaluated vertex and every evaluated vertex is exported."""
    d_got, _ = cKDTree(expected).query(got)
    d_exp, _ = cKDTree(got).query(expected)
    assert d_got.max() < tol and d_exp.max() < tol, (d_got.max(), d_exp.max())


@pytest.fixture(scope="module")
def corr_model(lod6_model, reference_dir):  # noqa: ANN001, ANN201
    return with_correctives(lod6_model, reference_dir)


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_posed_mesh_matches_evaluate(corr_model, tmp_path, kind) -> None:  # noqa: ANN001
    writer, unit = WRITERS[kind]
    params = random_params(corr_model, frames=1, seed=11)
    files = writer(tmp_path / f"body.{kind}", frames(corr_model, params))
    assert files[0] == tmp_path / f"body.{kind}"
    assert [f.name for f in files[1:]] == (["body.mtl"] if kind == "obj" else [])
    expected = corr_model.evaluate(params.identity, params.pose, params.expression).vertices[0].astype(np.float64)
    plain = corr_model.evaluate(params.identity, params.pose, params.expression, correctives=False).vertices[0]
    assert np.abs(expected - plain).max() > 0.1, "the case exercises the correctives"
    _same_point_sets(_read_points(files[0], kind) / unit, expected, TOL_CM)


def _obj_lines(text: str, key: str) -> list[list[str]]:
    return [line.split()[1:] for line in text.splitlines() if line.startswith(key + " ")]


def test_obj_keeps_mhr_vertices_with_separate_uv_indices(lod6_model, tmp_path) -> None:  # noqa: ANN001
    """One ``v``/``vn`` per model vertex in MHR's order; UVs as MHR stores them, per face corner."""
    params = random_params(lod6_model, 1)
    path = write_obj(tmp_path / "a.obj", frames(lod6_model, params))[0]
    text = path.read_text()
    m = lod6_model.mesh
    v = np.array(_obj_lines(text, "v"), np.float64)
    expected = lod6_model.evaluate(params.identity, params.pose, params.expression).vertices[0]
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-6)   # position i is MHR's vertex i
    n = np.array(_obj_lines(text, "vn"), np.float64)
    assert len(n) == m.num_vertices
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    vt = np.array(_obj_lines(text, "vt"), np.float64)
    np.testing.assert_allclose(vt, m.uvs, rtol=0, atol=1e-7)
    corners = np.array([[c.split("/") for c in f] for f in _obj_lines(text, "f")], np.int64) - 1  # (T, 3, 3)
    np.testing.assert_array_equal(corners[..., 0], m.faces)
    np.testing.assert_array_equal(corners[..., 1], m.uv_faces)
    np.testing.assert_array_equal(corners[..., 2], m.faces)
    assert "mtllib a.mtl" in text and "usemtl mhr_skin" in text and "newmtl mhr_skin" in (tmp_path / "a.mtl").read_text()


def test_ply_keeps_mhr_vertices_with_per_face_uvs(lod6_model, tmp_path) -> None:  # noqa: ANN001
    from trimesh.exchange.ply import load_ply

    params = random_params(lod6_model, 1, seed=3)
    path = write_ply(tmp_path / "a.ply", frames(lod6_model, params))[0]
    m = lod6_model.mesh
    with open(path, "rb") as fh:
        raw = load_ply(fh, fix_texture=False)
    expected = lod6_model.evaluate(params.identity, params.pose, params.expression).vertices[0]
    np.testing.assert_array_equal(raw["vertices"], expected)        # float32, MHR's order
    np.testing.assert_array_equal(raw["faces"], m.faces)
    with open(path, "rb") as fh:                                     # trimesh's default: split for the UVs
        split = load_ply(fh)
    corners_uv = split["visual"].uv[split["faces"]]
    np.testing.assert_allclose(corners_uv, m.uvs[m.uv_faces], rtol=0, atol=1e-7)
    np.testing.assert_array_equal(split["vertices"][split["faces"]], expected[m.faces])


def test_assimp_reads_obj_and_ply_positions_and_uvs(lod6_model, tmp_path) -> None:  # noqa: ANN001
    """assimp (the library behind many engines' importers): every OBJ face corner has MHR's position
    and UV; a PLY keeps MHR's vertex count, with the UVs of every corner off the UV seams (assimp
    keeps one UV per PLY vertex)."""
    from tests.interop.assimp_scene import assimp_scene

    params = random_params(lod6_model, 1, seed=4)
    m = lod6_model.mesh
    expected = lod6_model.evaluate(params.identity, params.pose, params.expression).vertices[0]
    obj = write_obj(tmp_path / "a.obj", frames(lod6_model, params))[0]
    mesh = assimp_scene(obj).meshes[0]
    tri = mesh.triangles
    assert len(tri) == len(m.faces) and mesh.uv0 is not None
    np.testing.assert_allclose(mesh.vertices[tri], expected[m.faces], rtol=0, atol=1e-4)
    np.testing.assert_allclose(mesh.uv0[tri][..., :2], m.uvs[m.uv_faces], rtol=0, atol=1e-6)
    ply = write_ply(tmp_path / "a.ply", frames(lod6_model, params))[0]
    mesh = assimp_scene(ply).meshes[0]
    tri = mesh.triangles
    assert len(mesh.vertices) == m.num_vertices and mesh.uv0 is not None
    np.testing.assert_array_equal(tri, m.faces)
    np.testing.assert_allclose(mesh.vertices, expected, rtol=0, atol=1e-6)
    uv_count = np.zeros(m.num_vertices, np.int64)   # distinct UVs per vertex: 1 off the seams
    pairs = np.unique(np.stack([m.faces.ravel(), m.uv_faces.ravel()], 1), axis=0)
    np.add.at(uv_count, pairs[:, 0], 1)
    off_seam = (uv_count[m.faces] == 1)
    assert off_seam.mean() > 0.5   # LOD6: 71 % of the corners
    np.testing.assert_allclose(mesh.uv0[tri][off_seam][:, :2], m.uvs[m.uv_faces][off_seam], rtol=0, atol=1e-6)


def test_static_glb_is_valid_and_in_metres(lod6_model, tmp_path) -> None:  # noqa: ANN001
    path = write_mesh_glb(tmp_path / "a.glb", frames(lod6_model, random_params(lod6_model, 1)))[0]
    rep = validate([path])[str(path)]
    assert rep["issues"]["numErrors"] == 0, rep["issues"]["messages"][:5]
    height = np.ptp(GltfFile(path).attribute("POSITION")[:, 1])
    assert 1.0 < height < 2.5  # a person in metres


def test_frames_are_numbered_and_match(lod6_model, tmp_path) -> None:  # noqa: ANN001
    params = random_params(lod6_model, frames=3, seed=12)
    files = write_ply(tmp_path / "seq.ply", frames(lod6_model, params))
    assert [f.name for f in files] == ["seq_0000.ply", "seq_0001.ply", "seq_0002.ply"]
    expected = lod6_model.evaluate(params.identity, params.pose, params.expression).vertices
    for f, e in zip(files, expected):
        _same_point_sets(_read_points(f, "ply"), e.astype(np.float64), TOL_CM)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f.name for f in files]


def test_frame_paths_widen_for_long_sequences() -> None:
    assert frame_paths(Path("a/b.obj"), 1) == [Path("a/b.obj")]
    assert frame_paths(Path("b.obj"), 12345)[-1] == Path("b_12344.obj")


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_deterministic_bytes(lod6_model, tmp_path, kind) -> None:  # noqa: ANN001
    writer, _ = WRITERS[kind]
    job = frames(lod6_model, random_params(lod6_model, 1, seed=13))
    (tmp_path / "1").mkdir()
    (tmp_path / "2").mkdir()
    a = [f.read_bytes() for f in writer(tmp_path / "1" / f"a.{kind}", job)]
    b = [f.read_bytes() for f in writer(tmp_path / "2" / f"a.{kind}", job)]
    assert a == b


def test_failed_frame_leaves_no_file(lod6_model, tmp_path, monkeypatch) -> None:  # noqa: ANN001
    import mhr_cli.formats.mesh as fm

    real = fm._export
    calls = []

    def flaky(mesh, file_type, header, mtl_name=None):  # noqa: ANN001, ANN202
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(mesh, file_type, header, mtl_name)

    monkeypatch.setattr(fm, "_export", flaky)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(OSError):
            write_obj(tmp_path / "seq.obj", frames(lod6_model, random_params(lod6_model, frames=4)))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["obj", "glb"])
def test_default_model_posed_mesh(default_model, tmp_path, kind) -> None:  # noqa: ANN001
    writer, unit = WRITERS[kind]
    params = random_params(default_model, frames=1, seed=14)
    path = writer(tmp_path / f"body.{kind}", frames(default_model, params))[0]
    expected = default_model.evaluate(params.identity, params.pose, params.expression).vertices[0]
    _same_point_sets(_read_points(path, kind) / unit, expected.astype(np.float64), TOL_CM)


def test_long_sequences_are_evaluated_in_blocks(lod6_model) -> None:  # noqa: ANN001
    from mhr_cli.evaluate import posed_frames

    params = random_params(lod6_model, frames=70, seed=15)
    posed = posed_frames(lod6_model, params, block=16)
    blocks = list(posed.blocks())
    assert [len(b) for b in blocks] == [16, 16, 16, 16, 6]
    whole = lod6_model.evaluate(params.identity, params.pose, params.expression).vertices
    np.testing.assert_array_equal(np.concatenate(blocks), whole)   # a frame's bytes do not depend on its block
    assert len(list(posed.vertices())) == 70


@pytest.mark.parametrize("shared_uv", [False, True])
def test_split_uv_seams_matches_a_brute_force_split(shared_uv):
    from mhr_cli.formats.meshdata import split_uv_seams

    faces = np.array([[0, 1, 2], [2, 1, 3]])
    uv_faces = np.array([[0, 1, 2], [3, 4, 5]])  # vertices 1 and 2 are on a seam
    if shared_uv:
        uv_faces = np.array([[0, 1, 2], [2, 4, 5]])  # one UV vertex used by two mesh vertices (legal in FBX)
    uvs = np.arange(12, dtype=np.float32).reshape(6, 2)
    topo = split_uv_seams(faces, 5, uvs, uv_faces)  # vertex 4 is used by no face
    pairs = sorted({(int(v), int(u)) for v, u in zip(faces.ravel(), uv_faces.ravel())} | {(4, 6)})
    assert topo.source.tolist() == [v for v, _ in pairs]
    index = {p: i for i, p in enumerate(pairs)}
    assert topo.faces.tolist() == [[index[(int(v), int(u))] for v, u in zip(fv, fu)]
                                   for fv, fu in zip(faces, uv_faces)]
    np.testing.assert_array_equal(topo.uvs[:-1], uvs[[u for _, u in pairs[:-1]]])
    np.testing.assert_array_equal(topo.uvs[-1], [0, 0])
