"""Forward and forward+backward time and peak memory per method, ours and the official.

Run: python benchmarks/bench_models.py [--depth 10] [--channels 64] [--device cpu|cuda]
     [--methods 3pnet waffleiron waffleandrange] [--repeats 3] [--rounds 5]
     python benchmarks/bench_models.py --methods cylinder3d 2dpass [--device cpu|cuda] [--repeats 1]
Input: the real PandaSet sample frame from ../shared/data (or $HARNESS_SHARED/data), made by each method's input
pipeline as at evaluation (WaffleIron family: about 71 k points after voxelisation, the
paper's five planes; CENet: its 64 x 2048 range image; FRNet: every point plus
RangeInterpolation's), batch of one. CENet and FRNet are measured at their own size (the
authors' models), not at --depth / --channels, and have no checkpointing. The official
models are measured when HARNESS_OFFICIAL_3PNET / _WAFFLEIRON / _WAFFLEANDRANGE / _CENET /
_FRNET point at checkouts. Each measurement runs in its own process; memory is the peak
resident set size above the one before the first forward (CPU) or torch's peak
allocation (CUDA); `ours-checkpointing` is our model with model.checkpointing=true.
Time ratios come from models interleaved in one process: ours against the official
(forward and forward + backward), and ours with checkpointing against ours (forward +
backward); medians of --rounds rounds, and the spread of the per-round (paired) ratio.
The first call of a fresh checkpointed model is much slower than the next ones, which
is why its time is taken from the interleaved rounds and not from its own process.

The sparse-voxel methods (cylinder3d, 2dpass) are measured at their recipe's size (the
authors', --depth and --channels do not apply) on the same frame through their own input
pipelines: the harness's sparse backend forward and forward + backward, and spconv's
forward where it is installed (on a CPU single-threaded, the only setting in which it is
exact, and forward only: its CPU build has no backward). Forward runs in training mode
without gradients, since spconv's CPU convolution refuses a bias outside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from harness.allocator import retain_freed_memory
from harness.train.method import get_method

# The shared folder beside the checkout, or HARNESS_SHARED (as the tests read it).
DATA = (
    Path(os.environ.get("HARNESS_SHARED") or Path(__file__).resolve().parents[1].parent / "shared")
    / "data"
)
SAMPLE = DATA / "pandaset-sample"
OFFICIAL_ENV = {"3pnet": "HARNESS_OFFICIAL_3PNET", "waffleiron": "HARNESS_OFFICIAL_WAFFLEIRON",
                "waffleandrange": "HARNESS_OFFICIAL_WAFFLEANDRANGE", "cenet": "HARNESS_OFFICIAL_CENET",
                "frnet": "HARNESS_OFFICIAL_FRNET"}  # fmt: skip
OWN_SIZE = ("cenet", "frnet")  # measured at the recipe's size, without checkpointing
VOXEL_METHODS = ("cylinder3d", "2dpass")
DEFAULT_METHODS = ["3pnet", "waffleiron", "waffleandrange"]


def _size_overrides(method_name: str, depth: int, channels: int) -> list[str]:
    return [] if method_name in OWN_SIZE else [f"model.depth={depth}", f"model.channels={channels}"]


def _rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure(
    method_name: str, impl: str, depth: int, channels: int, device_name: str, repeats: int
) -> dict:
    """One model in a fresh process: median times and peak memory of each step. impl is
    `ours`, `ours-checkpointing` (model.checkpointing=true), `ours-compiled`
    (torch.compile of our model; the first, untimed run compiles) or `official`."""
    import torch

    overrides = _size_overrides(method_name, depth, channels)
    if impl == "ours-checkpointing":
        overrides.append("model.checkpointing=true")
    method, split, config, pipeline, batch, positions = _setup(method_name, overrides, device_name)
    device = torch.device(device_name)
    torch.manual_seed(0)
    builder = get_method(f"{method_name}-official") if impl == "official" else method
    model = builder.build_model(config, split).to(device)
    if impl == "ours-compiled":
        model = torch.compile(model)
    results = {"method": method_name, "impl": impl, "points": positions}
    for name, fn in _steps(model, pipeline, batch).items():
        base = _rss_mb()
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
            base_cuda = torch.cuda.memory_allocated()
        times = [_timed(fn, device) for _ in range(repeats + 1)][1:]  # the first warms up
        results[f"{name}_ms"] = 1000 * _median(times)
        if device.type == "cuda":
            results[f"{name}_peak_mb"] = (torch.cuda.max_memory_allocated() - base_cuda) / 2**20
        else:
            results[f"{name}_peak_mb"] = (
                resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base
            )
    return results


def interleaved(method_name: str, depth: int, channels: int, device_name: str, rounds: int) -> dict:
    """Ours, ours with checkpointing and (where its checkout is set) the official model in
    one process, measured in alternation (forward in eval mode, forward + backward in
    training mode; the checkpointed model only the latter, checkpointing being off in
    eval) with DropPath off (no random branch drops): the fairest time ratios on a noisy
    machine. Returns per-round times."""
    import torch

    from harness.train.method import resolve_config

    # CENet and FRNet have no DropPath (and refuse the key)
    no_drops = [] if method_name in OWN_SIZE else ["model.drop_path=0.0"]
    overrides = [*_size_overrides(method_name, depth, channels), *no_drops]
    method, split, config, pipeline, batch, _ = _setup(method_name, overrides, device_name)
    device = torch.device(device_name)
    torch.manual_seed(0)
    models = {"ours": (method.build_model(config, split), ("forward", "forward_backward"))}
    if method_name not in OWN_SIZE:
        checkpointed = resolve_config(method, split, [*overrides, "model.checkpointing=true"])
        models["ours-checkpointing"] = (
            method.build_model(checkpointed, split),
            ("forward_backward",),
        )
    if os.environ.get(OFFICIAL_ENV[method_name]):
        official = get_method(f"{method_name}-official").build_model(config, split)
        models["official"] = (official, ("forward", "forward_backward"))
    times = {f"{name}_{step}": [] for name, (_, steps) in models.items() for step in steps}
    calls = {
        name: (_steps(model.to(device), pipeline, batch), steps)
        for name, (model, steps) in models.items()
    }
    for round_ in range(rounds + 1):
        for name, (fns, steps) in calls.items():
            for step in steps:
                elapsed = _timed(fns[step], device)
                if round_:  # the first round warms up
                    times[f"{name}_{step}"].append(elapsed)
    return {"method": method_name, **times}


def voxel_times(method_name: str, device_name: str, repeats: int) -> list[dict]:
    """The sample frame through a voxel method's pipeline: per backend, median seconds."""
    import torch

    from harness.data import pandaset
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config
    from methods.voxel.sparse import spconv_available

    split, method = load_split("pandaset_small"), get_method(method_name)
    scan, device = pandaset.read_scan(SAMPLE, "002", 0), torch.device(device_name)
    rows = []
    for backend in ("harness", "spconv") if spconv_available() else ("harness",):
        config = resolve_config(method, split, [f"options.sparse_backend={backend}"])
        pipeline = method.pipeline(config, split)
        batch = pipeline.collate([pipeline.evaluation_sample(scan, None)]).to(device)
        torch.manual_seed(0)
        model = method.build_model(config, split).to(device).train()

        def forward(pipeline=pipeline, model=model, batch=batch):
            with torch.no_grad():
                pipeline.forward(model, batch)

        def forward_backward(pipeline=pipeline, model=model, batch=batch):
            model.zero_grad(set_to_none=True)
            _scalar(pipeline.forward(model, batch)).backward()

        steps = {"forward": forward}
        if backend == "harness" or device.type == "cuda":
            steps["forward_backward"] = forward_backward
        threads = torch.get_num_threads()
        if backend == "spconv" and device.type == "cpu":
            torch.set_num_threads(1)
        try:
            row = {"method": method_name, "backend": backend, "threads": torch.get_num_threads(),
                   "positions": int(batch.labels.shape[1])}  # fmt: skip
            for name, fn in steps.items():
                row[f"{name}_s"] = _median([_timed(fn, device) for _ in range(repeats + 1)][1:])
        finally:
            torch.set_num_threads(threads)
        rows.append(row)
    return rows


