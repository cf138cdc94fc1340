"""Segment reductions over an index (what the authors take from torch_scatter), in torch."""

from __future__ import annotations

import torch


def scatter_max(values: torch.Tensor, index: torch.Tensor, segments: int) -> torch.Tensor:
    """(segments, C): the per-channel maximum of the rows of `values` with each index."""
    out = values.new_zeros(segments, values.shape[1])
    return out.scatter_reduce(
        0, index[:, None].expand_as(values), values, "amax", include_self=False
    )


def scatter_mean(values: torch.Tensor, index: torch.Tensor, segments: int) -> torch.Tensor:
    """(segments, C): the mean of the rows of `values` with each index."""
    out = values.new_zeros(segments, values.shape[1])
    return out.scatter_reduce(
        0, index[:, None].expand_as(values), values, "mean", include_self=False
    )
