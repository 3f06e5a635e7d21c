"""``mhr info``: what a model holds."""
from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import click

from mhr_cli.cli.shared import assets_option, lod_option


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable form of :func:`mhr_cli.assets.describe_assets`."""
    p = s["parameters"]
    lines = [f"assets: {s['assets']}",
             f"skeleton: {s['joints']} joints (root '{s['root']}')",
             f"parameters: {p['total']} ({p['pose']} pose + {p['scale']} skeleton scale), "
             f"{p['limits']} limits, sets: {', '.join(f'{k} ({v})' for k, v in p['sets'].items())}",
             f"blendshapes: {s['identity_blendshapes']} identity, {s['expression_blendshapes']} expression",
             f"model definition: {s['model_definition']}",
             "LOD  vertices   faces  influences  UVs  correctives"]
    for n, lod in s["lods"].items():
        corr = f"yes ({lod['corrective_hidden_units']} hidden)" if lod["correctives"] else "no"
        lines.append(f"{n:>3}  {lod['vertices']:>8}  {lod['faces']:>6}  {lod['max_influences']:>10}  "
                     f"{'yes' if lod['uvs'] else 'no':>3}  {corr}")
    for note in s.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


@click.command("info")
@assets_option
@lod_option(default="all", allow_all=True)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def info(assets: Path | None, lod: str, as_json: bool) -> None:
    """Summarise a model: LODs, skeleton, parameters, blendshapes, correctives, sources."""
    from mhr_cli.assets import describe_assets
    from mhr_cli.errors import user_facing

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = describe_assets(assets, None if lod == "all" else int(lod))
    notes = set(summary.get("notes", []))
    for w in caught:  # what the summary lists as a note is not said again as a warning
        if user_facing(w.category, w.filename) and str(w.message) not in notes:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
    else:
        click.echo(format_summary(summary))


COMMANDS = [info]
