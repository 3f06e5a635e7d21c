"""Where a batch's jobs run: here (serial), in local worker processes, or on a Dask cluster.

:func:`run_jobs` is the one entry point of every batch command. It cleans the staging
folders a killed run left, skips the jobs a previous run finished (``resume``), runs the rest
in dependency order on the chosen :class:`Engine`, journals each result as it arrives and
calls ``progress``/``on_result`` exactly as the local pool always did, so bars, logs and
reports look the same whatever ran the jobs.

Failures stay isolated: a job's own error is in its result; a worker process that dies is
replaced and its job run again elsewhere, at most ``retries`` more times (Dask: the
scheduler's ``allowed-failures``), after which the job fails with that reason.

Only this process publishes: the local pool's workers and Dask's only stage a job's files, and
the result's arrival here moves them into place (:class:`~mhr_cli.distributed.staging.RunStaging`),
with SIGINT and SIGTERM held, in the order the results arrive, as the serial engine does.
Interrupted (Ctrl-C, SIGTERM, a failing callback), a run publishes nothing more: the local pool's
workers are killed and every staging folder of the run removed.
"""
from __future__ import annotations

import collections
import contextlib
import os
import signal
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

from mhr_cli.distributed.address import check_scheduler
from mhr_cli.distributed.dask_engine import DaskBackend
from mhr_cli.distributed.job import Job, JobResult, Tick, call_job, fingerprint
from mhr_cli.distributed.journal import Journal, finished
from mhr_cli.distributed.staging import Pending, RunStaging, clean_staging, deferred_job
from mhr_cli.errors import UsageError
from mhr_cli.threads import EVAL_THREADS_VARIABLE

DEFAULT_RETRIES = 2          # a job may see this many worker deaths and still be run again


@dataclass(frozen=True)
class Engine:
    """``serial``, ``processes`` (``workers`` local processes) or ``dask`` (``address``: a scheduler
    such as ``tcp://host:8786``, or ``local:N`` for a LocalCluster of N processes started here;
    ``timeout``: seconds to wait for it, ``$MHR_SCHEDULER_TIMEOUT`` when None)."""

    kind: str = "serial"
    workers: int = 1
    address: str | None = None
    retries: int = DEFAULT_RETRIES
    timeout: float | None = None

    def describe(self) -> str:
        if self.kind == "dask":
            return f"dask ({self.address})"
        return f"{self.workers} local processes" if self.kind == "processes" else "serial"


def engine_for(jobs: int = 1, scheduler: str | None = None, retries: int = DEFAULT_RETRIES) -> Engine:
    """The engine of ``--jobs N`` / ``--scheduler ADDRESS`` (``local:N`` starts a LocalCluster).
    A malformed address or ``$MHR_SCHEDULER_TIMEOUT`` is a ``UsageError`` here, before any work."""
    if scheduler is not None:
        try:
            address, timeout = check_scheduler(scheduler)
        except ValueError as e:
            raise UsageError(str(e)) from None
        workers = int(address[6:]) if address.startswith("local:") else 0
        return Engine("dask", workers, address, retries, timeout)
    return Engine("processes" if jobs > 1 else "serial", max(1, jobs), None, retries)


# -- the scheduling loop --------------------------------------------------------------------

def run_jobs(jobs: Sequence[Job], engine: Engine = Engine(), progress: Tick | None = None,
             on_result: Callable[[Job, JobResult], None] | None = None, journal: Journal | None = None,
             resume: bool = False) -> list[JobResult]:
    """Run ``jobs`` on ``engine``; their results in job order (see the module docstring).

    ``progress(n)`` advances by ``n`` of ``sum(job.steps)``; ``on_result(job, result)`` sees each
    result as it ends (skipped ones first). With ``resume``, a job that ``journal``'s previous
    records show finished is not run (its result has ``skipped``).
    """
    tick = progress or (lambda n: None)
    done_cb = on_result or (lambda j, r: None)
    jobs = list(jobs)
    keys = {j.key for j in jobs}
    _clean(jobs)
    results: dict[str, JobResult] = {}
    fingers: dict[str, dict[str, Any]] = {}

    def finish(job: Job, result: JobResult) -> None:
        result.index = job.index
        results[job.key] = result
        if journal is not None and not result.skipped:
            journal.append(job, result, fingers.get(job.key))
        done_cb(job, result)

    if resume and journal is not None:
        for j, r in _resumable(jobs, journal, fingers):
            tick(j.steps)
            finish(j, r)

    todo = [j for j in jobs if j.key not in results]
    waiting, dependents, ready = _dependencies(todo, keys, results)
    if not todo:
        return [results[j.key] for j in jobs]

    modules = sorted({j.fn.__module__ for j in todo} | {m for j in todo for m in j.modules})
    backend = _backend(engine, tick, len(todo), modules)
    in_flight = 0
    try:
        while ready or in_flight:
            while ready and in_flight < backend.capacity:
                job = ready.popleft()
                bad = [k for k in job.after if k in results and not results[k].ok]
                if bad:
                    _settle(job, job.failed(f"not run: {bad[0]} failed"), tick, finish, dependents, waiting, ready)
                    continue
                backend.submit(job)
                in_flight += 1
            if not in_flight:
                break
            job, result = backend.next_done()
            in_flight -= 1
            with held_signals():   # published, journaled and reported as one step
                result = backend.publish(job, result)
                _settle(job, result, tick, finish, dependents, waiting, ready, ticked=backend.ticks_inside)
    except BaseException:
        backend.cancel()   # Ctrl-C, SIGTERM, a failing callback: nothing more is published
        raise
    finally:
        backend.close()
    _clean(jobs)
    missing = [j for j in jobs if j.key not in results]   # a dependency cycle cannot be planned
    for j in missing:
        finish(j, j.failed("not run: its dependencies never finished"))
    return [results[j.key] for j in jobs]


