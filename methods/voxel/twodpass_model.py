"""The LiDAR-only baseline of 2DPASS (Yan et al. 2022; yanx27/2DPASS network/baseline.py,
MIT), the paper's "2DPASS*", written from the facts of the authors' code; the code is the
harness's own.

A point MLP averaged into 0.1 m voxels, then four point-voxel blocks at voxel scales 2, 4,
8, 16 (64 channels throughout). Each block runs two residual submanifold blocks on the
current voxels; a point branch averages the result into voxels of twice the cell, mixes it
back with the finer features, and both branches are averaged into the next scale's voxels,
which the next block convolves. The classifier reads the four blocks' per-point features,
concatenated. Only submanifold convolutions: no strided or transposed ones.

The authors give a block's 1x1 and 3x3 convolutions one indice_key, which spconv 2.3
refuses (the README tested spconv 2.1.16); here each kernel size has its own.

Module names follow the authors' so a state dict matches theirs key for key.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from methods.voxel.scatter import scatter_mean
from methods.voxel.sparse.sites import check_sites

SLOPE = 0.1  # every LeakyReLU of the baseline


@dataclass
class ScaleIndex:
    coords: torch.Tensor  # (V, 4) int32 batch, z, y, x
    point_voxel: torch.Tensor  # (P,) int64


class SparseBasicBlock(nn.Module):
    """A 1x1 projection plus two 3x3x3 submanifold convolutions, summed, LeakyReLU."""

    def __init__(self, sp, cin: int, cout: int, key: str):
        super().__init__()
        self.layers_in = nn.ModuleList([sp.SubMConv3d(cin, cout, 1, bias=False, indice_key=key + "_k1"),
                                        nn.BatchNorm1d(cout)])  # fmt: skip
        self.layers = nn.ModuleList([
            sp.SubMConv3d(cin, cout, 3, padding=1, bias=False, indice_key=key + "_k3"), nn.BatchNorm1d(cout),
            nn.LeakyReLU(SLOPE),
            sp.SubMConv3d(cout, cout, 3, padding=1, bias=False, indice_key=key + "_k3"), nn.BatchNorm1d(cout),
        ])  # fmt: skip

    def forward(self, x):
        project, project_norm = self.layers_in
        conv_a, norm_a, act, conv_b, norm_b = self.layers
        identity = project_norm(project(x).features)
        y = conv_a(x)
        y = conv_b(y.replace_feature(act(norm_a(y.features))))
        return y.replace_feature(F.leaky_relu(norm_b(y.features) + identity, SLOPE))


class PointEncoder(nn.Module):  # the authors' point_encoder
    def __init__(self, channels: int):
        super().__init__()
        half = channels // 2
        self.layer_in = nn.Sequential(nn.Linear(channels, channels), nn.LeakyReLU(SLOPE, True))
        self.PPmodel = nn.Sequential(
            nn.Linear(channels, half), nn.LeakyReLU(SLOPE, True), nn.BatchNorm1d(half),
            nn.Linear(half, half), nn.LeakyReLU(SLOPE, True), nn.BatchNorm1d(half),
            nn.Linear(half, channels), nn.LeakyReLU(SLOPE, True),
        )  # fmt: skip
        self.layer_out = nn.Sequential(
            nn.Linear(2 * channels, channels),
            nn.LeakyReLU(SLOPE, True),
            nn.Linear(channels, channels),
        )

    def forward(self, features, coords, here: ScaleIndex, nxt: ScaleIndex):
        """features (V, C) on `coords` (the voxels of scale `here`) -> (V', C) on `nxt`'s."""
        halved = torch.cat([coords[:, :1], torch.div(coords[:, 1:], 2, rounding_mode="floor")], 1)
        _, coarse = torch.unique(halved, dim=0, return_inverse=True)
        pooled = scatter_mean(features, coarse, int(coarse.max()) + 1)
        mixed = torch.cat([self.layer_in(features), self.PPmodel(pooled)[coarse]], 1)
        return scatter_mean(
            self.layer_out(mixed[here.point_voxel]), nxt.point_voxel, len(nxt.coords)
        )


class SPVBlock(nn.Module):
    def __init__(self, sp, channels: int, key: str):
        super().__init__()
        self.sp = sp
        self.v_enc = nn.Sequential(SparseBasicBlock(sp, channels, channels, key),
                                   SparseBasicBlock(sp, channels, channels, key))  # fmt: skip
        self.p_enc = PointEncoder(channels)

    def forward(self, x, here: ScaleIndex, nxt: ScaleIndex, spatial_shape, batch_size: int):
        """(the sparse tensor on `nxt`'s voxels, per-point features (P, C))."""
        voxel = self.v_enc(x)
        voxel_next = scatter_mean(
            voxel.features[here.point_voxel], nxt.point_voxel, len(nxt.coords)
        )
        point_next = self.p_enc(x.features + voxel.features, here.coords, here, nxt)
        out = self.sp.SparseConvTensor(
            point_next + voxel_next, nxt.coords, spatial_shape, batch_size
        )
        return out, point_next[nxt.point_voxel]


class TwoDPassBaseline(nn.Module):
    """forward(point features (P, 10), scales [ScaleIndex at scale 1, 2, 4, 8, 16], batch
    size) -> (P, classes) point logits."""

    def __init__(self, sp, grid=(1000, 1000, 60), scales=(2, 4, 8, 16), classes: int = 20,
                 point_features: int = 10, channels: int = 64):  # fmt: skip
        super().__init__()
        self.sp = sp
        # the authors' spatial shape of block i: the scale-1 grid divided by scale_i / scale_0, z y x
        self.shapes = [[g // (s // scales[0]) for g in grid][::-1] for s in scales]
        self.voxel_3d_generator = nn.Module()
        self.voxel_3d_generator.PPmodel = nn.Sequential(
            nn.Linear(point_features, channels), nn.ReLU(True), nn.Linear(channels, channels)
        )
        self.spv_enc = nn.ModuleList(SPVBlock(sp, channels, f"spv_{i}") for i in range(len(scales)))
        self.classifier = nn.Sequential(
            nn.Linear(channels * len(scales), 128), nn.ReLU(True), nn.Linear(128, classes)
        )

    def forward(self, point_features, scales: list[ScaleIndex], batch_size: int) -> torch.Tensor:
        fine = scales[0]
        voxel = scatter_mean(
            self.voxel_3d_generator.PPmodel(point_features), fine.point_voxel, len(fine.coords)
        )
        # The sites of every tensor built below, once a batch rather than in every layer.
        for scale, shape in [(fine, self.shapes[0]), *zip(scales[1:], self.shapes)]:
            check_sites(scale.coords, shape, batch_size)
        x = self.sp.SparseConvTensor(voxel, fine.coords, self.shapes[0], batch_size)
        per_point = []
        for block, here, nxt, shape in zip(self.spv_enc, scales[:-1], scales[1:], self.shapes):
            x, points = block(x, here, nxt, shape, batch_size)
            per_point.append(points)
        return self.classifier(torch.cat(per_point, 1))
