"""k-NN post-processing of a range-image prediction (RangeNet++, used by CENet).

Each original point looks at the search x search window around its pixel. A pixel's
distance to the point is |its range - the point's range|, weighted by 1 - a normalised
Gaussian of the pixel offset (nearby pixels count as closer); the point itself stands in
for its own pixel at distance 0. Of the k nearest, those within the cutoff vote with the
class predicted at their pixel; the point takes the class with most votes. Empty pixels
are infinitely far. Outside the image the window holds range 0 and no class: such a
position can be among the k nearest (it then takes a slot) but never votes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_VOTE = -1


@dataclass(frozen=True)
class KnnParameters:
    k: int = 7
    search: int = 7  # window side in pixels (odd)
    sigma: float = 1.0  # of the Gaussian over the window, in pixels
    cutoff: float = 2.0  # metres of weighted range difference; <= 0: no cutoff

    def __post_init__(self) -> None:
        if self.search % 2 == 0 or self.search < 1:
            raise ValueError(f"k-NN search window must be a positive odd number, got {self.search}")
        if not 1 <= self.k <= self.search**2:
            raise ValueError(
                f"k-NN k must be between 1 and search^2 = {self.search**2}, got {self.k}"
            )


def inverse_gaussian_weights(search: int, sigma: float) -> np.ndarray:
    """(search * search,) 1 - the Gaussian over the window (normalised to sum 1), row-major."""
    offset = np.arange(search, dtype=np.float64) - (search - 1) / 2
    squared = offset[:, None] ** 2 + offset[None, :] ** 2
    gaussian = np.exp(-squared / (2 * sigma**2))
    return (1.0 - gaussian / gaussian.sum()).ravel().astype(np.float32)


def knn_votes(
    range_image: np.ndarray,
    predicted: np.ndarray,
    rows: np.ndarray,
    columns: np.ndarray,
    point_range: np.ndarray,
    num_classes: int,
    params: KnnParameters,
) -> np.ndarray:
    """(M, num_classes) vote counts of every point.

    range_image (H, W): range of the pixel's point, < 0 where empty; predicted (H, W):
    the class predicted at each pixel; rows, columns, point_range (M,): each point's pixel
    and range."""
    height, width = range_image.shape
    pad = params.search // 2
    ranges = np.pad(range_image.astype(np.float32), pad, constant_values=0.0)
    ranges[ranges < 0] = np.inf
    classes = np.pad(predicted.astype(np.int64), pad, constant_values=NO_VOTE)
    dy, dx = np.divmod(np.arange(params.search**2), params.search)
    window_rows = rows[:, None] + dy[None, :]  # padded coordinates of the window's pixels
    window_cols = columns[:, None] + dx[None, :]
    neighbour_range = ranges[window_rows, window_cols]
    centre = params.search**2 // 2
    neighbour_range[:, centre] = point_range
    weights = inverse_gaussian_weights(params.search, params.sigma)
    distance = np.abs(neighbour_range - point_range[:, None]) * weights[None, :]
    nearest = np.argpartition(distance, params.k - 1, axis=1)[:, : params.k]
    votes = np.take_along_axis(classes[window_rows, window_cols], nearest, axis=1)
    if params.cutoff > 0:
        votes[np.take_along_axis(distance, nearest, axis=1) > params.cutoff] = NO_VOTE
    counts = np.zeros((len(rows), num_classes + 1), dtype=np.float32)
    point = np.repeat(np.arange(len(rows)), params.k)
    # Non-votes go to an extra last column, dropped afterwards.
    np.add.at(counts, (point, np.where(votes < 0, num_classes, votes).ravel()), 1.0)
    return counts[:, :num_classes]
