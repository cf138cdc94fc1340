"""Adding rows into a table by index, `target[index[p]] += source[p]`, in index order.

torch's CPU `index_add_` over rows calls its elementwise add once per source row: on the
sparse convolutions' scatters (10^4-10^5 rows of 16-256 channels) that call, not the
additions, is the time. On a CPU (float32 and float64, unless HARNESS_GENERIC_KERNELS=1)
one compiled serial loop does the same additions in the same order, so the sums are
bitwise torch's: rows are added in index order, each element once per row."""

from __future__ import annotations

import torch

from harness.compiled import jit
from methods.shared.compiled import runs_compiled


def add_rows(target: torch.Tensor, index: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
    """target.index_add_(0, index, source), in place; returns target."""
    if (
        runs_compiled(target)
        and source.dtype == target.dtype
        and target.is_contiguous()
        and not (target.requires_grad or source.requires_grad)
    ):
        _add_rows(target.numpy(), index.contiguous().numpy(), source.contiguous().numpy())
        return target
    return target.index_add_(0, index, source)


@jit
def _add_rows(target, index, source):
    for p in range(index.shape[0]):
        row = index[p]
        for c in range(source.shape[1]):
            target[row, c] += source[p, c]
