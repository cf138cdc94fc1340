"""CENet from the authors' checkout (HARNESS_OFFICIAL_CENET), declared over the shared
loader: their ResNet_34, its activations swapped as their trainer swaps them, behind our
model's forward signature. The checkout puts `modules`, `common`, `dataset` and `postproc`
on the path."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from harness.errors import HarnessError
from methods.rangeview.cenet import OFFICIAL_PARAMETERS, CENet
from methods.rangeview.cenet_network import stage_blocks
from methods.rangeview.official_size import SizedOfficialAdapter
from methods.shared.official import OfficialCode

CENET_CODE = OfficialCode(
    "CENet (huixiancheng/CENet)", "HARNESS_OFFICIAL_CENET", "modules.network.ResNet",
    "modules/network/ResNet.py", "class ResNet_34", ("modules", "common", "dataset", "postproc"),
    parameters=OFFICIAL_PARAMETERS,
)  # fmt: skip

# The authors' activations by name: their trainer swaps every LeakyReLU of the model for
# the configured one (LeakyReLU itself stays).
OFFICIAL_ACTIVATIONS = {"hardswish": nn.Hardswish, "silu": nn.SiLU, "leaky_relu": None}
OFFICIAL_CENET_WIDTH = 128  # hard-coded in their ResNet_34


def _swap_leaky_relu(module: nn.Module, activation: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.LeakyReLU):
            setattr(module, name, activation)
        else:
            _swap_leaky_relu(child, activation)


class OfficialCENetHeads(nn.Module):
    """The authors' CENet model, returning the logits of its heads (main, then auxiliary)
    as ours does: their forward ends in a softmax, so the heads' convolutions' outputs are
    taken by forward hooks."""

    HEADS = ("semantic_output", "aux_head1", "aux_head2", "aux_head3")

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model
        self._captured: list[torch.Tensor] = []
        for name in self.HEADS:
            if hasattr(model, name):
                getattr(model, name).register_forward_hook(self._keep)

    def _keep(self, module, inputs, output) -> None:
        self._captured.append(output)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, ...]:
        self._captured = []
        self.model(images)
        heads, self._captured = tuple(self._captured), []
        return heads


def build_official_cenet(
    checkout: Path, outputs: int, aux_heads: bool, blocks: tuple[int, ...], activation: str
) -> OfficialCENetHeads:
    """The authors' ResNet_34 with `outputs` classes, its LeakyReLUs swapped as their trainer does."""
    if activation not in OFFICIAL_ACTIVATIONS:
        raise HarnessError(
            f"options.activation: {activation!r}; known: {', '.join(OFFICIAL_ACTIVATIONS)}"
        )
    resnet = CENET_CODE.import_module(checkout).ResNet_34
    model = resnet(outputs, aux_heads, layers=list(blocks))
    replacement = OFFICIAL_ACTIVATIONS[activation]
    if replacement is not None:
        _swap_leaky_relu(model, replacement())
    return OfficialCENetHeads(model)


class CENetOfficial(SizedOfficialAdapter, CENet):
    name = "cenet-official"
    summary = "CENet from the authors' code (HARNESS_OFFICIAL_CENET), harness data/loss/metric"
    official = CENET_CODE
    authors_size = {"channels": OFFICIAL_CENET_WIDTH}

    def authors_model(self, checkout, config, split, options) -> nn.Module:
        outputs = len(split.classes) + options.unlabeled_output
        blocks = stage_blocks(config.model.depth)
        return build_official_cenet(
            checkout, outputs, options.aux_heads, blocks, options.activation
        )
