"""The model the three built-in methods share; their defaults are data (methods/recipes/)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from harness.compiled import reference_models
from harness.config import RunConfig
from harness.data.splits import Split
from harness.train.method import (
    CPU,
    Method,
    building,
    input_channels,
    plane_inputs,
    plane_memory_floor,
)
from harness.train.pipeline import InputPipeline, PlanePipeline
from methods.waffleiron.reference import ReferenceSegmenter
from methods.waffleiron.segmenter import Segmenter


@dataclass(frozen=True)
class PlaneOptions:
    """The three methods' own settings (config.options), with the authors' defaults."""

    # harness/train/pipeline.py TRAINING_ORDERS (docs/authors-code.md).
    training_order: str = (
        "voxelise-first"  # the authors' (voxelise, cut, augment, crop) or augment-first
    )


class SegmenterMethod(Method):
    """A method whose model is the shared Segmenter, switched by its recipe."""

    options = PlaneOptions

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        m = config.model
        args = (input_channels(), m.channels, len(split.classes), m.depth,
                [tuple(m.grids[p]) for p in m.planes], m.drop_path, m.gate, m.layer_skip,
                m.head_skip)  # fmt: skip
        with building(device):
            if (
                reference_models()
            ):  # the plain page; checkpointing: a memory setting of the fast one
                return ReferenceSegmenter(*args)
            return Segmenter(*args, m.checkpointing)

    def memory_floor(self, config: RunConfig) -> int:
        return plane_memory_floor(config)

    def estimate_inputs(self, config: RunConfig, batch: int, points: int) -> tuple:
        return plane_inputs(batch, points, len(config.model.planes), config.data.neighbors)

    def pipeline(self, config: RunConfig, split: Split) -> InputPipeline:
        return PlanePipeline(self.preprocess_config(config, split), config.optim.lovasz_weight,
                             self.options_of(config).training_order)  # fmt: skip
