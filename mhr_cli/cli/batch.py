"""The options every batch command shares: ``--jobs``, ``--scheduler``, ``--shard``, ``--resume``,
``--journal``, ``--report``; and how they become an engine, a shard and a journal."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import click


def batch_options(f: Callable) -> Callable:
    """The batch options (see docs/scale.md)."""
    f = click.option("--journal", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="Journal of finished jobs (JSON lines, fsynced per job). [default: REPORT.journal]")(f)
    f = click.option("--resume", is_flag=True,
                     help="Skip jobs a previous run finished (same input SHA-256, options and mhr version, "
                          "outputs present), from its journal or report.")(f)
    f = click.option("--shard", default=None, metavar="I/N",
                     help="Run only shard I of N of the batch (a stable split by output path; for CI "
                          "matrices and array jobs; join the reports with `mhr report merge`).")(f)
    f = click.option("--scheduler", default=None, envvar="MHR_SCHEDULER", show_envvar=True, metavar="ADDRESS",
                     help="Run the jobs on a Dask scheduler (tcp://host:8786), or 'local:N' for a local Dask "
                          "cluster of N processes. Needs mhr[distributed].")(f)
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
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise InvalidOutput(f"{path}: journal folder '{folder}' does not exist")
        if path.is_dir():
            raise InvalidOutput(f"{path}: --journal is a folder, not a file")
    return Batch(engine_for(jobs, scheduler), parse_shard(shard), resume, path, report)


def batch_summary(results: list, seconds: float) -> str:  # noqa: ANN001
    """``N jobs: a ok, b failed, c skipped; F files, X MB in S s``."""
    failed = sum(not r.ok for r in results)
    skipped = sum(r.skipped for r in results)
    outs = [o for r in results for o in r.outputs if not o.get("intermediate")]
    extra = f", {skipped} finished earlier (--resume)" if skipped else ""
    return (f"{len(results)} jobs: {len(results) - failed} ok, {failed} failed{extra}; "
            f"{len(outs)} files, {sum(o['bytes'] for o in outs) / 1e6:.1f} MB in {seconds:.1f} s")
