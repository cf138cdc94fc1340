"""FRNet's pooling and gather backwards (methods/rangeview/frustum_ops.py) against torch's autograd
of the operations they replace, on inputs full of ties (rows equal within a segment,
zero maxima, empty segments), bit for bit, on the compiled and the generic path."""

import pytest
import torch

from methods.rangeview.frustum_ops import gather_rows, segment_max


def _tied_rows(seed: int):
    generator = torch.Generator().manual_seed(seed)
    values = torch.randint(-2, 3, (500, 7), generator=generator).float() / 4  # many ties, zeros
    index = torch.randint(0, 40, (500,), generator=generator)  # some of the 41 segments empty
    grad = torch.randn(41, 7, generator=generator)
    return values, index, grad


@pytest.mark.parametrize("generic", ["0", "1"])
@pytest.mark.parametrize("seed", [0, 1])
def test_segment_max_gradient_is_torchs_scatter_reduce(monkeypatch, generic, seed):
    monkeypatch.setenv("HARNESS_GENERIC_KERNELS", generic)
    values, index, grad = _tied_rows(seed)
    theirs = values.clone().requires_grad_()
    expected = theirs.new_zeros(41, 7).scatter_reduce(
        0, index[:, None].expand(-1, 7), theirs, "amax", include_self=False
    )
    expected.backward(grad)
    mine = values.clone().requires_grad_()
    out = segment_max(mine, index, 41)
    out.backward(grad)
    assert torch.equal(out, expected)
    assert torch.equal(mine.grad, theirs.grad)
    # torch's rule, checked by hand on one segment: the zeros it starts from count as a tie
    segment = int(index[0])
    column = 0
    rows = index == segment
    peak = values[rows, column].max()
    ties = int((values[rows, column] == peak).sum()) + int(peak == 0)
    assert mine.grad[0, column] == (
        grad[segment, column] / ties if values[0, column] == peak else 0
    )


@pytest.mark.parametrize("generic", ["0", "1"])
def test_gather_rows_gradient_sums_each_rows_uses(monkeypatch, generic):
    monkeypatch.setenv("HARNESS_GENERIC_KERNELS", generic)
    table = torch.randn(30, 5, dtype=torch.float64, requires_grad=True)
    index = torch.randint(0, 30, (200,), generator=torch.Generator().manual_seed(3))
    grad = torch.randn(200, 5, dtype=torch.float64)
    gather_rows(table, index).backward(grad)
    expected = torch.zeros(30, 5, dtype=torch.float64)
    for p, row in enumerate(index.tolist()):  # by hand, point by point
        expected[row] += grad[p]
    assert torch.allclose(table.grad, expected, rtol=0, atol=1e-12)
    assert torch.equal(gather_rows(table, index), table.detach()[index])
