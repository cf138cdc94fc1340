"""Keep freed memory in the process instead of handing it back to the kernel at once.

By default glibc unmaps every freed block above its mmap threshold and trims the top of
its heap, so each fresh tensor of a few MB page-faults again when it is first written.
A training step makes and frees such tensors hundreds of times, and on a virtual machine
a page fault costs microseconds: on the project's 2-core VM a toy 3PNet step took
420 ms with glibc's defaults and 360 ms with this policy (`batch_moments` of 26 k rows,
4.7 ms -> 1.4 ms). PyTorch's CPU tuning guide recommends jemalloc or tcmalloc for the
same reason; this needs neither. The process then keeps its peak heap for its lifetime,
which a training process does anyway.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform

# glibc's mallopt parameters (malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 2**20  # glibc's largest on 64-bit: bigger blocks are still unmapped
TRIM_THRESHOLD = 2**30  # free memory at the heap's top kept before trimming


def user_settings() -> bool:
    """Whether the user tuned glibc's allocator: a MALLOC_*_ variable or a malloc tunable."""
    return any(name.startswith("MALLOC_") and name.endswith("_") for name in os.environ) or (
        "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", "")
    )


@functools.cache
def _glibc(name: str):
    """glibc's function `name` in this process, or None off glibc."""
    if platform.libc_ver()[0] != "glibc":
        return None
    try:
        return getattr(ctypes.CDLL(None), name)
    except (OSError, AttributeError, TypeError):
        return None


def retain_freed_memory() -> bool:
    """Apply the policy to this process (and the processes it forks); whether it was.
    Nothing happens off glibc or when the user tuned its allocator (`user_settings`).
    Under a preloaded jemalloc or tcmalloc the call reaches glibc's unused allocator."""
    mallopt = _glibc("mallopt")
    if mallopt is None or user_settings():
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    applied = [mallopt(option, value) for option, value in
               ((M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD))]  # fmt: skip
    return all(applied)


def release_before_fork() -> None:
    """Hand the heap's free pages back to the kernel (glibc's malloc_trim), before forking
    loader workers. A fork shares every resident page copy-on-write, and the retained heap
    of an earlier repeat is mostly free blocks that the next steps write again: each such
    page is then copied. On the 2-core VM the first step of toy 3PNet repeats 2-5 took
    680-740 ms instead of 260 (the first three steps about 0.6 s more a repeat); trimmed,
    they fault in fresh pages like repeat 1. Nothing happens off glibc."""
    trim = _glibc("malloc_trim")
    if trim is not None:
        trim(0)
