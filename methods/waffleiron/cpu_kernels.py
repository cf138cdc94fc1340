"""Compiled CPU loops for the model where torch has no fast operation.

torch's max over a dimension with its indices runs one scalar loop per output on a CPU:
for the embedding's (points, K, C) neighbourhood outputs it took 2.4 ms a chunk of 2,048
points at C = 32, where `amax` takes 0.13 ms. `_first_maximum` finds the indices given the
maxima, vectorised over the channels (0.38 ms).
"""

from __future__ import annotations

import numpy as np
import torch

from harness.compiled import jit


def max_over_neighbours(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """out (n, K, C) contiguous, float, no gradient -> the maxima over K (n, C) and the
    first K index holding each (n, C) uint8 (K <= 256): torch.max(out, dim=1)'s answer."""
    if out.shape[1] > 256:
        raise ValueError(f"max over {out.shape[1]} neighbours: uint8 indices hold 256 at most")
    values = out.amax(dim=1)
    indices = np.empty(values.shape, dtype=np.int32)
    _first_maximum(out.numpy(), values.numpy(), indices)
    return values, torch.from_numpy(indices.astype(np.uint8))


@jit
def _first_maximum(out, values, indices):
    points, k, channels = out.shape
    for i in range(points):
        for c in range(channels):
            indices[i, c] = 0
        for m in range(k - 1, -1, -1):  # downwards, so that the first equal index stays
            for c in range(channels):
                indices[i, c] = m if out[i, m, c] == values[i, c] else indices[i, c]


def max_over_neighbours_backward(
    grad: torch.Tensor,
    indices: torch.Tensor,
    hidden: torch.Tensor,
    weight_out: torch.Tensor,
    grad_out: np.ndarray,
) -> torch.Tensor:
    """Backward of max over K of hidden @ weight_out.T for a chunk, given the arg-max:
    grad (n, C), indices (n, C) uint8, hidden (n*K, H) the ReLU's outputs, weight_out (C, H).
    Adds the gradient of weight_out into grad_out ((C, H) float64) and returns that of the
    ReLU's input (n*K, H). Each output channel's gradient reaches one of the K rows, so
    this costs n*C*H multiply-adds, not the dense products' n*K*C*H."""
    grad_hidden = torch.empty_like(hidden)
    _max_backward(grad.numpy(), indices.numpy(), hidden.numpy(), weight_out.detach().numpy(),
                  grad_hidden.numpy(), grad_out)  # fmt: skip
    return grad_hidden


@jit
def _max_backward(grad, indices, hidden, weight_out, grad_hidden, grad_out):
    points, channels = grad.shape
    width = hidden.shape[1]
    k = hidden.shape[0] // points
    for i in range(points):
        rows = i * k
        grad_hidden[rows : rows + k] = 0.0
        for c in range(channels):
            row = rows + indices[i, c]
            g = grad[i, c]
            for h in range(width):
                grad_hidden[row, h] += g * weight_out[c, h]
                grad_out[c, h] += g * hidden[row, h]
        for row in range(rows, rows + k):
            for h in range(width):
                grad_hidden[row, h] = grad_hidden[row, h] if hidden[row, h] > 0 else 0.0


def column_moments(rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-column mean and biased variance of rows (M, C), float, no gradient: one pass
    summing in fp64, shifted by the first row so that no large mean cancels. torch's
    fp64 sums took 2.9 ms on 26 k x 32 rows (a conversion pass and three more), this 0.3."""
    mean, second = _shifted_products(rows, diagonal=True)
    return torch.from_numpy(mean), torch.from_numpy(np.maximum(np.diagonal(second), 0.0))


def weighted_cell_sums(
    x: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor, weight: torch.Tensor,
    rows: torch.Tensor, cells: int,
) -> torch.Tensor:  # fmt: skip
    """For rows x (M, C) float, the sum over the points i of each cell of
    (x_i * scale + shift) * weight_i, no gradient: rows (M,) int64 the cell of each point,
    weight (M, 1) -> (cells, C) in x's dtype, summed in point order as index_add_ does.
    One pass: torch's affine map, weighting and index_add_ took 10.4 ms for 71 k x 64 rows
    into 65 k cells, this 4.5 ms."""
    grid = torch.empty(cells, x.shape[1], dtype=x.dtype)
    arrays = [t.detach().to(x.dtype).contiguous().numpy() for t in (x, scale, shift, weight)]
    _weighted_cell_sums(*arrays, rows.numpy(), grid.numpy())
    return grid


@jit
def _weighted_cell_sums(x, scale, shift, weight, rows, grid):
    grid[:] = 0.0
    for i in range(x.shape[0]):
        cell = rows[i]
        w = weight[i, 0]
        for c in range(x.shape[1]):
            grid[cell, c] += (x[i, c] * scale[c] + shift[c]) * w


def column_covariance(rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-column mean (C,) and biased covariance (C, C) of rows (M, C), float, no gradient,
    in float64: one pass, shifted by the first row as `column_moments` is. torch's
    float64 conversion, centring and product took 27 ms on 422 k x 5 differences, this 3."""
    mean, cov = _shifted_products(rows, diagonal=False)
    return torch.from_numpy(mean), torch.from_numpy(cov)


def _shifted_products(rows: torch.Tensor, diagonal: bool) -> tuple[np.ndarray, np.ndarray]:
    mean = np.empty(rows.shape[1])
    second = np.zeros((rows.shape[1], rows.shape[1]))
    _column_products(rows.detach().contiguous().numpy(), mean, second, diagonal)
    return mean, second


@jit
def _column_products(rows, mean, second, diagonal):
    """The mean of each column and the biased covariance of each pair (a, b), b <= a
    (only b == a where `diagonal`: the variances), mirrored into second[b, a]; summed in
    float64 after shifting by the first row. The variances alone take one pass over each
    row that vectorises (the pairs' loop took 5.8 times as long for them)."""
    count, channels = rows.shape
    shift = np.empty(channels)
    sums = np.zeros(channels)
    squares = np.zeros(channels)
    x = np.empty(channels)
    for c in range(channels):
        shift[c] = rows[0, c] if count else 0.0
    for i in range(count):
        if diagonal:
            for c in range(channels):
                v = rows[i, c] - shift[c]
                sums[c] += v
                squares[c] += v * v
            continue
        for c in range(channels):
            x[c] = rows[i, c] - shift[c]
            sums[c] += x[c]
        for a in range(channels):
            for b in range(a + 1):
                second[a, b] += x[a] * x[b]
    for a in range(channels):
        mean[a] = shift[a] + sums[a] / count
        if diagonal:
            second[a, a] = squares[a]
        for b in range(a if diagonal else 0, a + 1):
            c = second[a, b] / count - (sums[a] / count) * (sums[b] / count)
            second[a, b] = c
            second[b, a] = c
