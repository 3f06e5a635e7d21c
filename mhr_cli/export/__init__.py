"""``mhr export`` as a library: plan jobs (validated before any work), run them, report.

    from mhr_cli.export import Options, plan_export, run_plan
    plan = plan_export(Path("jobs.yaml"), Path("out"))
    results = run_plan(plan, jobs=2)

``write_export`` evaluates and writes one file directly (``write_export("a.glb", model, params)``).
"""
from mhr_cli.export.manifest import Options
from mhr_cli.export.plan import Plan, PlannedJob, plan_export
from mhr_cli.export.report import build_report
from mhr_cli.export.run import export_jobs, run_job, run_plan, write_export, writer_input

__all__ = ["Options", "Plan", "PlannedJob", "plan_export", "build_report",
           "export_jobs", "run_job", "run_plan", "write_export", "writer_input"]
