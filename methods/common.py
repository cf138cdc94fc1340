"""The model the three built-in methods share; their defaults are data (methods/recipes/)."""

from __future__ import annotations

from torch import nn

from harness.config import RunConfig
from harness.data.splits import Split
from harness.train.method import Method, input_channels
from methods.segmenter import Segmenter


class SegmenterMethod(Method):
    """A method whose model is the shared Segmenter, switched by its recipe."""

    def build_model(self, config: RunConfig, split: Split) -> nn.Module:
        m = config.model
        return Segmenter(
            input_channels(), m.channels, len(split.classes), m.depth,
            [tuple(m.grids[p]) for p in m.planes], m.drop_path, m.gate, m.layer_skip, m.head_skip,
            m.checkpointing,
        )  # fmt: skip
