"""The ``--report`` of an export: inputs and their SHA-256, outputs (sizes, SHA-256), timings,
warnings and errors, as JSON."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from mhr_cli.constants import GENERATOR
from mhr_cli.distributed.job import Job, JobResult
from mhr_cli.distributed.report import batch_section, job_record, summary


def build_report(batch: dict[str, Any] | None, jobs_run: list[Job], results: list[JobResult],
                 seconds: float, assets: Path | None = None) -> dict[str, Any]:
    """The ``--report`` JSON of the export jobs that ran (:func:`mhr_cli.export.run.export_jobs`):
    inputs, outputs (size, SHA-256), timings, warnings, errors; ``batch``
    (:func:`mhr_cli.distributed.batch_section`) says which batch and shard it is."""
    jobs = []
    assets = assets if assets is not None or not jobs_run else jobs_run[0].payload[1]
    for job, r in zip(jobs_run, results):
        j = job.payload[0]
        entry: dict[str, Any] = {
            "index": j.index, "source": j.label, "params": str(j.params) if j.params else None,
            "params_sha256": r.details.get("params_sha256"), "model": r.details.get("model", {}), "format": j.format, "lods": list(j.lods),
            "output": str(j.output),
            "options": {"fps": j.rig.fps, "bake_identity": j.rig.bake_identity,
                        "bake_correctives": j.rig.bake_correctives, "correctives": j.rig.correctives, "clamp": j.clamp,
                        "morph_range": j.rig.morph_range, "max_influences": j.rig.max_influences,
                        "units": j.rig.units},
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
            "assets": str(assets), "batch": batch or batch_section("export", jobs_run, None),
            "jobs": jobs, "summary": s}
