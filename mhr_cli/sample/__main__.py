"""``python -m mhr_cli.sample [-o DIR] [-q]``: regenerate the embedded default model.

Runs with the numeric kernels pinned (``generate.PINNED_ENVIRONMENT``), re-executing itself
with that environment when started without it, so every machine writes the same bytes.
"""
import argparse
import os
import sys

from mhr_cli.errors import MhrError, one_line
from mhr_cli.sample.generate import is_pinned, main, pinned_environment

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("-o", "--output", default="sample_assets", help="output folder (default: sample_assets)")
parser.add_argument("-q", "--quiet", action="store_true", help="do not print progress")
args = parser.parse_args()
if not is_pinned():
    os.execve(sys.executable, [sys.executable, "-m", "mhr_cli.sample", *sys.argv[1:]], pinned_environment())
try:
    main(args.output, log=(lambda s: None) if args.quiet else (lambda s: print(s, flush=True)))
except MhrError as e:  # a full disk, an unwritable folder: one line and the error's exit code
    print(f"error: {one_line(str(e))}", file=sys.stderr)
    sys.exit(e.exit_code)
