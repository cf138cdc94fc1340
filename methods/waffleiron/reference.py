"""The WaffleIron family's backbone written plainly (SPEC section 4; Puy et al., WaffleIron,
ICCV 2023, and 3PNet's gate and layer skip): what the fast model (`segmenter.py` over
`layers.py`) computes, with no folded BatchNorm, no compiled kernel, no hand-written
gradient and no chunking. Tokens are channel-first B x C x N as in the paper's figures;
every BatchNorm is an nn.BatchNorm1d/2d applied to the tensor it normalises; a plane is
a scatter-mean of the points into its cells and a gather back.

Module and parameter names are the fast model's (which are the authors'), so one state
dict loads into both unchanged. tests/test_reference_models.py checks that the fast
model equals this page in float64 (logits, every parameter's gradient, running
estimates), in training and eval mode, on the toy and on a real PandaSet frame.
HARNESS_GENERIC_KERNELS=reference makes the three methods build this model instead.
It keeps every intermediate, the embedding's B x C x K x N hidden map among them (K
times a feature map): it is the page to read and test against, not the one to train
full-size models with.
"""

from __future__ import annotations

import torch
from torch import nn

from methods.waffleiron.layers import DropPath


class Embedding(nn.Module):
    """BN, then a point branch (conv1) and a neighbourhood branch: max over the K
    neighbours j of MLP(f_j - f_i); the two concatenated and mixed (final)."""

    def __init__(self, channels_in: int, channels: int):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels_in)
        self.conv1 = nn.Conv1d(channels_in, channels, 1)
        self.conv2 = nn.Sequential(
            nn.BatchNorm2d(channels_in),
            nn.Conv2d(channels_in, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 1, bias=False),
        )
        self.final = nn.Conv1d(2 * channels, channels, 1)

    def forward(self, features: torch.Tensor, neighbors: torch.Tensor):
        """features B x C_in x N, neighbors B x (K+1) x N (column 0: the point itself)
        -> tokens B x C x N, neighbourhood features B x C x N."""
        x = self.norm(features)
        batch, channels, points = x.shape
        others = neighbors[:, 1:]  # B x K x N
        k = others.shape[1]
        index = others.reshape(batch, 1, k * points).expand(-1, channels, -1)
        around = x.gather(2, index).view(batch, channels, k, points) - x.unsqueeze(2)
        local = self.conv2(around).max(dim=2).values
        return self.final(torch.cat([self.conv1(x), local], dim=1)), local


class Plane:
    """Where each point falls on one plane: the scatter-mean to its cells and back."""

    def __init__(self, cells: torch.Tensor, occupied: torch.Tensor, shape: tuple[int, int]):
        """cells B x N (row-major cell of each point), occupied B x N (0 for padding)."""
        self.cells, self.shape = cells, shape
        # The weights 1 / count in float32, as the authors' code (and the fast model) has them.
        count = torch.zeros(cells.shape[0], shape[0] * shape[1], device=cells.device)
        count.scatter_add_(1, cells, occupied.float())
        weight = occupied.float() / count.gather(1, cells).clamp(min=1.0)
        self.weight = weight.to(occupied.dtype).unsqueeze(1)

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """B x C x N -> B x C x H x W: each cell the mean of its real points (0 if none)."""
        batch, channels, _ = x.shape
        grid = x.new_zeros(batch, channels, self.shape[0] * self.shape[1])
        index = self.cells.unsqueeze(1).expand(-1, channels, -1)
        return grid.scatter_add(2, index, x * self.weight).view(batch, channels, *self.shape)

    def back_project(self, grid: torch.Tensor) -> torch.Tensor:
        """B x C x H x W -> B x C x N: each point reads its cell."""
        index = self.cells.unsqueeze(1).expand(-1, grid.shape[1], -1)
        return grid.flatten(2).gather(2, index)


