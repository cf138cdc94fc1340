"""numba compilation with its on-disk cache, for the harness's few compiled loops, and the
thread setting of compiled libraries."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numba


def jit(fn, **options):
    """numba.njit with the on-disk cache where a cache directory is writable: compiling
    a kernel costs seconds, once; a later process loads it in a fraction of a second.
    Where nothing is writable (NUMBA_CACHE_DIR names another place), each process compiles
    it on its first call."""
    try:
        return numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # numba found no writable cache location
        return numba.njit(**options)(fn)


def inline(fn):
    return jit(fn, inline="always")  # helpers of an inner loop, inlined by numba


@contextmanager
def one_openmp_thread() -> Iterator[None]:
    """OMP_NUM_THREADS=1 while a library with its own OpenMP runtime loads, then the
    user's value again (torch reads its own setting at its own import)."""
    before = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if before is None:
            del os.environ["OMP_NUM_THREADS"]
        else:
            os.environ["OMP_NUM_THREADS"] = before
