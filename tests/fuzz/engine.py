"""Run one reader over generated inputs; count failures, time each input, measure peak RSS."""
from __future__ import annotations

import hashlib
import random
import resource
import signal
import tempfile
import time
import traceback
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mhr_cli.errors import MhrError
from tests.fuzz.targets import READERS

HANG_SECONDS = 10.0
# Address space a reader may add while fuzzed: past it an allocation raises MemoryError (a
# failure) instead of swapping a shared machine. Above the 2 GB RSS limit of the acceptance.
MEMORY_BUDGET = 3 << 30


def _vm_bytes() -> int:
    try:
        return int(Path("/proc/self/statm").read_text().split()[0]) * resource.getpagesize()
    except (OSError, ValueError, IndexError):
        return 0


class _Hang(Exception):
    pass


@dataclass
class Failure:
    kind: str          # "exception", "hang", "memory"
    detail: str
    input_file: str    # where the input was saved (outside the repository)


@dataclass
class Stats:
    reader: str
    inputs: int = 0
    failures: list[Failure] = field(default_factory=list)
    slowest_s: float = 0.0
    slowest_input: str = ""
    peak_rss_mb: float = 0.0
    seconds: float = 0.0

    def summary(self) -> dict:
        d = asdict(self)
        d["failures"] = [asdict(f) for f in self.failures[:20]]
        d["failure_count"] = len(self.failures)
        return d


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _on_alarm(signum, frame):  # noqa: ANN001
    raise _Hang()


def check_input(reader: str, path: Path, ctx: object) -> str | None:
    """Read one file with ``reader``: None when it passes, else a one-line failure description."""
    r = READERS[reader]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r.read(path, ctx)
    except MhrError as e:
        msg = str(e)
        if len(msg) > 1000 or not msg.isprintable():
            return f"message not one printable line of at most 1000 characters ({len(msg)}): {msg[:200]!r}"
        return None
    except _Hang:
        raise
    except RecursionError:
        return "RecursionError"
    except Exception as e:  # noqa: BLE001 - anything else escaping a reader is the bug we look for
        tb = traceback.extract_tb(e.__traceback__)
        where = f"{Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else "?"
        return f"{type(e).__name__} at {where}: {str(e)[:200]}"
    return None


def run(reader: str, n: int, seed: int = 0, save_dir: Path | None = None, timeout: float = HANG_SECONDS,
        log_every: int = 0) -> Stats:
    """``n`` generated inputs through ``reader``; failing inputs are written to ``save_dir``."""
    r = READERS[reader]
    rng = random.Random(f"{reader}-{seed}")
    seeds = r.seeds()
    ctx = r.context()
    stats = Stats(reader)
    start = time.perf_counter()
    old = signal.signal(signal.SIGALRM, _on_alarm)
    old_as = resource.getrlimit(resource.RLIMIT_AS)
    vm = _vm_bytes()
    if vm:
        limit = vm + MEMORY_BUDGET
        if old_as[1] != resource.RLIM_INFINITY:
            limit = min(limit, old_as[1])
        resource.setrlimit(resource.RLIMIT_AS, (limit, old_as[1]))
    try:
        with tempfile.TemporaryDirectory(prefix=f"mhr-fuzz-{reader}-") as tmp:
            # warm-up (imports, first-call caches) outside the timings, on a throw-away generator
            warm_rng = random.Random(-1)
            for _ in range(8):
                warm, suffix = r.make(warm_rng, seeds)
                (Path(tmp) / f"warm{suffix}").write_bytes(warm)
                check_input(reader, Path(tmp) / f"warm{suffix}", ctx)
            for i in range(n):
                data, suffix = r.make(rng, seeds)
                path = Path(tmp) / f"input{i % 7}{suffix}"
                path.write_bytes(data)
                t0 = time.perf_counter()
                signal.setitimer(signal.ITIMER_REAL, timeout * 3)
                try:
                    problem = check_input(reader, path, ctx)
                except _Hang:
                    problem = f"hang: still running after {timeout * 3:.0f} s"
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                dt = time.perf_counter() - t0
                stats.inputs += 1
                if dt > stats.slowest_s:
                    stats.slowest_s, stats.slowest_input = dt, hashlib.sha1(data).hexdigest()[:12]
                if problem is None and dt > timeout:
                    problem = f"hang: took {dt:.1f} s"
                if log_every and (i + 1) % log_every == 0:
                    print(f"[{reader}] {i + 1} inputs, {len(stats.failures)} failures, slowest "
                          f"{stats.slowest_s:.2f} s, peak RSS {_peak_rss_mb():.0f} MB", flush=True)
                if problem is None:
                    continue
                name = hashlib.sha1(data).hexdigest()[:12] + suffix
                saved = ""
                if save_dir is not None:
                    save_dir.mkdir(parents=True, exist_ok=True)
                    (save_dir / name).write_bytes(data)
                    saved = str(save_dir / name)
                stats.failures.append(Failure("hang" if problem.startswith("hang") else "exception", problem, saved))
                if log_every:
                    print(f"[{reader}] input {i}: {problem} ({saved})", flush=True)
    finally:
        signal.signal(signal.SIGALRM, old)
        resource.setrlimit(resource.RLIMIT_AS, old_as)
    stats.seconds = time.perf_counter() - start
    stats.peak_rss_mb = _peak_rss_mb()
    return stats
