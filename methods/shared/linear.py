"""The models' dense products x @ W^T + b, through oneDNN on a CPU.

torch's CPU matrix product calls MKL, whose sgemm takes a generic path on AMD
processors. On the project's 2-core EPYC VM a (71,681 x 64) @ (64 x 64) product took
12.1 ms through `mm` and 7.9 ms through oneDNN's linear, the op that torch.compile's CPU
backend emits, with equal results on the shapes measured; the bias is fused there. A
ReLU after it stays torch's: oneDNN's fused one turns NaN into 0, and a diverging run
must show. Elsewhere (float64, GPUs, autocast, a torch built without oneDNN,
HARNESS_GENERIC_KERNELS=1) it is F.linear. In backward the input's gradient is the same kind of product; the weight's (a
sum over the rows) stays a matrix product. Its backward is not differentiable again (no
double backward through these products).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from harness.compiled import generic_kernels


def _onednn_linear():
    try:
        op = torch.ops.mkldnn._linear_pointwise.default
    except (AttributeError, RuntimeError):  # a torch built without oneDNN
        return None
    return op if torch.backends.mkldnn.is_available() else None


_ONEDNN = _onednn_linear()


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """F.linear(x, weight, bias) for x (M, C_in), weight (C_out, C_in). No backward reads
    the output, so callers may change it in place (a ReLU, a residual)."""
    if not _runs_onednn(x, weight, bias):
        return F.linear(x, weight, bias)
    if torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (x, weight, bias)
    ):
        return _Linear.apply(*_dense(x, weight, bias))
    return _product(*_dense(x, weight, bias))


def _dense(*tensors):
    """oneDNN reads a tensor in storage order, whatever its strides."""
    return [None if t is None else t.contiguous() for t in tensors]


def _runs_onednn(x, weight, bias) -> bool:
    return (
        _ONEDNN is not None
        and x.device.type == "cpu"
        and x.dim() == 2
        and x.shape[0] > 0
        and all(t.dtype == torch.float32 for t in (x, weight) + (() if bias is None else (bias,)))
        and not torch.is_autocast_enabled("cpu")
        and not generic_kernels()
        and torch.backends.mkldnn.enabled  # a user may turn oneDNN off (torch.backends.mkldnn)
    )


def _product(x, weight, bias):
    return _ONEDNN(x, weight, bias, "none", [], "")


class _Linear(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return _product(x, weight, bias)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        grad = grad.contiguous()
        needs = ctx.needs_input_grad
        grad_x = _product(grad, weight.T.contiguous(), None) if needs[0] else None
        grad_weight = grad.T @ x if needs[1] else None
        grad_bias = grad.sum(dim=0) if ctx.has_bias and needs[2] else None
        return grad_x, grad_weight, grad_bias
