"""The CENet network (Cheng et al. 2022): a ResNet-34-style range-image encoder whose four
stages are upsampled to full resolution and fused, with auxiliary heads on stages 2-4.

Stem: three 3x3 conv-BN-activation layers (5 -> width/2 -> width -> width). Stages:
residual blocks of two 3x3 convolutions at `width` channels, strides 1, 2, 2, 2 (a
strided stage's first block has a 1x1 conv + BN shortcut). Fusion: the stem output and
the four stages, bilinearly upsampled (corners aligned), concatenated (5 x width), then
3x3 conv-BN-act to 2 x width and to width, and a 1x1 head. Each auxiliary head is a 1x1
convolution of one upsampled stage. The authors' SemanticKITTI model has width 128,
blocks (3, 4, 6, 3), Hardswish everywhere and 20 outputs: 6,781,968 parameters.

Module names follow the authors' code (conv1, layer1.0.conv1, conv_1, semantic_output,
aux_head1...) so their checkpoints load without renaming. forward returns logits; the
authors' model applies the softmax inside.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from methods.rangeview.conv import conv_bn_act

ACTIVATIONS = {"hardswish": nn.Hardswish, "silu": nn.SiLU, "leaky_relu": nn.LeakyReLU}
RESNET34_BLOCKS = (3, 4, 6, 3)


def stage_blocks(depth: int) -> tuple[int, ...]:
    """Blocks per stage for `depth` blocks in all, in ResNet-34's proportions (16 gives
    (3, 4, 6, 3)); each stage keeps one block at least (largest remainder first)."""
    if depth < len(RESNET34_BLOCKS):
        raise ValueError(
            f"CENet needs at least {len(RESNET34_BLOCKS)} blocks (one a stage), got {depth}"
        )
    total = sum(RESNET34_BLOCKS)
    shares = [depth * b / total for b in RESNET34_BLOCKS]
    blocks = [max(1, int(s)) for s in shares]
    by_remainder = sorted(
        range(len(shares)), key=lambda i: shares[i] - int(shares[i]), reverse=True
    )
    for i in by_remainder[: max(depth - sum(blocks), 0)]:
        blocks[i] += 1
    return tuple(blocks)


class ConvBnAct(nn.Sequential):
    def __init__(self, cin: int, cout: int, activation: str):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.act = ACTIVATIONS[activation]()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return conv_bn_act(x, self.conv, self.bn, self.act)


class ResidualBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, activation: str):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.act = ACTIVATIONS[activation]()
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else conv_bn_act(x, *self.downsample)
        y = conv_bn_act(x, self.conv1, self.bn1, self.act)
        return conv_bn_act(y, self.conv2, self.bn2, self.act, residual=shortcut)


class CENetNetwork(nn.Module):
    """images (B, input_channels, H, W) -> tuple of logits (B, outputs, H, W): the main
    head, then the auxiliary heads (if any)."""

    def __init__(
        self,
        input_channels: int,
        outputs: int,
        width: int = 128,
        blocks: tuple[int, ...] = RESNET34_BLOCKS,
        activation: str = "hardswish",
        aux_heads: bool = True,
    ):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation {activation!r}: known {', '.join(ACTIVATIONS)}")
        self.conv1 = ConvBnAct(input_channels, width // 2, activation)
        self.conv2 = ConvBnAct(width // 2, width, activation)
        self.conv3 = ConvBnAct(width, width, activation)
        for index, count in enumerate(blocks):
            stride = 1 if index == 0 else 2
            layers = [
                ResidualBlock(width, width, stride if b == 0 else 1, activation)
                for b in range(count)
            ]
            self.add_module(f"layer{index + 1}", nn.Sequential(*layers))
        self.stages = len(blocks)
        self.conv_1 = ConvBnAct((self.stages + 1) * width, 2 * width, activation)
        self.conv_2 = ConvBnAct(2 * width, width, activation)
        self.semantic_output = nn.Conv2d(width, outputs, 1)
        self.aux = aux_heads
        if aux_heads:  # on every stage but the first (the authors': three)
            for index in range(1, self.stages):
                self.add_module(f"aux_head{index}", nn.Conv2d(width, outputs, 1))

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if not self.training:
            # oneDNN's convolutions read and write channels-last maps without reordering
            # them to their blocked layout and back: 3.2 -> 2.2 s a 64 x 2048 image on 2
            # cores. Not in training: torch's BatchNorm sums a channels-last map's
            # statistics in per-thread parts, so they would depend on the thread count.
            images = images.contiguous(memory_format=torch.channels_last)
        x = self.conv3(self.conv2(self.conv1(images)))
        size = x.shape[2:]
        features = [x]
        for index in range(self.stages):
            x = getattr(self, f"layer{index + 1}")(x)
            same = x.shape[2:] == size
            features.append(
                x if same else F.interpolate(x, size=size, mode="bilinear", align_corners=True)
            )
        fused = self.conv_2(self.conv_1(torch.cat(features, dim=1)))
        heads = [self.semantic_output(fused)]
        if self.aux:
            heads += [getattr(self, f"aux_head{i}")(features[i + 1]) for i in range(1, self.stages)]
        return tuple(h.contiguous() for h in heads)
