"""Building blocks shared by 3PNet, WaffleIron and WaffleAndRange (SPEC section 4).

Tensors are channel-first, as in the official models: tokens B x C x N. Parameter
names and shapes follow the official modules so their checkpoints load unchanged.
Nothing here moves a tensor to a device: everything follows its input.

Speed (measured with benchmarks/bench_models.py): the modules keep the official
parameters but do not all run them as convolutions. 1x1 convolutions are matrix
products and depthwise 1x1 convolutions are per-channel products (on CPU both are
several times faster than the convolution kernels, backward most of all); a per-channel
scale that follows a 1x1 convolution is folded into its weights. The neighbourhood
branch of the embedding, K times larger than everything else, runs point-major
(rows of C channels) with its second BatchNorm written out, so that its largest
tensors are stored once instead of three times.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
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
        # Point-major rows (B*N, C_in); neighbour j of point i of sample b is row b*N + j.
        rows = x.transpose(1, 2).reshape(batch * points, channels)
        offset = torch.arange(batch, device=x.device).view(batch, 1, 1) * points
        others = (neighbors[:, 1:] + offset).transpose(1, 2).reshape(-1)  # column 0: the point
        local = neighbourhood_max(rows, others, neighbors.shape[1] - 1, self.conv2)
        local = local.view(batch, points, -1).transpose(1, 2).contiguous()
        return pointwise(self.final, torch.cat([pointwise(self.conv1, x), local], dim=1)), local


def pointwise(conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
    """A 1x1 Conv1d on B x C x N as one batched matrix product."""
    weight = conv.weight.squeeze(-1).expand(x.shape[0], -1, -1)
    if conv.bias is None:
        return torch.bmm(weight, x)
    return torch.baddbmm(conv.bias.view(1, -1, 1), weight, x)


def normalising_statistics(
    norm: nn.modules.batchnorm._BatchNorm, mean, var, count: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean and variance `norm` normalises with, given callables for the batch mean and
    biased variance over `count` values: the running estimates in eval, else the batch's;
    in training the running estimates are updated as BatchNorm does (unbiased variance,
    momentum or cumulative average)."""
    if not norm.training and norm.track_running_stats:
        return norm.running_mean, norm.running_var
    mean, var = mean(), var()
    if norm.training and norm.track_running_stats:
        norm.num_batches_tracked.add_(1)
        momentum = norm.momentum
        if momentum is None:
            momentum = 1.0 / float(norm.num_batches_tracked)
        with torch.no_grad():
            norm.running_mean.lerp_(mean.detach(), momentum)
            norm.running_var.lerp_(var.detach() * (count / max(count - 1, 1)), momentum)
    return mean, var


def neighbourhood_max(
    rows: torch.Tensor, others: torch.Tensor, k: int, mlp: nn.Sequential
) -> torch.Tensor:
    """max over the K neighbours j of mlp(f_j - f_i), point-major: rows (M, C_in),
    others (M*K,) neighbour rows -> (M, C). `mlp` is the official BN2d, Conv2d 1x1,
    BN2d, ReLU, Conv2d 1x1 stack.

    BN, 1x1 conv, BN is one affine map of the differences d, so it runs as one product
    fused with the ReLU; the batch statistics of both BatchNorms follow in closed form
    from the C_in x C_in moments of d (the hidden layer's variance is diag(A cov(d) A^T)),
    so no pass over the M*K x C hidden rows is spent on them and autograd stores only
    the post-ReLU rows. `max` with indices sends each gradient to one arg-max (ties have
    equal inputs, so the weight gradients equal those of the official even split)."""
    norm_in, conv_in, norm_mid, _, conv_out = mlp
    points, channels = rows.shape
    count = points * k
    d = (rows.index_select(0, others).view(points, k, channels) - rows.unsqueeze(1)).view(
        count, channels
    )
    moments = {}

    def mean_d():
        if not moments:
            moments["mean"] = d.sum(dim=0) / count
            moments["cov"] = d.T @ d / count - torch.outer(moments["mean"], moments["mean"])
        return moments["mean"]

    def cov_d():
        mean_d()
        return moments["cov"]

    mean_in, var_in = normalising_statistics(norm_in, mean_d, lambda: cov_d().diagonal(), count)
    scale_in = norm_in.weight * torch.rsqrt(var_in + norm_in.eps)
    weight = conv_in.weight.flatten(1)  # C x C_in
    mapped = weight * scale_in  # the pre-norm hidden rows are d @ mapped.T + offset
    offset = weight @ (norm_in.bias - mean_in * scale_in)
    mean_mid, var_mid = normalising_statistics(
        norm_mid,
        lambda: mapped @ mean_d() + offset,
        lambda: ((mapped @ cov_d()) * mapped).sum(dim=1),
        count,
    )
    scale_mid = norm_mid.weight * torch.rsqrt(var_mid + norm_mid.eps)
    bias = (offset - mean_mid) * scale_mid + norm_mid.bias
    hidden = torch.addmm(bias, d, (mapped * scale_mid.unsqueeze(1)).T).relu_()
    out = F.linear(hidden, conv_out.weight.flatten(1))
    return out.view(points, k, -1).max(dim=1).values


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
        first, _, second = self.mlp
        hidden = pointwise(first, self.norm(tokens)).relu_()
        # scale(conv(h)) = (s * W) h + s * b: one product instead of a product and a pass.
        scale = self.scale.weight.view(-1, 1)
        weight = (second.weight.squeeze(-1) * scale).expand(hidden.shape[0], -1, -1)
        mixed = torch.baddbmm((second.bias.view(-1, 1) * scale).unsqueeze(0), weight, hidden)
        return tokens + self.drop_path(mixed)


