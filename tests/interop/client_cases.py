"""The client × variant matrix of the interop tests (tests/interop/test_clients.py) and the table of
docs/clients.md that its measurements render.

Each case is one export written with the product's writers (``mhr_cli.export.write_export``); it
knows what ``mhr eval`` says the file shows at frames 0, k and last. The table is rendered from
what a run measured and compared with the committed one (or written with ``MHR_WRITE_CLIENTS=1``),
so the documented numbers cannot silently go stale.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhr_cli.evaluate import RigOptions
from mhr_cli.export import write_export
from mhr_cli.model import Model
from tests.export_helpers import ExportCase

FPS = 30.0  # a rate FBX2glTF bakes at (bake30): its samples fall on our frames
DOC = Path(__file__).resolve().parents[2] / "docs" / "clients.md"
BEGIN, END = "<!-- measured-by-tests: begin -->", "<!-- measured-by-tests: end -->"


@dataclass
class ClientCase(ExportCase):
    """One exported file of the matrix."""

    suffix: str = ".fbx"
    path: Path | None = None

    @property
    def frames(self) -> int:
        return self.params.num_frames

    @property
    def units_cm(self) -> float:
        """Centimetres per file unit."""
        return 100.0 if self.options.get("units") == "m" or self.suffix == ".glb" else 1.0

    def sample_frames(self) -> list[int]:
        """Frames 0, k (the middle) and last."""
        F = self.frames
        return sorted({0, F // 2, F - 1})

    def times(self) -> list[float]:
        return [f / FPS for f in self.sample_frames()]

    def write(self, folder: Path) -> Path:
        self.path = folder / f"{self.name}{self.suffix}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            write_export(self.path, self.model, self.params, options=RigOptions(fps=FPS, **self.options))
        return self.path

    def expected_cm(self) -> np.ndarray:
        """(frames sampled, V, 3) what the file must show, cm: ``mhr eval`` (correctives in single poses
        and with ``--bake-correctives``); on a standard skeleton the file's own folded skin (``mhr_cli.retarget``:
        the joints MHR has and the target lacks are folded into their neighbours, by design 12–42 mm)."""
        p = self.params
        if self.options.get("skeleton", "mhr") != "mhr":
            from tests.fbx_reference import read_fbx

            scene = read_fbx(self.path)
            return np.stack([np.asarray(scene.skinned_vertices(t), np.float64) * self.units_cm for t in self.times()])
        correctives = self.frames == 1 or self.options.get("bake_correctives", False)
        model = self.model
        if self.options.get("max_influences"):  # the pruned, renormalised skin the file holds
            from dataclasses import replace

            from mhr_cli.evaluate import prune_influences

            m = model.mesh
            idx, w = prune_influences(m.skin_indices, m.skin_weights, self.options["max_influences"])
            model = Model(model.definition, model.skeleton, replace(m, skin_indices=idx, skin_weights=w),
                          model.bind_world, model.correctives, model.sources)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            v = model.evaluate(p.identity, p.pose, p.expression, correctives=correctives).vertices
        return v[self.sample_frames()]


def matched_error_cm(got: np.ndarray, want: np.ndarray) -> float:
    """Largest distance between a reader's vertices and MHR's, matched by position both ways
    (readers split vertices at UV seams and polygon corners and reorder them)."""
    from scipy.spatial import cKDTree

    return float(max(cKDTree(want).query(got)[0].max(), cKDTree(got).query(want)[0].max()))


def ceil_mm(err_cm: float) -> str:
    """An error in the table: millimetres rounded up to 0.001 mm."""
    return f"{math.ceil(err_cm * 10.0 * 1000.0 - 1e-9) / 1000.0:.3f}"


def render_table(results: dict[str, dict[str, float]], versions: dict[str, str], variants: dict[str, str]) -> str:
    """The measured section of docs/clients.md: one row per variant, one column per reader (mm,
    the largest over frames 0, k and last; "—" where the reader does not read that file type)."""
    readers = list(versions)
    lines = [BEGIN,
             "| variant | file | " + " | ".join(readers) + " |",
             "| --- | --- | " + " | ".join("---:" for _ in readers) + " |"]
    for case, desc in variants.items():
        row = results.get(case, {})
        cells = [ceil_mm(row[r]) if r in row else "—" for r in readers]
        lines.append(f"| `{case}` | {desc} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Readers: " + "; ".join(f"{k}: {v}" for k, v in versions.items()) + ".")
    lines.append(END)
    return "\n".join(lines)


def committed_table(doc: Path = DOC) -> str:
    text = doc.read_text()
    m = re.search(re.escape(BEGIN) + r".*?" + re.escape(END), text, re.S)
    return m.group(0) if m else ""


def write_table(table: str, doc: Path = DOC) -> None:
    text = doc.read_text()
    if BEGIN in text:
        text = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda _: table, text, flags=re.S)
    else:
        raise AssertionError(f"{doc} has no {BEGIN} … {END} section to write the table into")
    doc.write_text(text)
