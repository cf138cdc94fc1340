"""When the compiled CPU loops of a family (numba, harness/compiled.py) take a tensor."""

from __future__ import annotations

import torch

from harness.compiled import generic_kernels


def runs_compiled(tensor: torch.Tensor) -> bool:
    """Whether these loops take `tensor`: on a CPU, in float32 or float64, unless
    HARNESS_GENERIC_KERNELS=1 asks for the path a GPU takes."""
    return (
        tensor.device.type == "cpu"
        and tensor.dtype in (torch.float32, torch.float64)
        and not generic_kernels()
    )
