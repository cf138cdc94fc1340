"""The authors' code, driven by the harness: checkpoint loading and official-model adapters.

Nothing of the official repositories is included here. A user points the harness at a
checkout (HARNESS_OFFICIAL_3PNET, HARNESS_OFFICIAL_WAFFLEIRON,
HARNESS_OFFICIAL_WAFFLEANDRANGE, HARNESS_OFFICIAL_CENET); its model class is imported in
isolation — the WaffleIron three install as `waffleiron` and put generic top-level
packages (`datasets`, `utils`, `network`) on the path, CENet has `modules`, `common`,
`dataset` and `postproc`, so each import starts from a clean module table and puts it
back afterwards. The adapters then train and evaluate that model with the harness's own data,
seeds, loss and metric, never through the authors' launchers.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from harness.config import RunConfig
from harness.data.splits import Split
from harness.errors import HarnessError
from harness.train.engine import safe_torch_load
from harness.train.method import input_channels
from methods.rangeview.cenet import CENet
from methods.rangeview.cenet_network import stage_blocks
from methods.waffleiron.threepnet import ThreePNet
from methods.waffleiron.waffleandrange import WaffleAndRange
from methods.waffleiron.waffleiron import WaffleIron

SHADOWING_PACKAGES = (
    "waffleiron",
    "network",
    "utils",
    "datasets",
    "modules",
    "common",
    "dataset",
    "postproc",
)


@dataclass(frozen=True)
class OfficialRepository:
    name: str
    env: str
    module: str  # where Segmenter lives
    marker: str  # a file of the checkout...
    marker_text: str  # ...and a text it must hold
    absent_text: str | None = None  # a text it must not hold (tells WaffleIron from WaffleAndRange)


REPOSITORIES = {
    "3pnet": OfficialRepository("3PNet (SiMoM0/3PNet)", "HARNESS_OFFICIAL_3PNET", "network.segmenter",
                                "network/backbone.py", "self.att"),
    "waffleiron": OfficialRepository("WaffleIron (valeoai/WaffleIron)", "HARNESS_OFFICIAL_WAFFLEIRON",
                                     "waffleiron.segmenter", "waffleiron/segmenter.py", "class Segmenter",
                                     absent_text="local_features"),
    "waffleandrange": OfficialRepository("WaffleAndRange (Bender97/WaffleAndRange)", "HARNESS_OFFICIAL_WAFFLEANDRANGE",
                                         "waffleiron.segmenter", "waffleiron/segmenter.py", "local_features"),
    # Built by methods/rangeview/frnet_official.py (its imports need methods/shared/official_shims.py).
    "frnet": OfficialRepository("FRNet (Xiangxu-0103/FRNet)", "HARNESS_OFFICIAL_FRNET", "frnet.models",
                                "frnet/models/backbones/frnet_backbone.py", "class FRNetBackbone"),
    "cenet": OfficialRepository("CENet (huixiancheng/CENet)", "HARNESS_OFFICIAL_CENET",
                                "modules.network.ResNet", "modules/network/ResNet.py", "class ResNet_34"),
}  # fmt: skip


def checkout_for(kind: str, path: str | Path | None = None) -> Path:
    """The checkout of `kind`, from `path` or its environment variable, validated."""
    repo = REPOSITORIES[kind]
    raw = path or os.environ.get(repo.env)
    if not raw:
        raise HarnessError(
            f"{kind}-official needs a checkout of {repo.name}: set {repo.env}=/path/to/checkout"
        )
    root = Path(raw).expanduser()
    marker = root / repo.marker
    if not marker.is_file():
        raise HarnessError(f"{root}: not a checkout of {repo.name} (no {repo.marker})")
    text = marker.read_text()
    if repo.marker_text not in text or (repo.absent_text and repo.absent_text in text):
        raise HarnessError(
            f"{root}: {repo.marker} is not the one of {repo.name}; is it another of the official repositories?"
        )
    return root


def _purge_shadowing_modules() -> dict[str, object]:
    removed = {}
    for name in list(sys.modules):
        if name.split(".")[0] in SHADOWING_PACKAGES:
            removed[name] = sys.modules.pop(name)
    return removed


NUMBA_CACHE = Path(tempfile.gettempdir()) / "harness-official-numba-cache"


@contextlib.contextmanager
def read_only_import() -> Iterator[None]:
    """While a checkout's code imports: no Python bytecode and no numba cache beside it
    (the checkouts are read-only, ../shared/official, and permissions do not stop root).
    numba caches where NUMBA_CACHE_DIR says, a temporary folder unless the user named one."""
    from numba.core import config as numba_config  # numba read the variable at its import

    saved = sys.dont_write_bytecode, numba_config.CACHE_DIR
    sys.dont_write_bytecode = True
    numba_config.CACHE_DIR = os.environ.get("NUMBA_CACHE_DIR") or str(NUMBA_CACHE)
    try:
        yield
    finally:
        sys.dont_write_bytecode, numba_config.CACHE_DIR = saved


def import_official_module(checkout: Path, name: str):
    """Module `name` of a checkout (e.g. its `datasets.pc_dataset`), imported without
    leaking its packages: the module keeps working, nothing stays in sys.modules."""
    saved_modules = _purge_shadowing_modules()
    saved_path = list(sys.path)
    sys.path.insert(0, str(checkout))
    try:
        # the official packages print on import
        with contextlib.redirect_stdout(sys.stderr), read_only_import():
            return importlib.import_module(name)
    finally:
        sys.path[:] = saved_path
        _purge_shadowing_modules()
        sys.modules.update(saved_modules)


def import_segmenter(kind: str, checkout: Path) -> type:
    """The official Segmenter class of a checkout."""
    return import_official_module(checkout, REPOSITORIES[kind].module).Segmenter


class CudaCallsOnInputDevice(nn.Module):
    """Runs a model whose forward calls `.cuda()` (official 3PNet) on the input's device:
    while it runs, `.cuda()` of a tensor stays on the device of the features."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, features, cells, occupied, neighbors):
        device = features.device
        original = torch.Tensor.cuda

        def to_input_device(tensor, *args, **kwargs):
            return tensor.to(device)

        torch.Tensor.cuda = to_input_device
        try:
            return self.model(features, cells, occupied, neighbors)
        finally:
            torch.Tensor.cuda = original


