"""The ``--report`` of an export: inputs and their SHA-256, outputs (sizes, SHA-256), timings,
warnings and errors, as JSON."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mhr_cli.constants import GENERATOR
from mhr_cli.errors import InvalidOutput
from mhr_cli.outputs import check_output
from mhr_cli.export.plan import Plan
from mhr_cli.distributed.report import batch_section, job_record, summary
from mhr_cli.distributed.job import JobResult
from mhr_cli.export.run import export_jobs
from mhr_cli.files import write_bytes_atomic


def build_report(plan: Plan, results: list[JobResult], seconds: float,
                 batch: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``--report`` JSON: inputs, outputs (size, SHA-256), timings, warnings, errors; ``batch``
    (:func:`mhr_cli.distributed.batch_section`) says which batch and shard it is."""
    jobs = []
    for j, r, job in zip(plan.jobs, results, export_jobs(plan)):
        entry: dict[str, Any] = {
            "index": j.index, "source": j.label, "params": str(j.params) if j.params else None,
            "params_sha256": r.details.get("params_sha256"), "model": r.details.get("model", {}), "format": j.format, "lods": list(j.lods),
            "output": str(j.output),
            "options": {"fps": j.fps, "bake_identity": j.bake_identity, "bake_correctives": j.bake_correctives,
                        "correctives": j.correctives, "clamp": j.clamp, "morph_range": j.morph_range,
                        "max_influences": j.max_influences, "units": j.length_unit},
            "status": r.status, "outputs": r.outputs, "seconds": round(r.seconds, 4), "warnings": r.warnings,
            "notes": r.notes,
        }
        if not r.ok:
            entry["error"] = r.error
            entry["exit_code"] = r.exit_code
            if r.traceback:
                entry["traceback"] = r.traceback
        entry.update(job_record(job, r))
        jobs.append(entry)
    s = summary(results, seconds)
    return {"format": "mhr-export-report/1", "generator": GENERATOR, "ok": s["failed"] == 0,
            "assets": str(plan.assets), "batch": batch or batch_section("export", export_jobs(plan), None),
            "jobs": jobs, "summary": s}


def write_report(path: Path, report: dict[str, Any]) -> None:
    """Write the report as indented JSON, atomically."""
    write_bytes_atomic(path, (json.dumps(report, indent=2) + "\n").encode("utf-8"))


def check_report_path(path: Path | None) -> None:
    """Fail before any work if the report cannot be written (a missing folder is made later)."""
    if path is None:
        return
    if Path(path).is_dir():
        raise InvalidOutput(f"{path}: --report is a folder, not a file")
    check_output(Path(path), "report")
