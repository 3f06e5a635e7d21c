"""Batches beyond one process: jobs, engines (serial, local processes, Dask), shards, journals.

    from mhr_cli.distributed import Job, engine_for, run_jobs
    results = run_jobs(jobs, engine_for(scheduler="local:2"))

A job is inputs, outputs, options and a module-level function run on a worker
(:class:`~mhr_cli.distributed.job.Job`); :func:`~mhr_cli.distributed.engine.run_jobs` runs a
list of them on an :class:`~mhr_cli.distributed.engine.Engine`, with ``--resume`` from a
:class:`~mhr_cli.distributed.journal.Journal`; :func:`~mhr_cli.distributed.job.select_shard`
keeps a stable 1/N of them; :func:`~mhr_cli.distributed.report.merge_reports` joins the
shards' reports. See docs/scale.md.
"""
from mhr_cli.distributed.engine import Engine, engine_for, run_jobs
from mhr_cli.distributed.job import FileGroup, Job, JobResult, guarded, job_keys, parse_shard, select_shard, shard_of
from mhr_cli.distributed.journal import Journal, journal_path
from mhr_cli.distributed.report import batch_report, batch_section, merge_reports

__all__ = ["Engine", "engine_for", "guarded", "run_jobs", "FileGroup", "Job", "JobResult", "job_keys", "parse_shard",
           "select_shard", "shard_of", "Journal", "journal_path", "batch_report", "batch_section", "merge_reports"]
