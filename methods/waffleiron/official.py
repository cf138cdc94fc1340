"""The WaffleIron family's official adapters: 3PNet, WaffleIron and WaffleAndRange from the
authors' checkouts (HARNESS_OFFICIAL_3PNET, HARNESS_OFFICIAL_WAFFLEIRON,
HARNESS_OFFICIAL_WAFFLEANDRANGE), declared over the shared loader. The three install as
`waffleiron` or `network` beside generic `datasets` and `utils` packages; their Segmenter
takes the harness's inputs as they are."""

from __future__ import annotations

import torch
from torch import nn

from harness.config import RunConfig
from harness.data.splits import Split
from harness.train.method import CPU, building, input_channels
from methods.shared.official import OfficialAdapter, OfficialCode
from methods.waffleiron.threepnet import ThreePNet
from methods.waffleiron.waffleandrange import WaffleAndRange
from methods.waffleiron.waffleiron import WaffleIron

PACKAGES = ("waffleiron", "network", "utils", "datasets")

REPOSITORIES = {
    "3pnet": OfficialCode("3PNet (SiMoM0/3PNet)", "HARNESS_OFFICIAL_3PNET", "network.segmenter",
                          "network/backbone.py", "self.att", PACKAGES),
    "waffleiron": OfficialCode("WaffleIron (valeoai/WaffleIron)", "HARNESS_OFFICIAL_WAFFLEIRON",
                               "waffleiron.segmenter", "waffleiron/segmenter.py", "class Segmenter",
                               PACKAGES, absent_text="local_features"),
    "waffleandrange": OfficialCode("WaffleAndRange (Bender97/WaffleAndRange)",
                                   "HARNESS_OFFICIAL_WAFFLEANDRANGE", "waffleiron.segmenter",
                                   "waffleiron/segmenter.py", "local_features", PACKAGES),
}  # fmt: skip


class CudaCallsOnInputDevice(nn.Module):
    """Runs a model whose forward calls `.cuda()` (official 3PNet) on the input's device:
    while it runs, `.cuda()` of a tensor stays on the device of the features."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, features, cells, occupied, neighbors):
        device = features.device
        original = torch.Tensor.cuda

        def to_input_device(tensor, *args, **kwargs):
            return tensor.to(device)

        torch.Tensor.cuda = to_input_device
        try:
            return self.model(features, cells, occupied, neighbors)
        finally:
            torch.Tensor.cuda = original


def build_official_model(kind: str, checkout, config: RunConfig, split: Split) -> nn.Module:
    segmenter = REPOSITORIES[kind].import_module(checkout).Segmenter
    m = config.model
    model = segmenter(
        input_channels=input_channels(), feat_channels=m.channels, nb_class=len(split.classes),
        depth=m.depth, grid_shape=[list(m.grids[p]) for p in m.planes], drop_path_prob=m.drop_path,
    )  # fmt: skip
    return CudaCallsOnInputDevice(model) if kind == "3pnet" else model


class SegmenterOfficial(OfficialAdapter):
    """The harness's WaffleIron-family method with the authors' Segmenter of `kind`."""

    kind: str

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        with building(device):
            return build_official_model(self.kind, self.checkout(), config, split)


class WaffleIronOfficial(SegmenterOfficial, WaffleIron):
    name = "waffleiron-official"
    summary = (
        "WaffleIron from the authors' code (HARNESS_OFFICIAL_WAFFLEIRON), harness data/loss/metric"
    )
    kind = "waffleiron"
    official = REPOSITORIES[kind]


class WaffleAndRangeOfficial(SegmenterOfficial, WaffleAndRange):
    name = "waffleandrange-official"
    summary = "WaffleAndRange from the authors' code (HARNESS_OFFICIAL_WAFFLEANDRANGE), harness data/loss/metric"
    kind = "waffleandrange"
    official = REPOSITORIES[kind]


class ThreePNetOfficial(SegmenterOfficial, ThreePNet):
    name = "3pnet-official"
    summary = "3PNet from the authors' code (HARNESS_OFFICIAL_3PNET), harness data/loss/metric"
    kind = "3pnet"
    official = REPOSITORIES[kind]