@dataclass
class PlaneIndex:
    """Where each point falls on one plane, and its weight in its cell's mean."""

    cells: torch.Tensor  # (B, N) int64 flat cell index
    weight: torch.Tensor  # (B, N) float32: 1 / points in the cell, 0 for padding
    occupied: torch.Tensor  # (B, N) float32
    shape: tuple[int, int]
    rows: torch.Tensor  # (B * N,) int64: the cell's row b * H * W + cell in point-major maps


def plane_index(cells: torch.Tensor, occupied: torch.Tensor, shape: tuple[int, int]) -> PlaneIndex:
    count = torch.zeros(
        cells.shape[0], shape[0] * shape[1], device=cells.device, dtype=torch.float32
    )
    count.scatter_add_(1, cells, occupied.float())
    weight = occupied.float() / count.gather(1, cells).clamp(min=1.0)
    offset = torch.arange(cells.shape[0], device=cells.device).unsqueeze(1) * count.shape[1]
    return PlaneIndex(cells, weight, occupied.float(), shape, (cells + offset).reshape(-1))


def project(tokens: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """Mean of the tokens of each cell: B x C x N -> B x C x H x W, summed in fp32 at least.

    Point-major: the weighted tokens are rows added into the rows of their cells, so the
    map comes out in channels-last memory (what the depthwise convolutions run fastest on)
    and the backward is one row gather."""
    batch, channels, points = tokens.shape
    height, width = plane.shape
    dtype = torch.promote_types(tokens.dtype, torch.float32)
    with torch.autocast(device_type=tokens.device.type, enabled=False):
        values = tokens.to(dtype).transpose(1, 2) * plane.weight.unsqueeze(2).to(dtype)
        grid = torch.zeros(batch * height * width, channels, device=tokens.device, dtype=dtype)
        grid = grid.index_add(0, plane.rows, values.reshape(batch * points, channels))
    return grid.view(batch, height, width, channels).permute(0, 3, 1, 2)


def back_project(grid: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """Copy each cell's value to its points: B x C x HW -> B x C x N, as one row gather
    (free of copies when the map is channels-last). Padding reads its sample's cell 0;
    it never reaches a real point (its projection weight is 0), so no mask pass is spent."""
    batch, channels, cells = grid.shape
    rows = grid.transpose(1, 2).reshape(batch * cells, channels).index_select(0, plane.rows)
    return rows.view(batch, -1, channels).transpose(1, 2)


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
        batch, channels = mixed.shape[:2]
        # Gate or scale on the map, before copying back: a plane has fewer cells than points.
        flat = mixed.flatten(2)  # B x C x HW, a view of the channels-last map
        if self.gate:
            # BatchNorm forward and backward on channel-first memory: torch's channels-last
            # kernels sum squares, which loses digits on maps of mostly empty cells.
            flat = flat.contiguous()
            gated = flat * torch.sigmoid(self.att[1](flat * self.att[0].weight.view(1, -1, 1)))
        else:
            gated = flat * self.scale.weight.view(1, -1, 1)
        residual = back_project(gated, plane)
        return tokens + self.drop_path(residual), mixed
