"""One forward + backward of a method's model under torch.profiler: the operations by their own time.

`python benchmarks/profile_step.py frnet cenet` builds each model at its recipe's size on the
real sample frame as `bench_models.py` does (HARNESS_SHARED names the shared folder where it is
not beside the checkout), runs one warm-up step and prints a table of the profiled one.
"""

from __future__ import annotations

import argparse

from harness import numerics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("methods", nargs="+", help="methods to profile (frnet, cenet, ...)")
    parser.add_argument("--rows", type=int, default=18, help="operations shown (default 18)")
    args = parser.parse_args()

    from bench_models import _setup, _steps  # this folder is first on the path
    from torch.profiler import ProfilerActivity, profile

    numerics.configure_torch("cpu")
    for name in args.methods:
        method, split, config, pipeline, batch, _ = _setup(name, [], "cpu")
        step = _steps(method.build_model(config, split), pipeline, batch)["forward_backward"]
        step()
        with profile(activities=[ProfilerActivity.CPU]) as profiled:
            step()
        print(f"== {name}")
        print(profiled.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))


if __name__ == "__main__":
    numerics.pin_environment()  # before torch loads, as the harness command does
    main()
