"""Peak memory of one ``mhr`` command in a fresh process: for the tests and benchmarks that bound it.

The number is the child's own ``VmHWM`` (``/proc/self/status``), written as it exits: the
high-water mark of the new program alone. (A child's ``ru_maxrss`` would also count the memory of
the parent it was forked from, which a test or benchmark that has just made a long clip holds.)
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# ``python -c CHILD HWM_FILE ARGS…``: ``mhr ARGS…``, its VmHWM (KB) written to HWM_FILE as it exits
CHILD = """
import atexit, sys
def hwm(path=sys.argv[1]):
    kb = next(line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM'))
    open(path, 'w').write(kb)
atexit.register(hwm)
sys.argv = ['mhr'] + sys.argv[2:]
from mhr_cli.cli import run
run()
"""


def peak_rss_kb(args: list[str]) -> tuple[int, str]:
    """``mhr ARGS`` in a fresh process: its peak resident memory (KB) and its output (stdout and
    stderr); ``RuntimeError`` with the end of stderr when it fails."""
    with tempfile.TemporaryDirectory(prefix="mhr-hwm-") as d:
        hwm = Path(d) / "hwm"
        done = subprocess.run([sys.executable, "-c", CHILD, str(hwm), *args], capture_output=True, text=True,
                              cwd=ROOT)
        if done.returncode != 0:
            raise RuntimeError(f"mhr {' '.join(args)} exited {done.returncode}: {done.stderr[-2000:]}")
        return int(hwm.read_text()), done.stdout + done.stderr
