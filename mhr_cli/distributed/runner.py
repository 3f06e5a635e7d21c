"""The one runner of every command: a list of jobs → shard, journal, resume, engine, report.

Every command (``mhr export``, ``mhr fit``, ``mhr convert``, ``mhr animate``; a single file is a
one-job batch) plans its jobs, checks every path up front, then calls :func:`run_batch`, which

* keeps the jobs of ``--shard I/N`` (:func:`~mhr_cli.distributed.job.select_shard`),
* makes the missing output folders and, if the run itself fails (a report that cannot be
  written, Ctrl-C, SIGTERM), removes what it wrote (:class:`mhr_cli.outputs.OutputRun`),
* runs the jobs on the engine with the journal (``--resume`` skips finished ones),
* writes the ``--report`` (the job kind's own builder, or :func:`batch_report`).

The command line only parses options and prints: ``on_result`` sees each result as it ends,
``progress`` advances a bar.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from mhr_cli.distributed.engine import Engine, engine_for, run_jobs
from mhr_cli.distributed.job import Job, JobResult, Tick, parse_shard, select_shard
from mhr_cli.distributed.journal import Journal, journal_path, read_previous
from mhr_cli.distributed.report import batch_report, batch_section, check_report_path, write_report
from mhr_cli.errors import Interrupted, InvalidOutput, UsageError, note_batch_progress
from mhr_cli.outputs import OutputRun, check_output, check_outputs

ReportBuilder = Callable[[dict[str, Any], list[Job], list[JobResult], float], dict[str, Any]]


@dataclass
class BatchSetup:
    """A command's engine, shard, journal and report, from its batch options (checked)."""

    engine: Engine = field(default_factory=Engine)
    shard: tuple[int, int] | None = None
    resume: bool = False
    journal_path: Path | None = None
    report: Path | None = None

    def paths(self) -> list[tuple[Path, str]]:
        """The files the run writes besides the jobs' outputs, for :func:`mhr_cli.outputs.check_outputs`."""
        return ([(self.report, "report")] if self.report else []) + \
            ([(self.journal_path, "journal")] if self.journal_path else [])


def batch_setup(jobs: int = 1, scheduler: str | None = None, shard: str | None = None, resume: bool = False,
                journal: Path | None = None, report: Path | None = None) -> BatchSetup:
    """The batch options (``--jobs``, ``--scheduler``, ``--shard``, ``--resume``, ``--journal``,
    ``--report``) checked before any work."""
    check_report_path(report)
    engine = engine_for(jobs, scheduler)      # a malformed --scheduler: UsageError
    if scheduler is not None and jobs > 1:
        raise UsageError("give --jobs N (local processes) or --scheduler ADDRESS (Dask), not both")
    path = journal_path(report, journal)
    if resume and path is None:
        raise InvalidOutput("--resume needs the previous run's --report FILE (its journal FILE.journal records "
                            "each finished job) or --journal FILE")
    if path is not None:
        if path.is_dir():
            raise InvalidOutput(f"{path}: --journal is a folder, not a file")
        check_output(path, "journal")
    return BatchSetup(engine, parse_shard(shard), resume, path, report)


@dataclass
class BatchRun:
    """What :func:`run_batch` ran: the batch section, the jobs of this shard, their results, the time."""

    info: dict[str, Any]
    jobs: list[Job]
    results: list[JobResult]
    seconds: float

    @property
    def failed(self) -> list[JobResult]:
        return [r for r in self.results if not r.ok]


def check_paths(jobs: Sequence[Job], report: Path | None, journal: Path | None) -> None:
    """Before any work: no output of a batch's jobs (each job's folder and output names) is the
    report, the journal or any job's input file."""
    outputs = dict.fromkeys(Path(f) / n for j in jobs for f in j.folders for n in j.stage_names)
    inputs = [p for j in jobs for p in j.inputs if isinstance(p, Path)]
    check_outputs([(p, "output") for p in outputs] + ([(report, "report")] if report else [])
                  + ([(journal, "journal")] if journal else []), inputs)


def run_batch(command: str, jobs: Sequence[Job], setup: BatchSetup, on_result: Callable[[Job, JobResult], None]
              | None = None, progress: Tick | None = None, report: ReportBuilder | None = None) -> BatchRun:
    """Run ``jobs`` as ``command`` with ``setup`` (see the module); what ran, in job order.

    ``report(info, jobs, results, seconds)`` builds the ``--report`` (default: :func:`batch_report`).
    """
    info = batch_section(command, jobs, setup.shard, setup.engine.describe())
    selected = select_shard(jobs, setup.shard)
    check_paths(jobs, setup.report, setup.journal_path)
    previous = None
    if setup.resume and setup.journal_path is not None:   # a journal or report of another batch: refused now
        previous = read_previous(setup.journal_path, setup.report, info, {j.key for j in selected})
    build = report or (lambda i, js, rs, s: batch_report(command, i, js, rs, s))
    run = OutputRun()
    t0 = time.perf_counter()
    with run.guard():  # a failure of the run itself (report, Ctrl-C, SIGTERM) removes what it wrote
        for folder in dict.fromkeys(f for j in selected for f in j.folders):
            run.folder_for(Path(folder) / "_")
        for p in (setup.report, setup.journal_path):
            if p is not None:
                run.folder_for(p)
        fresh_journal = setup.journal_path is not None and not setup.journal_path.exists()
        journal = Journal(setup.journal_path, info, setup.resume, setup.report, previous) if setup.journal_path \
            else None
        ended = [0]

        def count(job: Job, result: JobResult) -> None:
            ended[0] += 1
            if on_result is not None:
                on_result(job, result)

        try:
            results = run_jobs(selected, setup.engine, progress, count, journal, setup.resume)
        except BaseException as e:
            if isinstance(e, (KeyboardInterrupt, Interrupted)):
                note_batch_progress(e, ended[0], len(selected))
            if fresh_journal and not ended[0]:   # no job ended (a scheduler never reached): no journal
                run.wrote([setup.journal_path])
            raise
        finally:
            if journal is not None:
                journal.close()
        seconds = time.perf_counter() - t0
        if setup.report is not None:   # a report that cannot be written takes this run's outputs with it
            run.wrote(o["path"] for r in results if not r.skipped for o in r.outputs)
            run.wrote([setup.journal_path] if fresh_journal else [])
            write_report(setup.report, build(info, selected, results, seconds))
    done = BatchRun(info, selected, results, seconds)
    if done.failed:
        run.remove_empty_folders()  # folders made for outputs that never came
    return done