def build_official_model(kind: str, checkout: Path, config: RunConfig, split: Split) -> nn.Module:
    segmenter = import_segmenter(kind, checkout)
    m = config.model
    model = segmenter(
        input_channels=input_channels(), feat_channels=m.channels, nb_class=len(split.classes),
        depth=m.depth, grid_shape=[list(m.grids[p]) for p in m.planes], drop_path_prob=m.drop_path,
    )  # fmt: skip
    return CudaCallsOnInputDevice(model) if kind == "3pnet" else model


NUMPY_DTYPES = tuple(
    type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.int32, np.bool_)
)


def load_official_checkpoint(model: nn.Module, path: str | Path) -> None:
    """Load a .pth of the official repositories (weights under `net`, optional `module.`)."""
    path = Path(path)
    # The official trainers may store numpy scalars (best mIoU); these classes are data only.
    multiarray = getattr(np, "_core", None) or np.core  # numpy 2 renamed np.core
    numpy_scalars = (multiarray.multiarray.scalar, np.dtype, *NUMPY_DTYPES)
    checkpoint = safe_torch_load(path, "cpu", "an official checkpoint", numpy_scalars)
    state = checkpoint.get("net", checkpoint.get("model")) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict):
        raise HarnessError(f"{path}: no weights under 'net' (keys: {sorted(checkpoint)[:8]})")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise HarnessError(
            f"{path}: does not fit the model: missing {_few(missing)}; unexpected {_few(unexpected)}"
        )
    wrong = [k for k in expected if tuple(expected[k].shape) != tuple(state[k].shape)]
    if wrong:
        details = ", ".join(
            f"{k} {tuple(state[k].shape)} vs {tuple(expected[k].shape)}" for k in wrong[:5]
        )
        raise HarnessError(f"{path}: shapes differ: {details}")
    model.load_state_dict(state)


def _few(keys: list[str], limit: int = 6) -> str:
    if not keys:
        return "none"
    return ", ".join(keys[:limit]) + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def _commit(checkout: Path) -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=checkout, capture_output=True, text=True,
                              timeout=5, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None


