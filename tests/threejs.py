"""What three.js (npm ``three``, pinned in tests/tools/package.json) draws from a glTF or FBX file.

``tests/tools/three_pose.mjs`` loads each file with three's GLTFLoader (``.fbx``: FBXLoader) in plain Node, plays the
first animation with an AnimationMixer, and reads every SkinnedMesh's vertices back through
``getVertexPosition`` (morph targets, then bones — exactly the CPU twin of three's skinning
shader, which skins with ``skinIndex``/``skinWeight`` = JOINTS_0/WEIGHTS_0 only). One Node
process serves a whole batch of files.

Install: ``apt-get install -y nodejs npm`` and ``npm ci --prefix tests/tools``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

TOOLS = Path(__file__).resolve().parent / "tools"
SCRIPT = TOOLS / "three_pose.mjs"
INSTALL_HINT = "apt-get install -y nodejs npm && npm ci --prefix tests/tools"


class ThreeUnavailable(RuntimeError):
    """Node or the ``three`` package is missing."""


@dataclass
class ThreeRun:
    """One file as three.js shows it."""

    file: Path
    error: str | None                           # GLTFLoader's error message when it refused the file
    meshes: list[dict] = field(default_factory=list)        # per mesh: name, counts, attributes, …
    animations: list[dict] = field(default_factory=list)
    times: list[float | None] = field(default_factory=list)
    positions: list[dict[str, np.ndarray]] = field(default_factory=list)  # per time: mesh → (V', 3) m
    morph_influences: list[dict[str, np.ndarray]] = field(default_factory=list)
    three: str = ""                             # three.REVISION

    @property
    def skinned(self) -> dict:
        """The first skinned mesh's metadata."""
        return next(m for m in self.meshes if m["skinned"])

    def mhr_vertex(self, mesh: str | None = None) -> np.ndarray | None:
        """The ``_MHR_VERTEX`` attribute as three exposes it (``geometry.attributes._mhr_vertex``)."""
        m = self.skinned if mesh is None else next(x for x in self.meshes if x["name"] == mesh)
        return None if m["mhr_vertex"] is None else np.asarray(m["mhr_vertex"], np.int64)

    def frames(self, mesh: str | None = None) -> list[np.ndarray]:
        """(V', 3) world positions in metres of one mesh (default: the first skinned one), per time."""
        name = self.skinned["name"] if mesh is None else mesh
        return [p[name] for p in self.positions]


def node_binary() -> str:
    node = shutil.which("node")
    if node is None:
        raise ThreeUnavailable(f"node not found: install it with `{INSTALL_HINT}`")
    if not (TOOLS / "node_modules" / "three" / "package.json").is_file():
        raise ThreeUnavailable(f"npm package three missing in {TOOLS}/node_modules: run `npm ci --prefix tests/tools`")
    return node


def run_pose_script(node: str, script: Path, jobs: list[tuple[Path, list]], extra: Sequence[str] = (),
                    timeout: float = 600, env: dict[str, str] | None = None) -> tuple[list[dict], bytes]:
    """Run a Node pose script (``script SPEC PREFIX *extra``) on ``[(file, times)]``: its JSON
    records (one per file) and the binary blob their position offsets point into."""
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "jobs.json"
        spec.write_text(json.dumps([{"file": str(f), "times": t} for f, t in jobs]))
        prefix = Path(tmp) / "out"
        done = subprocess.run([node, str(script), str(spec), str(prefix), *extra], capture_output=True, text=True,
                              timeout=timeout, cwd=TOOLS, env=env)
        if done.returncode != 0:
            raise RuntimeError(f"{script.name} failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
        return json.loads(prefix.with_suffix(".json").read_text()), prefix.with_suffix(".bin").read_bytes()


def three_pose_batch(jobs: Iterable[tuple[str | Path, Sequence[float | None]]]) -> list[ThreeRun]:
    """Pose many files in one Node process: ``[(file, times_in_seconds)]`` → one ``ThreeRun`` each.

    A time of ``None`` means "no animation": the file's static pose (node TRS, mesh weights)."""
    jobs = [(Path(f).resolve(), list(times)) for f, times in jobs]
    records, blob = run_pose_script(node_binary(), SCRIPT, jobs, timeout=600)
    runs = []
    for (path, times), rec in zip(jobs, records):
        if "error" in rec:
            runs.append(ThreeRun(path, rec["error"]))
            continue
        run = ThreeRun(path, None, rec["meshes"], rec["animations"], [p["time"] for p in rec["poses"]],
                       three=str(rec.get("three", "")))
        for pose in rec["poses"]:
            frame, infl = {}, {}
            for m in pose["meshes"]:
                offset, count = m["positions"]
                frame[m["name"]] = np.frombuffer(blob, "<f8", count, offset).reshape(-1, 3).copy()
                infl[m["name"]] = np.asarray(m["morph_influences"], np.float64)
            run.positions.append(frame)
            run.morph_influences.append(infl)
        runs.append(run)
    return runs


def three_pose(glb: str | Path, times: Sequence[float | None] = (None,)) -> tuple[list[np.ndarray], ThreeRun]:
    """The first skinned mesh's world vertices (metres) at each time, and the whole run's metadata."""
    (run,) = three_pose_batch([(glb, times)])
    if run.error is not None:
        raise RuntimeError(f"three.js GLTFLoader refused {glb}: {run.error}")
    return run.frames(), run
