"""What a sparse tensor's sites must be for either backend to compute on them, checked
once per batch where a model builds its input tensor from the pipeline's voxels (not in
every layer: the layers' sites derive from these, and each check costs a synchronisation).

Both backends keep sites as int32 and the harness's packs (batch, d0, d1, d2) into one
int64 key, row-major: a size past int32 would wrap a site onto another (2**32 + 1 read as
1), and a key past int64 would make two distant sites neighbours. Two copies of one site
would each get their own output, which no convolution defines.
"""

from __future__ import annotations

import math

import torch

from harness.errors import ConfigError

INT32_MAX = 2**31 - 1
INT64_MAX = 2**63 - 1
# The kernel reach (kernel // 2 * dilation) the key range allows on every side: the
# submanifold map keys sites in the grid grown by it; the built-in models reach 1 cell.
MAX_REACH = 8


class SitesError(ConfigError, ValueError):
    """Sites neither backend can represent: one line from the CLI, a ValueError to torch code."""


def check_shape(spatial_shape, batch_size: int) -> None:
    """Sizes a site index (int32) and the grown grid's packed key (int64) can hold."""
    sizes = [int(size) for size in spatial_shape]
    if len(sizes) != 3 or min(sizes) < 1 or max(sizes) > INT32_MAX:
        raise SitesError(
            f"sparse sites: spatial_shape {sizes} must be 3 sizes from 1 to {INT32_MAX} "
            "(sites are int32)"
        )
    keys = int(batch_size) * math.prod(size + 2 * MAX_REACH for size in sizes)
    if keys > INT64_MAX:
        raise SitesError(
            f"sparse sites: batch {batch_size} x spatial_shape {sizes} (grown by {MAX_REACH} "
            f"cells a side) has {keys} sites, more than one int64 key can number "
            f"({INT64_MAX}); use fewer or larger voxels"
        )


def check_sites(indices: torch.Tensor, spatial_shape, batch_size: int) -> None:
    """Sites (N x 4: batch, d0, d1, d2) inside batch x spatial_shape, each once."""
    check_shape(spatial_shape, batch_size)
    if indices.dim() != 2 or indices.shape[1] != 4 or indices.dtype.is_floating_point:
        raise SitesError(
            "sparse sites: indices must be N x 4 integers (batch, d0, d1, d2), "
            f"got {tuple(indices.shape)} {indices.dtype}"
        )
    if not len(indices):
        return
    sites = indices.long()
    limits = torch.tensor([int(batch_size), *spatial_shape], device=sites.device)
    low, high = sites.min(dim=0).values, sites.max(dim=0).values
    inside = bool(((low >= 0) & (high < limits)).all())  # the first synchronisation
    if not inside:
        raise SitesError(
            f"sparse sites: sites span {low.tolist()} .. {high.tolist()}, outside "
            f"batch {batch_size} x spatial_shape {[int(s) for s in spatial_shape]}"
        )
    d0, d1, d2 = (int(size) for size in spatial_shape)
    keys = ((sites[:, 0] * d0 + sites[:, 1]) * d1 + sites[:, 2]) * d2 + sites[:, 3]
    distinct = len(torch.unique(keys))  # the second
    if distinct != len(sites):
        raise SitesError(
            f"sparse sites: {len(sites) - distinct} of {len(sites)} sites are duplicates; "
            "each site must be listed once"
        )
