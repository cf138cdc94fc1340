"""FRNet's point <-> pixel exchanges with backwards that are single passes on a CPU.

The forwards are torch's operations. Their backwards, as torch's autograd runs them on a
CPU, were most of FRNet's training step outside the products (real PandaSet frame, 106,779
points, the authors' size): the per-frustum maximum's (`scatter_reduce` "amax") took 722 ms
over the six poolings of a step, in nine passes over the (points, channels) rows, and the
pixel gathers' (advanced indexing, whose backward is an accumulating `index_put_`) 212 ms.
Here each is one or two compiled passes in point order (`harness/compiled.py`'s `jit`).

The gradients are torch's own: the maximum's is split evenly between the rows that tie
for it, and the zeros the reduction starts from count as one more tie where the maximum
is 0 (torch's rule for include_self=False, which the authors' code reaches through
torch_scatter's stand-in: methods/official_shims.py); the gather's sums each pixel's rows
in point order. Where these loops do not run (a GPU, float16, HARNESS_GENERIC_KERNELS=1)
the same formulas run as torch operations.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from harness.compiled import jit
from methods.shared.compiled import runs_compiled
from methods.shared.rows import add_rows


def segment_max(features: torch.Tensor, index: torch.Tensor, segments: int) -> torch.Tensor:
    """features (P, C), index (P,) in [0, segments) -> (segments, C), the per-channel
    maximum of each segment's rows (0 for a segment without rows)."""
    return _SegmentMax.apply(features, index, segments)


def gather_rows(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """table (N, C), index (P,) -> table[index] (P, C)."""
    return _GatherRows.apply(table, index)


def _amax(features, index, segments):
    out = features.new_zeros(segments, features.shape[1])
    where = index[:, None].expand_as(features)
    return out.scatter_reduce(0, where, features, "amax", include_self=False)


class _SegmentMax(torch.autograd.Function):
    @staticmethod
    def forward(ctx, features, index, segments):
        out = _amax(features, index, segments)
        ctx.save_for_backward(features, index, out)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        features, index, out = ctx.saved_tensors
        grad = grad.contiguous()
        if runs_compiled(features) and grad.dtype == features.dtype:
            f, i, o = (t.contiguous().numpy() for t in (features, index, out))
            ties = np.empty_like(o)
            _count_ties(f, i, o, ties)
            share = grad / torch.from_numpy(ties)  # torch's division, as its backward
            grad_features = torch.empty_like(features, memory_format=torch.contiguous_format)
            _share_to_ties(f, i, o, share.numpy(), grad_features.numpy())
            return grad_features, None, None
        value = out.index_select(0, index)
        is_max = (features == value).to(grad.dtype)
        ties = (out == 0).to(grad.dtype).index_add_(0, index, is_max)
        return is_max * (grad / ties).index_select(0, index), None, None


@jit
def _count_ties(features, index, out, ties):
    segments, channels = out.shape
    for s in range(segments):
        for c in range(channels):
            ties[s, c] = 1.0 if out[s, c] == 0 else 0.0
    for p in range(features.shape[0]):
        s = index[p]
        for c in range(channels):
            if features[p, c] == out[s, c]:
                ties[s, c] += 1.0


@jit
def _share_to_ties(features, index, out, share, grad_features):
    channels = out.shape[1]
    for p in range(features.shape[0]):
        s = index[p]
        for c in range(channels):
            # 1 * share or 0 * share, as torch's mask product (a NaN share stays NaN)
            grad_features[p, c] = share[s, c] if features[p, c] == out[s, c] else 0.0 * share[s, c]


class _GatherRows(torch.autograd.Function):
    @staticmethod
    def forward(ctx, table, index):
        ctx.save_for_backward(index)
        ctx.rows = table.shape[0]
        return table.index_select(0, index)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        (index,) = ctx.saved_tensors
        grad = grad.contiguous()
        return add_rows(grad.new_zeros(ctx.rows, grad.shape[1]), index, grad), None
