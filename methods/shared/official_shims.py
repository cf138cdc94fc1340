"""Stand-ins for the libraries FRNet's code imports, so its model builds from a checkout.

FRNet (Xiangxu-0103/FRNet) is written against mmcv, mmengine, mmdet3d and torch_scatter,
none of which install on the harness's machines. Its model code calls few of them; this
module provides exactly those names as plain PyTorch (`shim_modules`), which FRNet's
declaration (methods/rangeview/frnet_official.py) puts in sys.modules while it imports.

What is shimmed (module: names), and how:
- torch_scatter: scatter_mean, scatter_max — torch.Tensor.scatter_reduce ("mean", "amax";
  scatter_max's second value, the arg-max, is not used by FRNet and is returned as None).
- mmcv.cnn: build_conv_layer (nn.Conv2d), build_norm_layer (BN/SyncBN -> a BatchNorm that
  takes (N, C) and (N, C, H, W) inputs, named "bn" + postfix as in mmcv), build_activation_layer
  (HSwish = nn.Hardswish, ReLU, LeakyReLU), ConvModule (conv -> bn -> activate, no conv bias
  when normalised, as mmcv's bias="auto").
- mmengine.model: BaseModule (an nn.Module that accepts init_cfg), BaseDataPreprocessor
  (cast_data is the identity: everything is already on the device).
- mmengine.utils: is_list_of.
- mmdet3d.registry: MODELS and TRANSFORMS, a name -> class table whose build(cfg) pops "type".
  Losses the checkout does not define (mmdet.CrossEntropyLoss, LovaszLoss) build a module
  without parameters: the adapter compares logits and never calls the authors' losses.
- mmdet3d.models: Base3DDecodeHead (conv_seg from build_conv_seg, optional dropout,
  cls_seg) and EncoderDecoder3D (backbone, decode_head and a ModuleList of auxiliary heads
  built from their configs).
- mmdet3d.utils, mmdet3d.structures.det3d_data_sample: the type aliases only.
- mmdet3d.datasets: Seg3DDataset, an empty base class (the checkout's `frnet.datasets`
  package imports its nuScenes dataset on the way to the transforms; it is never built),
  and a DATASETS registry.
- mmcv.transforms: BaseTransform (__call__ = transform), Compose.
"""

from __future__ import annotations

import types

import torch
from torch import nn

from methods.shared.official import shim_module


def scatter_mean(src: torch.Tensor, index: torch.Tensor, dim: int = 0) -> torch.Tensor:
    if dim != 0:
        raise NotImplementedError("the shim's scatter_mean reduces along dim 0 only")
    size = int(index.max()) + 1 if index.numel() else 0
    out = src.new_zeros((size, *src.shape[1:]))
    where = index.view(-1, *([1] * (src.dim() - 1))).expand_as(src)
    return out.scatter_reduce(0, where, src, "mean", include_self=False)


def scatter_max(src: torch.Tensor, index: torch.Tensor, dim: int = 0):
    if dim != 0:
        raise NotImplementedError("the shim's scatter_max reduces along dim 0 only")
    size = int(index.max()) + 1 if index.numel() else 0
    out = src.new_zeros((size, *src.shape[1:]))
    where = index.view(-1, *([1] * (src.dim() - 1))).expand_as(src)
    return out.scatter_reduce(0, where, src, "amax", include_self=False), None


class AnyDimBatchNorm(nn.modules.batchnorm._BatchNorm):
    """mmcv's SyncBN outside a process group: a BatchNorm over dim 1 for any input rank."""

    def _check_input_dim(self, input):
        if input.dim() < 2:
            raise ValueError(f"expected at least 2D input, got {input.dim()}D")


def build_norm_layer(
    cfg: dict, num_features: int, postfix: int | str = ""
) -> tuple[str, nn.Module]:
    cfg = dict(cfg)
    kind = cfg.pop("type")
    cfg.pop("requires_grad", None)
    if kind not in ("BN", "BN1d", "BN2d", "SyncBN"):
        raise NotImplementedError(f"the shim has no norm layer {kind!r}")
    return f"bn{postfix}", AnyDimBatchNorm(num_features, **cfg)


def build_conv_layer(cfg: dict | None, *args, **kwargs) -> nn.Module:
    if cfg is not None and cfg.get("type", "Conv2d") != "Conv2d":
        raise NotImplementedError(f"the shim has no conv layer {cfg!r}")
    return nn.Conv2d(*args, **kwargs)


def build_activation_layer(cfg: dict) -> nn.Module:
    cfg = dict(cfg)
    kind = cfg.pop("type")
    table = {"HSwish": nn.Hardswish, "ReLU": nn.ReLU, "LeakyReLU": nn.LeakyReLU}
    if kind not in table:
        raise NotImplementedError(f"the shim has no activation {kind!r}")
    return table[kind](**cfg)


class ConvModule(nn.Module):
    def __init__(self, in_channels, out_channels, kernel_size, stride=1, padding=0, dilation=1,
                 groups=1, bias="auto", conv_cfg=None, norm_cfg=None, act_cfg=None):  # fmt: skip
        super().__init__()
        act_cfg = {"type": "ReLU"} if act_cfg is None else act_cfg
        bias = norm_cfg is None if bias == "auto" else bias
        self.conv = build_conv_layer(conv_cfg, in_channels, out_channels, kernel_size, stride=stride,
                                     padding=padding, dilation=dilation, groups=groups, bias=bias)  # fmt: skip
        self.norm_name = None
        if norm_cfg is not None:
            self.norm_name, norm = build_norm_layer(norm_cfg, out_channels)
            self.add_module(self.norm_name, norm)
        self.activate = build_activation_layer(act_cfg) if act_cfg else None

    def forward(self, x):
        x = self.conv(x)
        if self.norm_name:
            x = getattr(self, self.norm_name)(x)
        return self.activate(x) if self.activate is not None else x


