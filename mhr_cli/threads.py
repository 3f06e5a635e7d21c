"""Limit the BLAS thread pool around small dense solves.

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
from typing import Iterator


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
