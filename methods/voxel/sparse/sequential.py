"""spconv.pytorch's SparseModule and SparseSequential for the harness's backend: a
sequence whose sparse layers take the sparse tensor and whose other layers (BatchNorm1d,
activations) take its features."""

from __future__ import annotations

from torch import nn

from methods.voxel.sparse.tensor import SparseConvTensor


class SparseModule(nn.Module):
    """A layer that takes and returns a SparseConvTensor."""


class SparseSequential(nn.Sequential):
    """As spconv's: a dense layer maps the features, and is skipped on a tensor with no
    sites (a BatchNorm1d could not take zero rows in training); the parameter names are
    nn.Sequential's ("0.weight", ...), as spconv's."""

    def forward(self, input):
        for module in self:
            if isinstance(module, SparseModule) or not isinstance(input, SparseConvTensor):
                input = module(input)
            elif input.indices.shape[0] != 0:
                input = input.replace_feature(module(input.features))
        return input
