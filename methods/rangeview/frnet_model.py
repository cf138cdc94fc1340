"""FRNet (Xu et al. 2023, "FRNet: Frustum-Range Networks for Scalable LiDAR Segmentation").

Every point belongs to one frustum: the pixel of a range image it projects to. A point
encoder (per-point MLPs, max-pooled per frustum) makes the image; a ResNet backbone runs
on it, and after the stem and after each stage the image and the points exchange
features: pixel -> point (each point reads its frustum's pixel), point MLP, point ->
frustum (max over the frustum's points), fused with the image and gated by a residual
attention. The decode head predicts per point (every point, also those sharing a
pixel) from the fused image feature of its frustum plus the point features of every
level; auxiliary heads predict per pixel from the fused image and three stage outputs.

Widths and depth follow the authors' SemanticKITTI configuration at model.channels = 128
and model.depth = 34; every width below is a multiple of `channels` so the toy and CPU
recipes shrink the same network. Submodule names are those of the authors' model, so
their weights load without renaming (tests/test_frnet.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from methods.rangeview.conv import conv_bn_act, conv_of_parts
from methods.rangeview.frustum_ops import gather_rows, segment_max
from methods.shared.linear import linear

STAGE_BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}
STAGE_STRIDES = (1, 2, 2, 2)
AUX_LEVELS = (0, 2, 3, 4)  # which backbone outputs the auxiliary heads read (fused, stages 2-4)
POINT_IN = 4  # x, y, z, intensity


@dataclass(frozen=True)
class Frusta:
    """Which frustum each point falls in, at one image stride.

    index (P,): the frustum of each point; cells (F, 3): batch, row, column of each
    frustum, in the order of `index`."""

    index: torch.Tensor
    cells: torch.Tensor


def group_frusta(coors: torch.Tensor, stride: int, shape: tuple[int, int]) -> Frusta:
    """coors (P, 3) batch, row, column at stride 1 -> the frusta of the image at `stride`."""
    rows, cols = shape[0] // stride, shape[1] // stride
    key = (coors[:, 0] * rows + coors[:, 1] // stride) * cols + coors[:, 2] // stride
    unique, index = torch.unique(key, return_inverse=True)
    cells = torch.stack([unique // (rows * cols), unique // cols % rows, unique % cols], dim=1)
    return Frusta(index, cells)


def pool_max(features: torch.Tensor, frusta: Frusta) -> torch.Tensor:
    return segment_max(features, frusta.index, len(frusta.cells))


def pool_mean(features: torch.Tensor, frusta: Frusta) -> torch.Tensor:
    out = features.new_zeros(len(frusta.cells), features.shape[1])
    where = frusta.index[:, None].expand_as(features)
    return out.scatter_reduce(0, where, features, "mean", include_self=False)


def to_image(
    values: torch.Tensor, cells: torch.Tensor, batch: int, shape: tuple[int, int]
) -> torch.Tensor:
    """Frustum features (F, C) -> image (B, C, H, W), zero where no point falls."""
    image = values.new_zeros(batch, shape[0], shape[1], values.shape[1])
    image[cells[:, 0], cells[:, 1], cells[:, 2]] = values
    return image.permute(0, 3, 1, 2)


def at_points(image: torch.Tensor, coors: torch.Tensor, stride: int) -> torch.Tensor:
    """Image (B, C, H, W) at `stride` -> the (P, C) feature of each point's pixel. The
    images are channels-last (to_image makes them so, the convolutions keep it), so the
    pixel table is a view."""
    b, c, h, w = image.shape
    pixel = (coors[:, 0] * h + coors[:, 1] // stride) * w + coors[:, 2] // stride
    return gather_rows(image.permute(0, 2, 3, 1).reshape(b * h * w, c), pixel)


def norm(channels: int, eps: float, momentum: float) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(channels, eps=eps, momentum=momentum)


class PointNorm(nn.BatchNorm1d):
    """BatchNorm over (P, C) point features."""


class PointLinear(nn.Linear):
    """nn.Linear through methods/shared/linear.py: oneDNN's product on a CPU (MKL's took about
    1.5 times as long on the project's AMD machine for these (10^5, 256) x (256, 128) rows)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)

    def of_parts(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """forward(torch.cat(parts, dim=1)) as a sum of one product per part with its
        columns of the weight: the concatenation's copy (up to 10^5 x 640 values) and the
        copies of its gradient's slices in backward are not made."""
        weights = self.weight.split([p.shape[1] for p in parts], dim=1)
        out = linear(parts[0], weights[0], self.bias)
        for part, weight in zip(parts[1:], weights[1:]):
            out = out.add_(linear(part, weight))  # no backward reads a product's output
        return out


class PointLayer(nn.Sequential):
    """Linear (no bias), BatchNorm, ReLU over point rows, named 0, 1, 2 as the authors'."""

    def of_parts(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """forward(torch.cat(parts, dim=1)) without making the concatenation."""
        product, norm, relu = self
        return relu(norm(product.of_parts(parts)))


def point_layer(cin: int, cout: int, eps: float, momentum: float) -> PointLayer:
    return PointLayer(PointLinear(cin, cout, bias=False), PointNorm(cout, eps=eps, momentum=momentum),
                      nn.ReLU(inplace=True))  # fmt: skip


def conv_bn_acts(
    cin: int, cout: int, eps: float, momentum: float, act: type = nn.Hardswish
) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), norm(cout, eps, momentum), act()]