class BaseModule(nn.Module):
    def __init__(self, init_cfg=None):
        super().__init__()
        self.init_cfg = init_cfg


class BaseDataPreprocessor(nn.Module):
    def __init__(self, non_blocking: bool = False):
        super().__init__()
        self.non_blocking = non_blocking

    def cast_data(self, data):
        return data


class Registry:
    def __init__(self, name: str):
        self.name = name
        self.classes: dict[str, type] = {}

    def register_module(self, name: str | None = None):
        def register(cls):
            self.classes[name or cls.__name__] = cls
            return cls

        return register

    def build(self, cfg: dict):
        cfg = dict(cfg)
        kind = cfg.pop("type")
        if kind in self.classes:
            return self.classes[kind](**cfg)
        if kind.split(".")[-1] in LOSSES_WITHOUT_PARAMETERS:
            return UnusedLoss()
        raise KeyError(f"{kind!r} is not in the shim's {self.name} registry")


LOSSES_WITHOUT_PARAMETERS = ("CrossEntropyLoss", "LovaszLoss")


class UnusedLoss(nn.Module):
    def forward(self, *args, **kwargs):
        raise NotImplementedError(
            "the shim builds the authors' model for its logits, not its losses"
        )


class Base3DDecodeHead(BaseModule):
    def __init__(self, channels, num_classes, dropout_ratio=0.5, conv_cfg=None, norm_cfg=None,
                 act_cfg=None, loss_decode=None, conv_seg_kernel_size=1, ignore_index=255,
                 init_cfg=None):  # fmt: skip
        super().__init__(init_cfg)
        self.channels, self.num_classes, self.ignore_index = channels, num_classes, ignore_index
        self.conv_seg = self.build_conv_seg(channels, num_classes, kernel_size=conv_seg_kernel_size)
        self.dropout = nn.Dropout(dropout_ratio) if dropout_ratio > 0 else None

    def build_conv_seg(self, channels, num_classes, kernel_size):
        return nn.Conv1d(channels, num_classes, kernel_size=kernel_size)

    def cls_seg(self, feat):
        if self.dropout is not None:
            feat = self.dropout(feat)
        return self.conv_seg(feat)


class EncoderDecoder3D(nn.Module):
    def __init__(self, backbone, decode_head, neck=None, auxiliary_head=None, train_cfg=None,
                 test_cfg=None, data_preprocessor=None, init_cfg=None):  # fmt: skip
        super().__init__()
        if neck is not None:
            raise NotImplementedError("the shim's EncoderDecoder3D has no neck")
        self.backbone = MODELS.build(backbone)
        self.decode_head = MODELS.build(decode_head)
        self.with_neck = False
        heads = (
            auxiliary_head
            if isinstance(auxiliary_head, list)
            else [auxiliary_head] * (auxiliary_head is not None)
        )
        self.auxiliary_head = nn.ModuleList(MODELS.build(h) for h in heads)
        self.with_auxiliary_head = bool(heads)
        self.test_cfg = test_cfg


class BaseTransform:
    def __call__(self, results: dict) -> dict:
        return self.transform(results)


class Compose:
    def __init__(self, transforms):
        self.transforms = [TRANSFORMS.build(t) if isinstance(t, dict) else t for t in transforms]

    def __call__(self, results):
        for transform in self.transforms:
            results = transform(results)
        return results


def is_list_of(seq, expected_type) -> bool:
    return isinstance(seq, list) and all(isinstance(item, expected_type) for item in seq)


class Seg3DDataset:
    pass


MODELS = Registry("MODELS")
TRANSFORMS = Registry("TRANSFORMS")
DATASETS = Registry("DATASETS")


def shim_modules() -> dict[str, types.ModuleType]:
    """Every module name FRNet's model and transform code imports, mapped to its stand-in."""
    aliases = {"ConfigType": dict, "OptConfigType": dict, "OptMultiConfig": dict}
    return {
        "torch_scatter": shim_module("torch_scatter", scatter_mean=scatter_mean, scatter_max=scatter_max),
        "mmcv": shim_module("mmcv"),
        "mmcv.cnn": shim_module("mmcv.cnn", ConvModule=ConvModule, build_activation_layer=build_activation_layer,
                            build_conv_layer=build_conv_layer, build_norm_layer=build_norm_layer),
        "mmcv.transforms": shim_module("mmcv.transforms", BaseTransform=BaseTransform, Compose=Compose),
        "mmengine": shim_module("mmengine"),
        "mmengine.model": shim_module("mmengine.model", BaseModule=BaseModule,
                                  BaseDataPreprocessor=BaseDataPreprocessor),
        "mmengine.utils": shim_module("mmengine.utils", is_list_of=is_list_of),
        "mmdet3d": shim_module("mmdet3d"),
        "mmdet3d.registry": shim_module("mmdet3d.registry", MODELS=MODELS, TRANSFORMS=TRANSFORMS, DATASETS=DATASETS),
        "mmdet3d.datasets": shim_module("mmdet3d.datasets", Seg3DDataset=Seg3DDataset),
        "mmdet3d.utils": shim_module("mmdet3d.utils", **aliases),
        "mmdet3d.models": shim_module("mmdet3d.models", Base3DDecodeHead=Base3DDecodeHead,
                                  EncoderDecoder3D=EncoderDecoder3D),
        "mmdet3d.structures": shim_module("mmdet3d.structures"),
        "mmdet3d.structures.det3d_data_sample": shim_module("mmdet3d.structures.det3d_data_sample",
                                                        SampleList=list, OptSampleList=list),
    }  # fmt: skip
