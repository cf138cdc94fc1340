"""The sparse tensor of the harness's backend, with spconv.pytorch.SparseConvTensor's
names: features (N x C), indices (N x 4: batch, d0, d1, d2), spatial_shape, batch_size
and indice_dict, the kernel maps of the convolutions that produced it, by indice_key.
Its sites are checked where a model builds it from the pipeline's voxels (sites.py), not
here: every layer makes a new one, and reading the sites' range costs a synchronisation."""

from __future__ import annotations

import torch

from methods.voxel.sparse.sites import check_shape


class SparseConvTensor:
    def __init__(
        self,
        features: torch.Tensor,
        indices: torch.Tensor,
        spatial_shape,
        batch_size: int,
        indice_dict: dict | None = None,
    ):
        if features.dim() != 2:
            raise ValueError(
                f"SparseConvTensor: features must be N x C, got {tuple(features.shape)}"
            )
        if indices.dim() != 2 or indices.shape[1] != 4 or indices.dtype.is_floating_point:
            raise ValueError(
                "SparseConvTensor: indices must be N x 4 integers (batch, d0, d1, d2),"
                f" got {tuple(indices.shape)} {indices.dtype}"
            )
        if indices.shape[0] != features.shape[0]:
            raise ValueError(
                f"SparseConvTensor: {features.shape[0]} feature rows for {indices.shape[0]} sites"
            )
        check_shape(spatial_shape, batch_size)  # plain integers: no synchronisation
        self._features = features
        self.indices = indices.to(torch.int32)  # spconv's dtype; a no-op for int32
        self.spatial_shape = [int(size) for size in spatial_shape]
        self.batch_size = int(batch_size)
        self.indice_dict = {} if indice_dict is None else indice_dict

    @property
    def features(self) -> torch.Tensor:
        return self._features

    @features.setter
    def features(self, value: torch.Tensor) -> None:
        # as spconv 2's: the kernel maps in indice_dict belong to these sites and rows
        raise ValueError(
            "SparseConvTensor.features cannot be set; use x = x.replace_feature(new_features)"
        )

    def replace_feature(self, features: torch.Tensor) -> SparseConvTensor:
        """The same sites (and kernel maps) with other features, as spconv's."""
        return SparseConvTensor(
            features, self.indices, self.spatial_shape, self.batch_size, self.indice_dict
        )

    def find_indice_pair(self, key: str | None):
        return None if key is None else self.indice_dict.get(key)

    def dense(self, channels_first: bool = True) -> torch.Tensor:
        """The dense tensor, B x C x D0 x D1 x D2 (channels last if not channels_first);
        differentiable in the features."""
        grid = self.features.new_zeros(self.batch_size, *self.spatial_shape, self.features.shape[1])
        sites = self.indices.long()
        grid = grid.index_put((sites[:, 0], sites[:, 1], sites[:, 2], sites[:, 3]), self.features)
        return grid.permute(0, 4, 1, 2, 3).contiguous() if channels_first else grid
