"""FRNet as a harness method: its options, its input pipeline and its losses.

The model is methods/rangeview/frnet_model.py, the NumPy data path methods/rangeview/frnet_projection.py.
Training follows the authors' SemanticKITTI pipeline: random flips of x and y, rotation,
scale and translation, FrustumMix and InstanceCopy with a second scan, RangeInterpolation
on a 64 x 2048 image; the loss is CE on the points plus, for each of the four auxiliary
frustum heads, CE + 1.5 Lovász + 1.0 boundary loss on the frustum labels. Every original
point is an output position (the authors train and predict on all points; the
interpolated ones are appended after them and not scored).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from harness.config import (
    AT_LEAST_ONE,
    DEGREES,
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    AugmentConfig,
    Range,
    RunConfig,
)  # fmt: skip
from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.geometry import rotation_z
from harness.train.losses import lovasz_softmax
from harness.train.method import CPU, Method, building
from harness.train.pipeline import InputPipeline
from methods.rangeview.frnet_model import FRNetOutput, FrustumRangeNet
from methods.rangeview.frnet_projection import (
    RangeView,
    frustum_cells,
    frustum_labels,
    frustum_mix,
    instance_copy,
    range_interpolation,
)

# The authors' InstanceCopy classes (SemanticKITTI ids 1-7, 11, 15, 17, 18), by name.
KITTI_INSTANCE_CLASSES = ("bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
                          "motorcyclist", "other-ground", "trunk", "pole", "traffic-sign")  # fmt: skip
POSTPROCESSING = ("point-head", "frustum")
SENSOR_COLUMNS = {"semantickitti": 2048, "pandaset": 1800}


@dataclass(frozen=True)
class FRNetOptions:
    """FRNet's own settings, the authors' SemanticKITTI values as defaults."""

    height: int = 64  # frustum (range) image rows
    width: int = 512  # frustum image columns
    fov_up: float | None = None  # degrees; None: the split's range_image.fov_up (KITTI: 3.0)
    fov_down: float | None = None  # degrees; None: the split's range_image.fov_down (KITTI: -25.0)
    # RangeInterpolation's image width, 0: no interpolated points; None: the sensor's azimuth
    # steps (SemanticKITTI's HDL-64: 2,048, the authors' value; PandaSet's Pandar64: 1,800).
    interpolation_width: int | None = None
    frustum_mix: bool = True  # FrustumMix with a second training scan (p = 1)
    frustum_mix_bands: list[int] = field(
        default_factory=lambda: [3, 4, 5, 6]
    )  # FrustumMix's row band counts
    instance_copy: bool = True  # InstanceCopy from a second training scan (p = 1)
    # InstanceCopy's classes by name; a name the split lacks is skipped (PandaSet keeps 6 of 11).
    instance_copy_classes: list[str] = field(default_factory=lambda: list(KITTI_INSTANCE_CLASSES))
    # Training positions kept (a uniform draw after interpolation; None: every point, as the
    # authors). Only the CPU recipes set it; evaluation always predicts every point.
    max_train_points: int | None = None
    scale_range: float = 0.05  # GlobalRotScaleTrans: scale in 1 +- this
    translation_std: float = 0.1  # metres, per axis
    lovasz_weight: float = 1.5  # per auxiliary head
    boundary_weight: float = 1.0  # per auxiliary head
    # mmdet's CrossEntropyLoss averages over every position, the unlabelled (zero loss) too.
    ce_over_all_positions: bool = True
    # "point-head": FRNet's decode head predicts each point; "frustum": each point takes the
    # prediction of its frustum (the first auxiliary head's pixel), like nearest-pixel upsampling.
    postprocessing: str = "point-head"
    compression: int = 16  # frustum feature channels entering the backbone
    bn_eps: float = 1e-3  # every BatchNorm (the authors' SyncBN)
    bn_momentum: float = 0.01  # the authors' (for 50,000 iterations); short CPU runs need 0.1
    # The range of each number (harness/config.py option_ranges); the backbone's stride of
    # 8 asks for at least 8 rows and columns (and multiples of 8, __post_init__).
    RANGES: ClassVar[dict[str, Range]] = {
        "height": Range(8), "width": Range(8), "fov_up": DEGREES, "fov_down": DEGREES,
        "interpolation_width": NON_NEGATIVE, "frustum_mix_bands": AT_LEAST_ONE,
        "max_train_points": AT_LEAST_ONE, "scale_range": Range(0, 1, high_open=True),
        "translation_std": NON_NEGATIVE, "lovasz_weight": NON_NEGATIVE,
        "boundary_weight": NON_NEGATIVE, "compression": AT_LEAST_ONE, "bn_eps": POSITIVE,
        "bn_momentum": FRACTION,
    }  # fmt: skip

    def __post_init__(self):
        if self.postprocessing not in POSTPROCESSING:
            raise ConfigError(
                f"options.postprocessing: expected one of {POSTPROCESSING}, got {self.postprocessing!r}"
            )
        if self.height % 8 or self.width % 8:
            raise ConfigError(f"options.height, options.width: must be multiples of 8 (the backbone's stride), "
                              f"got {self.height} x {self.width}")  # fmt: skip


def range_view(options: FRNetOptions, split: Split, width: int | None = None) -> RangeView:
    up = split.range_fov_up if options.fov_up is None else options.fov_up
    down = split.range_fov_down if options.fov_down is None else options.fov_down
    return RangeView(options.height, width or options.width, up, down)


def authors_flip_rotate_scale(points: np.ndarray, augment: AugmentConfig, options: FRNetOptions,
                              rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """RandomFlip3D (y and x each negated with p = 1/2) then GlobalRotScaleTrans (z rotation
    in [-pi, pi], scale, Gaussian translation), each step switched by the harness's augment keys."""
    xyz = points[:, :3].astype(np.float64)
    if augment.flip:
        xyz[:, 1] *= -1 if rng.random() < 0.5 else 1
        xyz[:, 0] *= -1 if rng.random() < 0.5 else 1
    if augment.rotation:
        xyz = xyz @ rotation_z(rng.uniform(-np.pi, np.pi)).T
    if augment.scale:
        xyz *= rng.uniform(1 - options.scale_range, 1 + options.scale_range)
        xyz += rng.normal(0.0, options.translation_std, size=3)
    return np.concatenate([xyz.astype(np.float32), points[:, 3:]], axis=1)