def _setup(method_name: str, overrides: list[str], device_name: str):
    import torch

    from harness.data import pandaset
    from harness.data.splits import load_split
    from harness.train.method import resolve_config

    split, method = load_split("pandaset_small"), get_method(method_name)
    config = resolve_config(method, split, overrides)
    pipeline = method.pipeline(config, split)
    sample = pipeline.evaluation_sample(pandaset.read_scan(SAMPLE, "002", 0), None)
    batch = pipeline.collate([sample]).to(torch.device(device_name))
    return method, split, config, pipeline, batch, len(sample)


def _scalar(output):
    """A scalar of every output that carries a gradient (all heads of a model that has
    several), to backpropagate. What else a result holds is left out: FRNet's holds its
    batch too (integer labels, sizes), which has no gradient and no float()."""
    import torch

    if dataclasses.is_dataclass(output):
        output = tuple(getattr(output, f.name) for f in dataclasses.fields(output))
    if isinstance(output, (tuple, list)):
        return sum((_scalar(o) for o in output), start=0.0)
    if isinstance(output, torch.Tensor) and output.requires_grad:
        return output.float().mean()
    return 0.0


def _steps(model, pipeline, batch) -> dict:
    import torch

    def forward():
        model.eval()
        with torch.no_grad():
            pipeline.forward(model, batch)

    def forward_backward():
        model.train()
        model.zero_grad(set_to_none=True)
        _scalar(pipeline.forward(model, batch)).backward()

    return {"forward": forward, "forward_backward": forward_backward}


def _timed(fn, device) -> float:
    import torch

    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def _ratio(numerators: list[float], denominators: list[float]) -> str:
    paired = [a / b for a, b in zip(numerators, denominators)]
    return (
        f"{1000 * _median(numerators):.0f} vs {1000 * _median(denominators):.0f} ms, ratio "
        f"{_median(numerators) / _median(denominators):.2f} ({min(paired):.2f}-{max(paired):.2f})"
    )


