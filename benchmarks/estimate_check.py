"""The CPU estimate of a training step (harness/run/estimate.py) against the GPU's peak
allocation for the same step: one forward and backward at the paper's size (or smaller),
float32 and under float16 autocast, random inputs of the estimate's shapes.

Run: python benchmarks/estimate_check.py [--method waffleiron] [--split kitti_small]
     [--device cuda] [--set model.depth=48 ...]
Prints the estimate's activations and torch's peak allocation above the model's weights
(activations, gradients and short-lived buffers: no optimiser step is taken).
"""

from __future__ import annotations

import argparse

import torch

from harness.data.splits import load_split
from harness.run.estimate import SCAN_POINTS, estimate
from harness.train.method import get_method, plane_inputs, resolve_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--method", default="waffleiron")
    parser.add_argument("--split", default="kitti_small")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    split, method = load_split(args.split), get_method(args.method)
    config = resolve_config(method, split, args.set)
    predicted = estimate(method, config, split)
    if predicted.step is None:
        raise SystemExit(f"estimate_check: {args.method}: {predicted.unestimated}")
    gib = 2**30
    print(f"{args.method} on {args.split}, L = {config.model.depth}, C = {config.model.channels}, "
          f"batch {predicted.batch} x {predicted.points:,} points (whole scan {SCAN_POINTS:,})")  # fmt: skip
    print(f"estimate: activations {predicted.step.activation_bytes / gib:.2f} GiB, "
          f"{predicted.step.flops / 1e12:.2f} TFLOP")  # fmt: skip
    device = torch.device(args.device)
    model = method.build_model(config, split, device).to(device).train()
    inputs = list(plane_inputs(predicted.batch, predicted.points, len(config.model.planes),
                               config.data.neighbors, device))  # fmt: skip
    inputs[0].normal_()
    for row, plane in enumerate(config.model.planes):
        height, width = config.model.grids[plane]
        inputs[1][:, row].random_(0, height * width)
    inputs[3].random_(0, predicted.points)
    for amp in (False, True):
        model.zero_grad(set_to_none=True)
        if device.type == "cuda":
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated() if device.type == "cuda" else 0
        with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=amp):
            logits = model(*inputs)
        logits.float().sum().backward()
        if device.type == "cuda":
            peak = torch.cuda.max_memory_allocated() - base
            print(f"{'float16 autocast' if amp else 'float32'}: peak allocated above the weights "
                  f"{peak / gib:.2f} GiB")  # fmt: skip
        del logits


if __name__ == "__main__":
    main()
