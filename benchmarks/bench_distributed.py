"""Throughput of the Dask engine: 1 vs 2 workers (LocalCluster) on this machine, for a batch of
LOD1 exports and a batch of LOD6 fits; and what one job costs in time and peak memory per LOD.

    python benchmarks/bench_distributed.py [--runs 3] [--exports 12] [--fits 6] [--frames 20]

Each batch runs on a warm cluster (the workers have loaded the model once, as in a real run);
the median of the runs is reported, with the speed-up (2-worker throughput / 1-worker) and the
efficiency (speed-up / 2). Per-LOD costs run in a fresh process each (peak RSS = ru_maxrss).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import REFERENCE, machine  # noqa: E402

ONE_JOB = r"""
import json, resource, sys, time, warnings
warnings.simplefilter("ignore")
from pathlib import Path
import numpy as np
kind, lod, out = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
from mhr_cli.distributed import Engine, run_jobs
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if kind == "export":
    from mhr_cli.export import plan_export
    from mhr_cli.export.run import export_jobs
    jobs = export_jobs(plan_export(None, out / f"rest_lod{lod}.glb", None, __import__("mhr_cli.export", fromlist=["Options"]).Options(lod=str(lod))))
else:
    from mhr_cli.assets import load_model
    from mhr_cli.fit.jobs import FitSpec, plan_fit
    from tests.distributed_helpers import target_vertices
    assets = None if sys.argv[4] == "default" else Path(sys.argv[4])
    m = load_model(assets, lod)
    np.save(out / "t.npy", target_vertices(m, 10, 1))
    jobs = plan_fit(out / "t.npy", out / "fit.npz", FitSpec(out / "t.npy", out / "fit.npz", assets, lod))
t0 = time.perf_counter()
r = run_jobs(jobs, Engine("serial"))[0]
dt = time.perf_counter() - t0
assert r.ok, r.error
print(json.dumps({"seconds": dt, "per_frame": dt / (10 if kind == "fit" else 1),
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def per_lod_costs(folder: Path) -> list[dict]:
    rows = []
    for kind, lods, assets in (("export", range(1, 7), "default"), ("fit", (1, 6), "default"),
                               ("fit", (6,), str(REFERENCE))):
        for lod in lods:
            sub = Path(tempfile.mkdtemp(dir=folder))
            out = subprocess.run([sys.executable, "-c", ONE_JOB, kind, str(lod), str(sub), assets],
                                 capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
            if out.returncode != 0:
                raise SystemExit(out.stderr)
            rec = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append({"kind": kind, "lod": lod, "assets": "real" if assets != "default" else "default", **rec})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--exports", type=int, default=12)
    ap.add_argument("--fits", type=int, default=6)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--skip-lods", action="store_true")
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    import distributed

    from mhr_cli.assets import load_model
    from mhr_cli.distributed import Engine, run_jobs
    from mhr_cli.distributed.dask_engine import start_local_cluster
    from mhr_cli.fit.jobs import FitSpec, plan_fit
    from mhr_cli.export import plan_export
    from mhr_cli.export.run import export_jobs
    from tests.distributed_helpers import target_vertices, write_params_json

    print(machine())
    tmp = Path(tempfile.mkdtemp(prefix="bench-dist-"))
    m1 = load_model(None, 1)
    (tmp / "params").mkdir()
    jobs = []
    for i in range(a.exports):
        write_params_json(m1, tmp / "params" / f"p{i:02d}.json", 1, seed=i)
        jobs.append({"params": f"params/p{i:02d}.json", "output": f"e{i:02d}.glb", "lod": 1})
    (tmp / "jobs.json").write_text(json.dumps({"jobs": jobs}))
    m6 = load_model(REFERENCE, 6)
    (tmp / "targets").mkdir()
    for i in range(a.fits):
        np.save(tmp / "targets" / f"t{i}.npy", target_vertices(m6, a.frames, seed=i))

    def batches(out: Path) -> dict:
        for s in ("e", "f"):
            (out / s).mkdir(parents=True, exist_ok=True)
        return {"LOD1 exports": export_jobs(plan_export(tmp / "jobs.json", out / "e")),
                "LOD6 fits": plan_fit(tmp / "targets", out / "f", FitSpec(tmp / "targets", out / "f", REFERENCE, 6))}

    results: dict[str, dict[int, float]] = {}
    for workers in (1, 2):
        cluster = start_local_cluster(workers, 2)
        try:
            with distributed.Client(cluster, set_as_default=False) as c:
                c.wait_for_workers(workers)
            engine = Engine("dask", address=cluster.scheduler_address)
            warm = batches(tmp / f"warm{workers}")
            for jl in warm.values():   # every worker loads its models once (as in a long run)
                run_jobs(jl * 1, engine)
            for name in ("LOD1 exports", "LOD6 fits"):
                times = []
                for r in range(a.runs):
                    jl = batches(tmp / f"w{workers}r{r}")[name]
                    t0 = time.perf_counter()
                    res = run_jobs(jl, engine)
                    times.append(time.perf_counter() - t0)
                    assert all(x.ok for x in res), [x.error for x in res if not x.ok]
                results.setdefault(name, {})[workers] = statistics.median(times)
        finally:
            cluster.close()
    print("\n| batch | jobs | 1 worker s | 2 workers s | speed-up | efficiency |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, r in results.items():
        n = a.exports if name.startswith("LOD1") else a.fits
        unit = f"{n} × 1 frame" if name.startswith("LOD1") else f"{n} × {a.frames} frames"
        sp = r[1] / r[2]
        print(f"| {name} | {unit} | {r[1]:.2f} | {r[2]:.2f} | {sp:.2f}× | {sp / 2:.0%} |")
    if not a.skip_lods:
        print("\n| job | LOD | model | seconds | s/frame | peak RSS MB |")
        print("| --- | ---: | --- | ---: | ---: | ---: |")
        for row in per_lod_costs(tmp):
            print(f"| {row['kind']} | {row['lod']} | {row['assets']} | {row['seconds']:.2f} | "
                  f"{row['per_frame']:.3f} | {row['peak_mb']:.0f} |")


if __name__ == "__main__":
    main()
