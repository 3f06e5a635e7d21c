"""Every reader of untrusted files against generated hostile inputs, and the kept regressions.

The normal run tries ``MHR_FUZZ_N`` (default 200) deterministic inputs per reader; the long mode
(``MHR_FUZZ_LONG=1``, or ``python -m tests.fuzz --n 10000``) tries 10,000. An input passes when
the reader returns or raises an ``MhrError`` with a one-line message.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.fuzz.engine import check_input, run
from tests.fuzz.targets import READERS

REGRESSIONS = Path(__file__).parent / "regressions"
N = 10_000 if os.environ.get("MHR_FUZZ_LONG") else int(os.environ.get("MHR_FUZZ_N", "200"))


@pytest.mark.parametrize("reader", sorted(READERS))
def test_reader_survives_generated_inputs(reader: str, tmp_path: Path) -> None:
    stats = run(reader, N, seed=0, save_dir=tmp_path / "failures")
    assert stats.inputs == N
    assert not stats.failures, "\n".join(f"{f.detail} ({f.input_file})" for f in stats.failures[:10])


def _regression_files() -> list[tuple[str, Path]]:
    return [(d.name, f) for d in sorted(REGRESSIONS.iterdir()) if d.is_dir() and d.name in READERS
            for f in sorted(d.iterdir()) if f.is_file() and not f.name.startswith(".")]


@pytest.mark.parametrize("reader,path", _regression_files(), ids=lambda x: x.name if isinstance(x, Path) else x)
def test_regression_input(reader: str, path: Path, tmp_path: Path) -> None:
    """Each input that once crashed, hung or blew up a reader, kept under regressions/<reader>/."""
    # readers look at the suffix: a kept ``name.fbx`` or ``name.mapping.npz`` is read under its own name
    local = tmp_path / path.name
    local.write_bytes(path.read_bytes())
    assert check_input(reader, local, READERS[reader].context()) is None
