"""The one mIoU every report of runs uses: the paper tables' (SPEC section 6).

A cell is a class's IoU in % to one decimal, or \\xmark where the class has no training point,
and the row's mIoU is the mean of the printed cells with \\xmark counting 0. Best of N, mean ±
std, the tests between methods, `harness results`, the summary, the figures and the tables
all rank and average this number, so the "best of 5" row is the best run of the table's own
convention. The record's `miou_all` (an undefined IoU counting 0, an absent class's chance
hits counted) and `miou_present` (the official code's nanmean) are stored beside it and shown
by name where asked.
"""

from __future__ import annotations

TABLE_MIOU = "miou"  # its column name in the long results table


def table_values(scores: dict, classes: list[str]) -> list[float | None]:
    """Per-class IoU (%) as a table prints it: None (\\xmark) where absent from training."""
    return [
        None if not scores["class_flags"][c]["in_train"] else float(scores["iou"][c] or 0.0)
        for c in classes
    ]


def table_miou(values: list[float | None]) -> float:
    """The mean of the printed cells (one decimal), \\xmark counting 0 as in the paper."""
    return sum(0.0 if v is None else round(v, 1) for v in values) / len(values)


def scores_miou(scores: dict, classes: list[str]) -> float:
    """The table's mIoU of one part's scores."""
    return table_miou(table_values(scores, classes))
