"""Five ways to break the harness that a regression on the toy split must catch.

Each is a patch applied for one `harness run` in this process (the loader's workers are
forked and inherit it): the model's logits made constant, the labels shuffled, the backbone
removed, the Lovász term dropped from the loss, the label map shifted by one class.
tests/test_regression_toy.py trains 3PNet under each and asserts that its checks fail.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from harness.data.labels import IGNORE, LabelMap
from harness.data.readers import Dataset
from harness.train import pipeline
from methods.waffleiron import segmenter


def constant_logits(patch: pytest.MonkeyPatch) -> None:
    """Every point gets the same logits (the classifier's bias, which still trains)."""

    def forward(self, features, cells, occupied, neighbors):
        bias = self.classif.bias.view(1, -1, 1)
        return bias.expand(features.shape[0], -1, features.shape[-1]).contiguous()

    patch.setattr(segmenter.Segmenter, "forward", forward)


def shuffled_labels(patch: pytest.MonkeyPatch) -> None:
    """Each scan's labels permuted among its points (a fixed permutation per scan size)."""
    read = Dataset.read

    def shuffled(self, *args, **kwargs):
        scan = read(self, *args, **kwargs)
        if scan.labels is not None:
            order = np.random.default_rng(len(scan.labels)).permutation(len(scan.labels))
            scan.labels[:] = scan.labels[order]
        return scan

    patch.setattr(Dataset, "read", shuffled)


def no_backbone(patch: pytest.MonkeyPatch) -> None:
    """The backbone hands its input tokens back: the embedding and the classifier alone."""
    patch.setattr(segmenter.Backbone, "forward", lambda self, tokens, cells, occupied: tokens)


def no_lovasz(patch: pytest.MonkeyPatch) -> None:
    """The loss is cross-entropy alone, whatever the recipe's Lovász weight."""
    loss = pipeline.segmentation_loss
    patch.setattr(
        pipeline, "segmentation_loss", lambda logits, labels, weight: loss(logits, labels, 0.0)
    )


def label_map_off_by_one(patch: pytest.MonkeyPatch) -> None:
    """Every raw id mapped to the training id after its own (the last wraps to the first)."""
    to_train = LabelMap.to_train

    def shifted(self, raw, source):
        ids = to_train(self, raw, source)
        return np.where(ids == IGNORE, ids, (ids + 1) % self.num_classes)

    patch.setattr(LabelMap, "to_train", shifted)


BREAKAGES: dict[str, Callable[[pytest.MonkeyPatch], None]] = {
    "constant logits": constant_logits,
    "labels shuffled": shuffled_labels,
    "backbone removed": no_backbone,
    "Lovász term removed": no_lovasz,
    "label map off by one class": label_map_off_by_one,
}
