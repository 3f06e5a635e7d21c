"""``python -m mhr_cli.cli …`` runs the ``mhr`` command."""
from mhr_cli.cli import run

run()
