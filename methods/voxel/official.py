"""The authors' Cylinder3D and 2DPASS-baseline models, built from a checkout
(HARNESS_OFFICIAL_CYLINDER3D, HARNESS_OFFICIAL_2DPASS) on spconv 2 without their other
dependencies. Nothing of the repositories is included here.

Cylinder3D's code calls spconv 1.x and 2DPASS's spconv 2.1; on spconv 2.3 both need four
changes, made here from outside their code and nothing else:
  - spconv 1.x names (spconv.SubMConv3d ...) come from spconv.pytorch (Cylinder3D);
  - Cylinder3D assigns `tensor.features = ...`, which spconv 2 forbids: allowed while its
    model runs;
  - both give submanifold convolutions of different kernel sizes one indice_key, which
    spconv 2.3 refuses: the layers compute as options.indice_keys says (methods/voxel/keys.py,
    as the harness's Cylinder3D does): spconv 1.x's shared maps or one map per kernel shape
    (2DPASS: per shape);
  - Cylinder3D asks torch.randperm for device `get_device()`, -1 on a CPU: given "cpu";
  - torch_scatter's scatter_max / scatter_mean come from methods.voxel.scatter, 2DPASS's Lightning
    base class is a plain nn.Module, its (unused) image backbone import a stub, and its
    criterion, called inside forward, is left out (the harness computes the loss).
"""

from __future__ import annotations

import contextlib
import importlib
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace

import torch
import yaml
from torch import nn

from harness.config import RunConfig
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.train.method import CPU, building
from methods.shared.official import OfficialAdapter, OfficialCode, shim_module
from methods.voxel import scatter
from methods.voxel.cylinder3d import OFFICIAL_PARAMETERS as CYLINDER3D_PARAMETERS
from methods.voxel.cylinder3d import Cylinder3DMethod
from methods.voxel.keys import keyed_modules
from methods.voxel.method import SparseBackendModel, outputs_of
from methods.voxel.twodpass import OFFICIAL_PARAMETERS as TWODPASS_PARAMETERS
from methods.voxel.twodpass import TwoDPassMethod, scales_of
from methods.voxel.twodpass_model import ScaleIndex

PACKAGES = ("network", "utils", "dataloader", "builder", "config")


def _torch_scatter() -> ModuleType:
    def scatter_max(values, index, dim=0):
        assert dim == 0
        return scatter.scatter_max(values, index, int(index.max()) + 1), None

    def scatter_mean(values, index, dim=0):
        assert dim == 0
        return scatter.scatter_mean(values, index, int(index.max()) + 1)

    return shim_module("torch_scatter", scatter_max=scatter_max, scatter_mean=scatter_mean)


class LightningBaseModel(nn.Module):
    """2DPASS's Lightning base class as a plain module: the harness trains it."""

    def __init__(self, config):
        super().__init__()

    def save_hyperparameters(self):
        pass


def _twodpass_shims() -> dict[str, ModuleType]:
    return {
        "torch_scatter": _torch_scatter(),
        "network.base_model": shim_module("network.base_model", LightningBaseModel=LightningBaseModel),
        "torchvision": shim_module("torchvision"),
        "torchvision.models": shim_module("torchvision.models"),
        "torchvision.models.resnet": shim_module("torchvision.models.resnet", resnet34=None),
        # what its data modules import and the harness never calls (tests/test_official_voxel_training.py)
        "torchvision.transforms": shim_module("torchvision.transforms", ColorJitter=None),
        "pyquaternion": shim_module("pyquaternion", Quaternion=None),
        "nuscenes": shim_module("nuscenes"),
        "nuscenes.utils": shim_module("nuscenes.utils"),
        "nuscenes.utils.geometry_utils": shim_module("nuscenes.utils.geometry_utils", view_points=None),
    }  # fmt: skip