class ConvBnActs(nn.Sequential):
    """(conv 3x3, BN, activation) triples of conv_bn_acts, in sequence, named 0, 1, 2, ...
    as the authors' layers."""

    def forward(self, x):
        return self.of_parts([x])

    def of_parts(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """The layers on torch.cat(parts, dim=1), without making the concatenation."""
        layers = list(self)
        conv, bn, act = layers[:3]
        x = (
            conv_bn_act(parts[0], conv, bn, act)
            if len(parts) == 1
            else act(bn(conv_of_parts(parts, conv)))
        )
        for i in range(3, len(layers), 3):
            x = conv_bn_act(x, *layers[i : i + 3])
        return x


class ConvBnAct(nn.Module):
    """conv 3x3 -> BN -> h-swish, named as the authors' fuse layers (conv, bn, activate)."""

    def __init__(self, cin: int, cout: int, eps: float, momentum: float):
        super().__init__()
        self.conv, self.bn, self.activate = conv_bn_acts(cin, cout, eps, momentum)

    def forward(self, x):
        return conv_bn_act(x, self.conv, self.bn, self.activate)

    def of_parts(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """forward(torch.cat(parts, dim=1)) without making the concatenation."""
        return self.activate(self.bn(conv_of_parts(parts, self.conv)))


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, eps: float, momentum: float):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = norm(cout, eps, momentum)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = norm(cout, eps, momentum)
        self.relu = nn.Hardswish()
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False),
                                            norm(cout, eps, momentum))  # fmt: skip

    def forward(self, x):
        shortcut = x if self.downsample is None else conv_bn_act(x, *self.downsample)
        out = conv_bn_act(x, self.conv1, self.bn1, self.relu)
        return conv_bn_act(out, self.conv2, self.bn2, self.relu, residual=shortcut)


