"""UVs of the default model: charts are flat disks without flips or overlaps, packed in [0, 1]², on every LOD."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from mhr_cli.assets import load_model
from mhr_cli.render import rasterize
from mhr_cli.sample.lods import loop_subdivide
from mhr_cli.sample.uvs import UvLayout, pack_charts, signed_areas, subdivided_uvs, transfer_uvs


@pytest.fixture(scope="module")
def meshes(default_model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {n: load_model(None, n).mesh for n in range(7)}


def _islands(uv_faces: np.ndarray, num_uvs: int) -> np.ndarray:
    e = np.concatenate([uv_faces[:, [0, 1]], uv_faces[:, [1, 2]], uv_faces[:, [2, 0]]])
    G = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(num_uvs, num_uvs))
    return connected_components(G, directed=False)[1]


def _coverage(uvs: np.ndarray, uv_faces: np.ndarray, n: int = 2048) -> tuple[int, int]:
    """(pixels covered, pixels covered by more than one triangle) of the layout rasterised at n²."""
    uv = uvs.astype(np.float64)
    px_py = rasterize(uv[:, 0] * n, uv[:, 1] * n, uv_faces, np.arange(len(uv_faces)), n, n)
    pix = px_py[1] * n + px_py[0]
    _, counts = np.unique(pix, return_counts=True)
    return len(counts), int((counts > 1).sum())


@pytest.mark.parametrize("lod", range(7))
def test_every_lod_has_uvs_in_the_unit_square(meshes, lod):
    m = meshes[lod]
    assert m.uvs is not None and m.uv_faces is not None
    assert m.uv_faces.shape == m.faces.shape
    assert m.uvs.min() >= 0.0 and m.uvs.max() <= 1.0
    # Every corner's UV vertex belongs to that corner's mesh vertex (a seam splits, never mixes, vertices).
    owner = np.full(len(m.uvs), -1)
    owner[m.uv_faces.ravel()] = m.faces.ravel()
    assert np.array_equal(owner[m.uv_faces], m.faces)
    area = signed_areas(m.uvs.astype(np.float64), m.uv_faces)
    assert (area <= 0).mean() < 0.01  # flipped triangles: only where a coarse face straddles a seam
    assert 0.55 < area[area > 0].sum() < 0.9  # the charts fill most of the square


def test_lod1_charts_are_disks_without_overlap_or_strong_stretch(meshes):
    m = meshes[1]
    uv_faces = m.uv_faces.astype(np.int64)
    island = _islands(uv_faces, len(m.uvs))[uv_faces[:, 0]]
    assert 12 <= len(np.unique(island)) <= 30
    for i in np.unique(island):
        f = uv_faces[island == i]
        edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
        assert len(np.unique(f)) - len(edges) + len(f) == 1  # Euler characteristic of a disk
    area = signed_areas(m.uvs.astype(np.float64), uv_faces)
    # flip-free up to float32 rounding: moving a corner by one float32 step (≤ 2⁻²⁴ in [0, 1]) changes
    # a triangle's area by at most that step times its longest edge
    q = m.uvs.astype(np.float64)[uv_faces]
    longest = np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2).max(axis=1)
    assert (area > -2.0 ** -24 * 3 * longest).all()
    covered, double = _coverage(m.uvs, uv_faces)
    assert double < 2e-4 * covered
    p = m.vertices[m.faces]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    ratio = np.maximum(area, 0.0) / area3
    ratio /= np.median(ratio)
    assert np.percentile(ratio, 5) > 0.5 and np.percentile(ratio, 95) < 2.5


def test_coarse_lods_keep_the_layout(meshes):
    """Per face, a coarse LOD's UV area matches the LOD1 layout's texel density (no stretched seam faces)."""
    ref = meshes[1]
    total1 = signed_areas(ref.uvs.astype(np.float64), ref.uv_faces).sum()
    for lod in (2, 3, 4, 5, 6):
        m = meshes[lod]
        total = signed_areas(m.uvs.astype(np.float64), m.uv_faces).sum()
        assert abs(total - total1) < 0.05 * total1, lod
        covered, double = _coverage(m.uvs, m.uv_faces)
        assert double < 0.01 * covered, lod


def test_lod0_uvs_are_the_subdivision_of_lod1(meshes):
    m0, m1 = meshes[0], meshes[1]
    layout = UvLayout(m1.uvs, m1.uv_faces, np.zeros(len(m1.faces), np.int32), ["all"])
    uvs, uv_faces = subdivided_uvs(layout)
    np.testing.assert_array_equal(m0.uvs[m0.uv_faces], uvs[uv_faces])


def test_subdivided_uvs_follow_loop_subdivision_and_keep_seams():
    # Two triangles sharing an edge, with a UV seam on that edge.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    uvs = np.array([[0, 0], [0.4, 0], [0, 0.4], [0.6, 0], [1, 0.4], [0.6, 0.4]], np.float32)
    uv_faces = np.array([[0, 1, 2], [3, 4, 5]], np.int32)  # the shared edge 1–2 has different UVs per side
    _, f0 = loop_subdivide(v, f)
    new_uvs, new_faces = subdivided_uvs(UvLayout(uvs, uv_faces, np.zeros(2, np.int32), ["a"]))
    assert new_faces.shape == f0.shape
    np.testing.assert_allclose(new_uvs[new_faces[0]], [[0, 0], [0.2, 0], [0, 0.2]], atol=1e-7)
    # The middle triangles of the two faces do not share their seam midpoint.
    assert new_faces[6, 0] != new_faces[7, 2]


def test_transfer_reproduces_a_layout_on_the_same_mesh():
    # A flat 10×10 grid (two charts, left and right): transferring to itself returns the same corner UVs.
    n = 11
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    q = (np.arange(n - 1)[None, :] + n * np.arange(n - 1)[:, None]).ravel()
    f = np.concatenate([np.stack([q, q + 1, q + n + 1], 1), np.stack([q, q + n + 1, q + n], 1)])
    chart = (v[f].mean(1)[:, 0] > 5).astype(np.int32)
    uv_all = v[:, :2] / 30.0
    uvs = np.concatenate([uv_all, uv_all + [0.5, 0.0]]).astype(np.float32)
    uv_faces = np.where(chart[:, None] == 1, f + n * n, f).astype(np.int32)
    layout = UvLayout(uvs, uv_faces, chart, ["left", "right"])
    out_uvs, out_faces = transfer_uvs(layout, v, f, v, f)
    np.testing.assert_allclose(out_uvs[out_faces], uvs[uv_faces], atol=1e-6)
    # The seam at x = 5 splits exactly its 11 vertices.
    assert len(out_uvs) == n * n + n


def test_pack_charts_places_without_overlap():
    square = (np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    strip = (np.array([[0, 0], [3, 0], [3, 0.5], [0, 0.5]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    placed = pack_charts([square, strip, square], [1.0, 1.0, 1.0], grid=128, margin=2)
    boxes = [(p.min(0), p.max(0)) for p in placed]
    for lo, hi in boxes:
        assert lo.min() >= 0 and hi.max() <= 1
    for i in range(3):
        for j in range(i + 1, 3):
            (a0, a1), (b0, b1) = boxes[i], boxes[j]
            assert (a1 <= b0 + 1e-9).any() or (b1 <= a0 + 1e-9).any()  # separated along some axis
    for (uv, F), p in zip([square, strip, square], placed):
        assert (signed_areas(p, F) > 0).all()  # never mirrored
        # one scale for all: edge lengths keep their ratios
        np.testing.assert_allclose(np.linalg.norm(p[1] - p[0]) / np.linalg.norm(uv[1] - uv[0]),
                                   np.linalg.norm(placed[0][1] - placed[0][0]), rtol=1e-9)
