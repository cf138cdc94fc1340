"""The official range-view methods' shared build step: the authors' checkouts hard-code one
model size, so `model.*` is checked against it before any of their code is imported."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from harness.config import RunConfig
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.train.method import CPU, building
from methods.shared.official import OfficialAdapter


def require_authors_size(method: str, config: RunConfig, size: dict[str, int]) -> None:
    """Refuse `config` unless every `model.KEY` named in `size` has the authors' value."""
    wrong = {k: v for k, v in size.items() if getattr(config.model, k) != v}
    if wrong:
        theirs = ", ".join(f"model.{k}={v}" for k, v in size.items())
        ours = ", ".join(f"model.{k}={getattr(config.model, k)}" for k in wrong)
        raise ConfigError(f"{method}: the authors' model is {theirs}; got {ours}")


class SizedOfficialAdapter(OfficialAdapter):
    """An official method whose authors' model has the fixed `authors_size`."""

    authors_size: dict[str, int]

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        require_authors_size(self.name, config, self.authors_size)
        with building(device):
            return self.authors_model(self.checkout(), config, split, self.options_of(config))

    def authors_model(
        self, checkout: Path, config: RunConfig, split: Split, options: Any
    ) -> nn.Module:
        raise NotImplementedError