class OfficialAdapter:
    """Mixin: the defaults of the harness's method, the model of the authors' checkout."""

    kind: str

    def build_model(self, config: RunConfig, split: Split) -> nn.Module:
        return build_official_model(self.kind, checkout_for(self.kind), config, split)

    def provenance(self) -> dict:
        checkout = checkout_for(self.kind)
        return {"official_checkout": str(checkout), "official_commit": _commit(checkout)}


class WaffleIronOfficial(OfficialAdapter, WaffleIron):
    name = "waffleiron-official"
    summary = (
        "WaffleIron from the authors' code (HARNESS_OFFICIAL_WAFFLEIRON), harness data/loss/metric"
    )
    kind = "waffleiron"


class WaffleAndRangeOfficial(OfficialAdapter, WaffleAndRange):
    name = "waffleandrange-official"
    summary = "WaffleAndRange from the authors' code (HARNESS_OFFICIAL_WAFFLEANDRANGE), harness data/loss/metric"
    kind = "waffleandrange"


class ThreePNetOfficial(OfficialAdapter, ThreePNet):
    name = "3pnet-official"
    summary = "3PNet from the authors' code (HARNESS_OFFICIAL_3PNET), harness data/loss/metric"
    kind = "3pnet"


# The authors' activations by name: their trainer swaps every LeakyReLU of the model for
# the configured one (LeakyReLU itself stays).
OFFICIAL_ACTIVATIONS = {"hardswish": nn.Hardswish, "silu": nn.SiLU, "leaky_relu": None}
OFFICIAL_CENET_WIDTH = 128  # hard-coded in their ResNet_34


def _swap_leaky_relu(module: nn.Module, activation: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.LeakyReLU):
            setattr(module, name, activation)
        else:
            _swap_leaky_relu(child, activation)


class OfficialCENetHeads(nn.Module):
    """The authors' CENet model, returning the logits of its heads (main, then auxiliary)
    as ours does: their forward ends in a softmax, so the heads' convolutions' outputs are
    taken by forward hooks."""

    HEADS = ("semantic_output", "aux_head1", "aux_head2", "aux_head3")

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model
        self._captured: list[torch.Tensor] = []
        for name in self.HEADS:
            if hasattr(model, name):
                getattr(model, name).register_forward_hook(self._keep)

    def _keep(self, module, inputs, output) -> None:
        self._captured.append(output)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, ...]:
        self._captured = []
        self.model(images)
        heads, self._captured = tuple(self._captured), []
        return heads


def build_official_cenet(
    checkout: Path, outputs: int, aux_heads: bool, blocks: tuple[int, ...], activation: str
) -> OfficialCENetHeads:
    """The authors' ResNet_34 with `outputs` classes, its LeakyReLUs swapped as their trainer does."""
    if activation not in OFFICIAL_ACTIVATIONS:
        raise HarnessError(
            f"options.activation: {activation!r}; known: {', '.join(OFFICIAL_ACTIVATIONS)}"
        )
    resnet = import_official_module(checkout, REPOSITORIES["cenet"].module).ResNet_34
    model = resnet(outputs, aux_heads, layers=list(blocks))
    replacement = OFFICIAL_ACTIVATIONS[activation]
    if replacement is not None:
        _swap_leaky_relu(model, replacement())
    return OfficialCENetHeads(model)


class CENetOfficial(OfficialAdapter, CENet):
    name = "cenet-official"
    summary = "CENet from the authors' code (HARNESS_OFFICIAL_CENET), harness data/loss/metric"
    kind = "cenet"

    def build_model(self, config: RunConfig, split: Split) -> nn.Module:
        options = self.options_of(config)
        if config.model.channels != OFFICIAL_CENET_WIDTH:
            raise HarnessError(
                f"cenet-official: the authors' model has width {OFFICIAL_CENET_WIDTH}; "
                f"model.channels is {config.model.channels}"
            )
        return build_official_cenet(
            checkout_for(self.kind), len(split.classes) + options.unlabeled_output,
            options.aux_heads, stage_blocks(config.model.depth), options.activation,
        )  # fmt: skip