@dataclass
class FrustumSample:
    """The scan's points then the interpolated ones; `upsample` maps each original point to
    its own position."""

    points: np.ndarray  # (P, 4) x, y, z, intensity
    rows: np.ndarray  # (P,) frustum row
    columns: np.ndarray  # (P,) frustum column
    labels: np.ndarray  # (P,) training ids, IGNORE where none
    pixel_labels: np.ndarray  # (H, W) frustum labels; classes = unlabelled or empty
    upsample: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class FrustumBatch:
    points: torch.Tensor  # (sum P, 4)
    coors: torch.Tensor  # (sum P, 3) batch, row, column
    labels: torch.Tensor  # (B, N) IGNORE on padding
    pixel_labels: torch.Tensor  # (B, H, W)
    sizes: tuple[int, ...]

    def to(self, device, non_blocking: bool = False) -> FrustumBatch:
        move = {"device": device, "non_blocking": non_blocking}
        return FrustumBatch(self.points.to(**move), self.coors.to(**move), self.labels.to(**move),
                            self.pixel_labels.to(**move), self.sizes)  # fmt: skip


@dataclass
class FRNetResult:
    output: FRNetOutput
    batch: FrustumBatch


def boundary_loss(logits: torch.Tensor, target: torch.Tensor, kernel: int = 3) -> torch.Tensor:
    """1 - boundary F1 per class and image, averaged (Bokhovkin & Burnaev 2019, as FRNet uses
    it): a class's boundary is where a 3x3 max-pool of its complement exceeds the complement,
    on the softmax and on the one-hot target. logits (B, C, H, W), target (B, H, W) in [0, C)."""
    probabilities = F.softmax(logits, dim=1)
    one_hot = F.one_hot(target, logits.shape[1]).permute(0, 3, 1, 2).to(probabilities.dtype)

    def edges(maps):
        return F.max_pool2d(1 - maps, kernel, stride=1, padding=(kernel - 1) // 2) - (1 - maps)

    predicted, truth = edges(probabilities).flatten(2), edges(one_hot).flatten(2)
    overlap = (predicted * truth).sum(2)
    precision = overlap / (predicted.sum(2) + 1e-7)
    recall = overlap / (truth.sum(2) + 1e-7)
    return (1 - 2 * precision * recall / (precision + recall + 1e-7)).mean()


def cross_entropy(
    logits: torch.Tensor, labels: torch.Tensor, unlabelled: int, over_all: bool
) -> torch.Tensor:
    """CE ignoring `unlabelled`; over_all: the sum divided by every position (mmdet's mean)."""
    if not over_all:
        keep = labels != unlabelled
        return F.cross_entropy(logits[keep], labels[keep]) if keep.any() else logits.sum() * 0.0
    return F.cross_entropy(logits, labels, ignore_index=unlabelled, reduction="sum") / max(
        labels.numel(), 1
    )


class FRNetPipeline(InputPipeline):
    """Scans -> FrustumSamples -> FrustumBatch -> FRNet, and FRNet's losses. `partner_scans`:
    how many other scans of the training part the training set hands training_sample, each
    drawn with the item's rng: FrustumMix and InstanceCopy each mix in a scan of its own
    draw, augmented on its own, as the authors' transforms do."""

    def __init__(self, options: FRNetOptions, split: Split, num_classes: int):
        self.options, self.split, self.num_classes = options, split, num_classes
        self.partner_scans = int(options.frustum_mix) + int(options.instance_copy)
        self.view = range_view(options, split)
        self.interpolation_width = (SENSOR_COLUMNS[split.dataset] if options.interpolation_width is None
                                    else options.interpolation_width)  # fmt: skip
        self.fine_view = range_view(options, split, self.interpolation_width or None)
        self.copy_ids = tuple(
            split.classes.index(n) for n in options.instance_copy_classes if n in split.classes
        )

    def _sample(
        self, points: np.ndarray, labels: np.ndarray | None, original: int,
        rng: np.random.Generator | None = None,
    ) -> FrustumSample:  # fmt: skip
        if labels is None:
            labels = np.full(len(points), IGNORE, dtype=np.int64)
        if self.interpolation_width:
            extra = range_interpolation(points, labels, self.fine_view)
            points = np.concatenate([points, extra.points])
            labels = np.concatenate([labels, extra.labels])
        limit = self.options.max_train_points
        if rng is not None and limit is not None and len(points) > limit:
            keep = np.sort(rng.choice(len(points), limit, replace=False))
            points, labels, original = points[keep], labels[keep], limit
        rows, columns = frustum_cells(points, self.view)
        pixels = frustum_labels(
            rows, columns, labels, self.view.height, self.view.width, self.num_classes
        )
        return FrustumSample(
            points, rows, columns, labels, pixels, np.arange(original, dtype=np.int64)
        )

    def training_sample(self, scan: Scan, augment: AugmentConfig, rng: np.random.Generator,
                        others: list[Scan] = ()) -> FrustumSample:  # fmt: skip
        """The scan augmented, then FrustumMix with `others`' first scan and InstanceCopy
        from the next one (each augmented as the scan), as far as the options enable them."""
        points = authors_flip_rotate_scale(stacked(scan), augment, self.options, rng)
        labels = _labels(scan)
        partners = iter(others)
        for enabled, mix in ((self.options.frustum_mix, self._frustum_mix),
                             (self.options.instance_copy, self._instance_copy)):  # fmt: skip
            other = next(partners, None) if enabled else None
            if other is not None and other.labels is not None and scan.labels is not None:
                partner = authors_flip_rotate_scale(stacked(other), augment, self.options, rng)
                points, labels = mix(points, labels, partner, other.labels, rng)
        return self._sample(points, labels, len(points), rng)

    def _frustum_mix(self, points, labels, partner, partner_labels, rng):
        return frustum_mix(points, labels, partner, partner_labels, self.view,
                           self.options.frustum_mix_bands, rng)  # fmt: skip

    def _instance_copy(self, points, labels, partner, partner_labels, rng):
        return instance_copy(points, labels, partner, partner_labels, self.copy_ids)

    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None) -> FrustumSample:
        points = stacked(scan)
        if rng is not None:
            points = authors_flip_rotate_scale(points, AugmentConfig(), self.options, rng)
        return self._sample(points, scan.labels, len(scan))

    def collate(self, samples: list[FrustumSample]) -> FrustumBatch:
        sizes = tuple(len(s) for s in samples)
        labels = np.full((len(samples), max(sizes)), IGNORE, dtype=np.int64)
        for b, s in enumerate(samples):
            labels[b, : len(s)] = s.labels
        coors = np.concatenate(
            [np.stack([np.full(len(s), b), s.rows, s.columns], 1) for b, s in enumerate(samples)]
        )
        return FrustumBatch(torch.from_numpy(np.concatenate([s.points for s in samples])), torch.from_numpy(coors),
                            torch.from_numpy(labels), torch.from_numpy(np.stack([s.pixel_labels for s in samples])),
                            sizes)  # fmt: skip

    def forward(self, model: nn.Module, batch: FrustumBatch) -> FRNetResult:
        return FRNetResult(model(batch.points, batch.coors, len(batch.sizes)), batch)

    def point_logits(self, result: FRNetResult) -> torch.Tensor:
        """(sum P, classes + 1) at every point, from the head `postprocessing` names."""
        if self.options.postprocessing == "point-head":
            return result.output.point_logits
        coors = result.batch.coors
        return result.output.frustum_logits[0].permute(0, 2, 3, 1)[
            coors[:, 0], coors[:, 1], coors[:, 2]
        ]

    def logits(self, result: FRNetResult) -> torch.Tensor:
        """(B, classes, N): the harness's classes only, zero on padding."""
        flat = self.point_logits(result)[:, : self.num_classes]
        sizes, width = result.batch.sizes, result.batch.labels.shape[1]
        parts = torch.split(flat, list(sizes))
        return torch.stack([F.pad(p, (0, 0, 0, width - len(p))) for p in parts]).transpose(1, 2)

    def loss(self, result: FRNetResult, batch: FrustumBatch) -> torch.Tensor:
        o, c = self.options, self.num_classes
        point_labels = torch.cat([row[:n] for row, n in zip(batch.labels, batch.sizes)])
        point_labels = torch.where(point_labels == IGNORE, c, point_labels)
        total = cross_entropy(
            result.output.point_logits.float(), point_labels, c, o.ce_over_all_positions
        )
        pixels = batch.pixel_labels
        for logits in result.output.frustum_logits:
            logits = logits.float()
            total = total + cross_entropy(logits, pixels, c, o.ce_over_all_positions)
            flat = logits.permute(0, 2, 3, 1).reshape(-1, c + 1)
            keep = pixels.reshape(-1) != c
            if o.lovasz_weight and keep.any():
                total = total + o.lovasz_weight * lovasz_softmax(
                    F.softmax(flat, dim=1)[keep], pixels.reshape(-1)[keep]
                )
            if o.boundary_weight:
                total = total + o.boundary_weight * boundary_loss(logits, pixels)
        return total


