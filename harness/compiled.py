"""numba compilation with its on-disk cache, for the harness's few compiled loops, the
thread setting of compiled libraries, and the switch that turns the models' CPU-only
kernels off."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numba

from harness.errors import HarnessError

GENERIC_KERNELS = "HARNESS_GENERIC_KERNELS"


def generic_kernels() -> bool:
    """HARNESS_GENERIC_KERNELS=1 (or =reference): the models take their device-agnostic path on a CPU too,
    the one a CUDA run takes, instead of the CPU-only kernels (numba loops, oneDNN
    products). Both give the same numbers (tests/test_generic_kernels.py), so a run
    records the setting in its environment and not in its run-set digest. Read on each
    call: a test or a benchmark switches it within one process."""
    return _generic_setting() in ("1", "reference")


# What a record stores of the setting (environment.generic_kernels): unset or 0, 1, reference.
KERNEL_MODES = {"": "off", "0": "off", "1": "generic", "reference": "reference"}


def generic_kernel_mode() -> str:
    """The setting as a record names it: off (the CPU-only kernels), generic or reference."""
    return KERNEL_MODES[_generic_setting()]


def reference_models() -> bool:
    """HARNESS_GENERIC_KERNELS=reference: the generic path, and the methods that have a
    reference page (methods/waffleiron/reference.py) build it instead of their fast
    model: the same state dict, the same numbers (tests/test_reference_models.py)."""
    return _generic_setting() == "reference"


def _generic_setting() -> str:
    value = os.environ.get(GENERIC_KERNELS, "")
    if value not in ("", "0", "1", "reference"):
        raise HarnessError(
            f"{GENERIC_KERNELS}={value!r}: expected 1 (generic path), reference (the "
            "reference pages) or 0 / unset"
        )
    return value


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
