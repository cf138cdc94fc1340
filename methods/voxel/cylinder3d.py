"""`cylinder3d`: Cylinder3D (Zhu et al. 2021) on the harness's data, loss and metric.

The method owns its input: the cylindrical partition and its point features
(methods/voxel/input.py), voxel labels by majority, the authors' augmentations. The model
scores the occupied voxels; every original point takes its voxel's logits, as the authors'
evaluation does (they index the dense voxel output at each point's cell). Their loss is
CE + Lovász-softmax over the voxel labels, unweighted (the paper says weighted CE; the code,
loss_builder.py, passes no weights), on their 20 outputs: SemanticKITTI's classes after
an "unlabelled" output (options.unlabeled_output), voxel_method.voxel_loss.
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
from methods.voxel.batch import VoxelBatch, VoxelSample
from methods.voxel.cylinder3d_model import Cylinder3D
from methods.voxel.input import (
    AuthorAugment,
    CylinderGrid,
    author_augment,
    cartesian_to_polar,
    cylinder_partition,
    majority_labels,
)
from methods.voxel.keys import INDICE_KEYS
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

# the authors' model at config/semantickitti.yaml, counted (tests/test_voxel_models.py)
OFFICIAL_PARAMETERS = 55_853_366
AUTHORS_PI = 3.1415926  # the volume's phi bound as written in the authors' config


@dataclass(frozen=True)
class Cylinder3DOptions(VoxelOptions):
    # fmt: off
    grid: list[int] = field(default_factory=lambda: [480, 360, 32])  # rho, phi, z cells
    min_volume: list[float] = field(default_factory=lambda: [0.0, -AUTHORS_PI, -4.0])  # rho (m), phi, z (m)
    max_volume: list[float] = field(default_factory=lambda: [50.0, AUTHORS_PI, 2.0])  # points beyond are clipped in
    rotation_degrees: float = 90.0  # training rotation about z, uniform in +-half this
    fixed_volume: bool = True  # false: each scan's own bounds (the authors' other mode)
    pooled_channels: int = 256  # the point MLP's output, max-pooled per voxel
    compressed_channels: int = 16  # after the compression layer: the U-Net's input
    outside: str = "clip"  # a point outside the volume: clip (the authors': clipped in, scored), unscored, miss
    indice_keys: str = "shared"  # shared: spconv 1.x's reuse of a key's map across kernel shapes (the authors'); per-shape
    # fmt: on
    RANGES: ClassVar[dict[str, Range]] = {
        **VoxelOptions.RANGES,
        "pooled_channels": AT_LEAST_ONE,
        "compressed_channels": AT_LEAST_ONE,
    }  # fmt: skip
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {
        "outside": ("clip", "unscored", "miss"),
        "indice_keys": INDICE_KEYS,
    }

    def __post_init__(self):
        super().__post_init__()
        if not self.fixed_volume and self.outside != "clip":
            # A scan's own bounds hold all of it: the choice would be recorded, never applied.
            raise ConfigError(
                f"options.outside={self.outside} needs options.fixed_volume=true (each scan's "
                "own bounds leave no point outside); leave options.outside=clip"
            )


class CylinderPipeline(VoxelPipeline):
    def __init__(self, options: Cylinder3DOptions, config: RunConfig, split: Split):
        self.options, self.lovasz_weight = options, config.optim.lovasz_weight
        self.unlabeled = options.unlabeled_output
        self.outside = options.outside
        self.grid = CylinderGrid(tuple(options.grid), tuple(options.min_volume), tuple(options.max_volume),
                                 options.fixed_volume)  # fmt: skip
        self.intensity = intensity_scale(options.intensity_scale, split.dataset)

    def _sample(self, scan: Scan, aug: AuthorAugment | None, rng) -> VoxelSample:
        if aug is None:
            xyz, keep = scan.points.astype(np.float64), np.arange(len(scan.points))
        else:
            xyz, keep = author_augment(scan.points, aug, rng)
        part = cylinder_partition(xyz, scan.intensity[keep] * self.intensity, self.grid)
        labels = majority_labels(part.point_voxel, scan_labels(scan)[keep], len(part.voxels))
        outside = None if aug is not None else self.outside_points(scan)
        return VoxelSample(
            part.features, [(part.voxels, part.point_voxel)], labels, part.point_voxel, outside
        )

    outside_action = "clips into its edge cells"

    def outside_points(self, scan: Scan) -> np.ndarray:
        if not self.grid.fixed_volume:
            return np.zeros(len(scan.points), bool)
        return ~self.grid.holds(cartesian_to_polar(scan.points.astype(np.float64)))

    def training_sample(self, scan: Scan, augment: AugmentConfig, rng: np.random.Generator):
        return self._sample(scan, augmentation(self.options, augment), rng)

    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None):
        # a vote: the training augmentations (the authors evaluate once, without)
        aug = None if rng is None else augmentation(self.options, AugmentConfig())
        return self._sample(scan, aug, rng)

    def forward(self, model: nn.Module, batch: VoxelBatch) -> torch.Tensor:
        voxels = batch.scales[0]
        return batch.padded(
            model(batch.point_features, voxels.point_voxel, voxels.coords, batch.batch_size)
        )


class Cylinder3DMethod(VoxelMethod):
    name = "cylinder3d"
    summary = (
        "Cylinder3D: cylindrical partition, asymmetric sparse U-Net "
        f"(authors' SemanticKITTI model: {OFFICIAL_PARAMETERS:,} parameters)"
    )
    recipe = "methods:recipes/cylinder3d.yaml"
    options = Cylinder3DOptions
    official_parameters = OFFICIAL_PARAMETERS

    def build_sparse_model(self, sp, config: RunConfig, split: Split) -> nn.Module:
        o: Cylinder3DOptions = self.options_of(config)
        return Cylinder3D(sp, tuple(o.grid), outputs_of(split, o.unlabeled_output), init_size=config.model.channels,
                          levels=config.model.depth, pooled=o.pooled_channels,
                          compressed=o.compressed_channels, indice_keys=o.indice_keys)  # fmt: skip

    def pipeline(self, config: RunConfig, split: Split) -> CylinderPipeline:
        return CylinderPipeline(self.options_of(config), config, split)

    def scoring_for(self, config: RunConfig) -> str:
        o = self.options_of(config)
        outside = OUTSIDE[o.outside]
        return f"its cylindrical voxel's logits; a point outside the volume {outside}"