def _run_json(command: list[str]) -> dict:
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--depth", type=int, default=10)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per step and process")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (ratios)")
    parser.add_argument(
        "--methods", nargs="+", default=DEFAULT_METHODS, choices=[*OFFICIAL_ENV, *VOXEL_METHODS]
    )
    parser.add_argument(
        "--compile", action="store_true", help="also measure torch.compile of our model"
    )
    parser.add_argument("--one", nargs=2, metavar=("METHOD", "IMPL"), help=argparse.SUPPRESS)
    parser.add_argument("--interleaved", metavar="METHOD", help=argparse.SUPPRESS)
    args = parser.parse_args()
    retain_freed_memory()  # as the `harness` command does (harness/allocator.py)
    if args.one:
        print(json.dumps(measure(*args.one, args.depth, args.channels, args.device, args.repeats)))
        return
    if args.interleaved:
        result = interleaved(args.interleaved, args.depth, args.channels, args.device, args.rounds)
        print(json.dumps(result))
        return
    voxel = [m for m in args.methods if m in VOXEL_METHODS]
    if voxel:
        print(f"Sparse-voxel methods at their recipe's size, device {args.device}, PandaSet sample "
              f"frame, batch 1, median of {args.repeats} (after one warm-up):")  # fmt: skip
        for method in voxel:
            for r in voxel_times(method, args.device, args.repeats):
                backward = r.get("forward_backward_s")
                print(f"{method:<12}{r['backend']:<9}{r['threads']:>2} threads {r['positions']:>8} outputs"
                      f"  fwd {r['forward_s']:7.2f} s  fwd+bwd "
                      + ("   n/a (no CPU backward)" if backward is None else f"{backward:7.2f} s"))  # fmt: skip
        args.methods = [m for m in args.methods if m not in VOXEL_METHODS]
        if not args.methods:
            return
    size = ["--depth", str(args.depth), "--channels", str(args.channels), "--device", args.device]
    print(f"L = {args.depth}, C = {args.channels}, device {args.device}, PandaSet sample frame, "
          f"batch 1, {torch_threads()} threads")  # fmt: skip
    print("Separate processes (peak memory; median of --repeats):")
    print(f"{'method':<16}{'impl':<20}{'points':>8}{'fwd ms':>10}{'fwd MB':>9}"
          f"{'fwd+bwd ms':>12}{'fwd+bwd MB':>12}")  # fmt: skip
    rows = {}
    for method in args.methods:
        impls = ["ours"] + (["ours-checkpointing"] if method not in OWN_SIZE else [])
        impls += ["ours-compiled"] if args.compile else []
        if os.environ.get(OFFICIAL_ENV[method]):
            impls.append("official")
        for impl in impls:
            r = _run_json([sys.executable, __file__, "--one", method, impl, *size,
                           "--repeats", str(args.repeats)])  # fmt: skip
            rows[(method, impl)] = r
            print(f"{method:<16}{impl:<20}{r['points']:>8}{r['forward_ms']:>10.1f}"
                  f"{r['forward_peak_mb']:>9.0f}{r['forward_backward_ms']:>12.1f}"
                  f"{r['forward_backward_peak_mb']:>12.0f}")  # fmt: skip
    print(
        f"Interleaved in one process, DropPath off, {args.rounds} rounds: medians, ratio, "
        "paired per-round ratio min-max; peak ratios from the table above"
    )
    for method in args.methods:
        r = _run_json([sys.executable, __file__, "--interleaved", method, *size,
                       "--rounds", str(args.rounds)])  # fmt: skip
        parts = []
        if "official_forward" in r:
            for step, label in (("forward", "fwd"), ("forward_backward", "fwd+bwd")):
                parts.append(
                    f"{label} ours/official " + _ratio(r[f"ours_{step}"], r[f"official_{step}"])
                )
            theirs_peak = max(rows[(method, "official")]["forward_backward_peak_mb"], 1)
            for impl in ("ours", "ours-checkpointing"):
                if (method, impl) in rows:
                    peak = rows[(method, impl)]["forward_backward_peak_mb"]
                    parts.append(f"{impl} fwd+bwd peak/official {peak / theirs_peak:.2f}")
        if "ours-checkpointing_forward_backward" in r:
            parts.append(
                "fwd+bwd checkpointing/ours "
                + _ratio(r["ours-checkpointing_forward_backward"], r["ours_forward_backward"])
            )
        print(f"{method}: " + "; ".join(parts))
    for method in args.methods:
        if (method, "ours-compiled") in rows:
            plain, compiled = rows[(method, "ours")], rows[(method, "ours-compiled")]
            print(f"{method}: torch.compile / eager, separate processes: forward "
                  f"{compiled['forward_ms'] / plain['forward_ms']:.2f}, forward+backward "
                  f"{compiled['forward_backward_ms'] / plain['forward_backward_ms']:.2f}")  # fmt: skip


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


if __name__ == "__main__":
    main()
