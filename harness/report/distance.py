"""IoU by distance from the sensor, per run set: the per-class IoU of each distance bin
(the records' `by_distance`, harness/train/distance.py) over the run set's seeds, on validation.

A cell is the mean over the seeds whose IoU is defined there (± their std where two or more
are); "n/a" where no seed defines it (no point of the class in the bin, in truth or
prediction): never 0, which would read as a miss. A bin's mIoU is the tables' convention
(harness/report/convention.py) over every class of the split, an undefined or ✗ class counting
0: one class set for every bin, run and method, so bins and methods compare like with like
(the records' per-bin `miou_present` averages whichever classes a run defined there, a
different set per run; it is not used). A bin with no point at all has no mIoU (n/a).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.names import sanitise
from harness.report.convention import scores_miou
from harness.report.selection import SELECTION_PART, RunSet, run_sets
from harness.report.small_tables import SmallTable

UNDEFINED = "n/a"
MIOU_ROW = "mIoU (every class, n/a and ✗ = 0)"
CAPTION = (
    "IoU (\\%) by distance from the sensor (the norm of x, y, z; each bin holds its lower edge, "
    "not its upper one), validation: mean over the seeds $\\pm$ std; n/a: no point of the class "
    "in the bin (IoU undefined). "
)


@dataclass(frozen=True)
class DistanceView:
    """One run set's IoUs by distance: rows are the classes then the bins' mIoU."""

    run_set: RunSet
    bins: list[str]  # names as the records give them, e.g. "0-10", ">=50" (metres)
    rows: list[str]  # the classes, then MIOU_ROW
    values: np.ndarray  # (runs, rows, bins) IoU in %, NaN where undefined
    points: list[int]  # labelled points per bin (the same in every run: one set of scans)

    @property
    def name(self) -> str:
        """Its file name stem (tables and figures), plain ASCII."""
        s = self.run_set
        return sanitise(f"iou-by-distance-{s.method}-{s.split}-{s.variant}-{s.digest[:8]}")

    def mean(self) -> np.ndarray:
        """(rows, bins) mean over the runs that define each cell, NaN where none does."""
        defined = ~np.isnan(self.values)
        total = np.where(defined, self.values, 0.0).sum(axis=0)
        count = defined.sum(axis=0)
        return np.divide(total, count, out=np.full(total.shape, np.nan), where=count > 0)


def distance_view(run_set: RunSet, part: str = SELECTION_PART) -> DistanceView | None:
    """None for a run set with no scores of `part` to show (trained on it, or not scored, or
    scores built in memory without bins: every stored record has them, harness/run/verify.py)."""
    if run_set.trained_on_validation or not run_set.scored_on(part):
        return None
    scores = run_set.scores(part)
    if any("by_distance" not in s for s in scores):
        return None
    classes = list(run_set.runs[0]["classes"])
    bins = [b["bin"] for b in scores[0]["by_distance"]]
    values = np.array(
        [
            [[_number(b["iou"][c]) for b in s["by_distance"]] for c in classes]
            + [[_bin_miou(s, b, classes) for b in s["by_distance"]]]
            for s in scores
        ],
        dtype=np.float64,
    )
    points = [_points(b) for b in scores[0]["by_distance"]]
    return DistanceView(run_set, bins, [*classes, MIOU_ROW], values, points)


def distance_views(records: list[dict]) -> list[DistanceView]:
    """The view of every run set that has one, in run-set order."""
    return [v for v in map(distance_view, run_sets(records)) if v is not None]


def _bin_miou(scores: dict, bin_scores: dict, classes: list[str]) -> float:
    """The table's mIoU of one bin (the part's ✗ flags, the bin's IoUs), NaN for an empty bin."""
    if not _points(bin_scores):
        return np.nan
    return scores_miou({"class_flags": scores["class_flags"], "iou": bin_scores["iou"]}, classes)


def _points(bin_scores: dict) -> int:
    """The labelled points a bin scores: its confusion matrix's and its misses."""
    return int(np.asarray(bin_scores["confusion"]).sum()) + sum(bin_scores.get("misses") or [])


def _number(value: float | None) -> float:
    return np.nan if value is None else float(value)


def cell(values: np.ndarray) -> str:
    """One cell from the runs' values (NaN: undefined in that run)."""
    defined = values[~np.isnan(values)]
    if not defined.size:
        return UNDEFINED
    spread = f" ± {defined.std(ddof=1):.1f}" if defined.size > 1 else ""
    return f"{defined.mean():.1f}{spread}"


def distance_table(view: DistanceView) -> SmallTable:
    header = ["class", *(f"{b} m" for b in view.bins)]
    rows = [
        [row, *(cell(view.values[:, r, b]) for b in range(len(view.bins)))]
        for r, row in enumerate(view.rows)
    ]
    rows.append(["labelled points", *(str(p) for p in view.points)])
    s = view.run_set
    note = f"{s.method} on {s.split}, run set {s.describe()}."
    return SmallTable(header, rows, note)
