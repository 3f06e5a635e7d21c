"""formats/gltf/browser.py: every GLB stays inside what three.js can allocate in a browser (the morph
texture of a mesh ≤ 1 GiB, ≤ 2048 layers), by leaving NORMAL targets out or by refusing."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import pytest
from click.testing import CliRunner

import mhr_cli.formats.gltf.browser as browser
from mhr_cli.cli import main
from mhr_cli.errors import InvalidOutput, MhrWarning
from mhr_cli.formats.gltf.browser import fit_browser_limits, morph_texture_bytes
from tests.gltf_reader import GltfFile


@dataclass
class _Scene:
    positions: list
    targets: list
    morph_normals: bool = True
    extras: dict = field(default_factory=dict)


def test_texture_size_is_three_js_packing() -> None:
    """WebGLMorphtargets: vertices × (1 + normals) RGBA32F texels per target (LOD1 bake-correctives: 1.1 GiB)."""
    assert morph_texture_bytes(19674, 1852, True) == 16 * 19674 * 2 * 1852
    assert morph_texture_bytes(19674, 1852, True) > browser.MAX_TEXTURE_BYTES
    assert morph_texture_bytes(19674, 1852, False) < browser.MAX_TEXTURE_BYTES


def test_inside_the_limits_nothing_changes() -> None:
    scene = _Scene([0] * 19674, [object()] * 117)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert fit_browser_limits(scene, "x.glb") is scene


def test_over_the_texture_limit_normal_targets_are_left_out_with_a_warning() -> None:
    scene = _Scene([0] * 19674, [object()] * 1852)
    with pytest.warns(MhrWarning, match=r"x\.glb: 1852 morph targets .* 1\.09 GiB .* NORMAL deltas left out"):
        fitted = fit_browser_limits(scene, "x.glb")
    assert fitted.morph_normals is False and len(fitted.targets) == 1852


@pytest.mark.parametrize("vertices,targets,match", [
    (73000, 1000, r"x\.glb: 1000 morph targets on 73000 vertices need a 1\.09 GiB morph texture .*at most 919 targets "
                  r"at this LOD.* --lod"),
    (1162, 2049, r"x\.glb: 2049 morph targets exceed the 2048 texture layers"),
])
def test_what_cannot_fit_is_refused_naming_the_limit(vertices: int, targets: int, match: str) -> None:
    with pytest.raises(InvalidOutput, match=match):
        fit_browser_limits(_Scene([0] * vertices, [object()] * targets), "x.glb")


def test_export_applies_the_limits(monkeypatch, tmp_path) -> None:  # noqa: ANN001
    """Through ``mhr export``: a GLB over the (here lowered) limit loses its NORMAL targets with a
    warning, and one that cannot fit fails with exit code 5, one ``error:`` line and no file."""
    monkeypatch.setattr(browser, "MAX_TEXTURE_BYTES", morph_texture_bytes(1162, 117, False))
    r = CliRunner().invoke(main, ["export", "--lod", "6", "-o", str(tmp_path / "a.glb")], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    said = " ".join(r.output.split())
    assert "warning: a.glb: 117 morph targets with normals" in said and "NORMAL deltas left out" in said, said
    targets = GltfFile(tmp_path / "a.glb").gltf.meshes[0].primitives[0].targets
    assert len(targets) == 117 and all(set(t) == {"POSITION"} for t in targets)
    monkeypatch.setattr(browser, "MAX_TEXTURE_BYTES", morph_texture_bytes(1162, 116, False))
    r = CliRunner().invoke(main, ["export", "--lod", "6", "-o", str(tmp_path / "b.glb")], catch_exceptions=False)
    assert r.exit_code == 5
    lines = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and lines[0].startswith("error: b.glb: 117 morph targets on 1162 vertices"), r.output
    assert not (tmp_path / "b.glb").exists()
