"""What one training step of a method's model costs on a GPU, computed on the CPU without
running it, from the model built on the meta device (shapes only: no memory, no arithmetic).

Every method: its parameters and the model state they make. Where the method gives the
model's input as shapes (Method.estimate_inputs: the WaffleIron family's planes), also the
FLOPs (torch's FLOP counter) and the activations autograd keeps for backward, from one
forward and backward on the meta device (seconds for the paper's L = 48-50, C = 256). The
other families' inputs carry values the shapes do not: a voxel method's kernel maps are
built from its sites' coordinates, a range-view method's from its points' pixels; their
activations are not estimated, and the estimate says so.

The activations are the tensors saved for backward, each storage once, parameters left
out, in float32 (under mixed precision part of them are half precision: an upper bound
there). Besides them a step holds the model state (weights, gradients and the optimiser's
moments: 16 bytes a parameter under AdamW, 12 under SGD with momentum) and short-lived buffers of single operations, not counted:
the total is a lower bound of the peak. The loss (cross-entropy + Lovász) is left out:
its sort depends on the values, which the meta device has not; its cost is O(N log N) a
class, small beside the backbone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode, conv_flop_count

from harness.config import RunConfig
from harness.data.splits import Split
from harness.errors import HarnessError
from harness.train.method import (
    META,
    Method,
    meta_parameters,
    state_bytes_per_parameter,
    state_description,
)

# A full SemanticKITTI-size scan after the 0.1 m voxelisation: the real PandaSet frame of
# ../shared written as a SemanticKITTI .bin, which tests/test_official.py uses as one.
SCAN_POINTS = 71_681
PARAMETER_BYTES = 4  # float32


@dataclass(frozen=True)
class StepCost:
    flops: int  # of the dense products and convolutions, forward and backward
    activation_bytes: int  # kept for backward, float32


def _convolution_backward_flops(grad_out_shape, x_shape, w_shape, _bias, _stride, _padding,
                                _dilation, transposed, _output_padding, _groups, output_mask,
                                **_) -> int:  # fmt: skip
    """The input's and the weight's gradient each cost the forward's multiply-adds. torch's
    own formula counts a grouped convolution's input gradient as a dense one (C times too
    much for the depthwise 3x3 convolutions of the spatial mixing)."""
    forward = conv_flop_count(list(x_shape), list(w_shape), list(grad_out_shape), transposed)
    return forward * (int(output_mask[0]) + int(output_mask[1]))


def flop_counter() -> FlopCounterMode:
    return FlopCounterMode(
        display=False,
        custom_mapping={torch.ops.aten.convolution_backward: _convolution_backward_flops},
    )


def training_step_cost(model: nn.Module, inputs: tuple) -> StepCost:
    """One forward and backward of `model` in training mode (a unit gradient on the
    logits), on whatever device model and inputs are on."""
    parameters = {p.untyped_storage()._cdata for p in model.parameters()}
    kept: dict[int, int] = {}

    def pack(tensor: torch.Tensor) -> torch.Tensor:
        storage = tensor.untyped_storage()
        if storage._cdata not in parameters:
            kept[storage._cdata] = storage.nbytes()
        return tensor

    model.train()
    with flop_counter() as counter, torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        logits = model(*inputs)
        logits.backward(torch.ones_like(logits))
    return StepCost(counter.get_total_flops(), sum(kept.values()))


def inference_flops(model: nn.Module, inputs: tuple) -> int:
    model.eval()
    with torch.no_grad(), flop_counter() as counter:
        model(*inputs)
    return counter.get_total_flops()


GPU_SIZES_GIB = (24, 40, 48, 80)  # GPUs a user asks for; 48: the authors' A40 (paper §4.2)
A40_FLOAT32_FLOPS = 37.4e12  # the authors' GPU (paper §4.2, Tab. 7): NVIDIA's peak, no tensor cores


@dataclass(frozen=True)
class Estimate:
    parameters: int  # of the meta model
    batch: int
    points: int  # per training scan
    step: StepCost | None  # None: the model's input is not shapes alone (`unestimated`)
    checkpointed: StepCost | None  # the same step with model.checkpointing, where read
    scan_points: int
    inference_flops: int | None  # one whole scan, batch 1
    state_per_parameter: int  # bytes of model state a parameter, by the run's optimiser
    state_kept: str  # what the model state holds
    unestimated: str = ""  # why there is no step

    @property
    def parameter_bytes(self) -> int:
        return PARAMETER_BYTES * self.parameters

    @property
    def state_bytes(self) -> int:
        return self.state_per_parameter * self.parameters

    def per_gpu_bytes(self, gpus: int, cost: StepCost) -> int:
        """Training memory on each of `gpus` GPUs sharing the batch (DDP: each holds the
        whole model state and its share of the activations)."""
        return cost.activation_bytes // gpus + self.state_bytes

    def lines(self) -> list[str]:
        gib = 2**30
        out = [
            f"model: {self.parameters:,} parameters, {self.parameter_bytes / gib:.3f} GiB in "
            f"float32; model state {self.state_bytes / gib:.2f} GiB ({self.state_kept}; the "
            f"meta model, harness/run/estimate.py)"
        ]
        if self.step is None:
            return [*out, f"activations and FLOPs: not estimated: {self.unestimated}"]
        out += [
            f"one training step, batch {self.batch} x {self.points:,} points "
            f"(a meta-device pass; lower bounds, float32):",
            f"  {self.step.flops / 1e12:.2f} TFLOP forward + backward; activations "
            f"{self.step.activation_bytes / gib:.1f} GiB",
        ]
        costs = [("", self.step)]
        if self.checkpointed is not None:
            costs.append(("checkpointing, ", self.checkpointed))
            out.append(
                f"  with model.checkpointing: {self.checkpointed.flops / 1e12:.2f} TFLOP, "
                f"activations {self.checkpointed.activation_bytes / gib:.1f} GiB"
            )
        out.append("  " + f"{'':<38}" + "".join(f"{f'{size} GiB':>8}" for size in GPU_SIZES_GIB))
        for label, cost in costs:
            for gpus in (1, 2):
                need = self.per_gpu_bytes(gpus, cost)
                row = f"{label}{gpus} GPU{'s' if gpus > 1 else ''}: {need / gib:.1f} GiB each"
                fits = "".join(f"{'fits' if need <= size * gib else 'no':>8}"
                               for size in GPU_SIZES_GIB)  # fmt: skip
                out.append(f"  {row:<38}{fits}")
        milliseconds = 1e3 * self.inference_flops / A40_FLOAT32_FLOPS
        out.append(
            f"inference of one scan of {self.scan_points:,} points: "
            f"{self.inference_flops / 1e12:.2f} TFLOP, at least {milliseconds:.0f} ms on an A40 "
            f"at its float32 peak"
        )
        return out

    def to_dict(self) -> dict:
        """The figures, None where not estimated (`unestimated` says why)."""
        step, ckpt = self.step, self.checkpointed
        return {
            "parameters": self.parameters, "parameter_bytes": self.parameter_bytes,
            "state_bytes": self.state_bytes,
            "batch": self.batch, "points": self.points, "scan_points": self.scan_points,
            "step_flops": step and step.flops,
            "activation_bytes": step and step.activation_bytes,
            "checkpointed_flops": ckpt and ckpt.flops,
            "checkpointed_activation_bytes": ckpt and ckpt.activation_bytes,
            "inference_flops": self.inference_flops,
            "unestimated": self.unestimated or None,
        }  # fmt: skip


def estimate(
    method: Method, config: RunConfig, split: Split, scan_points: int = SCAN_POINTS
) -> Estimate:
    """The estimate of `method`'s model under `config`, from its meta model. A training
    scan has data.max_points points (where the method reads it), or a whole scan's
    `scan_points` when that is fewer. Refused in one line for a method without a model."""
    if method.runs_itself:
        raise HarnessError(
            f"--estimate: method {method.name} has no model in the harness (it runs the "
            "user's commands)"
        )
    parameters = meta_parameters(method, config, split)
    state = state_bytes_per_parameter(config.optim), state_description(config.optim)
    max_points = config.data.max_points if "data.max_points" in method.reads else None
    points, batch = min(max_points or scan_points, scan_points), config.train.batch_size
    if method.estimate_inputs(config, batch, points) is None:
        why = (
            f"method {method.name}'s model needs its input's values (kernel maps, pixel "
            "indices), which the meta device has not"
        )
        return Estimate(parameters, batch, points, None, None, scan_points, None, *state, why)
    variants = [False, True] if "model.checkpointing" in method.reads else [False]
    costs = []
    for checkpointing in variants:
        variant = replace(config, model=replace(config.model, checkpointing=checkpointing))
        model = method.build_model(variant, split, META)
        costs.append(training_step_cost(model, method.estimate_inputs(variant, batch, points)))
    scan = inference_flops(model, method.estimate_inputs(config, 1, scan_points))
    checkpointed = costs[1] if len(costs) > 1 else None
    return Estimate(parameters, batch, points, costs[0], checkpointed, scan_points, scan, *state)
