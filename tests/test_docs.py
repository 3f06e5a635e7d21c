"""Executable documentation: every shell and Python example of README.md and docs/*.md runs as
written, in order, in a temporary folder holding the files the examples name (tests/doc_examples.py),
and must succeed. Setup lines are checked, not run; ``<!-- doc-test: slow -->`` blocks run in the
``slow`` test."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REFERENCE
from tests.doc_examples import DOCS, ROOT, SHELL, blocks, check_setup, make_fixtures, split_setup

TOOLS = ROOT / "tests" / "tools" / "node_modules" / ".bin"


def _env() -> dict[str, str]:
    path = os.pathsep.join([str(Path(sys.executable).parent), str(TOOLS), os.environ.get("PATH", "")])
    env = dict(os.environ, PATH=path, PYTHONPATH=str(ROOT))
    env.pop("MHR_ASSETS", None)  # the examples use the embedded default model
    env.pop("MHR_SCHEDULER", None)
    return env


def _folder(tmp_path: Path, doc: Path) -> Path:
    folder = tmp_path / doc.stem
    folder.mkdir()
    make_fixtures(folder, REFERENCE if (REFERENCE / "lod6.fbx").is_file() else None,
                  doc.read_text(encoding="utf-8"))
    for b in blocks(doc):
        if b.tag.startswith("file "):
            (folder / b.tag.split(None, 1)[1]).write_text(b.code, encoding="utf-8")
    return folder


def _run(block, folder: Path) -> None:  # noqa: ANN001
    code = block.code
    if block.lang in SHELL:
        code, setup = split_setup(code)
        for command in setup:
            check_setup(command)
        argv = ["bash", "-e", "-o", "pipefail", "-c", code]
    else:
        argv = [sys.executable, "-c", code]
    done = subprocess.run(argv, cwd=folder, env=_env(), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, (f"{block.name} ({block.lang}) failed with exit {done.returncode}:\n{code}\n"
                                  f"--- stdout\n{done.stdout[-3000:]}\n--- stderr\n{done.stderr[-3000:]}")


def _docs_with(slow: bool) -> list[Path]:
    return [d for d in DOCS if any(b.runs and (b.tag == "slow") == slow for b in blocks(d))]


@pytest.mark.parametrize("doc", _docs_with(slow=False), ids=lambda d: d.name)
def test_doc_examples(doc: Path, tmp_path: Path) -> None:
    folder = _folder(tmp_path, doc)
    for block in blocks(doc):
        if block.runs and block.tag != "slow":
            _run(block, folder)


@pytest.mark.slow
@pytest.mark.parametrize("doc", _docs_with(slow=True), ids=lambda d: d.name)
def test_doc_slow_examples(doc: Path, tmp_path: Path) -> None:
    """The slow blocks, after the document's blocks before them (what they may build on)."""
    folder = _folder(tmp_path, doc)
    runnable = [b for b in blocks(doc) if b.runs]
    last = max(i for i, b in enumerate(runnable) if b.tag == "slow")
    for block in runnable[: last + 1]:
        _run(block, folder)


def test_no_run_blocks_compile() -> None:
    """Blocks that are not run (a cluster, a ten-minute regeneration tested elsewhere) are at least
    valid Python or shell, and every other fenced block without a language is no shell example."""
    for doc in DOCS:
        for b in blocks(doc):
            if b.tag.startswith("no-run") and b.lang == "python":
                compile(b.code, b.name, "exec")
            elif b.tag.startswith("no-run") and b.lang in SHELL:
                done = subprocess.run(["bash", "-n", "-c", b.code], capture_output=True, text=True)
                assert done.returncode == 0, f"{b.name}: {done.stderr}"
            elif b.lang == "":
                assert not re.search(r"^\s*(mhr|python|pip) ", b.code, re.M), \
                    f"{b.name}: a shell example without a language: mark it ```sh so that it runs"


def test_every_example_is_covered() -> None:
    """No runnable-looking block escapes: every sh/bash/console/python block runs or is tagged."""
    seen = 0
    for doc in DOCS:
        for b in blocks(doc):
            if b.lang in SHELL + ("python",):
                seen += 1
                assert b.runs or b.tag.startswith("no-run"), b.name
                assert b.tag in ("", "slow") or b.tag.startswith(("no-run ", "file ")), f"{b.name}: tag {b.tag!r}"
    assert seen >= 20
