"""What torch's deterministic algorithms cost a training step in the portable mode.

`python benchmarks/deterministic_cost.py ROOT [--methods 2dpass 3pnet] [--scans 2] [--rounds 5]`
times one training step (forward, loss, backward) of each method at its pandaset_002 recipe on
the first training scans under ROOT (a pandaset_002 folder), in one process, the settings
interleaved round by round: the flag off, the flag on as the portable mode sets it (without
filling uninitialized memory), and the flag on with torch's default fill of every
`torch.empty`. Prints each setting's median seconds and the median of the per-round ratios
to the flag off.
"""

from __future__ import annotations

import argparse
import statistics
import time

from training_step import training_batch

from harness import numerics

SETTINGS = {"off": (False, False), "on": (True, False), "on+fill": (True, True)}


def _step(name: str, root: str, scans: int):
    pipeline, model, batch = training_batch(name, "pandaset_002", root, scans)

    def step() -> float:
        start = time.perf_counter()
        model.zero_grad(set_to_none=True)
        pipeline.loss(pipeline.forward(model, batch), batch).backward()
        return time.perf_counter() - start

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="the pandaset_002 data folder")
    parser.add_argument("--methods", nargs="+", default=["2dpass", "3pnet"])
    parser.add_argument("--scans", type=int, default=2, help="scans in the step's batch")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    import torch

    numerics.configure_torch("cpu")
    for name in args.methods:
        step = _step(name, args.root, args.scans)
        step()  # warm-up
        times: dict[str, list[float]] = {s: [] for s in SETTINGS}
        for _ in range(args.rounds):
            for setting, (flag, fill) in SETTINGS.items():
                torch.use_deterministic_algorithms(flag, warn_only=True)
                torch.utils.deterministic.fill_uninitialized_memory = fill
                times[setting].append(step())
        row = [f"{s} {statistics.median(t):.3f} s" for s, t in times.items()]
        ratios = [
            f"{s}/off {statistics.median(a / b for a, b in zip(t, times['off'])):.3f}"
            for s, t in times.items()
            if s != "off"
        ]
        print(f"{name}: " + ", ".join(row + ratios), flush=True)


if __name__ == "__main__":
    numerics.pin_environment()  # before torch loads, as the harness command does
    main()
