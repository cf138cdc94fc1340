"""Samples and batches of the voxel methods: per-point features, the voxels of each scale
with each point's voxel, and labels at the model's output positions (Cylinder3D's voxels,
the 2DPASS baseline's points). Batching stacks scans along the rows, spconv's way (a batch
column in the voxel coordinates), and pads the output back to (B, classes, N)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from pykdtree.kdtree import KDTree

from harness.data.labels import IGNORE
from harness.errors import DataError
from methods.voxel.twodpass_model import ScaleIndex


@dataclass
class VoxelSample:
    point_features: np.ndarray  # (P, F) float32
    scales: list[
        tuple[np.ndarray, np.ndarray]
    ]  # per scale: voxels (V, 3) int32, point -> voxel (P,)
    labels: np.ndarray  # (len,) int64 at the output positions
    upsample: np.ndarray | None = None  # (M,) output position of every original point (evaluation)
    outside: np.ndarray | None = None  # (M,) bool: original points outside the method's volume

    def __len__(self) -> int:
        return len(self.labels)


@dataclass
class VoxelBatch:
    point_features: torch.Tensor  # (sum P, F)
    scales: list[ScaleIndex]  # coords (sum V, 4) int32 batch first; point -> voxel into them
    rows: torch.Tensor  # (sum len,) int64: b * N + i of each output row, for the padding
    labels: torch.Tensor  # (B, N) int64, IGNORE on padding

    @property
    def batch_size(self) -> int:
        return self.labels.shape[0]

    def to(self, device, non_blocking: bool = False) -> VoxelBatch:
        def move(t):
            return t.to(device, non_blocking=non_blocking)

        return VoxelBatch(
            move(self.point_features),
            [ScaleIndex(move(s.coords), move(s.point_voxel)) for s in self.scales],
            move(self.rows),
            move(self.labels),
        )

    def padded(self, output: torch.Tensor) -> torch.Tensor:
        """(sum len, C) output rows -> (B, C, N) logits, zeros on padding."""
        batch, positions = self.labels.shape
        out = output.new_zeros(batch * positions, output.shape[1])
        out[self.rows] = output
        return out.view(batch, positions, -1).transpose(1, 2)


def collate_voxels(samples: list[VoxelSample]) -> VoxelBatch:
    positions = max(len(s) for s in samples)
    labels = np.full((len(samples), positions), IGNORE, np.int64)
    rows = []
    for b, s in enumerate(samples):
        labels[b, : len(s)] = s.labels
        rows.append(b * positions + np.arange(len(s)))
    scales = []
    for level in range(len(samples[0].scales)):
        coords, point_voxel, offset = [], [], 0
        for b, s in enumerate(samples):
            voxels, inverse = s.scales[level]
            coords.append(np.c_[np.full(len(voxels), b, np.int32), voxels])
            point_voxel.append(inverse + offset)
            offset += len(voxels)
        scales.append(ScaleIndex(torch.from_numpy(np.concatenate(coords)),
                                 torch.from_numpy(np.concatenate(point_voxel))))  # fmt: skip
    return VoxelBatch(
        torch.from_numpy(np.concatenate([s.point_features for s in samples])),
        scales,
        torch.from_numpy(np.concatenate(rows)),
        torch.from_numpy(labels),
    )


def nearest_kept(points: np.ndarray, keep: np.ndarray, source: str) -> np.ndarray:
    """(M,) for every point, its index among the kept points: its own, or for a point the
    model never saw, that of the nearest kept point."""
    kept = np.flatnonzero(keep)
    if not len(kept):
        raise DataError(source, "no point inside the method's volume")
    index = np.empty(len(points), np.int64)
    index[kept] = np.arange(len(kept))
    if len(kept) < len(points):
        _, nearest = KDTree(points[kept].astype(np.float64)).query(
            points[~keep].astype(np.float64), k=1
        )
        index[~keep] = nearest.astype(np.int64)
    return index
