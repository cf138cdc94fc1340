"""FRNet's data path in NumPy: frustum cells, range interpolation, frustum labels and the
two mixing augmentations, as the authors define them (their data pipeline and
FrustumRangePreprocessor); each function is pure.

The frustum of a point is its pixel in an H x W range image: column from the azimuth
(-atan2(y, x), the image starts behind the sensor), row from the elevation within
[fov_down, fov_up], both floored and clamped into the image; points beyond the field of
view land on the first or last row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.data.labels import IGNORE
from harness.data.projections import Spherical, spherical_pixels


@dataclass(frozen=True)
class RangeView:
    height: int
    width: int
    fov_up: float  # degrees
    fov_down: float  # degrees


def frustum_cells(points: np.ndarray, view: RangeView) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) int64 of each point's pixel, in float32 arithmetic as the authors'."""
    sphere = Spherical(view.height, view.width, view.fov_up, view.fov_down,
                       float32_angles=True, origin_on_top=True)  # fmt: skip
    return spherical_pixels(np.asarray(points[:, :3], dtype=np.float32), sphere)


@dataclass(frozen=True)
class Interpolated:
    """The points (and labels) RangeInterpolation appends after the scan's own."""

    points: np.ndarray  # (K, 4) float32: x, y, z, intensity
    labels: np.ndarray | None  # (K,) int64


def range_interpolation(
    points: np.ndarray, labels: np.ndarray | None, view: RangeView
) -> Interpolated:
    """New points in the empty pixels of a fine range image whose left and right neighbours
    are filled: the mean of the two (x, y, z, intensity); their label where the two agree,
    IGNORE where they differ. Each pixel holds its nearest point. As in the authors' code a
    pixel counts as filled only if its point's index is above 0 (the pixel of point 0 reads
    as empty), and a new point never makes its right neighbour fillable: the one it would
    enable is filled already, so one vectorised pass equals their scan line by line."""
    points = np.asarray(points, dtype=np.float32)
    rows, columns = frustum_cells(points, view)
    order = np.argsort(np.linalg.norm(points[:, :3], axis=1))[
        ::-1
    ]  # far to near: the nearest writes last
    owner = np.full((view.height, view.width), -1, dtype=np.int64)
    owner[rows[order], columns[order]] = order
    filled = owner > 0
    left, right = filled[:, :-2], filled[:, 2:]
    new = np.zeros_like(filled)
    new[:, 1:-1] = ~filled[:, 1:-1] & left & right
    y, x = np.nonzero(new)  # row-major, the authors' order
    a, b = owner[y, x - 1], owner[y, x + 1]
    made = ((points[a] + points[b]) / np.float32(2.0)).astype(np.float32)
    if labels is None:
        return Interpolated(made, None)
    agree = labels[a] == labels[b]
    return Interpolated(made, np.where(agree, labels[a], IGNORE).astype(np.int64))


def frustum_labels(rows: np.ndarray, columns: np.ndarray, labels: np.ndarray, height: int, width: int,
                   num_classes: int) -> np.ndarray:  # fmt: skip
    """(H, W) int64: each pixel's most frequent point label, the unlabelled points voting as
    class `num_classes` (the authors' extra output) and ties going to the lower class;
    `num_classes` where no point falls."""
    votes = np.where(labels == IGNORE, num_classes, labels)
    pixel = rows * width + columns
    counts = np.zeros((height * width, num_classes + 1), dtype=np.int64)
    np.add.at(counts, (pixel, votes), 1)
    image = np.argmax(counts, axis=1)
    image[counts.sum(axis=1) == 0] = num_classes
    return image.reshape(height, width)


def frustum_mix(points: np.ndarray, labels: np.ndarray, other: np.ndarray, other_labels: np.ndarray,
                view: RangeView, area_choices: list[int], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """FrustumMix: with p = 1/2 stack horizontal bands of rows (a number of bands drawn from
    `area_choices`, even bands from this scan, odd ones from `other`), else replace a random
    half of the image's columns by `other`'s. points (N, 4), labels (N,)."""
    own_rows, own_cols = frustum_cells(points, view)
    mix_rows, mix_cols = frustum_cells(other, view)
    if rng.random() > 0.5:
        bands = int(rng.choice(area_choices))
        edges = np.linspace(0, view.height, bands + 1, dtype=np.int64)
        parts = []
        for i in range(bands):
            rows, source, source_labels = (
                (own_rows, points, labels) if i % 2 == 0 else (mix_rows, other, other_labels)
            )
            keep = (rows >= edges[i]) & (rows < edges[i + 1])
            parts.append((source[keep], source_labels[keep]))
    else:
        start = int(rng.integers(0, view.width // 2))
        end = start + view.width // 2
        keep = (own_cols < start) | (own_cols >= end)
        take = (mix_cols >= start) & (mix_cols < end)
        parts = [(points[keep], labels[keep]), (other[take], other_labels[take])]
    return np.concatenate([p for p, _ in parts]), np.concatenate([lab for _, lab in parts])


def instance_copy(points: np.ndarray, labels: np.ndarray, other: np.ndarray, other_labels: np.ndarray,
                  class_ids: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """InstanceCopy: append every point of `other` whose label is one of `class_ids`, class by class."""
    picks = [other_labels == c for c in class_ids]
    return (np.concatenate([points, *(other[p] for p in picks)]),
            np.concatenate([labels, *(other_labels[p] for p in picks)]))  # fmt: skip
