"""Kernel maps of sparse 3D convolutions: which input row feeds which output row through
which kernel offset, and the output sites.

A site is a row of `indices` (N x 4: batch, d0, d1, d2). Sites are encoded as one
integer (row-major over batch and the spatial shape), sorted once, and looked up with
searchsorted: the map of every kernel offset comes from one vectorised pass, never a
loop over points. Kernel offsets are enumerated row-major over (k0, k1, k2), the order
of spconv's weight layout [out, k0, k1, k2, in].

The output sites follow spconv 2.3.8 (checked in tests/test_sparse_conv.py):
- submanifold: the input sites, in their order; offset k reads the input at
  o + (k - kernel // 2) * dilation (a cross-correlation, like torch's conv3d);
- regular: every o inside the output shape that some input i reaches with
  i = o * stride - padding + k * dilation; output shape
  (D + 2 padding - dilation (kernel - 1) - 1) // stride + 1;
- transposed: every o = i * stride - padding + k inside the output shape
  (D - 1) stride - 2 padding + kernel (spconv's formula, which ignores dilation: only
  dilation 1 is accepted; spconv's 3-D class has no output_padding);
- inverse: the input sites of the paired regular convolution, with its map reversed.
Regular and transposed outputs are sorted by their encoded site (spconv's order is its
hash table's; the sets are equal).

Within one kernel offset every output row appears at most once (and every input row at
most once), which is what makes the scatter of convolution.py deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from harness.compiled import generic_kernels, jit

Triple = tuple[int, int, int]


@dataclass(frozen=True)
class KernelMap:
    """in_rows[k] feeds out_rows[k] through kernel offset k (k row-major over the
    kernel); out_indices are the output sites (M x 4, int32). identity_offset: the offset
    (a submanifold kernel's centre) that maps every row to itself, or None."""

    in_rows: tuple[torch.Tensor, ...]
    out_rows: tuple[torch.Tensor, ...]
    out_indices: torch.Tensor
    out_spatial_shape: Triple
    identity_offset: int | None = None

    @property
    def out_count(self) -> int:
        return int(self.out_indices.shape[0])

    def reversed(self, sites: torch.Tensor, spatial_shape: Triple) -> KernelMap:
        """The map of the inverse convolution: outputs become inputs; `sites` (this
        map's input sites) are its output sites."""
        return KernelMap(self.out_rows, self.in_rows, sites, spatial_shape, self.identity_offset)


def encode(batch: torch.Tensor, coords: torch.Tensor, spatial_shape: Triple) -> torch.Tensor:
    """One int64 key per site, row-major over (batch, d0, d1, d2); coords inside the shape."""
    d0, d1, d2 = spatial_shape
    return ((batch * d0 + coords[..., 0]) * d1 + coords[..., 1]) * d2 + coords[..., 2]


def decode(keys: torch.Tensor, spatial_shape: Triple) -> torch.Tensor:
    """encode's inverse: (M x 4) int32 sites."""
    d0, d1, d2 = spatial_shape
    c2 = keys % d2
    rest = keys // d2
    c1 = rest % d1
    rest = rest // d1
    c0 = rest % d0
    return torch.stack([rest // d0, c0, c1, c2], dim=1).to(torch.int32)


@dataclass(frozen=True)
class _AxisTargets:
    """Along one axis, for each kernel position (rows) and site (columns): the target
    coordinate and whether it is one (inside the shape, and on the stride's lattice)."""

    coords: torch.Tensor
    valid: torch.Tensor


def _combine(batch: torch.Tensor, axes: list[_AxisTargets], shape: Triple):
    """Keys (K x N) of the target sites of every kernel offset (row-major over the three
    axes) and whether all three axes have a target: the per-axis tables are K_a x N, so
    the divisions and comparisons are done on those, and only two additions and two
    ands on K x N."""
    first, second, third = axes
    d0, d1, d2 = shape
    part0 = (batch * d0 + first.coords) * (d1 * d2)
    keys = part0[:, None, None] + (second.coords * d2)[None, :, None] + third.coords[None, None]
    valid = first.valid[:, None, None] & second.valid[None, :, None] & third.valid[None, None]
    size = (len(first.coords) * len(second.coords) * len(third.coords), batch.shape[-1])
    return keys.reshape(size), valid.reshape(size)


def _within(coords: torch.Tensor, size: int) -> torch.Tensor:
    return (coords >= 0) & (coords < size)


def _positions(size: int, device: torch.device) -> torch.Tensor:
    return torch.arange(size, device=device)[:, None]


def _pairs(hit: torch.Tensor):
    """hit: (K x N) mask of (offset, site) pairs. Returns the flat positions of the
    pairs in offset-major order, their site columns and the count of each offset."""
    flat = hit.reshape(-1).nonzero().squeeze(1)
    return flat, flat % hit.shape[1], hit.sum(dim=1).tolist()


# grids up to this many cells (64 MB of int32) are looked up in a dense table
_DENSE_CELLS = 1 << 24


def _lookup(sorted_keys: torch.Tensor, wanted: torch.Tensor):
    """(position in sorted_keys of each wanted key, whether it is there). wanted lies in
    [0, the largest key], each row sorted. On a CPU one compiled merge of each row with the
    keys (both sorted: 2N steps a row; 2DPASS*'s grids past the dense table's size took 38 ms a map
    by binary search on a real scan); elsewhere (and under HARNESS_GENERIC_KERNELS=1) a
    dense table of the keys' range where it is small enough (one read per query instead of
    a binary search's ~17), else a binary search."""
    if not len(sorted_keys):
        return torch.zeros_like(wanted), torch.zeros_like(wanted, dtype=torch.bool)
    if sorted_keys.device.type == "cpu" and not generic_kernels():
        found = torch.empty_like(wanted)
        hit = torch.empty_like(wanted, dtype=torch.bool)
        _merge(sorted_keys.numpy(), wanted.contiguous().numpy(), found.numpy(), hit.numpy())
        return found, hit
    cells = int(sorted_keys[-1]) + 1
    if cells <= _DENSE_CELLS:
        table = torch.full((cells,), -1, dtype=torch.int32, device=sorted_keys.device)
        table[sorted_keys] = torch.arange(len(sorted_keys), dtype=torch.int32, device=table.device)
        found = table[wanted].long()
        return found, found >= 0
    found = torch.searchsorted(sorted_keys, wanted).clamp(max=len(sorted_keys) - 1)
    return found, sorted_keys[found] == wanted


@jit
def _merge(keys, wanted, found, hit):
    for row in range(wanted.shape[0]):
        j = 0
        for i in range(wanted.shape[1]):
            query = wanted[row, i]
            while j < keys.shape[0] and keys[j] < query:
                j += 1
            found[row, i] = j if j < keys.shape[0] else 0
            hit[row, i] = j < keys.shape[0] and keys[j] == query


def submanifold_map(
    indices: torch.Tensor, spatial_shape: Triple, kernel_size: Triple, dilation: Triple
) -> KernelMap:
    """Output sites = input sites; offset k reads site o + (k - kernel // 2) * dilation."""
    if any(size % 2 == 0 for size in kernel_size):
        raise ValueError(f"submanifold convolution needs an odd kernel size, got {kernel_size}")
    sites = indices.long()
    device = sites.device
    # Keys in a grid grown by the kernel's reach on every side: a neighbour's key is the
    # site's key plus a constant per offset, and one outside the shape is never a site's.
    reach = torch.tensor(
        [step * (kernel // 2) for kernel, step in zip(kernel_size, dilation)], device=device
    )
    grown = tuple(int(size + 2 * extra) for size, extra in zip(spatial_shape, reach.tolist()))
    sorted_keys, order = torch.sort(encode(sites[:, 0], sites[:, 1:] + reach, grown))
    positions = torch.cartesian_prod(
        *(torch.arange(kernel, device=device) for kernel in kernel_size)
    ).reshape(-1, 3)
    # The kernel is symmetric about its centre (the middle offset, row-major): o reads i
    # through offset k exactly when i reads o through offset K - 1 - k, so only the
    # offsets before the centre are searched, and the centre maps every site to itself.
    centre = len(positions) // 2
    shifts = positions[:centre] * torch.tensor(dilation, device=device) - reach
    # Sorted sites make each offset's queries sorted: consecutive binary searches touch
    # the same memory.
    wanted = sorted_keys[None, :] + encode(torch.zeros_like(shifts[:, 0]), shifts, grown)[:, None]
    found, hit = _lookup(sorted_keys, wanted)
    flat, columns, counts = _pairs(hit)
    readers = order[columns].split(counts)
    neighbours = order[found.reshape(-1)[flat]].split(counts)
    every = torch.arange(len(sites), device=device)
    return KernelMap(
        (*neighbours, every, *reversed(readers)),
        (*readers, every, *reversed(neighbours)),
        indices.to(torch.int32),
        tuple(spatial_shape),
        identity_offset=centre,
    )


def _map_to_targets(sites: torch.Tensor, axes: list[_AxisTargets], out_shape: Triple) -> KernelMap:
    """The output sites are the distinct targets, sorted by key."""
    keys, hit = _combine(sites[:, 0], axes, out_shape)
    flat, in_rows, counts = _pairs(hit)
    out_keys, out_rows = torch.unique(keys.reshape(-1)[flat], sorted=True, return_inverse=True)
    return KernelMap(
        tuple(in_rows.split(counts)),
        tuple(out_rows.split(counts)),
        decode(out_keys, out_shape),
        out_shape,
    )


def strided_map(
    indices: torch.Tensor,
    spatial_shape: Triple,
    kernel_size: Triple,
    stride: Triple,
    padding: Triple,
    dilation: Triple,
) -> KernelMap:
    """Regular convolution: o = (i + padding - k * dilation) / stride where integral."""
    geometry = list(zip(spatial_shape, kernel_size, stride, padding, dilation))
    out_shape = tuple(
        (size + 2 * pad - dil * (k - 1) - 1) // step + 1 for size, k, step, pad, dil in geometry
    )
    if min(out_shape) < 1:
        raise ValueError(
            f"convolution output shape {out_shape} is empty (input {tuple(spatial_shape)},"
            f" kernel {kernel_size}, stride {stride}, padding {padding}, dilation {dilation})"
        )
    sites = indices.long()
    axes = []
    for axis, ((_, kernel, step, pad, dil), size) in enumerate(zip(geometry, out_shape)):
        numerator = sites[None, :, 1 + axis] + pad - _positions(kernel, sites.device) * dil
        coords = torch.div(numerator, step, rounding_mode="floor")
        axes.append(_AxisTargets(coords, (numerator % step == 0) & _within(coords, size)))
    return _map_to_targets(sites, axes, out_shape)


def transposed_map(
    indices: torch.Tensor,
    spatial_shape: Triple,
    kernel_size: Triple,
    stride: Triple,
    padding: Triple,
) -> KernelMap:
    """Transposed convolution: o = i * stride - padding + k, inside the output shape."""
    geometry = list(zip(spatial_shape, kernel_size, stride, padding))
    out_shape = tuple((size - 1) * step - 2 * pad + k for size, k, step, pad in geometry)
    if min(out_shape) < 1:
        raise ValueError(f"transposed convolution output shape {out_shape} is empty")
    sites = indices.long()
    axes = []
    for axis, ((_, kernel, step, pad), size) in enumerate(zip(geometry, out_shape)):
        coords = sites[None, :, 1 + axis] * step - pad + _positions(kernel, sites.device)
        axes.append(_AxisTargets(coords, _within(coords, size)))
    return _map_to_targets(sites, axes, out_shape)
