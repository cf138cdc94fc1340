"""Confusion matrices, per-class IoU and the two mIoU conventions (SPEC section 6).

miou_all:     mean over all classes, an undefined IoU (0/0) counting 0 — the paper's
              tables, where a class absent from training shows as a cross and counts 0.
miou_present: mean over classes whose IoU is defined (nanmean) — the official code.

A miss (a point the method gives no prediction, as the SemanticKITTI test server counts a
point outside a method's volume) is a false negative of its true class and a false positive
of none: it has no column in a (K, K) matrix, so it is counted apart, per class of its
truth (`misses`), and adds to that class's union only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.data.labels import IGNORE


def confusion_matrix(truth: np.ndarray, predicted: np.ndarray, num_classes: int) -> np.ndarray:
    """int64 (K, K), rows = ground truth, columns = prediction; IGNORE truth is skipped."""
    truth = np.asarray(truth, dtype=np.int64).ravel()
    predicted = np.asarray(predicted, dtype=np.int64).ravel()
    if truth.shape != predicted.shape:
        raise ValueError(f"{len(truth)} labels but {len(predicted)} predictions")
    keep = truth != IGNORE
    truth, predicted = truth[keep], predicted[keep]
    if truth.size and (truth.max() >= num_classes or truth.min() < 0):
        raise ValueError(f"ground truth outside 0..{num_classes - 1}")
    if predicted.size and (predicted.max() >= num_classes or predicted.min() < 0):
        raise ValueError(f"predictions outside 0..{num_classes - 1}")
    flat = np.bincount(truth * num_classes + predicted, minlength=num_classes * num_classes)
    return flat.reshape(num_classes, num_classes).astype(np.int64)


def split_misses(wide: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., K, K) confusion and (..., K) misses of (..., K + 1, K + 1) matrices whose last
    column counts the points predicted MISS_ID = K (the last row, truth K, is empty)."""
    return wide[..., :-1, :-1], wide[..., :-1, -1]


def iou_per_class(cm: np.ndarray, misses: np.ndarray | None = None) -> np.ndarray:
    """TP / (TP + FP + FN + misses) per class; NaN where the denominator is 0."""
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    union = cm.sum(axis=0) + cm.sum(axis=1) - tp
    if misses is not None:
        union = union + np.asarray(misses, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def miou_all_from_ious(ious: np.ndarray) -> float:
    return float(np.mean(np.nan_to_num(np.asarray(ious, dtype=np.float64), nan=0.0)))


def miou_present_from_ious(ious: np.ndarray) -> float:
    ious = np.asarray(ious, dtype=np.float64)
    return float(np.nanmean(ious)) if np.isfinite(ious).any() else float("nan")


@dataclass(frozen=True)
class ClassFlags:
    in_train: bool
    in_eval_truth: bool
    predicted: bool


def class_flags(
    cm: np.ndarray, train_points: np.ndarray, misses: np.ndarray | None = None
) -> list[ClassFlags]:
    cm = np.asarray(cm)
    truth = cm.sum(axis=1) + (0 if misses is None else np.asarray(misses))
    return [
        ClassFlags(bool(train_points[c] > 0), bool(truth[c] > 0), bool(cm[:, c].sum() > 0))
        for c in range(cm.shape[0])
    ]


def summarise(
    cm: np.ndarray,
    class_names: tuple[str, ...],
    train_points: np.ndarray,
    misses: np.ndarray | None = None,
) -> dict:
    """Everything a record stores about one confusion matrix and its misses (None: the
    method counts none), JSON-ready (IoU in %)."""
    ious = iou_per_class(cm, misses)
    flags = class_flags(cm, train_points, misses)
    return {
        "iou": {
            n: (None if np.isnan(v) else round(100 * float(v), 4))
            for n, v in zip(class_names, ious)
        },
        "miou_all": round(100 * miou_all_from_ious(ious), 4),
        "miou_present": round(100 * miou_present_from_ious(ious), 4),
        "class_flags": {
            n: {"in_train": f.in_train, "in_eval_truth": f.in_eval_truth, "predicted": f.predicted}
            for n, f in zip(class_names, flags)
        },
    }
