"""Dask distributed as the engine: one task per job, on a scheduler by address or a LocalCluster.

``local:N`` starts a :class:`distributed.LocalCluster` of N worker processes with one thread
each (the jobs hold the GIL; processes run them in parallel) for a try on one machine. Any
other address is an existing scheduler (``tcp://host:8786``, or a SLURM/PBS/Kubernetes
cluster's), whose workers must see the batch's inputs and outputs at the same paths.

A worker that dies while it runs a job (killed, out of memory, a lost node) is replaced by its
nanny; the scheduler runs the job again on another worker, up to ``allowed-failures`` deaths
(set here for ``local:N``; a real cluster's scheduler has its own setting, 3 by default), and
then reports ``KilledWorker``, which fails that job only.

Workers do not publish: a job's files stay in its staging folder until its result reaches the
client, which moves them into place (:func:`mhr_cli.distributed.staging.commit`). An interrupted
run (Ctrl-C, SIGTERM) is cancelled: no result is published after the interrupt, the cluster is
closed with Dask's logs silenced, and the staging folders of this run's jobs are removed. The
workers of ``local:N`` ignore SIGINT (a terminal's Ctrl-C reaches its whole process group): the
client alone decides when they stop.

A worker of an external scheduler may still be running a job (Dask cannot stop a running task)
when its client gives up. Before it cancels the run's tasks the client sets the run's Dask
:class:`distributed.Event` ``mhr-abandoned-TOKEN`` on the scheduler (and waits for the scheduler to
have it); a task asks it before its job starts and once the job's files are staged, and then
does not run, or removes its own staging. A task that asked before the event was set has staged
its files already, so the client's removal of the run's staging (after the event) finds them.
The event stays set on the scheduler (one name per interrupted run). A client that vanished
without a word (SIGKILL, a lost machine) sets no event, but the scheduler then releases its
tasks, and a task its worker has marked cancelled counts as abandoned too.

dask and distributed are an optional extra: ``pip install "mhr-cli[distributed]"``.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import functools
import hashlib
import itertools
import logging
import os
import signal
import socket
import threading
import warnings
from typing import Any, Iterator

from mhr_cli.distributed.address import TIMEOUT_VARIABLE, check_scheduler
from mhr_cli.distributed.job import Job, JobResult
from mhr_cli.distributed.staging import Pending, RunStaging, deferred_job
from mhr_cli.errors import InvalidOutput, UsageError
from mhr_cli.threads import EVAL_THREADS_VARIABLE

IN_FLIGHT = 10000       # jobs handed to the scheduler at once; the rest wait on the client
_TOKENS = itertools.count()
HANDSHAKE_MARGIN = 0.5    # s: a connected scheduler's handshake, beyond the connection timeout


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise InvalidOutput("--scheduler needs Dask distributed: pip install \"mhr-cli[distributed]\" "
                            "(dask and distributed)") from None
    return distributed


def start_local_cluster(workers: int, retries: int) -> Any:
    """A LocalCluster of ``workers`` single-threaded processes (no dashboard)."""
    import dask

    dist = _distributed()
    # Dask's nannies set MALLOC_TRIM_THRESHOLD_=65536 for their workers: glibc then returns memory
    # to the system after every large free, which makes the fitter (many mid-sized temporaries)
    # about 2x slower. Keep glibc's adaptive default.
    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
               if k != "MALLOC_TRIM_THRESHOLD_"}
    environ.setdefault(EVAL_THREADS_VARIABLE, os.environ.get(EVAL_THREADS_VARIABLE, "1"))  # workers fill the cores
    with dask.config.set({"distributed.scheduler.allowed-failures": retries,
                          "distributed.nanny.pre-spawn-environ": environ}):
        with warnings.catch_warnings(), _sigint_ignored():
            warnings.simplefilter("ignore")   # its sockets and ports are its own business
            return dist.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                     dashboard_address="127.0.0.1:0", silence_logs=40)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while the block spawns worker processes, which inherit that (a terminal's
    Ctrl-C then reaches only the client; a Ctrl-C during these seconds is lost)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def ignore_sigint() -> None:
    """On a local worker (its main thread): SIGINT ignored, e.g. after the nanny restarted it."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def call_deferred(token: str, fn: Any, payload: Any) -> tuple[JobResult, Pending]:
    """A job on a Dask worker: its result and the moves the client makes (it publishes nothing);
    nothing at all once the client gave the run up (see the module)."""
    return deferred_job(token, fn, payload, functools.partial(abandoned, token))


