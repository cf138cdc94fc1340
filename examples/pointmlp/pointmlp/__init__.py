"""PointMLP: a PointNet-style per-point MLP that owns its input (the harness's docs/plugins.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from harness.config import AugmentConfig
from harness.data.augment import augmented
from harness.data.labels import IGNORE
from harness.train.method import Method, building
from harness.train.pipeline import InputPipeline


@dataclass(frozen=True)
class Options:  # config.options: a recipe's `options:`, `--set options.train_points=...`
    train_points: int = 20_000  # points drawn from each training scan (all when fewer)


@dataclass
class Points:  # a sample: one output position per point it keeps
    features: np.ndarray  # (N, 5) float32: x, y, z, intensity, range
    labels: np.ndarray  # (N,) int64 training ids, IGNORE where none
    upsample: np.ndarray  # (M,) each original point's position here (evaluation)

    def __len__(self) -> int:
        return len(self.features)


@dataclass
class Batch:
    features: torch.Tensor  # (B, 5, N) zero-padded
    labels: torch.Tensor  # (B, N) IGNORE-padded
    mask: torch.Tensor  # (B, N) True at a point

    def to(self, device, non_blocking: bool = False) -> Batch:
        return Batch(*(t.to(device, non_blocking=non_blocking) for t in vars(self).values()))


def points(scan, keep: np.ndarray) -> Points:
    xyz = scan.points[keep]
    labels = scan.labels[keep] if scan.labels is not None else np.full(len(keep), IGNORE)
    features = np.column_stack([xyz, scan.intensity[keep], np.linalg.norm(xyz, axis=1)])
    return Points(features.astype(np.float32), labels.astype(np.int64), np.arange(len(keep)))


class PointPipeline(InputPipeline):
    def __init__(self, options: Options, lovasz_weight: float):
        self.options, self.lovasz_weight = options, lovasz_weight

    def training_sample(self, scan, augment: AugmentConfig, rng: np.random.Generator) -> Points:
        scan = augmented(scan, augment, rng)  # the harness's rotation / flip / scale
        count = min(len(scan), self.options.train_points)
        return points(scan, np.sort(rng.choice(len(scan), count, replace=False)))

    def evaluation_sample(self, scan, rng: np.random.Generator | None) -> Points:
        moved = scan if rng is None else augmented(scan, AugmentConfig(), rng)  # a vote
        return points(moved, np.arange(len(scan)))  # every point, scored where it is

    def collate(self, samples: list[Points]) -> Batch:
        sizes = torch.tensor([len(s) for s in samples])
        features = torch.zeros(len(samples), 5, int(sizes.max()))
        labels = torch.full((len(samples), int(sizes.max())), IGNORE, dtype=torch.int64)
        for b, s in enumerate(samples):
            features[b, :, : len(s)] = torch.from_numpy(s.features.T)
            labels[b, : len(s)] = torch.from_numpy(s.labels)
        return Batch(features, labels, torch.arange(labels.shape[1]) < sizes[:, None])

    def forward(self, model: nn.Module, batch: Batch) -> torch.Tensor:
        return model(batch.features, batch.mask)  # (B, classes, N) logits


class PointNetSegmenter(nn.Module):
    """Shared per-point layers, a max-pooled scan feature beside each point, a point head."""

    def __init__(self, channels: int, classes: int):
        super().__init__()
        self.local = nn.Sequential(nn.Conv1d(5, channels, 1), nn.ReLU(),
                                   nn.Conv1d(channels, channels, 1), nn.ReLU())  # fmt: skip
        self.head = nn.Sequential(nn.Conv1d(2 * channels, channels, 1), nn.ReLU(),
                                  nn.Conv1d(channels, classes, 1))  # fmt: skip

    def forward(self, features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        local = self.local(features / 10)  # metres in tens: inputs near 1
        scan = (local * mask[:, None]).amax(dim=2, keepdim=True)  # padding is 0 <= any ReLU
        return self.head(torch.cat([local, scan.expand_as(local)], dim=1))


class PointMLP(Method):
    name = "pointmlp"
    summary = "PointNet-style per-point MLP with a max-pooled scan feature (example plug-in)"
    recipe = "pointmlp:recipe.yaml"
    options = Options
    reads = ("model.channels", "augment.rotation", "augment.flip", "augment.scale",
             "optim.lovasz_weight")  # fmt: skip
    scoring = "its own point's prediction"

    def build_model(self, config, split, device) -> nn.Module:
        with building(device):  # the meta device for estimates, else the CPU
            return PointNetSegmenter(config.model.channels, len(split.classes))

    def pipeline(self, config, split) -> PointPipeline:
        return PointPipeline(self.options_of(config), config.optim.lovasz_weight)
