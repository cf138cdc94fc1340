"""`external`: a method the harness drives through the user's commands (harness/run/external.py)."""

import torch
from torch import nn

from harness.config import RunConfig
from harness.data.splits import Split
from harness.errors import HarnessError
from harness.train.method import CPU, Method


class ExternalMethod(Method):
    name = "external"
    summary = "any method run through command templates (--set external.train_command=... external.predict_command=...)"
    runs_itself = True
    reads = ()  # the user's commands read what they read
    recipe = "methods:recipes/external.yaml"

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        raise HarnessError(
            "method external has no model in the harness: it runs the user's commands"
        )

    def provenance(self) -> dict:
        return {"kind": "external commands"}
