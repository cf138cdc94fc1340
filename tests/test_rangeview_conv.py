"""methods/rangeview/conv.py and FRNet's point products of parts against the plain layers
they stand for: the fused evaluation convolution (norm folded, activation and residual sum
inside oneDNN's call), and a convolution or product of a concatenation as a sum over its
parts."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

import methods.rangeview.conv as conv_module
from methods.rangeview.conv import conv_bn_act, conv_of_parts


def _layers(cin, cout, stride=1, kernel=3):
    torch.manual_seed(0)
    conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2, bias=False)
    bn = nn.BatchNorm2d(cout)
    with torch.no_grad():  # running estimates far from the defaults, so folding matters
        bn.running_mean.uniform_(-1, 1)
        bn.running_var.uniform_(0.5, 2)
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.5, 0.5)
    return conv, bn.eval()


def _counting(monkeypatch):
    calls = []
    fused = conv_module._POINTWISE
    if fused is None:
        pytest.skip("this torch has no oneDNN")

    class Counting:
        def __call__(self, *args):
            calls.append("unary")
            return fused(*args)

        def binary(self, *args):
            calls.append("binary")
            return fused.binary(*args)

    monkeypatch.setattr(conv_module, "_POINTWISE", Counting())
    return calls


@pytest.mark.parametrize("act", [nn.Hardswish(), nn.Sigmoid(), None])
@pytest.mark.parametrize("with_residual", [False, True])
@pytest.mark.parametrize("stride", [1, 2])
def test_fused_evaluation_equals_the_plain_layers(monkeypatch, act, with_residual, stride):
    calls = _counting(monkeypatch)
    conv, bn = _layers(6, 8, stride)
    x = torch.randn(2, 6, 10, 14).contiguous(memory_format=torch.channels_last)
    residual = None
    if with_residual:
        shape = (2, 8, 10 // stride, 14 // stride)
        residual = torch.randn(shape).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        plain = bn(conv(x))  # torch's own layers, one after the other
        plain = plain if residual is None else plain + residual
        plain = plain if act is None else act(plain)
        fused = conv_bn_act(x, conv, bn, act, residual)
    assert calls == ["binary" if with_residual else "unary"]  # oneDNN's fused call ran
    assert fused.shape == plain.shape
    assert ((fused - plain).abs().max() / plain.abs().max()).item() <= 1e-6


@pytest.mark.parametrize("stride, kernel", [(1, 3), (2, 3), (2, 1)])
def test_the_fused_call_is_skipped_where_it_cannot_run(monkeypatch, stride, kernel):
    """NCHW maps (a GPU's path), a gradient to keep, and training mode take torch's layers,
    with the convolution's own stride and padding (a 1 x 1 of stride 2: padding 0)."""
    calls = _counting(monkeypatch)
    conv, bn = _layers(4, 4, stride, kernel)
    x = torch.randn(1, 4, 9, 7)
    with torch.no_grad():
        reference = F.hardswish(bn(conv(x)))
        nchw = conv_bn_act(x, conv, bn, nn.Hardswish())
    cl = x.contiguous(memory_format=torch.channels_last)
    with_grad = conv_bn_act(cl, conv, bn, nn.Hardswish())
    assert with_grad.requires_grad
    bn.train()
    training = conv_bn_act(cl, conv, bn, nn.Hardswish())
    assert calls == []
    for out in (nchw, with_grad):
        assert torch.allclose(out, reference, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(training, reference, atol=1e-3)  # batch statistics, not running


def test_convolution_of_parts_equals_the_convolution_of_their_concatenation():
    """float64, forward and every gradient (parts and weight), parts of unequal widths."""
    torch.manual_seed(0)
    conv = nn.Conv2d(9, 5, 3, padding=1, bias=True).double()
    parts = [torch.randn(2, c, 7, 11, dtype=torch.float64, requires_grad=True) for c in (2, 3, 4)]
    weights = torch.randn(2, 5, 7, 11, dtype=torch.float64)
    ours = conv_of_parts(parts, conv)
    (ours * weights).sum().backward()
    ours_grads = [p.grad.clone() for p in parts] + [
        conv.weight.grad.clone(),
        conv.bias.grad.clone(),
    ]
    for t in (*parts, conv.weight, conv.bias):
        t.grad = None
    whole = conv(torch.cat(parts, dim=1))
    (whole * weights).sum().backward()
    theirs = [p.grad for p in parts] + [conv.weight.grad, conv.bias.grad]
    torch.testing.assert_close(ours, whole, rtol=1e-12, atol=1e-12)
    for a, b in zip(ours_grads, theirs):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_point_product_of_parts_equals_the_product_of_their_concatenation(dtype):
    """FRNet's point layers on a concatenation (float32: oneDNN's products), forward and
    the gradients of the parts and the weight."""
    from methods.rangeview.frnet_model import PointLinear

    torch.manual_seed(0)
    layer = PointLinear(9, 6).to(dtype)
    parts = [torch.randn(50, c, dtype=dtype, requires_grad=True) for c in (4, 5)]
    weights = torch.randn(50, 6, dtype=dtype)
    results = []
    for ours in (True, False):
        for t in (*parts, layer.weight, layer.bias):
            t.grad = None
        out = layer.of_parts(parts) if ours else layer(torch.cat(parts, dim=1))
        (out * weights).sum().backward()
        results.append(
            [out.detach(), *(t.grad.clone() for t in (*parts, layer.weight, layer.bias))]
        )
    tolerance = 1e-5 if dtype == torch.float32 else 1e-12
    for a, b in zip(*results):
        torch.testing.assert_close(a, b, rtol=tolerance, atol=tolerance)