def abandoned_event(token: str) -> str:
    """The name of the Dask event the client of the run ``token`` sets when it gives the run up."""
    return f"mhr-abandoned-{token}"


def abandoned(token: str) -> bool:
    """On a worker, in a task: whether the client of the run ``token`` gave it up, by the run's
    event, or because the scheduler no longer wants the task (cancelled: also when the client
    vanished without a word, e.g. SIGKILLed). A scheduler that cannot be asked counts as not (a
    job's files are never removed on a doubt)."""
    dist = _distributed()
    try:
        worker = dist.get_worker()
        task = worker.state.tasks.get(worker.get_current_task())
        if task is None or task.state == "cancelled":
            return True
        return bool(dist.Event(abandoned_event(token), client=dist.get_client()).is_set())
    except Exception:  # noqa: BLE001 - not in a task, a lost scheduler: keep the job's work
        return False


def preload_plugin(modules: list[str], local: bool = False) -> Any:
    """A worker plugin that imports the jobs' modules on every worker (also restarted ones) before
    it runs a task. Without it a worker's event loop, unpickling a task, and its task thread,
    importing a writer lazily, can deadlock on the import locks of a shared extension module.
    ``local`` (a ``local:N`` cluster's workers): SIGINT ignored there too."""
    dist = _distributed()

    class MhrPreload(dist.WorkerPlugin):
        name = "mhr-preload-" + hashlib.sha1((" ".join(modules) + f" {local}").encode()).hexdigest()[:12]

        def __init__(self, names: list[str], local: bool):
            self.names, self.local = names, local

        def setup(self, worker: Any) -> None:  # noqa: ARG002
            import importlib

            if self.local:
                ignore_sigint()
            for n in self.names:
                importlib.import_module(n)

    return MhrPreload(modules, local)


def probe_scheduler(address: str, timeout: float) -> None:
    """Connect to a scheduler and exchange Dask's handshake, all within ``timeout`` seconds, or
    ``InvalidOutput`` saying why not. Dask's own connect retries a refused port until its timeout
    but then waits for the handshake without one: a listener that accepts and never answers (a
    wrong port, a firewall's proxy) would hang the client forever."""
    dist = _distributed()

    async def attempt() -> None:
        args = dist.Security().get_connection_args("client")
        # connect() gives up on a refused or silent port after ``timeout``; the margin lets it say so
        comm = await asyncio.wait_for(dist.comm.connect(address, timeout=timeout, **args), timeout + HANDSHAKE_MARGIN)
        await comm.close()

    hint = f"${TIMEOUT_VARIABLE} sets the seconds to wait"
    _refused_at_once(address, timeout)
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="mhr-probe") as pool:
        try:   # its own event loop, in its own thread: also from a caller inside a running loop
            pool.submit(asyncio.run, attempt()).result()
        except TimeoutError:
            raise InvalidOutput(f"--scheduler {address}: connected, but no Dask scheduler answered within "
                                f"{timeout:g} s ({hint})") from None
        except Exception as e:  # noqa: BLE001 - refused, unreachable, unknown host, a comm backend missing
            raise InvalidOutput(f"--scheduler {address}: cannot connect to a Dask scheduler within {timeout:g} s "
                                f"({_reason(e)}; {hint})") from None


def _refused_at_once(address: str, timeout: float) -> None:
    """A TCP port that refuses the connection has no scheduler behind it: say so at once instead of
    letting Dask retry it for the whole timeout (a silent or slow host still gets ``timeout``)."""
    protocol, _, rest = address.partition("://")
    if protocol not in ("tcp", "tls", "ws", "wss"):
        return
    host, _, port = rest.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except ConnectionRefusedError:
        raise InvalidOutput(f"--scheduler {address}: cannot connect to a Dask scheduler (Connection refused: "
                            "nothing listens on that port)") from None
    except OSError:
        pass   # unreachable, unknown host, timed out: Dask's connect below says why, within the timeout


