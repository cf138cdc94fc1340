"""Collation of variable-size Samples into one padded batch of tensors.

The layout is the one the official models take (SPEC section 7): features B x 5 x N,
cells B x P x N, occupied B x N, neighbours B x (K+1) x N. Padded points have
occupied 0, cell 0, label IGNORE and point at themselves as neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from harness.data.labels import IGNORE
from harness.data.preprocess import Sample


@dataclass
class Batch:
    features: torch.Tensor  # (B, 5, N) float32
    cells: torch.Tensor  # (B, P, N) int64
    occupied: torch.Tensor  # (B, N) float32, 1 for real points
    neighbors: torch.Tensor  # (B, K + 1, N) int64
    labels: torch.Tensor  # (B, N) int64, IGNORE on padding
    sizes: tuple[int, ...]  # real points per sample

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        move = {"device": device, "non_blocking": non_blocking}
        return Batch(
            self.features.to(**move), self.cells.to(**move), self.occupied.to(**move),
            self.neighbors.to(**move), self.labels.to(**move), self.sizes,
        )  # fmt: skip


def collate(samples: list[Sample]) -> Batch:
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    sizes = tuple(len(s) for s in samples)
    width = max(sizes)
    planes = samples[0].cells.shape[0]
    k1 = samples[0].neighbors.shape[1]
    batch = len(samples)
    features = np.zeros((batch, samples[0].features.shape[1], width), dtype=np.float32)
    cells = np.zeros((batch, planes, width), dtype=np.int64)
    occupied = np.zeros((batch, width), dtype=np.float32)
    neighbors = np.broadcast_to(np.arange(width), (batch, k1, width)).copy()
    labels = np.full((batch, width), IGNORE, dtype=np.int64)
    for b, sample in enumerate(samples):
        n = sizes[b]
        features[b, :, :n] = sample.features.T
        cells[b, :, :n] = sample.cells
        occupied[b, :n] = 1.0
        neighbors[b, :, :n] = sample.neighbors.T
        if sample.labels is not None:
            labels[b, :n] = sample.labels
    return Batch(
        torch.from_numpy(features), torch.from_numpy(cells), torch.from_numpy(occupied),
        torch.from_numpy(neighbors), torch.from_numpy(labels), sizes,
    )  # fmt: skip
