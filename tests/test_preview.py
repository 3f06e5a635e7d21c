"""mhr preview and the software rasterizer."""
from __future__ import annotations

import struct
import zlib

import numpy as np
from click.testing import CliRunner

from mhr_cli.cli import main
from mhr_cli.render import png_bytes, render


def _read_png(data: bytes) -> np.ndarray:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i, idat = 8, b""
    while i < len(data):
        n = struct.unpack(">I", data[i:i + 4])[0]
        tag = data[i + 4:i + 8]
        body = data[i + 8:i + 8 + n]
        assert struct.unpack(">I", data[i + 8 + n:i + 12 + n])[0] == zlib.crc32(tag + body) & 0xFFFFFFFF
        if tag == b"IHDR":
            w, h = struct.unpack(">II", body[:8])
        elif tag == b"IDAT":
            idat += body
        i += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert not raw[:, 0].any()
    return raw[:, 1:].reshape(h, w, 3)


def test_png_round_trip():
    img = (np.arange(5 * 7 * 3) % 256).astype(np.uint8).reshape(5, 7, 3)
    assert np.array_equal(_read_png(png_bytes(img)), img)


def test_render_draws_the_nearest_surface():
    # Two squares facing the camera, the red one in front: the middle must be shaded like the near one.
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    near, far = v + [0, 0, 1], v * 2 + [0, 0, -1]
    verts = np.concatenate([near, far])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    from mhr_cli.render import Camera

    a = render(verts, faces, 64, 64, Camera(np.zeros(3), 10.0, 0.0, 0.0, 30.0), color=np.array([1.0, 0, 0]))
    b = render(verts[:4], faces[:2], 64, 64, Camera(np.zeros(3), 10.0, 0.0, 0.0, 30.0), color=np.array([1.0, 0, 0]))
    assert np.array_equal(a[28:36, 28:36], b[28:36, 28:36])
    assert np.array_equal(a, render(verts, faces, 64, 64, Camera(np.zeros(3), 10.0, 0.0, 0.0, 30.0),
                                    color=np.array([1.0, 0, 0])))


def test_preview_command(tmp_path, default_model, sam3d_outputs, reference_dir):
    out = tmp_path / "p.png"
    r = CliRunner().invoke(main, ["preview", "-o", str(out), "--lod", "6", "--size", "120", "160"])
    assert r.exit_code == 0, r.output
    img = _read_png(out.read_bytes())
    assert img.shape == (160, 120, 3) and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    first = out.read_bytes()
    r = CliRunner().invoke(main, ["preview", "-o", str(out), "--lod", "6", "--size", "120", "160"])
    assert r.exit_code == 0 and out.read_bytes() == first  # deterministic
    params = reference_dir / "sam3d_body_outputs" / "img_subj00.npz"
    posed = tmp_path / "s.png"
    r = CliRunner().invoke(main, ["preview", "--params", str(params), "-o", str(posed), "--lod", "6",
                                  "--size", "120", "160"])
    assert r.exit_code == 0, r.output
    assert posed.read_bytes() != first


def test_preview_errors_leave_no_output(tmp_path, default_model):
    bad = tmp_path / "x.jpg"
    r = CliRunner().invoke(main, ["preview", "-o", str(bad)])
    assert r.exit_code == 5 and "png" in r.output.lower() and not bad.exists()
    out = tmp_path / "y.png"
    r = CliRunner().invoke(main, ["preview", "--params", str(tmp_path / "missing.json"), "-o", str(out)])
    assert r.exit_code == 4 and "missing.json" in r.output and not out.exists()
    (tmp_path / "afile").write_text("x")
    r = CliRunner().invoke(main, ["preview", "-o", str(tmp_path / "afile" / "z.png"), "--lod", "6"])
    assert r.exit_code == 5 and "is a file, not a folder" in r.output
    r = CliRunner().invoke(main, ["preview", "-o", str(tmp_path / "nodir" / "z.png"), "--lod", "6"])
    assert r.exit_code == 0 and (tmp_path / "nodir" / "z.png").is_file()  # missing folders are made