CYLINDER3D_CODE = OfficialCode(
    "Cylinder3D (xinge008/Cylinder3D)", "HARNESS_OFFICIAL_CYLINDER3D",
    "network.segmentator_3d_asymm_spconv", "network/segmentator_3d_asymm_spconv.py",
    "Asymm_3d_spconv", PACKAGES, shims=lambda: {"torch_scatter": _torch_scatter()},
    parameters=CYLINDER3D_PARAMETERS,
)  # fmt: skip
TWODPASS_CODE = OfficialCode(
    "2DPASS (yanx27/2DPASS)", "HARNESS_OFFICIAL_2DPASS", "network.baseline", "network/baseline.py",
    "class SPVBlock", PACKAGES, shims=_twodpass_shims, parameters=TWODPASS_PARAMETERS,
)  # fmt: skip


class SettableFeatures(contextlib.ContextDecorator):
    """spconv 1.x's `tensor.features = value`, allowed on spconv 2's SparseConvTensor."""

    def __init__(self, tensor_class: type):
        self.tensor_class = tensor_class

    def __enter__(self):
        # the class that defines it: spconv's, beneath the harness's contiguous-indices subclass
        self.owner = next(c for c in self.tensor_class.__mro__ if "features" in c.__dict__)
        self.saved = self.owner.__dict__["features"]
        self.owner.features = property(self.saved.fget, lambda t, v: setattr(t, "_features", v))

    def __exit__(self, *exc):
        self.owner.features = self.saved


@contextlib.contextmanager
def _randperm_on_cpu():
    original = torch.randperm

    def randperm(n, *args, device=None, **kwargs):
        return original(n, *args, device="cpu" if device == -1 else device, **kwargs)

    torch.randperm = randperm
    try:
        yield
    finally:
        torch.randperm = original


class OfficialCylinder3D(nn.Module):
    """The authors' model with the harness's forward signature (Cylinder3D.forward):
    their cylinder_fea takes per-scan lists and re-derives the voxels with torch.unique, so
    the voxels are given back in sorted order, which is the harness's order too."""

    def __init__(self, model: nn.Module, tensor_class: type):
        super().__init__()
        self.model, self.tensor_class = model, tensor_class

    def forward(self, point_features, point_voxel, coords, batch_size: int) -> torch.Tensor:
        with SettableFeatures(self.tensor_class), _randperm_on_cpu():
            point_cells = coords[point_voxel]
            batch = point_cells[:, 0]
            scans = [point_features[batch == b] for b in range(batch_size)]
            cells = [point_cells[batch == b, 1:].long() for b in range(batch_size)]
            dense = self.model(scans, cells, batch_size)  # B x classes x grid
        b, r, p, z = coords.long().unbind(1)
        return dense[b, :, r, p, z]


def build_official_cylinder3d(
    checkout: Path,
    sp,
    classes: int = 20,
    changes: dict | None = None,
    indice_keys: str | None = "shared",
) -> OfficialCylinder3D:
    """The authors' model at config/semantickitti.yaml (their model_builder), its
    model_params updated with `changes`, its shared indice_keys computing as `indice_keys`
    (methods/voxel/keys.py; None: their keys as written, under `sp`'s own rule)."""
    with CYLINDER3D_CODE.isolated(CYLINDER3D_CODE.checkout(checkout)):
        builder = importlib.import_module("builder.model_builder")
        segmentator = importlib.import_module(CYLINDER3D_CODE.module)
        segmentator.spconv = sp if indice_keys is None else keyed_modules(sp, indice_keys)
        params = yaml.safe_load((checkout / "config/semantickitti.yaml").read_text())[
            "model_params"
        ]
        params.update(num_class=classes, **(changes or {}))
        model = builder.build(params)
    return OfficialCylinder3D(model, sp.SparseConvTensor)


class _NoLoss(nn.Module):
    def forward(self, data: dict) -> dict:
        return data


