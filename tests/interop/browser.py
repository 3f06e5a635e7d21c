"""What Chromium draws from GLB files with three.js on the GPU (tests/tools/browser_pose.mjs).

Chromium is Debian's ``chromium`` (``$MHR_CHROMIUM`` overrides the path), driven by npm
``playwright-core`` (pinned in tests/tools/package.json), headless with SwiftShader's WebGL2, a fresh
profile, no network services, the page served from 127.0.0.1 only. One browser serves a whole batch.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from tests.threejs import run_pose_script

TOOLS = Path(__file__).resolve().parents[1] / "tools"
SCRIPT = TOOLS / "browser_pose.mjs"
INSTALL_HINT = "apt-get install -y chromium && npm ci --prefix tests/tools"


class BrowserUnavailable(RuntimeError):
    """Chromium, Node or playwright-core is missing."""


@dataclass
class BrowserRun:
    """One GLB as Chromium drew it."""

    file: Path
    error: str | None
    record: dict = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)   # per time: (V', 3) world positions, metres

    @property
    def console(self) -> list[str]:
        return self.record.get("console", [])

    def mhr_vertex(self) -> np.ndarray:
        return np.asarray(self.record["mhr_vertex"], np.int64)


def chromium_binary() -> str:
    path = os.environ.get("MHR_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(path).is_file():
        raise BrowserUnavailable(f"chromium not found: install it with `{INSTALL_HINT}`")
    if shutil.which("node") is None or not (TOOLS / "node_modules" / "playwright-core").is_dir():
        raise BrowserUnavailable(f"node or playwright-core missing: run `{INSTALL_HINT}`")
    return path


def browser_pose_batch(jobs: Iterable[tuple[Path, Sequence[float | None]]], shots: Path) -> list[BrowserRun]:
    """Draw each ``(glb, times)`` in one Chromium; screenshots (one per file) go to ``shots``."""
    chromium = chromium_binary()
    jobs = [(Path(f).resolve(), list(t)) for f, t in jobs]
    shots.mkdir(parents=True, exist_ok=True)
    records, blob = run_pose_script("node", SCRIPT, jobs, [str(shots)], timeout=1200,
                                    env={**os.environ, "MHR_CHROMIUM": chromium})
    runs = []
    for (path, _), rec in zip(jobs, records):
        if "error" in rec:
            runs.append(BrowserRun(path, rec["error"], rec))
            continue
        frames = [np.frombuffer(blob, "<f4", p["positions"][1], p["positions"][0]).reshape(-1, 3).astype(np.float64)
                  for p in rec["poses"]]
        runs.append(BrowserRun(path, None, rec, frames))
    return runs


def artifact_dir() -> Path:
    """Where screenshots are kept: ``$MHR_ARTIFACT_DIR``, else build/interop-artifacts in the checkout."""
    return Path(os.environ.get("MHR_ARTIFACT_DIR", Path(__file__).resolve().parents[2] / "build" / "interop-artifacts"))
