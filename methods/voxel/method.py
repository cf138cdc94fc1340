"""What the sparse-voxel methods share: a model on a sparse backend chosen by
options.sparse_backend, which under "auto" follows the device the model is moved to."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from harness.config import AugmentConfig, RunConfig
from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.train.losses import lovasz_softmax
from harness.train.method import CPU, Method, building
from harness.train.pipeline import InputPipeline
from methods.voxel.batch import VoxelBatch, VoxelSample, collate_voxels
from methods.voxel.input import AuthorAugment
from methods.voxel.sparse import (
    BACKENDS,
    default_backend,
    sparse_modules,
    spconv_available,
    spconv_cpu_threads,
)

AUTO = "auto"


def intensity_scale(scale: float | None, dataset: str) -> float:
    """The factor on the intensity as read: PandaSet's 0-255 to SemanticKITTI's 0-1, as the
    3PNet authors' fork of these baselines (SiMoM0's) scales it; an explicit value wins."""
    if scale is not None:
        return scale
    return 1.0 / 255.0 if dataset == "pandaset" else 1.0


def augmentation(
    options, augment: AugmentConfig, dropout: float = 0.0, **authors: bool
) -> AuthorAugment:
    """The authors' augmentations, each switched by the harness's augment.* flag; `authors`:
    how their draws map to the scan (AuthorAugment's centred_rotation, dropout_copies)."""
    return AuthorAugment(
        rotation_degrees=options.rotation_degrees if augment.rotation else 0.0,
        flip=augment.flip,
        scale_range=(options.scale_low, options.scale_high) if augment.scale else (1.0, 1.0),
        translate_std=options.translate_std,
        max_dropout=dropout,
        **authors,
    )


def scan_labels(scan: Scan) -> np.ndarray:
    """The scan's labels, IGNORE everywhere for an unlabelled (test) scan."""
    return np.full(len(scan.points), IGNORE, np.int64) if scan.labels is None else scan.labels


def check_backend(name: str) -> str:
    if name != AUTO and name not in BACKENDS:
        raise ConfigError(
            f"options.sparse_backend: {name!r}; choose one of {AUTO}, {', '.join(BACKENDS)}"
        )
    if name == "spconv" and not spconv_available():
        raise ConfigError(
            "options.sparse_backend=spconv: spconv is not installed (pip install -e '.[sparse]');"
            " use harness or auto"
        )
    return name


def check_volume(name: str, grid: list[int], low: list[float], high: list[float]) -> None:
    if len(grid) != 3 or min(grid) < 2:
        raise ConfigError(f"options.{name}: three cell counts of at least 2 each, got {grid}")
    if len(low) != 3 or len(high) != 3 or any(lo >= hi for lo, hi in zip(low, high)):
        raise ConfigError(
            f"options.min_volume, max_volume: three bounds each, min < max; got {low}, {high}"
        )


# What the score does with an original point outside the method's volume (options.outside)
OUTSIDE = {
    "clip": "clipped into the volume's edge cells and scored there",
    "nearest": "scored with the nearest point inside's prediction",
    "unscored": "left out of the score",
    "miss": "counted as a miss (a false negative of its class, a false positive of none)",
}


class SparseBackendModel(nn.Module):
    """The network built by `build(namespace)`. Under "auto" it is rebuilt on the backend of
    the device it is moved to (spconv on CUDA where installed, the harness's elsewhere); both
    backends store the same weights in the same layout, so they carry over."""

    def __init__(self, build: Callable[[object], nn.Module], requested: str):
        super().__init__()
        self.build, self.requested = build, check_backend(requested)
        self.backend = "harness" if requested == AUTO else requested
        self.net = build(sparse_modules(self.backend))

    def to(self, *args, **kwargs):
        device = torch._C._nn._parse_to(*args, **kwargs)[0]
        if (
            device is not None
            and self.requested == AUTO
            and default_backend(device) != self.backend
        ):
            state = self.net.state_dict()
            self.backend = default_backend(device)
            self.net = self.build(sparse_modules(self.backend))
            self.net.load_state_dict(state)
        return super().to(*args, **kwargs)

    def forward(self, *inputs):
        if self.backend == "spconv" and not _on_cuda(self.net):
            with spconv_cpu_threads():
                return self.net(*inputs)
        return self.net(*inputs)


def _on_cuda(model: nn.Module) -> bool:
    return any(p.is_cuda for p in model.parameters())


def voxel_loss(
    output: torch.Tensor,
    labels: torch.Tensor,
    unlabeled: bool,
    weights: torch.Tensor | None,
    lovasz_weight: float,
) -> torch.Tensor:
    """The authors' loss (both voxel methods): CE, class-weighted where `weights` says, plus
    `lovasz_weight` x Lovász-softmax over the classes present, on the labelled output
    positions; softmax and CE run over every output, the authors' "unlabelled" channel 0
    included where the model has it (their label 0 is their ignore index, so it is never a
    target). output (B, K, N), labels (B, N) in the split's classes or IGNORE."""
    logits = output.float().transpose(1, 2).reshape(-1, output.shape[1])
    flat = labels.reshape(-1)
    keep = flat != IGNORE
    if not keep.any():
        return logits.sum() * 0.0
    logits, targets = logits[keep], flat[keep] + int(unlabeled)
    weight = None if weights is None else weights.to(logits.device)
    ce = F.cross_entropy(logits, targets, weight=weight)
    return ce + lovasz_weight * lovasz_softmax(F.softmax(logits, dim=1), targets)


def outputs_of(split: Split, unlabeled: bool) -> int:
    """The model's outputs: the split's classes, after the authors' "unlabelled" one."""
    return len(split.classes) + int(unlabeled)


class VoxelPipeline(InputPipeline):
    """Batches of voxel samples, spconv's way (methods/voxel/batch.py). With an unlabelled
    output (options.unlabeled_output, the authors' 20 outputs on SemanticKITTI) it is channel
    0, as theirs: trained by the loss, never predicted (`logits` leaves it out)."""

    outside: str = "clip"
    outside_action: str  # what the input does with a point outside the volume (splits check)
    unlabeled: bool = False
    weights: torch.Tensor | None = None  # the CE's class weights (the unlabelled channel's 0)

    def logits(self, output: torch.Tensor) -> torch.Tensor:
        return output[:, int(self.unlabeled) :]

    def loss(self, output: torch.Tensor, batch: VoxelBatch) -> torch.Tensor:
        return voxel_loss(output, batch.labels, self.unlabeled, self.weights, self.lovasz_weight)

    def outside_points(self, scan: Scan) -> np.ndarray:
        """(M,) bool: the scan's points outside the method's volume, as read."""
        raise NotImplementedError

    def scored_labels(self, labels: np.ndarray, sample: VoxelSample) -> np.ndarray:
        if self.outside != "unscored" or sample.outside is None:
            return labels
        return np.where(sample.outside, IGNORE, labels)

    @property
    def outside_scored(self) -> str:
        """What the score does with a point outside the volume (splits check says it)."""
        return OUTSIDE[self.outside]

    @property
    def counts_misses(self) -> bool:
        return self.outside == "miss"

    def missed_points(self, sample: VoxelSample) -> np.ndarray | None:
        return sample.outside if self.counts_misses else None

    def collate(self, samples: list[VoxelSample]) -> VoxelBatch:
        return collate_voxels(samples)


class VoxelMethod(Method):
    official_parameters: int  # the authors' model at their SemanticKITTI configuration
    reads = ("model.depth", "model.channels", "augment.rotation", "augment.flip",
             "augment.scale", "optim.lovasz_weight")  # fmt: skip
    _built: SparseBackendModel | None = None

    def build_sparse_model(self, sp, config: RunConfig, split: Split) -> nn.Module:
        raise NotImplementedError

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        backend = self.options_of(config).sparse_backend
        with building(device):
            self._built = SparseBackendModel(
                lambda sp: self.build_sparse_model(sp, config, split), backend
            )
        return self._built

    def execution(self, config: RunConfig, device_type: str) -> dict:
        """The backend a run trains on; spconv is refused on a CPU before training: its CPU
        build computes a forward (export runs it) but has no backward (it asks torch.cuda)."""
        backend = self.options_of(config).sparse_backend
        if backend == "spconv" and device_type == "cpu":
            raise ConfigError(
                "options.sparse_backend=spconv: spconv cannot train on a CPU (its CPU build has "
                "no backward); use harness or auto there, or --device cuda (benchmarks/bench_sparse.py"
                " times its CPU forward)"
            )
        return {"sparse_backend": default_backend(device_type) if backend == AUTO else backend}

    def provenance(self) -> dict:
        facts = {"official_parameters": self.official_parameters}
        if self._built is not None:
            facts["sparse_backend"] = self._built.backend
        return facts
