"""Sparse 3D convolution: the harness's own backend and the switch to spconv (backends.py)."""

from methods.sparse.backends import (
    BACKENDS,
    default_backend,
    sparse_modules,
    spconv_available,
    spconv_cpu_threads,
)

__all__ = [
    "BACKENDS", "default_backend", "sparse_modules", "spconv_available", "spconv_cpu_threads",
]  # fmt: skip
