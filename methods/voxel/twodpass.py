"""`2dpass`: the LiDAR-only baseline of 2DPASS (Yan et al. 2022), the 3PNet paper's "2DPASS*",
on the harness's data and metric.

The method owns its input: the points strictly inside the authors' volume, voxelised at
0.1 m and at the encoder's scales (methods/voxel/input.py), the authors' augmentations (point
dropout, rotation, flips, scaling, translation). The model scores points; a point outside
the volume is left out of the score (options.outside=unscored), as the authors' validation
does (zero logits: their "unlabelled"), counted as a miss of its class (miss: a false
negative of its class, a false positive of none, as their test server), or takes the
prediction of the nearest point inside (nearest). Their loss: cross-entropy weighted by
(max f / f)^(1/3) of the class counts f of their config (options.class_counts, per dataset in
the recipe: SemanticKITTI's, none on PandaSet), plus 0.1 x Lovász-softmax (optim.lovasz_weight).

A point the augmentation moves out of the volume is dropped here; the authors keep it, and
its voxel index then lies outside the sparse tensor's shape (what spconv does with it is
its hashing's business).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from harness.config import AT_LEAST_ONE, AugmentConfig, Range, RunConfig
from harness.data.scan import Scan
from harness.data.splits import Split
from harness.errors import ConfigError
from methods.voxel.batch import VoxelBatch, VoxelSample, nearest_kept
from methods.voxel.input import (
    CartesianGrid,
    author_augment,
    cartesian_voxels,
    inside_volume,
    voxel_features,
)
from methods.voxel.method import (
    OUTSIDE,
    VoxelMethod,
    VoxelPipeline,
    augmentation,
    intensity_scale,
    outputs_of,
    scan_labels,
)
from methods.voxel.options import VoxelOptions
from methods.voxel.twodpass_model import TwoDPassBaseline

# the authors' baseline at config/2DPASS-semantickitti.yaml, counted (tests/test_voxel_models.py)
OFFICIAL_PARAMETERS = 1_933_460
CLASS_WEIGHTS = ("auto", "none")
DROPOUT = ("copy-first", "remove")


@dataclass(frozen=True)
class TwoDPassOptions(VoxelOptions):
    # fmt: off
    grid: list[int] = field(default_factory=lambda: [1000, 1000, 60])  # x, y, z cells at scale 1 (0.1 m)
    min_volume: list[float] = field(default_factory=lambda: [-50.0, -50.0, -4.0])  # metres, open bound
    max_volume: list[float] = field(default_factory=lambda: [50.0, 50.0, 2.0])  # points outside are not input
    rotation_degrees: float = 360.0  # training rotation about z, uniform in +-half this
    first_scale: int = 2  # the encoder's scales: first_scale * 2**i, i < model.depth
    max_dropout: float = 0.2  # the dropped share of a training scan is uniform in [0, this)
    dropout: str = "copy-first"  # a dropped point: copy-first (becomes a copy of point 0, the authors'), remove
    class_weights: str = "auto"  # auto (from class_counts where the recipe gives them, none elsewhere), none
    class_counts: dict[str, int] | None = None  # points per class, per dataset (the recipe's datasets: section)
    outside: str = "unscored"  # a point outside the volume: unscored (the authors' validation), nearest, miss (their test server)
    # fmt: on
    RANGES: ClassVar[dict[str, Range]] = {
        **VoxelOptions.RANGES,
        "first_scale": AT_LEAST_ONE,
        "max_dropout": Range(0, 1, high_open=True),
        "class_counts": AT_LEAST_ONE,
    }  # fmt: skip
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {
        "outside": ("unscored", "nearest", "miss"),
        "dropout": DROPOUT,
    }


def class_weights(options: TwoDPassOptions, split: Split, unlabeled: bool) -> torch.Tensor | None:
    """The CE's weight per output: (max f / f)^(1/3) per class of options.class_counts, 0 for
    the unlabelled output (never a target: the authors' is infinite, their count 0, and ignored)."""
    if options.class_weights not in CLASS_WEIGHTS:
        raise ConfigError(f"options.class_weights: {options.class_weights!r}; choose one of "
                          f"{', '.join(CLASS_WEIGHTS)}")  # fmt: skip
    counts = options.class_counts
    if options.class_weights == "none" or counts is None:
        return None
    missing = [c for c in split.classes if c not in counts]
    if missing:
        raise ConfigError(
            f"options.class_counts: split {split.name} has no count for {', '.join(missing)}"
        )
    frequency = np.asarray([counts[c] for c in split.classes], np.float64)
    weights = (frequency.max() / frequency) ** (1 / 3)
    return torch.tensor(np.r_[[0.0] * unlabeled, weights], dtype=torch.float32)


def scales_of(options: TwoDPassOptions, depth: int) -> tuple[int, ...]:
    return tuple(options.first_scale << i for i in range(depth))


class TwoDPassPipeline(VoxelPipeline):
    def __init__(self, options: TwoDPassOptions, config: RunConfig, split: Split):
        self.options, self.outside = options, options.outside
        self.grid = CartesianGrid(tuple(options.grid), tuple(options.min_volume), tuple(options.max_volume),
                                  scales_of(options, config.model.depth))  # fmt: skip
        self.intensity = intensity_scale(options.intensity_scale, split.dataset)
        self.unlabeled = options.unlabeled_output
        self.weights = class_weights(options, split, self.unlabeled)
        self.lovasz_weight = config.optim.lovasz_weight

    outside_action = "drops"

    def outside_points(self, scan: Scan) -> np.ndarray:
        return ~inside_volume(scan.points, self.grid)

    def _sample(self, scan: Scan, aug, rng, dropout: bool) -> VoxelSample:
        inside = np.flatnonzero(~self.outside_points(scan))
        if aug is None:
            xyz, keep = scan.points[inside].astype(np.float64), np.arange(len(inside))
        else:
            xyz, keep = author_augment(scan.points[inside], aug, rng)
        still = inside_volume(xyz, self.grid)
        xyz, kept = xyz[still], inside[keep[still]]
        features = voxel_features(xyz, scan.intensity[kept] * self.intensity, self.grid)
        scales = [cartesian_voxels(xyz, self.grid, s) for s in (1, *self.grid.scales)]
        labels = scan_labels(scan)[kept]
        upsample = outside = None
        if not dropout:
            seen = np.zeros(len(scan.points), bool)
            seen[kept] = True
            upsample, outside = nearest_kept(scan.points, seen, scan.source), ~seen
        return VoxelSample(features, [(s.voxels, s.point_voxel) for s in scales], labels,
                           upsample, outside)  # fmt: skip

    def training_sample(self, scan: Scan, augment: AugmentConfig, rng: np.random.Generator):
        return self._sample(scan, self.augmentation(augment, self.options.max_dropout), rng, True)

    def augmentation(self, augment: AugmentConfig, dropout: float = 0.0):
        # the authors' angle is 360 u degrees, from 0
        copies = self.options.dropout == "copy-first"
        return augmentation(
            self.options, augment, dropout, centred_rotation=False, dropout_copies=copies
        )

    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None):
        aug = None if rng is None else self.augmentation(AugmentConfig())
        return self._sample(scan, aug, rng, False)

    def forward(self, model: nn.Module, batch: VoxelBatch) -> torch.Tensor:
        return batch.padded(model(batch.point_features, batch.scales, batch.batch_size))


class TwoDPassMethod(VoxelMethod):
    name = "2dpass"
    summary = (
        "2DPASS* (LiDAR-only baseline): multi-scale point-voxel sparse network "
        f"(authors' SemanticKITTI model: {OFFICIAL_PARAMETERS:,} parameters)"
    )
    recipe = "methods:recipes/2dpass.yaml"
    options = TwoDPassOptions
    official_parameters = OFFICIAL_PARAMETERS

    def build_sparse_model(self, sp, config: RunConfig, split: Split) -> nn.Module:
        o: TwoDPassOptions = self.options_of(config)
        return TwoDPassBaseline(sp, tuple(o.grid), scales_of(o, config.model.depth),
                                outputs_of(split, o.unlabeled_output),
                                channels=config.model.channels)  # fmt: skip

    def pipeline(self, config: RunConfig, split: Split) -> TwoDPassPipeline:
        return TwoDPassPipeline(self.options_of(config), config, split)

    def scoring_for(self, config: RunConfig) -> str:
        outside = OUTSIDE[self.options_of(config).outside]
        return f"the point head; a point outside the volume {outside}"
