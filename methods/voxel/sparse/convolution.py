"""Sparse 3D convolutions of the harness's backend, with spconv.pytorch's names,
signatures and parameters (weight [out, k0, k1, k2, in], bias [out]), so one state_dict
loads under either backend.

Computation: per kernel offset, gather the input rows of the offset's kernel map,
multiply by that offset's (in x out) matrix and scatter-add into the output rows. It is
plain torch on any device; the gradient is written out (`_GatherProductScatter`) so
that backward gathers again instead of keeping K gathered copies of the input. The
products are the time (about 90% of a real scan's forward on a CPU): float32 products of
many rows go through oneDNN's matmul, about twice MKL's sgemm there (`_rows_mm`), and so
do the 1x1x1 layers' (methods/shared/linear.py). On a CPU the scatter is one compiled
loop (methods/shared/rows.py: torch's `index_add_` calls its add once per row, twice the
loop's time on 64 channels); elsewhere, and under HARNESS_GENERIC_KERNELS=1 (the reference
path, tested equal), it is `index_add_`.

Determinism: within one offset each output row (and each input row) appears at most
once (kernel_map.py), so no scatter ever adds two values into one element, and
the offsets are added in a fixed order. The sums therefore come out bitwise the same on
every run and every device, atomics (CUDA's index_add_) included.

spconv 2.3.8 behaviours kept, so that a checkpoint means the same under both backends:
- a kernel of one element (and, for a regular convolution, stride 1) is spconv's
  "conv1x1" path, a plain product features @ weight.view(in, out): the [out, 1, 1, 1, in]
  parameter's memory read as an (in x out) matrix, not its transpose; that path neither
  stores nor reads an indice_key;
- a submanifold convolution ignores its padding (the kernel is centred);
- layers sharing an indice_key: only submanifold layers of equal kernel size and
  dilation may reuse a map (ValueError otherwise, as spconv's); an inverse convolution
  needs the key of a regular convolution of the same kernel size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn
from torch.autograd.function import once_differentiable

from harness.compiled import generic_kernels
from methods.shared.autocast import autocast_backward, autocast_forward
from methods.shared.linear import linear
from methods.shared.rows import add_rows
from methods.voxel.sparse.kernel_map import (
    KernelMap,
    Triple,
    strided_map,
    submanifold_map,
    transposed_map,
)
from methods.voxel.sparse.sequential import SparseModule
from methods.voxel.sparse.tensor import SparseConvTensor


@dataclass(frozen=True)
class IndiceData:
    """What a keyed convolution leaves in indice_dict: its map and its input sites."""

    kernel_map: KernelMap
    in_indices: torch.Tensor
    in_spatial_shape: Triple
    submanifold: bool
    kernel_size: Triple
    dilation: Triple


def _triple(value, name: str) -> Triple:
    values = (value,) * 3 if isinstance(value, int) else tuple(int(v) for v in value)
    if len(values) != 3:
        raise ValueError(f"{name} must be an int or 3 ints, got {value!r}")
    return values


class _GatherProductScatter(torch.autograd.Function):
    """out[out_rows[k]] += features[in_rows[k]] @ weight[k] over offsets k;
    weight is (K x in x out). The identity offset (a submanifold centre) is one product
    of all rows, without gather or scatter. Under autocast it computes in float32
    (the reference stays exact; spconv casts to float16 there)."""

    @staticmethod
    @autocast_forward(cast_inputs=torch.float32)
    def forward(ctx, features, weight, kernel_map: KernelMap):
        centre = kernel_map.identity_offset
        transposed = weight.transpose(1, 2).contiguous()  # (K x out x in), what _rows_mm takes
        if centre is None:
            out = features.new_zeros(kernel_map.out_count, weight.shape[2])
        else:
            out = _rows_mm(features, transposed[centre])
        for offset, in_rows, out_rows in _gathered_offsets(kernel_map):
            add_rows(out, out_rows, _rows_mm(features.index_select(0, in_rows), transposed[offset]))
        ctx.save_for_backward(features, weight)
        ctx.kernel_map = kernel_map
        return out

    @staticmethod
    @once_differentiable
    @autocast_backward
    def backward(ctx, grad_out):
        features, weight = ctx.saved_tensors
        kernel_map = ctx.kernel_map
        centre = kernel_map.identity_offset
        grad_out = grad_out.contiguous()
        need_features, need_weight = ctx.needs_input_grad[:2]
        grad_features = grad_weight = None
        if need_features:
            grad_features = (
                torch.zeros_like(features) if centre is None else _rows_mm(grad_out, weight[centre])
            )
        if need_weight:
            grad_weight = torch.zeros_like(weight)
            if centre is not None:
                grad_weight[centre] = features.T @ grad_out
        for offset, in_rows, out_rows in _gathered_offsets(kernel_map):
            grad_rows = grad_out.index_select(0, out_rows)
            if need_weight:
                grad_weight[offset] = features.index_select(0, in_rows).T @ grad_rows
            if need_features:
                add_rows(grad_features, in_rows, _rows_mm(grad_rows, weight[offset]))
        return grad_features, grad_weight, None


# multiply-adds below which oneDNN's call costs more than MKL's whole product (measured:
# equal at 1024 x 32 x 32 and 256 x 64 x 64, oneDNN 2x faster from 128 x 256 x 256)
_ONEDNN_WORK = 1 << 20


def _rows_mm(rows: torch.Tensor, matrix_t: torch.Tensor) -> torch.Tensor:
    """rows @ matrix_t.T. Float32 on a CPU, for many rows, through oneDNN's matmul: on these
    products (thousands of rows, 16-1024 channels) about 2x MKL's sgemm on the project's
    AMD EPYC machine (docs/performance.md). The reduction is over the channels only, and
    the outputs were bitwise equal on 1 and 2 threads on every shape tried (a test checks
    it). Weight gradients, a reduction over the rows that oneDNN does split between
    threads, stay on torch.mm."""
    on_onednn = rows.device.type == "cpu" and rows.dtype == torch.float32 and not generic_kernels()
    if _ONEDNN and on_onednn and rows.shape[0] * rows.shape[1] * len(matrix_t) >= _ONEDNN_WORK:
        return torch.ops.mkldnn._linear_pointwise(rows, matrix_t.contiguous(), None, "none", [], "")
    return rows @ matrix_t.T


_ONEDNN = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")


def _gathered_offsets(kernel_map: KernelMap):
    """(offset, in_rows, out_rows) of the offsets that gather: not empty, not the identity."""
    for offset, (in_rows, out_rows) in enumerate(zip(kernel_map.in_rows, kernel_map.out_rows)):
        if len(in_rows) and offset != kernel_map.identity_offset:
            yield offset, in_rows, out_rows


class SparseConvolution(SparseModule):
    """One sparse convolution; the public classes below fix its kind."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size,
        stride=1,
        padding=0,
        dilation=1,
        groups: int = 1,
        bias: bool = True,
        indice_key: str | None = None,
        *,
        subm: bool = False,
        transposed: bool = False,
        inverse: bool = False,
    ):
        super().__init__()
        if groups != 1:
            raise ValueError(
                f"{type(self).__name__}: groups must be 1 (as in spconv), got {groups}"
            )
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = _triple(kernel_size, "kernel_size")
        self.stride = _triple(stride, "stride")
        self.padding = _triple(padding, "padding")
        self.dilation = _triple(dilation, "dilation")
        self.subm, self.transposed, self.inverse = subm, transposed, inverse
        self.indice_key = indice_key
        if subm and self.stride != (1, 1, 1):
            raise ValueError(f"SubMConv3d: stride must be 1, got {self.stride}")
        if transposed and self.dilation != (1, 1, 1):
            raise ValueError(f"SparseConvTranspose3d: dilation must be 1, got {self.dilation}")
        if inverse and indice_key is None:
            raise ValueError(
                "SparseInverseConv3d needs the indice_key of the convolution it inverts"
            )
        volume = math.prod(self.kernel_size)
        self.conv1x1 = volume == 1 and (subm or math.prod(self.stride) == 1)
        if self.conv1x1 and not subm and self.padding != (0, 0, 0):
            raise ValueError(
                f"{type(self).__name__}: a 1x1x1 kernel needs padding 0 (as in spconv)"
            )
        self.weight = nn.Parameter(torch.empty(out_channels, *self.kernel_size, in_channels))
        if bias:
            self.bias = nn.Parameter(torch.empty(out_channels))
        else:
            self.register_parameter("bias", None)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """spconv's (and torch's conv) default: uniform in +-1/sqrt(fan_in)."""
        bound = 1.0 / math.sqrt(self.in_channels * math.prod(self.kernel_size))
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size},"
            f" stride={self.stride}, padding={self.padding}, dilation={self.dilation},"
            f" indice_key={self.indice_key!r}"
        )

    def forward(self, input: SparseConvTensor) -> SparseConvTensor:
        if input.features.shape[1] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__}: input has {input.features.shape[1]} channels,"
                f" the layer expects {self.in_channels}"
            )
        if self.conv1x1:
            matrix = self.weight.reshape(self.in_channels, self.out_channels)
            features = linear(input.features, matrix.T)  # through oneDNN on a CPU
            return self._output(
                input, features, input.indices, input.spatial_shape, input.indice_dict
            )
        kernel_map, indice_dict = self._kernel_map(input)
        matrices = self.weight.reshape(self.out_channels, -1, self.in_channels).permute(1, 2, 0)
        # a view: the forward copies the weight once, in the layout its products read
        features = _GatherProductScatter.apply(input.features, matrices, kernel_map)
        return self._output(
            input, features, kernel_map.out_indices, kernel_map.out_spatial_shape, indice_dict
        )

    def _output(self, input, features, indices, spatial_shape, indice_dict) -> SparseConvTensor:
        if self.bias is not None:
            features = features + self.bias
        return SparseConvTensor(features, indices, spatial_shape, input.batch_size, indice_dict)

    def _kernel_map(self, input: SparseConvTensor) -> tuple[KernelMap, dict]:
        name, key = type(self).__name__, self.indice_key
        shape = tuple(input.spatial_shape)
        cached = input.find_indice_pair(key)
        if self.inverse:
            if cached is None:
                raise KeyError(
                    f"{name}: no convolution with indice_key {key!r} produced this input"
                )
            if cached.submanifold or cached.kernel_size != self.kernel_size:
                raise ValueError(
                    f"{name}: indice_key {key!r} belongs to a {'submanifold' if cached.submanifold else 'regular'}"
                    f" convolution of kernel {cached.kernel_size}; an inverse needs a regular one of kernel {self.kernel_size}"
                )
            paired = cached.kernel_map
            if shape != paired.out_spatial_shape or input.indices.shape[0] != paired.out_count:
                raise ValueError(
                    f"{name}: input ({input.indices.shape[0]} sites, shape {shape}) is not the output"
                    f" of the convolution keyed {key!r} ({paired.out_count} sites, shape {paired.out_spatial_shape})"
                )
            return paired.reversed(cached.in_indices, cached.in_spatial_shape), input.indice_dict
        if cached is not None:
            if not (self.subm and cached.submanifold):
                raise ValueError(
                    f"{name}: indice_key {key!r} is taken; only submanifold layers share one"
                )
            if (cached.kernel_size, cached.dilation) != (self.kernel_size, self.dilation):
                raise ValueError(
                    f"{name}: indice_key {key!r} was made with kernel {cached.kernel_size}, dilation"
                    f" {cached.dilation}; this layer has {self.kernel_size}, {self.dilation} (spconv refuses it too)"
                )
            same_sites = cached.in_indices is input.indices or torch.equal(
                cached.in_indices, input.indices
            )
            if cached.in_spatial_shape != shape or not same_sites:
                raise ValueError(
                    f"{name}: indice_key {key!r} was made on other sites than this input's"
                )
            return cached.kernel_map, input.indice_dict
        if self.subm:
            kernel_map = submanifold_map(input.indices, shape, self.kernel_size, self.dilation)
        elif self.transposed:
            kernel_map = transposed_map(
                input.indices, shape, self.kernel_size, self.stride, self.padding
            )
        else:
            kernel_map = strided_map(
                input.indices, shape, self.kernel_size, self.stride, self.padding, self.dilation
            )
        indice_dict = dict(input.indice_dict)
        if key is not None:
            indice_dict[key] = IndiceData(
                kernel_map, input.indices, shape, self.subm, self.kernel_size, self.dilation
            )
        return kernel_map, indice_dict


class _SpconvConvolution(SparseConvolution):
    """spconv's signature (in, out, kernel_size, stride, padding, dilation, groups, bias,
    indice_key); a subclass names its kind in KIND."""

    KIND: ClassVar[dict[str, bool]] = {}

    def __init__(self, in_channels, out_channels, kernel_size, stride=1, padding=0, dilation=1,
                 groups=1, bias=True, indice_key=None):  # fmt: skip
        super().__init__(in_channels, out_channels, kernel_size, stride, padding, dilation,
                         groups, bias, indice_key, **self.KIND)  # fmt: skip


class SubMConv3d(_SpconvConvolution):
    KIND: ClassVar[dict[str, bool]] = {"subm": True}


class SparseConv3d(_SpconvConvolution):
    pass


class SparseConvTranspose3d(_SpconvConvolution):
    KIND: ClassVar[dict[str, bool]] = {"transposed": True}


class SparseInverseConv3d(SparseConvolution):
    def __init__(self, in_channels, out_channels, kernel_size, indice_key, bias=True):
        super().__init__(in_channels, out_channels, kernel_size, bias=bias,
                         indice_key=indice_key, inverse=True)  # fmt: skip
