"""Long fuzz mode: ``python -m tests.fuzz [--reader NAME ...] [--n 10000] [--seed 0] [--out DIR]``.

Each reader runs in its own process (so its peak RSS is its own), prints one JSON line of
figures (inputs, failures, slowest input in seconds, peak RSS in MB) and keeps every failing
input in ``--out`` (default ``/tmp/mhr-fuzz-failures/<reader>/``). Exit status 1 when any reader
had a failure, an input over 10 s, or a peak RSS over 2 GB.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

LIMIT_MB = 2048


def main(argv: list[str] | None = None) -> int:
    from tests.fuzz.targets import READERS

    ap = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--reader", action="append", choices=sorted(READERS), help="reader(s) to fuzz (default: all)")
    ap.add_argument("--n", type=int, default=10_000, help="inputs per reader (default 10000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/mhr-fuzz-failures"))
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one reader in this process
    args = ap.parse_args(argv)
    if args.one:
        from tests.fuzz.engine import run

        st = run(args.one, args.n, args.seed, args.out / args.one, log_every=max(1, args.n // 10))
        print("RESULT " + json.dumps(st.summary()), flush=True)
        return 0
    bad = False
    rows = []
    for name in args.reader or sorted(READERS):
        env = dict(os.environ, MHR_FUZZ_LONG="1")
        proc = subprocess.Popen([sys.executable, "-W", "ignore", "-m", "tests.fuzz", "--one", name, "--n",
                                 str(args.n), "--seed", str(args.seed), "--out", str(args.out)],
                                stdout=subprocess.PIPE, text=True, env=env, cwd=Path(__file__).resolve().parents[2])
        result = None
        for line in proc.stdout:  # progress as it comes (every tenth of the run)
            if line.startswith("RESULT "):
                result = json.loads(line[7:])
            else:
                print(line.rstrip(), flush=True)
        proc.wait()
        if result is None:
            print(f"{name}: the fuzzing process died (exit {proc.returncode})", flush=True)
            bad = True
            continue
        rows.append(result)
        ok = result["failure_count"] == 0 and result["slowest_s"] <= 10 and result["peak_rss_mb"] < LIMIT_MB
        bad |= not ok
        print(json.dumps({k: result[k] for k in ("reader", "inputs", "failure_count", "slowest_s", "peak_rss_mb",
                                                 "seconds")}), flush=True)
    print(f"{'reader':10} {'inputs':>7} {'failures':>8} {'slowest s':>9} {'peak RSS MB':>11}")
    for r in rows:
        print(f"{r['reader']:10} {r['inputs']:7d} {r['failure_count']:8d} {r['slowest_s']:9.2f} {r['peak_rss_mb']:11.0f}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