class OfficialTwoDPass(nn.Module):
    """The authors' baseline with the harness's forward signature (TwoDPassBaseline.forward):
    it reads x, y, z, intensity (the first four point features) and each point's scan, and
    the authors' voxelizer derives the voxels again."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, point_features, scales: list[ScaleIndex], batch_size: int) -> torch.Tensor:
        fine = scales[0]
        data = {"points": point_features[:, :4], "batch_size": batch_size,
                "batch_idx": fine.coords[fine.point_voxel, 0].long()}  # fmt: skip
        return self.model(data)["logits"]


def build_official_2dpass(
    checkout: Path, sp, classes: int = 20, changes: dict | None = None
) -> OfficialTwoDPass:
    """The authors' baseline at config/2DPASS-semantickitti.yaml (main.py --baseline_only),
    its model_params and dataset_params updated with `changes` (section -> values)."""
    with TWODPASS_CODE.isolated(TWODPASS_CODE.checkout(checkout)):
        baseline = importlib.import_module(TWODPASS_CODE.module)
        spconv = importlib.import_module("spconv.pytorch")  # its blocks are spconv's modules
        blocks = {"SparseModule": spconv.SparseModule, "SparseSequential": spconv.SparseSequential}
        keyed = keyed_modules(SimpleNamespace(**{**vars(sp), **blocks}), "per-shape")
        for name in ("network.baseline", "network.basic_block", "network.voxel_fea_generator"):
            sys.modules[name].spconv = keyed
        config = yaml.safe_load((checkout / "config/2DPASS-semantickitti.yaml").read_text())
        config["model_params"]["num_classes"] = classes
        for section, values in (changes or {}).items():
            config[section].update(values)
        config["dataset_params"].pop("seg_labelweights")  # class weights of the loss only
        config["dataset_params"]["ignore_label"] = -100
        model = baseline.get_model(config)
    model.criterion = _NoLoss()  # the harness computes the loss
    return OfficialTwoDPass(model)


class Cylinder3DOfficial(OfficialAdapter, Cylinder3DMethod):
    name = "cylinder3d-official"
    summary = (
        "Cylinder3D from the authors' code (HARNESS_OFFICIAL_CYLINDER3D), harness data/loss/metric"
    )
    official = CYLINDER3D_CODE

    def build_sparse_model(self, sp, config: RunConfig, split: Split) -> nn.Module:
        o = self.options_of(config)
        if config.model.depth != 4:
            raise ConfigError(
                f"model.depth: the authors' Cylinder3D has 4 levels, got {config.model.depth}"
            )
        changes = {"output_shape": list(o.grid), "init_size": config.model.channels,
                   "out_fea_dim": o.pooled_channels, "num_input_features": o.compressed_channels}  # fmt: skip
        return build_official_cylinder3d(
            self.checkout(), sp, outputs_of(split, o.unlabeled_output), changes, o.indice_keys
        )


class TwoDPassOfficial(OfficialAdapter, TwoDPassMethod):
    name = "2dpass-official"
    summary = "2DPASS* baseline from the authors' code (HARNESS_OFFICIAL_2DPASS), harness data/loss/metric"
    official = TWODPASS_CODE

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        # the authors' blocks subclass spconv's SparseModule: spconv on every device
        # (on a CPU, forward only: spconv's CPU build has no backward)
        with building(device):
            self._built = SparseBackendModel(
                lambda sp: self.build_sparse_model(sp, config, split), "spconv"
            )
        return self._built

    def build_sparse_model(self, sp, config: RunConfig, split: Split) -> nn.Module:
        o = self.options_of(config)
        changes = {
            "model_params": {"spatial_shape": list(o.grid), "hiden_size": config.model.channels,
                             "scale_list": list(scales_of(o, config.model.depth))},
            "dataset_params": {"min_volume_space": list(o.min_volume), "max_volume_space": list(o.max_volume)},
        }  # fmt: skip
        return build_official_2dpass(
            self.checkout(), sp, outputs_of(split, o.unlabeled_output), changes
        )
