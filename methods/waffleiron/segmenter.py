"""The network all three methods share; their differences are configuration switches.

3PNet:          gate on, layer skip on, head on tokens + neighbour features, five planes.
WaffleIron:     gate off (scale), no skip, head on tokens, planes xy, xz, yz.
WaffleAndRange: gate off (scale), no skip, head on tokens + neighbour features, xy, xz, yz, range.

Module names follow the official code (embed, waffleiron.channel_mix.i,
waffleiron.spatial_mix.i, classif) so official checkpoints load without renaming.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from methods.shared.linear import linear
from methods.waffleiron.layers import ChannelMix, Embedding, SpatialMix, plane_index


def checkpointed(module: nn.Module, function, *args):
    """function(*args) with activation checkpointing: its activations are recomputed in
    backward instead of stored. The recomputation must not count a batch twice in the
    BatchNorm running estimates of `module`, so they are put back after it."""
    calls = 0

    def run(*inputs):
        nonlocal calls
        calls += 1
        if calls == 1:
            return function(*inputs)
        buffers = [
            b
            for m in module.modules()
            if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats
            for b in (m.running_mean, m.running_var, m.num_batches_tracked)
        ]
        saved = [b.clone() for b in buffers]
        try:  # the recomputation may be stopped early, once it has what backward needs
            return function(*inputs)
        finally:
            for buffer, value in zip(buffers, saved):
                buffer.copy_(value)

    return checkpoint(run, *args, use_reentrant=False, preserve_rng_state=True)


class Backbone(nn.Module):
    def __init__(self, channels, depth, grids, drop_path, gate, layer_skip, checkpointing=False):
        super().__init__()
        self.grids = [tuple(g) for g in grids]
        self.layer_skip = layer_skip
        self.checkpointing = checkpointing
        self.channel_mix = nn.ModuleList(ChannelMix(channels, drop_path) for _ in range(depth))
        self.spatial_mix = nn.ModuleList(
            SpatialMix(channels, drop_path, gate) for _ in range(depth)
        )

    def forward(
        self, tokens: torch.Tensor, cells: torch.Tensor, occupied: torch.Tensor
    ) -> torch.Tensor:
        """Point-major tokens B x N x C in and out."""
        planes = [plane_index(cells[:, p], occupied, shape) for p, shape in enumerate(self.grids)]
        skips: list[torch.Tensor | None] = [None] * len(planes)
        for layer, (spatial, channel) in enumerate(zip(self.spatial_mix, self.channel_mix)):
            p = layer % len(planes)

            def block(tokens, skip, spatial=spatial, channel=channel, plane=planes[p]):
                tokens, mixed = spatial(tokens, plane, skip)
                return channel(tokens), mixed

            if self.checkpointing and self.training and torch.is_grad_enabled():
                pair = nn.ModuleList([spatial, channel])
                tokens, mixed = checkpointed(pair, block, tokens, skips[p])
            else:
                tokens, mixed = block(tokens, skips[p])
            if self.layer_skip:
                skips[p] = mixed
        return tokens


class Segmenter(nn.Module):
    """forward(features B x 5 x N, cells B x P x N, occupied B x N, neighbors B x (K+1) x N)
    -> logits B x classes x N, the official models' signature. `checkpointing` recomputes
    each layer in backward instead of storing its activations (training only): less memory
    for about one more forward pass of the layers. The embedding is not recomputed: it
    keeps only its neighbour differences and arg-max, and recomputing it took a
    WaffleAndRange step (real frame, L = 10, C = 64) 1.35x the time without checkpointing,
    where the layers alone take 1.08x."""

    def __init__(
        self,
        input_channels: int,
        channels: int,
        num_classes: int,
        depth: int,
        grids: list[tuple[int, int]],
        drop_path: float = 0.2,
        gate: bool = True,
        layer_skip: bool = True,
        head_skip: bool = True,
        checkpointing: bool = False,
    ):
        super().__init__()
        self.head_skip = head_skip
        self.embed = Embedding(input_channels, channels)
        self.waffleiron = Backbone(
            channels, depth, grids, drop_path, gate, layer_skip, checkpointing
        )
        self.classif = nn.Conv1d(channels, num_classes, 1)

    def forward(self, features, cells, occupied, neighbors) -> torch.Tensor:
        tokens, local = self.embed(features, neighbors)
        tokens = self.waffleiron(tokens, cells, occupied)
        head = tokens + local if self.head_skip else tokens
        # Point-major logits, transposed once (C_out is small); a channel-first product would
        # hand the backbone a transposed (strided) gradient.
        logits = linear(head.reshape(-1, head.shape[-1]), self.classif.weight.flatten(1),
                        self.classif.bias)  # fmt: skip
        return logits.view(*head.shape[:2], -1).transpose(1, 2).contiguous()


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
