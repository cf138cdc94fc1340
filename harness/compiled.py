"""numba compilation with its on-disk cache, for the harness's few compiled loops."""

from __future__ import annotations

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
