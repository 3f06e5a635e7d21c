"""The options every batch command shares: ``--jobs``, ``--scheduler``, ``--shard``, ``--resume``,
``--journal``, ``--report``; and how they become an engine, a shard and a journal."""
from __future__ import annotations

import sys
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


def batch_setup(jobs: int, scheduler: str | None, shard: str | None, resume: bool, journal: Path | None,
                report: Path | None) -> Any:
    """The library's :func:`mhr_cli.distributed.runner.batch_setup` (checked before any work)."""
    from mhr_cli.distributed.runner import batch_setup as setup

    return setup(jobs, scheduler, shard, resume, journal, report)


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


def run_batch(command: str, jobs: list, setup: Any, describe: Callable | None = None, single: bool = False,  # noqa: ANN001
              report: Callable | None = None, bar: bool = True, frames: str | None = None) -> Any:
    """Run a command's jobs through the library's one runner (:func:`mhr_cli.distributed.runner.run_batch`),
    printing a line per job as it ends (a live bar on a terminal, when ``bar``; ``frames``: the label
    of a per-frame progress of one file) and, for a batch, a summary; raise a CliError when a job
    failed (``single``: the job's own error and exit code)."""
    from mhr_cli.cli.shared import CliError
    from mhr_cli.distributed import select_shard
    from mhr_cli.distributed.runner import run_batch as run

    show = result_printer(describe, errors=not single)
    selected = select_shard(jobs, setup.shard)
    total = sum(j.steps for j in selected)
    if frames is not None:   # one file's frames: a bar on a terminal, else a line per quarter and every 10 s
        from mhr_cli.cli.shared import progress_bar

        lines, tick = progress_bar(total, frames)
        with lines:
            done = run(command, jobs, setup, None, lambda n: [tick(None) for _ in range(n)], report)
        for j, r in zip(done.jobs, done.results):
            show(j, r)
    elif bar and sys.stderr.isatty() and selected:
        from mhr_cli.cli.shared import progress_bar

        pb, tick = progress_bar(total, command, tty=True)
        with pb:
            done = run(command, jobs, setup, None, lambda n: [tick(None) for _ in range(n)], report)
        for j, r in zip(done.jobs, done.results):
            show(j, r)
    elif sys.stderr.isatty() or not selected:
        done = run(command, jobs, setup, show, None, report)
    else:  # lines as jobs finish (logs, CI), and a progress line whenever the log was silent for 10 s
        from mhr_cli.cli.shared import ProgressLines

        lines = ProgressLines(total, command, "step(s)", quarters=False)

        def show_heard(job, result) -> None:  # noqa: ANN001
            show(job, result)
            lines.heard()

        with lines:
            done = run(command, jobs, setup, show_heard, lambda n: [lines(None) for _ in range(n)], report)
    failed = done.failed
    if not single:
        click.echo(batch_summary(done.results, done.seconds), err=bool(failed))
    if failed:
        first = failed[0]
        if single:
            raise CliError(first.error or f"{command} failed", first.exit_code or 1)
        raise CliError(f"{len(failed)} of {len(done.results)} jobs failed", first.exit_code or 1)
    return done


def fit_description(r) -> str:  # noqa: ANN001
    """``F frame(s); vertex error mean X mm, worst frame Y mm``."""
    d = r.details
    e = d.get("vertex_error_mm", {})
    if "chunks" in d:
        return (f"{d.get('frames', '?')} frame(s) stitched from {d['chunks']} chunks; vertex error mean "
                f"{e.get('mean', 0):.2f} mm, worst frame {e.get('max', 0):.2f} mm")
    return (f"{d.get('frames', '?')} frame(s) in {r.seconds:.2f} s; vertex error mean {e.get('mean', 0):.2f} mm, "
            f"worst frame {e.get('max', 0):.2f} mm")
