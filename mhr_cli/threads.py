"""Threads: the BLAS pool limited around small dense solves, and the pool that evaluates frame blocks.

The fitter's matrices are small (a few hundred columns); OpenBLAS's threads
then cost more than they give, and on a busy machine their spin-waiting makes
a solve 10× slower. ``single_blas_thread()`` sets OpenBLAS (as bundled with
numpy/scipy wheels, or a system one) to one thread for the duration of a
block, through its C API, and restores the previous count. Without OpenBLAS it
does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterator, Sequence, TypeVar

T = TypeVar("T")


@functools.lru_cache(maxsize=1)
def _openblas_handles() -> tuple:
    """(get, set) function pairs of every OpenBLAS loaded in this process."""
    import numpy  # noqa: F401  (loads numpy's BLAS, so /proc/self/maps lists it)
    import scipy.linalg  # noqa: F401  (and scipy's)

    paths = set()
    try:
        with open("/proc/self/maps", encoding="utf-8") as f:
            for line in f:
                part = line.split()
                name = part[-1] if len(part) >= 6 else ""
                if "openblas" in name.lower() and (name.endswith(".so") or ".so." in name):
                    paths.add(name)
    except OSError:
        return ()
    out = []
    for p in sorted(paths):
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for prefix in ("scipy_", ""):
            for suffix in ("64_", ""):
                get = getattr(lib, f"{prefix}openblas_get_num_threads{suffix}", None)
                set_ = getattr(lib, f"{prefix}openblas_set_num_threads{suffix}", None)
                if get is not None and set_ is not None:
                    get.restype = ctypes.c_int
                    set_.argtypes = [ctypes.c_int]
                    out.append((get, set_))
                    break
            else:
                continue
            break
    return tuple(out)


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the block with one BLAS thread (restored afterwards)."""
    handles = _openblas_handles()
    saved = [get() for get, _ in handles]
    for _, set_ in handles:
        set_(1)
    try:
        yield
    finally:
        for (_, set_), n in zip(handles, saved):
            set_(n)


EVAL_THREADS_VARIABLE = "MHR_EVAL_THREADS"
MAX_EVAL_THREADS = 8


def evaluation_threads() -> int:
    """Threads a batch's frame blocks are spread over: ``$MHR_EVAL_THREADS`` (1–8), else the usable cores (≤ 8).

    Frames are independent and each block is computed by the same fixed-order kernels whichever
    thread runs it, so the count changes the speed, never the bytes. Batch workers (``--jobs``,
    Dask) set 1: their processes already fill the cores.
    """
    text = os.environ.get(EVAL_THREADS_VARIABLE, "").strip()
    if text:
        try:
            return min(MAX_EVAL_THREADS, max(1, int(text)))
        except ValueError:
            pass  # a malformed value falls back to the default rather than failing an evaluation
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(MAX_EVAL_THREADS, cores))


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="mhr-eval")


# A forked child inherits the pool object but not its threads (it would wait on them forever): it starts
# its own on first use.
os.register_at_fork(after_in_child=_pool.cache_clear)


def map_in_order(fn: Callable[[T], None], items: Sequence[T], threads: int) -> None:
    """``fn(item)`` for every item, over ``threads`` threads; the first item's exception (in order) is raised.

    With one thread or one item everything runs in the caller's thread. numpy and scipy's sparse
    kernels release the GIL on arrays of this size, so the threads really run side by side.
    """
    if threads <= 1 or len(items) <= 1:
        for item in items:
            fn(item)
        return
    futures = [_pool(threads).submit(fn, item) for item in items]
    try:
        for fut in futures:
            fut.result()
    finally:
        for fut in futures:  # an error (or Ctrl-C) stops the blocks not yet started
            fut.cancel()
        for fut in futures:
            if not fut.cancelled():
                try:
                    fut.exception()  # wait: no block still writes into the caller's arrays after we return
                except BaseException:  # noqa: BLE001 (already reported through the first result)
                    pass
