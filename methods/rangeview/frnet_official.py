"""FRNet from the authors' checkout (HARNESS_OFFICIAL_FRNET), built without mmdet3d.

Their model classes are imported with the stand-ins of methods/shared/official_shims.py in
sys.modules, and built from their own SemanticKITTI config files (the base model file and
frnet-semantickitti_seg.py, merged as mmengine merges `_base_`), the number of classes
set to the split's plus the authors' "unlabelled" output. Nothing of the checkout stays
in sys.modules afterwards.
"""

from __future__ import annotations

import copy
import importlib
from pathlib import Path

import torch
from torch import nn

from methods.rangeview.frnet import FRNet
from methods.rangeview.frnet_model import FRNetOutput
from methods.rangeview.official_size import SizedOfficialAdapter
from methods.shared.official import OfficialCode
from methods.shared.official_shims import shim_modules

PACKAGE = "frnet"
# Counted on the authors' model (Xiangxu-0103/FRNet at d3749c8, built with the shims of
# methods/shared/official_shims.py from configs/frnet/frnet-semantickitti_seg.py: 20 outputs).
FRNET_CODE = OfficialCode(
    "FRNet (Xiangxu-0103/FRNet)", "HARNESS_OFFICIAL_FRNET", f"{PACKAGE}.models",
    "frnet/models/backbones/frnet_backbone.py", "class FRNetBackbone", (PACKAGE,),
    shims=shim_modules, parameters=10_029_572,
)  # fmt: skip
BASE_MODEL_CONFIG = "configs/_base_/models/frnet.py"
KITTI_CONFIG = "configs/frnet/frnet-semantickitti_seg.py"


def _config_values(path: Path) -> dict:
    """The variables a config file of the checkout defines (they are plain Python literals)."""
    values: dict = {}
    exec(compile(path.read_text(), str(path), "exec"), {}, values)  # noqa: S102 - the user's checkout
    return values


def _merged(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        out[key] = (
            _merged(out[key], value)
            if isinstance(value, dict) and isinstance(out.get(key), dict)
            else value
        )
    return out


def official_kitti_model_config(checkout: Path) -> dict:
    """The `model` dict of the authors' SemanticKITTI config, as mmengine would resolve it."""
    base = _config_values(checkout / BASE_MODEL_CONFIG)["model"]
    return _merged(base, _config_values(checkout / KITTI_CONFIG)["model"])


def official_kitti_data_config(checkout: Path) -> dict:
    """The pipelines of the authors' SemanticKITTI dataset config (transform name -> its arguments)."""
    values = _config_values(checkout / "configs/_base_/datasets/semantickitti_seg.py")
    return {step["type"]: step for step in values["train_pipeline"]}


def official_package(checkout: Path):
    """The checkout's `frnet` package importable, with the shims, for the duration of the block."""
    return FRNET_CODE.isolated(checkout)


def build_official_frnet(
    checkout: Path, num_outputs: int, image_shape: tuple[int, int] | None = None
) -> nn.Module:
    """The authors' FRNet segmentor with `num_outputs` classes (their SemanticKITTI: 20)."""
    config = official_kitti_model_config(checkout)
    config.pop("data_preprocessor")
    config["decode_head"]["num_classes"] = num_outputs
    for head in config["auxiliary_head"]:
        head["num_classes"] = num_outputs
    if image_shape is not None:
        config["backbone"]["output_shape"] = tuple(image_shape)
    with official_package(checkout):
        registry = importlib.import_module("mmdet3d.registry").MODELS
        importlib.import_module(f"{PACKAGE}.models")
        return registry.build(config)


def official_preprocessor(
    checkout: Path, height: int, width: int, fov_up: float, fov_down: float, ignore_index: int
):
    """The authors' FrustumRangePreprocessor (frustum indices and frustum labels)."""
    with official_package(checkout):
        module = importlib.import_module(f"{PACKAGE}.models.data_preprocessors.data_preprocessor")
        return module.FrustumRangePreprocessor(H=height, W=width, fov_up=fov_up, fov_down=fov_down,
                                               ignore_index=ignore_index)  # fmt: skip


def official_transforms(checkout: Path):
    """The authors' transforms module (RangeInterpolation, FrustumMix, InstanceCopy)."""
    with official_package(checkout):
        return importlib.import_module(f"{PACKAGE}.datasets.transforms.transforms_3d")


def official_logits(
    model: nn.Module, points: torch.Tensor, coors: torch.Tensor
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The authors' forward, stage by stage as their segmentor's extract_feat + heads run it:
    point logits of the decode head and pixel logits of each auxiliary head."""
    voxel_dict = {"voxels": points, "coors": coors}
    voxel_dict = model.backbone(model.voxel_encoder(voxel_dict))
    point_logits = model.decode_head.forward(dict(voxel_dict))["seg_logit"]
    pixel_logits = [head.forward(dict(voxel_dict))["seg_logit"] for head in model.auxiliary_head]
    return point_logits, pixel_logits


class OfficialFRNetModule(nn.Module):
    """The authors' segmentor behind our model's forward signature and output."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, points: torch.Tensor, coors: torch.Tensor, batch: int) -> FRNetOutput:
        return FRNetOutput(*official_logits(self.model, points, coors))


class FRNetOfficial(SizedOfficialAdapter, FRNet):
    name = "frnet-official"
    summary = "FRNet from the authors' code (HARNESS_OFFICIAL_FRNET, mmdet3d shimmed), harness data/loss/metric"
    official = FRNET_CODE
    authors_size = {"depth": 34, "channels": 128}  # ResNet-34 of width 128

    def authors_model(self, checkout, config, split, options) -> nn.Module:
        shape = (options.height, options.width)
        return OfficialFRNetModule(build_official_frnet(checkout, len(split.classes) + 1, shape))
