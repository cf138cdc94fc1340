"""Sparse 3D convolution: the harness's own backend and the switch to spconv (backends.py)."""

from methods.voxel.sparse.backends import (
    BACKENDS,
    default_backend,
    sparse_modules,
    spconv_available,
    spconv_cpu_threads,
)
from methods.voxel.sparse.sites import check_sites

__all__ = [
    "BACKENDS", "check_sites", "default_backend", "sparse_modules", "spconv_available",
    "spconv_cpu_threads",
]  # fmt: skip
