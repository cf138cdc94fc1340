"""Scoring a part: every original point of every scan predicted, test-time votes summed, the
confusion matrices of the part, per sequence and per distance bin (SPEC section 6).

The pipeline says where each original point's prediction is read from (`point_scores`);
what it gives is checked at the method boundary (harness/train/outputs.py). Scoring draws
from no random state of the training's, so validating cannot change a run's weights.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from harness.config import TUNING_PART, RunConfig
from harness.data.dataset import EvaluationSet, keep_items
from harness.data.splits import Split
from harness.errors import DataError, HarnessError
from harness.train.distance import BINS as DISTANCE_BINS
from harness.train.distance import distance_confusions
from harness.train.distributed import Distributed
from harness.train.loaders import loader_options
from harness.train.method import check_logits
from harness.train.metrics import (
    confusion_matrix,
    iou_per_class,
    miou_all_from_ious,
    split_misses,
)
from harness.train.outputs import Boundary


class _ListSampler(Sampler):
    def __init__(self, indices: list[int]):
        self.indices = indices

    def __iter__(self):
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


@dataclass
class Evaluation:
    confusion: np.ndarray  # (K, K) int64 over the whole part
    per_sequence: dict[str, np.ndarray]
    seconds: float
    per_distance: np.ndarray  # (bins, K, K) int64, harness/train/distance.py's bins
    # Per class of the truth, the points given no prediction (harness/train/metrics.py),
    # beside each matrix above; None where the method counts no misses.
    misses: np.ndarray | None = None  # (K,)
    misses_per_sequence: dict[str, np.ndarray] | None = None
    misses_per_distance: np.ndarray | None = None  # (bins, K)

    @property
    def miou_all(self) -> float:
        return 100 * miou_all_from_ious(iou_per_class(self.confusion, self.misses))


def scored_parts(split: Split) -> tuple[str, ...]:
    """Every labelled part but train and the tuning part, in the split's order: each is
    scored with the same weights."""
    skipped = ("train", TUNING_PART)
    return tuple(n for n, part in split.parts.items() if n not in skipped and part.labelled)


@torch.no_grad()
def iter_predictions(
    model: torch.nn.Module,
    dataset: EvaluationSet,
    config: RunConfig,
    device: torch.device,
    indices: list[int] | None = None,
    progress: bool = True,
    method: str = "?",
    workers: int | None = None,
):
    """(item, training-id prediction of every original point) for each scan of `dataset`;
    `method` names it when what its pipeline gives is refused (harness/train/outputs.py)."""
    model.eval()  # DropPath off, BatchNorm on running statistics, for every vote
    options = loader_options(config, device, training=False)
    if workers is not None:
        options["num_workers"] = workers
    loader = DataLoader(
        dataset,
        batch_size=max(config.train.batch_size, 1),
        sampler=_ListSampler(list(range(len(dataset))) if indices is None else indices),
        collate_fn=keep_items,
        **options,
        # Its own generator: scoring never draws from the training's random state, so
        # how often a run is validated cannot change its weights.
        generator=torch.Generator().manual_seed(0),
    )
    use_amp = config.train.amp and device.type == "cuda"
    pipeline = dataset.pipeline
    boundary = Boundary(method, len(dataset.split.classes))
    for items in tqdm(loader, desc="predicting", unit="batch", disable=not progress, leave=False):
        samples = [v for item in items for v in item.votes]
        batch = pipeline.collate(samples).to(device)
        with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
            output = pipeline.forward(model, batch)
            # the class logits are checked; the post-processing may read more outputs
            # (CENet's unlabelled one), and the point scores it makes are checked below
            checked, logits = pipeline.logits(output), pipeline.prediction_logits(output)
        positions = checked.shape[-1] if isinstance(checked, torch.Tensor) and checked.dim() else -1
        check_logits(checked, method, (len(samples), boundary.classes, positions))
        if not bool(torch.isfinite(logits).all()):  # one pass; NaN would argmax to class 0
            raise HarnessError(
                f"method {method}: the model's logits hold non-finite values (NaN or inf) in evaluation"
            )
        probabilities = torch.softmax(logits.float(), dim=1).cpu().numpy()
        position = 0
        for item in items:
            scores = _checked_scores(pipeline.point_scores, boundary, len(item.distances))
            votes = vote(probabilities[position : position + len(item.votes)], item.votes, scores)
            position += len(item.votes)
            yield item, votes.argmax(axis=1)


def scored_prediction(pipeline, item, predicted: np.ndarray, num_classes: int):
    """(truth, prediction) of one scan as the score counts them: the truth IGNORE where the
    pipeline leaves a point unscored, the prediction K (one past the classes) where it
    misses one."""
    truth = pipeline.scored_labels(item.labels, item.votes[0])
    missed = pipeline.missed_points(item.votes[0])
    if missed is not None:
        predicted = np.where(missed, num_classes, predicted)
    return truth, predicted


def evaluate(
    model: torch.nn.Module,
    dataset: EvaluationSet,
    config: RunConfig,
    device: torch.device,
    progress: bool = True,
    ddp: Distributed | None = None,
    method: str = "?",
) -> Evaluation:
    """Score every original point of every scan (nearest kept point's prediction). A point
    the pipeline misses (`missed_points`) is counted as predicted K, one column past the
    classes, which the Evaluation holds apart as its misses."""
    ddp = ddp or Distributed()
    start = time.perf_counter()
    num_classes = len(dataset.split.classes)
    pipeline = dataset.pipeline
    width = num_classes + int(pipeline.counts_misses)
    per_sequence: dict[str, np.ndarray] = {}
    per_distance = np.zeros((len(DISTANCE_BINS), width, width), np.int64)
    indices = list(range(ddp.rank, len(dataset), ddp.world))
    for item, predicted in iter_predictions(model, dataset, config, device, indices, progress,
                                            method):  # fmt: skip
        if item.labels is None:
            raise DataError(
                f"{dataset.root}/{item.ref.sequence}",
                f"scan {item.ref.frame} of a labelled part has no label file",
            )
        truth, predicted = scored_prediction(pipeline, item, predicted, num_classes)
        cm = confusion_matrix(truth, predicted, width)
        per_sequence[item.ref.sequence] = per_sequence.get(item.ref.sequence, 0) + cm
        per_distance += distance_confusions(truth, predicted, item.distances, width)
    sequences = sorted({ref.sequence for ref in dataset.frames})
    stacked = np.stack([per_sequence.get(s, np.zeros((width, width), np.int64)) for s in sequences])
    stacked, per_distance = ddp.sum(stacked), ddp.sum(per_distance)
    if not stacked.sum():  # every label unlabelled (ignored): an mIoU of 0 would mean nothing
        raise DataError(
            dataset.root,
            f"sequences {', '.join(sequences)} of split {dataset.split.name}: no labelled "
            "point to score (every label is an ignored class)",
        )
    return from_matrices(sequences, stacked, per_distance, time.perf_counter() - start,
                       pipeline.counts_misses)  # fmt: skip


def from_matrices(
    sequences: list[str], stacked: np.ndarray, per_distance: np.ndarray, seconds: float,
    misses: bool,
) -> Evaluation:  # fmt: skip
    """The Evaluation of per-sequence (S, W, W) and per-bin matrices, W = K + 1 where
    `misses` (their last column the misses: harness/train/metrics.py's split_misses)."""
    missed_sequence = missed_distance = None
    if misses:
        stacked, missed_sequence = split_misses(stacked)
        per_distance, missed_distance = split_misses(per_distance)
    return Evaluation(
        confusion=stacked.sum(axis=0),
        per_sequence={s: stacked[i] for i, s in enumerate(sequences)},
        seconds=seconds,
        per_distance=per_distance,
        misses=None if missed_sequence is None else missed_sequence.sum(axis=0),
        misses_per_sequence=None
        if missed_sequence is None
        else {s: missed_sequence[i] for i, s in enumerate(sequences)},
        misses_per_distance=missed_distance,
    )


def vote(probabilities: np.ndarray, votes: list, point_scores) -> np.ndarray:
    """Sum over test-time votes of each original point's class probabilities, (M, K).

    probabilities: (V, K, N) for the V votes of one scan; `point_scores(p, sample)` gives
    every original point its scores in one vote (the pipeline's: its upsampling index)."""
    scores = [point_scores(p, sample) for p, sample in zip(probabilities, votes)]
    return np.sum(scores, axis=0, dtype=np.float64)


def _checked_scores(point_scores, boundary: Boundary, points: int):
    """The pipeline's `point_scores` for a scan of `points` points, its sample and its
    result checked at the boundary (a pass over the indices and the scores, small beside
    the forward that made them)."""

    def checked(probabilities: np.ndarray, sample) -> np.ndarray:
        boundary.evaluation_sample(sample, points, probabilities.shape[1])
        scores = point_scores(probabilities, sample)
        boundary.point_scores(scores, points)
        return scores

    return checked