def stacked(scan: Scan) -> np.ndarray:
    return np.concatenate([scan.points, scan.intensity[:, None]], axis=1).astype(np.float32)


def _labels(scan: Scan) -> np.ndarray:
    return scan.labels if scan.labels is not None else np.full(len(scan), IGNORE, dtype=np.int64)


def build_frnet(config: RunConfig, split: Split, options: FRNetOptions) -> FrustumRangeNet:
    """FRNet for `split`: the harness's classes plus the authors' unlabelled output."""
    m = config.model
    return FrustumRangeNet(len(split.classes) + 1, m.channels, m.depth, (options.height, options.width),
                 options.compression, options.bn_eps, options.bn_momentum)  # fmt: skip


class FRNet(Method):
    name = "frnet"
    summary = "FRNet (Xu et al. 2023): frustum-range network, per-point head over 64 x 512 frusta (ResNet-34, C=128)"
    recipe = "methods:recipes/frnet.yaml"
    options = FRNetOptions
    # Its own crop, field of view and losses are options; of the shared settings, these.
    reads = ("model.depth", "model.channels", "augment.rotation", "augment.flip", "augment.scale")

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        with building(device):
            return build_frnet(config, split, self.options_of(config))

    def pipeline(self, config: RunConfig, split: Split) -> FRNetPipeline:
        return FRNetPipeline(self.options_of(config), split, len(split.classes))

    def scoring_for(self, config: RunConfig) -> str:
        if self.options_of(config).postprocessing == "point-head":
            return "FRNet's point head"
        return "its frustum's prediction (first frustum head)"
