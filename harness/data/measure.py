"""Per-dataset values measured on a split's points: what a method's recipe holds per dataset
(`datasets:` in methods/recipes/*.yaml) comes from here for a new dataset, and the share of
each part's points that a method's input leaves out of its volume.

Volumes follow one rule, stated with the numbers: horizontally the 99 % quantile of the
range, in height the 0.5 % and 99.5 % quantiles, rounded out to whole metres. Means and
spreads are over every point, or over the points a range image shows (the nearest of each
occupied pixel, as a range-view network sees the scan: `image`); class shares are of all
points, unlabelled ones included (as SemanticKITTI's `content`, the source of the authors').
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.data.dataset import part_frames, read_frame
from harness.data.labels import IGNORE
from harness.data.projections import Spherical, nearest_per_pixel, spherical_pixels
from harness.data.splits import Split

RANGE_QUANTILE = 0.99
HEIGHT_QUANTILES = (0.005, 0.995)
# The order of the recipes' sensor_means / sensor_spreads (a range image's channels).
SENSOR_ORDER = ("range", "x", "y", "z", "intensity")
DIGITS = 6  # significant digits of the recipe's measured values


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
    image: tuple[int, int] | None = None  # the range image the means and spreads are over


def channels(points: np.ndarray, intensity: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
            "range": np.linalg.norm(points, axis=1), "intensity": intensity}  # fmt: skip


def measure_points(
    part: str, scans: int, points: np.ndarray, intensity: np.ndarray, labels: np.ndarray,
    classes: tuple[str, ...], shown: np.ndarray | None = None, image: tuple[int, int] | None = None,
) -> Measured:  # fmt: skip
    """`shown`: the indices of the points the means and spreads are over (None: all), the
    points the range image `image` (rows, columns) shows."""
    points = points.astype(np.float64)
    keep = slice(None) if shown is None else shown
    values = channels(points[keep], intensity.astype(np.float64)[keep])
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
        image,
    )  # fmt: skip


def image_shown(scans: list, sphere: Spherical) -> np.ndarray:
    """Indices, into the scans' concatenated points, of the points each scan's range image
    shows (the nearest of each occupied pixel), in float32 as the range-view methods project."""
    shown, start = [], 0
    for scan in scans:
        points = np.asarray(scan.points, dtype=np.float32)
        rows, columns = spherical_pixels(points, sphere)
        pixel = rows * sphere.width + columns
        shown.append(start + nearest_per_pixel(pixel, np.linalg.norm(points, axis=1)))
        start += len(points)
    return np.concatenate(shown)


def recipe_entry(m: Measured) -> dict:
    """The measured values in a recipe's `datasets: NAME:` format: options.sensor_means and
    sensor_spreads (range, x, y, z, intensity), class_frequencies (each class's share of all
    points) and class_counts (points per class), to DIGITS significant digits."""

    def rounded(x: float) -> float:
        return float(f"{x:.{DIGITS}g}")

    return {"options": {
        "sensor_means": [rounded(m.means[c]) for c in SENSOR_ORDER],
        "sensor_spreads": [rounded(m.spreads[c]) for c in SENSOR_ORDER],
        "class_frequencies": {k: rounded(v / max(m.points, 1)) for k, v in m.class_points.items()},
        "class_counts": dict(m.class_points),
    }}  # fmt: skip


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