class FrustumEncoder(nn.Module):
    """Point features (x, y, z, i, |p|, p - frustum mean) -> per-point MLP outputs and the
    frustum image features (max over each frustum, compressed)."""

    def __init__(self, widths: tuple[int, ...], compression: int, eps: float, momentum: float):
        super().__init__()
        cin = POINT_IN + 1 + 3
        self.pre_norm = PointNorm(cin, eps=eps, momentum=momentum)
        sizes = (cin, *widths)
        layers: list[nn.Module] = [
            point_layer(a, b, eps, momentum) for a, b in zip(sizes[:-2], sizes[1:-1])
        ]
        self.ffe_layers = nn.ModuleList([*layers, PointLinear(sizes[-2], sizes[-1])])
        self.compression_layers = nn.Sequential(
            PointLinear(widths[-1], compression), nn.ReLU(inplace=True)
        )

    def forward(
        self, points: torch.Tensor, frusta: Frusta
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        centred = points[:, :3] - pool_mean(points, frusta)[frusta.index, :3]
        x = self.pre_norm(
            torch.cat([points, points[:, :3].norm(dim=1, keepdim=True), centred], dim=1)
        )
        levels = []
        for layer in self.ffe_layers:
            x = layer(x)
            levels.append(x)
        return levels, self.compression_layers(pool_max(x, frusta))


class Backbone(nn.Module):
    def __init__(
        self, channels: int, depth: int, point_in: int, image_in: int, eps: float, momentum: float
    ):
        super().__init__()
        if depth not in STAGE_BLOCKS:
            raise ValueError(
                f"model.depth: FRNet's backbone is a ResNet of depth 18 or 34, got {depth}"
            )
        c = channels
        self.stem = ConvBnActs(*conv_bn_acts(image_in, c // 2, eps, momentum),
                               *conv_bn_acts(c // 2, c, eps, momentum), *conv_bn_acts(c, c, eps, momentum))  # fmt: skip
        self.point_stem = point_layer(c + point_in, c, eps, momentum)
        self.fusion_stem = ConvBnActs(*conv_bn_acts(2 * c, c, eps, momentum))
        for i, (blocks, stride) in enumerate(zip(STAGE_BLOCKS[depth], STAGE_STRIDES)):
            self.add_module(f"layer{i + 1}", nn.Sequential(
                BasicBlock(c, c, stride, eps, momentum),
                *(BasicBlock(c, c, 1, eps, momentum) for _ in range(blocks - 1))))  # fmt: skip
        self.point_fusion_layers = nn.ModuleList(
            point_layer(2 * c, c, eps, momentum) for _ in STAGE_STRIDES
        )
        self.pixel_fusion_layers = nn.ModuleList(ConvBnActs(*conv_bn_acts(2 * c, c, eps, momentum))
                                                 for _ in STAGE_STRIDES)  # fmt: skip
        self.attention_layers = nn.ModuleList(
            ConvBnActs(
                *conv_bn_acts(c, c, eps, momentum), *conv_bn_acts(c, c, eps, momentum, nn.Sigmoid)
            )
            for _ in STAGE_STRIDES
        )
        levels = 1 + len(STAGE_STRIDES)
        self.fuse_layer1 = ConvBnAct(levels * c, 2 * c, eps, momentum)
        self.point_fuse_layer1 = point_layer(levels * c, 2 * c, eps, momentum)
        self.fuse_layer2 = ConvBnAct(2 * c, c, eps, momentum)
        self.point_fuse_layer2 = point_layer(2 * c, c, eps, momentum)

    def exchange(self, image, points, coors, frusta, stride, point_mlp, pixel_mlp, batch):
        """Pixel -> point (concatenated, MLP), then point -> frustum (max) fused with the image."""
        points = point_mlp.of_parts([at_points(image, coors, stride), points])
        shape = image.shape[2:]
        pooled = to_image(pool_max(points, frusta), frusta.cells, batch, shape)
        return points, pixel_mlp.of_parts([pooled, image])

    def forward(self, image, point_feats, coors, frusta_by_stride, batch):
        x = self.stem(image)
        points, x = self.exchange(x, point_feats, coors, frusta_by_stride[1], 1,
                                  self.point_stem, self.fusion_stem, batch)  # fmt: skip
        images, point_levels = [x], [points]
        stride = 1
        for i, step in enumerate(STAGE_STRIDES):
            stride *= step
            x = getattr(self, f"layer{i + 1}")(x)
            points, fused = self.exchange(x, points, coors, frusta_by_stride[stride], stride,
                                          self.point_fusion_layers[i], self.pixel_fusion_layers[i], batch)  # fmt: skip
            x = fused * self.attention_layers[i](fused) + x
            images.append(x)
            point_levels.append(points)
        full = images[0].shape[2:]
        images = [images[0]] + [F.interpolate(i, size=full, mode="bilinear", align_corners=True)
                                if i.shape[2:] != full else i for i in images[1:]]  # fmt: skip
        fused_image = self.fuse_layer2(self.fuse_layer1.of_parts(images))
        fused_points = self.point_fuse_layer2(self.point_fuse_layer1.of_parts(point_levels))
        return [fused_image, *images[1:]], fused_points


class PointHead(nn.Module):
    """Per point: the fused image feature of its pixel through MLPs, each output plus the
    point features of one level (backbone, then the encoder's from deep to shallow)."""

    def __init__(self, widths: tuple[int, ...], num_classes: int, eps: float, momentum: float):
        super().__init__()
        sizes = (widths[0], *widths)
        self.mlps = nn.ModuleList(
            point_layer(a, b, eps, momentum) for a, b in zip(sizes[:-1], sizes[1:])
        )
        self.conv_seg = PointLinear(widths[-1], num_classes)

    def forward(self, fused_image, coors, fused_points, encoder_levels):
        x = at_points(fused_image, coors, 1)
        skips = [fused_points, *reversed(encoder_levels[:-1])]
        for mlp, skip in zip(self.mlps, skips):
            x = mlp(x) + skip
        return self.conv_seg(x)


class FrustumHead(nn.Module):
    def __init__(self, channels: int, num_classes: int):
        super().__init__()
        self.conv_seg = nn.Conv2d(channels, num_classes, 1)

    def forward(self, image):
        return self.conv_seg(image)


@dataclass
class FRNetOutput:
    point_logits: torch.Tensor  # (P, classes + 1), every point of the batch in order
    frustum_logits: list[torch.Tensor]  # per auxiliary head: (B, classes + 1, H, W)


class FrustumRangeNet(nn.Module):
    """forward(points (P, 4) x y z intensity, coors (P, 3) batch row column, batch size)
    -> FRNetOutput. The output has one channel more than the harness's classes: the
    authors train with an "unlabelled" class of its own (ignored by CE and Lovász, a class
    of the boundary loss and of the frustum label vote), and so does this model."""

    def __init__(self, num_outputs: int, channels: int = 128, depth: int = 34, image_shape=(64, 512),
                 compression: int = 16, bn_eps: float = 1e-3, bn_momentum: float = 0.01):  # fmt: skip
        super().__init__()
        c, e, m = channels, bn_eps, bn_momentum
        self.image_shape = tuple(image_shape)
        encoder_widths = (c // 2, c, 2 * c, 2 * c)
        self.voxel_encoder = FrustumEncoder(encoder_widths, compression, e, m)
        self.backbone = Backbone(c, depth, encoder_widths[-1], compression, e, m)
        self.decode_head = PointHead((c, *reversed(encoder_widths[:-1])), num_outputs, e, m)
        self.auxiliary_head = nn.ModuleList(FrustumHead(c, num_outputs) for _ in AUX_LEVELS)

    def forward(self, points: torch.Tensor, coors: torch.Tensor, batch: int) -> FRNetOutput:
        strides = (1, 2, 4, 8)
        frusta = {s: group_frusta(coors, s, self.image_shape) for s in strides}
        levels, frustum_feats = self.voxel_encoder(points, frusta[1])
        image = to_image(frustum_feats, frusta[1].cells, batch, self.image_shape)
        images, fused_points = self.backbone(image, levels[-1], coors, frusta, batch)
        point_logits = self.decode_head(images[0], coors, fused_points, levels)
        frustum_logits = [
            head(images[level]) for head, level in zip(self.auxiliary_head, AUX_LEVELS)
        ]
        return FRNetOutput(point_logits, frustum_logits)
