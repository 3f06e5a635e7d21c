"""docs/motion.md: every shell and Python example runs as written (in order, in one folder), and its
name-map table is the one the code uses."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from mhr_cli.retarget import MAPS

DOC = Path(__file__).resolve().parents[1] / "docs" / "motion.md"


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_examples_run_as_written(tmp_path: Path) -> None:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    text = DOC.read_text(encoding="utf-8")
    examples = re.findall(r"```(sh|python)\n(.*?)```", text, flags=re.S)
    assert len([k for k, _ in examples if k == "sh"]) >= 5 and any(k == "python" for k, _ in examples)
    for kind, code in examples:
        if kind == "sh":
            done = subprocess.run(["bash", "-e", "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                                  timeout=900)
        else:
            done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                                  timeout=900)
        assert done.returncode == 0, f"{kind} example failed:\n{code}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    for name in ("walk.npz", "walk.glb", "walk.bvh", "walk.motion.json", "walk.usdc", "walk.json", "report.json",
                 "walk_seg0.npz", "walk_seg1.npz", "walk_m.bvh", "walk_smpl.glb", "walk_api.bvh", "truth.npz",
                 "takes_out/take1.npz", "takes_out/take2.npz", "takes_out/take3.npz", "takes.json"):
        assert (tmp_path / name).is_file(), name


def test_the_name_table_is_the_code_s() -> None:
    rows = {}
    for line in DOC.read_text(encoding="utf-8").splitlines():
        m = re.fullmatch(r"\| `(\w+)` \| (.*) \| (.*) \| (.*) \|", line)
        if m:
            rows[m.group(1)] = [c.strip("`") if c != "—" else None for c in m.groups()[1:]]
    for col, name in enumerate(("mixamo", "unity", "smpl")):
        want = dict(MAPS[name].joints)
        got = {k: v[col] for k, v in rows.items() if v[col] is not None}
        assert got == want, name
