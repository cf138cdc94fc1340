"""CENet's data flow: scans to normalised range images, pixel losses, points scored.

Training: the authors' augmentation, the range image, the labels of the pixels' points;
the loss is on pixels (the authors'). Evaluation: the unaugmented scan (or one test-time
vote: a random y mirror and z rotation, the authors have none), and for EVERY original
point the pixel it lands on (`upsample`), so points that share a pixel are all scored.
Their scores come from the authors' k-NN post-processing or, switched, from the pixel's
own prediction (plain projection).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.geometry import rotation_z
from harness.train.pipeline import InputPipeline
from harness.train.stages import Stage
from methods.rangeview.cenet_augment import AugmentSwitches, augment_scan
from methods.rangeview.cenet_loss import LossWeights, cenet_loss, target_channels
from methods.rangeview.knn import KnnParameters, knn_votes
from methods.rangeview.projection import (
    EMPTY,
    RangeGeometry,
    channel_image,
    pixel_labels,
    project,
    standardised,
)


@dataclass(frozen=True)
class SensorStatistics:
    means: tuple[float, ...]  # range, x, y, z, remission
    stds: tuple[float, ...]


@dataclass
class RangeSample:
    image: np.ndarray  # (5, H, W) float32, the network's input
    labels: np.ndarray  # (H * W,) int64 training ids, IGNORE on empty pixels
    range_image: np.ndarray  # (H, W) float32 range of each pixel's point, EMPTY if none
    upsample: np.ndarray | None = None  # (M,) pixel of every original point (evaluation)
    point_range: np.ndarray | None = None  # (M,) range of every original point (evaluation)

    def __len__(self) -> int:
        return self.labels.shape[0]


@dataclass
class RangeBatch:
    images: torch.Tensor  # (B, 5, H, W)
    labels: torch.Tensor  # (B, H * W) int64

    def to(self, device, non_blocking: bool = False) -> RangeBatch:
        return RangeBatch(
            self.images.to(device, non_blocking=non_blocking),
            self.labels.to(device, non_blocking=non_blocking),
        )


@dataclass(frozen=True)
class CENetData:
    """What the pipeline needs, resolved from the options and the split."""

    geometry: RangeGeometry
    statistics: SensorStatistics  # means 0 and stds 1: raw channels (empty pixels 0)
    augment: AugmentSwitches
    loss: LossWeights
    knn: KnnParameters | None  # None: each point takes its pixel's prediction
    unlabeled_channel: bool


def range_sample(scan: Scan, data: CENetData, with_points: bool) -> RangeSample:
    g = data.geometry
    image = project(scan.points, g)
    channels = channel_image(scan.points, scan.intensity, image)
    occupied = image.shown != EMPTY
    inputs = standardised(channels, occupied, data.statistics.means, data.statistics.stds)
    labels = (
        np.full(g.pixels, IGNORE, dtype=np.int64)
        if scan.labels is None
        else pixel_labels(scan.labels, image, IGNORE)
    )
    return RangeSample(
        image=inputs.reshape(-1, g.height, g.width),
        labels=labels,
        range_image=channels[0].reshape(g.height, g.width),
        upsample=image.pixel if with_points else None,
        point_range=image.depth if with_points else None,
    )


class CENetPipeline(InputPipeline):
    """`stages`: (stage, image columns) of a staged training, the last one's the width of
    `data` (what evaluation projects to); empty: one stage."""

    def __init__(self, data: CENetData, stages: tuple[tuple[Stage, int], ...] = ()):
        self.data = data
        self.stages = tuple(stage for stage, _ in stages)
        self.stage_widths = tuple(width for _, width in stages)

    def stage(self, index: int) -> CENetPipeline:
        geometry = replace(self.data.geometry, width=self.stage_widths[index])
        return CENetPipeline(replace(self.data, geometry=geometry))

    def training_sample(self, scan: Scan, augment, rng: np.random.Generator) -> RangeSample:
        return range_sample(
            augment_scan(scan, self.data.augment, rng), self.data, with_points=False
        )

    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None) -> RangeSample:
        if rng is not None:
            points = scan.points.astype(np.float64) @ rotation_z(rng.uniform(-np.pi, np.pi)).T
            if rng.random() < 0.5:
                points[:, 1] = -points[:, 1]
            scan = Scan(points.astype(np.float32), scan.intensity, scan.labels, scan.instances,
                        scan.source, scan.ring)  # fmt: skip
        return range_sample(scan, self.data, with_points=True)

    def collate(self, samples: list[RangeSample]) -> RangeBatch:
        return RangeBatch(
            torch.from_numpy(np.stack([s.image for s in samples])),
            torch.from_numpy(np.stack([s.labels for s in samples])),
        )

    def forward(self, model, batch: RangeBatch) -> tuple[torch.Tensor, ...]:
        return model(batch.images)

    def logits(self, output: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """The main head over the harness's classes, (B, classes, H * W)."""
        main = output[0]
        if self.data.unlabeled_channel:
            main = main[:, 1:]
        return main.flatten(2)

    def loss(self, output: tuple[torch.Tensor, ...], batch: RangeBatch) -> torch.Tensor:
        b, _, h, w = output[0].shape
        targets = target_channels(batch.labels.view(b, h, w), self.data.unlabeled_channel)
        return cenet_loss(output, targets, self.data.loss)

    def prediction_logits(self, output: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """The main head over every output, the unlabelled one (channel 0) included."""
        return output[0].flatten(2)

    def point_scores(self, probabilities: np.ndarray, sample: RangeSample) -> np.ndarray:
        """(M, classes): k-NN vote counts (the authors'), or the pixel's probabilities. As the
        authors, each pixel votes with its arg-max over every output; a pixel whose arg-max
        is the unlabelled output does not vote."""
        probabilities = np.asarray(probabilities)[:, : len(sample)]
        first = int(self.data.unlabeled_channel)  # where the harness's classes start
        if self.data.knn is None:
            return probabilities[first:].T[sample.upsample]
        h, w = sample.range_image.shape
        predicted = probabilities.argmax(axis=0).reshape(h, w)
        rows, columns = np.divmod(sample.upsample, w)
        return knn_votes(sample.range_image, predicted, rows, columns, sample.point_range,
                         probabilities.shape[0], self.data.knn)[:, first:]  # fmt: skip
