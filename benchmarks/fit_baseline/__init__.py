"""FROZEN REFERENCE — the fitter as of commit 27d0e97 (before the speed work of issue 11), for the benchmark only.

``benchmarks/bench_fit.py`` runs this copy and the current ``mhr_cli.fit`` in the same process, so the
speed ratio is measured on the same machine at the same moment (the shared machine's speed varies
several-fold from day to day). The modules are verbatim copies of ``mhr_cli/fit/{fitter,forward,
options,solve}.py`` with only their ``mhr_cli.fit.*`` imports pointed here. Never import this from
``mhr_cli`` and never edit it: it is the yardstick, not code.
"""
from benchmarks.fit_baseline.fitter import Fitter
from benchmarks.fit_baseline.options import FitOptions

__all__ = ["Fitter", "FitOptions"]
