"""Cylinder3D (Zhu et al. 2021) at the authors' SemanticKITTI configuration, written from
the paper and the facts of xinge008/Cylinder3D (Apache-2.0); the code is the harness's own.

The network: a point MLP max-pooled per cylindrical voxel (9 -> 64 -> 128 -> 256 -> 256,
compressed to 16), then an asymmetric sparse U-Net (a context block of 1x3x3 and 3x1x3
kernels, four down blocks, four up blocks of init_size 32 channels doubling to 512, a
dimension-decomposed reconstruction block whose sigmoid gates multiply the features) and a
3x3x3 classifier over the concatenated reconstruction and decoder features. Activations
precede their BatchNorm, as in the authors' code. Module names follow the authors' so a
state dict matches theirs key for key (their spconv 1.x kernels are stored as
k0, k1, k2, in, out; spconv 2's, used here, as out, k0, k1, k2, in).

The authors' code gives convolutions of different kernel shapes one indice_key; spconv 1.x
then reused the first one's kernel offsets (xinge008/Cylinder3D#102: a 3x1x3 layer ran the
1x3x3 offsets with its own 9 weights, a 3x3x3 layer used 9 of its 27), and spconv 2 refuses
it. `indice_keys` picks the function (methods/voxel/keys.py): "shared", spconv 1.x's, which
the published checkpoints were trained under (the default), or "per-shape", each kernel
its own map, as in every spconv 2 port.

`sp` is a sparse backend namespace (methods.voxel.sparse.sparse_modules) with spconv.pytorch's
SparseConvTensor, SubMConv3d, SparseConv3d and SparseInverseConv3d.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
from torch import nn

from methods.voxel.keys import keyed_modules
from methods.voxel.scatter import scatter_max
from methods.voxel.sparse.sites import check_sites

CONTEXT_A, CONTEXT_B = (1, 3, 3), (3, 1, 3)  # the asymmetric pair of kernels
RECON_KERNELS = ((3, 1, 1), (1, 3, 1), (1, 1, 3))


def subm(sp: SimpleNamespace, cin: int, cout: int, kernel, key: str, bias: bool = False):
    kernel = (kernel,) * 3 if isinstance(kernel, int) else tuple(kernel)
    return sp.SubMConv3d(cin, cout, kernel_size=kernel, stride=1,
                         padding=tuple(k // 2 for k in kernel), bias=bias,
                         indice_key=key)  # fmt: skip


def conv_act_norm(x, conv: nn.Module, act: nn.Module, norm: nn.Module):
    y = conv(x)
    return y.replace_feature(norm(act(y.features)))


class AsymmetricResidual(nn.Module):
    """Two branches of kernel pairs (first, second) and (second, first), summed: the
    context block has (1x3x3, 3x1x3) on its shortcut, a down block the reverse."""

    def __init__(self, sp, cin: int, cout: int, first, second, key: str):
        super().__init__()
        self.conv1, self.act1, self.bn0 = (
            subm(sp, cin, cout, first, key),
            nn.LeakyReLU(),
            nn.BatchNorm1d(cout),
        )
        self.conv1_2, self.act1_2, self.bn0_2 = (
            subm(sp, cout, cout, second, key),
            nn.LeakyReLU(),
            nn.BatchNorm1d(cout),
        )
        self.conv2, self.act2, self.bn1 = (
            subm(sp, cin, cout, second, key),
            nn.LeakyReLU(),
            nn.BatchNorm1d(cout),
        )
        self.conv3, self.act3, self.bn2 = subm(sp, cout, cout, first, key), nn.LeakyReLU(), nn.BatchNorm1d(cout)  # fmt: skip

    def residual(self, x):
        shortcut = conv_act_norm(x, self.conv1, self.act1, self.bn0)
        shortcut = conv_act_norm(shortcut, self.conv1_2, self.act1_2, self.bn0_2)
        main = conv_act_norm(x, self.conv2, self.act2, self.bn1)
        main = conv_act_norm(main, self.conv3, self.act3, self.bn2)
        return main.replace_feature(main.features + shortcut.features)


class ContextBlock(AsymmetricResidual):  # the authors' ResContextBlock
    def __init__(self, sp, cin: int, cout: int, key: str):
        super().__init__(sp, cin, cout, CONTEXT_A, CONTEXT_B, key)

    def forward(self, x):
        return self.residual(x)


class DownBlock(AsymmetricResidual):  # the authors' ResBlock: (pooled, before pooling)
    def __init__(self, sp, cin: int, cout: int, key: str, pool_height: bool):
        super().__init__(sp, cin, cout, CONTEXT_B, CONTEXT_A, key)
        stride = 2 if pool_height else (2, 2, 1)
        self.pool = sp.SparseConv3d(cout, cout, kernel_size=3, stride=stride, padding=1,
                                    bias=False, indice_key=key)  # fmt: skip

    def forward(self, x):
        features = self.residual(x)
        return self.pool(features), features


class UpBlock(nn.Module):
    def __init__(self, sp, cin: int, cout: int, key: str, down_key: str):
        super().__init__()
        self.trans_dilao, self.trans_act, self.trans_bn = (
            subm(sp, cin, cout, 3, key + "up"),
            nn.LeakyReLU(),
            nn.BatchNorm1d(cout),
        )
        self.conv1, self.act1, self.bn1 = (
            subm(sp, cout, cout, CONTEXT_A, key),
            nn.LeakyReLU(),
            nn.BatchNorm1d(cout),
        )
        self.conv2, self.act2, self.bn2 = (
            subm(sp, cout, cout, CONTEXT_B, key),
            nn.LeakyReLU(),
            nn.BatchNorm1d(cout),
        )
        self.conv3, self.act3, self.bn3 = subm(sp, cout, cout, 3, key), nn.LeakyReLU(), nn.BatchNorm1d(cout)  # fmt: skip
        # back onto the voxels the paired down block's pooling started from
        self.up_subm = sp.SparseInverseConv3d(
            cout, cout, kernel_size=3, indice_key=down_key, bias=False
        )

    def forward(self, x, skip):
        up = self.up_subm(conv_act_norm(x, self.trans_dilao, self.trans_act, self.trans_bn))
        up = up.replace_feature(up.features + skip.features)
        up = conv_act_norm(up, self.conv1, self.act1, self.bn1)
        up = conv_act_norm(up, self.conv2, self.act2, self.bn2)
        return conv_act_norm(up, self.conv3, self.act3, self.bn3)


class ReconBlock(nn.Module):
    """Sigmoid gates from the three 1D kernels, summed, multiply the input features."""

    def __init__(self, sp, channels: int, key: str):
        super().__init__()
        self.conv1, self.bn0 = (
            subm(sp, channels, channels, RECON_KERNELS[0], key),
            nn.BatchNorm1d(channels),
        )
        self.conv1_2, self.bn0_2 = (
            subm(sp, channels, channels, RECON_KERNELS[1], key),
            nn.BatchNorm1d(channels),
        )
        self.conv1_3, self.bn0_3 = subm(sp, channels, channels, RECON_KERNELS[2], key), nn.BatchNorm1d(channels)  # fmt: skip

    def forward(self, x):
        gate = sum(
            torch.sigmoid(norm(conv(x).features))
            for conv, norm in ((self.conv1, self.bn0), (self.conv1_2, self.bn0_2), (self.conv1_3, self.bn0_3))
        )  # fmt: skip
        return x.replace_feature(gate * x.features)


class AsymmetricUNet(nn.Module):  # the authors' Asymm_3d_spconv
    """`levels` down and up blocks (the authors' 4: resBlock2-5, upBlock0-3); the first two
    pool the height too, the others rho and phi only."""

    HEIGHT_POOLED_LEVELS = 2

    def __init__(self, sp, grid: tuple[int, int, int], in_channels: int, init_size: int,
                 classes: int, levels: int = 4):  # fmt: skip
        super().__init__()
        self.sp, self.grid, self.levels = sp, list(grid), levels
        c = init_size
        self.downCntx = ContextBlock(sp, in_channels, c, "pre")
        for level in range(levels):
            setattr(self, f"resBlock{level + 2}", DownBlock(
                sp, c << level, c << (level + 1), f"down{level + 2}",
                pool_height=level < self.HEIGHT_POOLED_LEVELS))  # fmt: skip
        for up in range(levels):  # upBlock0 is the deepest
            level = levels - 1 - up
            cin = c << (level + 2) if up else c << levels  # the block below's output
            setattr(
                self,
                f"upBlock{up}",
                UpBlock(sp, cin, c << (level + 1), f"up{up}", f"down{level + 2}"),
            )
        self.ReconNet = ReconBlock(sp, 2 * c, "recon")
        self.logits = subm(sp, 4 * c, classes, 3, "logit", bias=True)

    def forward(self, features, coords, batch_size: int) -> torch.Tensor:
        """(V, classes) logits of the input voxels, in their order."""
        check_sites(coords, self.grid, batch_size)  # once a batch; the layers' derive from them
        x = self.downCntx(self.sp.SparseConvTensor(features, coords, self.grid, batch_size))
        skips = []
        for level in range(self.levels):
            x, before = getattr(self, f"resBlock{level + 2}")(x)
            skips.append(before)
        for up in range(self.levels):
            x = getattr(self, f"upBlock{up}")(x, skips[self.levels - 1 - up])
        gated = self.ReconNet(x)
        return self.logits(
            gated.replace_feature(torch.cat([gated.features, x.features], 1))
        ).features


class PointVoxelEncoder(nn.Module):  # the authors' cylinder_fea
    """A point MLP, max-pooled over each voxel's points, then compressed."""

    def __init__(self, in_channels: int, out_channels: int, compressed: int):
        super().__init__()
        widths = (64, 128, 256)
        layers: list[nn.Module] = [nn.BatchNorm1d(in_channels)]
        for cin, cout in zip((in_channels, *widths[:-1]), widths):
            layers += [nn.Linear(cin, cout), nn.BatchNorm1d(cout), nn.ReLU()]
        self.PPmodel = nn.Sequential(*layers, nn.Linear(widths[-1], out_channels))
        self.fea_compression = nn.Sequential(nn.Linear(out_channels, compressed), nn.ReLU())

    def forward(self, point_features, point_voxel, voxels: int):
        return self.fea_compression(scatter_max(self.PPmodel(point_features), point_voxel, voxels))


class Cylinder3D(nn.Module):
    """forward(point features (P, 9), point -> voxel index (P,), voxel coords (V, 4) int32
    batch, rho, phi, z, batch size) -> (V, classes) voxel logits. indice_keys: "shared"
    (spconv 1.x's function, the authors') or "per-shape" (methods/voxel/keys.py)."""

    def __init__(self, sp, grid=(480, 360, 32), classes: int = 20, point_features: int = 9,
                 init_size: int = 32, levels: int = 4, pooled: int = 256, compressed: int = 16,
                 indice_keys: str = "shared"):  # fmt: skip
        super().__init__()
        sp = keyed_modules(sp, indice_keys)
        self.cylinder_3d_generator = PointVoxelEncoder(point_features, pooled, compressed)
        self.cylinder_3d_spconv_seg = AsymmetricUNet(
            sp, grid, compressed, init_size, classes, levels
        )

    def forward(self, point_features, point_voxel, coords, batch_size: int) -> torch.Tensor:
        voxel_features = self.cylinder_3d_generator(point_features, point_voxel, len(coords))
        return self.cylinder_3d_spconv_seg(voxel_features, coords, batch_size)
