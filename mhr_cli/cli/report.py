"""``mhr report merge``: join the reports of a batch's shards into one."""
from __future__ import annotations

from pathlib import Path

import click

from mhr_cli.cli.shared import SafePath, CliError, output_option


@click.group("report")
def report_group() -> None:
    """Batch reports: merge the shards' reports of one batch."""


@report_group.command("merge")
@click.argument("reports", nargs=-1, required=True, type=SafePath(dir_okay=False, path_type=Path))
@output_option("The merged report (JSON).")
@click.option("--allow-partial", is_flag=True, help="Accept a subset of the shards (the merged report then "
              "says complete: false); by default every shard and job of the batch must be there.")
def merge_cmd(reports: tuple[Path, ...], output: Path, allow_partial: bool) -> None:
    """Merge shard reports (``--shard I/N`` runs of one batch): checks each against the report schema,
    that they belong to one batch, that no job or shard appears twice and every job is in its shard,
    and recomputes the summary from the jobs.

    \b
    Example:
      mhr report merge r1.json r2.json r3.json -o all.json
    """
    from mhr_cli.distributed import merge_reports
    from mhr_cli.distributed.report import check_report_path, write_report
    from mhr_cli.outputs import check_outputs

    check_report_path(output)
    check_outputs([(output, "merged report")], reports)   # never over one of the shards' reports
    merged = merge_reports(list(reports))
    b, s = merged["batch"], merged["summary"]
    if not b["complete"] and not allow_partial:
        raise CliError(f"the reports hold shards {b['shards']} of {b['of']} and {s['jobs']} of the batch's "
                       f"{b['jobs']} jobs; give them all (or --allow-partial)", 4)
    write_report(output, merged)
    click.echo(f"wrote {output}: {len(reports)} reports, shards {b['shards']} of {b['of']}; {s['jobs']} jobs: "
               f"{s['succeeded']} ok, {s['failed']} failed, {s['skipped']} finished earlier; "
               f"{s['files']} files, {s['bytes'] / 1e6:.1f} MB")
    if s["failed"]:
        raise CliError(f"{s['failed']} of {s['jobs']} jobs failed in the merged batch", 1)


COMMANDS = [report_group]
