"""Batches beyond one process: jobs, engines (serial, local processes, Dask), shards, journals.

    from mhr_cli.distributed import Job, engine_for, run_jobs
    results = run_jobs(jobs, engine_for(scheduler="local:2"))

A job is inputs, outputs, options and a module-level function run on a worker
(:class:`~mhr_cli.distributed.job.Job`); :func:`~mhr_cli.distributed.engine.run_jobs` runs a
list of them on an :class:`~mhr_cli.distributed.engine.Engine`, with ``--resume`` from a
:class:`~mhr_cli.distributed.journal.Journal`; :func:`~mhr_cli.distributed.job.select_shard`
keeps a stable 1/N of them; :func:`~mhr_cli.distributed.report.merge_reports` joins the
shards' reports. See docs/scale.md.

The names below are imported on first use, so the command line can check a ``--scheduler``
(:mod:`mhr_cli.distributed.address`) before it loads numpy or Dask.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Engine": "engine", "engine_for": "engine", "run_jobs": "engine",
    "FileGroup": "job", "Job": "job", "JobResult": "job", "guarded": "job", "job_keys": "job", "parse_shard": "job",
    "select_shard": "job", "shard_of": "job",
    "Journal": "journal", "journal_path": "journal",
    "batch_report": "report", "batch_section": "report", "merge_reports": "report",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"mhr_cli.distributed.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'mhr_cli.distributed' has no attribute {name!r}")
