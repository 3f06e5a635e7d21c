"""A small deterministic software rasterizer (numpy z-buffer, smooth Lambert shading) and PNG writer.

Triangles are rasterised in groups of similar screen size: each triangle is
tested against a fixed square of candidate pixels around its bounding box
corner, so the work is a handful of array operations, not a per-triangle
loop. The nearest fragment per pixel wins (ties broken by triangle index, so
the picture is the same on every run). The image is rendered at ``ss``× the
size and averaged down for anti-aliasing.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhr_cli.files import write_bytes_atomic
from mhr_cli.formats.meshdata import vertex_normals

SKIN = np.array([0.80, 0.62, 0.52])
BACKGROUND_TOP = np.array([0.93, 0.94, 0.96])
BACKGROUND_BOTTOM = np.array([0.74, 0.76, 0.80])


@dataclass(frozen=True)
class Camera:
    """Perspective camera looking at ``target`` from ``yaw``/``pitch`` (degrees) at ``distance`` (model units)."""

    target: np.ndarray
    distance: float
    yaw: float = 0.0
    pitch: float = 0.0
    fov: float = 30.0

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """(rotation world→camera (3, 3), eye position)."""
        y, p = np.radians(self.yaw), np.radians(self.pitch)
        fwd = -np.array([np.sin(y) * np.cos(p), np.sin(p), np.cos(y) * np.cos(p)])  # looking towards -Z when yaw=0
        eye = np.asarray(self.target, float) - self.distance * fwd
        right = np.cross(fwd, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        return np.stack([right, up, -fwd]), eye


def fit_camera(vertices: np.ndarray, yaw: float = 20.0, pitch: float = 5.0, fov: float = 30.0,
               aspect: float = 0.75) -> Camera:
    """A camera that frames all ``vertices`` (model frame, Y up)."""
    lo, hi = vertices.min(0), vertices.max(0)
    centre = 0.5 * (lo + hi)
    half_h = 0.5 * (hi[1] - lo[1])
    half_w = 0.5 * np.hypot(hi[0] - lo[0], hi[2] - lo[2])
    t = np.tan(np.radians(fov) / 2)
    dist = 1.06 * max(half_h / t, half_w / (t * aspect)) + 0.5 * np.hypot(hi[0] - lo[0], hi[2] - lo[2])
    return Camera(centre, float(dist), yaw, pitch, fov)


def _fragments(sx: np.ndarray, sy: np.ndarray, W: int, H: int, size: int, tri: np.ndarray
               ) -> tuple[np.ndarray, ...]:
    """Candidate pixels of triangles ``tri`` whose bounding boxes fit in ``size``² pixels."""
    x0 = np.floor(sx[tri].min(1)).astype(np.int64)
    y0 = np.floor(sy[tri].min(1)).astype(np.int64)
    off = np.arange(size)
    px = (x0[:, None, None] + off[None, None, :]).repeat(size, 1)
    py = (y0[:, None, None] + off[None, :, None]).repeat(size, 2)
    px, py = px.reshape(len(tri), -1), py.reshape(len(tri), -1)
    cx, cy = px + 0.5, py + 0.5
    ax, ay = sx[tri[:, 0]][:, None], sy[tri[:, 0]][:, None]
    bx, by = sx[tri[:, 1]][:, None], sy[tri[:, 1]][:, None]
    qx, qy = sx[tri[:, 2]][:, None], sy[tri[:, 2]][:, None]
    area = (bx - ax) * (qy - ay) - (qx - ax) * (by - ay)
    w1 = ((cx - ax) * (qy - ay) - (qx - ax) * (cy - ay)) / area
    w2 = ((bx - ax) * (cy - ay) - (cx - ax) * (by - ay)) / area
    w0 = 1.0 - w1 - w2
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (px >= 0) & (py >= 0) & (px < W) & (py < H)
    t_idx = np.broadcast_to(np.arange(len(tri))[:, None], px.shape)
    return px[inside], py[inside], t_idx[inside], np.stack([w0[inside], w1[inside], w2[inside]], 1)


def rasterize(sx: np.ndarray, sy: np.ndarray, faces: np.ndarray, tris: np.ndarray, W: int, H: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixels ``(px, py)`` whose centres lie in triangles ``faces[tris]`` (screen coordinates ``sx``, ``sy``).

    Returns the pixel coordinates, the triangle of each fragment and its barycentric weights.
    """
    f = np.asarray(faces, np.int64)
    tris = np.asarray(tris, np.int64)
    ext = np.maximum(np.ptp(sx[f[tris]], axis=1), np.ptp(sy[f[tris]], axis=1)) if tris.size else np.zeros(0)
    fx, fy, ft, fw = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)], [np.zeros(0, np.int64)], [np.zeros((0, 3))]
    size = 2
    remaining = tris
    rem_ext = ext
    while remaining.size:
        sel = rem_ext < size - 1
        if size >= 1024:
            sel = np.ones_like(sel)
        group = remaining[sel]
        for start in range(0, len(group), max(1, 4_000_000 // (size * size))):
            g = group[start:start + max(1, 4_000_000 // (size * size))]
            px, py, ti, bw = _fragments(sx, sy, W, H, size, f[g])
            fx.append(px), fy.append(py), ft.append(g[ti]), fw.append(bw)
        remaining, rem_ext = remaining[~sel], rem_ext[~sel]
        size *= 2
    return tuple(np.concatenate(x) for x in (fx, fy, ft, fw))  # type: ignore[return-value]


def render(vertices: np.ndarray, faces: np.ndarray, width: int = 600, height: int = 800,
           camera: Camera | None = None, color: np.ndarray = SKIN, ss: int = 2) -> np.ndarray:
    """Render a triangle mesh to an ``(height, width, 3)`` uint8 image."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    cam = camera or fit_camera(v, aspect=width / height)
    R, eye = cam.basis()
    W, H = width * ss, height * ss
    pc = (v - eye) @ R.T                     # camera space, looking down -z
    depth = -pc[:, 2]
    focal = 0.5 * H / np.tan(np.radians(cam.fov) / 2)
    z = np.maximum(depth, 1e-6)
    sx = W / 2 + focal * pc[:, 0] / z
    sy = H / 2 - focal * pc[:, 1] / z
    normals = vertex_normals(v, f)
    # Back-face culling (closed meshes) and triangles in front of the camera.
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    signed = (sx[b] - sx[a]) * (sy[c] - sy[a]) - (sx[c] - sx[a]) * (sy[b] - sy[a])
    keep = (signed < 0) & (depth[f].min(1) > 1e-3)
    tris = np.flatnonzero(keep)
    px, py, ti, bw = rasterize(sx, sy, f, tris, W, H)
    fz = np.einsum("nk,nk->n", bw, depth[f[ti]])
    pix = py * W + px
    order = np.lexsort((ti, fz, pix))
    first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
    # Shading: interpolated normal, key + fill light in camera space, a little rim.
    n = np.einsum("nk,nkc->nc", bw[first], normals[f[ti[first]]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    nc = n @ R.T
    key = np.array([-0.45, 0.55, 0.70])
    fill = np.array([0.6, 0.1, 0.5])
    key /= np.linalg.norm(key)
    fill /= np.linalg.norm(fill)
    lam = 0.22 + 0.68 * np.clip(nc @ key, 0, 1) + 0.18 * np.clip(nc @ fill, 0, 1)
    half = key + np.array([0.0, 0.0, 1.0])
    half /= np.linalg.norm(half)
    spec = 0.10 * np.clip(nc @ half, 0, 1) ** 24
    rgb = np.clip(lam[:, None] * color[None] + spec[:, None], 0, 1)
    t = np.linspace(0, 1, H)[:, None, None]
    img = np.broadcast_to(BACKGROUND_TOP * (1 - t) + BACKGROUND_BOTTOM * t, (H, W, 3)).copy()
    img.reshape(-1, 3)[pix[first]] = rgb
    img = img.reshape(height, ss, width, ss, 3).mean(axis=(1, 3))
    return np.round(img * 255).astype(np.uint8)


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an ``(H, W, 3)`` uint8 image as PNG (deterministic: no timestamps or metadata)."""
    img = np.ascontiguousarray(image, np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got {img.shape}")
    H, W, _ = img.shape
    raw = np.concatenate([np.zeros((H, 1), np.uint8), img.reshape(H, W * 3)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write a PNG atomically."""
    write_bytes_atomic(path, png_bytes(image))
