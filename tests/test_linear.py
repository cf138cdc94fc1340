"""methods.shared.linear against float64 products computed apart, forward and backward."""

import pytest
import torch

from methods.shared import linear as linear_module
from methods.shared.linear import linear


def _reference(x, weight, bias, relu):
    out = x.double() @ weight.double().T + (0.0 if bias is None else bias.double())
    return out.clamp(min=0.0) if relu else out


@pytest.mark.parametrize("relu", [False, True])
@pytest.mark.parametrize("with_bias", [False, True])
def test_forward_and_gradients_equal_the_float64_product(relu, with_bias):
    torch.manual_seed(0)
    x = torch.randn(300, 7)[:, :5]  # strided rows: the product must not read them as dense
    weight, bias = torch.randn(9, 5), torch.randn(9) if with_bias else None
    leaves = [t.detach().clone().requires_grad_() for t in (x, weight, bias) if t is not None]
    out = linear(leaves[0], leaves[1], leaves[2] if with_bias else None)
    out = out.relu_() if relu else out  # in place: no backward reads the product's output
    expected = _reference(x, weight, bias, relu)
    torch.testing.assert_close(out.double(), expected, rtol=1e-5, atol=1e-5)
    if relu:
        assert (out[expected == 0] == 0).all()
    grad = torch.randn_like(out)
    (out * grad).sum().backward()
    mask = (expected > 0).double() if relu else 1.0
    g = grad.double() * mask  # d out / d (x W^T + b), by hand
    torch.testing.assert_close(leaves[0].grad.double(), g @ weight.double(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(leaves[1].grad.double(), g.T @ x.double(), rtol=1e-5, atol=1e-5)
    if with_bias:
        torch.testing.assert_close(leaves[2].grad.double(), g.sum(0), rtol=1e-5, atol=1e-5)


def test_float32_cpu_products_run_through_onednn_where_torch_has_it(monkeypatch):
    if linear_module._ONEDNN is None:
        pytest.skip("this torch has no oneDNN")
    calls = []
    op = linear_module._ONEDNN
    monkeypatch.setattr(linear_module, "_ONEDNN", lambda *a: calls.append(a) or op(*a))
    x, weight = torch.randn(20, 4), torch.randn(3, 4)
    linear(x, weight)
    linear(x.double(), weight.double())  # float64: torch's own product
    with torch.autocast("cpu", dtype=torch.bfloat16):
        linear(x, weight)
    assert len(calls) == 1


def test_a_strided_bias_and_nan_inputs_give_torch_answers():
    torch.manual_seed(1)
    x, weight = torch.randn(8, 4), torch.randn(3, 4)
    bias = torch.randn(3, 2)[:, 0]  # strided
    x[2, 1] = float("nan")
    out = linear(x, weight, bias).relu_()
    expected = _reference(x, weight, bias, relu=False).relu()  # torch's ReLU keeps NaN
    assert out[2].isnan().all() and not out[[0, 1, 3]].isnan().any()
    torch.testing.assert_close(out.double(), expected, rtol=1e-5, atol=1e-5, equal_nan=True)


def test_no_rows_and_float64_give_torch_answers():
    weight, bias = torch.randn(3, 4, dtype=torch.float64), torch.randn(3, dtype=torch.float64)
    x = torch.randn(6, 4, dtype=torch.float64)
    assert torch.equal(linear(x, weight, bias), torch.nn.functional.linear(x, weight, bias))
    assert linear(torch.empty(0, 4), weight.float()).shape == (0, 3)
