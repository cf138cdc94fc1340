"""Defaults shared by the three built-in models (SPEC sections 3-5)."""

from __future__ import annotations

from torch import nn

from harness.config import (
    AugmentConfig,
    DataConfig,
    ModelConfig,
    OptimConfig,
    RunConfig,
    TrainConfig,
)
from harness.data.splits import Split
from harness.train.method import Method, input_channels
from methods.segmenter import Segmenter

PAPER_GRIDS = {
    "polar": [64, 1024],
    "xy": [250, 250],
    "xz": [250, 12],
    "yz": [250, 12],
    "range": [64, 1024],
}
# The toy scans have ~10 k points from a 32-beam sensor: coarser grids, a narrow network.
TOY_GRIDS = {
    "polar": [32, 256],
    "xy": [100, 100],
    "xz": [100, 8],
    "yz": [100, 8],
    "range": [32, 512],
}


class SegmenterMethod(Method):
    """A method whose model is the shared Segmenter with fixed switches."""

    planes_cycle: list[str]
    gate: bool
    layer_skip: bool
    head_skip: bool
    depth: int
    lr: float
    max_points: int
    drop_unlabeled: bool

    def default_config(self, split: Split) -> RunConfig:
        toy = split.toy is not None
        model = ModelConfig(
            depth=6 if toy else self.depth,
            channels=32 if toy else 256,
            planes=list(self.planes_cycle),
            # Every plane kind has a grid, so an ablation can add or drop planes with model.planes.
            grids={k: list(v) for k, v in (TOY_GRIDS if toy else PAPER_GRIDS).items()},
            gate=self.gate,
            layer_skip=self.layer_skip,
            head_skip=self.head_skip,
        )
        # Toy: few optimiser steps on 16 scans, so smaller batches and a higher rate (measured
        # on 2 CPU cores: 3PNet about 35 and WaffleIron about 32 mIoU in 10 epochs).
        train = TrainConfig(epochs=10, batch_size=2) if toy else TrainConfig()
        optim = OptimConfig(lr=0.01 if toy else self.lr, warmup_epochs=1.0 if toy else 4.0)
        data = DataConfig(max_points=self.max_points, drop_unlabeled=self.drop_unlabeled)
        augment = AugmentConfig()
        if split.name == "kitti_standard":
            # SPEC section 5: PolarMix and Instance CutMix (0-39 per class) in the standard setup.
            augment = AugmentConfig(
                instance_cutmix=True, geometry_aware=True, cutmix_max_per_class=40, polarmix=True
            )
        return RunConfig(self.name, split.name, model, data, optim, train, augment)

    def build_model(self, config: RunConfig, split: Split) -> nn.Module:
        m = config.model
        return Segmenter(
            input_channels(), m.channels, len(split.classes), m.depth,
            [tuple(m.grids[p]) for p in m.planes], m.drop_path, m.gate, m.layer_skip, m.head_skip,
            m.checkpointing,
        )  # fmt: skip
