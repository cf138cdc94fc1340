"""Autocast on the device of the tensors: torch's custom_fwd / custom_bwd name one device
type, and the models' autograd functions run on every device (CUDA in a run, CPU autocast
in the tests, the meta device in harness/run/estimate.py's pass, which has no autocast)."""

from __future__ import annotations

import functools
from contextlib import nullcontext

import torch


def _autocast_device(tensor: torch.Tensor) -> str | None:
    """The tensor's device type where torch has autocast for it; None elsewhere (meta)."""
    kind = tensor.device.type
    return kind if torch.amp.is_autocast_available(kind) else None


def autocasting(tensor: torch.Tensor) -> bool:
    kind = _autocast_device(tensor)
    return kind is not None and torch.is_autocast_enabled(kind)


def full_precision(tensor: torch.Tensor):
    """A context with autocast off on the tensor's device."""
    kind = _autocast_device(tensor)
    return nullcontext() if kind is None else torch.autocast(device_type=kind, enabled=False)


def autocast_forward(cast_inputs: torch.dtype | None = None):
    """torch.amp.custom_fwd on the device of the inputs: torch's decorator names one device
    type, and these functions run on every device (CPU autocast in tests, CUDA in a run)."""

    def decorate(forward):
        @functools.wraps(forward)
        def run(ctx, *args):
            ctx.autocast_device = _autocast_device(
                next(a for a in args if isinstance(a, torch.Tensor))
            )
            if ctx.autocast_device is None:
                return forward(ctx, *args)
            typed = torch.amp.custom_fwd(forward, device_type=ctx.autocast_device,
                                         cast_inputs=cast_inputs)  # fmt: skip
            return typed(ctx, *args)

        return run

    return decorate


def autocast_backward(backward):
    """torch.amp.custom_bwd on the device `autocast_forward` saw: backward runs under the
    autocast state of its forward."""

    @functools.wraps(backward)
    def run(ctx, *grads):
        if ctx.autocast_device is None:
            return backward(ctx, *grads)
        return torch.amp.custom_bwd(backward, device_type=ctx.autocast_device)(ctx, *grads)

    return run
