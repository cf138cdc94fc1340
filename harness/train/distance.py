"""Scores by distance from the sensor: one confusion matrix per distance bin.

The bins follow the SemanticKITTI API's evaluation by distance (evaluate_semantics_by_distance.py):
the distance of a point is the Euclidean norm of its x, y, z in the sensor frame (not the
horizontal range; harness/data/scan.py's Scan.distances), in 10 m steps up to 50 m. Two choices differ from that script, so that the
bins partition every scored point and their matrices sum to the part's own (which a record
reader checks): each bin holds its lower edge and not its upper one, [0, 10), [10, 20), ...,
[40, 50) (the API keeps both edges out, so a point exactly at 10 m is in no bin, and it drops
points at 0 m), and a last bin holds everything from 50 m on (the API scores none of them).

A bin's mIoU is the mean of the IoUs it defines (a class with no point in the bin, in truth or
prediction, has no IoU there): a class that is simply absent beyond 50 m must not read as a miss
(the API's mean counts it 0), and a bin with no point at all has no mIoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.data.labels import IGNORE
from harness.train.metrics import iou_per_class, miou_present_from_ious

EDGES_M = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0)  # lower edges; the last bin is open above


@dataclass(frozen=True)
class DistanceBin:
    lower_m: float
    upper_m: float | None  # None: no upper edge

    @property
    def name(self) -> str:
        """Its name in records and tables: '0-10', ..., '>=50' (metres)."""
        if self.upper_m is None:
            return f">={self.lower_m:g}"
        return f"{self.lower_m:g}-{self.upper_m:g}"


BINS = tuple(DistanceBin(lo, hi) for lo, hi in zip(EDGES_M, (*EDGES_M[1:], None)))


def bin_index(distances: np.ndarray) -> np.ndarray:
    """(N,) int64 index into BINS of each distance (a distance on an edge: the upper bin)."""
    return np.searchsorted(np.asarray(EDGES_M[1:]), distances, side="right").astype(np.int64)


def distance_confusions(
    truth: np.ndarray, predicted: np.ndarray, distances: np.ndarray, num_classes: int
) -> np.ndarray:
    """(len(BINS), K, K) int64: each bin's confusion matrix (rows = ground truth, columns =
    prediction), IGNORE truth skipped as in harness/train/metrics.py's confusion_matrix."""
    truth, predicted = np.asarray(truth, np.int64).ravel(), np.asarray(predicted, np.int64).ravel()
    distances = np.asarray(distances).ravel()
    if not truth.shape == predicted.shape == distances.shape:
        raise ValueError(
            f"{len(truth)} labels, {len(predicted)} predictions and {len(distances)} distances"
        )
    keep = truth != IGNORE
    truth, predicted, bins = truth[keep], predicted[keep], bin_index(distances[keep])
    for what, ids in (("ground truth", truth), ("predictions", predicted)):
        if ids.size and (ids.min() < 0 or ids.max() >= num_classes):
            raise ValueError(f"{what} outside 0..{num_classes - 1}")
    k2 = num_classes * num_classes
    flat = np.bincount(bins * k2 + truth * num_classes + predicted, minlength=len(BINS) * k2)
    return flat.reshape(len(BINS), num_classes, num_classes).astype(np.int64)


def summarise_bins(
    confusions: np.ndarray, classes: tuple[str, ...], misses: np.ndarray | None = None
) -> list[dict]:
    """What a record stores per bin, JSON-ready: its edges, confusion matrix, its misses per
    class where counted ((bins, K) `misses`, harness/train/metrics.py), per-class IoU in %
    (None where undefined) and mIoU over the defined IoUs (None where none is)."""
    if len(confusions) != len(BINS):
        raise ValueError(f"{len(confusions)} distance matrices for {len(BINS)} bins")
    out = []
    for i, (b, cm) in enumerate(zip(BINS, confusions)):
        missed = None if misses is None else np.asarray(misses[i], dtype=np.int64)
        ious = iou_per_class(cm, missed)
        miou = miou_present_from_ious(ious)
        out.append({
            "bin": b.name, "lower_m": b.lower_m, "upper_m": b.upper_m,
            "confusion": np.asarray(cm, dtype=np.int64).tolist(),
            **({} if missed is None else {"misses": missed.tolist()}),
            "iou": {n: None if np.isnan(v) else round(100 * float(v), 4) for n, v in zip(classes, ious)},
            "miou_present": None if np.isnan(miou) else round(100 * miou, 4),
        })  # fmt: skip
    return out
