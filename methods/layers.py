"""Building blocks shared by 3PNet, WaffleIron and WaffleAndRange (SPEC section 4).

Tensors are channel-first, as in the official models: tokens B x C x N. Parameter
names and shapes follow the official modules so their checkpoints load unchanged.
Nothing here moves a tensor to a device: everything follows its input.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch of a sample with probability p."""

    def __init__(self, p: float):
        super().__init__()
        self.p = p

    def extra_repr(self) -> str:
        return f"p={self.p}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        mask = (
            torch.rand((x.shape[0],) + (1,) * (x.ndim - 1), device=x.device, dtype=x.dtype) < keep
        )
        return x * mask / keep


class Embedding(nn.Module):
    """Point branch + neighbourhood branch (max over K neighbours of f_j - f_i), merged."""

    def __init__(self, channels_in: int, channels: int):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels_in)
        self.conv1 = nn.Conv1d(channels_in, channels, 1)
        self.conv2 = nn.Sequential(
            nn.BatchNorm2d(channels_in),
            nn.Conv2d(channels_in, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 1, bias=False),
        )
        self.final = nn.Conv1d(2 * channels, channels, 1)

    def forward(
        self, features: torch.Tensor, neighbors: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """features B x C_in x N, neighbors B x (K+1) x N -> (tokens, neighbour features), B x C x N."""
        x = self.norm(features)
        batch, channels, points = x.shape
        others = neighbors[:, 1:]  # column 0 is the point itself
        k = others.shape[1]
        index = others.reshape(batch, 1, k * points).expand(-1, channels, -1)
        around = torch.gather(x, 2, index).reshape(batch, channels, k, points) - x.unsqueeze(2)
        local = self.conv2(around).amax(dim=2)
        return self.final(torch.cat([self.conv1(x), local], dim=1)), local


class ChannelMix(nn.Module):
    """tokens + DropPath(scale(MLP(BN(tokens))))."""

    def __init__(self, channels: int, drop_path: float):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.mlp = nn.Sequential(
            nn.Conv1d(channels, channels, 1),
            nn.ReLU(inplace=True),
            nn.Conv1d(channels, channels, 1),
        )
        self.scale = nn.Conv1d(channels, channels, 1, bias=False, groups=channels)
        self.drop_path = DropPath(drop_path)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens + self.drop_path(self.scale(self.mlp(self.norm(tokens))))


@dataclass
class PlaneIndex:
    """Where each point falls on one plane, and its weight in its cell's mean."""

    cells: torch.Tensor  # (B, N) int64 flat cell index
    weight: torch.Tensor  # (B, N) float32: 1 / points in the cell, 0 for padding
    occupied: torch.Tensor  # (B, N) float32
    shape: tuple[int, int]


def plane_index(cells: torch.Tensor, occupied: torch.Tensor, shape: tuple[int, int]) -> PlaneIndex:
    count = torch.zeros(
        cells.shape[0], shape[0] * shape[1], device=cells.device, dtype=torch.float32
    )
    count.scatter_add_(1, cells, occupied.float())
    weight = occupied.float() / count.gather(1, cells).clamp(min=1.0)
    return PlaneIndex(cells, weight, occupied.float(), shape)


def project(tokens: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """Mean of the tokens of each cell: B x C x N -> B x C x H x W, summed in fp32 at least."""
    batch, channels, _ = tokens.shape
    height, width = plane.shape
    dtype = torch.promote_types(tokens.dtype, torch.float32)
    with torch.autocast(device_type=tokens.device.type, enabled=False):
        values = tokens.to(dtype) * plane.weight.unsqueeze(1).to(dtype)
        index = plane.cells.unsqueeze(1).expand(-1, channels, -1)
        grid = torch.zeros(batch, channels, height * width, device=tokens.device, dtype=dtype)
        grid.scatter_add_(2, index, values)
    return grid.reshape(batch, channels, height, width)


def back_project(grid: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """Copy each cell's value to its points: B x C x HW -> B x C x N. Padding reads cell 0;
    it never reaches a real point (its projection weight is 0), so no mask pass is spent."""
    index = plane.cells.unsqueeze(1).expand(-1, grid.shape[1], -1)
    return torch.gather(grid, 2, index)


class SpatialMix(nn.Module):
    """Project to a plane, two depthwise 3x3 convolutions, gate or scale, copy back.

    gate=True is 3PNet's swish gate g = r * sigmoid(BN(dwconv1x1(r))) on the 2D map
    (parameters `att.0`, `att.1`); gate=False is WaffleIron's per-channel scale
    (parameter `scale`). `skip` (3PNet's layer skip) is added to the projected map.
    """

    def __init__(self, channels: int, drop_path: float, gate: bool):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.ffn = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
            nn.ReLU(inplace=True),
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

    def forward(
        self, tokens: torch.Tensor, plane: PlaneIndex, skip: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns the new tokens and the convolved map (before the gate) for the layer skip."""
        grid = project(self.norm(tokens), plane)
        if skip is not None:
            grid = grid + skip
        mixed = self.ffn(grid)
        flat = mixed.flatten(2)
        # Gate or scale on the map, before copying back: a plane has fewer cells than points.
        gated = flat * torch.sigmoid(self.att(flat)) if self.gate else self.scale(flat)
        residual = back_project(gated, plane)
        return tokens + self.drop_path(residual), mixed
