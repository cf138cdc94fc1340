"""The compiled CPU loops of the model against torch's own operations, computed apart."""

import torch

from methods.waffleiron.cpu_kernels import (
    column_covariance,
    max_over_neighbours,
    max_over_neighbours_backward,
    weighted_cell_sums,
)
from methods.waffleiron.layers import batch_moments


def _outputs_with_ties(points=300, k=16, channels=24, dtype=torch.float32):
    torch.manual_seed(0)
    out = torch.randn(points, k, channels, dtype=dtype)
    out[:, 5] = out[:, 2]  # a duplicated neighbour: every channel tied
    out[1::3, 9] = out[1::3, 0]  # tied with the first neighbour
    out[::3, 7:] = 0.0  # dead ReLU rows: ties at zero
    out[::3, :7] = -1.0
    return out


def test_max_over_neighbours_is_torch_max_with_its_first_index_on_ties():
    out = _outputs_with_ties()
    values, indices = max_over_neighbours(out)
    expected = out.max(dim=1)
    assert torch.equal(values, expected.values)
    assert torch.equal(indices.long(), expected.indices)
    assert (indices[::3] == 7).all()  # the first of the tied zeros
    assert (indices[1::3] != 9).all()  # index 0 wins its ties


def test_max_backward_equals_the_dense_gradient_of_the_max():
    """The gradient through out = hidden @ W.T, max over K, against autograd of the same
    expression in float64 (its max gives the gradient to the same index)."""
    torch.manual_seed(1)
    points, k, width, channels = 50, 16, 12, 10
    hidden = torch.randn(points * k, width, dtype=torch.float64).relu()
    weight = torch.randn(channels, width, dtype=torch.float64)
    grad = torch.randn(points, channels, dtype=torch.float64)
    out = (hidden @ weight.T).view(points, k, channels)
    _, indices = max_over_neighbours(out)
    sums = torch.zeros(channels, width, dtype=torch.float64).numpy()
    grad_relu = max_over_neighbours_backward(grad, indices, hidden, weight, sums)

    h = hidden.clone().requires_grad_()
    w = weight.clone().requires_grad_()
    ((h @ w.T).view(points, k, channels).max(dim=1).values * grad).sum().backward()
    torch.testing.assert_close(torch.from_numpy(sums), w.grad)
    torch.testing.assert_close(grad_relu, h.grad * (hidden > 0))  # the ReLU's input


def test_batch_moments_are_the_float64_moments_even_over_many_float32_rows():
    torch.manual_seed(2)
    rows = torch.randn(400_000, 6) * 0.5 + 3.0  # float32 sums of these lose about 1e-4
    mean, var = batch_moments(rows)
    wide = rows.double()
    expected_mean = wide.sum(dim=0) / len(wide)
    expected_var = ((wide - expected_mean) ** 2).sum(dim=0) / len(wide)
    assert mean.dtype == torch.float32
    torch.testing.assert_close(mean.double(), expected_mean, rtol=1e-7, atol=0)
    torch.testing.assert_close(var.double(), expected_var, rtol=1e-6, atol=0)


def test_batch_moments_gradient_is_the_closed_form_one():
    torch.manual_seed(3)
    rows = torch.randn(40, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r: batch_moments(r), (rows,))


def test_weighted_cell_sums_equal_a_dense_membership_product():
    """Against sums through a one-hot point-to-cell matrix in float64; empty cells are 0."""
    torch.manual_seed(4)
    points, channels, cells = 500, 7, 40
    x = torch.randn(points, channels) * 3
    scale, shift = torch.rand(channels) + 0.5, torch.randn(channels)
    weight = torch.rand(points, 1)
    rows = torch.randint(0, cells - 5, (points,))  # the last five cells stay empty
    grid = weighted_cell_sums(x, scale, shift, weight, rows, cells)
    member = torch.nn.functional.one_hot(rows, cells).double()  # points x cells
    expected = member.T @ ((x.double() * scale.double() + shift.double()) * weight.double())
    assert grid.dtype == torch.float32 and (grid[-5:] == 0).all()
    torch.testing.assert_close(grid.double(), expected, rtol=1e-5, atol=1e-5)


def test_column_covariance_is_the_two_pass_float64_covariance():
    torch.manual_seed(5)
    rows = torch.randn(200_000, 5) @ torch.randn(5, 5) + 40.0  # correlated, far from 0
    mean, cov = column_covariance(rows)
    wide = rows.double()
    centred = wide - wide.mean(dim=0)
    assert mean.dtype == cov.dtype == torch.float64
    torch.testing.assert_close(mean, wide.mean(dim=0), rtol=1e-12, atol=0)
    torch.testing.assert_close(cov, centred.T @ centred / len(wide), rtol=1e-9, atol=1e-12)
