"""What a method makes of a scan: its input, its targets, and where each original point's
prediction comes from.

A method owns its input (planes, a range image, voxels): the pipeline turns a scan into
samples, samples into a batch, a batch into logits and a loss. The harness owns the rest —
which scans, their order and random draws, the scoring of every original point, the
metric — so every method is measured the same way. A sample is any object with
`__len__` (the model's output positions: points, pixels or voxels), `labels` (training
ids at those positions, IGNORE where none) and, for evaluation, `upsample`: for every
original point of the scan, the output position its prediction is read from.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from harness.config import AugmentConfig
from harness.data.augment import rotate_flip_scale
from harness.data.batch import Batch, collate
from harness.data.preprocess import PreprocessConfig, Sample, preprocess, voxelised_crop
from harness.data.scan import Scan
from harness.errors import ConfigError
from harness.train.losses import segmentation_loss


class InputPipeline(ABC):
    lovasz_weight: float = 1.0
    # Stage-wise training (harness/train/stages.py): the Stage each trains on, in order;
    # empty: one stage, on this pipeline's samples.
    stages: tuple = ()

    def stage(self, index: int) -> InputPipeline:
        """The pipeline whose training samples stage `index` trains on (evaluation is always
        this one's: the last stage's input)."""
        return self

    @abstractmethod
    def training_sample(self, scan: Scan, augment: AugmentConfig, rng: np.random.Generator):
        """The scan augmented and made into the model's input, with targets; every random
        draw comes from `rng` (seeded by the harness per run, epoch and item)."""

    @abstractmethod
    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None):
        """The scan as it is (`rng` None) or one test-time vote, with `upsample` set."""

    @abstractmethod
    def collate(self, samples: list) -> Any:
        """One batch with `.to(device, non_blocking)` and `.labels` (B, N), IGNORE-padded."""

    @abstractmethod
    def forward(self, model: torch.nn.Module, batch: Any) -> Any:
        """What the model returns for `batch` (logits, or logits with auxiliary outputs)."""

    def logits(self, output: Any) -> torch.Tensor:
        """(B, classes, N) logits over the output positions of `output`."""
        return output

    def prediction_logits(self, output: Any) -> torch.Tensor:
        """(B, K, N) what `point_scores` reads after a softmax over K: `logits`, unless a
        post-processing reads more outputs than the classes (CENet's k-NN, its unlabelled)."""
        return self.logits(output)

    def loss(self, output: Any, batch: Any) -> torch.Tensor:
        """The training loss; the harness's cross-entropy + Lovász unless the method's own."""
        return segmentation_loss(self.logits(output), batch.labels, self.lovasz_weight)

    def scored_labels(self, labels: np.ndarray, sample: Any) -> np.ndarray:
        """The labels the score counts, from the scan's and its unaugmented sample: all of
        them, unless the method leaves points unscored (IGNORE there)."""
        return labels

    counts_misses: bool = False  # whether `missed_points` can name a point

    def missed_points(self, sample: Any) -> np.ndarray | None:
        """(M,) bool: the original points the method gives no prediction, each scored as a
        miss (a false negative of its class, a false positive of none), from the scan's
        unaugmented sample; None: none (every point is predicted or unscored)."""
        return None

    def point_scores(self, probabilities: np.ndarray, sample: Any) -> np.ndarray:
        """(M, classes) scores of every original point from one vote's (K, N) probabilities
        (of `prediction_logits`): the output position `upsample` names (a post-processing
        overrides)."""
        return probabilities[:, : len(sample)].T[sample.upsample]


# The order of a training sample's steps. The authors' (WaffleIron's PCDataset, which
# 3PNet and WaffleAndRange keep): voxelise the scan as read, cut to max_points, rotate /
# flip / scale, crop to the box. The harness's first order: augment the whole scan, then
# voxelise, crop to the box and cut to max_points (other voxels, another crop).
TRAINING_ORDERS = ("voxelise-first", "augment-first")


@dataclass
class PlanePipeline(InputPipeline):
    """The WaffleIron family's input: voxel-subsampled points, their neighbours and their
    cells on each plane (harness/data/preprocess.py)."""

    preprocessing: PreprocessConfig
    lovasz_weight: float = 1.0
    training_order: str = "voxelise-first"

    def __post_init__(self) -> None:
        if self.training_order not in TRAINING_ORDERS:
            raise ConfigError(
                f"options.training_order: {self.training_order!r} is not one of "
                f"{', '.join(TRAINING_ORDERS)}"
            )

    def training_sample(
        self, scan: Scan, augment: AugmentConfig, rng: np.random.Generator
    ) -> Sample:
        if self.training_order == "augment-first":
            moved = rotate_flip_scale(scan, augment, rng)
            return preprocess(
                moved.scan, self.preprocessing, rng=rng, feature_points=moved.feature_points
            )
        kept = voxelised_crop(scan, self.preprocessing, rng)
        moved = rotate_flip_scale(scan.take(kept), augment, rng)
        sample = preprocess(moved.scan, self.preprocessing, rng=rng,
                            feature_points=moved.feature_points, voxelised=True)  # fmt: skip
        return replace(sample, kept=kept[sample.kept])  # indices into the scan as read

    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None) -> Sample:
        # Without a training rng, preprocess keeps every point: no crop, no dropping.
        if rng is None:
            return preprocess(scan, self.preprocessing, with_upsample=True)
        moved = rotate_flip_scale(scan, AugmentConfig(), rng)
        return preprocess(
            moved.scan, self.preprocessing, with_upsample=True, feature_points=moved.feature_points
        )

    def collate(self, samples: list[Sample]) -> Batch:
        return collate(samples)

    def forward(self, model: torch.nn.Module, batch: Batch) -> torch.Tensor:
        return model(batch.features, batch.cells, batch.occupied, batch.neighbors)