def _reason(error: BaseException) -> str:
    """The first cause of a failed connection, in words (``Connection refused``), not Dask's wrappers."""
    seen = set()
    while id(error) not in seen and (error.__cause__ or error.__context__) is not None:
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    if isinstance(error, OSError) and error.strerror:
        return error.strerror
    return f"{type(error).__name__}: {error}"


class DaskBackend:
    """Submits jobs to a Dask scheduler and yields their results as they complete."""

    ticks_inside = False
    capacity = IN_FLIGHT

    def __init__(self, address: str, retries: int, modules: list[str] | None = None, timeout: float | None = None):
        try:
            address, seconds = check_scheduler(address, timeout=timeout)
        except ValueError as e:
            raise UsageError(str(e)) from None
        dist = _distributed()
        self.cluster = None
        self.run = RunStaging()
        try:
            if address.startswith("local:"):
                self.cluster = start_local_cluster(int(address[6:]), retries)
                self.client = dist.Client(self.cluster, set_as_default=False)
            else:
                probe_scheduler(address, seconds)
                self.client = dist.Client(address, timeout=f"{seconds}s", set_as_default=False)
        except (OSError, TimeoutError) as e:
            self.close()
            raise InvalidOutput(f"--scheduler {address}: cannot connect to the Dask scheduler ({e})") from None
        if modules or self.cluster is not None:
            self.client.register_plugin(preload_plugin(sorted(set(modules or [])), self.cluster is not None))
        self.done = dist.as_completed(loop=self.client.loop)
        self.jobs: dict[str, Job] = {}
        self.futures: dict[str, Any] = {}
        self.killed = dist.KilledWorker
        self.event = dist.Event

    def submit(self, job: Job) -> None:
        digest = hashlib.sha1(job.key.encode("utf-8")).hexdigest()[:12]
        key = f"mhr-{job.kind}-{digest}-{next(_TOKENS)}"
        self.run.sent(job)
        fut = self.client.submit(call_deferred, self.run.token, job.fn, job.payload, key=key, pure=False, retries=0)
        self.jobs[fut.key] = job
        self.futures[fut.key] = fut
        self.done.add(fut)

    def next_done(self) -> tuple[Job, JobResult]:
        fut = next(self.done)
        job = self.jobs.pop(fut.key)
        self.futures.pop(fut.key, None)
        try:
            result, pending = fut.result()
            self.run.arrived(job, pending)
            return job, result
        except self.killed as e:
            return job, job.failed(f"worker process died while running this job, too often: {e}")
        except Exception as e:  # the task could not run (pickling, a lost scheduler, a cancelled task)
            return job, job.failed(f"internal error on the Dask worker: {type(e).__name__}: {e}")
        finally:
            fut.release()

    def publish(self, job: Job, result: JobResult) -> JobResult:
        """Move the job's files into place; after :meth:`cancel`, never (see :class:`RunStaging`)."""
        return self.run.publish(job, result)

    def cancel(self) -> None:
        """The run is interrupted: nothing is published from now on, Dask's shutdown is silent."""
        self.run.cancel()
        logging.disable(logging.CRITICAL)

    def close(self) -> None:
        cancelled = self.run.cancelled
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                client = getattr(self, "client", None)
                if client is not None:
                    if cancelled:   # first: a task still running then removes its own staging
                        with contextlib.suppress(Exception):
                            self.event(abandoned_event(self.run.token), client=client).set()
                    if cancelled and self.futures:
                        with contextlib.suppress(Exception):
                            client.cancel(list(self.futures.values()), force=True)
                    client.close()
                if self.cluster is not None:
                    self.cluster.close()
        finally:
            if cancelled:
                self.run.remove()
                logging.disable(logging.NOTSET)
