"""What a method returns, checked where it enters the harness, whoever wrote the method.

A plug-in's pipeline owns its samples, batches and post-processing; the harness reads
what they give (labels, sample lengths, upsampling indices, point scores) and builds the
metric on it. Numpy does not refuse much of what a faulty pipeline gives: a negative index
reads from the end, one row of scores broadcasts over the whole scan, NaN argmaxes to class
0. Each of those would end as an ordinary record, so each is refused here, in one line
naming the method (and its distribution, for a plug-in) and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from harness import plugins
from harness.data.labels import IGNORE
from harness.errors import ConfigError

# The harness's own distribution: its methods are named without it.
HARNESS_DISTRIBUTION = "lidar-harness"


def method_origin(name: str) -> str:
    """`NAME`, or `NAME (distribution D V)` for a method another package declares."""
    entry = plugins.declared(plugins.METHODS).get(name)
    dist = entry.dist if entry is not None else None
    if dist is None or dist.name == HARNESS_DISTRIBUTION:
        return name
    return f"{name} (distribution {dist.name} {dist.version})"


def _described(value: object) -> str:
    if isinstance(value, (np.ndarray, torch.Tensor)):
        return f"{value.dtype} of shape {tuple(value.shape)}"
    return type(value).__name__


@dataclass(frozen=True)
class Boundary:
    """The checks of one run's method outputs; `method` as `method_origin` gives it."""

    method: str
    classes: int

    def _refuse(self, what: str) -> ConfigError:
        return ConfigError(f"method {self.method}: {what}")

    def training_labels(self, labels: object, logits_shape: tuple[int, ...]) -> None:
        """A training batch's `labels`: integer (B, N) training ids or IGNORE, one per
        output position of the logits (B, classes, N)."""
        expected = (logits_shape[0], logits_shape[2])
        if not (
            isinstance(labels, torch.Tensor)
            and not labels.is_floating_point()
            and labels.dtype != torch.bool
            and tuple(labels.shape) == expected
        ):
            raise self._refuse(
                f"the batch's labels are {_described(labels)}; expected integer training ids "
                f"of shape (batch, points) = {expected}"
            )
        low, high = int(labels.min()), int(labels.max())
        if low < IGNORE or high >= self.classes:
            raise self._refuse(
                f"the batch's labels run from {low} to {high}; expected training ids 0 to "
                f"{self.classes - 1} or {IGNORE} (ignored)"
            )

    def evaluation_sample(self, sample: object, points: int, positions: int) -> None:
        """One vote's sample: 1 to `positions` output positions (the logits' N) and, when
        it has one, an integer `upsample` naming one of them for each of the `points`."""
        length = len(sample)
        if not 1 <= length <= positions:
            raise self._refuse(
                f"an evaluation sample has {length} output positions; expected 1 to the "
                f"{positions} the batch's logits have"
            )
        upsample = getattr(sample, "upsample", None)
        if upsample is None:
            return
        if not (
            isinstance(upsample, np.ndarray)
            and upsample.dtype.kind in "iu"
            and upsample.shape == (points,)
        ):
            raise self._refuse(
                f"an evaluation sample's upsample is {_described(upsample)}; expected integer "
                f"indices of shape (points,) = ({points},), one per point of the scan"
            )
        if points and (int(upsample.min()) < 0 or int(upsample.max()) >= length):
            raise self._refuse(
                f"an evaluation sample's upsample runs from {int(upsample.min())} to "
                f"{int(upsample.max())}; expected output positions 0 to {length - 1}"
            )

    def point_scores(self, scores: object, points: int) -> None:
        """One vote's point scores after the pipeline's post-processing: finite floating
        (points, classes), one row per original point of the scan."""
        expected = (points, self.classes)
        if not (
            isinstance(scores, np.ndarray) and scores.dtype.kind == "f" and scores.shape == expected
        ):
            raise self._refuse(
                f"the point scores are {_described(scores)}; expected floating-point scores "
                f"of shape (points, classes) = {expected}, one row per point of the scan"
            )
        if not np.isfinite(scores).all():
            raise self._refuse("the point scores hold non-finite values (NaN or inf)")