class SpatialMix(nn.Module):
    """tokens + DropPath(back_project(g(F(project(BN(tokens)) [+ skip])))): F is two
    depthwise 3x3 convolutions with a ReLU between; g is 3PNet's gate
    r * sigmoid(BN(dwconv1x1(r))) (gate=True) or WaffleIron's per-channel scale."""

    def __init__(self, channels: int, drop_path: float, gate: bool):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.ffn = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
        )
        self.gate = gate
        if gate:
            self.att = nn.Sequential(
                nn.Conv1d(channels, channels, 1, bias=False, groups=channels),
                nn.BatchNorm1d(channels),
            )
        else:
            self.scale = nn.Conv1d(channels, channels, 1, bias=False, groups=channels)
        self.drop_path = DropPath(drop_path)

    def forward(self, tokens: torch.Tensor, plane: Plane, skip: torch.Tensor | None):
        """-> the new tokens and the convolved map (before the gate), 3PNet's layer skip."""
        grid = plane.project(self.norm(tokens))
        if skip is not None:
            grid = grid + skip
        mixed = self.ffn(grid)
        flat = mixed.flatten(2)  # B x C x H*W: the gate's BatchNorm runs over every cell
        gated = flat * torch.sigmoid(self.att(flat)) if self.gate else self.scale(flat)
        residual = plane.back_project(gated.view_as(mixed))
        return tokens + self.drop_path(residual), mixed


class ChannelMix(nn.Module):
    """tokens + DropPath(scale(conv(ReLU(conv(BN(tokens))))))."""

    def __init__(self, channels: int, drop_path: float):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.mlp = nn.Sequential(
            nn.Conv1d(channels, channels, 1),
            nn.ReLU(),
            nn.Conv1d(channels, channels, 1),
        )
        self.scale = nn.Conv1d(channels, channels, 1, bias=False, groups=channels)
        self.drop_path = DropPath(drop_path)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens + self.drop_path(self.scale(self.mlp(self.norm(tokens))))


class Backbone(nn.Module):
    """depth layers of (spatial mix on plane layer % planes, channel mix)."""

    def __init__(self, channels, depth, grids, drop_path, gate, layer_skip):
        super().__init__()
        self.grids = [tuple(g) for g in grids]
        self.layer_skip = layer_skip
        self.channel_mix = nn.ModuleList(ChannelMix(channels, drop_path) for _ in range(depth))
        self.spatial_mix = nn.ModuleList(
            SpatialMix(channels, drop_path, gate) for _ in range(depth)
        )

    def forward(self, tokens, cells, occupied):
        planes = [Plane(cells[:, p], occupied, shape) for p, shape in enumerate(self.grids)]
        skips: list[torch.Tensor | None] = [None] * len(planes)
        for layer, (spatial, channel) in enumerate(zip(self.spatial_mix, self.channel_mix)):
            p = layer % len(planes)
            tokens, mixed = spatial(tokens, planes[p], skips[p])
            tokens = channel(tokens)
            if self.layer_skip:
                skips[p] = mixed
        return tokens


class ReferenceSegmenter(nn.Module):
    """`segmenter.Segmenter`'s signature and state dict (less its `checkpointing`, a
    memory setting that changes no number): forward(features B x C_in x N, cells
    B x P x N, occupied B x N, neighbors B x (K+1) x N) -> logits B x classes x N."""

    def __init__(self, input_channels, channels, num_classes, depth, grids, drop_path=0.2,
                 gate=True, layer_skip=True, head_skip=True):  # fmt: skip
        super().__init__()
        self.head_skip = head_skip
        self.embed = Embedding(input_channels, channels)
        self.waffleiron = Backbone(channels, depth, grids, drop_path, gate, layer_skip)
        self.classif = nn.Conv1d(channels, num_classes, 1)

    def forward(self, features, cells, occupied, neighbors) -> torch.Tensor:
        tokens, local = self.embed(features, neighbors)
        tokens = self.waffleiron(tokens, cells, occupied.to(features.dtype))
        return self.classif(tokens + local if self.head_skip else tokens)
