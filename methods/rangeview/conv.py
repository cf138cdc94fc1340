"""The range-view models' convolutions in the forms that run fastest on a CPU, each equal
to rounding to the plain layers it stands for (tests/test_rangeview_conv.py).

At evaluation a convolution, its BatchNorm and its activation are one oneDNN call: the
norm folded into the weights and bias, the Hardswish (and a residual sum) applied as the
output is written, instead of one more pass over a map each. On the project's 2-core EPYC
a 128-channel 3x3 convolution of a channels-last 64 x 2048 map plus its Hardswish took
163 ms as two calls and 136 ms as one, and a residual's sum and activation 69 ms on their
own. Training keeps torch's layers: their backwards need the norm's batch statistics.

A convolution of a channel concatenation is a sum of one convolution per part, with the
weight's matching input channels. FRNet's fusion layers (640 -> 256 channels over five
64 x 512 maps, 256 -> 128 over two) train faster that way on oneDNN: forward + backward
1.44 s -> 1.17 s and 235 -> 214 ms, and the concatenation's copy is gone.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from harness.compiled import generic_kernels


def _onednn_pointwise():
    try:
        return torch.ops.mkldnn._convolution_pointwise
    except (AttributeError, RuntimeError):  # a torch built without oneDNN
        return None


_POINTWISE = _onednn_pointwise()
# Activations oneDNN applies as it writes the output, by torch module; None: no activation.
_FUSED = {nn.Hardswish: "hardswish", nn.Sigmoid: "sigmoid", type(None): "none"}


def folded(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """The weight and bias of bn(conv(x)) with the norm's running estimates."""
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    shift = bn.bias - bn.running_mean * scale
    if conv.bias is not None:
        shift = shift + conv.bias * scale
    return conv.weight * scale[:, None, None, None], shift


def conv_bn_act(
    x: torch.Tensor,
    conv: nn.Conv2d,
    bn: nn.BatchNorm2d,
    act: nn.Module | None = None,
    residual: torch.Tensor | None = None,
) -> torch.Tensor:
    """act(bn(conv(x)) + residual), residual and act optional. At evaluation the norm is
    folded into the convolution, and on oneDNN (channels-last float32 maps, no gradient)
    the activation and the residual's sum run inside it."""
    if bn.training or bn.running_var is None:
        out = bn(conv(x))
        out = out if residual is None else out + residual
        return out if act is None else act(out)
    weight, bias = folded(conv, bn)
    arguments = (list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)
    if _fused_runs(x, weight, residual):
        if residual is None and type(act) in _FUSED:
            return _POINTWISE(x, weight, bias, *arguments, _FUSED[type(act)], [], "")
        if residual is not None:
            # oneDNN fuses a sum with a ReLU only, so the activation follows in place
            out = _POINTWISE.binary(x, residual, weight, bias, *arguments, "add", 1.0, None, [], "")
            return out if act is None else _in_place(act, out)
    out = F.conv2d(x, weight, bias, conv.stride, conv.padding, conv.dilation, conv.groups)
    out = out if residual is None else out + residual
    return out if act is None else act(out)


def _in_place(act: nn.Module, out: torch.Tensor) -> torch.Tensor:
    if isinstance(act, nn.Hardswish):
        return F.hardswish(out, inplace=True)
    return act(out)


def _fused_runs(x: torch.Tensor, weight: torch.Tensor, residual: torch.Tensor | None) -> bool:
    maps = (x,) if residual is None else (x, residual)
    return (
        _POINTWISE is not None
        and torch.backends.mkldnn.is_available()
        and torch.backends.mkldnn.enabled
        and not generic_kernels()
        and not (torch.is_grad_enabled() and weight.requires_grad)  # no backward there
        and all(
            t.device.type == "cpu"
            and t.dtype == torch.float32
            and t.dim() == 4
            and t.is_contiguous(memory_format=torch.channels_last)
            for t in maps
        )
        and (residual is None or residual.shape[1] == weight.shape[0])
    )


def conv_of_parts(parts: list[torch.Tensor], conv: nn.Conv2d) -> torch.Tensor:
    """conv(torch.cat(parts, dim=1)) as the sum of each part's convolution with its slice
    of the weight's input channels (the same products, summed in another order)."""
    weights = conv.weight.split([p.shape[1] for p in parts], dim=1)
    arguments = (conv.stride, conv.padding, conv.dilation, conv.groups)
    out = F.conv2d(parts[0], weights[0], conv.bias, *arguments)
    for part, weight in zip(parts[1:], weights[1:]):
        # in place: a convolution's backward does not read its output
        out = out.add_(F.conv2d(part, weight, None, *arguments))
    return out