@contextlib.contextmanager
def held_signals() -> Iterator[None]:
    """SIGINT and SIGTERM held back while the block runs, then delivered (on the main thread; a
    no-op elsewhere): a job's files, journal record and report line are never half done."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if got:
            signal.raise_signal(got[0])


def _dependencies(todo: list[Job], keys: set[str], results: dict[str, JobResult]
                  ) -> tuple[dict[str, int], dict[str, list[Job]], collections.deque[Job]]:
    """For each job to run: how many of its dependencies are still to run, who waits for it, and
    the jobs that can start now."""
    waiting = {j.key: sum(1 for k in j.after if k in keys and k not in results) for j in todo}
    dependents: dict[str, list[Job]] = collections.defaultdict(list)
    for j in todo:
        for k in j.after:
            if k in keys and k not in results:
                dependents[k].append(j)
    return waiting, dependents, collections.deque(j for j in todo if waiting[j.key] == 0)


def _settle(job: Job, result: JobResult, tick: Tick, finish, dependents, waiting, ready,  # noqa: ANN001
            ticked: bool = False) -> None:
    if not ticked:
        tick(job.steps)
    finish(job, result)
    for d in dependents.pop(job.key, []):
        waiting[d.key] -= 1
        if waiting[d.key] == 0:
            ready.append(d)


def _clean(jobs: Sequence[Job]) -> None:
    clean_staging((folder, name) for j in jobs for folder in j.folders for name in j.stage_names)


def _resumable(jobs: list[Job], journal: Journal, fingers: dict[str, dict[str, Any]]) -> list[tuple[Job, JobResult]]:
    """Jobs a previous run finished. A job every dependent of which is finished counts as finished
    too (a long fit's chunk files are gone once its stitched output is written)."""
    out: dict[str, JobResult] = {}
    for j in jobs:
        fingers[j.key] = fingerprint(j)
        r = finished(journal.record_for(j), fingers[j.key], j.folders)
        if r is not None:
            r.index = j.index
            out[j.key] = r
    needed_by: dict[str, list[str]] = collections.defaultdict(list)
    for j in jobs:
        for k in j.after:
            needed_by[k].append(j.key)
    for j in reversed(jobs):
        users = needed_by.get(j.key)
        if j.key not in out and users and all(u in out for u in users):
            rec = (journal.record_for(j) or {}).get("result", {})
            out[j.key] = JobResult(j.index, "ok", details=rec.get("details", {}), skipped=True)
    return [(j, out[j.key]) for j in jobs if j.key in out]


# -- backends --------------------------------------------------------------------------------

class _Serial:
    capacity = 1
    ticks_inside = True

    def __init__(self, tick: Tick):
        self.tick = tick
        self.queue: collections.deque[Job] = collections.deque()

    def submit(self, job: Job) -> None:
        self.queue.append(job)

    def next_done(self) -> tuple[Job, JobResult]:
        job = self.queue.popleft()
        done = [0]

        def step(n: int) -> None:
            done[0] += n
            self.tick(n)

        result = call_job(job.fn, job.payload, step)
        if job.steps > done[0]:
            self.tick(job.steps - done[0])   # a failed job's remaining steps
        return job, result

    def publish(self, job: Job, result: JobResult) -> JobResult:  # noqa: ARG002 - the job published itself
        return result

    def cancel(self) -> None:
        pass

    def close(self) -> None:
        pass


def _exit_on_sigterm(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise SystemExit(128 + signum)


def worker_init() -> None:
    """Local pool workers: SIGTERM → SystemExit, so a terminated batch still removes its staging
    folders; SIGINT ignored (a terminal's Ctrl-C reaches the whole process group): the parent
    alone decides when they stop. A worker starts with SIGINT blocked (see :func:`_sigint_blocked`):
    a Ctrl-C pending since then is discarded with the unblocking. One evaluation thread each unless
    told otherwise: the pool's processes already fill the cores."""
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    os.environ.setdefault(EVAL_THREADS_VARIABLE, "1")


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked, not ignored, in this (the main) thread while the block starts worker
    processes: they inherit the mask, so a Ctrl-C to the process group cannot interrupt a worker's
    start-up (with a traceback) before :func:`worker_init`; here it is delivered when the block
    ends, never lost."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def call_staged(token: str, fn: Callable[[Any, Tick], JobResult], payload: Any) -> tuple[JobResult, Pending]:
    """A job in a local pool worker: its result and the moves the parent makes (it publishes nothing)."""
    return deferred_job(token, fn, payload)


class _Processes:
    """A local process pool; a dead worker breaks the pool, which is replaced, and the jobs that
    were running are submitted again (at most ``retries`` times each). At most ``workers`` jobs
    are in flight, so every job a broken pool takes down was running. The workers only stage a
    job's files; :meth:`publish` moves them into place here."""

    ticks_inside = False

    def __init__(self, workers: int, retries: int):
        self.workers = self.capacity = workers
        self.retries = retries
        self.run = RunStaging()
        self.pools: list[Any] = []                      # every pool of the run (the broken ones too)
        self.pool = self._pool()
        self.futures: dict[Any, Job] = {}
        self.pool_of: dict[Any, Any] = {}               # future → the pool it runs on
        self.break_size: dict[int, int] = {}            # id(broken pool) → futures in flight when it broke
        self.quarantine: collections.deque[Job] = collections.deque()
        self.deaths: collections.Counter[str] = collections.Counter()

    def _pool(self):  # noqa: ANN202
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")  # no fork: BLAS threads and caches stay sane
        pool = ProcessPoolExecutor(max_workers=self.capacity, mp_context=ctx, initializer=worker_init)
        self.pools.append(pool)
        return pool

    def submit(self, job: Job) -> None:
        from concurrent.futures.process import BrokenProcessPool

        self.run.sent(job)
        # the pool starts its worker processes here: an interrupt waits until a new one is in the
        # pool (so it is killed with the others), and the new one starts with SIGINT blocked
        with held_signals(), _sigint_blocked():
            try:
                future = self.pool.submit(call_staged, self.run.token, job.fn, job.payload)
            except BrokenProcessPool:  # a worker died since the last look: the pool is replaced first
                self._replace()
                future = self.pool.submit(call_staged, self.run.token, job.fn, job.payload)
        self.futures[future] = job
        self.pool_of[future] = self.pool

    def _replace(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.pool = self._pool()

    def next_done(self) -> tuple[Job, JobResult]:
        """The next finished job. A pool cannot tell which of its processes died: a death shared by
        several running jobs charges none of them; they rerun one at a time (the pool's capacity is 1
        meanwhile), so a death is charged only to the job that ran alone, and a job is given up after
        ``retries`` + 1 deaths of its own."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        while True:
            if not self.futures and self.quarantine:
                self.submit(self.quarantine.popleft())
            done, _ = wait(list(self.futures), return_when=FIRST_COMPLETED)
            for fut in done:
                job, pool = self.futures.pop(fut), self.pool_of.pop(fut)
                try:
                    result, pending = fut.result()
                except BrokenProcessPool as e:
                    shared = self.break_size.setdefault(id(pool), 1 + sum(p is pool for p in self.pool_of.values()))
                    if shared == 1:
                        self.deaths[job.key] += 1
                        if self.deaths[job.key] > self.retries:
                            self._release()
                            return job, job.failed(f"worker process died {self.deaths[job.key]} times running "
                                                   f"this job: {e}")
                    if getattr(self.pool, "_broken", False):
                        self._replace()
                    self.capacity = 1
                    self.quarantine.append(job)
                    continue
                except Exception as e:  # the job could not be sent or returned (pickling)
                    self._release()
                    return job, job.failed(f"internal error: {type(e).__name__}: {e}")
                self.run.arrived(job, pending)
                self._release()
                return job, result

    def _release(self) -> None:
        """Back to the full pool once no job that shared a death is waiting or running."""
        if not self.quarantine and not self.futures:
            self.capacity = self.workers

    def publish(self, job: Job, result: JobResult) -> JobResult:
        """Move the job's files into place; after :meth:`cancel`, never (see :class:`RunStaging`)."""
        return self.run.publish(job, result)

    def cancel(self) -> None:
        self.run.cancel()

    def close(self) -> None:
        if not self.run.cancelled:
            self.pool.shutdown(wait=True, cancel_futures=True)
            return
        # interrupted: the workers are killed (a running job's files are never published), then the
        # run's staging folders, whoever made them, are removed
        processes = [p for pool in self.pools for p in list((getattr(pool, "_processes", None) or {}).values())]
        for p in processes:
            with contextlib.suppress(Exception):
                p.kill()
        for p in processes:
            with contextlib.suppress(Exception):
                p.join()
        for pool in self.pools:
            pool.shutdown(wait=True, cancel_futures=True)
        self.run.remove()


def _backend(engine: Engine, tick: Tick, count: int, modules: list[str]):  # noqa: ANN202
    if engine.kind == "dask":
        return DaskBackend(engine.address or "", engine.retries, modules, engine.timeout)
    if engine.kind == "processes" and engine.workers > 1 and count > 1:
        return _Processes(min(engine.workers, count), engine.retries)
    return _Serial(tick)
