"""The options every batch command shares: ``--jobs``, ``--scheduler``, ``--shard``, ``--resume``,
``--journal``, ``--report``; and how they become an engine, a shard and a journal."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import click

from mhr_cli.cli.shared import SafePath, scheduler_option


def batch_options(f: Callable) -> Callable:
    """The batch options (see docs/scale.md)."""
    f = click.option("--journal", type=SafePath(dir_okay=False, path_type=Path), default=None,
                     help="Journal of finished jobs (JSON lines, fsynced per job). [default: REPORT.journal]")(f)
    f = click.option("--resume", is_flag=True,
                     help="Skip jobs a previous run finished (same input SHA-256, options and mhr version, "
                          "outputs present), from its journal or report.")(f)
    f = click.option("--shard", default=None, metavar="I/N",
                     help="Run only shard I of N of the batch (a stable split by output path; for CI "
                          "matrices and array jobs; join the reports with `mhr report merge`).")(f)
    f = click.option("--scheduler", default=None, envvar="MHR_SCHEDULER", show_envvar=True, metavar="ADDRESS",
                     callback=scheduler_option,
                     help="Run the jobs on a Dask scheduler (tcp://host:8786), or 'local:N' for a local Dask "
                          "cluster of N processes. Needs mhr-cli[distributed].")(f)
    return click.option("--jobs", "jobs", type=click.IntRange(min=1), default=1, show_default=True,
                        help="Local worker processes for a batch.")(f)


@dataclass
class Batch:
    """A batch command's engine, shard and journal, from its options."""

    engine: Any
    shard: tuple[int, int] | None
    resume: bool
    journal_path: Path | None
    report: Path | None
    journal: Any = None

    def open(self, batch: dict[str, Any]) -> Any:
        """Open the journal (None without ``--report``/``--journal``)."""
        from mhr_cli.distributed import Journal

        if self.journal_path is not None:
            self.journal = Journal(self.journal_path, batch, self.resume, self.report)
        return self.journal

    def close(self) -> None:
        if self.journal is not None:
            self.journal.close()


def batch_setup(jobs: int, scheduler: str | None, shard: str | None, resume: bool, journal: Path | None,
                report: Path | None) -> Batch:
    """Check the batch options before any work."""
    from mhr_cli.distributed import engine_for, journal_path, parse_shard
    from mhr_cli.errors import InvalidOutput

    if scheduler and jobs > 1:
        raise InvalidOutput("give --jobs N (local processes) or --scheduler ADDRESS (Dask), not both")
    path = journal_path(report, journal)
    if resume and path is None:
        raise InvalidOutput("--resume needs the previous run's --report FILE (its journal FILE.journal records "
                            "each finished job) or --journal FILE")
    if path is not None:
        from mhr_cli.outputs import check_output

        if path.is_dir():
            raise InvalidOutput(f"{path}: --journal is a folder, not a file")
        check_output(path, "journal")
    return Batch(engine_for(jobs, scheduler), parse_shard(shard), resume, path, report)


def batch_summary(results: list, seconds: float) -> str:  # noqa: ANN001
    """``N jobs: a ok, b failed, c skipped; F files, X MB in S s``."""
    failed = sum(not r.ok for r in results)
    skipped = sum(r.skipped for r in results)
    outs = [o for r in results for o in r.outputs if not o.get("intermediate")]
    extra = f", {skipped} finished earlier (--resume)" if skipped else ""
    return (f"{len(results)} jobs: {len(results) - failed} ok, {failed} failed{extra}; "
            f"{len(outs)} files, {sum(o['bytes'] for o in outs) / 1e6:.1f} MB in {seconds:.1f} s")


def result_printer(describe: Callable | None = None, errors: bool = True) -> Callable:
    """The per-job printer of a batch: each warning and note once, a line per output (the job's
    ``describe(result)`` on its first file), the job's error in context (``errors``) and any traceback."""
    from mhr_cli.errors import one_line
    from mhr_cli.export.plan import in_context

    shown: set[str] = set()

    def show(job, r) -> None:  # noqa: ANN001
        for kind, messages in (("warning", r.warnings), ("note", r.notes)):
            for m in messages:
                if m not in shown:
                    shown.add(m)
                    click.echo(f"{kind}: {one_line(m)}", err=True)
        described = False
        for o in r.outputs:
            if o.get("intermediate"):
                continue
            if r.skipped:
                click.echo(f"kept {o['path']} ({o['bytes']:,} bytes) (finished earlier)")
            else:   # the job's description once, on its first file (a clip's segments, a BVH's sidecar)
                click.echo(f"wrote {o['path']}" + (f": {describe(r)}" if describe and not described
                                                   else f" ({o['bytes']:,} bytes)"))
                described = True
        if not r.ok and errors:
            click.echo(f"error: {one_line(in_context(job.label, r.error or 'failed'))}", err=True)
        if r.traceback:
            click.echo(r.traceback, err=True)

    return show


def run_batch(command: str, jobs: list, setup: Batch, describe: Callable | None = None) -> None:  # noqa: ANN001
    """Run a batch command's jobs (shard, journal, resume, engine), print a line per job as it
    ends and a summary, write ``--report``; raise a CliError when any job failed."""
    import sys
    import time

    from mhr_cli.cli.shared import CliError
    from mhr_cli.distributed import batch_report, batch_section, run_jobs, select_shard
    from mhr_cli.export import write_report
    from mhr_cli.outputs import OutputRun

    info = batch_section(command, jobs, setup.shard, setup.engine.describe())
    selected = select_shard(jobs, setup.shard)
    show = result_printer(describe)

    t0 = time.perf_counter()
    run = OutputRun()
    for p in (setup.report, setup.journal_path):
        if p is not None:
            run.folder_for(p)
    fresh_journal = setup.journal_path is not None and not setup.journal_path.exists()
    try:
        setup.open(info)
        if sys.stderr.isatty() and selected:
            with click.progressbar(length=max(1, sum(j.steps for j in selected)), label=command,
                                   file=sys.stderr) as bar:
                results = run_jobs(selected, setup.engine, bar.update, None, setup.journal, setup.resume)
            for j, r in zip(selected, results):
                show(j, r)
        else:
            results = run_jobs(selected, setup.engine, None, show, setup.journal, setup.resume)
    finally:
        setup.close()
    seconds = time.perf_counter() - t0
    if setup.report is not None:
        with run.guard():  # a report that cannot be written takes this run's outputs with it
            run.wrote(o["path"] for r in results if not r.skipped for o in r.outputs)
            run.wrote([setup.journal_path] if fresh_journal else [])
            write_report(setup.report, batch_report(command, info, selected, results, seconds))
    failed = [r for r in results if not r.ok]
    click.echo(batch_summary(results, seconds), err=bool(failed))
    if failed:
        raise CliError(f"{len(failed)} of {len(results)} jobs failed", failed[0].exit_code or 1)


def fit_description(r) -> str:  # noqa: ANN001
    """``F frame(s); vertex error mean X mm, worst frame Y mm``."""
    d = r.details
    e = d.get("vertex_error_mm", {})
    if "chunks" in d:
        return (f"{d.get('frames', '?')} frame(s) stitched from {d['chunks']} chunks; vertex error mean "
                f"{e.get('mean', 0):.2f} mm, worst frame {e.get('max', 0):.2f} mm")
    return (f"{d.get('frames', '?')} frame(s) in {r.seconds:.2f} s; vertex error mean {e.get('mean', 0):.2f} mm, "
            f"worst frame {e.get('max', 0):.2f} mm")
