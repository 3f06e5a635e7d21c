"""docs/motion.md: its name-map table is the one the code uses (its examples run in tests/test_docs.py,
with every other document's)."""
from __future__ import annotations

import re
from pathlib import Path

from mhr_cli.retarget import MAPS

DOC = Path(__file__).resolve().parents[1] / "docs" / "motion.md"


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
