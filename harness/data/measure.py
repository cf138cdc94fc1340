"""Per-dataset values measured on a split's points: what a method's recipe holds per dataset
(`datasets:` in methods/recipes/*.yaml) comes from here for a new dataset, and the share of
each part's points that a method's input leaves out of its volume.

Volumes follow one rule, stated with the numbers: horizontally the 99 % quantile of the
range, in height the 0.5 % and 99.5 % quantiles, rounded out to whole metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.data.dataset import part_frames, read_frame
from harness.data.labels import IGNORE
from harness.data.splits import Split

RANGE_QUANTILE = 0.99
HEIGHT_QUANTILES = (0.005, 0.995)


@dataclass(frozen=True)
class Measured:
    """One part's points: counts, per-channel means and spreads (x, y, z, range, intensity),
    class frequencies and the volume the rule above gives."""

    part: str
    scans: int
    points: int
    means: dict[str, float]
    spreads: dict[str, float]
    class_points: dict[str, int]
    range_max: float  # metres
    height: tuple[float, float]  # metres


def channels(points: np.ndarray, intensity: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
            "range": np.linalg.norm(points, axis=1), "intensity": intensity}  # fmt: skip


def measure_points(
    part: str, scans: int, points: np.ndarray, intensity: np.ndarray, labels: np.ndarray,
    classes: tuple[str, ...],
) -> Measured:  # fmt: skip
    points = points.astype(np.float64)
    values = channels(points, intensity.astype(np.float64))
    counts = np.bincount(labels[labels != IGNORE], minlength=len(classes))
    low, high = np.quantile(points[:, 2], HEIGHT_QUANTILES)
    rho = np.hypot(points[:, 0], points[:, 1])
    return Measured(
        part, scans, len(points),
        {k: float(v.mean()) for k, v in values.items()},
        {k: float(v.std()) for k, v in values.items()},
        {name: int(c) for name, c in zip(classes, counts)},
        float(np.ceil(np.quantile(rho, RANGE_QUANTILE))),
        (float(np.floor(low)), float(np.ceil(high))),
    )  # fmt: skip


def part_points(split: Split, root: str | Path, part: str):
    """(scans, points, intensity, labels) of one part, concatenated."""
    scans = [read_frame(split, root, ref) for ref in part_frames(split, root, (part,))]
    labels = [
        np.full(len(s.points), IGNORE, np.int64) if s.labels is None else s.labels for s in scans
    ]
    return (
        scans,
        np.concatenate([s.points for s in scans]),
        np.concatenate([s.intensity for s in scans]),
        np.concatenate(labels),
    )


def outside_shares(pipelines: dict, scans: list) -> dict[str, tuple[str, float]]:
    """Per method (name -> pipeline with `outside_points`), what its input does with points
    outside its volume and the share of the scans' points that concerns."""
    shares = {}
    total = sum(len(s.points) for s in scans)
    for name, pipeline in pipelines.items():
        outside = sum(int(pipeline.outside_points(s).sum()) for s in scans)
        shares[name] = (pipeline.outside_action, outside / max(total, 1))
    return shares
